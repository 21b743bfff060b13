"""Control steps per second of the batched UR5 reach env, beside MJX's raw physics rate.

    python benchmarks/env_sps.py --num-envs 1 256 1024 4096 --json PATH [--steps N]
                                 [--no-flag-compare]

For each batch size two jit'd rollouts run from the same initial states (``reset`` with the same
key), each a ``lax.scan`` of ``--chunk`` control steps called repeatedly with its carry donated:

  env   ``AutoResetVmap(make_env(), num_envs).step`` with uniform random actions in [-1, 1],
        drawn inside the jit, state carried from step to step: what training runs.
  raw   ``vmap(fori_loop(physics_substeps, env.physics_step))`` (``mjx.step``) on the
        states' mjx.Data, servo targets left as reset set them: the physics alone.

Compile time (``jitted.lower(shapes)`` then ``.compile()``) is timed apart from the run; one
warm-up call, then ``--repeats`` timed runs of ``--steps`` control steps (or of about
``--seconds`` each), each ended by ``block_until_ready``. The env's and the raw runs take
turns, so that load from other processes falls on both alike, and the rates are from the
fastest run of each, the one least disturbed by such load (the median and the 1-minute load
average before and after are recorded to judge it by; so is each run's process CPU time).
``env_overhead`` = raw rate / env rate - 1, the env's cost on top of its physics.

Each batch size is measured in a child process of this script (``--worker``), so that this
process never holds the accelerator and survives what a size can do to a process: killed for
memory, or hung (jaxlib 0.10.2's CPU Cholesky can deadlock XLA's thread pool; see
``run_worker``). A child that gives no result within ``--worker-timeout`` s is killed and
started again up to ``--retries`` times; the failed attempts are recorded. A batch size whose
buffers do not fit the device's free memory is skipped, with the reason.

On a CPU the script also measures ``--flag-compare-envs`` with short settings twice: with the
XLA_FLAGS in force and in children with ``XLA_FLAGS=""`` (which mjx_ur5 leaves alone, so XLA's
default fusion emitters are used), to give the speed-up that mjx_ur5's CPU flag buys.

JSON written to ``--json`` (schema_version 1):
{
  "benchmark": "env_sps", "schema_version": 1,
  "timestamp": "2026-01-01T00:00:00+00:00",                   # UTC, ISO 8601
  "device": null | {"platform": "cpu"|"gpu"|..., "device_kind": str, "device_count": int,
                    "cpu_model": str, "cpu_cores": int},        # cores usable by the worker
  "versions": {"python", "jax", "jaxlib", "mujoco", "mujoco-mjx": str},
  "xla_flags": str | null,                                     # XLA_FLAGS in force
  "xla_flags_set_by_mjx_ur5": bool,                            # false: the caller set them
  "source": {"commit": str | null, "env_code_modified": bool | null},  # git; see ENV_CODE
  "settings": {"num_envs": [int], "steps": int | null, "seconds": float, "chunk": int,
               "repeats": int, "seed": int, "worker_timeout": float, "retries": int,
               "physics_substeps": int, "control_dt": float,
               "physics_timestep": float, "env_config": {EnvConfig fields}},
  "results": [                                                 # one per batch size, in order
    {"num_envs": int,
     "env": {"lower_s", "compile_s", "warmup_s": float, "steps": int,
             "run_s": [float], "cpu_s": [float],                # wall and process CPU time
             "control_steps_per_s": float, "physics_steps_per_s": float,  # fastest run
             "control_steps_per_s_median": float,
             "control_steps_per_cpu_s": float},                 # fastest run by CPU time
     "raw": {same keys as "env"},
     "env_overhead": float,                                     # 0.12 = env 12% slower
     "env_overhead_median": float, "env_overhead_cpu_time": float,
     "load_average": [float, float],                            # 1-min, before and after
     "failed_attempts": [str]}                                  # hung or killed workers
    | {"num_envs": int, "skipped": str, "failed_attempts": [str]}  # why it did not run
  ],
  "flag_compare": null | {                                     # CPU only
    "num_envs": [int], "settings": {"steps", "seconds", "chunk", "repeats"},
    "with_flag":    {"xla_flags": str, "results": [as "results" above]},
    "without_flag": {"xla_flags": str, "xla_flags_set_by_mjx_ur5": bool,
                     "results": [as "results" above]},
    "speedup": [{"num_envs": int, "env": float, "raw": float}]}  # with / without, sps ratio
}
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import gc
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# Read before mjx_ur5 is imported: importing it sets XLA_FLAGS when the caller has not.
XLA_FLAGS_FROM_CALLER = os.environ.get("XLA_FLAGS")

import jax  # noqa: E402

from mjx_ur5.env import AutoResetVmap, EnvConfig, make_env  # noqa: E402

if __package__ in (None, ""):   # run as `python benchmarks/env_sps.py`: the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.provenance import ENV_PACKAGES, device_info, versions  # noqa: E402

# XLA_FLAGS for the child without the CPU flag: set, so mjx_ur5 leaves it alone; empty, so
# every XLA option keeps its default.
NEUTRAL_XLA_FLAGS = ""
# What decides the measured env: its package files and the scenes, relative to the repository.
ENV_CODE = ("mjx_ur5/__init__.py", "mjx_ur5/_xla.py", "mjx_ur5/env", "scenes")
# Leave this share of the free memory unused when deciding whether a batch size fits.
MEMORY_HEADROOM = 0.9


class DoesNotFit(Exception):
    """A batch size whose buffers exceed the device's free memory."""


# --- command line ----------------------------------------------------------------------------
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line of this benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 256, 1024, 4096],
                        help="batch sizes to measure, in order")
    parser.add_argument("--json", type=Path, required=True, help="where to write the results")
    parser.add_argument("--steps", type=int, default=None,
                        help="control steps per timed run (rounded up to a multiple of "
                             "--chunk); default: enough for about --seconds")
    parser.add_argument("--seconds", type=float, default=2.0,
                        help="length of a timed run when --steps is not given")
    parser.add_argument("--chunk", type=int, default=20,
                        help="control steps per jit'd call (the scan length)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per rollout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-flag-compare", action="store_true",
                        help="skip the with/without-XLA-flag comparison (CPU only anyway)")
    parser.add_argument("--flag-compare-envs", type=int, nargs="+", default=[64, 1024],
                        help="batch sizes of the flag comparison")
    parser.add_argument("--flag-compare-seconds", type=float, default=4.0,
                        help="length of a timed run in the flag comparison")
    parser.add_argument("--flag-compare-chunk", type=int, default=1,
                        help="scan length in the flag comparison (~100x slower without it)")
    parser.add_argument("--worker-timeout", type=float, default=600.0,
                        help="seconds a batch size's worker process may take before it is "
                             "taken to hang, killed and started again")
    parser.add_argument("--retries", type=int, default=2,
                        help="new starts of a worker that hung or was killed")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.retries < 0 or args.worker_timeout <= 0:
        parser.error("--retries must be >= 0 and --worker-timeout > 0")
    for name in ("chunk", "repeats", "flag_compare_chunk"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.steps is not None and args.steps < 1:
        parser.error("--steps must be >= 1")
    if min(args.num_envs + args.flag_compare_envs) < 1:
        parser.error("batch sizes must be >= 1")
    return args


# --- what ran where --------------------------------------------------------------------------
def source_state() -> dict[str, Any]:
    """The git commit of the checkout and whether the env's code or scenes differ from it."""
    root = Path(__file__).resolve().parents[1]

    def git(*command: str) -> str:
        return subprocess.run(["git", *command], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()

    try:
        return {"commit": git("rev-parse", "HEAD"),
                "env_code_modified": bool(git("status", "--porcelain", *ENV_CODE))}
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "env_code_modified": None}


def free_memory_bytes(device: jax.Device) -> int | None:
    """Bytes the device can still allocate: the allocator's limit on a GPU, MemAvailable on CPU."""
    stats = device.memory_stats()
    if stats and "bytes_limit" in stats:
        return stats["bytes_limit"] - stats.get("bytes_in_use", 0)
    if device.platform == "cpu":
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return None


def tree_bytes(tree: Any) -> int:
    """Bytes of all leaves of a pytree of arrays or ShapeDtypeStructs."""
    return sum(math.prod(leaf.shape) * leaf.dtype.itemsize for leaf in jax.tree.leaves(tree))


def check_fits(needed_bytes: int, what: str) -> None:
    """Raise DoesNotFit if ``needed_bytes`` exceed the default device's free memory."""
    free = free_memory_bytes(jax.devices()[0])
    if free is not None and needed_bytes > MEMORY_HEADROOM * free:
        raise DoesNotFit(f"{what} needs {needed_bytes / 2**30:.2f} GiB, "
                         f"{free / 2**30:.2f} GiB free")


def is_out_of_memory(error: BaseException) -> bool:
    """True for the errors XLA raises when an allocation fails."""
    text = str(error)
    return isinstance(error, MemoryError) or "RESOURCE_EXHAUSTED" in text or \
        "out of memory" in text.lower()


# --- the two rollouts ------------------------------------------------------------------------
def make_env_rollout(batched: AutoResetVmap, chunk: int) -> Callable:
    """``(state, key) -> (state, key)``: ``chunk`` env steps with uniform random actions."""
    action_shape = (batched.num_envs, batched.action_size)

    def control_step(carry, _):
        state, key = carry
        key, action_key = jax.random.split(key)
        action = jax.random.uniform(action_key, action_shape, minval=-1.0, maxval=1.0)
        return (batched.step(state, action), key), None

    def rollout(carry):
        return jax.lax.scan(control_step, carry, length=chunk)[0]

    return rollout


def make_physics_rollout(substep: Callable, physics_substeps: int, chunk: int) -> Callable:
    """``data -> data``: ``chunk`` control steps of ``physics_substeps`` calls of ``substep``
    (``data -> data``, one env's physics timestep: the env's ``physics_step``) each."""

    def one_env(data):
        return jax.lax.fori_loop(0, physics_substeps, lambda _, d: substep(d), data)

    batched_step = jax.vmap(one_env)

    def control_step(data, _):
        return batched_step(data), None

    def rollout(data):
        return jax.lax.scan(control_step, data, length=chunk)[0]

    return rollout


@dataclasses.dataclass
class PreparedRollout:
    """A compiled, warmed-up rollout with its carry, and the times of its timed runs."""

    compiled: Any           # jax.stages.Compiled, carry -> carry, carry donated
    carry: Any              # the state the next call continues from
    chunk: int              # control steps per call
    calls: int              # calls per timed run
    lower_s: float          # trace + lower to StableHLO
    compile_s: float        # XLA compile
    warmup_s: float         # first call, block_until_ready included
    run_s: list[float]      # wall time of each timed run, block_until_ready included
    cpu_s: list[float]      # CPU time of this process (all threads) in each timed run


def prepare_rollout(rollout: Callable, make_carry: Callable[[], Any], carry_shapes: Any,
                    chunk: int, steps: int | None, seconds: float,
                    what: str) -> PreparedRollout:
    """Compile ``rollout`` for ``carry_shapes`` (timed apart), build its carry, warm it up once.

    A timed run will be ``ceil(steps / chunk)`` calls, or, without ``steps``, as many as the
    warm-up call's time says fill ``seconds``. Raises DoesNotFit when XLA's buffer sizes exceed
    the free memory.
    """
    jitted = jax.jit(rollout, donate_argnums=0)
    start = time.perf_counter()
    lowered = jitted.lower(carry_shapes)
    lowered_at = time.perf_counter()
    compiled = lowered.compile()
    compiled_at = time.perf_counter()
    memory = compiled.memory_analysis()
    if memory is not None:
        check_fits(memory.argument_size_in_bytes + memory.output_size_in_bytes
                   + memory.temp_size_in_bytes - memory.alias_size_in_bytes, what)
    carry = make_carry()
    warmup_start = time.perf_counter()
    carry = jax.block_until_ready(compiled(carry))
    warmup_s = time.perf_counter() - warmup_start
    calls = math.ceil(steps / chunk) if steps else max(1, math.ceil(seconds / warmup_s))
    return PreparedRollout(compiled, carry, chunk, calls, lowered_at - start,
                           compiled_at - lowered_at, warmup_s, [], [])


def time_interleaved(rollouts: list[PreparedRollout], repeats: int) -> None:
    """``repeats`` timed runs of each rollout, taking turns, so that load from other processes
    falls on all of them alike. Each run's wall and CPU time go to ``run_s`` and ``cpu_s``."""
    for _ in range(repeats):
        for rollout in rollouts:
            start, cpu_start = time.perf_counter(), time.process_time()
            carry = rollout.carry
            for _ in range(rollout.calls):
                carry = rollout.compiled(carry)
            rollout.carry = jax.block_until_ready(carry)
            rollout.run_s.append(time.perf_counter() - start)
            rollout.cpu_s.append(time.process_time() - cpu_start)


def rollout_record(rollout: PreparedRollout, num_envs: int,
                   physics_substeps: int) -> dict[str, Any]:
    """A timed rollout as JSON, with rates from its fastest run (and its median run)."""
    steps = rollout.calls * rollout.chunk
    control_steps_per_s = num_envs * steps / min(rollout.run_s)
    return {
        "lower_s": rollout.lower_s,
        "compile_s": rollout.compile_s,
        "warmup_s": rollout.warmup_s,
        "steps": steps,
        "run_s": rollout.run_s,
        "cpu_s": rollout.cpu_s,
        "control_steps_per_s": control_steps_per_s,
        "physics_steps_per_s": control_steps_per_s * physics_substeps,
        "control_steps_per_s_median": num_envs * steps / statistics.median(rollout.run_s),
        "control_steps_per_cpu_s": num_envs * steps / min(rollout.cpu_s),
    }


def measure_batch(num_envs: int, steps: int | None, seconds: float, chunk: int, repeats: int,
                  seed: int) -> dict[str, Any]:
    """Env and raw-physics rates at one batch size, or why the size was skipped."""
    env = make_env()
    batched = AutoResetVmap(env, num_envs)
    substeps = env.cfg.physics_substeps
    reset = jax.jit(batched.reset)
    reset_key = jax.random.PRNGKey(seed)
    make_env_carry = lambda: (reset(reset_key), jax.random.PRNGKey(seed + 1))  # noqa: E731
    state_shapes = jax.eval_shape(batched.reset, reset_key)
    load_before = os.getloadavg()[0]
    try:
        # Both rollouts' states, plus the fresh states the env draws at every step.
        check_fits(3 * tree_bytes(state_shapes), "the batched states")
        env_prepared = prepare_rollout(
            make_env_rollout(batched, chunk), make_env_carry, jax.eval_shape(make_env_carry),
            chunk, steps, seconds, "the env rollout")
        raw_prepared = prepare_rollout(
            make_physics_rollout(env.physics_step, substeps, chunk),
            lambda: reset(reset_key).pipeline_state, state_shapes.pipeline_state,
            chunk, steps, seconds, "the raw physics rollout")
        time_interleaved([env_prepared, raw_prepared], repeats)
    except DoesNotFit as error:
        return {"num_envs": num_envs, "skipped": str(error)}
    except Exception as error:
        if not is_out_of_memory(error):
            raise
        return {"num_envs": num_envs, "skipped": f"out of memory: {str(error)[:300]}"}
    finally:
        gc.collect()
    env_record = rollout_record(env_prepared, num_envs, substeps)
    raw_record = rollout_record(raw_prepared, num_envs, substeps)

    def overhead(rate: str) -> float:
        return raw_record[rate] / env_record[rate] - 1.0

    return {
        "num_envs": num_envs,
        "env": env_record,
        "raw": raw_record,
        "env_overhead": overhead("control_steps_per_s"),
        "env_overhead_median": overhead("control_steps_per_s_median"),
        "env_overhead_cpu_time": overhead("control_steps_per_cpu_s"),
        "load_average": [load_before, os.getloadavg()[0]],
    }


# --- one worker process per batch size ------------------------------------------------------
def worker_main(args: argparse.Namespace) -> None:
    """``--worker``: measure ``args.num_envs`` in this process and write what ran where."""
    document = {
        "device": device_info(),
        "versions": versions(ENV_PACKAGES),
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "xla_flags_set_by_mjx_ur5": XLA_FLAGS_FROM_CALLER is None and "XLA_FLAGS" in os.environ,
        "results": [],
    }
    for num_envs in args.num_envs:
        print(f"[env_sps] {num_envs} envs, XLA_FLAGS={document['xla_flags']!r} ...",
              file=sys.stderr, flush=True)
        document["results"].append(measure_batch(num_envs, args.steps, args.seconds, args.chunk,
                                                 args.repeats, args.seed))
    args.json.write_text(json.dumps(document) + "\n")


def run_worker(num_envs: int, steps: int | None, seconds: float, chunk: int, repeats: int,
               seed: int, timeout: float, retries: int,
               xla_flags: str | None = None) -> dict[str, Any]:
    """``num_envs`` measured by this script in a ``--worker`` child process; its document.

    A child per batch size keeps this process off the accelerator (so a GPU's memory is the
    child's alone) and survives what a batch size can do to a process: a kill for memory, or a
    hang. jaxlib 0.10.2's batched CPU Cholesky (``lapack_spotrf_ffi``, MJX's factorisation of
    the mass matrix) waits on sub-tasks that it queues to XLA's intra-op pool; when every
    thread of the pool waits so at once, none is left to run them and the process hangs for
    good (seen here twice on 2 cores at 4,096 envs, under gdb). A child that does not finish
    within ``timeout`` s is killed and started again, at most ``retries`` times. ``xla_flags``,
    when given, replaces XLA_FLAGS in the child.
    """
    env = dict(os.environ) if xla_flags is None else dict(os.environ, XLA_FLAGS=xla_flags)
    failures = []
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "worker.json"
        command = [sys.executable, str(Path(__file__).resolve()), "--worker", "--json", str(out),
                   "--num-envs", str(num_envs), "--seconds", str(seconds), "--chunk", str(chunk),
                   "--repeats", str(repeats), "--seed", str(seed),
                   *(["--steps", str(steps)] if steps else [])]
        for _ in range(retries + 1):
            try:
                completed = subprocess.run(command, env=env, timeout=timeout)
            except subprocess.TimeoutExpired:
                failures.append(f"no result within {timeout:g} s (hung?)")
                print(f"[env_sps] {num_envs} envs: {failures[-1]}", file=sys.stderr, flush=True)
                continue
            if completed.returncode == 0:
                document = json.loads(out.read_text())
                document["results"][0]["failed_attempts"] = failures
                return document
            failures.append(f"worker exited with status {completed.returncode}")
            if completed.returncode > 0:
                break  # a Python error: running it again would repeat it
    return {"results": [{"num_envs": num_envs, "skipped": "; ".join(failures),
                         "failed_attempts": failures}]}


def measure_all(sizes: list[int], steps: int | None, seconds: float, chunk: int, repeats: int,
                seed: int, timeout: float, retries: int,
                xla_flags: str | None = None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """What ran where (from the first worker that reported it) and the results of ``sizes``."""
    about, results = {}, []
    for num_envs in sizes:
        document = run_worker(num_envs, steps, seconds, chunk, repeats, seed, timeout, retries,
                              xla_flags)
        results += document.pop("results")
        about = about or document
    return about, results


# --- with and without the CPU flag -----------------------------------------------------------
def flag_compare(sizes: list[int], seconds: float, chunk: int, seed: int, timeout: float,
                 retries: int) -> dict[str, Any]:
    """Rates at ``sizes`` with the XLA flags now in force and with neutral XLA_FLAGS."""
    _, with_flag = measure_all(sizes, None, seconds, chunk, 1, seed, timeout, retries)
    without, without_flag = measure_all(sizes, None, seconds, chunk, 1, seed, timeout, retries,
                                        xla_flags=NEUTRAL_XLA_FLAGS)
    if without and without["xla_flags"] != NEUTRAL_XLA_FLAGS:
        raise RuntimeError(f"the child ran with XLA_FLAGS={without['xla_flags']!r}, not "
                           f"{NEUTRAL_XLA_FLAGS!r}: mjx_ur5 did not leave them alone")
    speedup = []
    for fast, slow in zip(with_flag, without_flag, strict=True):
        if "skipped" in fast or "skipped" in slow:
            continue
        speedup.append({
            "num_envs": fast["num_envs"],
            **{path: fast[path]["control_steps_per_s"] / slow[path]["control_steps_per_s"]
               for path in ("env", "raw")},
        })
    return {
        "num_envs": sizes,
        "settings": {"steps": None, "seconds": seconds, "chunk": chunk, "repeats": 1},
        "with_flag": {"xla_flags": os.environ.get("XLA_FLAGS"), "results": with_flag},
        "without_flag": {"xla_flags": without.get("xla_flags", NEUTRAL_XLA_FLAGS),
                         "xla_flags_set_by_mjx_ur5": without.get("xla_flags_set_by_mjx_ur5"),
                         "results": without_flag},
        "speedup": speedup,
    }


# --- output ----------------------------------------------------------------------------------
def results_table(results: list[dict[str, Any]]) -> str:
    """A plain-text table of ``results``."""
    header = (f"{'envs':>7} {'steps':>6} {'env ctrl/s':>12} {'raw ctrl/s':>12} "
              f"{'raw phys/s':>12} {'overhead':>9} {'(median)':>9} {'(cpu t)':>8} "
              f"{'env comp s':>10} {'raw comp s':>10}")
    lines = [header, "-" * len(header)]
    for row in results:
        if "skipped" in row:
            lines.append(f"{row['num_envs']:>7} skipped: {row['skipped']}")
            continue
        env, raw = row["env"], row["raw"]
        lines.append(
            f"{row['num_envs']:>7} {env['steps']:>6} {env['control_steps_per_s']:>12,.0f} "
            f"{raw['control_steps_per_s']:>12,.0f} {raw['physics_steps_per_s']:>12,.0f} "
            f"{row['env_overhead']:>8.1%} {row['env_overhead_median']:>9.1%} "
            f"{row['env_overhead_cpu_time']:>8.1%} {env['lower_s'] + env['compile_s']:>10.1f} "
            f"{raw['lower_s'] + raw['compile_s']:>10.1f}")
    return "\n".join(lines)


def speedup_table(comparison: dict[str, Any]) -> str:
    """A plain-text table of the with/without-flag comparison."""
    slow = {row["num_envs"]: row for row in comparison["without_flag"]["results"]}
    fast = {row["num_envs"]: row for row in comparison["with_flag"]["results"]}
    header = (f"{'envs':>7} {'env w/ flag':>12} {'env w/o':>10} {'x':>6} "
              f"{'raw w/ flag':>12} {'raw w/o':>10} {'x':>6}")
    lines = [header, "-" * len(header)]
    for row in comparison["speedup"]:
        n = row["num_envs"]
        lines.append(
            f"{n:>7} {fast[n]['env']['control_steps_per_s']:>12,.0f} "
            f"{slow[n]['env']['control_steps_per_s']:>10,.0f} {row['env']:>6.1f} "
            f"{fast[n]['raw']['control_steps_per_s']:>12,.0f} "
            f"{slow[n]['raw']['control_steps_per_s']:>10,.0f} {row['raw']:>6.1f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark, print its tables, write its JSON; return the JSON document.

    This process starts no JAX backend: every measurement runs in a ``--worker`` child.
    """
    args = parse_args(argv)
    if args.worker:
        worker_main(args)
        return {}
    cfg = EnvConfig()
    timestamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    about, results = measure_all(args.num_envs, args.steps, args.seconds, args.chunk,
                                 args.repeats, args.seed, args.worker_timeout, args.retries)
    document = {
        "benchmark": "env_sps",
        "schema_version": 1,
        "timestamp": timestamp,
        "device": about.get("device"),
        "versions": about.get("versions"),
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "xla_flags_set_by_mjx_ur5": XLA_FLAGS_FROM_CALLER is None and "XLA_FLAGS" in os.environ,
        "source": source_state(),
        "settings": {
            "num_envs": args.num_envs, "steps": args.steps, "seconds": args.seconds,
            "chunk": args.chunk, "repeats": args.repeats, "seed": args.seed,
            "worker_timeout": args.worker_timeout, "retries": args.retries,
            "physics_substeps": cfg.physics_substeps, "control_dt": cfg.control_dt,
            "physics_timestep": cfg.control_dt / cfg.physics_substeps,
            "env_config": dataclasses.asdict(cfg),
        },
        "results": results,
        "flag_compare": None,
    }
    device = document["device"] or {"device_kind": "?", "platform": "?", "cpu_model": "?",
                                    "cpu_cores": "?"}
    print(f"\n{device['device_kind']} ({device['platform']}), {device['cpu_model']}, "
          f"{device['cpu_cores']} cores; XLA_FLAGS={document['xla_flags']!r}")
    print(results_table(results))
    if device["platform"] == "cpu" and not args.no_flag_compare:
        comparison = flag_compare(args.flag_compare_envs, args.flag_compare_seconds,
                                  args.flag_compare_chunk, args.seed, args.worker_timeout,
                                  args.retries)
        document["flag_compare"] = comparison
        print(f"\nwith XLA_FLAGS={comparison['with_flag']['xla_flags']!r} vs "
              f"XLA_FLAGS={comparison['without_flag']['xla_flags']!r} (control steps/s)")
        print(speedup_table(comparison))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(document, indent=2) + "\n")
    print(f"\nwrote {args.json}")
    return document


if __name__ == "__main__":
    main()
