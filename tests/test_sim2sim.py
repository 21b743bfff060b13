"""python -m mjx_ur5.sim2sim: an exported policy in the C MuJoCo env on held-out episodes,
reported in eval.py's format so that eval.py's comparison reads it."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from mjx_ur5.checkpoints import Checkpointer
from mjx_ur5.config import RunConfig
from mjx_ur5.env import OBS_SIZE, EnvConfig, held_out_episodes, make_env
from mjx_ur5.evaluation import report as eval_report
from mjx_ur5.export import main as export_main
from mjx_ur5.learner import LearnerConfig, Normalizer, init_learner
from mjx_ur5.sim2sim import hold_action, main

N = 6


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim2sim")
    cfg = RunConfig(env=EnvConfig(episode_length=60),
                    learner=LearnerConfig(actor_hidden=(16,), critic_hidden=(8,)))
    learner = init_learner(jax.random.PRNGKey(1), cfg.learner, OBS_SIZE, 4)
    ckpt = Checkpointer(root / "run")
    ckpt.save(32, {"unused": np.zeros(1)}, {"actor_params": learner.actor_params,
                                             "normalizer": Normalizer.create(OBS_SIZE)}, cfg)
    ckpt.close()
    out = root / "export"
    assert export_main(["--checkpoint", str(root / "run"), "--out", str(out)],
                       log=lambda s: None) == 0
    return out


def _run(export_dir, path, *flags):
    assert main(["--policy", str(export_dir), "--num-targets", str(N), "--seed", "0",
                 "--json", str(path), *flags], log=lambda s: None) == 0
    return json.loads(path.read_text())


def test_report_is_an_eval_report_on_the_held_out_set(export_dir, tmp_path):
    rep = _run(export_dir, tmp_path / "s.json")
    cfg = EnvConfig(episode_length=60)
    assert rep["kind"] == eval_report.KIND and rep["num_targets"] == N and rep["seed"] == 0
    assert rep["label"].startswith("DDPG in C MuJoCo") and "C MuJoCo" in rep["simulator"]
    assert rep["perturbations"] == {"obs_noise_std": 0.0, "action_delay_steps": 0,
                                    "servo_gain_scale": 1.0, "noise_seed": 0}
    assert rep["step"] == 32 and rep["timing"]["control_steps"] > 0
    # the episodes are eval.py's: same targets and starts as the MJX env's held-out set
    episodes = held_out_episodes(make_env(cfg), 0, N)
    np.testing.assert_array_equal([r["target"] for r in rep["rows"]], episodes["target"])
    np.testing.assert_allclose([r["start_q"] for r in rep["rows"]],
                               episodes["start_q"][:, :4], atol=1e-6)
    for row in rep["rows"]:
        assert 1 <= row["steps"] <= 60 and row["limit_excess_max"] == 0
    # eval.py --extra-eval accepts it, and Table 1 names it
    eval_report.check_comparable(rep, "s.json", eval_report.KIND, 0, N, cfg)
    table = eval_report.markdown_comparison(rep, extra=[rep])
    assert "DDPG in C MuJoCo (sim2sim)" in table


def test_perturbations_are_applied_and_reported(export_dir, tmp_path):
    clean = _run(export_dir, tmp_path / "a.json", "--backend", "onnx")
    assert clean["policy_backend"] == "onnx"
    noisy = _run(export_dir, tmp_path / "b.json", "--obs-noise", "0.05", "--action-delay", "3",
                 "--servo-gain-scale", "0.5")
    assert noisy["perturbations"] == {"obs_noise_std": 0.05, "action_delay_steps": 3,
                                      "servo_gain_scale": 0.5, "noise_seed": 0}
    assert "obs_noise_std 0.05" in noisy["label"] and "servo_gain_scale 0.5" in noisy["label"]
    moved = [abs(a["final_distance"] - b["final_distance"])
             for a, b in zip(clean["rows"], noisy["rows"])]
    assert max(moved) > 1e-4


def test_hold_action_keeps_the_servo_targets():
    cfg = EnvConfig()
    q = np.array([0.3, -1.0, 1.2, -1.5])
    a = hold_action(cfg, q)
    low, high = np.asarray(cfg.allowable_low), np.asarray(cfg.allowable_high)
    np.testing.assert_allclose(low + (a + 1) / 2 * (high - low), q, atol=1e-6)
    assert not hold_action(EnvConfig(action_mode="delta"), q).any()


def test_bad_flags_exit_2(export_dir, tmp_path, capsys):
    for flags in (["--policy", str(tmp_path)], ["--policy", str(export_dir), "--obs-noise", "-1"],
                  ["--policy", str(export_dir), "--action-delay", "-2"]):
        with pytest.raises(SystemExit) as exit_info:
            main(flags)
        assert exit_info.value.code == 2
        assert "error" in capsys.readouterr().err
