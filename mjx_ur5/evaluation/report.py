"""The evaluation report: JSON, a readable summary, and the Table 1 comparison with OMPL.

The JSON (``kind: "mjx_ur5_eval"``) shares its headline fields with the OMPL sweep's
(``kind: "ompl_sweep"``): ``seed``, ``num_targets``, ``success_rate`` (0-1), ``trials``
({"10": rate, ...}) and per-episode ``rows``; aggregate metrics use the sweep's key names
(``time_to_arrival``, ``jerk_rms``, ``limit_excess_max``, ``ee_path_length``, ...), each a
{mean, median, p95, max} dict.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_ur5 import jsonutil
from mjx_ur5.env.config import EnvConfig
from mjx_ur5.evaluation.evaluate import Evaluation
from mjx_ur5.evaluation.metrics import (
    FLIPPED_DEG,
    TABLE_1_TRIALS,
    aggregate,
    failure_breakdown,
    success_summary,
    trial_rates,
    trial_summaries,
    wilson_interval,
)
from mjx_ur5.evaluation.recheck import DENSE_STEP
from mjx_ur5.jsonutil import clean_json

KIND = "mjx_ur5_eval"
VERSION = 1
OMPL_KIND = "ompl_sweep"
# Settings that decide success; two reports compare only if they agree on them.
JUDGING_FIELDS = ("control_dt", "episode_length", "arrive_threshold", "orientation_threshold")
TARGET_TOLERANCE = 1e-4  # m; held-out targets agree to float32 rounding across backends


class ReportError(ValueError):
    """A comparison file that cannot be compared with this evaluation."""


def default_trials(num_targets: int) -> tuple[int, ...]:
    """Table 1's trial counts (10, 20, 40) that a set of ``num_targets`` has."""
    return tuple(k for k in TABLE_1_TRIALS if k <= num_targets)


def checked_trials(num_targets: int, trials: Sequence[int] | None) -> tuple[int, ...]:
    """The trial counts a report on ``num_targets`` episodes gives (``default_trials`` when
    None); ReportError naming the flag for a target count or trial count that cannot work."""
    if num_targets < 1:
        raise ReportError(f"--num-targets must be >= 1, got {num_targets}")
    if trials is None:
        return default_trials(num_targets)
    bad = [k for k in trials if not 1 <= k <= num_targets]
    if bad:
        raise ReportError(f"--trials {' '.join(map(str, bad))}: each must lie in [1, "
                          f"--num-targets = {num_targets}]")
    return tuple(sorted(set(trials)))


# --- the report ------------------------------------------------------------------------------
def build_report(evaluation: Evaluation, env_cfg: EnvConfig, trials: Sequence[int], algo: str,
                 source: dict[str, Any], config: dict | None = None,
                 backend: str | None = None) -> dict:
    """The JSON-ready report of ``evaluation``.

    ``source`` says what was evaluated (checkpoint path, run dir and step for a checkpoint);
    ``config`` is the run configuration saved with it.
    """
    m = evaluation.per_episode
    traj = evaluation.trajectory
    overall = success_summary(m["success"])
    by_trials = trial_summaries(m["success"], trials)
    pose = success_summary(m["pose_success"])
    pose_trials = trial_summaries(m["pose_success"], trials)
    rows = []
    targets = np.asarray(traj.target)
    start_q = np.asarray(traj.joint_angles[0])
    for i in range(evaluation.num_targets):
        row = {"index": i, "target": targets[i], "start_q": start_q[i]}
        row.update({name: values[i] for name, values in m.items()})
        rows.append(row)
    report = {
        "kind": KIND,
        "version": VERSION,
        "algo": algo,
        **source,
        "seed": evaluation.seed,
        "num_targets": evaluation.num_targets,
        "success_rate": overall["rate"],
        "successes": overall["successes"],
        "success_ci95": overall["ci95"],
        "trials": {k: v["rate"] for k, v in by_trials.items()},
        "trials_ci95": {k: v["ci95"] for k, v in by_trials.items()},
        "pose_success_rate": pose["rate"],
        "pose_successes": pose["successes"],
        "pose_success_ci95": pose["ci95"],
        "pose_trials": {k: v["rate"] for k, v in pose_trials.items()},
        "pose_trials_ci95": {k: v["ci95"] for k, v in pose_trials.items()},
        **(collision_summary(m) if "collision" in m else {}),
        "metrics": aggregate(m),
        "failures": failure_breakdown(m, orientation_threshold=env_cfg.orientation_threshold),
        "env": {"control_dt": env_cfg.control_dt, "episode_length": env_cfg.episode_length,
                "arrive_threshold": env_cfg.arrive_threshold,
                "orientation_threshold": env_cfg.orientation_threshold,
                "success_rule": env_cfg.success_rule,
                "actuated_joints": env_cfg.actuated_joints,
                "allowable_low": env_cfg.allowable_low,
                "allowable_high": env_cfg.allowable_high},
        "timing": {"compile_s": evaluation.compile_seconds,
                   "rollout_s": evaluation.rollout_seconds,
                   "recheck_s": evaluation.recheck_seconds, "backend": backend},
        "config": config,
        "rows": rows,
    }
    return clean_json(report)


def collision_summary(m: dict[str, np.ndarray]) -> dict:
    """The report's obstacle-scene keys: collision rate (episodes the env ended in a
    collision) with its Wilson interval, and the dense C MuJoCo re-check's episode counts."""
    collided = success_summary(m["collision"])
    obstacle = np.asarray(m["recheck_obstacle_contacts"]) > 0
    own = np.asarray(m["recheck_self_contacts"]) > 0
    return {"collision_rate": collided["rate"], "collisions": collided["successes"],
            "collision_ci95": collided["ci95"],
            "recheck": {"step_rad": DENSE_STEP,
                        "episodes_with_obstacle_contacts": int(obstacle.sum()),
                        "episodes_with_self_contacts": int(own.sum()),
                        "successes_with_contacts": int((obstacle | own)[
                            np.asarray(m["success"], bool)].sum())}}


def check_writable(path: Path, flag: str = "--json") -> None:
    """ReportError unless a file can be written at ``path`` (its folder is created)."""
    jsonutil.check_writable(path, flag, ReportError)


def _fmt(value: float | None, spec: str, scale: float = 1.0) -> str:
    if value is None:
        return "-"
    return format(value if scale == 1.0 else scale * value, spec)


def text_summary(report: dict) -> str:
    """A readable summary of ``report`` for the terminal."""
    m = report["metrics"]
    lines = [
        f"{report['algo'].upper()} checkpoint {report.get('checkpoint') or '-'} "
        f"({report.get('step') or 0:,} env steps)",
        f"held-out set: seed {report['seed']}, {report['num_targets']} targets | "
        f"rollout {report['timing']['rollout_s']:.1f} s, compile "
        f"{report['timing']['compile_s']:.1f} s ({report['timing']['backend']})",
        "",
        f"pose success       "
        f"{_rate_cell(report['pose_success_rate'], report['pose_success_ci95'])} %  "
        f"({report['pose_successes']}/{report['num_targets']}: arrived with the tool down)",
        f"arrival            {_rate_cell(report['success_rate'], report['success_ci95'])} %  "
        f"({report['successes']}/{report['num_targets']}, Wilson 95%)",
    ]
    if "collision_rate" in report:
        r = report["recheck"]
        lines.append(f"collision          "
                     f"{_rate_cell(report['collision_rate'], report['collision_ci95'])} %  "
                     f"({report['collisions']}/{report['num_targets']} ended in a collision)")
        lines.append(f"dense C MuJoCo re-check ({r['step_rad']} rad): "
                     f"{r['episodes_with_obstacle_contacts']} episodes touch an obstacle or "
                     f"the table, {r['episodes_with_self_contacts']} the arm itself")
    for k, rate in report["trials"].items():
        lines.append(f"  first {k:>4} trials  pose "
                     f"{_rate_cell(report['pose_trials'][k], report['pose_trials_ci95'][k])} %"
                     f"  arrival {_rate_cell(rate, report['trials_ci95'][k])} %")
    lines += ["", f"{'':32}{'mean':>10}{'median':>10}{'p95':>10}{'max':>10}"]
    table = (("time to arrival (s)", "time_to_arrival", 1.0, ".2f"),
             ("time to pose success (s)", "time_to_pose", 1.0, ".2f"),
             ("tilt at arrival (deg)", "arrival_orientation_angle_deg", 1.0, ".2f"),
             ("steps to arrival", "steps_to_arrival", 1.0, ".0f"),
             ("final position error (mm)", "final_distance", 1e3, ".1f"),
             ("final orientation error (deg)", "final_orientation_angle_deg", 1.0, ".2f"),
             ("joint jerk RMS (rad/s^3)", "jerk_rms", 1.0, ".1f"),
             ("joint jerk max (rad/s^3)", "jerk_max", 1.0, ".1f"),
             ("end-effector path (m)", "ee_path_length", 1.0, ".3f"),
             ("limit excess max (rad)", "limit_excess_max", 1.0, ".3g"))
    for label, key, scale, spec in table:
        s = m[key]
        cells = "".join(f"{_fmt(s and s[q], spec, scale):>10}"
                        for q in ("mean", "median", "p95", "max"))
        lines.append(f"{label:32}{cells}")
    lines += ["", f"joint limits: {m['episodes_outside_allowable']}/{report['num_targets']} "
              f"episodes ever outside the allowable ranges; hard stop acted "
              f"{m['limit_stops']} times in {m['episodes_with_limit_stops']} episodes"]
    return "\n".join([*lines, "", *failure_lines(report["failures"])])


def failure_lines(f: dict) -> list[str]:
    """The text of a ``failure_breakdown``: success by start distance, then the failures."""
    cells = []
    for b in f["by_start_distance"]:
        span = f"{b['from']:.1f}+ m" if b["to"] is None else f"{b['from']:.1f}-{b['to']:.1f} m"
        rate = "-" if b["rate"] is None else f"{100 * b['rate']:.1f}%"
        cells.append(f"{span} {rate} ({b['episodes']})")
    lines = ["arrival by start distance: " + " | ".join(cells)]
    if "pose_failures" in f:
        c = f["pose_failures"]
        lines.append(f"missed pose success: {c['tilted']} arrived tilted, {c['far']} far "
                     f"(tool down), {c['both']} far and tilted")
    if f["failures"]:
        d = f["final_distance"]
        lines.append(f"{f['failures']} failures: {f['tool_flipped']} end with the tool flipped "
                     f"(> {FLIPPED_DEG:.0f} deg from down), a hard stop acted in "
                     f"{f['limit_stopped']}; final distance median {1e3 * d['median']:.0f} mm, "
                     f"max {1e3 * d['max']:.0f} mm")
    if f.get("timed_out"):
        lines.append(f"{f['timed_out']} ran out of time without arriving or colliding; "
                     f"{f['stalled']} of them ended at rest (stalled)")
    closest, receding = f.get("closest_distance"), f.get("receding_fraction")
    if f["failures"] and closest and receding and receding["failures"] is not None:
        of_successes = ("" if receding["successes"] is None
                        else f" (successes: {100 * receding['successes']:.0f}%)")
        lines.append(f"the failures came within {1e3 * closest['median']:.0f} mm of their "
                     f"targets (median) and moved away on {100 * receding['failures']:.0f}% "
                     f"of their steps{of_successes}")
    return lines


def _rate_cell(rate: float, ci: Sequence[float] | None) -> str:
    if rate is None:
        return "-"
    if ci is None:
        return f"{100 * rate:.1f}"
    return f"{100 * rate:5.1f} [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


# --- comparison files ------------------------------------------------------------------------
def read_json(path: str | Path, flag: str) -> dict:
    """The JSON object in ``path``; ReportError naming ``flag`` if unreadable."""
    try:
        blob = json.loads(Path(path).read_text())
    except OSError as err:
        raise ReportError(f"cannot read {flag} {path}: {err.strerror or err}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ReportError(f"{flag} {path} is not JSON: {err}") from None
    if not isinstance(blob, dict):
        raise ReportError(f"{flag} {path} is not a JSON object")
    return blob


def check_comparable(blob: dict, path: str | Path, kind: str, seed: int, num_targets: int,
                     env_cfg: EnvConfig) -> dict:
    """``blob`` if it is a ``kind`` report on the same held-out set and success criterion."""
    flag = "--compare" if kind == OMPL_KIND else "--extra-eval"
    if blob.get("kind") != kind:
        hint = {OMPL_KIND: "pass OMPL sweeps with --compare",
                KIND: "pass other evaluations with --extra-eval"}.get(blob.get("kind"), "")
        raise ReportError(f"{flag} {path} has kind {blob.get('kind')!r}, expected {kind!r}"
                          + (f"; {hint}" if hint else ""))
    for field in ("seed", "num_targets", "success_rate"):
        if field not in blob:
            raise ReportError(f"{flag} {path} lacks the field {field!r}")
    if blob["seed"] != seed or blob["num_targets"] != num_targets:
        raise ReportError(f"{flag} {path} is on seed {blob['seed']} with {blob['num_targets']} "
                          f"targets, this evaluation on seed {seed} with {num_targets}: run "
                          f"both on the same held-out set (--seed, --num-targets)")
    theirs = (blob.get("config") or {}).get("env") or blob.get("env") or {}
    differ = [f for f in JUDGING_FIELDS if f in theirs and theirs[f] != getattr(env_cfg, f)]
    if differ:
        raise ReportError(f"{flag} {path} judges success differently: "
                          + ", ".join(f"{f} {theirs[f]} vs {getattr(env_cfg, f)}"
                                      for f in differ))
    return blob


def check_targets(blob: dict, path: str | Path, targets: np.ndarray, flag: str) -> None:
    """ReportError if ``blob``'s rows name targets other than ``targets`` (num_targets, 3)."""
    for row in blob.get("rows") or []:
        i, target = row.get("index"), row.get("target")
        if not isinstance(i, int) or target is None or not 0 <= i < len(targets):
            continue
        if not np.allclose(target, targets[i], atol=TARGET_TOLERANCE):
            raise ReportError(f"{flag} {path} faced other targets (episode {i}: {target} vs "
                              f"{np.round(targets[i], 5).tolist()}): its environment's target "
                              f"or start distribution differs from this checkpoint's")


# --- Table 1 ---------------------------------------------------------------------------------
@dataclasses.dataclass
class MethodRow:
    """One method's line of the comparison tables; None where the source has no value."""

    label: str
    num_targets: int
    success_rate: float
    trials: dict[str, float | None]
    pose_success_rate: float | None = None
    pose_trials: dict[str, float | None] = dataclasses.field(default_factory=dict)
    time_to_arrival: float | None = None   # medians
    jerk_rms: float | None = None
    jerk_max: float | None = None
    ee_path_length: float | None = None
    episodes_outside_allowable: int | None = None
    limit_excess_max: float | None = None  # largest over episodes
    limit_stops: int | None = None


def _median_of(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if isinstance(r.get(key), (int, float))]
    return float(np.median(values)) if values else None


def _stat(summary: dict, key: str, q: str) -> float | None:
    value = summary.get(key)
    return value.get(q) if isinstance(value, dict) else None


def _trials_from_rows(rows: list[dict], trials: Sequence[str],
                      key: str = "success") -> dict[str, float | None]:
    ordered = sorted((r for r in rows if isinstance(r.get("index"), int)),
                     key=lambda r: r["index"])
    if any(key not in r for r in ordered):
        return {}
    rates = trial_rates([bool(r.get(key)) for r in ordered], [int(k) for k in trials])
    return {k: rates.get(k) for k in trials}


def _summary_row(label: str, summary: dict, rows: list[dict], num_targets: int,
                 trials: Sequence[str]) -> MethodRow:
    """A MethodRow from an aggregate ``summary`` (either report's), filling gaps from rows.

    A report written before pose success was measured has None in the pose columns.
    """
    from_rows = _trials_from_rows(rows, trials) if rows else {}
    pose_rows = _trials_from_rows(rows, trials, "pose_success") if rows else {}
    have = summary.get("trials") or {}
    have_pose = summary.get("pose_trials") or {}
    row = MethodRow(label=label, num_targets=num_targets,
                    success_rate=summary["success_rate"],
                    trials={k: have.get(k, from_rows.get(k)) for k in trials},
                    pose_success_rate=summary.get("pose_success_rate"),
                    pose_trials={k: have_pose.get(k, pose_rows.get(k)) for k in trials})
    for key in ("time_to_arrival", "jerk_rms", "jerk_max", "ee_path_length"):
        value = _stat(summary, key, "median")
        setattr(row, key, value if value is not None else _median_of(rows, key))
    excess = _stat(summary, "limit_excess_max", "max")
    outside = summary.get("episodes_outside_allowable")
    executed = [r for r in rows if isinstance(r.get("limit_excess_steps"), (int, float))]
    if outside is None and executed:
        outside = sum(r["limit_excess_steps"] > 0 for r in executed)
    if excess is None and executed:
        excess = max(float(r.get("limit_excess_max") or 0.0) for r in executed)
    row.episodes_outside_allowable, row.limit_excess_max = outside, excess
    row.limit_stops = summary.get("limit_stops")
    return row


def ompl_rows(blob: dict, trials: Sequence[str]) -> list[MethodRow]:
    """One MethodRow per run (planner x time limit) of an OMPL sweep, its primary run first."""
    rows = blob.get("rows") or []
    runs = blob.get("runs") or []
    if not runs:
        primary = blob.get("primary") or {}
        name = " ".join(str(v) for v in (primary.get("planner"),
                                          _seconds(primary.get("time_limit"))) if v)
        return [_summary_row(f"OMPL {name}".strip(), blob, rows, blob["num_targets"], trials)]
    out = []
    for run in runs:
        mine = [r for r in rows if r.get("planner", run.get("planner")) == run.get("planner")
                and r.get("time_limit", run.get("time_limit")) == run.get("time_limit")]
        label = f"OMPL {run.get('planner', '')} {_seconds(run.get('time_limit')) or ''}".strip()
        out.append(_summary_row(label, run, mine, run.get("num_targets", blob["num_targets"]),
                                trials))
    return out


def eval_row(report: dict, trials: Sequence[str]) -> MethodRow:
    """The MethodRow of an mjx_ur5 evaluation report (labelled by its ``label`` if it has
    one, as sim-to-sim reports do)."""
    step = report.get("step")
    label = report.get("label") or \
        str(report.get("algo", "?")).upper() + (f" ({step:,} env steps)" if step else "")
    summary = {**report.get("metrics", {}), "success_rate": report["success_rate"],
               "trials": report.get("trials", {}),
               "pose_success_rate": report.get("pose_success_rate"),
               "pose_trials": report.get("pose_trials", {})}
    return _summary_row(label, summary, report.get("rows") or [], report["num_targets"], trials)


def _seconds(value) -> str | None:
    return f"{value:g} s" if isinstance(value, (int, float)) else None


def _rate_with_interval(rate: float | None, n: int) -> str:
    if rate is None:
        return "-"
    low, high = wilson_interval(int(round(rate * n)), n)
    return f"{100 * rate:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def markdown_comparison(report: dict, ompl: Sequence[dict] = (),
                        extra: Sequence[dict] = ()) -> str:
    """Table 1 of the paper (success over the first 10 / 20 / 40 trials and the whole set,
    Wilson 95% intervals) and a smoothness / joint-limit table, in markdown.

    Rows: the OMPL runs, then this evaluation, then ``extra`` evaluations (e.g. DDPG beside
    TD3), in the order given.
    """
    trials = list(report["trials"])
    n = report["num_targets"]
    methods = [row for blob in ompl for row in ompl_rows(blob, trials)]
    methods += [eval_row(r, trials) for r in (report, *extra)]
    head = ["Method", *(f"{k} trials" for k in trials), f"{n} targets"]
    lines = []
    for title, rate_of, trials_of in (
            ("Pose success (arrival with the tool within o_th of down)",
             lambda r: r.pose_success_rate, lambda r: r.pose_trials),
            ("Arrival (within r_ah of the target, any orientation)",
             lambda r: r.success_rate, lambda r: r.trials)):
        lines += [f"{title}, % on the held-out set (seed {report['seed']}; Wilson 95% "
                  f"intervals in brackets)", "", _md_row(head), _md_row(["---"] * len(head))]
        for row in methods:
            cells = [_rate_with_interval(trials_of(row).get(k), int(k)) for k in trials]
            lines.append(_md_row([row.label, *cells,
                                  _rate_with_interval(rate_of(row), row.num_targets)]))
        lines.append("")
    lines.pop()
    head = ["Method", "arrival time (s)", "jerk RMS (rad/s^3)", "jerk max (rad/s^3)",
            "EE path (m)", "episodes outside allowable", "max limit excess (rad)",
            "hard-stop activations"]
    lines += ["", "Smoothness and joint limits (medians over episodes; arrival time over "
              "arrivals; jerk: third finite difference of the executed joint angles / dt^3)",
              "", _md_row(head), _md_row(["---"] * len(head))]
    for row in methods:
        lines.append(_md_row([
            row.label, _fmt(row.time_to_arrival, ".2f"), _fmt(row.jerk_rms, ".1f"),
            _fmt(row.jerk_max, ".1f"), _fmt(row.ee_path_length, ".3f"),
            _fmt(row.episodes_outside_allowable, "d"), _fmt(row.limit_excess_max, ".3g"),
            _fmt(row.limit_stops, "d")]))
    return "\n".join(lines)


def _md_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"
