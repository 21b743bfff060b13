"""Start-up of ``train.py``: fresh processes of one or more checkouts, timed side by side.

    python benchmarks/startup.py --json PATH [--rounds 3] [--tree NAME=DIR ...] \
        [-- train.py flags]

A change to how a run starts (what is lowered first, what compiles beside what) is judged by
the seconds a user waits before training, which the phases timed apart
(``compile_time.py``) do not show: they leave out the threads' contention for the
interpreter. Each round runs ``train.py`` once per tree, in turn, as a fresh process with the
compilation cache off, so that every tree sees the same drift of a shared machine. A tree is a
directory holding a ``train.py`` (default: this checkout, named ``this``); to compare a change
with the commit before it, check that commit out into a second directory and name both.
The run is short: the train.py flags after ``--``, if any, else ``--total-env-steps`` of two
held-out evaluations of the backend's preset.

Per run: ``process_wall_s`` (process start to exit), ``compile_s`` and ``setup_s`` (from
train.py's ``summary.json``: the iteration's lowering and compile with the state and the
evaluator built beside it, and what came before them), ``first_eval_wall_s`` (the run's
wall-clock at its first held-out evaluation, from ``metrics.csv``) and ``returncode``.

JSON (schema_version 1): {"benchmark": "startup", "device", "timestamp", "versions", "settings":
{"rounds", "train_flags"}, "trees": [{"name", "commit", "modified"}], "runs": [{"tree", "round",
"process_wall_s", "compile_s", "setup_s", "first_eval_wall_s", "returncode"}], "summary":
[{"tree", "runs", "median_process_wall_s", "median_compile_s", "median_first_eval_wall_s"}]}
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):   # run as a script: the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.argsplit import split_dashdash  # noqa: E402
from benchmarks.provenance import TRAINING_PACKAGES, device_info, versions  # noqa: E402
from benchmarks.race import cold_cache_env  # noqa: E402
from mjx_ur5.training.records import METRICS_CSV, read_metrics  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def parse_tree(text: str) -> tuple[str, Path]:
    """``NAME=DIR`` as (name, directory); the directory must hold a train.py."""
    name, sep, folder = text.partition("=")
    if not sep or not name or not folder:
        raise argparse.ArgumentTypeError(f"{text!r}: give a tree as NAME=DIR")
    path = Path(folder).resolve()
    if not (path / "train.py").is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: {path} holds no train.py")
    return name, path


def tree_info(name: str, path: Path) -> dict:
    """A tree as the results name it: its git commit and whether its files differ from it
    (None where it is no git checkout), not its path on this machine. A folder inside a
    checkout but not its top (a copy of some files, say) is no checkout of its own: the
    commit and the changes of the checkout around it are not the folder's."""
    def git(*args):
        proc = subprocess.run(["git", "-C", str(path), *args], capture_output=True, text=True)
        return proc.stdout.strip() if proc.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    own = top is not None and Path(top).resolve() == path.resolve()
    commit = git("rev-parse", "--short", "HEAD") if own else None
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"name": name, "commit": commit,
            "modified": None if status is None else bool(status)}


def default_train_flags() -> list[str]:
    """``--total-env-steps`` of two evaluations of the preset train.py picks on this machine's
    backend, asked of a child process so that this one never starts a backend."""
    from mjx_ur5.config import backend_defaults

    backend = subprocess.run([sys.executable, "-c", "import jax; print(jax.default_backend())"],
                             capture_output=True, text=True, check=True).stdout.split()[-1]
    return ["--total-env-steps", str(2 * backend_defaults(backend)["train"]["eval_every"])]


def first_eval_wall(metrics: Path) -> float | None:
    """The wall-clock of the first row of a run's metrics CSV (the file, or its run
    directory) that holds a held-out evaluation; None without one."""
    if not (metrics / METRICS_CSV if metrics.is_dir() else metrics).is_file():
        return None
    m = read_metrics(metrics)
    evaluated = ~np.isnan(m["eval_pose_success_rate"])
    return float(m["wall_seconds"][evaluated][0]) if evaluated.any() else None


def time_run(tree: Path, train_flags: list[str], timeout: float) -> dict:
    """One fresh ``train.py`` process of ``tree``: its seconds, or what went wrong."""
    env = cold_cache_env()
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        t0 = time.perf_counter()
        try:
            proc = subprocess.run([sys.executable, "train.py", "--run-dir", str(run_dir),
                                   *train_flags], cwd=tree, env=env, capture_output=True,
                                  text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {"returncode": None, "error": f"no exit within {timeout:.0f} s"}
        wall = time.perf_counter() - t0
        result = {"returncode": proc.returncode, "process_wall_s": wall,
                  "first_eval_wall_s": first_eval_wall(run_dir)}
        summary = run_dir / "summary.json"
        if proc.returncode != 0 or not summary.is_file():
            result["error"] = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
            return result
        blob = json.loads(summary.read_text())
        result.update(compile_s=blob["compile_seconds"], setup_s=blob["setup_seconds"])
        return result


def summarise(trees: list[tuple[str, Path]], runs: list[dict]) -> list[dict]:
    """Per tree: how many runs finished and the medians of their seconds."""
    out = []
    for name, _ in trees:
        done = [r for r in runs if r["tree"] == name and r["returncode"] == 0]

        def median(key, done=done):
            values = [r[key] for r in done if r.get(key) is not None]
            return statistics.median(values) if values else None

        out.append({"tree": name, "runs": len(done),
                    "median_process_wall_s": median("process_wall_s"),
                    "median_compile_s": median("compile_s"),
                    "median_first_eval_wall_s": median("first_eval_wall_s")})
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", required=True, type=Path, help="where to write the results")
    p.add_argument("--rounds", type=int, default=3,
                   help="runs of each tree, taken in turn")
    p.add_argument("--tree", action="append", type=parse_tree, metavar="NAME=DIR",
                   help="a checkout whose train.py to time; repeat to compare several "
                        "(default: this checkout, as 'this')")
    p.add_argument("--timeout", type=float, default=600.0,
                   help="seconds one run may take")
    return p


def main(argv: list[str] | None = None) -> int:
    argv, train_flags = split_dashdash(sys.argv[1:] if argv is None else argv)
    p = build_parser()
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error(f"--rounds {args.rounds}: give 1 or more")
    trees = args.tree or [("this", ROOT)]
    if len({name for name, _ in trees}) != len(trees):
        p.error("give each --tree its own NAME")
    train_flags = train_flags or default_train_flags()
    document = {"benchmark": "startup", "schema_version": 1,
                "versions": versions(TRAINING_PACKAGES),
                "settings": {"rounds": args.rounds, "train_flags": train_flags},
                "trees": [tree_info(name, path) for name, path in trees],
                "runs": []}
    for round_ in range(args.rounds):
        for name, path in trees:
            r = {"tree": name, "round": round_, **time_run(path, train_flags, args.timeout)}
            document["runs"].append(r)
            if r.get("error"):
                print(f"[startup] {name} round {round_}: {r['error']}", flush=True)
            else:
                print(f"[startup] {name} round {round_}: process {r['process_wall_s']:.1f} s, "
                      f"compile {r['compile_s']:.1f} s, first evaluation at "
                      f"{r['first_eval_wall_s'] or float('nan'):.1f} s", flush=True)
            document["summary"] = summarise(trees, document["runs"])
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(document, indent=1))   # after every run
    # The device, asked last: a backend started here would hold GPU memory the runs need.
    document["device"] = device_info()
    document["timestamp"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    args.json.write_text(json.dumps(document, indent=1))
    print(f"[startup] wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
