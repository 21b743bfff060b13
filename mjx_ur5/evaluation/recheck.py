"""A dense C MuJoCo re-check of executed joint paths in an obstacle scene.

The env checks its own capsule clearance after every physics substep; this re-check is
independent of it: C MuJoCo's own collision pipeline on the scene's exact geoms (cylinders as
cylinders), with the episode's randomised boxes placed, at joint configurations no more than
``step`` radians apart (L2 over the six joints) along the path, straight lines between the
recorded control steps. A configuration counts when any arm geom touches an obstacle or the
table ('obstacle'), else when it touches another arm geom of a pair the scene does not
exclude ('self'). The checker is the OMPL baseline's (``baselines/collision.py``).
"""

from __future__ import annotations

import numpy as np

from mjx_ur5.baselines.collision import CollisionChecker, densify
from mjx_ur5.env.config import ARM_JOINTS, EnvConfig

DENSE_STEP = 0.01  # rad between two re-checked configurations


class DenseRecheck:
    """``check(path, boxes)`` -> contact counts of one executed path, on the OMPL baseline's
    C MuJoCo checker at margin 0 (actual contact); one MjData, not thread-safe."""

    def __init__(self, cfg: EnvConfig, step: float = DENSE_STEP):
        self.cfg, self.step = cfg, step
        self.checker = CollisionChecker(cfg)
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
        many touch only the arm itself. ``boxes`` (K, 7): the episode's boxes (needed in a
        randomised scene)."""
        if self.checker.obstacles.any:
            self.checker.set_obstacles(boxes)
        path = densify(self.full_path(np.asarray(joint_angles, np.float64)), self.step)
        kinds = [self.checker.contact_kind(self.checker.contact_ids(q)) for q in path]
        return {"configurations": len(path),
                "obstacle": sum(k in ("obstacle", "table") for k in kinds),
                "self": sum(k == "self" for k in kinds)}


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
