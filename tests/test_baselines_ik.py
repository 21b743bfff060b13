"""Closed-form UR5 IK of the OMPL baseline against the DH forward kinematics."""

import numpy as np
import pytest

from mjx_ur5.baselines import ik
from mjx_ur5.kinematics import forward_kinematics, reach_down_ik


def _angle_gap(a, b):
    return np.abs(ik.wrap_angle(np.asarray(a) - np.asarray(b)))


def test_round_trip_on_random_reachable_poses():
    rng = np.random.default_rng(0)
    eights = 0
    for _ in range(300):
        q = rng.uniform(-np.pi, np.pi, 6)
        pose = forward_kinematics(q)
        solutions = ik.tool_ik(pose)
        assert len(solutions) in (2, 4, 6, 8)
        eights += len(solutions) == 8
        for s in solutions:
            assert np.abs(forward_kinematics(s) - pose).max() < 1e-6
        # The configuration that made the pose is one of the solutions.
        assert _angle_gap(solutions, q).max(axis=1).min() < 1e-6
    assert eights > 200  # most random poses are generic (all 8 branches in reach)


def test_generic_down_pose_has_eight_distinct_solutions():
    target = np.array([0.4, 0.2, 0.1])
    for yaw in (0.3, -2.0):
        pose = ik.down_pose(target, yaw)
        solutions = ik.tool_ik(pose)
        assert solutions.shape == (8, 6)
        gaps = _angle_gap(solutions[:, None], solutions[None]).max(axis=2)
        assert np.all(gaps[~np.eye(8, dtype=bool)] > 1e-3)
        for s in solutions:
            tool = forward_kinematics(s)
            np.testing.assert_allclose(tool[:3, 3], target, atol=1e-9)
            np.testing.assert_allclose(tool[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
            np.testing.assert_allclose(tool[:3, 0], [np.cos(yaw), np.sin(yaw), 0.0], atol=1e-9)


@pytest.mark.parametrize("wrist_3", [0.0, 1.0])
def test_reach_down_solutions_hold_wrist_3(wrist_3):
    rng = np.random.default_rng(2)
    for _ in range(50):
        radius, azimuth = np.sqrt(rng.uniform(0.3**2, 0.75**2)), rng.uniform(-np.pi, np.pi)
        target = np.array([radius * np.cos(azimuth), radius * np.sin(azimuth),
                           rng.uniform(0.05, 0.4)])
        solutions = ik.reach_down_solutions(target, wrist_3=wrist_3)
        assert len(solutions) in (4, 8)   # far targets lose the over-the-shoulder branches
        assert np.all(solutions[:, 5] == wrist_3)
        for s in solutions:
            tool = forward_kinematics(s)
            assert np.abs(tool[:3, 3] - target).max() < 1e-9
            assert np.abs(tool[:3, 2] - [0.0, 0.0, -1.0]).max() < 1e-9


def test_reach_down_solutions_contain_the_env_wrist_pose():
    # reach_down_ik is the env's 4-joint solution family (wrist 2 = -pi/2, wrist 3 = 0).
    for target in ([0.4, 0.2, 0.1], [-0.3, -0.5, 0.35], [0.05, 0.7, 0.05]):
        ours = ik.reach_down_solutions(np.array(target), wrist_3=0.0)
        theirs = reach_down_ik(np.array(target))
        assert len(theirs) > 0
        for q in theirs:
            assert _angle_gap(ours, q).max(axis=1).min() < 1e-9


def test_unreachable_pose_has_no_solution():
    assert ik.reach_down_solutions(np.array([1.5, 0.0, 0.2])).shape == (0, 6)
    # Inside the shoulder's offset cylinder (radius d4 about the base axis).
    assert ik.tool_ik(ik.down_pose(np.array([0.0, 0.0, 0.5]), 0.0)).shape == (0, 6)


def test_nearest_equivalent_picks_closest_copy_within_bounds():
    bound = 2 * np.pi
    low, high = -bound * np.ones(6), bound * np.ones(6)
    q = np.array([3.0, -3.0, 0.5, 1.0, -1.0, 2.0])
    reference = np.array([-3.0, 3.0, 0.0, 0.0, 0.0, -4.0])
    out = ik.nearest_equivalent(q, reference, low, high)
    np.testing.assert_allclose(out, [3.0 - 2 * np.pi, -3.0 + 2 * np.pi, 0.5, 1.0, -1.0,
                                     2.0 - 2 * np.pi])
    assert np.all(_angle_gap(out, q) < 1e-12)
    # Bounds narrower than the angle's copies: no solution.
    assert ik.nearest_equivalent(q, reference, np.r_[-2.0, low[1:]], np.r_[2.0, high[1:]]) is None


@pytest.mark.parametrize("bound", [np.pi, 1.5 * np.pi, 2 * np.pi])
def test_nearest_equivalent_respects_bounds(bound):
    rng = np.random.default_rng(1)
    low, high = -bound * np.ones(6), bound * np.ones(6)
    for _ in range(50):
        q, reference = rng.uniform(-np.pi, np.pi, 6), rng.uniform(-bound, bound, 6)
        out = ik.nearest_equivalent(q, reference, low, high)
        assert out is not None and np.all((out >= low) & (out <= high))


def test_same_turn_joint_keeps_to_the_reference_side_of_pi():
    # Elbow at 1.8 and a solution at -2.19: the nearest copy, 4.09, lies across +pi, which the
    # elbow cannot pass (forearm into upper arm); same_turn keeps -2.19 (through 0).
    bound = 2 * np.pi * np.ones(6)
    q = np.array([0.0, 0.0, -2.19, 0.0, 0.0, 0.0])
    reference = np.array([0.0, 0.0, 1.8, 0.0, 0.0, 0.0])
    assert ik.nearest_equivalent(q, reference, -bound, bound)[2] == pytest.approx(-2.19 + 2 * np.pi)
    assert ik.nearest_equivalent(q, reference, -bound, bound, same_turn=(2,))[2] == -2.19
    # A reference one turn up moves the window with it.
    reference[2] = 1.8 + 2 * np.pi - 0.5
    out = ik.nearest_equivalent(q, reference, -bound, 2 * bound, same_turn=(2,))
    assert out[2] == pytest.approx(-2.19 + 2 * np.pi)
