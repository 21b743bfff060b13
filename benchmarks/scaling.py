"""Data-parallel scaling: the training iteration's env steps/s and updates/s against devices.

    python benchmarks/scaling.py --devices 1 2 --num-envs 64 --batch-size 256 --json PATH \
        [--iterations 20] [--repeats 2] [--hidden 128] [--steps-per-iteration 16] \
        [--updates-per-step 1] [--time-to-minutes M]

Every row trains the same total ``--num-envs`` and ``--batch-size``, split over its device
count (``TrainConfig.devices``; 1 is the single-device program). Each row runs in its own
process (the parent starts no JAX backend), so that on a CPU it can split the host into
``--xla_force_host_platform_device_count`` devices (set for every row on the CPU, 1 for the
single-device row; on a GPU host the flag only touches the CPU and the rows use the GPUs).
``--repeats`` runs the rows in turn that many times and keeps each row's median, so that the
ratios compare runs made side by side on the same machine.

In each worker the iteration is lowered and compiled (timed apart, ``compile_s``), run once
to warm up (``learning_starts`` 0, so that its gradient updates run), then ``--iterations``
times, ended by ``block_until_ready``: env steps/s = num_envs * K * iterations / seconds,
updates/s = U * iterations / seconds (U updates per iteration, each over the whole batch).
``--time-to-minutes M`` also trains each row with ``train.py``'s loop for up to M minutes
(stopping at 99%) and reads when held-out pose success first reached 90/95/99% from its
metrics (wall-clock from before compilation); without it ``seconds_to`` is empty.

JSON (schema_version 1): {"benchmark": "scaling", "device", "gpus", "versions", "settings",
"rows": [{"devices", "num_envs", "batch_size", "env_steps_per_s", "updates_per_s",
"iteration_ms", "compile_s", "samples_env_steps_per_s", "seconds_to": {"0.9": s | null, ...}}],
"cost_per_env_step": {"<devices>": time per env step over the 1-device row's}}
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):   # run as a script: the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

THRESHOLDS = (0.9, 0.95, 0.99)
FAST = "--xla_cpu_use_fusion_emitters=false"


def config(args, devices: int, learning_starts: int = 0):
    from mjx_ur5.config import RunConfig, TrainConfig
    from mjx_ur5.learner.agent import LearnerConfig

    hidden = (args.hidden,) * 3
    return RunConfig(
        learner=LearnerConfig(actor_hidden=hidden, critic_hidden=hidden),
        train=TrainConfig(num_envs=args.num_envs, batch_size=args.batch_size,
                          steps_per_iteration=args.steps_per_iteration,
                          updates_per_step=args.updates_per_step,
                          learning_starts=learning_starts, devices=devices,
                          buffer_size=max(100_000, 4 * args.num_envs * args.steps_per_iteration)
                          // devices * devices))


def measure(args, devices: int) -> dict:
    """One row's throughput, in this process (its devices already forced)."""
    import jax

    from mjx_ur5.env.reach import make_env
    from mjx_ur5.training import sharding
    from mjx_ur5.training.loop import init_train_state, make_iteration

    cfg = config(args, devices)
    env = make_env(cfg.env)
    if devices == 1:
        state = init_train_state(env, cfg)
        program = make_iteration(env, cfg)
    else:
        mesh = sharding.make_mesh(devices)
        shapes, build = sharding.plan_sharded_train_state(env, cfg, mesh)
        state, program = build(), sharding.make_sharded_iteration(env, cfg, mesh)
    t0 = time.perf_counter()
    compiled = program.lower(state).compile()
    compile_s = time.perf_counter() - t0
    state, m = compiled(state)
    jax.block_until_ready(m)
    t0 = time.perf_counter()
    for _ in range(args.iterations):
        state, m = compiled(state)
    jax.block_until_ready(m)
    seconds = (time.perf_counter() - t0) / args.iterations
    assert bool(m["finite"]) and float(m["learning"]) == 1.0
    tc = cfg.train
    return {"devices": devices, "num_envs": tc.num_envs, "batch_size": tc.batch_size,
            "iteration_ms": 1e3 * seconds, "compile_s": compile_s,
            "env_steps_per_s": tc.env_steps_per_iteration / seconds,
            "updates_per_s": tc.updates_per_iteration / seconds}


def time_to(args, devices: int) -> dict:
    """Seconds from before compilation until held-out pose success first reached each
    threshold, in a ``train`` run of up to ``--time-to-minutes``."""
    import dataclasses

    from benchmarks.report import first_crossings
    from mjx_ur5.training.records import read_metrics
    from mjx_ur5.training.run import train

    cfg = config(args, devices, learning_starts=10_000)
    with tempfile.TemporaryDirectory() as root:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(
            cfg.train, run_dir=str(Path(root) / "run"), progress=False,
            time_limit_minutes=args.time_to_minutes, total_env_steps=10**10,
            eval_every=args.eval_every))
        result = train(cfg, log=lambda _: None,
                       stop_when=lambda s: float(s["pose_success_rate"]) >= THRESHOLDS[-1])
        m = read_metrics(result.run_dir)
    curve = [[float(w), int(s), float(p)] for w, s, p in
             zip(m["wall_seconds"], m["env_steps"], m["eval_pose_success_rate"], strict=True)
             if p == p]
    hits = first_crossings(curve, THRESHOLDS)
    return {str(t): None if hits[str(t)] is None else hits[str(t)]["wall_s"]
            for t in THRESHOLDS}


def worker(args) -> None:
    import jax

    import mjx_ur5  # noqa: F401  (XLA flag before JAX starts)
    from benchmarks.provenance import TRAINING_PACKAGES, device_info, versions

    row = measure(args, args.worker)
    row["seconds_to"] = time_to(args, args.worker) if args.time_to_minutes else {}
    gpus = len([d for d in jax.devices() if d.platform == "gpu"])
    print(json.dumps({"row": row, "device": device_info(), "gpus": gpus,
                      "versions": versions(TRAINING_PACKAGES)}), flush=True)


def run_row(argv: list[str], devices: int) -> dict:
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", FAST)
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}"
    proc = subprocess.run([sys.executable, __file__, *argv, "--worker", str(devices)],
                          env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"scaling: the {devices}-device row failed: "
                         f"{proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--devices", nargs="+", type=int, default=[1, 2])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--steps-per-iteration", type=int, default=16)
    p.add_argument("--updates-per-step", type=float, default=1.0)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--time-to-minutes", type=float, default=0.0)
    p.add_argument("--eval-every", type=int, default=200_000)
    p.add_argument("--json")
    p.add_argument("--worker", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return worker(args)
    if not args.json:
        p.error("--json PATH is required")
    passed = list(argv)
    samples: dict[int, list[dict]] = {d: [] for d in args.devices}
    for _ in range(args.repeats):
        for d in args.devices:
            got = run_row(passed, d)
            samples[d].append(got)
            r = got["row"]
            print(f"devices {d}: {r['env_steps_per_s']:10,.0f} env steps/s | "
                  f"{r['updates_per_s']:7,.1f} updates/s | compile {r['compile_s']:.1f} s",
                  flush=True)
    rows = []
    for d in args.devices:
        runs = [s["row"] for s in samples[d]]
        sps = [r["env_steps_per_s"] for r in runs]
        mid = sorted(runs, key=lambda r: r["env_steps_per_s"])[(len(runs) - 1) // 2]
        rows.append({**mid, "env_steps_per_s": statistics.median(sps),
                     "updates_per_s": statistics.median(r["updates_per_s"] for r in runs),
                     "samples_env_steps_per_s": sps})
    base = next((r for r in rows if r["devices"] == 1), None)
    cost = {str(r["devices"]): base["env_steps_per_s"] / r["env_steps_per_s"]
            for r in rows} if base else {}
    last = samples[args.devices[-1]][-1]
    blob = {"benchmark": "scaling", "schema_version": 1,
            "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "device": last["device"], "gpus": last["gpus"], "versions": last["versions"],
            "settings": {k: v for k, v in vars(args).items() if k not in ("json", "worker")},
            "rows": rows, "cost_per_env_step": cost}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(blob, indent=2))
    for d, c in cost.items():
        print(f"devices {d}: cost per env step {c:.3f} x the 1-device row's")


if __name__ == "__main__":
    main(sys.argv[1:])
