"""benchmarks/imitation_heads.py: the choice head's labels, actions and loss, and one tiny
run of the benchmark into its JSON."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import imitation_heads
from mjx_ur5.baselines.via import ViaPlanner
from mjx_ur5.cli import build_parser, config_from_args
from mjx_ur5.env import make_env
from mjx_ur5.learner.normalizer import Normalizer

TINY = ["--scene", "pillar.xml", "--rounds", "1", "--num-envs", "4", "--updates", "10",
        "--starts", "3",
        "--batch-size", "16", "--hidden", "16", "--num-eval-targets", "2",
        "--episode-length", "30", "--num-targets", "4"]


def _config(argv):
    return config_from_args(build_parser("test", "cpu").parse_args(argv), "cpu")


def test_choice_head_labels_acts_and_loss():
    """A step's label is the planner's candidate (0 once past the via) and its command the
    planner's; the head commands its most likely candidate's offset from the goal; the loss
    is the cross-entropy of the labels."""
    cfg = _config(["--scene", "pillar.xml", "--action-mode", "residual", "--actor-hidden",
                   "8"])
    env = make_env(cfg.env)
    teacher = ViaPlanner(env, seed=0)
    head = imitation_heads.choice_head(cfg, teacher)
    assert head.label_shape == () and head.label_dtype == np.int32
    states = jax.vmap(teacher.reset)(jax.random.split(jax.random.PRNGKey(2), 3))
    # Force one episode onto candidate 5 before and after its via.
    info = dict(states.info, via_index=states.info["via_index"].at[0].set(5),
                via_passed=jnp.array([0.0, 1.0, 0.0]))
    states = states.replace(info=info)
    label, command = jax.vmap(head.label_of)(states)
    index = np.asarray(states.info["via_index"])
    assert np.asarray(label).tolist() == [5, 0, int(index[2])]
    np.testing.assert_allclose(command, jax.vmap(teacher.command)(states), atol=0)

    params = head.init(jax.random.PRNGKey(0))
    normalizer = Normalizer.create(env.observation_size)
    # A last layer that prefers candidate k everywhere: the action is offset k - 1 / range.
    last = sorted(k for k in params["params"] if k.startswith("Dense"))[-1]
    for k in (0, 7):
        bias = jnp.zeros(teacher.offsets.shape[0] + 1).at[k].set(1e3)
        p = jax.tree.map(lambda x: x, params)
        p["params"][last] = {"kernel": jnp.zeros_like(params["params"][last]["kernel"]),
                             "bias": bias}
        action = np.asarray(head.act(p, normalizer, states.obs))
        want = 0.0 if k == 0 else np.asarray(teacher.offsets[k - 1]) / cfg.env.residual_range
        np.testing.assert_allclose(action, np.broadcast_to(want, action.shape), atol=1e-7)
        # Uniform-but-k logits of 1e3: cross-entropy ~0 for label k, ~1e3 for any other.
        loss_k = float(head.loss_fn(p, normalizer, states.obs, jnp.full(3, k)))
        loss_other = float(head.loss_fn(p, normalizer, states.obs, jnp.full(3, 1 - k % 2)))
        assert loss_k < 1e-6 and loss_other == pytest.approx(1e3, rel=1e-4)


def test_choice_head_needs_the_residual_mode():
    cfg = _config(["--scene", "pillar.xml"])
    with pytest.raises(ValueError, match="residual"):
        imitation_heads.choice_head(cfg, ViaPlanner(make_env(cfg.env)))


def test_benchmark_writes_a_row_per_head(tmp_path):
    out = tmp_path / "heads.json"
    assert imitation_heads.main(["--json", str(out), "--heads", "choice",
                                 "--observe-goal-pose", "--shield", "0", "0.01", *TINY]) == 0
    report = json.loads(out.read_text())
    assert report["benchmark"] == "imitation_heads" and report["scene"] == "pillar.xml"
    argv = report["settings"]["train_argv"]
    assert "--observe-goal-pose" in argv and argv[argv.index("--imitation-starts") + 1] == "3"
    # One run judged twice: without the shield and behind it.
    row, shielded = report["runs"]
    assert row["head"] == shielded["head"] == "choice"
    assert row["rounds"] == 1 == len(row["curve"]) and shielded["curve"] == row["curve"]
    assert row["shield_margin"] is None and shielded["shield_margin"] == 0.01
    for r in (row, shielded):
        assert 0.0 <= r["pose_success_rate"] <= r["success_rate"] <= 1.0
        assert r["success_rate"] + r["collision_rate"] <= 1.0 + 1e-9
        assert r["seconds_per_query"] > 0 and r["train_seconds"] > 0
    assert 0 < row["env_steps"] <= 4 * 30
    # The shield's exact holds keep the pillar's episodes clear; its choice costs time.
    assert shielded["collision_rate"] == 0.0 and shielded["recheck_contact_rate"] == 0.0
    assert shielded["seconds_per_action"] > row["seconds_per_action"]
    for bad in (["--scene", "reach.xml"], ["--shield", "-0.01"]):  # one line, exit 2
        with pytest.raises(SystemExit):
            imitation_heads.main(["--json", str(out), *bad])
