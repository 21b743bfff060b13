"""Joint-space motion planning for the UR5 with OMPL 2.0.1, collision-checked in C MuJoCo.

One query: a start configuration (6,), a set of goal configurations (IK solutions of the
target pose), and ``PlannerConfig``. The planner may finish at any goal (``GoalStates``, as
MoveIt's pose goals do through IK sampling). Only an exact solution counts: OMPL returns an
approximate path (``bool(status)`` True) when it runs out of time, and that is a failure here.

Pitfalls of OMPL 2.0.1's nanobind bindings that this module works around:
the validity callback must return a Python ``bool``; the default edge-checking resolution
(1% of the space's extent, ~0.3 rad) lets colliding edges through, so the resolution is set
in radians; out-of-bounds states are not rejected by OMPL, so goals are filtered by the caller.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from mjx_ur5.baselines.collision import CollisionChecker

# Every geometric planner of the 2.0.1 bindings that plans a single query to a goal set.
PLANNER_NAMES = ("RRTConnect", "RRT", "RRTstar", "InformedRRTstar", "SORRTstar", "AORRTC",
                 "BITstar", "FMT", "BFMT", "PRM", "PRMstar", "KPIECE1", "BKPIECE1", "LBKPIECE1")
PLANNERS = {name: getattr(og, name) for name in PLANNER_NAMES if hasattr(og, name)}
# PRM and PRMstar add goal states from a helper thread while the main thread grows the roadmap
# under a mutex; with a Python validity callback that deadlocks on the GIL (PRM with a
# GoalStates of 16 states hangs). They add every *start* state on the main thread, though, so for
# them the query is posed in reverse (IK solutions as starts, the start as the one goal) and
# the path is turned round afterwards.
REVERSED_QUERY_PLANNERS = ("PRM", "PRMstar")
SIMPLIFY_ROUNDS = 5
# Planners of the 2.0.1 wheel that misbehave here, for the command line to warn of.
PLANNER_WARNINGS = {
    "AORRTC": "AORRTC returns a zero-length path with status 'Invalid goal' in this OMPL wheel, "
              "even on an empty 2-D problem; every query counts as a planning failure",
    "SORRTstar": "SORRTstar overran a 0.5 s limit by 80 s here when optimising; "
                 "consider --first-solution",
}
# The paper's joint range for the standard method (section 4.2): [-2 pi, 2 pi] on every joint.
PAPER_JOINT_BOUND = 2.0 * math.pi


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Settings of one planning query. Angles in radians, times in seconds."""

    planner: str = "RRTConnect"
    """OMPL geometric planner, one of ``PLANNERS`` (RRTConnect is MoveIt's default)."""
    time_limit: float = 1.0
    """Wall-clock budget of ``solve``; optimising planners (RRTstar, BITstar, PRMstar, ...) use
    all of it unless ``first_solution`` is set. SORRTstar does not honour it when optimising
    (``PLANNER_WARNINGS``)."""
    joint_low: tuple[float, ...] = (-PAPER_JOINT_BOUND,) * 6
    """Lower joint bounds of the planning space (the paper's -2 pi)."""
    joint_high: tuple[float, ...] = (PAPER_JOINT_BOUND,) * 6
    """Upper joint bounds of the planning space (the paper's +2 pi)."""
    resolution: float = 0.01
    """Longest joint-space step (L2, rad) between two checked states of an edge. No point of
    the arm then moves more than ~1.6 cm between checks (a point moves at most the
    root-sum-square of its distances to the six axes, < 1.6 m, times the step); OMPL's
    default would be ~0.3 rad."""
    simplify: bool = True
    """Shorten the path with OMPL's ``PathSimplifier`` (``simplify_path``)."""
    first_solution: bool = False
    """Stop optimising planners at their first exact solution instead of the time limit."""

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"unknown planner {self.planner!r}; bound planners: "
                             f"{', '.join(PLANNERS)}")
        if not self.time_limit > 0:
            raise ValueError(f"time_limit must be > 0 s, got {self.time_limit}")
        if not self.resolution > 0:
            raise ValueError(f"resolution must be > 0 rad, got {self.resolution}")
        if len(self.joint_low) != 6 or len(self.joint_high) != 6:
            raise ValueError("joint_low and joint_high need one value per joint (6)")
        if not all(lo < hi for lo, hi in zip(self.joint_low, self.joint_high, strict=True)):
            raise ValueError("every joint needs joint_low < joint_high")


@dataclasses.dataclass
class PlanResult:
    """Outcome of one query; ``path`` (n, 6) is set only for an exact solution."""

    exact: bool
    status: str             # OMPL's PlannerStatus as text, e.g. "Exact solution"
    path: np.ndarray | None
    plan_time: float        # seconds in solve()
    simplify_time: float    # seconds in simplifySolution()
    raw_length: float       # joint-space length of the unsimplified path (nan if none)
    validity_checks: int    # collision checks made during solve and simplification
    error: str | None = None  # why an exact-looking path was rejected (a planner fault)


def make_state(space: ob.RealVectorStateSpace, q: np.ndarray):
    """A state of ``space`` holding ``q`` (6,), set element-wise: ``space.copyFromReals``
    segfaults in these bindings."""
    state = space.allocState()
    for i, value in enumerate(q):
        state[i] = float(value)
    return state


def path_array(path: og.PathGeometric) -> np.ndarray:
    """The states of an OMPL path as an array (n, 6)."""
    return np.array([[path.getState(k)[i] for i in range(6)]
                     for k in range(path.getStateCount())], dtype=np.float64)


def simplify_path(si: ob.SpaceInformation, path: og.PathGeometric) -> None:
    """Shorten ``path`` in place: OMPL's reduceVertices, partialShortcutPath and
    collapseCloseVertices, repeated until nothing changes (at most SIMPLIFY_ROUNDS).

    Not ``SimpleSetup.simplifySolution()`` (simplifyMax): its goal switching can move the
    path's end to a farther IK solution, which lengthens the path in joint space, and it does
    much more work per path.
    Every shortcut is checked with the space's motion validator, so the result stays valid.
    """
    simplifier = og.PathSimplifier(si)
    for _ in range(SIMPLIFY_ROUNDS):
        changed = simplifier.reduceVertices(path)
        changed |= simplifier.partialShortcutPath(path)
        changed |= simplifier.collapseCloseVertices(path)
        if not changed or path.getStateCount() <= 2:
            break


def make_setup(checker: CollisionChecker, cfg: PlannerConfig) -> og.SimpleSetup:
    """An OMPL ``SimpleSetup`` over the 6 joints within ``cfg``'s bounds, validity from
    ``checker``, edges checked every ``cfg.resolution`` rad, planner ``cfg.planner``."""
    ou.setLogLevel(ou.LOG_NONE)
    space = ob.RealVectorStateSpace(6)
    bounds = ob.RealVectorBounds(6)
    for i, (lo, hi) in enumerate(zip(cfg.joint_low, cfg.joint_high, strict=True)):
        bounds.setLow(i, float(lo))
        bounds.setHigh(i, float(hi))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(checker.state_validity_fn())
    si = setup.getSpaceInformation()
    si.setStateValidityCheckingResolution(cfg.resolution / space.getMaximumExtent())
    setup.setPlanner(PLANNERS[cfg.planner](si))
    return setup


def plan(checker: CollisionChecker, start: np.ndarray, goals: np.ndarray,
         cfg: PlannerConfig) -> PlanResult:
    """Plan from ``start`` (6,) to any of ``goals`` (k, 6) in joint space.

    The caller keeps start and goals inside ``cfg``'s bounds and collision-free (OMPL checks
    validity but not bounds of input states). Returns a ``PlanResult``; ``exact`` is False
    for timeouts, approximate solutions and invalid inputs.
    """
    setup = make_setup(checker, cfg)
    space = setup.getStateSpace()
    si = setup.getSpaceInformation()
    goals = np.asarray(goals, dtype=np.float64).reshape(-1, 6)
    reverse = cfg.planner in REVERSED_QUERY_PLANNERS
    sources, targets = (goals, [start]) if reverse else ([start], goals)
    for q in sources:
        setup.addStartState(make_state(space, q))
    goal_set = ob.GoalStates(si)
    for q in targets:
        goal_set.addState(make_state(space, q))
    setup.setGoal(goal_set)
    if cfg.first_solution:
        # Any exact path satisfies an infinite cost threshold, so optimising planners (PRM
        # included, which polls the objective rather than the termination condition) stop at
        # their first solution.
        objective = ob.PathLengthOptimizationObjective(si)
        objective.setCostThreshold(objective.infiniteCost())
        setup.setOptimizationObjective(objective)
    setup.setup()

    checks_before = checker.num_checks
    t0 = time.perf_counter()
    if cfg.first_solution:
        condition = ob.plannerOrTerminationCondition(
            ob.timedPlannerTerminationCondition(cfg.time_limit),
            ob.exactSolnPlannerTerminationCondition(setup.getProblemDefinition()))
        status = setup.solve(condition)
    else:
        status = setup.solve(cfg.time_limit)
    plan_time = time.perf_counter() - t0
    # bool(status) is True for an approximate path too: only an exact one is a solution.
    exact = bool(setup.haveExactSolutionPath())
    path, raw_length, simplify_time, error = None, math.nan, 0.0, None
    if exact:
        raw_length = setup.getSolutionPath().length()
        if cfg.simplify:
            t1 = time.perf_counter()
            simplify_path(si, setup.getSolutionPath())
            simplify_time = time.perf_counter() - t1
        path = path_array(setup.getSolutionPath())
        if reverse:
            path = path[::-1].copy()
        # AORRTC in the 2.0.1 wheel reports 'Invalid goal' yet leaves an "exact" path of zero
        # length (the goal twice), even on an empty 2-D problem: trust neither alone.
        if status.getStatus() != ob.PlannerStatus.EXACT_SOLUTION:
            error = f"{status.asString()} with an exact path"
        else:
            error = path_error(path, start, goals)
        if error is not None:
            exact, path = False, None
    return PlanResult(exact=exact, status=status.asString(), path=path, plan_time=plan_time,
                      simplify_time=simplify_time, raw_length=raw_length,
                      validity_checks=checker.num_checks - checks_before, error=error)


def path_error(path: np.ndarray, start: np.ndarray, goals: np.ndarray,
               tolerance: float = 1e-9) -> str | None:
    """Why ``path`` (n, 6) is not a motion from ``start`` (6,) to one of ``goals`` (k, 6), or
    None if it is one."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 6)
    if len(path) < 2:
        return f"path of {len(path)} state(s)"
    if np.abs(path[0] - start).max() > tolerance:
        return "path does not begin at the start"
    if np.abs(np.asarray(goals).reshape(-1, 6) - path[-1]).max(axis=1).min() > tolerance:
        return "path does not end at a goal"
    return None
