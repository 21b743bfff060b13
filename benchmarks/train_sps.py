"""Throughput of the full fused training iteration: env steps/s and gradient updates/s.

    python benchmarks/train_sps.py --algo td3 ddpg --num-envs 64 1024 --batch-size 256 4096 \
        --json PATH [--iterations 20] [--steps-per-iteration 16] [--updates-per-step 1]

For each (algo, num_envs, batch_size) the jit'd iteration of ``mjx_ur5.training.loop`` is
lowered and compiled (timed apart), run once to warm up (past ``learning_starts`` so that the
gradient updates really run), then ``--iterations`` times, ended by ``block_until_ready``.
Rates: env steps/s = num_envs * K * iterations / seconds; updates/s likewise with U = K *
updates_per_step updates per iteration; ``update_ms`` is the time of one iteration's updates
measured apart (an iteration with the env steps only, subtracted).

JSON (schema_version 1): {"benchmark": "train_sps", "device": {...}, "versions": {...},
"settings": {...}, "results": [{"algo", "num_envs", "batch_size", "hidden", "compile_s",
"iteration_ms", "env_steps_per_s", "updates_per_s", "collect_ms"}]}
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

import mjx_ur5  # noqa: F401  (XLA flag before JAX starts)
from mjx_ur5.config import RunConfig, TrainConfig
from mjx_ur5.env.reach import make_env
from mjx_ur5.learner.agent import LearnerConfig
from mjx_ur5.training.loop import init_train_state, make_iteration

if __package__ in (None, ""):   # run as `python benchmarks/train_sps.py`: the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.provenance import TRAINING_PACKAGES, device_info, versions  # noqa: E402


def measure(algo: str, num_envs: int, batch_size: int, hidden: int, k: int, ups: float,
            iterations: int) -> dict:
    def config(updates_per_step):
        return RunConfig(
            learner=LearnerConfig(algo=algo, actor_hidden=(hidden,) * 3,
                                  critic_hidden=(hidden,) * 3),
            train=TrainConfig(num_envs=num_envs, batch_size=batch_size, steps_per_iteration=k,
                              updates_per_step=updates_per_step, learning_starts=0,
                              buffer_size=max(100_000, 4 * num_envs * k)))

    cfg = config(ups)
    env = make_env(cfg.env)
    out = {"algo": algo, "num_envs": num_envs, "batch_size": batch_size, "hidden": hidden,
           "steps_per_iteration": k, "updates_per_iteration": cfg.train.updates_per_iteration}
    timings = {}
    for label, c in (("full", cfg), ("collect", config(0.0))):
        state = init_train_state(env, c)
        t0 = time.perf_counter()
        compiled = make_iteration(env, c).lower(state).compile()
        compile_s = time.perf_counter() - t0
        state, m = compiled(state)
        jax.block_until_ready(m)
        t0 = time.perf_counter()
        for _ in range(iterations):
            state, m = compiled(state)
        jax.block_until_ready(m)
        timings[label] = (time.perf_counter() - t0) / iterations
        if label == "full":
            out["compile_s"] = compile_s
    seconds = timings["full"]
    out.update(iteration_ms=1e3 * seconds, collect_ms=1e3 * timings["collect"],
               env_steps_per_s=num_envs * k / seconds,
               updates_per_s=cfg.train.updates_per_iteration / seconds,
               update_ms=1e3 * max(seconds - timings["collect"], 0.0)
               / max(cfg.train.updates_per_iteration, 1))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", nargs="+", default=["td3", "ddpg"], choices=["td3", "ddpg"])
    p.add_argument("--num-envs", nargs="+", type=int, default=[64, 256])
    p.add_argument("--batch-size", nargs="+", type=int, default=[256])
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--steps-per-iteration", type=int, default=16)
    p.add_argument("--updates-per-step", type=float, default=1.0)
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--json", required=True)
    args = p.parse_args()
    results = []
    for algo in args.algo:
        for n in args.num_envs:
            for b in args.batch_size:
                r = measure(algo, n, b, args.hidden, args.steps_per_iteration,
                            args.updates_per_step, args.iterations)
                results.append(r)
                print(f"{algo:5s} envs {n:6d} batch {b:6d}: compile {r['compile_s']:5.1f} s | "
                      f"{r['env_steps_per_s']:12,.0f} env steps/s | {r['updates_per_s']:8,.0f} "
                      f"updates/s | {r['update_ms']:.2f} ms/update", flush=True)
    blob = {"benchmark": "train_sps", "schema_version": 1,
            "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "device": device_info(), "versions": versions(TRAINING_PACKAGES),
            "settings": {k: v for k, v in vars(args).items() if k != "json"},
            "results": results}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(blob, indent=2))


if __name__ == "__main__":
    main()
