"""What counts as success in the reach task: one definition for the env, the evaluation and the
OMPL baseline's execution. Pure numpy/JAX array code, no physics."""

from __future__ import annotations

import numpy as np

from mjx_ur5.env.config import EnvConfig

DOWN = np.array([0.0, 0.0, -1.0])


def success_flags(cfg: EnvConfig, d_c, orientation_error):
    """(arrived, pose_success, success) booleans of numpy or JAX arrays of d_c and |o_e - o_d|.

    arrived is d_c < r_ah (eq. 4); pose_success adds |o_e - o_d| < o_th (eq. 3's threshold:
    the tool pointing down); success is the one of the two that ``cfg.success_rule`` names.
    """
    arrived = d_c < cfg.arrive_threshold
    pose = arrived & (orientation_error < cfg.orientation_threshold)
    return arrived, pose, (pose if cfg.success_rule == "pose" else arrived)


def tool_axis_error(site_xmat) -> float:
    """|o_e - o_d| of a (9,) or (3, 3) site rotation: its z axis (the tool's) minus down."""
    return float(np.linalg.norm(np.asarray(site_xmat).reshape(3, 3)[:, 2] - DOWN))
