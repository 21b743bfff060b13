"""Wall-clock until the held-out success rate first reaches 90%, 95% and 99%.

    python benchmarks/time_to_success.py --json PATH --minutes 1.0 \
        --trainer td3 -- [train.py flags] --trainer ddpg -- [train.py flags]

Each trainer is a full ``train.py`` run (``mjx_ur5.training.run.train``) with a wall-clock
limit, evaluating on the held-out set every ``--eval-every`` env steps. The times are read from
its metrics.csv: ``wall_seconds`` counts from before compilation, so it includes compile time,
which is also reported apart (``compile_s``). A threshold never reached is ``null``.

JSON (schema_version 1): {"benchmark": "time_to_success", "device", "versions", "results":
[{"trainer", "flags", "compile_s", "wall_s", "env_steps", "final_success_rate",
"num_eval_targets", "thresholds": {"0.9": {"wall_s", "env_steps"} | null, ...},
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
from benchmarks.train_sps import device_info, versions  # noqa: E402
from mjx_ur5.cli import build_parser, config_from_args  # noqa: E402
from mjx_ur5.training.records import read_metrics  # noqa: E402
from mjx_ur5.training.run import train  # noqa: E402

THRESHOLDS = (0.9, 0.95, 0.99)


def run_trainer(name: str, flags: list[str], minutes: float, root: Path) -> dict:
    backend = jax.default_backend()
    parser = build_parser("time_to_success", backend)
    args = parser.parse_args([*flags, "--time-limit-minutes", str(minutes), "--run-dir",
                              str(root / name), "--no-progress"])
    result = train(config_from_args(args, backend), log=lambda msg: print(f"[{name}] {msg}"))
    m = read_metrics(result.run_dir)
    keep = [i for i, v in enumerate(m["eval_success_rate"]) if math.isfinite(v)]
    curve = [[m["wall_seconds"][i], int(m["env_steps"][i]), m["eval_success_rate"][i]]
             for i in keep]
    thresholds = {}
    for t in THRESHOLDS:
        hit = next((c for c in curve if c[2] >= t), None)
        thresholds[str(t)] = None if hit is None else {"wall_s": hit[0], "env_steps": hit[1]}
    return {"trainer": name, "flags": flags, "compile_s": result.compile_seconds,
            "wall_s": result.wall_seconds, "env_steps": result.env_steps,
            "final_success_rate": result.eval_success_rate,
            "num_eval_targets": result.num_eval_targets, "thresholds": thresholds,
            "curve": curve}


def _fmt(hit: dict | None) -> str:
    return "-" if hit is None else f"{hit['wall_s']:.0f} s"


def split_trainers(argv: list[str]) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """Own flags, then ('--trainer NAME -- flags...')* groups."""
    own, trainers = [], []
    i = 0
    while i < len(argv):
        if argv[i] == "--trainer":
            name = argv[i + 1]
            j = i + 2
            if j < len(argv) and argv[j] == "--":
                j += 1
            k = j
            while k < len(argv) and argv[k] != "--trainer":
                k += 1
            trainers.append((name, argv[j:k]))
            i = k
        else:
            own.append(argv[i])
            i += 1
    return own, trainers


def main(argv: list[str]) -> None:
    own, trainers = split_trainers(argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True)
    p.add_argument("--minutes", type=float, default=1.0)
    p.add_argument("--keep-runs", type=Path, default=None,
                   help="keep each trainer's run directory (checkpoint, metrics) under this "
                        "folder instead of a temporary one")
    args = p.parse_args(own)
    if not trainers:
        p.error("name at least one --trainer NAME -- [train.py flags]")
    blob = {"benchmark": "time_to_success", "schema_version": 1,
            "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "device": device_info(), "versions": versions(), "minutes": args.minutes,
            "results": []}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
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
