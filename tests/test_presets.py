"""The presets: 'paper' is the paper's Algorithm 1; 'cpu' and 'gpu' are the backends' defaults."""

from __future__ import annotations

import pytest

from mjx_ur5.cli import build_parser, config_from_args
from mjx_ur5.config import PRESETS, RunConfig, backend_defaults, default_preset
from mjx_ur5.env.reach import observation_size


def _config(preset: str, flags: list[str] = ()) -> RunConfig:
    return config_from_args(build_parser("", preset).parse_args(list(flags)), preset)


def test_paper_preset_is_algorithm_1():
    cfg = _config("paper")
    t, learner, env = cfg.train, cfg.learner, cfg.env
    assert t.num_envs == 1 and t.steps_per_iteration == 1   # act, store, update: one env step
    assert t.updates_per_iteration == 1 and t.batch_size == 512
    assert learner.algo == "ddpg" and learner.n_step == 1   # y = r + gamma Q'(s', phi'(s'))
    assert t.total_env_steps == 215 * 200                   # N episodes of T steps
    assert env.episode_length == 200
    # The paper's reward: success on arrival alone, eq. 3's orientation term.
    assert env.success_rule == "arrive" and env.orientation_penalty == 0.0
    # Lillicrap et al. (2016) where the paper is silent.
    assert (learner.actor_lr, learner.critic_lr, learner.tau, learner.gamma) == \
        (1e-4, 1e-3, 1e-3, 0.99)
    assert t.policy_average == 0.0 and not t.normalize_observations


def test_flags_override_a_preset_and_help_shows_its_defaults():
    assert _config("paper", ["--seed", "2", "--total-env-steps", "86000"]).train.seed == 2
    help_text = build_parser("", "paper").format_help()
    assert "(default: 512)" in help_text and "(default: 43000)" in help_text


@pytest.mark.parametrize("backend, preset", [("cpu", "cpu"), ("gpu", "gpu"), ("cuda", "gpu"),
                                             ("tpu", "gpu")])
def test_each_backend_gets_its_preset(backend, preset):
    assert default_preset(backend) == preset
    assert backend_defaults(backend) is PRESETS[preset]
    assert backend_defaults(preset) is PRESETS[preset]


def test_default_env_trains_for_pose_success():
    for preset in ("cpu", "gpu"):
        env = _config(preset).env
        assert env.success_rule == "pose" and env.orientation_penalty > 0


def test_gpu_preset_trains_on_every_local_accelerator_and_cpu_on_one_device():
    assert _config("gpu").train.devices == 0    # resolved to jax.device_count() at start
    assert _config("cpu").train.devices == 1


def test_gpu_preset_learns_with_td3_and_cpu_with_ddpg():
    assert _config("gpu").learner.algo == "td3"
    assert _config("cpu").learner.algo == "ddpg" and _config("paper").learner.algo == "ddpg"
    assert _config("gpu", ["--algo", "ddpg"]).learner.algo == "ddpg"


def test_gpu_preset_learns_from_5_step_returns_and_cpu_from_3_step():
    assert _config("gpu").learner.n_step == 5
    assert _config("cpu").learner.n_step == 3
    assert _config("gpu", ["--n-step", "3"]).learner.n_step == 3


def test_gpu_preset_steps_the_chain_physics_and_cpu_mjx():
    assert _config("gpu").env.physics == "chain"
    assert _config("cpu").env.physics == "mjx" and _config("paper").env.physics == "mjx"
    assert _config("gpu", ["--physics", "mjx"]).env.physics == "mjx"


def test_cpu_and_gpu_presets_observe_the_servos_and_paper_keeps_17_values():
    for preset in ("cpu", "gpu"):
        assert _config(preset).env.observe_servo
        assert not _config(preset, ["--no-observe-servo"]).env.observe_servo
    assert not _config("paper").env.observe_servo
    assert observation_size(_config("paper").env) == 17
    assert observation_size(_config("cpu").env) == 17 + 2 * 4
