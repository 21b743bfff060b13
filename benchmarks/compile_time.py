"""Where a training run's start-up goes, phase by phase, under several XLA flag sets.

    python benchmarks/compile_time.py --json PATH [--xla-flags=default \
        --xla-flags=--xla_gpu_autotune_level=0 ...] [--iterations 10] [--parts] \
        [-- train.py flags]

On a GPU most of a one-minute training run can be start-up (docs/results.md, "Start-up and
compilation"). This script splits start-up into its phases and measures each apart, in
a fresh process per XLA flag set (``XLA_FLAGS`` is read once, when the backend starts), so the
sets are compared side by side in one run:

  backend_s            first ``jax.devices()`` (client and device start-up)
  env_s                ``make_env`` (model load, MJX model, the DH-site check)
  init_lower_s         tracing the initial state's program (reset, learner init) for its shapes
  init_s               lowering, compiling and running it
  iteration_lower_s    tracing and lowering the training iteration
  iteration_compile_s  XLA compiling it
  eval_lower_s / eval_compile_s   the same for the held-out evaluator (with
                       ``--eval-inline``, which evaluates inside the iteration: for the
                       program that starts the final evaluation)
  first_iteration_s    its first call (learning_starts forced to 0, so the updates run)
  env_part_* / step_part_* / update_part_*   with ``--parts``: the iteration's K env
                       steps (with and without their automatic resets) and its U gradient
                       updates lowered and compiled as programs of their own, to show
                       which part its compile time is
  physics_part_* / kinematics_part_*   with ``--parts``: MJX's share of the env steps,
                       their physics substeps alone and one batched ``mjx.kinematics``;
                       ``--parts-first`` compiles them before the iteration instead of after,
                       as a process compiles some things once and the first program pays
then ``--iterations`` calls are timed for env steps/s and updates/s (a flag set that compiles
faster but runs slower shows up here), and one evaluation call (``eval_s``).
Each phase is ``train.py``'s own (``loop.plan_train_state``, then the iteration and the
evaluator lowered from the state's shapes). ``startup_s`` is what ``train.py`` pays before its
first iteration: the trace and the two lowerings, then the largest of the three compiles
(train.py builds the initial state and compiles the evaluator in threads beside the iteration).

Each ``--xla-flags=SET`` (the ``=`` form, as the value itself starts with ``--``) adds one set;
``default`` (the only set if none is given) means XLA_FLAGS unset, so mjx_ur5 chooses (its GPU
start-up flag, and its CPU flag on jaxlib 0.5-0.10); ``''`` means XLA's own defaults; any other
value is put into XLA_FLAGS as given. The settings are
train.py's flags after ``--`` (default: the backend's preset). Never uses a compilation cache.

JSON (schema_version 1): {"benchmark": "compile_time", "device", "versions", "settings",
"results": [{"xla_flags", "backend_s", "env_s", "init_lower_s", "init_s", "iteration_lower_s",
"iteration_compile_s", "eval_lower_s", "eval_compile_s", "first_iteration_s", "startup_s",
"iteration_ms", "env_steps_per_s", "updates_per_s", "eval_s", "physics"[, "env_part_lower_s",
"env_part_compile_s", "step_part_lower_s", "step_part_compile_s", "update_part_lower_s",
"update_part_compile_s", "physics_part_lower_s", "physics_part_compile_s",
"kinematics_part_lower_s", "kinematics_part_compile_s"]} | {"xla_flags", "error"}]}
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):   # run as a script (and as its workers): the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.argsplit import split_dashdash  # noqa: E402
from benchmarks.provenance import TRAINING_PACKAGES, device_info, versions  # noqa: E402

DEFAULT = "default"


def worker(out: Path, train_flags: list[str], iterations: int, parts: bool = False,
           parts_first: bool = False) -> None:
    """Measure every phase in this process and write one result to ``out``."""
    t0 = time.perf_counter()
    import jax

    import mjx_ur5  # noqa: F401  (XLA flag before JAX starts)
    from mjx_ur5.cli import build_parser, config_from_args
    from mjx_ur5.env.reach import make_env
    from mjx_ur5.training.loop import make_iteration, plan_train_state, probe_restart
    from mjx_ur5.training.run import make_evaluator

    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    r: dict = {"xla_flags": os.environ.get("XLA_FLAGS"), "import_s": time.perf_counter() - t0}

    def timed(name, fn):
        t = time.perf_counter()
        value = fn()
        if name in ("init_s", "first_iteration_s", "eval_s"):
            jax.block_until_ready(value)
        r[name] = time.perf_counter() - t
        return value

    timed("backend_s", jax.devices)
    backend = jax.default_backend()
    args = build_parser("compile_time", backend).parse_args(train_flags)
    cfg = config_from_args(args, backend)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, learning_starts=0))
    env = timed("env_s", lambda: make_env(cfg.env))
    state_shape, build = timed("init_lower_s", lambda: plan_train_state(env, cfg))
    state = timed("init_s", build)
    if parts and parts_first:
        compile_parts(env, cfg, state_shape, timed)
    lowered = timed("iteration_lower_s", lambda: make_iteration(env, cfg).lower(state_shape))
    iteration = timed("iteration_compile_s", lowered.compile)
    if cfg.train.eval_inline:  # the iteration evaluates; the program beside it restarts that
        evaluate = probe_restart(env, cfg)
        eval_lowered = timed("eval_lower_s", lambda: evaluate.lower(state_shape))
    else:
        evaluate = make_evaluator(env, cfg)
        eval_lowered = timed("eval_lower_s", lambda: evaluate.lower(state_shape.policy,
                                                                    state_shape.normalizer))
    evaluate = timed("eval_compile_s", eval_lowered.compile)
    if parts and not parts_first:
        compile_parts(env, cfg, state_shape, timed)
    state, _ = timed("first_iteration_s", lambda: iteration(state))
    t = time.perf_counter()
    for _ in range(iterations):
        state, metrics = iteration(state)
    jax.block_until_ready((state, metrics))
    seconds = time.perf_counter() - t
    timed("eval_s", lambda: evaluate(state) if cfg.train.eval_inline else
          evaluate(state.policy, state.normalizer))
    tc = cfg.train
    r.update(
        device=device_info(),
        startup_s=startup_seconds(r),
        iteration_ms=1e3 * seconds / iterations,
        env_steps_per_s=iterations * tc.env_steps_per_iteration / seconds,
        updates_per_s=iterations * tc.updates_per_iteration / seconds,
        num_envs=tc.num_envs, batch_size=tc.batch_size,
        steps_per_iteration=tc.steps_per_iteration,
        updates_per_iteration=tc.updates_per_iteration, algo=cfg.learner.algo,
        hidden=list(cfg.learner.actor_hidden), num_eval_targets=tc.num_eval_targets,
        physics=cfg.env.physics)
    r["parts_first"] = parts and parts_first
    out.write_text(json.dumps(r))


def compile_parts(env, cfg, state_shape, timed) -> None:
    """Lower and compile each of ``iteration_parts`` under ``timed``'s names."""
    for name, (program, args) in iteration_parts(env, cfg, state_shape).items():
        part = timed(f"{name}_lower_s", lambda p=program, a=args: p.lower(*a))
        timed(f"{name}_compile_s", part.compile)


def iteration_parts(env, cfg, state_shape) -> dict:
    """Parts of the training iteration as programs of their own, with the shapes to lower
    them for: ``env_part``, its K auto-resetting batched env steps (given actions),
    ``step_part``, the same steps without the resets, and ``update_part``, its U gradient
    updates (each on a batch sampled from the buffer). Inside the env steps, MJX's own
    share: ``physics_part``, the K steps' physics substeps (the env's ``physics_step``:
    ``mjx.step``, or the chain step with ``--physics chain``) alone, as
    env_sps.py's raw rollout runs them, and ``kinematics_part``, one batched
    ``mjx.kinematics``, the part of ``mjx.step`` that a hand-written kinematic chain could
    replace."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from benchmarks.env_sps import make_physics_rollout
    from mjx_ur5.learner.agent import update
    from mjx_ur5.training.loop import batched_env

    tc = cfg.train
    venv = batched_env(env, cfg)
    model = env.mjx_model
    physics_part = make_physics_rollout(env.physics_step, cfg.env.physics_substeps,
                                        tc.steps_per_iteration)

    def kinematics_part(data):
        return jax.vmap(lambda d: mjx.kinematics(model, d))(data)

    def env_part(env_state, actions):
        return jax.lax.scan(lambda s, a: (venv.step(s, a), s.reward), env_state, actions)

    def step_part(env_state, actions):  # the same steps without the automatic resets
        step = jax.vmap(env.step)
        return jax.lax.scan(lambda s, a: (step(s, a), s.reward), env_state, actions)

    def update_part(learner, buffer, normalizer, key):
        def body(learner, k):
            k_sample, k_update = jax.random.split(k)
            learner, info = update(cfg.learner, learner, buffer.sample(k_sample, tc.batch_size),
                                   normalizer, k_update, None)
            return learner, info["critic_loss"]
        return jax.lax.scan(body, learner, jax.random.split(key, tc.updates_per_iteration))

    actions = jax.ShapeDtypeStruct((tc.steps_per_iteration, tc.num_envs, env.action_size),
                                   jnp.float32)
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    return {"env_part": (jax.jit(env_part), (state_shape.env_state, actions)),
            "step_part": (jax.jit(step_part), (state_shape.env_state, actions)),
            "update_part": (jax.jit(update_part), (state_shape.learner, state_shape.buffer,
                                                   state_shape.normalizer, key)),
            "physics_part": (jax.jit(physics_part), (state_shape.env_state.pipeline_state,)),
            "kinematics_part": (jax.jit(kinematics_part),
                                (state_shape.env_state.pipeline_state,))}


def startup_seconds(r: dict) -> float:
    """What train.py pays before its first iteration, from the phases measured apart: the
    evaluator and the initial state compile in threads beside the iteration, so only the
    largest of the three compiles counts."""
    return r["init_lower_s"] + r["iteration_lower_s"] + r["eval_lower_s"] + \
        max(r["iteration_compile_s"], r["eval_compile_s"], r["init_s"])


def run_set(flags: str, train_flags: list[str], iterations: int, timeout: float,
            parts: bool = False, parts_first: bool = False) -> dict:
    """One flag set in a fresh process: its result, or what went wrong."""
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    if flags != DEFAULT:
        env["XLA_FLAGS"] = flags
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, __file__, "--worker", str(out), "--iterations", str(iterations),
               *(["--parts"] if parts else []), *(["--parts-first"] if parts_first else []),
               "--", *train_flags]
        try:
            proc = subprocess.run(cmd, env=env, timeout=timeout, capture_output=True, text=True)
        except subprocess.TimeoutExpired:
            return {"xla_flags": flags, "error": f"no result within {timeout:.0f} s"}
        if proc.returncode != 0 or not out.is_file():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            return {"xla_flags": flags, "error": f"exit {proc.returncode}: {' | '.join(tail)}"}
        result = json.loads(out.read_text())
        result["xla_flags"] = flags if flags != DEFAULT else result["xla_flags"]
        result["xla_flags_set_by"] = "caller" if flags != DEFAULT else "mjx_ur5 (default)"
        return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", help="where to write the results (required unless --worker)")
    p.add_argument("--xla-flags", action="append", metavar="SET",
                   help=f"an XLA flag set to compare, one string, given as --xla-flags=SET; "
                        f"repeat for more sets; {DEFAULT!r} (the default): XLA_FLAGS unset")
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--timeout", type=float, default=300.0,
                   help="seconds one flag set may take")
    p.add_argument("--parts", action="store_true",
                   help="also lower and compile parts of the iteration as programs of "
                        "their own: its env steps (with and without resets), its gradient "
                        "updates, MJX's physics substeps and one batched mjx.kinematics")
    p.add_argument("--parts-first", action="store_true",
                   help="with --parts: compile the parts before the iteration and the "
                        "evaluator instead of after them, so that the parts, not the "
                        "iteration, pay for whatever a process compiles only once")
    p.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    return p


def main() -> None:
    argv, train_flags = split_dashdash(sys.argv[1:])
    p = build_parser()
    args = p.parse_args(argv)
    if args.worker:
        worker(args.worker, train_flags, args.iterations, args.parts, args.parts_first)
        return
    if not args.json:
        p.error("--json PATH is required")
    if args.parts_first and not args.parts:
        p.error("--parts-first orders the parts' compiles: give --parts too")

    results = []
    for flags in args.xla_flags or [DEFAULT]:
        r = run_set(flags, train_flags, args.iterations, args.timeout, args.parts,
                    args.parts_first)
        results.append(r)
        if "error" in r:
            print(f"XLA_FLAGS={flags!r}: {r['error']}", flush=True)
        else:
            print(f"XLA_FLAGS={flags!r}: start-up {r['startup_s']:.1f} s (init {r['init_s']:.1f}, "
                  f"lower {r['iteration_lower_s']:.1f}, compile {r['iteration_compile_s']:.1f}, "
                  f"eval compile {r['eval_compile_s']:.1f}) | {r['env_steps_per_s']:,.0f} env "
                  f"steps/s, {r['updates_per_s']:,.0f} updates/s", flush=True)
        # Written after every set: a run cut short keeps what it finished. The device is the
        # workers' (this process never starts a backend, so it holds no GPU memory).
        device = next((r["device"] for r in results if "device" in r), None)
        blob = {"benchmark": "compile_time", "schema_version": 1,
                "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "device": device, "versions": versions(TRAINING_PACKAGES),
                "settings": {"train_flags": train_flags, "iterations": args.iterations,
                             "parts": args.parts},
                "results": results}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(blob, indent=2))


if __name__ == "__main__":
    main()
