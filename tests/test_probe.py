"""The held-out evaluation inside the training iteration (``--eval-inline``), against the
evaluator program it replaces (``rollout.held_out_evaluator``) and against training without it.

Episodes last 7 steps and iterations 3, so an evaluation spans three iterations and ends
inside one; a generous arrival threshold ends some episodes early, at different steps, so
that frozen episodes and their counts are exercised.
"""

from __future__ import annotations

import csv
import dataclasses
import json

import jax
import numpy as np
import pytest

from mjx_ur5.cli import build_parser, config_from_args
from mjx_ur5.config import RunConfig
from mjx_ur5.env import make_env
from mjx_ur5.evaluation.policy import load_policy
from mjx_ur5.training import run as run_module
from mjx_ur5.training.loop import init_train_state, make_iteration
from mjx_ur5.training.run import make_evaluator, train

FLAGS = ["--num-envs", "4", "--total-env-steps", "240", "--steps-per-iteration", "3",
         "--learning-starts", "12", "--batch-size", "16", "--buffer-size", "2000",
         "--actor-hidden", "16", "--critic-hidden", "16", "--eval-every", "12",
         "--checkpoint-every", "120", "--num-eval-targets", "10", "--episode-length", "7",
         "--arrive-threshold", "0.35", "--n-step", "1", "--no-progress",
         "--success-rule", "arrive"]
INLINE = config_from_args(build_parser("", "cpu").parse_args(FLAGS + ["--eval-inline"]), "cpu")
PLAIN = config_from_args(build_parser("", "cpu").parse_args(FLAGS), "cpu")
RATES = ("success_rate", "pose_success_rate")
VALUES = ("final_distance", "return", "steps", "limit_stops")


@pytest.fixture(scope="module")
def env():
    return make_env(INLINE.env)


@pytest.fixture(scope="module")
def evaluator(env):
    return make_evaluator(env, INLINE)


@pytest.fixture(scope="module")
def inline_run(env):
    """20 iterations with the probe: every state and its metrics."""
    iteration = make_iteration(env, INLINE)
    state = init_train_state(env, INLINE)
    out = []
    for _ in range(20):
        state, metrics = iteration(state)
        out.append((jax.device_get(state), jax.device_get(metrics)))
    return out


def assert_summary(probe: dict, reference: dict) -> None:
    for key in RATES:
        assert probe[key] == pytest.approx(float(reference[key]), abs=1e-9), key
    for key in VALUES:
        assert probe[key] == pytest.approx(float(reference[key]), rel=1e-5, abs=1e-6), key


def test_each_evaluation_is_the_rollout_of_its_snapshot(inline_run, evaluator):
    done = [(s, m) for s, m in inline_run if m["eval_done"]]
    # 7 steps at 3 per iteration: each evaluation ends in the third iteration after it began
    # and the next starts with the following iteration.
    assert [int(m["eval_env_steps"]) for _, m in done] == [0, 36, 72, 108, 144, 180]
    returns = set()
    for state, metrics in done:
        probe = {k.removeprefix("eval/"): float(v) for k, v in metrics.items()
                 if k.startswith("eval/")}
        reference = jax.device_get(evaluator(state.probe.params, state.probe.normalizer))
        assert_summary(probe, reference)
        assert 0 < probe["steps"] < 7  # some episodes ended early, some ran out
        returns.add(round(probe["return"], 6))
    assert len(returns) > 1  # the snapshots differ: the policy trains meanwhile


def test_the_snapshot_is_the_policy_when_the_evaluation_began(inline_run):
    states = [s for s, _ in inline_run]
    for i, (state, metrics) in enumerate(inline_run[1:], start=1):
        if metrics["eval_done"] and i >= 3:
            began = states[i - 3]  # the state the evaluation's first iteration started from
            for a, b in zip(jax.tree.leaves(state.probe.params),
                            jax.tree.leaves(began.policy), strict=True):
                np.testing.assert_array_equal(a, b)


def test_training_is_the_same_with_the_probe(env, inline_run):
    iteration = make_iteration(env, PLAIN)
    state = init_train_state(env, PLAIN)
    for _ in range(len(inline_run)):
        state, _ = iteration(state)
    inline = inline_run[-1][0]
    assert inline.probe is not None and state.probe is None
    for name in ("env_state", "learner", "buffer", "normalizer", "env_steps", "rng"):
        for a, b in zip(jax.tree.leaves(getattr(state, name)),
                        jax.tree.leaves(getattr(inline, name)), strict=True):
            a, b = np.asarray(a), np.asarray(b)
            if np.issubdtype(a.dtype, np.floating):
                # The two programs are compiled apart and round differently, and training
                # carries that on from update to update. A probe that changed training
                # would change far more: a key it consumed (compared exactly below) would
                # give other trajectories altogether.
                np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4, err_msg=name)
            else:
                np.testing.assert_array_equal(a, b, err_msg=name)


def _run(tmp_path, name, **changes) -> RunConfig:
    """A run of INLINE whose evaluations are due every second iteration; each takes three, so
    they still end every third."""
    return dataclasses.replace(INLINE, train=dataclasses.replace(
        INLINE.train, run_dir=str(tmp_path / name), eval_every=24, **changes))


def test_a_run_ends_with_an_evaluation_of_its_saved_policy(tmp_path, monkeypatch, evaluator):
    """And every evaluation gets its metrics row, though rows are logged every tenth
    iteration only."""
    monkeypatch.setattr(run_module, "LOG_ROWS", 2)  # 20 iterations: a row every 10th
    cfg = _run(tmp_path, "budget", devices=0)  # the GPU preset's: every local device, one
    result = train(cfg, log=lambda _: None)
    assert result.stopped_by == "budget" and result.env_steps == 240
    policy = load_policy(result.run_dir, log=lambda _: None)
    assert policy.step == 240
    reference = jax.device_get(evaluator(policy.actor_params, policy.normalizer))
    assert result.eval_success_rate == pytest.approx(float(reference["success_rate"]))
    assert result.eval_pose_success_rate == \
        pytest.approx(float(reference["pose_success_rate"]))
    summary = json.loads((result.run_dir / "summary.json").read_text())
    assert summary["eval_success_rate"] == pytest.approx(float(reference["success_rate"]))
    with (result.run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    evaluated = [int(r["env_steps"]) for r in rows if r["eval_success_rate"] != ""]
    assert evaluated == [36, 72, 108, 144, 180, 216, 240]  # the last: the final policy's
    assert [int(r["env_steps"]) for r in rows] == sorted({*evaluated, 120})
    assert float(rows[-1]["eval_success_rate"]) == pytest.approx(result.eval_success_rate)


def test_a_run_stopped_by_an_evaluation_saves_the_policy_it_evaluated(tmp_path, evaluator):
    seen = []

    def stop_when(summary):
        seen.append(summary)
        return len(seen) == 2

    result = train(_run(tmp_path, "stop"), log=lambda _: None, stop_when=stop_when)
    assert result.stopped_by == "stop_when" and len(seen) == 2
    policy = load_policy(result.run_dir, log=lambda _: None)
    reference = jax.device_get(evaluator(policy.actor_params, policy.normalizer))
    assert_summary(seen[-1], reference)
    assert result.eval_success_rate == pytest.approx(seen[-1]["success_rate"])


@pytest.mark.parametrize("changes, words", [
    ({"devices": 2}, "one device"),
    ({"teacher": "via"}, "imitation"),
])
def test_inline_evaluation_refuses_what_it_cannot_do(changes, words):
    with pytest.raises(ValueError, match=words):
        dataclasses.replace(INLINE.train, **changes)
