"""OMPL planning, collision checking and failure classification of the baseline."""

import numpy as np
import pytest

from mjx_ur5.baselines.collision import CollisionChecker, densify
from mjx_ur5.baselines.pipeline import BaselineConfig, OmplBaseline, goal_configurations
from mjx_ur5.baselines.planner import (
    PLANNERS,
    PlannerConfig,
    make_setup,
    make_state,
    path_error,
    plan,
)

HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
DENSE_STEP = 0.001  # rad: 10x finer than the planner's edge resolution


@pytest.fixture(scope="module")
def checker():
    return CollisionChecker()


@pytest.fixture(scope="module")
def baseline():
    return OmplBaseline()


def _target_queries(checker, n, seed):
    """Starts near home (as the env's) and workspace targets, with their valid IK goals."""
    rng = np.random.default_rng(seed)
    cfg = PlannerConfig()
    queries = []
    while len(queries) < n:
        start = HOME + np.r_[rng.uniform(-0.3, 0.3, 4), 0.0, 0.0]
        radius, azimuth = np.sqrt(rng.uniform(0.3**2, 0.75**2)), rng.uniform(-np.pi, np.pi)
        target = np.array([radius * np.cos(azimuth), radius * np.sin(azimuth),
                           rng.uniform(0.02, 0.4)])
        goals, _ = goal_configurations(checker, target, start, cfg, wrist_3=0.0)
        if len(goals):
            queries.append((start, goals))
    return queries


def test_scene_collisions(checker):
    assert checker.is_valid(HOME)
    # Shoulder lift +pi/2 swings the straight arm down through the table top.
    down = np.array([0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0])
    assert not checker.is_valid(down)
    assert any("table" in pair for pair in checker.contacts(down))
    # Elbow folded back onto the upper arm: self-collision, nothing to do with the table.
    folded = np.array([0.0, -np.pi / 2, 3.0, 0.0, -np.pi / 2, 0.0])
    pairs = checker.contacts(folded)
    assert pairs and not any("table" in p or "floor" in p for p in pairs)


def _table_dip_edge():
    """Two valid configurations whose straight edge dips the suction cup 5 mm into the table.

    With the tool pointing down (wrist 2 at -pi/2) the tip hangs from the horizontal wrist-1
    axis on a lever of d5 across and d6 + 0.1 down. Swinging wrist 1 by the lever's angle puts
    the tip at its lowest, 5 mm under the table top (the edge's midpoint); +-0.5 rad from there
    lifts it 2.5 cm, clear of the table.
    """
    from mjx_ur5.baselines.ik import reach_down_solutions
    from mjx_ur5.kinematics import DH_D, GRIPPER_LENGTH, forward_kinematics

    lever = np.hypot(DH_D[4], DH_D[5] + GRIPPER_LENGTH)
    lever_angle = np.arctan2(DH_D[4], DH_D[5] + GRIPPER_LENGTH)
    down_depth = lever - (DH_D[5] + GRIPPER_LENGTH)   # how much lower the lowest swing is
    solutions = reach_down_solutions(np.array([0.45, 0.1, down_depth - 0.005]))
    q = next(s for s in solutions if abs(s[4] + np.pi / 2) < 1e-9 and -np.pi < s[1] < 0)
    swing = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    mid = min((q + sign * lever_angle * swing for sign in (1.0, -1.0)),
              key=lambda c: forward_kinematics(c)[2, 3])
    np.testing.assert_allclose(forward_kinematics(mid)[2, 3], -0.005, atol=1e-9)
    return mid - 0.5 * swing, mid, mid + 0.5 * swing


def test_dense_recheck_and_edge_resolution_catch_a_thin_collision(checker):
    a, mid, b = _table_dip_edge()
    assert checker.is_valid(a) and checker.is_valid(b) and not checker.is_valid(mid)
    # The dense re-check used below can fail...
    assert checker.first_collision(densify(np.array([a, b]), DENSE_STEP)) is not None
    # ... and OMPL's edge check at our resolution sees the dip; one too coarse to look inside
    # the 1 rad edge (it checks the end states only) does not.
    for resolution, expected in ((PlannerConfig().resolution, False), (1.5, True)):
        setup = make_setup(checker, PlannerConfig(resolution=resolution))
        space, si = setup.getStateSpace(), setup.getSpaceInformation()
        si.setup()
        assert si.checkMotion(make_state(space, a), make_state(space, b)) is expected


def test_free_space_queries_solve_and_pass_dense_recheck(checker):
    for start, goals in _target_queries(checker, 8, seed=0):
        result = plan(checker, start, goals, PlannerConfig(time_limit=2.0))
        assert result.exact, result.status
        path = result.path
        np.testing.assert_allclose(path[0], start, atol=1e-12)
        assert np.abs(goals - path[-1]).max(axis=1).min() < 1e-9  # ends on a goal
        assert np.all(np.abs(path) <= 2 * np.pi)
        assert checker.first_collision(densify(path, DENSE_STEP)) is None


@pytest.mark.parametrize("name", ["RRTstar", "BITstar", "PRM", "PRMstar", "KPIECE1"])
def test_other_planners_can_be_selected(checker, name):
    start, goals = _target_queries(checker, 1, seed=3)[0]
    # Each stops at its first exact solution; the limit is only a ceiling. KPIECE1 took up
    # to 0.62 s on this query over 60 tries on the project's 2-core host (on a slow day) and
    # missed a 0.3-s limit on CI, so the ceiling sits far above any planner's tail.
    result = plan(checker, start, goals, PlannerConfig(planner=name, time_limit=10.0,
                                                        first_solution=True))
    assert result.exact, result.status
    assert checker.first_collision(densify(result.path, DENSE_STEP)) is None


def test_malformed_exact_paths_are_rejected(checker):
    start, goals = _target_queries(checker, 1, seed=3)[0]
    assert path_error(np.array([start, goals[0]]), start, goals) is None
    assert "begin" in path_error(np.array([goals[0], goals[0]]), start, goals)
    assert "end" in path_error(np.array([start, start + 0.1]), start, goals)
    assert "1 state" in path_error(start[None], start, goals)
    # AORRTC of the 2.0.1 wheel leaves an "exact" zero-length path; whatever it returns, only
    # a path from the start to a goal may count.
    result = plan(checker, start, goals, PlannerConfig(planner="AORRTC", time_limit=0.3))
    if result.exact:
        assert path_error(result.path, start, goals) is None
    else:
        assert result.path is None and result.error


def test_unknown_planner_is_rejected():
    with pytest.raises(ValueError, match="unknown planner"):
        PlannerConfig(planner="RRTConect")
    assert "RRTConnect" in PLANNERS and "BITstar" in PLANNERS
    with pytest.raises(ValueError, match="time_limit"):
        PlannerConfig(time_limit=0.0)


class WalledGoalChecker(CollisionChecker):
    """The scene plus a shell of invalid states around each of ``centres`` (k, 6): the goals
    stay valid but cannot be reached, so a planner can only return an approximate path."""

    def __init__(self, centres, inner=0.05, outer=0.6):
        super().__init__()
        self.centres, self.inner, self.outer = np.atleast_2d(centres), inner, outer

    def _walled(self, q) -> bool:
        gap = np.abs(np.asarray(q) - self.centres).max(axis=1)
        return bool(np.any((self.inner < gap) & (gap < self.outer)))

    def is_valid(self, q) -> bool:
        return super().is_valid(q) and not self._walled(q)

    def state_validity_fn(self):
        scene = super().state_validity_fn()
        return lambda state: bool(scene(state) and not self._walled([state[i] for i in range(6)]))


@pytest.mark.parametrize("name", ["RRTConnect", "RRT"])
def test_approximate_solutions_are_failures(name):
    goal = HOME + np.array([1.5, 0.3, -0.3, 0.2, 0.0, 0.0])
    walled = WalledGoalChecker(goal)
    assert walled.is_valid(goal) and walled.is_valid(HOME)
    result = plan(walled, HOME, goal[None], PlannerConfig(planner=name, time_limit=0.2))
    # OMPL hands back a path and a truthy status, but it is only approximate.
    assert result.status == "Approximate solution"
    assert not result.exact and result.path is None


def test_episode_with_walled_goals_is_a_planning_timeout(baseline):
    target, start = np.array([0.45, 0.1, 0.15]), HOME.copy()
    goals, _ = goal_configurations(baseline.checker, target, start, PlannerConfig(), 0.0)
    walled = OmplBaseline()
    walled.checker = WalledGoalChecker(goals, inner=0.02, outer=0.3)
    row = walled.run_episode(start, target, PlannerConfig(time_limit=0.2))
    assert row["failure"] == "planning_timeout" and not row["success"]
    assert row["failure_detail"] == "Approximate solution"
    assert row["plan_time"] >= 0.2


def test_goal_below_the_table_is_a_collision_failure(baseline):
    start = HOME.copy()
    target = np.array([0.45, 0.1, -0.05])   # 5 cm under the table top
    raw, counts = goal_configurations(baseline.checker, target, start, PlannerConfig(), 0.0)
    assert counts["in_bounds"] > 0 and counts["valid"] == 0   # reachable, but inside the table
    row = baseline.run_episode(start, target, PlannerConfig(time_limit=0.2))
    assert not row["success"]
    assert row["failure"] == "collision" and row["failure_detail"] == "goal_in_collision"
    assert row["plan_time"] is None   # never planned


def test_out_of_reach_target_is_no_ik(baseline):
    row = baseline.run_episode(HOME, np.array([1.3, 0.0, 0.1]), PlannerConfig())
    assert row["failure"] == "no_ik" and row["failure_detail"] == "unreachable"
    # In reach, but the joint bounds leave no copy of the solutions' angles.
    tight = PlannerConfig(joint_low=(-0.1,) * 6, joint_high=(0.1,) * 6)
    row = baseline.run_episode(np.zeros(6), np.array([0.45, 0.1, 0.15]), tight)
    assert row["failure"] == "no_ik" and row["failure_detail"] == "out_of_bounds"


def test_reachable_episode_succeeds_with_metrics(baseline):
    start = HOME + np.array([0.1, -0.2, 0.1, 0.05, 0.0, 0.0])
    target = np.array([0.35, -0.3, 0.2])
    for selection in ("all", "nearest"):
        baseline.cfg = BaselineConfig(goal_selection=selection)
        row = baseline.run_episode(start, target, PlannerConfig())
        assert row["success"] and row["success_untimed"] and row["failure"] is None
        assert 0 < row["time_to_arrival"] <= 2.0
        assert row["final_distance"] < 0.02
        assert row["jerk_rms"] > 0 and row["ee_path_length"] > 0.1
        assert row["executed_collision"] is False
    baseline.cfg = BaselineConfig()
