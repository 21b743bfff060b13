"""A dense C MuJoCo re-check of executed joint paths in an obstacle scene.

The env checks its own capsule clearance after every physics substep; this re-check is
independent of it: C MuJoCo's own collision pipeline on the scene's exact geoms (cylinders as
cylinders), with the episode's randomised boxes placed, at joint configurations no more than
``step`` radians apart (L2 over the six joints) along the path, straight lines between the
recorded control steps. A configuration counts when any arm geom touches an obstacle or the
table ('obstacle'), or another arm geom of a pair the scene does not exclude ('self').
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_ur5.baselines.collision import densify
from mjx_ur5.env import obstacles
from mjx_ur5.env.config import ARM_JOINTS, EnvConfig, scene_path

DENSE_STEP = 0.01  # rad between two re-checked configurations


class DenseRecheck:
    """``check(path, boxes)`` -> contact counts of one executed path (one MjData; not
    thread-safe)."""

    def __init__(self, cfg: EnvConfig, step: float = DENSE_STEP):
        self.cfg, self.step = cfg, step
        self.model = mujoco.MjModel.from_xml_path(str(scene_path(cfg)))
        self.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.data = mujoco.MjData(self.model)
        self.scene = obstacles.SceneObstacles.from_model(self.model)
        arm = obstacles.ArmGeometry.from_model(self.model)
        geom = lambda n: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        self.arm_geoms = frozenset(geom(n) for n in arm.capsule_names) | {geom("base_geom")}
        joint = lambda n: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n)  # noqa: E731
        self.qpos_index = np.array([self.model.jnt_qposadr[joint(n)] for n in ARM_JOINTS])
        self.actuated = np.array([ARM_JOINTS.index(n) for n in cfg.actuated_joints])
        self.held = np.array([ARM_JOINTS.index(n) for n in cfg.held_joints], dtype=int)

    def full_path(self, joint_angles: np.ndarray) -> np.ndarray:
        """(n, 6) arm configurations of actuated-joint angles (n, n_actuated)."""
        q = np.zeros((len(joint_angles), 6))
        q[:, self.actuated] = joint_angles
        q[:, self.held] = self.cfg.held_positions
        return q

    def check(self, joint_angles: np.ndarray, boxes: np.ndarray | None = None) -> dict[str, int]:
        """{'configurations', 'obstacle', 'self'}: how many configurations along the path
        (actuated angles (n, n_actuated), densified) touch an obstacle or the table, and how
        many touch the arm itself. ``boxes`` (K, 7): the episode's boxes (randomised rows
        are placed into the model)."""
        if boxes is not None and len(self.scene.random_names):
            obstacles.set_boxes_in_mujoco(self.model, self.data, self.scene,
                                          np.asarray(boxes)[len(self.scene.static_names):])
        path = densify(self.full_path(np.asarray(joint_angles, np.float64)), self.step)
        obstacle = own = 0
        for q in path:
            self.data.qpos[self.qpos_index] = q
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_collision(self.model, self.data)
            hit_obstacle = hit_self = False
            for c in self.data.contact[: self.data.ncon]:
                arm1, arm2 = c.geom1 in self.arm_geoms, c.geom2 in self.arm_geoms
                hit_self |= arm1 and arm2
                hit_obstacle |= arm1 != arm2
            obstacle += hit_obstacle
            own += hit_self
        return {"configurations": len(path), "obstacle": obstacle, "self": own}


def recheck_trajectory(traj, cfg: EnvConfig, step: float = DENSE_STEP) -> dict[str, np.ndarray]:
    """Per-episode dense re-check of a rollout ``Trajectory`` (numpy leaves) of an obstacle
    scene: {'recheck_obstacle_contacts', 'recheck_self_contacts'} (B,) configuration counts,
    each episode's path taken up to the step it ended."""
    checker = DenseRecheck(cfg, step)
    q = np.asarray(traj.joint_angles)
    steps = np.asarray(traj.steps).astype(int)
    boxes = None if traj.obstacles is None else np.asarray(traj.obstacles)
    counts = [checker.check(q[: steps[b] + 1, b], None if boxes is None else boxes[b])
              for b in range(q.shape[1])]
    return {"recheck_obstacle_contacts": np.array([c["obstacle"] for c in counts]),
            "recheck_self_contacts": np.array([c["self"] for c in counts])}
