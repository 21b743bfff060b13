"""The reach environment's configuration: every constant of the task in one frozen dataclass."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

SCENE_DIR = Path(__file__).resolve().parents[2] / "scenes"
ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
ACTION_MODES = ("absolute", "delta", "residual")
SUCCESS_RULES = ("pose", "arrive")
PHYSICS = ("mjx", "chain")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Constants of the UR5 reach task (Liu et al. 2021, sections 2.1-2.2).

    The paper gives the structure of the reward but no constants; the defaults below are ours
    (why each: docs/task.md). Lengths in metres, angles in radians, times in seconds.
    """

    scene: str = "reach.xml"
    """MJCF file of the task scene, relative to scenes/ or absolute."""

    actuated_joints: tuple[str, ...] = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1")
    """Joints driven by the policy, in action order (the paper's four)."""
    allowable_low: tuple[float, ...] = (-1.5 * math.pi, -2.3, 0.0, -math.pi)
    """Lower end of each actuated joint's allowable range. Chosen, as the paper advises, to
    speed up learning: the pan spans 3 pi (the UR5 allows +-2 pi), so no target needs a pan
    near either end; the lift stops at -2.3 rad, which leaves every workspace target exactly
    one tool-down IK solution per pan turn, at least 0.22 rad inside every range (tested), and
    rules out leaning the upper arm over towards targets on the far side of the base
    (docs/task.md, "Allowable ranges")."""
    allowable_high: tuple[float, ...] = (1.5 * math.pi, 0.0, 2.8, math.pi / 2)
    """Upper end of each actuated joint's allowable range."""
    held_joints: tuple[str, ...] = ("wrist_2", "wrist_3")
    """Joints the position servos hold still at ``held_positions``."""
    held_positions: tuple[float, ...] = (-math.pi / 2, 0.0)
    """Angles of the held joints (wrist 2 at -pi/2 lets wrist 1 point the tool down)."""
    home: tuple[float, ...] = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2)
    """Centre of the start distribution of the actuated joints (tool pointing down)."""
    start_noise: float = 0.3
    """Half-width of the uniform noise added to ``home`` at every reset."""

    action_mode: str = "absolute"
    """'absolute': action in [-1, 1] maps onto each joint's allowable range (the paper's reading);
    'delta': action scales a bounded increment of the joint target; 'residual': action
    offsets the target's tool-down IK pose (computed at reset) by up to ``residual_range``
    per joint, so that a zero action is the direct move to the goal pose."""
    residual_range: float = 1.0
    """'residual' mode only: the offset, rad, of an action of +-1 from the IK pose."""
    max_joint_speed: float = math.pi
    """Rate limit of the joint targets, rad/s (UR5: 180 deg/s). In 'delta' mode an action of
    +-1 moves the target by this speed times ``control_dt``."""

    control_dt: float = 0.01
    """Time between two actions, the paper's time between d_p and d_c."""
    physics_substeps: int = 5
    """MuJoCo steps per control step; the physics timestep is control_dt / physics_substeps."""
    physics: str = "mjx"
    """Which code runs the MuJoCo step: 'mjx' (MuJoCo's whole pipeline in JAX, mjx.step) or
    'chain' (the same model's step written out for its one chain of hinges,
    mjx_ur5/env/chain.py, which compiles far smaller; docs/design.md, "Physics")."""
    episode_length: int = 200
    """Control steps before truncation (T in Algorithm 1)."""

    success_rule: str = "pose"
    """What counts as success, ends the episode and earns r_a: 'pose' (the end effector
    within ``arrive_threshold`` of the target AND the tool within ``orientation_threshold``
    of straight down at the same step, the paper's aim for its suction gripper) or 'arrive'
    (within ``arrive_threshold`` alone, eq. 4 as written)."""
    arrive_threshold: float = 0.02
    """r_ah: the end effector has arrived when it is closer than this to the target."""
    arrive_reward: float = 1.0
    """r_ap: reward on success (eq. 4, under ``success_rule``); the episode terminates there."""
    orientation_threshold: float = 0.1
    """o_th: bound on |o_e - o_d|, the norm between the tool axis and straight down (eq. 3)."""
    orientation_reward: float = 0.001
    """r_op: reward for each step with the tool within ``orientation_threshold`` of down."""
    orientation_penalty: float = 0.02
    """k: a dense term -k |o_e - o_d| added to r_o at every step, so that a tilt costs at the
    scale of r_d (at most 0.01 per step unpunished by r_k); 0 leaves eq. 3 as written."""
    smoothness_threshold: float = 0.01
    """r_th: bound on |r_d|, the end-effector travel towards the goal in one step (eq. 5)."""
    smoothness_penalty: float = 0.005
    """r_j: penalty for each step whose |r_d| exceeds ``smoothness_threshold``."""

    target_radius: tuple[float, float] = (0.3, 0.75)
    """Range of the target's horizontal distance from the base axis (area-uniform)."""
    target_height: tuple[float, float] = (0.05, 0.4)
    """Range of the target's height above the table top."""
    target_azimuth: tuple[float, float] = (-math.pi, math.pi)
    """Range of the target's azimuth about the base axis; the default covers both half planes."""
    min_start_distance: float = 0.1
    """Targets closer than this to the start pose's end effector are redrawn."""

    # Obstacle scenes only (geoms named obstacle*; docs/task.md, "Obstacle scenes"): collisions
    # of the arm with the obstacles and the table are checked after every physics substep.
    collision_margin: float = 0.005
    """A pose collides when any arm capsule comes closer than this to an obstacle or the
    table; it covers the arm's travel between two substep checks (at most ~5 mm at the
    servos' top speed). A collision ends the episode as a failure."""
    collision_penalty: float = 0.3
    """r_c: penalty on the step that collides (the obstacle scenes' fifth reward term)."""
    clearance_penalty: float = 0.0
    """k_c: a dense term -k_c (1 - c / c_d) on every step whose clearance c is below
    ``clearance_distance`` c_d (0 switches it off)."""
    clearance_distance: float = 0.05
    """c_d: clearance below which ``clearance_penalty`` applies, m."""
    observe_clearance: bool = False
    """Append to the observation the clearance of each arm capsule to each obstacle, capped
    at ``clearance_cap``: a direct measure of how near each link is to each box, which the
    box descriptions give only through the arm's kinematics."""
    observe_servo: bool = False
    """Append the actuated joints' servo targets minus their angles (rad), then their
    velocities (rad/s), after any obstacle values: the servos' state, which the 17 values
    leave out although the arm lags its rate-limited targets. Any scene."""
    observe_goal_pose: bool = False
    """Obstacle scenes: append to the observation the goal's tool-down IK pose minus the
    actuated joint angles (rad, one per actuated joint): the joint-space move that the
    direct move makes and that the residual actions offset."""
    clearance_cap: float = 0.3
    """Upper cap of the observed clearances, m: farther than this, a box is out of reach
    within a few control steps and its exact distance does not matter."""
    shield_margin: float = 0.0
    """Put the safety shield (``env/shield.py``) between the actions and the servos, in
    training and evaluation alike: a servo step goes through only if its motion keeps this
    clearance, m (0: no shield). Any action mode."""
    shield_slide: bool = True
    """With the shield: where a step is blocked, also offer it the step with the part that
    lowers the clearance taken out (``Shield``'s ``slide``), so that a policy pushing into
    an obstacle moves along it instead of stalling (False: the shield only cuts the step to
    fewer joints or holds)."""
    obstacle_radius: tuple[float, float] = (0.3, 0.65)
    """Randomised scenes: range of a box's horizontal distance from the base axis."""
    obstacle_half_width: tuple[float, float] = (0.03, 0.08)
    """Randomised scenes: range of a box's half widths (each horizontal side apart)."""
    obstacle_height: tuple[float, float] = (0.1, 0.45)
    """Randomised scenes: range of a box's height; every box stands on the table."""

    def __post_init__(self) -> None:
        validate(self)

    def replace(self, **overrides) -> EnvConfig:
        """A copy with ``overrides`` applied (validated)."""
        return dataclasses.replace(self, **overrides)

    # The 'absolute' action mode maps [-1, 1] linearly onto each joint's allowable range. Both
    # directions work on numpy and JAX arrays and keep the input's dtype, so the MJX env, the
    # C MuJoCo env, the shield and the baselines all compute the same numbers.
    def absolute_goal(self, action):
        """The joint angles (..., n) that an 'absolute' action (..., n) in [-1, 1] asks for."""
        low, high = self._bounds(action)
        return low + (action + 1.0) * 0.5 * (high - low)

    def absolute_action(self, angles):
        """The 'absolute' action (..., n) whose goal is ``angles`` (..., n): the inverse of
        ``absolute_goal``."""
        low, high = self._bounds(angles)
        return 2.0 * (angles - low) / (high - low) - 1.0

    def _bounds(self, like):
        dtype = getattr(like, "dtype", np.float64)
        return (np.asarray(self.allowable_low, dtype), np.asarray(self.allowable_high, dtype))


def validate(cfg: EnvConfig) -> None:
    """Raise ValueError naming the first setting of ``cfg`` that cannot work."""
    n = len(cfg.actuated_joints)
    for name in (*cfg.actuated_joints, *cfg.held_joints):
        if name not in ARM_JOINTS:
            raise ValueError(f"unknown joint {name!r}: the UR5's joints are "
                             f"{', '.join(ARM_JOINTS)}")
    if set(cfg.actuated_joints) & set(cfg.held_joints):
        raise ValueError("a joint cannot be both actuated and held")
    if n == 0:
        raise ValueError("actuated_joints is empty: name at least one joint to drive")
    for field in ("allowable_low", "allowable_high", "home"):
        if len(getattr(cfg, field)) != n:
            raise ValueError(f"{field} has {len(getattr(cfg, field))} values, expected {n} "
                             f"(one per actuated joint)")
    if len(cfg.held_positions) != len(cfg.held_joints):
        raise ValueError("held_positions needs one value per held joint")
    for name, lo, hi, h in zip(cfg.actuated_joints, cfg.allowable_low, cfg.allowable_high,
                               cfg.home):
        if not lo < hi:
            raise ValueError(f"allowable range of {name} is empty: low {lo} >= high {hi}")
        if not lo <= h <= hi:
            raise ValueError(f"home angle {h} of {name} lies outside its range [{lo}, {hi}]")
    if cfg.success_rule not in SUCCESS_RULES:
        raise ValueError(f"success_rule must be one of {SUCCESS_RULES}, got "
                         f"{cfg.success_rule!r}")
    if cfg.physics not in PHYSICS:
        raise ValueError(f"physics must be one of {PHYSICS}, got {cfg.physics!r}")
    if cfg.action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {cfg.action_mode!r}")
    positive = ("control_dt", "max_joint_speed", "residual_range", "arrive_threshold",
                "orientation_threshold", "smoothness_threshold")
    for field in positive:
        if not getattr(cfg, field) > 0:
            raise ValueError(f"{field} must be > 0, got {getattr(cfg, field)}")
    non_negative = ("start_noise", "arrive_reward", "orientation_reward", "orientation_penalty",
                    "smoothness_penalty", "min_start_distance", "collision_margin",
                    "collision_penalty", "clearance_penalty", "shield_margin")
    for field in non_negative:
        if getattr(cfg, field) < 0:
            raise ValueError(f"{field} must be >= 0, got {getattr(cfg, field)}")
    for field in ("physics_substeps", "episode_length"):
        value = getattr(cfg, field)
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{field} must be a positive integer, got {value!r}")
    if not cfg.clearance_cap > 0:
        raise ValueError(f"clearance_cap must be > 0, got {cfg.clearance_cap}")
    if not cfg.clearance_distance > 0:
        raise ValueError(f"clearance_distance must be > 0, got {cfg.clearance_distance}")
    for field in ("target_radius", "target_height", "target_azimuth", "obstacle_radius",
                  "obstacle_half_width", "obstacle_height"):
        lo, hi = getattr(cfg, field)
        if not lo < hi:
            raise ValueError(f"workspace {field} = ({lo}, {hi}) is empty: need low < high")
    if cfg.action_mode == "residual" and tuple(cfg.actuated_joints) != \
            EnvConfig.__dataclass_fields__["actuated_joints"].default:
        raise ValueError("action_mode 'residual' offsets the 4-joint tool-down IK pose: it "
                         "needs the default actuated joints")
    if cfg.obstacle_half_width[0] <= 0 or cfg.obstacle_height[0] <= 0:
        raise ValueError("obstacle_half_width and obstacle_height must be positive")
    if cfg.target_radius[0] <= 0:
        raise ValueError("target_radius must be positive")
    if cfg.target_azimuth[1] - cfg.target_azimuth[0] > 2 * math.pi + 1e-9:
        raise ValueError("target_azimuth spans more than a full turn")


def scene_path(cfg: EnvConfig) -> Path:
    """Absolute path of the scene file of ``cfg``; ValueError if it does not exist."""
    path = Path(cfg.scene)
    if not path.is_absolute():
        path = SCENE_DIR / path
    if not path.is_file():
        raise ValueError(f"scene file {path} not found (scenes live in {SCENE_DIR})")
    return path
