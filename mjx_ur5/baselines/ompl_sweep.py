"""Sweep the OMPL baseline over planners x time limits on a held-out target set.

    python -m mjx_ur5.baselines.ompl_sweep --num-targets 1000 --seed 0 \\
        --json benchmarks/results/ompl_sweep_cpu.json [--planner RRTConnect RRTstar ...] \\
        [--time-limit 1 5 ...] [--workers 2] [--scene clutter.xml] [--time-sweep]

The targets and start poses are ``held_out_episodes(UR5Reach(EnvConfig(scene=...)), seed,
n)``, the same episodes ``eval.py`` judges the learned policy on; in an obstacle scene
(``--scene pillar.xml``, ``clutter.xml``, ...) each episode also brings its boxes, which the
workers place in their C MuJoCo scenes before planning, and the set holds only episodes whose
target the env found valid (``valid_target_set_keys``). ``--time-sweep`` runs the planning-time
sweep of issue #23: RRTConnect and the asymptotically optimal BITstar at 0.1, 1 and 5 s
(``--planner`` / ``--time-limit`` replace either list). OMPL's bindings hold the GIL while
planning, so targets are spread over worker processes (spawned: the parent has JAX running).
Writes one JSON file (``kind: "ompl_sweep"``) and prints a markdown table.

Per run the report gives success_rate, pose_success_rate, collision_rate (episodes whose
executed motion touches an obstacle, the table or the arm itself in the dense re-check of
every physics substep, over all episodes), seconds_per_query (mean IK, planning and
simplification time per query, every query counted; a query that times out counts its time
limit), joint and tip path lengths, the executed motions' least clearance (to obstacles,
table and floor, and to obstacles alone, read up to ``pipeline.CLEARANCE_RANGE``), and
failures by cause (``pipeline.FAILURE_CAUSES``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mjx_ur5.baselines.execute import ExecutionConfig
from mjx_ur5.baselines.pipeline import (
    FAILURE_CAUSES,
    GOAL_SELECTIONS,
    BaselineConfig,
    OmplBaseline,
    planning_margin,
)
from mjx_ur5.baselines.planner import PLANNER_WARNINGS, PLANNERS, PlannerConfig
from mjx_ur5.env.config import EnvConfig, scene_path
from mjx_ur5.evaluation.metrics import orientation_angle, stats, trial_rates, wilson_interval
from mjx_ur5.jsonutil import check_writable, clean_json, dumps_report

JSON_KIND = "ompl_sweep"
# Version 2: executed collisions are failures (cause 'collision'); collision_rate,
# seconds_per_query, query_time, joint_path_length, clearances and the scene are reported.
JSON_VERSION = 2
# The planning-time sweep of issue #23: a feasible planner and an asymptotically optimal one.
TIME_SWEEP_PLANNERS = ("RRTConnect", "BITstar")
TIME_SWEEP_LIMITS = (0.1, 1.0, 5.0)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """One sweep: which episodes, which planners and limits, how many processes."""

    num_targets: int = 1000
    """Episodes of the held-out set (eval.py's default too, so --compare pairs them)."""
    seed: int = 0
    planners: tuple[str, ...] = ("RRTConnect",)
    time_limits: tuple[float, ...] = (1.0,)
    workers: int = 0
    """Worker processes; 0 means one per CPU core. 1 runs in this process."""
    planner: PlannerConfig = dataclasses.field(default_factory=PlannerConfig)
    """Template of every query; planner and time_limit are replaced per run."""
    baseline: BaselineConfig = dataclasses.field(default_factory=BaselineConfig)

    def __post_init__(self) -> None:
        if self.num_targets < 1:
            raise ValueError(f"num-targets must be >= 1, got {self.num_targets}")
        if not self.planners or not self.time_limits:
            raise ValueError("name at least one planner and one time limit")
        for name in self.planners:
            if name not in PLANNERS:
                raise ValueError(f"unknown planner {name!r}; choose from {', '.join(PLANNERS)}")
        for limit in self.time_limits:
            if not (limit > 0 and math.isfinite(limit)):
                raise ValueError(f"time limit must be a positive number of seconds, got {limit}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers}")

    def runs(self) -> list[PlannerConfig]:
        """The planner configurations of the sweep, planner-major."""
        return [dataclasses.replace(self.planner, planner=p, time_limit=t)
                for p in self.planners for t in self.time_limits]

    def num_workers(self) -> int:
        return self.workers or os.cpu_count() or 1


def episodes(seed: int, num_targets: int, env_cfg=None) -> dict[str, np.ndarray]:
    """The held-out episodes {'start_q': (n, 6), 'target': (n, 3)} the policy is judged on;
    in an obstacle scene also 'obstacles' (n, K, 7) and 'target_valid' (n,)."""
    from mjx_ur5.env import UR5Reach, held_out_episodes

    env = UR5Reach(env_cfg)
    data = held_out_episodes(env, seed, num_targets)
    return {k: np.asarray(v, dtype=np.float64) for k, v in data.items()}


# --- worker side: one OmplBaseline per process ---------------------------------------------
_WORKER: OmplBaseline | None = None


def _init_worker(baseline_cfg: BaselineConfig, seed: int) -> None:
    from ompl import util as ou

    global _WORKER
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(seed)
    _WORKER = OmplBaseline(baseline_cfg)


def _run_task(task: tuple[int, int, PlannerConfig, np.ndarray, np.ndarray, np.ndarray | None]
              ) -> tuple:
    run_index, target_index, planner_cfg, start_q, target, boxes = task
    row = _WORKER.run_episode(start_q, target, planner_cfg, boxes)
    return run_index, target_index, row


def run_sweep(cfg: SweepConfig, progress: bool = True) -> dict:
    """Run the sweep and return the JSON-ready report (see ``summarise``)."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    runs = cfg.runs()
    workers = min(cfg.num_workers(), cfg.num_targets * len(runs))
    pool = None
    if workers > 1:
        # Spawned before JAX runs here, so the workers' imports overlap the episode set-up.
        context = multiprocessing.get_context("spawn")
        pool = context.Pool(workers, initializer=_init_worker,
                            initargs=(cfg.baseline, cfg.seed))
    try:
        data = episodes(cfg.seed, cfg.num_targets, cfg.baseline.env)
        boxes = data.get("obstacles")
        tasks = [(r, i, run, data["start_q"][i], data["target"][i],
                  None if boxes is None else boxes[i])
                 for r, run in enumerate(runs) for i in range(cfg.num_targets)]
        rows: list[list[dict | None]] = [[None] * cfg.num_targets for _ in runs]
        bar = tqdm(total=len(tasks), desc="ompl sweep", unit="episode", disable=not progress,
                   file=sys.stderr, dynamic_ncols=True)
        if pool is None:
            _init_worker(cfg.baseline, cfg.seed)
            results = map(_run_task, tasks)
        else:
            results = pool.imap_unordered(_run_task, tasks, chunksize=4)
        for run_index, target_index, row in results:
            rows[run_index][target_index] = row
            bar.update()
        bar.close()
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    wall = time.perf_counter() - t0
    return summarise(cfg, runs, data, rows, wall, workers)


def aggregate(run: PlannerConfig, rows: list[dict]) -> dict:
    """Per-run summary of per-episode ``rows``."""
    successes = [bool(r["success"]) for r in rows]
    poses = [bool(r["pose_success"]) for r in rows]
    executed = [r for r in rows if r["jerk_rms"] is not None]
    won = [r for r in rows if r["success"]]
    tilts = [r["arrival_orientation_error"] for r in won]
    return {
        "planner": run.planner,
        "time_limit": run.time_limit,
        "num_targets": len(rows),
        "success_rate": float(np.mean(successes)),
        "success_rate_untimed": float(np.mean([bool(r["success_untimed"]) for r in rows])),
        "trials": trial_rates(successes),
        "pose_success_rate": float(np.mean(poses)),
        "pose_success_ci95": list(wilson_interval(sum(poses), len(poses))),
        "pose_trials": trial_rates(poses),
        "arrival_orientation_angle_deg": stats(
            [float(np.degrees(orientation_angle(t))) for t in tilts if t is not None]),
        "collision_rate": float(np.mean([bool(r["executed_collision"]) for r in rows])),
        "seconds_per_query": float(np.mean([r["query_time"] for r in rows])),
        "failures": {cause: sum(r["failure"] == cause for r in rows) for cause in FAILURE_CAUSES},
        "failure_details": _counts(f"{r['failure']}:{r['failure_detail']}" for r in rows
                                   if r["failure"]),
        "executed_collisions": sum(bool(r["executed_collision"]) for r in rows),
        "executed_contacts": _counts("|".join(r["executed_contact"]) for r in rows
                                     if r["executed_contact"]),
        "query_time": stats([r["query_time"] for r in rows]),
        "plan_time": stats([r["plan_time"] for r in rows]),
        "simplify_time": stats([r["simplify_time"] for r in rows]),
        "joint_path_length": stats([r["joint_path_length"] for r in rows
                                    if r["joint_path_length"] is not None]),
        "time_to_arrival": stats([r["time_to_arrival"] for r in won]),
        "trajectory_duration": stats([r["trajectory_duration"] for r in executed]),
        "jerk_rms": stats([r["jerk_rms"] for r in executed]),
        "jerk_max": stats([r["jerk_max"] for r in executed]),
        "jerk_rms_all_joints": stats([r["jerk_rms_all_joints"] for r in executed]),
        "jerk_max_all_joints": stats([r["jerk_max_all_joints"] for r in executed]),
        "limit_excess_max": stats([r["limit_excess_max"] for r in executed]),
        "limit_excess_steps": stats([r["limit_excess_steps"] for r in executed]),
        "episodes_outside_allowable": sum(r["limit_excess_steps"] > 0 for r in executed),
        "ee_path_length": stats([r["ee_path_length"] for r in executed]),
        "min_clearance": stats([r["min_clearance"] for r in executed]),
        "min_obstacle_clearance": stats([r["min_obstacle_clearance"] for r in executed
                                         if r["min_obstacle_clearance"] is not None]),
    }


def _counts(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in items:
        out[item] = out.get(item, 0) + 1
    return dict(sorted(out.items()))


def summarise(cfg: SweepConfig, runs: list[PlannerConfig], data: dict, rows: list[list[dict]],
              wall: float, workers: int) -> dict:
    """The report: headline numbers of the first run, per-run aggregates, per-episode rows."""
    aggregates = [aggregate(run, run_rows) for run, run_rows in zip(runs, rows, strict=True)]
    flat = []
    for run, run_rows in zip(runs, rows, strict=True):
        for i, row in enumerate(run_rows):
            episode = {"start_q": data["start_q"][i], "target": data["target"][i]}
            if "obstacles" in data:
                episode["obstacles"] = data["obstacles"][i]
            flat.append({"planner": run.planner, "time_limit": run.time_limit, "index": i,
                         **episode, **row})
    primary = aggregates[0]
    planner_settings = dataclasses.asdict(cfg.planner)
    for key in ("planner", "time_limit"):
        planner_settings.pop(key)
    has_obstacles = "obstacles" in data
    report = {
        "kind": JSON_KIND,
        "version": JSON_VERSION,
        "method": "OMPL joint-space planning + IK goal (the paper's standard method)",
        "scene": cfg.baseline.env.scene,
        "obstacles": int(data["obstacles"].shape[1]) if has_obstacles else 0,
        "seed": cfg.seed,
        "num_targets": cfg.num_targets,
        "primary": {"planner": primary["planner"], "time_limit": primary["time_limit"]},
        "success_rate": primary["success_rate"],
        "success_rate_untimed": primary["success_rate_untimed"],
        "trials": primary["trials"],
        "pose_success_rate": primary["pose_success_rate"],
        "pose_success_ci95": primary["pose_success_ci95"],
        "pose_trials": primary["pose_trials"],
        "collision_rate": primary["collision_rate"],
        "seconds_per_query": primary["seconds_per_query"],
        "runs": aggregates,
        "config": {
            "planner": planner_settings,
            "execution": dataclasses.asdict(cfg.baseline.execution),
            "goal_selection": cfg.baseline.goal_selection,
            "planning_margin": planning_margin(cfg.baseline, has_obstacles),
            "env": dataclasses.asdict(cfg.baseline.env),
        },
        "wall_clock_s": wall,
        "workers": workers,
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                    "python": platform.python_version()},
        "rows": flat,
    }
    return clean_json(report)


def markdown_table(report: dict) -> str:
    """The runs of ``report`` as a markdown table."""
    lines = [
        "| planner | limit (s) | pose success | arrival | untimed | 10 / 20 / 40 trials "
        "| collision rate | no_ik | collision | timeout | miss | s per query (mean) "
        "| plan time median (ms) | joint path median (rad) | arrival median (s) "
        "| jerk RMS median | episodes outside allowable |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    def median(stat: dict | None, scale: float, spec: str) -> str:
        return format(stat["median"] * scale, spec) if stat else "-"

    for run in report["runs"]:
        trials = " / ".join(f"{100 * v:.1f}" for v in run["trials"].values()) or "-"
        f = run["failures"]
        lines.append(
            f"| {run['planner']} | {run['time_limit']:g} "
            f"| {100 * run['pose_success_rate']:.1f}% | {100 * run['success_rate']:.1f}% "
            f"| {100 * run['success_rate_untimed']:.1f}% | {trials} "
            f"| {100 * run['collision_rate']:.1f}% | {f['no_ik']} "
            f"| {f['collision']} | {f['planning_timeout']} | {f['execution_miss']} "
            f"| {run['seconds_per_query']:.3f} "
            f"| {median(run['plan_time'], 1e3, '.1f')} "
            f"| {median(run['joint_path_length'], 1.0, '.2f')} "
            f"| {median(run['time_to_arrival'], 1.0, '.2f')} "
            f"| {median(run['jerk_rms'], 1.0, '.1f')} | {run['episodes_outside_allowable']} |")
    return "\n".join(lines)


# --- command line --------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    defaults, planner_defaults = SweepConfig(), PlannerConfig()
    exec_defaults = ExecutionConfig()
    p = argparse.ArgumentParser(
        prog="python -m mjx_ur5.baselines.ompl_sweep",
        description="OMPL planning baseline on the held-out reach episodes.")
    p.add_argument("--num-targets", type=int, default=defaults.num_targets,
                   help="episodes of the held-out set (default %(default)s)")
    p.add_argument("--seed", type=int, default=defaults.seed,
                   help="held-out set seed, as eval.py's (default %(default)s)")
    p.add_argument("--json", type=Path, required=True, help="where to write the report")
    p.add_argument("--scene", default=EnvConfig().scene,
                   help="MJCF scene under scenes/ or a path, e.g. pillar.xml, shelf.xml, "
                        "window.xml, clutter.xml (default %(default)s, free space)")
    p.add_argument("--planner", nargs="+", action="extend", default=None,
                   help=f"OMPL planner(s) (default RRTConnect): {', '.join(PLANNERS)}")
    p.add_argument("--time-limit", nargs="+", action="extend", type=float, default=None,
                   help="planning time limit(s) in seconds (default 1)")
    p.add_argument("--time-sweep", action="store_true",
                   help=f"planners {' '.join(TIME_SWEEP_PLANNERS)} at "
                        f"{' '.join(f'{t:g}' for t in TIME_SWEEP_LIMITS)} s, unless --planner "
                        "or --time-limit name others")
    p.add_argument("--planning-margin", type=float, default=None,
                   help="distance (m) plans keep from obstacles, table and floor (default: "
                        "the env's collision_margin in obstacle scenes, 0 in free space)")
    p.add_argument("--workers", type=int, default=defaults.workers,
                   help="worker processes, 0 = one per core (default)")
    p.add_argument("--joint-bound", type=float, default=planner_defaults.joint_high[0],
                   help="planning range [-b, b] of every joint, rad (default 2 pi, the paper's)")
    p.add_argument("--resolution", type=float, default=planner_defaults.resolution,
                   help="edge collision-check step in joint space, rad (default %(default)s)")
    p.add_argument("--goals", choices=GOAL_SELECTIONS, default=BaselineConfig().goal_selection,
                   help="'all' valid IK solutions as goals (default) or the 'nearest' one")
    p.add_argument("--first-solution", action="store_true",
                   help="stop optimising planners at their first exact solution")
    p.add_argument("--max-acceleration", type=float, default=exec_defaults.max_acceleration,
                   help="joint acceleration limit, rad/s^2 (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def _canonical_planners(names: list[str] | None, default=("RRTConnect",)) -> tuple[str, ...]:
    if not names:
        return tuple(default)
    by_lower = {name.lower(): name for name in PLANNERS}
    # Unknown names pass through unchanged so that SweepConfig reports them.
    return tuple(by_lower.get(name.lower(), name) for name in names)


def config_from_args(args: argparse.Namespace) -> SweepConfig:
    """A validated SweepConfig from parsed arguments; ValueError on bad input."""
    if not args.joint_bound > 0:
        raise ValueError(f"--joint-bound must be > 0, got {args.joint_bound}")
    planner = PlannerConfig(joint_low=(-args.joint_bound,) * 6,
                            joint_high=(args.joint_bound,) * 6, resolution=args.resolution,
                            first_solution=args.first_solution)
    env = EnvConfig(scene=args.scene)
    scene_path(env)   # ValueError naming the scenes folder if the file is missing
    baseline = BaselineConfig(env=env,
                              execution=ExecutionConfig(max_acceleration=args.max_acceleration),
                              goal_selection=args.goals, planning_margin=args.planning_margin)
    planners = TIME_SWEEP_PLANNERS if args.time_sweep else ("RRTConnect",)
    limits = TIME_SWEEP_LIMITS if args.time_sweep else (1.0,)
    return SweepConfig(num_targets=args.num_targets, seed=args.seed,
                       planners=_canonical_planners(args.planner, planners),
                       time_limits=tuple(args.time_limit or limits), workers=args.workers,
                       planner=planner, baseline=baseline)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; bad input exits with status 2 and a one-line message."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
        check_writable(args.json)
    except ValueError as err:
        parser.error(str(err))
    for name in cfg.planners:
        if name in PLANNER_WARNINGS and not (name == "SORRTstar" and cfg.planner.first_solution):
            print(f"warning: {PLANNER_WARNINGS[name]}", file=sys.stderr)
    report = run_sweep(cfg, progress=not args.no_progress)
    args.json.write_text(dumps_report(report))
    print(markdown_table(report))
    print(f"\n{report['scene']}: {cfg.num_targets} targets x {len(report['runs'])} run(s) in "
          f"{report['wall_clock_s']:.1f} s on {report['workers']} worker(s); "
          f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
