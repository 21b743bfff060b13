"""benchmarks/imitation_heads.py: the choice and path-clearance heads' labels, actions and
losses, and one tiny run of the benchmark into its JSON."""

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
    assert imitation_heads.main(["--json", str(out), "--heads", "clearance",
                                 "--observe-goal-pose", "--shield", "0", "0.01",
                                 "--threshold", "0.03", "0.05", "0.03", *TINY]) == 0
    report = json.loads(out.read_text())
    assert report["benchmark"] == "imitation_heads" and report["scene"] == "pillar.xml"
    argv = report["settings"]["train_argv"]
    assert "--observe-goal-pose" in argv and argv[argv.index("--imitation-starts") + 1] == "3"
    assert report["settings"]["threshold"] == [0.03, 0.05]
    # One run judged four times: per threshold, without the shield and behind it.
    rows = report["runs"]
    assert [(r["threshold"], r["shield_margin"]) for r in rows] == \
        [(0.03, None), (0.03, 0.01), (0.05, None), (0.05, 0.01)]
    for r in rows:
        assert r["head"] == "clearance"
        assert r["rounds"] == 1 == len(r["curve"]) and r["curve"] == rows[0]["curve"]
        assert 0.0 <= r["pose_success_rate"] <= r["success_rate"] <= 1.0
        assert r["success_rate"] + r["collision_rate"] <= 1.0 + 1e-9
        assert r["seconds_per_query"] > 0 and r["train_seconds"] > 0
    assert 0 < rows[0]["env_steps"] <= 4 * 30
    for row, shielded in (rows[:2], rows[2:]):
        # The shield keeps the pillar's episodes clear; its choice costs time.
        assert shielded["collision_rate"] == 0.0 and shielded["recheck_contact_rate"] == 0.0
        assert shielded["seconds_per_action"] > row["seconds_per_action"]
    for bad in (["--scene", "reach.xml"], ["--shield", "-0.01"],   # one line, exit 2
                ["--heads", "clearance"]):                        # no goal pose observed
        with pytest.raises(SystemExit):
            imitation_heads.main(["--json", str(out), *bad])


def test_path_clearance_head_labels_times_and_choice():
    """Labels are the planner's per-candidate clearances, capped and scaled; candidate times
    match the planner's at a reset (arm at its servo targets) wherever the via is not
    clipped; the choice is the quickest candidate at or above the threshold, else the
    clearest; a constant prediction's loss is its squared distance to the labels."""
    cfg = _config(["--scene", "clutter.xml", "--action-mode", "residual", "--actor-hidden",
                   "8", "--observe-goal-pose"])
    env = make_env(cfg.env)
    teacher = ViaPlanner(env, seed=0)
    head = imitation_heads.path_clearance_head(cfg, teacher, threshold=0.03)
    n_paths = teacher.offsets.shape[0] + 1
    assert head.label_shape == (n_paths,)
    states = jax.vmap(teacher.reset)(jax.random.split(jax.random.PRNGKey(4), 3))
    label, command = jax.vmap(head.label_of)(states)
    nodes, clearance, time = jax.vmap(teacher.candidates)(states)
    cap = imitation_heads.CLEARANCE_CAP
    np.testing.assert_allclose(label, np.clip(clearance, -cap, cap) / cap, atol=1e-6)
    assert np.abs(np.asarray(label)).max() <= 1.0
    # The labelled starts' labels need no plan: the env's own reset gives the same.
    plain = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(4), 3))
    np.testing.assert_allclose(jax.vmap(head.start_label_of)(plain), label, atol=1e-6)
    np.testing.assert_allclose(command, jax.vmap(teacher.command)(states), atol=0)
    # The planner's first command is its quickest candidate kept >= its margin clear.
    margin = np.asarray(states.info["via_margin"])[:, None]
    quickest = np.where(np.asarray(clearance) >= margin, np.asarray(time), np.inf).argmin(-1)
    assert quickest.tolist() == np.asarray(states.info["via_index"]).tolist()

    offsets = jnp.concatenate([jnp.zeros((1, 4)), teacher.offsets])
    times = imitation_heads.candidate_times(states.obs[:, env.goal_pose_slice], offsets)
    unclipped = np.all(np.abs(np.asarray(nodes) - np.asarray(
        states.info["goal_q"])[:, None] - np.asarray(offsets)) < 1e-6, axis=-1)
    assert unclipped.sum() > n_paths  # most vias lie inside the ranges
    np.testing.assert_allclose(np.asarray(times)[unclipped], np.asarray(time)[unclipped],
                               atol=1e-5)

    c = jnp.array([[0.01, 0.05, 0.04, 0.2], [0.01, 0.02, 0.0, -0.01]])
    t = jnp.array([[1.0, 3.0, 2.0, 4.0], [1.0, 3.0, 2.0, 4.0]])
    assert imitation_heads.choose(c, t, 0.03).tolist() == [2, 1]
    assert imitation_heads.choose(c, t, 0.0).tolist() == [0, 0]

    params = head.init(jax.random.PRNGKey(0))
    normalizer = Normalizer.create(env.observation_size)
    last = sorted(k for k in params["params"] if k.startswith("Dense"))[-1]
    for b in (0.1, 0.5):   # every candidate predicted b * cap clear
        p = jax.tree.map(lambda x: x, params)
        p["params"][last] = {"kernel": jnp.zeros_like(params["params"][last]["kernel"]),
                             "bias": jnp.full(n_paths, b)}
        # 0.01 m is below the threshold everywhere (the clearest, all equal: the first);
        # 0.05 m above it (the quickest: the direct move). Both command the goal itself.
        np.testing.assert_allclose(head.act(p, normalizer, states.obs), 0.0, atol=0)
        loss = float(head.loss_fn(p, normalizer, states.obs, label))
        assert loss == pytest.approx(float(np.mean(np.square(b - np.asarray(label)))),
                                     rel=1e-5)
    # With the threshold an input, one act serves every threshold as its own head does.
    _, _, act_at = imitation_heads.clearance_network(cfg, teacher)
    obs = jax.random.normal(jax.random.PRNGKey(5), (256, env.observation_size))
    picks = []
    for threshold in (-0.1, 0.0, 0.02):
        own = imitation_heads.path_clearance_head(cfg, teacher, threshold)
        action = act_at(params, normalizer, obs, jnp.float32(threshold))
        np.testing.assert_array_equal(action, own.act(params, normalizer, obs))
        picks.append(np.asarray(action))
    assert not np.array_equal(picks[0], picks[-1])   # the threshold changes some choices
    with pytest.raises(ValueError, match="observe-goal-pose"):
        imitation_heads.path_clearance_head(
            _config(["--scene", "clutter.xml", "--action-mode", "residual"]), teacher)
