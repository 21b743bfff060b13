"""Time-parameterise a planned joint path and run it on the reach env's physics in C MuJoCo.

The path (a polyline in joint space, as ``simplifySolution`` returns it) is timed segment by
segment, rest to rest: along each straight segment a trapezoidal velocity profile whose
fastest joint respects ``max_velocity`` and ``max_acceleration`` (the other joints move in
proportion, so the segment stays straight). Stopping at interior waypoints is slower than a
blended profile but never leaves the collision-checked polyline; simplified paths here are
mostly a single segment.

Execution mirrors ``UR5Reach.step``: every ``control_dt`` the six position servos get the
trajectory's position at the end of that control step, then ``physics_substeps`` MuJoCo steps
of ``load_model(cfg)`` (same actuators, gains and timestep as the RL env), then kinematics,
then the arrival test ``|ee - target| < arrive_threshold``. The arm's state after every
physics substep (2 ms, at most ~1 cm of tip motion at the servos' top speed) is checked for
contacts by the executor's ``CollisionChecker``, the dense re-check: the env checks its
clearance at the same substeps, and the first colliding one ends its episode as a failure.
The same pass measures the arm's clearance to obstacles, table and floor (up to the
checker's ``clearance_range``); each control step keeps the least of its substeps.
Unlike the env, no hard stop
clamps the joints to the RL method's allowable ranges: the planner's range is the paper's
[-2 pi, 2 pi], and how far the motion leaves the allowable ranges is what is measured.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from mjx_ur5.baselines.collision import CollisionChecker
from mjx_ur5.env.config import ARM_JOINTS, EnvConfig
from mjx_ur5.env.success import success_flags, tool_axis_error

# Acceleration bound of Universal Robots' MoveIt configuration (ur_moveit_config's
# joint_limits.yaml, "chosen conservatively"): 10 rad/s^2 on the big joints.
UR_MAX_ACCELERATION = 10.0


@dataclasses.dataclass(frozen=True)
class ExecutionConfig:
    """Limits of the time parameterisation and length of the untimed run."""

    max_velocity: float = math.pi
    """Joint speed limit, rad/s (the UR5's 180 deg/s = the env's max_joint_speed)."""
    max_acceleration: float = UR_MAX_ACCELERATION
    """Joint acceleration limit, rad/s^2."""
    settle_time: float = 1.0
    """Seconds simulated after the trajectory ends, for the success with no time limit."""

    def __post_init__(self) -> None:
        for name in ("max_velocity", "max_acceleration"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.settle_time < 0:
            raise ValueError(f"settle_time must be >= 0, got {self.settle_time}")


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Rest-to-rest timing of a joint polyline: waypoint ``i`` is reached at ``times[i]``."""

    waypoints: np.ndarray  # (n, 6) joint angles, rad
    times: np.ndarray      # (n,) arrival time at each waypoint, s; times[0] = 0
    max_velocity: float
    max_acceleration: float

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def position(self, t: float) -> np.ndarray:
        """Joint angles (6,) at time ``t`` (clamped to [0, duration])."""
        if t >= self.times[-1]:
            return self.waypoints[-1].copy()
        i = max(0, int(np.searchsorted(self.times, t, side="right")) - 1)
        a, b = self.waypoints[i], self.waypoints[i + 1]
        u = _trapezoid_fraction(t - self.times[i], float(np.max(np.abs(b - a))),
                                self.max_velocity, self.max_acceleration)
        return a + u * (b - a)


def _segment_time(distance: float, v: float, a: float) -> float:
    """Duration of a rest-to-rest trapezoid (or triangle) over ``distance``."""
    if distance <= v * v / a:
        return 2.0 * math.sqrt(distance / a)
    return distance / v + v / a


def _trapezoid_fraction(t: float, distance: float, v: float, a: float) -> float:
    """Fraction in [0, 1] of ``distance`` covered after time ``t`` of the profile."""
    if distance <= 0.0:
        return 1.0
    total = _segment_time(distance, v, a)
    peak = min(v, math.sqrt(distance * a))   # top speed reached
    ramp = peak / a
    t = min(max(t, 0.0), total)
    if t < ramp:
        s = 0.5 * a * t * t
    elif t <= total - ramp:
        s = 0.5 * a * ramp * ramp + peak * (t - ramp)
    else:
        s = distance - 0.5 * a * (total - t) ** 2
    return min(max(s / distance, 0.0), 1.0)


def time_parameterise(path: np.ndarray, cfg: ExecutionConfig) -> Trajectory:
    """Time a joint polyline ``path`` (n, 6), n >= 1, within ``cfg``'s joint limits."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 6)
    largest_moves = np.max(np.abs(np.diff(path, axis=0)), axis=1)
    durations = [_segment_time(float(d), cfg.max_velocity, cfg.max_acceleration)
                 for d in largest_moves]
    times = np.concatenate([[0.0], np.cumsum(durations)])
    return Trajectory(path, times, cfg.max_velocity, cfg.max_acceleration)


@dataclasses.dataclass
class Rollout:
    """One executed motion, sampled after every control step (index 0 = start)."""

    q: np.ndarray             # (k + 1, 6) arm joint angles
    end_effector: np.ndarray  # (k + 1, 3) suction-tip position
    distance: np.ndarray      # (k + 1,) distance to the target
    orientation_error: np.ndarray  # (k + 1,) |o_e - o_d| of the tool axis
    arrival_step: int | None  # first control step (1-based) with distance < arrive_threshold
    pose_step: int | None     # first control step arrived with the tool within o_th of down
    collision_step: int | None  # first control step with a colliding substep state
    collision_contact: tuple[str, str] | None = None  # a geom pair touching at that substep
    collision_kind: str | None = None  # 'obstacle', 'table' or 'self' (``contact_kind``)
    clearance: np.ndarray | None = None  # (k + 1,) least clearance to obstacles, table, floor
    obstacle_clearance: np.ndarray | None = None  # (k + 1,) least clearance to obstacles


class Executor:
    """Runs trajectories on ``load_model(cfg)`` with the env's actuators and control rate;
    ``checker`` (None: no check) re-checks every physics substep's arm state, with the
    episode's obstacles placed in it by the caller."""

    def __init__(self, env_cfg: EnvConfig, model: mujoco.MjModel,
                 checker: CollisionChecker | None = None):
        self.cfg = env_cfg
        self.model = model
        self.data = mujoco.MjData(model)
        self.checker = checker
        joint = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)  # noqa: E731
        self.qpos_index = np.array([model.jnt_qposadr[joint(n)] for n in ARM_JOINTS])
        self.ctrl_index = np.array([
            next(a for a in range(model.nu) if model.actuator_trnid[a, 0] == joint(n))
            for n in ARM_JOINTS
        ])
        self.ee_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")

    def run(self, trajectory: Trajectory, start_q: np.ndarray, target: np.ndarray,
            max_steps: int) -> Rollout:
        """Execute ``trajectory`` from rest at ``start_q`` (6,) for up to ``max_steps`` control
        steps, stopping at success at ``target`` (3,) under the env's ``success_rule``, as
        the env's episode does; arrival and pose success are both recorded."""
        m, d, cfg = self.model, self.data, self.cfg
        mujoco.mj_resetData(m, d)
        d.qpos[self.qpos_index] = start_q
        d.ctrl[self.ctrl_index] = start_q
        d.mocap_pos[0] = target
        mujoco.mj_kinematics(m, d)
        qs, ees = [d.qpos[self.qpos_index].copy()], [d.site_xpos[self.ee_site].copy()]
        tilts = [tool_axis_error(d.site_xmat[self.ee_site])]
        arrival = pose = collision = None
        contact = kind = None
        nan = float("nan")
        clear, obstacle_clear = [nan], [nan]
        if self.checker is not None:
            _, clear[0], obstacle_clear[0] = self.checker.inspect(start_q)
        for step in range(1, max_steps + 1):
            d.ctrl[self.ctrl_index] = trajectory.position(step * cfg.control_dt)
            if self.checker is None:
                mujoco.mj_step(m, d, nstep=cfg.physics_substeps)
                clear.append(nan)
                obstacle_clear.append(nan)
            else:
                least = least_obstacle = math.inf
                for _ in range(cfg.physics_substeps):
                    mujoco.mj_step(m, d)
                    valid, c, c_obstacle = self.checker.inspect(d.qpos[self.qpos_index])
                    least, least_obstacle = min(least, c), min(least_obstacle, c_obstacle)
                    if collision is None and not valid:
                        collision = step
                        contact, kind = self._contact(d.qpos[self.qpos_index])
                clear.append(least)
                obstacle_clear.append(least_obstacle)
            mujoco.mj_kinematics(m, d)
            q = d.qpos[self.qpos_index].copy()
            qs.append(q)
            ees.append(d.site_xpos[self.ee_site].copy())
            tilts.append(tool_axis_error(d.site_xmat[self.ee_site]))
            arrived, posed, success = success_flags(
                cfg, float(np.linalg.norm(ees[-1] - target)), tilts[-1])
            if arrived and arrival is None:
                arrival = step
            if posed and pose is None:
                pose = step
            if success:
                break
        ee = np.array(ees)
        return Rollout(q=np.array(qs), end_effector=ee,
                       distance=np.linalg.norm(ee - np.asarray(target), axis=1),
                       orientation_error=np.array(tilts), arrival_step=arrival,
                       pose_step=pose, collision_step=collision, collision_contact=contact,
                       collision_kind=kind, clearance=np.array(clear),
                       obstacle_clearance=np.array(obstacle_clear))

    def _contact(self, q: np.ndarray) -> tuple[tuple[str, str] | None, str | None]:
        """A touching geom pair (names) at ``q`` and what kind of contact it is, a pair of
        the most telling kind (obstacle before table before self) named."""
        ids = self.checker.contact_ids(q)
        kind = self.checker.contact_kind(ids)
        if kind is None:
            return None, None
        pair = next(p for p in ids if self.checker.contact_kind([p]) == kind)
        name = lambda g: mujoco.mj_id2name(self.checker.model, mujoco.mjtObj.mjOBJ_GEOM, g)
        return (name(pair[0]), name(pair[1])), kind

    def untimed_steps(self, trajectory: Trajectory, settle_time: float) -> int:
        """Control steps covering the trajectory plus ``settle_time``, at least one episode."""
        steps = math.ceil((trajectory.duration + settle_time) / self.cfg.control_dt)
        return max(self.cfg.episode_length, steps)
