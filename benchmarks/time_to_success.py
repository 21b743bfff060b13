"""Wall-clock until the held-out success rate first reaches 90%, 95% and 99%.

    python benchmarks/time_to_success.py --json PATH --minutes 1.0 \
        --trainer td3 -- [train.py flags] --trainer ddpg -- [train.py flags]

Each trainer is a full ``train.py`` run (``mjx_ur5.training.run.train``) with a wall-clock
limit, evaluating on the held-out set every ``--eval-every`` env steps. The times are read from
its metrics.csv: ``wall_seconds`` counts from before compilation, so it includes compile time,
which is also reported apart (``compile_s``). A threshold never reached is ``null``.
``--from-run NAME=PATH`` adds a run that already finished (say the default ``train.py`` run,
which takes 13.5 minutes on a CPU), read from its metrics.csv and summary.json.

JSON (schema_version 1): {"benchmark": "time_to_success", "device", "versions", "minutes"
(null if every result was read), "note"?, "results": [{"trainer", "flags", "source"?,
"compile_s", "setup_s"?, "first_iteration_s"? (start-up outside compile_s, inside wall_s;
runs from before they were recorded lack them), "wall_s", "env_steps", "final_success_rate",
"num_eval_targets",
"thresholds": {"0.9": {"wall_s", "env_steps"} | null, ...},
"curve": [[wall_s, env_steps, success_rate], ...]}]}
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import jax

import mjx_ur5  # noqa: F401  (XLA flag before JAX starts)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script: find benchmarks/
from benchmarks.argsplit import split_groups  # noqa: E402
from benchmarks.provenance import TRAINING_PACKAGES, device_info, versions  # noqa: E402
from benchmarks.report import first_crossings  # noqa: E402
from mjx_ur5.cli import build_parser, config_from_args  # noqa: E402
from mjx_ur5.training.records import METRICS_CSV, read_metrics  # noqa: E402
from mjx_ur5.training.run import train  # noqa: E402

THRESHOLDS = (0.9, 0.95, 0.99)
# The start-up outside compile_s, as TrainResult and summary.json name it (runs from before
# 2026-12-16 lack them).
STARTUP_FIELDS = {"setup_s": "setup_seconds", "first_iteration_s": "first_iteration_seconds"}


def run_trainer(name: str, flags: list[str], minutes: float, root: Path) -> dict:
    backend = jax.default_backend()
    parser = build_parser("time_to_success", backend)
    args = parser.parse_args([*flags, "--time-limit-minutes", str(minutes), "--run-dir",
                              str(root / name), "--no-progress"])
    result = train(config_from_args(args, backend), log=lambda msg: print(f"[{name}] {msg}"))
    return {"trainer": name, "flags": flags, "compile_s": result.compile_seconds,
            **{ours: getattr(result, theirs) for ours, theirs in STARTUP_FIELDS.items()},
            "wall_s": result.wall_seconds, "env_steps": result.env_steps,
            "final_success_rate": result.eval_success_rate,
            "num_eval_targets": result.num_eval_targets,
            **crossings(read_metrics(result.run_dir))}


def crossings(m: dict) -> dict:
    """The held-out curve of a run's metrics and when it first reached each threshold."""
    keep = [i for i, v in enumerate(m["eval_success_rate"]) if math.isfinite(v)]
    curve = [[float(m["wall_seconds"][i]), int(m["env_steps"][i]),
              float(m["eval_success_rate"][i])] for i in keep]
    return {"thresholds": first_crossings(curve, THRESHOLDS), "curve": curve}


def from_run(name: str, path: Path) -> dict:
    """A finished run's entry, read from its files instead of training: ``path`` is a run
    directory (metrics.csv, summary.json, config.json) or a copy of its metrics CSV named
    ``*metrics.csv`` beside a ``*summary.json``. ValueError if the files are not there."""
    metrics = path / METRICS_CSV if path.is_dir() else path
    summary = path / "summary.json" if path.is_dir() else \
        path.with_name(path.name.replace("metrics.csv", "summary.json"))
    if not metrics.is_file():
        raise ValueError(f"--from-run {name}={path}: no metrics CSV at {metrics}")
    if not summary.is_file():
        raise ValueError(f"--from-run {name}={path}: no summary JSON at {summary} (the run "
                         f"did not finish, or copy its summary.json beside the CSV)")
    info = json.loads(summary.read_text())
    config = path / "config.json" if path.is_dir() else None
    return {"trainer": name, "flags": [], "source": str(path),
            "compile_s": info["compile_seconds"], "wall_s": info["wall_seconds"],
            **{ours: info[theirs] for ours, theirs in STARTUP_FIELDS.items() if theirs in info},
            "env_steps": info["env_steps"], "final_success_rate": info["eval_success_rate"],
            "num_eval_targets": info["num_eval_targets"],
            **({"config": json.loads(config.read_text())} if config and config.is_file()
               else {}),
            **crossings(read_metrics(metrics))}


def _fmt(hit: dict | None) -> str:
    return "-" if hit is None else f"{hit['wall_s']:.0f} s"


def main(argv: list[str]) -> None:
    own, trainers = split_groups(argv, "--trainer")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True)
    p.add_argument("--minutes", type=float, default=1.0)
    p.add_argument("--keep-runs", type=Path, default=None,
                   help="keep each trainer's run directory (checkpoint, metrics) under this "
                        "folder instead of a temporary one")
    p.add_argument("--from-run", action="append", default=[], metavar="NAME=PATH",
                   help="add a finished run (its directory, or its metrics CSV beside its "
                        "summary JSON) instead of training it; repeatable")
    p.add_argument("--note", default="", help="stored in the JSON: where and how it ran")
    args = p.parse_args(own)
    if not trainers and not args.from_run:
        p.error("name at least one --trainer NAME -- [train.py flags] or --from-run")
    finished = []
    for spec in args.from_run:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            p.error(f"--from-run takes NAME=PATH, got {spec!r}")
        try:
            finished.append(from_run(name, Path(path)))
        except (ValueError, KeyError, json.JSONDecodeError) as err:
            p.error(str(err))
    blob = {"benchmark": "time_to_success", "schema_version": 1,
            "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "device": device_info(), "versions": versions(TRAINING_PACKAGES),
            "minutes": args.minutes if trainers else None, "results": finished,
            **({"note": args.note} if args.note else {})}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(blob, indent=2))
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep_runs or Path(tmp)
        for name, flags in trainers:
            r = run_trainer(name, flags, args.minutes, root)
            blob["results"].append(r)
            # Written after every trainer, so a run cut short keeps the trainers it finished.
            Path(args.json).write_text(json.dumps(blob, indent=2))
            hits = ", ".join(f"{t}: {_fmt(v)}"
                             for t, v in r["thresholds"].items())
            print(f"{name}: final {100 * r['final_success_rate']:.1f}% after "
                  f"{r['wall_s']:.0f} s (compile {r['compile_s']:.0f} s) | {hits}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
