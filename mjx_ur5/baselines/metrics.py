"""Motion-quality metrics of an executed episode, sampled at the control rate.

Pure numpy on the arrays a rollout records, so that the planner baseline and the learned
policy can be scored by the same definitions:

  jerk_rms, jerk_max   third finite difference of the joint angles divided by control_dt^3;
                       RMS over time and maximum over time of the jerk vector's Euclidean
                       norm, rad/s^3 (the pipeline reports it over the actuated joints, as
                       eval does, and over all six joints)
  limit_excess_max     largest angle by which an actuated joint left its allowable range, rad
  limit_excess_steps   control steps with some actuated joint outside its allowable range
  path_length          length of the end-effector's path, m
"""

from __future__ import annotations

import numpy as np


def jerk(q: np.ndarray, dt: float) -> np.ndarray:
    """Joint jerk (k - 3, n) of a joint trajectory ``q`` (k, n) sampled every ``dt``."""
    q = np.asarray(q, dtype=np.float64)
    if len(q) < 4:
        return np.zeros((0, q.shape[1]))
    return np.diff(q, n=3, axis=0) / dt**3


def jerk_stats(q: np.ndarray, dt: float) -> tuple[float, float]:
    """(RMS, max) over time of the jerk norm of ``q`` (k, n); (0, 0) if k < 4."""
    norms = np.linalg.norm(jerk(q, dt), axis=1)
    if norms.size == 0:
        return 0.0, 0.0
    return float(np.sqrt(np.mean(norms**2))), float(norms.max())


def limit_excess(q: np.ndarray, low: np.ndarray, high: np.ndarray) -> tuple[float, int]:
    """(max excess in rad, count of rows outside) of joint angles ``q`` (k, n) against the
    bounds ``low``, ``high`` (n,)."""
    q = np.asarray(q, dtype=np.float64)
    excess = np.maximum(np.maximum(np.asarray(low) - q, q - np.asarray(high)), 0.0)
    per_step = excess.max(axis=1) if excess.size else np.zeros(0)
    return float(per_step.max(initial=0.0)), int((per_step > 0).sum())


def path_length(points: np.ndarray) -> float:
    """Length (m) of the polyline through ``points`` (k, 3)."""
    points = np.asarray(points, dtype=np.float64)
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
