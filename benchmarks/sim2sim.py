"""Export a checkpoint and run it in C MuJoCo, each as a fresh process, timed end to end.

    python benchmarks/sim2sim.py --checkpoint runs/cpu_default_pose --out DIR \
        --json benchmarks/results/sim2sim_cpu_default_pose.json [--num-targets 1000]
        [--seed 0] [-- SIM2SIM_FLAGS ...]

Runs ``python -m mjx_ur5.export --checkpoint CKPT --out DIR`` and then ``python -m
mjx_ur5.sim2sim --policy DIR --num-targets N --seed S --json JSON [SIM2SIM_FLAGS]`` one after
the other, and adds to the sim2sim report's ``timing`` the wall-clock seconds of each process
from its start to its exit (Python start-up and imports included): ``export_wall_s``,
``sim2sim_wall_s`` and ``export_and_sim2sim_wall_s``, with ``device`` (host CPU, cores) and
``versions``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from provenance import cpu_model, versions

from mjx_ur5.jsonutil import dumps_report


def timed(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, check=True)
    return time.perf_counter() - t0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--json", required=True, type=Path)
    p.add_argument("--num-targets", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("rest", nargs=argparse.REMAINDER, help="-- then extra sim2sim flags")
    args = p.parse_args()
    extra = args.rest[1:] if args.rest[:1] == ["--"] else args.rest
    export_s = timed([sys.executable, "-m", "mjx_ur5.export", "--checkpoint", args.checkpoint,
                      "--out", str(args.out)])
    sim_s = timed([sys.executable, "-m", "mjx_ur5.sim2sim", "--policy", str(args.out),
                   "--num-targets", str(args.num_targets), "--seed", str(args.seed),
                   "--json", str(args.json), *extra])
    report = json.loads(args.json.read_text())
    report["timing"].update(export_wall_s=export_s, sim2sim_wall_s=sim_s,
                            export_and_sim2sim_wall_s=export_s + sim_s)
    report["device"] = {"cpu_model": cpu_model(), "cpu_cores": len(os.sched_getaffinity(0))}
    report["versions"] = versions(("jax", "mujoco", "gymnasium", "onnx", "onnxruntime",
                                   "numpy"))
    args.json.write_text(dumps_report(report))
    print(f"export {export_s:.1f} s + sim2sim {sim_s:.1f} s = {export_s + sim_s:.1f} s "
          f"wall on {report['device']['cpu_cores']} cores of {report['device']['cpu_model']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
