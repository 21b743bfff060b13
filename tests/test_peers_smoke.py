"""benchmarks/peers.py without training: the jax shim, the Brax adapter, the evaluator hook.

No compilation of the env here (a batched reset + step costs ~25-60 s on the 2-core CPU); the
adapter's reset/step run in every benchmark run. Run with ``python -m pytest`` from the
repository root, which puts ``benchmarks`` on the path.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import _brax_compat, peers


def test_device_put_replicated_shim_layout():
    tree = {"w": jnp.arange(3.0), "count": 0}
    out = _brax_compat.device_put_replicated(tree, jax.local_devices()[:1])
    assert out["w"].shape == (1, 3) and out["count"].shape == (1,)
    # What Brax's _unpmap reads back.
    np.testing.assert_array_equal(out["w"].addressable_shards[0].data.squeeze(0), tree["w"])
    _brax_compat.install()
    assert callable(jax.device_put_replicated)


def test_adapter_refuses_what_it_does_not_honour(env):
    wrap = peers.wrap_for_brax(env, 2)
    with pytest.raises(ValueError):
        wrap(env, episode_length=1000)
    with pytest.raises(ValueError):
        wrap(env, episode_length=env.cfg.episode_length, action_repeat=2)
    with pytest.raises(ValueError):
        wrap(env).reset(jax.random.PRNGKey(0))   # Brax passes one key per env


def test_evaluator_hook_is_scoped_and_deterministic_only(env):
    from brax.training import acting

    original = acting.Evaluator
    keys = peers.target_set_keys(1000, 2)
    with peers.held_out_evaluation(env, keys):
        assert acting.Evaluator is not original
        with pytest.raises(ValueError):
            acting.Evaluator(None, lambda params: None, num_eval_envs=1, episode_length=200,
                             action_repeat=1, key=None)
    assert acting.Evaluator is original


def test_calibration_keeps_evaluation_out_of_the_training_rate_and_plans_around_it():
    # An epoch of 20,480 env steps between the points at 30 s and 36 s, 4 s of it evaluating:
    # training ran at 20,480 / 2 s, and start-up was 30 - 6 s.
    cal = peers.calibration(30.0, 36.0, 20_480, 4.0)
    assert cal == {"startup_s": 24.0, "env_steps_per_s": 10_240.0, "eval_s": 4.0}
    # 12 minutes: 720 - 24 s start-up - 12 x 4 s of evaluations = 648 s of training, 648 PPO
    # units of 10,240 steps, 54 per epoch.
    steps, epochs = peers.plan_timesteps(cal, 0, 10_240, 12.0, 12)
    assert (steps, epochs) == (54 * 12 * 10_240, 12)
    # Counting the evaluation as training time (20,480 / 6 s) planned ~2.3M steps: 2.8x short.
    naive = int(20_480 / 6.0 * (720 - 24)) // 10_240 * 10_240
    assert steps > 2.5 * naive
    # SAC-style prefill counts before the first epoch; a tiny budget still trains one unit.
    steps, epochs = peers.plan_timesteps({**cal, "eval_s": 0.0}, 4_096, 64, 0.5, 10)
    assert epochs == 10 and (steps - 4_096) % (10 * 64) == 0
    assert peers.plan_timesteps(cal, 0, 10_240, 0.01, 12) == (10_240, 1)


@pytest.mark.parametrize("algo", sorted(peers.SETTINGS))
def test_seed_reaches_the_trainer_settings(algo):
    # --seed is passed through to Brax's `train(seed=...)`; the default stays 0 (the runs
    # committed before the flag existed).
    assert peers.SETTINGS[algo](8)["seed"] == 0
    assert peers.SETTINGS[algo](8, 3)["seed"] == 3


def test_sac_gpu_settings_and_refusals(capsys):
    # The GPU run's SAC: our preset's batch and samples per transition, a bounded buffer; the
    # prefill is never smaller than one minibatch.
    s = peers.sac_settings(4096, 0, 4096, 4, 1_000_000)
    assert (s["batch_size"], s["grad_updates_per_step"], s["max_replay_size"]) == (4096, 4,
                                                                                   1_000_000)
    assert peers.sac_settings(64, 0, 8192)["min_replay_size"] == 8192
    assert "max_replay_size" not in peers.sac_settings(64)
    with pytest.raises(ValueError, match="must hold the prefill"):
        peers.sac_settings(4096, 0, 4096, 4, 5000)
    with pytest.raises(SystemExit):
        peers.main(["--json", "x.json", "--algos", "sac", "--sac-updates-per-step", "0"])
    assert "--sac-updates-per-step must be >= 1, got 0" in capsys.readouterr().err
