"""The closed-form reach-down IK, and reachability of every target the env can sample."""

from __future__ import annotations

import itertools

import jax
import numpy as np
import pytest

from mjx_ur5 import kinematics
from mjx_ur5.env import EnvConfig, targets

DOWN = np.array([0.0, 0.0, -1.0])


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


def test_ik_solutions_reproduce_the_target_pointing_down():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(500):
        # A pose that points down by construction: wrist 2 at -pi/2, wrist 3 at 0,
        # wrist_1 = -pi/2 - shoulder_lift - elbow.
        q1, q2 = rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, 0.0)
        q3 = rng.choice([-1, 1]) * rng.uniform(0.2, 2.8)
        q = np.array([q1, q2, q3, -np.pi / 2 - q2 - q3, -np.pi / 2, 0.0])
        pose = kinematics.forward_kinematics(q)
        np.testing.assert_allclose(pose[:3, 2], DOWN, atol=1e-12)
        solutions = kinematics.reach_down_ik(pose[:3, 3])
        # Two pan branches (reaching forward / over the back) x elbow up / down; far
        # targets are out of reach over the back.
        assert solutions.shape in ((2, 6), (4, 6))
        for solution in solutions:
            reached = kinematics.forward_kinematics(solution)
            assert np.abs(reached[:3, 3] - pose[:3, 3]).max() < 1e-9
            assert np.abs(reached[:3, 2] - DOWN).max() < 1e-9
            assert solution[4] == -np.pi / 2 and solution[5] == 0.0
        # The pose we started from is one of them (angles modulo 2 pi).
        gaps = np.abs(_wrap(solutions - q)).max(axis=1)
        assert gaps.min() < 1e-9
        checked += 1
    assert checked == 500


@pytest.mark.parametrize("position", [(1.2, 0.0, 0.2), (0.0, 0.0, 1.5), (0.05, 0.05, 0.3)])
def test_ik_has_no_solution_out_of_reach(position):
    """Too far for the two links, or inside the d4 cylinder around the base axis."""
    assert kinematics.reach_down_ik(np.array(position)).shape == (0, 6)


def _in_range_solutions(cfg, point):
    low, high = np.asarray(cfg.allowable_low), np.asarray(cfg.allowable_high)
    solutions = kinematics.reach_down_ik(point)
    inside = np.all((solutions[:, :4] >= low) & (solutions[:, :4] <= high), axis=1)
    return solutions, inside


def test_every_sampled_target_is_reachable_within_the_allowable_ranges():
    cfg = EnvConfig()
    points = np.asarray(targets.sample_workspace_points(jax.random.PRNGKey(0), cfg, (4000,)),
                        np.float64)
    # The samples cover the configured workspace.
    radius = np.hypot(points[:, 0], points[:, 1])
    assert radius.min() >= cfg.target_radius[0] - 1e-6
    assert radius.max() <= cfg.target_radius[1] + 1e-6
    assert points[:, 2].min() >= cfg.target_height[0] - 1e-6
    assert points[:, 2].max() <= cfg.target_height[1] + 1e-6
    azimuth = np.arctan2(points[:, 1], points[:, 0])
    assert azimuth.min() < -3.0 and azimuth.max() > 3.0  # both half planes
    # Its corners too: inner / outer radius x lowest / highest target x 16 azimuths.
    corners = [(r * np.cos(a), r * np.sin(a), z) for r, z, a in itertools.product(
        cfg.target_radius, cfg.target_height, np.linspace(-np.pi, np.pi, 16))]

    rejected = 0
    for point in [*points, *np.array(corners)]:
        solutions, inside = _in_range_solutions(cfg, point)
        assert inside.any(), f"target {point} has no IK solution inside the allowable ranges"
        rejected += int((~inside).sum())
    assert rejected > 0  # the range check does discriminate between solutions


def test_a_narrower_range_makes_targets_unreachable():
    """The reachability check above is not vacuous: with the elbow confined to [0, 0.5] rad a
    near, low target (which needs a sharply bent elbow) has no in-range solution."""
    cfg = EnvConfig(allowable_high=(np.pi, 0.0, 0.5, np.pi / 2), home=(0.0, -np.pi / 2, 0.3,
                                                                         -np.pi / 2))
    _, inside = _in_range_solutions(cfg, np.array([0.3, 0.0, 0.05]))
    assert not inside.any()


def _arm_branches(cfg, point):
    """In-range (lift, elbow, wrist 1) of the tool-down solutions of ``point``; pan ignored,
    since the pan range holds every azimuth."""
    low, high = np.asarray(cfg.allowable_low)[1:4], np.asarray(cfg.allowable_high)[1:4]
    arm = kinematics.reach_down_ik(point)[:, 1:4]
    return arm[np.all((arm >= low) & (arm <= high), axis=1)], low, high


def test_default_ranges_leave_one_tool_down_branch_with_margin():
    """The default lift bound (-2.3) keeps exactly one solution per target, >= 0.2 rad inside
    every bound; the lift's full half-turn [-pi, 0] would admit a second, leaning-over branch
    for many targets (the one the learner got stuck in)."""
    cfg = EnvConfig()
    points = np.asarray(targets.sample_workspace_points(jax.random.PRNGKey(3), cfg, (3000,)),
                        np.float64)
    wide = cfg.replace(allowable_low=(cfg.allowable_low[0], -np.pi, *cfg.allowable_low[2:]))
    second_branch = 0
    for point in points:
        arm, low, high = _arm_branches(cfg, point)
        assert len(arm) == 1, (point, arm)
        assert np.min(np.minimum(arm[0] - low, high - arm[0])) > 0.2, (point, arm)
        second_branch += len(_arm_branches(wide, point)[0]) == 2
    assert second_branch > 0.2 * len(points), second_branch
    # No azimuth needs the pan near an end of its range: the wrapped pan is within pi.
    assert cfg.allowable_low[0] <= -1.5 * np.pi + 1e-9 and cfg.allowable_high[0] >= 1.5 * np.pi


def test_task_sites_equal_the_dh_model_in_numpy_and_jax():
    """task_sites (the env's traced kinematics) against dh_frames / forward_kinematics."""
    import jax
    import jax.numpy as jnp
    rng = np.random.default_rng(7)
    traced = jax.jit(lambda q: kinematics.task_sites(q, jnp))
    for q in rng.uniform(-np.pi, np.pi, (8, 6)):
        tool = kinematics.forward_kinematics(q)
        want = (kinematics.elbow_position(q), kinematics.wrist_2_position(q), tool[:3, 3],
                tool[:3, :3])
        for got, ref in zip(kinematics.task_sites(q), want, strict=True):
            np.testing.assert_allclose(got, ref, atol=1e-12)
        for got, ref in zip(traced(jnp.asarray(q, jnp.float32)), want, strict=True):
            np.testing.assert_allclose(np.asarray(got), ref, atol=2e-6)   # float32
