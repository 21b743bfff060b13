"""The OMPL baseline on one held-out episode: IK goal, plan, time, execute, score.

Failure causes, checked in this order (the first that applies names the failure):

  no_ik             the target pose (tip at the target, pointing down) has no IK solution,
                    or none inside the planner's joint bounds
  collision         every in-bounds IK solution collides (e.g. a target below the table top,
                    or inside an obstacle: 'goal_in_collision'), or the start does
                    ('start_in_collision'); or the executed motion touches an obstacle, the
                    table or floor, or the arm itself in the dense re-check of every physics
                    substep before the episode ends ('executed_obstacle', 'executed_table',
                    'executed_self'), which ends the episode as a failure, as in the env
  planning_timeout  no exact path within the time limit (approximate paths count as this, and
                    so does a planner's malformed "exact" path; the detail says which)
  execution_miss    a path was found and run, but the tip never came within arrive_threshold
                    within the env's episode_length (detail: 'late' if it arrives later)

Obstacle scenes: ``run_episode`` takes the episode's boxes (``held_out_episodes``'s
'obstacles') and places them in both collision checkers first. The planner's checker keeps
``planning_margin`` from obstacles, table and floor; the re-check of the executed motion
counts contacts (touching) only, so the margin is the slack the servos' tracking lag uses.
The re-check also gives each executed episode its least clearance to obstacles, table and
floor ('min_clearance') and to obstacles alone ('min_obstacle_clearance'), read up to
CLEARANCE_RANGE, up to the episode's end.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from mjx_ur5.baselines import ik
from mjx_ur5.baselines.collision import CollisionChecker
from mjx_ur5.baselines.execute import ExecutionConfig, Executor, Rollout, time_parameterise
from mjx_ur5.baselines.planner import PlannerConfig, plan
from mjx_ur5.env.config import ARM_JOINTS, EnvConfig
from mjx_ur5.env.reach import load_model
from mjx_ur5.evaluation import metrics

# The elbow cannot pass through +-pi (self-collision), so its goal copy stays on the start's turn.
ELBOW = 2
FAILURE_CAUSES = ("no_ik", "collision", "planning_timeout", "execution_miss")
GOAL_SELECTIONS = ("all", "nearest")
# How far the re-check measures the executed motion's clearance (m); farther reads as this.
CLEARANCE_RANGE = 0.1


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """What the baseline is judged on and how it turns a target into goals and motion."""

    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    """The RL task: physics, control rate, episode length, arrival threshold, ranges."""
    execution: ExecutionConfig = dataclasses.field(default_factory=ExecutionConfig)
    goal_selection: str = "all"
    """'all': every valid IK solution is a goal, nearest first, and the planner reaches
    whichever it connects first (MoveIt's pose goals); 'nearest': only the one with the
    smallest largest joint move from the start, i.e. the fastest to execute."""
    planning_margin: float | None = None
    """Distance (m) the planned configurations keep from obstacles, table and floor (C MuJoCo
    contact margin). None: the env's ``collision_margin`` in obstacle scenes (the distance
    below which the env calls a pose a collision), 0 in free space (contact only)."""

    def __post_init__(self) -> None:
        if self.goal_selection not in GOAL_SELECTIONS:
            raise ValueError(f"goal_selection must be one of {GOAL_SELECTIONS}, "
                             f"got {self.goal_selection!r}")
        if self.planning_margin is not None and not self.planning_margin >= 0:
            raise ValueError(f"planning_margin must be >= 0 m, got {self.planning_margin}")


def planning_margin(cfg: BaselineConfig, has_obstacles: bool) -> float:
    """``cfg.planning_margin`` with its default resolved for a scene with or without
    obstacles."""
    if cfg.planning_margin is not None:
        return float(cfg.planning_margin)
    return float(cfg.env.collision_margin) if has_obstacles else 0.0


def goal_configurations(checker: CollisionChecker, target: np.ndarray, start_q: np.ndarray,
                        planner_cfg: PlannerConfig, wrist_3: float) -> tuple[np.ndarray, dict]:
    """Collision-free, in-bounds IK solutions (k, 6) for the tip at ``target`` pointing down.

    Each solution is taken in its 2 pi-equivalent nearest to ``start_q`` within the bounds,
    except the elbow, which keeps to the start's side of +-pi (``ik.nearest_equivalent``).
    Wrist 3 stays at ``wrist_3``, as the yaw about the vertical is free (see ``ik``).
    Sorted by the largest joint move from ``start_q``, smallest first. Also returns counts
    {'ik': raw solutions, 'in_bounds': ..., 'valid': collision-free}.
    """
    raw = ik.reach_down_solutions(target, wrist_3=wrist_3)
    in_bounds = [ik.nearest_equivalent(q, start_q, planner_cfg.joint_low, planner_cfg.joint_high,
                                       same_turn=(ELBOW,)) for q in raw]
    in_bounds = [q for q in in_bounds if q is not None]
    valid = np.array([q for q in in_bounds if checker.is_valid(q)]).reshape(-1, 6)
    counts = {"ik": len(raw), "in_bounds": len(in_bounds), "valid": len(valid)}
    # Nearest first, as an IK seeded with the start returns them. RRTConnect roots its goal
    # tree at the first goal and adds the others only as that tree grows, so a first goal in
    # an isolated pocket (e.g. shoulder lift wrapped past -pi) can use up the time limit.
    order = np.argsort(_largest_move(valid, start_q), kind="stable")
    return valid[order], counts


def _largest_move(goals: np.ndarray, start_q: np.ndarray) -> np.ndarray:
    return np.max(np.abs(goals - start_q), axis=1)


class OmplBaseline:
    """Everything one worker needs: collision scene, physics model, configs.

    ``checker`` is the planner's collision checker (``planning_margin``), ``recheck`` the
    dense re-check's (contact only, clearance measured up to CLEARANCE_RANGE). After each
    episode ``last_path`` (n, 6) and ``last_rollout`` hold the planned path and the executed
    motion (None where the episode stopped before them), for inspection.
    """

    def __init__(self, cfg: BaselineConfig | None = None):
        self.cfg = cfg = cfg or BaselineConfig()
        self.recheck = CollisionChecker(cfg.env, clearance_range=CLEARANCE_RANGE)
        self.planning_margin = planning_margin(cfg, self.recheck.obstacles.any)
        self.checker = CollisionChecker(cfg.env, margin=self.planning_margin)
        self.executor = Executor(cfg.env, load_model(cfg.env), self.recheck)
        held = dict(zip(cfg.env.held_joints, cfg.env.held_positions, strict=True))
        self.wrist_3 = float(held.get("wrist_3", 0.0))
        self.actuated_index = np.array([ARM_JOINTS.index(n) for n in cfg.env.actuated_joints])
        self.last_path: np.ndarray | None = None
        self.last_rollout: Rollout | None = None

    @property
    def has_obstacles(self) -> bool:
        """Whether the scene has obstacles (``env.has_obstacles`` of the same scene)."""
        return self.recheck.obstacles.any

    def set_obstacles(self, boxes: np.ndarray | None) -> None:
        """Place an episode's boxes (K, 7) in the planner's and the re-check's scene."""
        self.checker.set_obstacles(boxes)
        self.recheck.set_obstacles(boxes)

    def run_episode(self, start_q: np.ndarray, target: np.ndarray,
                    planner_cfg: PlannerConfig, obstacles: np.ndarray | None = None) -> dict:
        """Plan and execute one episode; a flat dict of results (JSON-ready, see
        FAILURE_CAUSES). ``obstacles`` (K, 7): the episode's boxes in an obstacle scene."""
        env = self.cfg.env
        self.last_path = self.last_rollout = None
        if self.has_obstacles or obstacles is not None:
            self.set_obstacles(obstacles)
        start_q = np.asarray(start_q, dtype=np.float64)
        target = np.asarray(target, dtype=np.float64)
        row = _empty_row()
        t0 = time.perf_counter()
        goals, counts = goal_configurations(self.checker, target, start_q, planner_cfg,
                                            self.wrist_3)
        row["ik_time"] = row["query_time"] = time.perf_counter() - t0
        row.update(num_ik=counts["ik"], num_ik_in_bounds=counts["in_bounds"],
                   num_goals=counts["valid"])
        if counts["in_bounds"] == 0:
            return _failed(row, "no_ik", "unreachable" if counts["ik"] == 0 else "out_of_bounds")
        if not self.checker.is_valid(start_q):
            return _failed(row, "collision", "start_in_collision")
        if counts["valid"] == 0:
            return _failed(row, "collision", "goal_in_collision")
        if self.cfg.goal_selection == "nearest":
            goals = goals[:1]

        result = plan(self.checker, start_q, goals, planner_cfg)
        row.update(plan_status=result.status, plan_time=result.plan_time,
                   simplify_time=result.simplify_time, validity_checks=result.validity_checks,
                   query_time=row["ik_time"] + result.plan_time + result.simplify_time)
        if not result.exact:
            return _failed(row, "planning_timeout", result.error or result.status)
        path = self.last_path = result.path
        trajectory = time_parameterise(path, self.cfg.execution)
        row.update(path_waypoints=len(path), raw_joint_path_length=result.raw_length,
                   joint_path_length=float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()),
                   largest_joint_move=float(_largest_move(path[-1:], start_q)[0]),
                   trajectory_duration=trajectory.duration, goal_q=path[-1].tolist())

        max_steps = self.executor.untimed_steps(trajectory, self.cfg.execution.settle_time)
        rollout = self.last_rollout = self.executor.run(trajectory, start_q, target, max_steps)
        arrival, pose = rollout.arrival_step, rollout.pose_step
        # The episode the env would run: up to success under its rule, at most episode_length,
        # and up to the first colliding step, which fails whatever else it reached.
        ends = pose if env.success_rule == "pose" else arrival
        end = min(ends if ends is not None else env.episode_length, env.episode_length)
        hit = rollout.collision_step
        collided = hit is not None and hit <= end
        before_hit = lambda step: step is not None and (hit is None or step < hit)
        success = before_hit(arrival) and arrival <= env.episode_length
        pose_success = before_hit(pose) and pose <= env.episode_length
        if collided:
            end = hit
        q, ee = rollout.q[: end + 1], rollout.end_effector[: end + 1]
        # eval.py's definition is over the actuated joints (the RL method holds the wrists);
        # the planner moves all six, so the whole-arm figure is kept too.
        jerk_rms, jerk_max = metrics.jerk_stats(q[:, self.actuated_index], env.control_dt)
        jerk_rms_all, jerk_max_all = metrics.jerk_stats(q, env.control_dt)
        excess_max, excess_steps = metrics.limit_excess(
            q[1:, self.actuated_index], np.array(env.allowable_low), np.array(env.allowable_high))
        row.update(
            success=success,
            pose_success=pose_success,
            success_untimed=before_hit(arrival),
            pose_success_untimed=before_hit(pose),
            arrival_orientation_error=(float(rollout.orientation_error[arrival])
                                       if arrival is not None else None),
            time_to_arrival=arrival * env.control_dt if success else None,
            time_to_arrival_untimed=arrival * env.control_dt if before_hit(arrival) else None,
            final_distance=float(rollout.distance[min(end, len(rollout.distance) - 1)]),
            jerk_rms=jerk_rms, jerk_max=jerk_max,
            jerk_rms_all_joints=jerk_rms_all, jerk_max_all_joints=jerk_max_all,
            limit_excess_max=excess_max, limit_excess_steps=excess_steps,
            ee_path_length=metrics.path_length(ee),
            min_clearance=float(np.min(rollout.clearance[: end + 1])),
            min_obstacle_clearance=(float(np.min(rollout.obstacle_clearance[: end + 1]))
                                    if self.has_obstacles else None),
            executed_collision=bool(collided),
            collision_step=hit if collided else None,
            executed_contact=(list(rollout.collision_contact)
                              if collided and rollout.collision_contact else None),
        )
        if collided:
            return _failed(row, "collision", "executed_" + rollout.collision_kind
                           if rollout.collision_kind else "executed")
        if not (pose_success if env.success_rule == "pose" else success):
            if success:
                detail = "tilted"  # arrived in time, never with the tool down in time
            else:
                detail = "late" if arrival is not None else "no_arrival"
            return _failed(row, "execution_miss", detail)
        return row


def _empty_row() -> dict:
    keys = ("ik_time", "num_ik", "num_ik_in_bounds", "num_goals", "plan_status", "plan_time",
            "simplify_time", "validity_checks", "path_waypoints", "raw_joint_path_length",
            "joint_path_length", "largest_joint_move", "trajectory_duration", "goal_q",
            "time_to_arrival", "time_to_arrival_untimed", "final_distance", "jerk_rms",
            "jerk_max", "jerk_rms_all_joints", "jerk_max_all_joints", "limit_excess_max",
            "limit_excess_steps", "ee_path_length", "executed_collision", "query_time",
            "collision_step", "executed_contact", "min_clearance", "min_obstacle_clearance")
    row = dict.fromkeys(keys)
    row.update(success=False, pose_success=False, success_untimed=False,
               pose_success_untimed=False, arrival_orientation_error=None, failure=None,
               failure_detail=None)
    return row


def _failed(row: dict, cause: str, detail: str) -> dict:
    row.update(failure=cause, failure_detail=detail)
    return row


