"""What the SHA-256 digest costs per checkpoint save, for the CPU and GPU presets' state sizes.

    python benchmarks/checkpoint_digest.py --presets cpu gpu --repeats 3 \
        --json benchmarks/results/checkpoint_digest_cpu_2026-12-17.json

Every checkpoint of a run is Orbax's save of the whole ``TrainState`` (learner, targets,
optimisers, the replay buffer, normaliser, env states), the policy and the config, followed by
``write_digests``, which reads back every file of the step and records its size and SHA-256
(``mjx_ur5.checkpoints``); restoring hashes the items it reads again (``verify``). For each
preset the script builds a state of the preset's shapes (``plan_train_state``, traced, not
compiled) filled with random values, as a run's full replay buffer is (zeros would compress),
and times, ``--repeats`` times taking turns so that load from other processes falls on all
alike, each into a fresh directory:

  save_s     ``Checkpointer.save`` + ``wait``, as ``train.py`` saves: Orbax, then the digest
  save_call_s  its part before ``save`` returns; in a run Orbax writes the rest in the
             background while training goes on, and the digest is taken when the next
             ``save`` (or the end of the run) waits for it, in the training loop's thread
  orbax_s    the same with ``write_digests`` replaced by a no-op: the save without the digest
  digest_s   ``write_digests`` alone on the finished step (its files just written, so in the
             page cache, as they are right after a save)
  verify_s   ``verify`` of the step's state and policy (what a restore adds)

``digest_share`` is median digest_s over median orbax_s (0.05: the digest makes a save 5%
dearer) and ``digest_mb_per_s`` the bytes hashed per second, beside SHA-256 of bytes already
in memory (``hash``), which leaves out reading the files. The 1-minute load average is
recorded before and after.

JSON (schema_version 1): {"benchmark": "checkpoint_digest", "schema_version", "timestamp",
"device", "versions", "hash": {"openssl", "sha_ni", "sha256_mb_per_s_in_memory"},
"settings", "load_average",
"results": [{"preset", "num_envs", "buffer_size", "state_bytes", "checkpoint_bytes",
"checkpoint_files", "save_s", "save_call_s", "orbax_s", "digest_s", "verify_s" (each
{"samples", "median", "min"}), "digest_share", "digest_mb_per_s"}]}
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import shutil
import ssl
import statistics
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):   # run as a script: the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mjx_ur5  # noqa: E402,F401  (XLA flag before JAX starts)

PACKAGES = ("jax", "jaxlib", "orbax-checkpoint", "tensorstore")
MEASURES = ("save_s", "save_call_s", "orbax_s", "digest_s", "verify_s")


def preset_config(preset: str):
    """The RunConfig ``train.py --preset PRESET`` gets with no other flag, on one device."""
    from mjx_ur5.cli import build_parser, config_from_args

    cfg = config_from_args(build_parser("checkpoint_digest", preset).parse_args([]), preset)
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, devices=1))


def random_state(cfg, seed: int = 0):
    """A TrainState of ``cfg``'s shapes and dtypes holding random values, and its bytes."""
    import jax
    import numpy as np

    from mjx_ur5.env.reach import make_env
    from mjx_ur5.training.loop import plan_train_state

    shapes, _ = plan_train_state(make_env(cfg.env), cfg)
    rng = np.random.default_rng(seed)

    def fill(s):
        dtype = np.dtype(s.dtype)
        if dtype == np.bool_:
            value = rng.random(s.shape) < 0.5
        elif np.issubdtype(dtype, np.integer):
            info = np.iinfo(dtype)
            value = rng.integers(max(info.min, -2**31), min(info.max, 2**31 - 1), s.shape,
                                 dtype=dtype, endpoint=True)
        else:
            value = rng.standard_normal(s.shape, dtype=np.float32).astype(dtype)
        return jax.device_put(value)

    state = jax.tree.map(fill, shapes)
    return state, sum(leaf.nbytes for leaf in jax.tree.leaves(state))


def one_round(state, policy, cfg, root: Path, step: int) -> dict[str, float]:
    """One sample of each measure, each save into a directory of its own; the saves with and
    without the digest swap places from one round to the next."""
    from mjx_ur5 import checkpoints

    out: dict[str, float] = {}
    order = (("save_s", True), ("orbax_s", False))
    for name, digest in order if step % 2 else order[::-1]:
        run_dir = root / f"{name}-{step}"
        step_dir = run_dir / checkpoints.CHECKPOINT_DIRNAME / str(step)
        saver = checkpoints.Checkpointer(run_dir, max_to_keep=1)
        real = checkpoints.write_digests
        if not digest:
            checkpoints.write_digests = lambda step_dir, info=None: step_dir / checkpoints.DIGESTS
        try:
            t = time.perf_counter()
            saver.save(step, state, policy, cfg)
            if digest:
                out["save_call_s"] = time.perf_counter() - t
            saver.wait()
            out[name] = time.perf_counter() - t
        finally:
            checkpoints.write_digests = real
            saver.close()
        if digest:
            t = time.perf_counter()
            checkpoints.verify(step_dir, ("state", "policy"))
            out["verify_s"] = time.perf_counter() - t
        else:
            t = time.perf_counter()
            checkpoints.write_digests(step_dir)
            out["digest_s"] = time.perf_counter() - t
            files = checkpoints._item_files(step_dir)
            out["files"], out["bytes"] = len(files), sum(f.stat().st_size for f in files)
        shutil.rmtree(run_dir)
    return out


def measure(preset: str, repeats: int, root: Path) -> dict:
    from mjx_ur5.training.run import policy_tree

    cfg = preset_config(preset)
    state, state_bytes = random_state(cfg)
    policy = policy_tree(state)
    one_round(state, policy, cfg, root, 0)  # warm-up: Orbax's first save sets itself up
    rounds = [one_round(state, policy, cfg, root, step) for step in range(1, repeats + 1)]
    row = {"preset": preset, "num_envs": cfg.train.num_envs,
           "buffer_size": cfg.train.buffer_size, "state_bytes": state_bytes,
           "checkpoint_bytes": rounds[-1]["bytes"], "checkpoint_files": rounds[-1]["files"]}
    for name in MEASURES:
        samples = [r[name] for r in rounds]
        row[name] = {"samples": samples, "median": statistics.median(samples),
                     "min": min(samples)}
    row["digest_share"] = row["digest_s"]["median"] / row["orbax_s"]["median"]
    row["digest_mb_per_s"] = row["checkpoint_bytes"] / 1e6 / row["digest_s"]["median"]
    return row


def sha256_mb_per_s(megabytes: int = 64, repeats: int = 3) -> float:
    """SHA-256 of random bytes already in memory, the fastest of ``repeats``: what hashing
    alone costs, without reading the files."""
    import hashlib

    data = os.urandom(megabytes * 10**6)
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        hashlib.sha256(data).hexdigest()
        best = min(best, time.perf_counter() - t)
    return megabytes / best


def sha_ni() -> bool | None:
    """Whether the CPU has the SHA extensions OpenSSL's SHA-256 uses (None: unknown)."""
    try:
        return " sha_ni" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return None


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=["cpu", "gpu"], choices=["cpu", "gpu"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--dir", type=Path, default=None,
                   help="where to write the checkpoints (default: a temporary folder)")
    p.add_argument("--note", default=None, help="a note recorded in the JSON")
    p.add_argument("--json", type=Path, required=True)
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error("--repeats must be at least 1")

    from benchmarks.provenance import device_info, versions
    from mjx_ur5._xla import quiet_library_logs

    quiet_library_logs(False)
    load_before = os.getloadavg()[0]
    results = []
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        for preset in args.presets:
            row = measure(preset, args.repeats, Path(tmp))
            results.append(row)
            print(f"{preset}: {row['checkpoint_bytes'] / 1e6:,.0f} MB in "
                  f"{row['checkpoint_files']} files | save {row['save_s']['median']:.2f} s = "
                  f"Orbax {row['orbax_s']['median']:.2f} s + digest "
                  f"{row['digest_s']['median']:.2f} s ({row['digest_share']:.1%}, "
                  f"{row['digest_mb_per_s']:,.0f} MB/s) | verify "
                  f"{row['verify_s']['median']:.2f} s", flush=True)
    blob = {"benchmark": "checkpoint_digest", "schema_version": 1,
            "timestamp": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "device": device_info(), "versions": versions(PACKAGES),
            "hash": {"openssl": ssl.OPENSSL_VERSION, "sha_ni": sha_ni(),
                     "sha256_mb_per_s_in_memory": sha256_mb_per_s()},
            "settings": {"presets": args.presets, "repeats": args.repeats,
                         "command": f"python benchmarks/checkpoint_digest.py --presets "
                                    f"{' '.join(args.presets)} --repeats {args.repeats} "
                                    f"--json {args.json}"},
            "load_average": [load_before, os.getloadavg()[0]],
            "results": results}
    if args.note:
        blob["note"] = args.note
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(blob, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main(sys.argv[1:])
