"""Per-episode metrics of recorded rollouts and their aggregates: pure numpy.

Arrays follow ``Trajectory``: time first, then episodes. An episode of ``steps`` control
steps has the ``steps + 1`` samples ``x[0..steps]`` (start included); samples past its end
repeat the last state and are ignored. ``jerk_stats``, ``limit_excess`` and ``path_length``
also take one episode's samples alone (no ``steps``): the OMPL baseline scores its executed
episodes with them, so the planner and the learned policy share one definition.

  success                 arrival: within ``arrive_threshold`` of the target at some step
  pose_success            arrival with the tool within ``orientation_threshold`` of straight
                          down at the same step (the paper's tool-down aim)
  steps_to_arrival        control steps to the first arrival (arrivals only); seconds = steps * dt
  steps_to_pose           control steps to the first pose success (pose successes only)
  arrival_orientation     the tool's angle from down at the first arrival, degrees
  final_distance          |goal - end effector| at the end of the episode, m
  final_orientation       |o_e - o_d| at the end (0: tool straight down, 2: straight up), and
                          the angle between tool axis and down, 2 asin(|o_e - o_d| / 2)
  jerk_rms, jerk_max      third finite difference of the executed actuated joint angles over
                          dt^3; RMS over time and maximum over time of the jerk vector's
                          Euclidean norm, rad/s^3
  limit_excess_max        largest angle by which an actuated joint left its allowable range, rad
  limit_excess_steps      samples with some actuated joint outside its allowable range
  ee_path_length          length of the end effector's path, m
  timed_out               ran to the time limit without arriving or colliding
  stalled                 timed out with the arm at rest: no actuated joint moved more than
                          ``STALL_RAD`` over the last ``STALL_STEPS`` control steps (as
                          where a safety shield holds every step a policy asks for)
  closest_distance        the least |goal - end effector| over the episode, m
  receding_fraction       the fraction of the episode's control steps in which the end
                          effector moved away from the goal by more than ``RECEDING_M``
  success intervals       Wilson score interval (95% by default)
  trials                  success over the first 10 / 20 / 40 episodes (the paper's Table 1)

``failure_breakdown`` says where the failures are: success by start distance (how far the end
effector starts from its target), and how many failed episodes end with the tool flipped
(pointing above the horizontal, more than 90 degrees from down: the arm went over the top),
pushed against a joint's hard stop, timed out, or stalled, and how near the failures came
and how often they moved away (a policy circling near its target recedes on many steps).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Z_95 = 1.959963984540054  # two-sided 95% quantile of the standard normal
TABLE_1_TRIALS = (10, 20, 40)  # the paper's Table 1 columns: the first k episodes


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval (low, high) of a success rate ``successes / trials``.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or n
    successes (Wilson 1927; Brown, Cai & DasGupta 2001 recommend it for small n).
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, {trials}], got {successes}")
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z / (1 + z2 / trials) * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials**2))
    # Exact at the ends, where rounding could leave 1e-17 outside [0, 1].
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def orientation_angle(orientation_error: np.ndarray) -> np.ndarray:
    """Angle (rad) between the tool axis and straight down, from |o_e - o_d| of unit vectors."""
    return 2.0 * np.arcsin(np.clip(np.asarray(orientation_error, np.float64) / 2.0, 0.0, 1.0))


def jerk(q: np.ndarray, dt: float) -> np.ndarray:
    """Joint jerk of ``q`` (k, ...) sampled every ``dt``: shape (k - 3, ...), rad/s^3.

    ``out[i] = (q[i+3] - 3 q[i+2] + 3 q[i+1] - q[i]) / dt^3``, exact for cubic motion.
    """
    q = np.asarray(q, np.float64)
    if len(q) < 4:
        return np.zeros((0, *q.shape[1:]))
    return np.diff(q, n=3, axis=0) / dt**3


def alive_samples(num_samples: int, steps: np.ndarray) -> np.ndarray:
    """Mask (num_samples, B): sample t of episode b belongs to it (t <= steps[b])."""
    return np.arange(num_samples)[:, None] <= np.asarray(steps)[None, :]


def jerk_stats(q: np.ndarray, dt: float, steps: np.ndarray | None = None):
    """(RMS, max) over each episode's time of the jerk norm; ``q`` (T + 1, B, n).

    Episode b uses the jerks of its samples ``q[0..steps[b]]``; fewer than four samples
    give (0, 0). Without ``steps``, ``q`` (k, n) is one episode, all of it counts, and the
    two are floats.
    """
    if steps is None:
        rms, peak = jerk_stats(np.asarray(q)[:, None], dt, [len(q) - 1])
        return float(rms[0]), float(peak[0])
    steps = np.asarray(steps, np.int64)
    norms = np.linalg.norm(jerk(q, dt), axis=-1)                 # (T - 2, B)
    # Jerk i uses samples i..i+3, so it is alive when i + 3 <= steps.
    mask = alive_samples(len(norms), steps - 3)
    count = mask.sum(0)
    sq = np.where(mask, norms**2, 0.0).sum(0)
    rms = np.sqrt(np.divide(sq, count, out=np.zeros_like(sq), where=count > 0))
    peak = np.where(mask, norms, 0.0).max(0, initial=0.0)
    return rms, peak


def limit_excess(q: np.ndarray, low: Sequence[float], high: Sequence[float],
                 steps: np.ndarray | None = None):
    """(largest excess in rad, samples outside) per episode of ``q`` (T + 1, B, n).

    Bounds are compared in ``q``'s precision, i.e. as the environment stores them: a joint
    held exactly at a float32 bound is inside, whatever the float64 value of pi. Without
    ``steps``, ``q`` (k, n) is one episode, all of it counts, and the two are a float and
    an int.
    """
    q = np.asarray(q)
    if steps is None:
        peak, count = limit_excess(q[:, None], low, high, [len(q) - 1])
        return float(peak[0]), int(count[0])
    low, high = np.asarray(low, q.dtype), np.asarray(high, q.dtype)
    excess = np.maximum(np.maximum(low - q, q - high), 0).astype(np.float64).max(-1)  # (T+1, B)
    excess = np.where(alive_samples(len(excess), steps), excess, 0.0)
    return excess.max(0, initial=0.0), (excess > 0).sum(0)


def path_length(points: np.ndarray, steps: np.ndarray | None = None):
    """Length (m) of the polyline points[0..steps[b], b] of each episode; ``points`` (T+1, B, 3).

    Without ``steps``, ``points`` (k, 3) is one episode's path and its length a float.
    """
    points = np.asarray(points, np.float64)
    if steps is None:
        return float(path_length(points[:, None], [len(points) - 1])[0])
    segments = np.linalg.norm(np.diff(points, axis=0), axis=-1)
    return np.where(alive_samples(len(segments), np.asarray(steps) - 1), segments, 0.0).sum(0)


STALL_STEPS = 20    # control steps over which a timed-out episode's motion is measured
STALL_RAD = 0.01    # rad: the largest joint moving less than this over them is at rest


def stalled(q: np.ndarray, timed_out: np.ndarray, window: int = STALL_STEPS,
            tol: float = STALL_RAD) -> np.ndarray:
    """(B,) whether each ``timed_out`` episode of actuated angles ``q`` (T + 1, B, n) ended
    at rest: every joint within ``tol`` rad of where it was ``window`` steps before the end."""
    q = np.asarray(q, np.float64)
    back = max(0, q.shape[0] - 1 - window)
    moved = np.abs(q[-1] - q[back]).max(axis=-1)
    return np.asarray(timed_out, bool) & (moved < tol)


def at_step(x: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """``x[steps[b], b, ...]`` for every episode b; ``x`` (T + 1, B, ...)."""
    x = np.asarray(x)
    return x[np.asarray(steps, np.int64), np.arange(x.shape[1])]


def episode_metrics(traj, env_cfg) -> dict[str, np.ndarray]:
    """Per-episode metrics (each (B,)) of a ``Trajectory`` of episodes of ``env_cfg``.

    ``steps_to_arrival`` and ``time_to_arrival`` are NaN where the episode did not arrive,
    ``steps_to_pose`` and ``time_to_pose`` where it had no pose success.
    """
    steps = np.asarray(traj.steps).astype(np.int64)
    success = np.asarray(traj.success) > 0.5
    pose = np.asarray(traj.pose_success) > 0.5
    arrival_steps = np.asarray(traj.arrival_steps).astype(np.int64)
    pose_steps = np.asarray(traj.pose_steps).astype(np.int64)
    dt = env_cfg.control_dt
    q = np.asarray(traj.joint_angles)
    jerk_rms, jerk_max = jerk_stats(q, dt, steps)
    excess_max, excess_steps = limit_excess(q, env_cfg.allowable_low, env_cfg.allowable_high,
                                            steps)
    final_orientation = at_step(traj.orientation_error, steps).astype(np.float64)
    collision = None if traj.collision is None else np.asarray(traj.collision) > 0.5
    timed_out = (steps == q.shape[0] - 1) & ~success   # pose success is an arrival too
    if collision is not None:
        timed_out &= ~collision
    arrival_tilt = at_step(traj.orientation_error, np.minimum(arrival_steps, steps))
    return {
        "success": success,
        "pose_success": pose,
        "steps": steps,
        "steps_to_arrival": np.where(success, arrival_steps, np.nan),
        "time_to_arrival": np.where(success, arrival_steps * dt, np.nan),
        "steps_to_pose": np.where(pose, pose_steps, np.nan),
        "time_to_pose": np.where(pose, pose_steps * dt, np.nan),
        "arrival_orientation_angle_deg": np.where(
            success, np.degrees(orientation_angle(arrival_tilt)), np.nan),
        "initial_distance": np.asarray(traj.distance[0], np.float64),
        "final_distance": at_step(traj.distance, steps).astype(np.float64),
        "final_orientation_error": final_orientation,
        "final_orientation_angle_deg": np.degrees(orientation_angle(final_orientation)),
        "jerk_rms": jerk_rms,
        "jerk_max": jerk_max,
        "limit_excess_max": excess_max,
        "limit_excess_steps": excess_steps,
        "limit_stops": np.asarray(traj.limit_stops).astype(np.int64),
        "ee_path_length": path_length(traj.end_effector, steps),
        "timed_out": timed_out,
        "stalled": stalled(q, timed_out),
        "closest_distance": closest_distance(traj.distance, steps),
        "receding_fraction": receding_fraction(traj.distance, steps),
        **({} if collision is None else {
            "collision": collision,
            "min_clearance": np.asarray(traj.min_clearance, np.float64)}),
    }


RECEDING_M = 1e-4  # growth of the goal distance in one control step that counts as receding


def closest_distance(distance: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """The least of each episode's goal distances ``distance`` (T+1, B) over its samples
    0..steps."""
    d = np.asarray(distance, np.float64)
    return np.where(alive_samples(d.shape[0], steps), d, np.inf).min(axis=0)


def receding_fraction(distance: np.ndarray, steps: np.ndarray,
                      tol: float = RECEDING_M) -> np.ndarray:
    """The fraction of each episode's control steps 1..steps in which its goal distance grew
    by more than ``tol``; NaN for an episode of no steps."""
    grew = np.diff(np.asarray(distance, np.float64), axis=0) > tol
    valid = alive_samples(grew.shape[0], np.asarray(steps) - 1)   # step t: sample t - 1
    n = valid.sum(axis=0)
    return np.where(n > 0, (grew & valid).sum(axis=0) / np.maximum(n, 1), np.nan)


def stats(values: np.ndarray) -> dict[str, float] | None:
    """{'mean', 'median', 'p95', 'max'} of the finite ``values``; None if there are none."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return None
    return {"mean": float(values.mean()), "median": float(np.median(values)),
            "p95": float(np.percentile(values, 95)), "max": float(values.max())}


def success_summary(success: np.ndarray) -> dict:
    """{'rate', 'successes', 'trials', 'ci95': [low, high]} of a boolean vector."""
    success = np.asarray(success, bool)
    k, n = int(success.sum()), int(success.size)
    return {"rate": k / n, "successes": k, "trials": n, "ci95": list(wilson_interval(k, n))}


def trial_summaries(success: np.ndarray, trials: Sequence[int]) -> dict[str, dict]:
    """``success_summary`` of the first k episodes for each k of ``trials`` (Table 1's columns)."""
    success = np.asarray(success, bool)
    for k in trials:
        if not 1 <= k <= len(success):
            raise ValueError(f"trials {k} must lie in [1, {len(success)}] (the target count)")
    return {str(k): success_summary(success[:k]) for k in trials}


def trial_rates(success: Sequence[bool], trials: Sequence[int] = TABLE_1_TRIALS
                ) -> dict[str, float]:
    """Success rate of the first k episodes for each k of ``trials`` the set has."""
    success = np.asarray(success, bool)
    have = [k for k in trials if 1 <= k <= len(success)]
    return {k: summary["rate"] for k, summary in trial_summaries(success, have).items()}


# Start-distance bins of ``failure_breakdown``, m: the held-out sets span about 0.1-1.4 m.
START_DISTANCE_EDGES = (0.5, 0.8, 1.0, 1.2)
FLIPPED_DEG = 90.0


def pose_failure_causes(per_episode: dict[str, np.ndarray], orientation_threshold: float
                        ) -> dict[str, int]:
    """Why episodes missed pose success: {'tilted': arrived but never with the tool down,
    'far': never arrived, tool down at the end, 'both': never arrived, tool tilted at the end}.
    """
    m = per_episode
    arrived = np.asarray(m["success"], bool)
    missed = ~np.asarray(m["pose_success"], bool)
    down_at_end = np.asarray(m["final_orientation_error"]) < orientation_threshold
    return {"tilted": int((missed & arrived).sum()),
            "far": int((missed & ~arrived & down_at_end).sum()),
            "both": int((missed & ~arrived & ~down_at_end).sum())}


def failure_breakdown(per_episode: dict[str, np.ndarray],
                      edges: Sequence[float] = START_DISTANCE_EDGES,
                      orientation_threshold: float | None = None) -> dict:
    """Where the failures of ``episode_metrics`` output lie.

    Returns {'by_start_distance': [{'from', 'to', 'episodes', 'successes', 'rate',
    'pose_successes', 'pose_rate'}, ...] (bins [0, e0), [e0, e1), ..., [e_last, inf), 'to'
    None for the last; rates None for an empty bin), 'failures' (episodes that never arrived),
    'tool_flipped' (of those, ending more than 90 degrees from down), 'limit_stopped' (of
    those, a hard stop acted), 'timed_out' and 'stalled' (episodes, where ``per_episode``
    has them), 'final_distance' (``stats`` of their final distances, m), where
    ``per_episode`` has them 'closest_distance' (``stats`` of the failures' closest
    distances, m) and 'receding_fraction' ({'failures', 'successes'}: the median of each
    group's ``receding_fraction``, None for an empty group) and, given
    ``orientation_threshold``, 'pose_failures' (``pose_failure_causes``)}.
    """
    m = per_episode
    success = np.asarray(m["success"], bool)
    pose = np.asarray(m.get("pose_success", success), bool)
    start = np.asarray(m["initial_distance"], np.float64)
    bounds = [0.0, *edges, math.inf]
    if any(b <= a for a, b in zip(bounds, bounds[1:])):
        raise ValueError(f"start-distance edges must increase from above 0, got {tuple(edges)}")
    bins = []
    for lo, hi in zip(bounds, bounds[1:]):
        inside = (start >= lo) & (start < hi)
        n, k, kp = int(inside.sum()), int(success[inside].sum()), int(pose[inside].sum())
        bins.append({"from": lo, "to": None if math.isinf(hi) else hi, "episodes": n,
                     "successes": k, "rate": k / n if n else None,
                     "pose_successes": kp, "pose_rate": kp / n if n else None})
    failed = ~success
    out = {} if orientation_threshold is None else {
        "pose_failures": pose_failure_causes(m, orientation_threshold)}
    return {
        **out,
        "by_start_distance": bins,
        "failures": int(failed.sum()),
        "tool_flipped": int((np.asarray(m["final_orientation_angle_deg"])[failed]
                             > FLIPPED_DEG).sum()),
        "limit_stopped": int((np.asarray(m["limit_stops"])[failed] > 0).sum()),
        **{k: int(np.asarray(m[k], bool).sum()) for k in ("timed_out", "stalled") if k in m},
        "final_distance": stats(np.asarray(m["final_distance"], np.float64)[failed]),
        **({} if "closest_distance" not in m else {
            "closest_distance": stats(np.asarray(m["closest_distance"], np.float64)[failed])}),
        **({} if "receding_fraction" not in m else {"receding_fraction": {
            group: (stats(np.asarray(m["receding_fraction"])[mask]) or {}).get("median")
            for group, mask in (("failures", failed), ("successes", success))}}),
    }


def aggregate(per_episode: dict[str, np.ndarray]) -> dict:
    """Aggregate metrics of ``episode_metrics`` output, with the OMPL sweep's key names."""
    m = per_episode
    return {
        "steps_to_arrival": stats(m["steps_to_arrival"]),
        "time_to_arrival": stats(m["time_to_arrival"]),
        "time_to_pose": stats(m["time_to_pose"]),
        "arrival_orientation_angle_deg": stats(m["arrival_orientation_angle_deg"]),
        "final_distance": stats(m["final_distance"]),
        "final_orientation_error": stats(m["final_orientation_error"]),
        "final_orientation_angle_deg": stats(m["final_orientation_angle_deg"]),
        "jerk_rms": stats(m["jerk_rms"]),
        "jerk_max": stats(m["jerk_max"]),
        "limit_excess_max": stats(m["limit_excess_max"]),
        "limit_excess_steps": stats(m["limit_excess_steps"]),
        "episodes_outside_allowable": int((m["limit_excess_steps"] > 0).sum()),
        "limit_stops": int(m["limit_stops"].sum()),
        "episodes_with_limit_stops": int((m["limit_stops"] > 0).sum()),
        "ee_path_length": stats(m["ee_path_length"]),
        **({} if "collision" not in m else {
            "min_clearance": stats(m["min_clearance"])}),
    }
