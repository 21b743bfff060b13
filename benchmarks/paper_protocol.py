"""The paper's own protocol (Algorithm 1, ``--preset paper``) over several seeds, judged on
1,000 held-out targets.

    python benchmarks/paper_protocol.py --json PATH --seeds 0 1 2 [--keep-runs DIR] \
        [--from-run SEED=RUN_DIR ...] [-- train.py flags]

Each seed is ``python train.py --preset paper --seed S`` (one env, batch 512, one update per
env step, the one-step target, 215 episodes of 200 steps: 43,000 env steps; extra train.py
flags after ``--``, e.g. ``--total-env-steps 200000``), or a run that already finished
(``--from-run``). Its final checkpoint is then evaluated as ``eval.py`` does, on the held-out
set ``target_set_keys(--eval-seed, --eval-targets)`` (default seed 0, 1,000 targets).

JSON: {"benchmark": "paper_protocol", "device", "versions", "date", "eval_seed",
"eval_targets", "seeds": [{"seed", "run_dir", "env_steps", "wall_s", "compile_s", "config",
"eval": {"pose_success_rate", "pose_success_ci95", "success_rate", "success_ci95",
"pose_failures"}, "curve": [[env_steps, eval_arrival, eval_pose, q_mean,
episode_return_mean], ...] (training-time evaluations on its own held-out set)}]}.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
from pathlib import Path

import mjx_ur5  # noqa: F401  (the CPU XLA flag before JAX starts)

if __package__ in (None, ""):   # run as a script: the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.provenance import TRAINING_PACKAGES, device_info, versions  # noqa: E402
from mjx_ur5.cli import build_parser, config_from_args  # noqa: E402
from mjx_ur5.env import make_env  # noqa: E402
from mjx_ur5.evaluation.evaluate import checkpoint_actor, evaluate  # noqa: E402
from mjx_ur5.evaluation.metrics import pose_failure_causes, success_summary  # noqa: E402
from mjx_ur5.evaluation.policy import load_policy  # noqa: E402
from mjx_ur5.jsonutil import clean_json  # noqa: E402
from mjx_ur5.training.records import read_metrics  # noqa: E402
from mjx_ur5.training.run import train  # noqa: E402


def train_seed(seed: int, run_dir: Path, flags: list[str]) -> Path:
    """``train.py --preset paper --seed S`` into ``run_dir``; returns it."""
    given = ["--seed", str(seed), "--run-dir", str(run_dir), "--no-progress", *flags]
    cfg = config_from_args(build_parser("paper_protocol", "paper").parse_args(given), "paper")
    train(cfg, log=lambda msg: print(f"[seed {seed}] {msg}", flush=True))
    return run_dir


def judge(seed: int, run_dir: Path, eval_seed: int, eval_targets: int) -> dict:
    """The run's final checkpoint on the held-out set, and its training curve."""
    policy = load_policy(run_dir)
    act, params = checkpoint_actor(policy)
    env = make_env(policy.config.env)
    per_episode = evaluate(env, act, params, eval_seed, eval_targets).per_episode
    arrival, pose = success_summary(per_episode["success"]), \
        success_summary(per_episode["pose_success"])
    summary = json.loads((run_dir / "summary.json").read_text())
    m = read_metrics(run_dir)
    curve = [[int(m["env_steps"][i]), float(m["eval_success_rate"][i]),
              float(m["eval_pose_success_rate"][i]), float(m["q_mean"][i]),
              float(m["episode_return_mean"][i])]
             for i in range(len(m["env_steps"])) if math.isfinite(m["eval_success_rate"][i])]
    return {"seed": seed, "run_dir": str(run_dir), "env_steps": policy.step,
            "wall_s": summary["wall_seconds"], "compile_s": summary["compile_seconds"],
            "config": json.loads(policy.config.dumps()),
            "eval": {"pose_success_rate": pose["rate"], "pose_success_ci95": pose["ci95"],
                     "success_rate": arrival["rate"], "success_ci95": arrival["ci95"],
                     "pose_failures": pose_failure_causes(
                         per_episode, policy.config.env.orientation_threshold)},
            "curve": curve}


def main(argv: list[str]) -> None:
    flags = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--keep-runs", type=Path, default=Path("runs/paper_protocol"),
                   help="folder of the seeds' run directories")
    p.add_argument("--from-run", action="append", default=[], metavar="SEED=RUN_DIR",
                   help="judge a finished run of that seed instead of training it")
    p.add_argument("--eval-seed", type=int, default=0)
    p.add_argument("--eval-targets", type=int, default=1000)
    args = p.parse_args(argv)
    given = {}
    for spec in args.from_run:
        seed, sep, path = spec.partition("=")
        if not sep or not seed.isdigit():
            p.error(f"--from-run takes SEED=RUN_DIR, got {spec!r}")
        given[int(seed)] = Path(path)
    results = []
    for seed in args.seeds:
        run_dir = given.get(seed) or train_seed(seed, args.keep_runs / f"seed{seed}", flags)
        results.append(judge(seed, run_dir, args.eval_seed, args.eval_targets))
        r = results[-1]["eval"]
        print(f"seed {seed}: {results[-1]['env_steps']:,} env steps | pose success "
              f"{100 * r['pose_success_rate']:.1f}%, arrival {100 * r['success_rate']:.1f}% "
              f"on {args.eval_targets} targets", flush=True)
    document = {"benchmark": "paper_protocol", "schema_version": 1,
                "date": datetime.date.today().isoformat(), "device": device_info(),
                "versions": versions(TRAINING_PACKAGES), "eval_seed": args.eval_seed,
                "eval_targets": args.eval_targets, "seeds": results}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(clean_json(document), indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
