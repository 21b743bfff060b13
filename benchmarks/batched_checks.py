"""The safety shield's and the via planner's batch rules against running every branch.

    python benchmarks/batched_checks.py --json benchmarks/results/batched_checks_<date>.json \
        [--num-envs 256 4096] [--chunks 16 64] [--scene clutter.xml] [--repeats 3]

Over a batch, ``Shield.target`` and the planner's plan (``ViaPlanner.reset``) check every
env and run their costly branch (the shield's subset search, the search past the direct
move) only for the envs that need it, ``chunk`` at a time (``mjx_ur5/env/batching.py``).
This times, side by side in one process and compilation apart, for each batch size:

- ``shield``: the batch rule at each ``--chunks`` value and ``every_branch``, the one-env
  choice vmapped with both branches computed for every env (what ``lax.cond`` does under
  ``vmap``), on states at random poses in the allowable box (servo targets up to 0.2 rad
  ahead) with random actions; ``needs_branch``: the share whose whole step is not clear;
- ``plan``: ``ViaPlanner.reset`` (the env's reset plus the plan) the same way; the share
  that needs the search is the share of episodes whose plan is not the direct move.

Each time is the best of ``--repeats`` calls. The outputs of every variant are compared
with ``every_branch``'s (``max_abs_difference``).

Output: {"benchmark": "batched_checks", "schema_version", "timestamp", "date", "device",
"versions", "settings", "scene", "rows":
[{"check", "num_envs", "variant", "chunk", "seconds", "compile_seconds", "needs_branch",
"max_abs_difference"}]}.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import mjx_ur5  # noqa: E402,F401  (sets the XLA flags before JAX starts)
from benchmarks.provenance import ENV_PACKAGES, device_info, versions  # noqa: E402
from mjx_ur5.baselines.via import ViaPlanner  # noqa: E402
from mjx_ur5.env import make_env  # noqa: E402
from mjx_ur5.env.shield import Shield  # noqa: E402


def timed(fn, *args, repeats: int):
    """(output, compile seconds, best seconds of ``repeats`` calls) of ``jax.jit(fn)``."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_seconds = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return out, compile_seconds, best


def random_pose_states(env, count: int, seed: int = 0):
    """Reset states moved to random poses in the allowable box, each with servo targets up
    to 0.2 rad ahead, and random actions in [-1, 1]."""
    k_reset, k_q, k_lag, k_act = jax.random.split(jax.random.PRNGKey(seed), 4)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(k_reset, count))
    low = jnp.asarray(env.cfg.allowable_low, jnp.float32)
    high = jnp.asarray(env.cfg.allowable_high, jnp.float32)
    n = env.action_size
    q = jax.random.uniform(k_q, (count, n), minval=low, maxval=high)
    target = jnp.clip(q + jax.random.uniform(k_lag, (count, n), minval=-0.2, maxval=0.2),
                      low, high)
    data = states.pipeline_state
    states = states.replace(
        pipeline_state=data.replace(qpos=data.qpos.at[:, env.actuated_qpos_index].set(q)),
        info=dict(states.info, joint_target=target))
    return states, jax.random.uniform(k_act, (count, n), minval=-1.0, maxval=1.0)


def shield_rows(env, num_envs: int, chunks: list[int], repeats: int) -> list[dict]:
    states, actions = random_pose_states(env, num_envs)

    def every_branch(shield):
        def one(state, action):
            data = state.pipeline_state
            args = (env.joint_angles(data), data.qpos, state.info["joint_target"],
                    env.servo_target(state, action), state.info["obstacles"])
            return jnp.where(shield._clear(args[0], args[1], args[3], args[4]), args[3],
                             shield._fallback(*args))
        return jax.vmap(one)

    reference, c_ref, t_ref = timed(every_branch(Shield(env)), states, actions,
                                    repeats=repeats)
    wanted = jax.vmap(env.servo_target)(states, actions)
    needs = float(np.mean(~np.all(np.asarray(reference) == np.asarray(wanted), axis=1)))
    rows = [{"check": "shield", "num_envs": num_envs, "variant": "every_branch", "chunk": None,
             "seconds": t_ref, "compile_seconds": c_ref, "needs_branch": needs,
             "max_abs_difference": 0.0}]
    for chunk in chunks:
        out, c, t = timed(jax.vmap(Shield(env, chunk=chunk).target), states, actions,
                          repeats=repeats)
        rows.append({"check": "shield", "num_envs": num_envs, "variant": "batch_rule",
                     "chunk": chunk, "seconds": t, "compile_seconds": c,
                     "needs_branch": needs,
                     "max_abs_difference": float(np.abs(np.asarray(out - reference)).max())})
    return rows


def plan_rows(env, num_envs: int, chunks: list[int], repeats: int) -> list[dict]:
    keys = jax.random.split(jax.random.PRNGKey(1), num_envs)

    def every_branch(planner):
        def reset(key):
            state = env.reset(key)
            plan = planner._plan_one(*planner._plan_inputs(
                state.pipeline_state.qpos, state.info, state.metrics["clearance"]))
            return planner._plan_info(plan)
        return jax.vmap(reset)

    def plan_of(planner):
        return jax.vmap(lambda key: {k: v for k, v in planner.reset(key).info.items()
                                     if k in ("via", "via_goal", "via_index", "via_found",
                                              "via_margin", "via_passed")})

    reference, c_ref, t_ref = timed(every_branch(ViaPlanner(env)), keys, repeats=repeats)
    needs = float(np.mean(np.asarray(reference["via_index"]) != 0))
    rows = [{"check": "plan", "num_envs": num_envs, "variant": "every_branch", "chunk": None,
             "seconds": t_ref, "compile_seconds": c_ref, "needs_branch": needs,
             "max_abs_difference": 0.0}]
    for chunk in chunks:
        out, c, t = timed(plan_of(ViaPlanner(env, chunk=chunk)), keys, repeats=repeats)
        diff = max(float(np.abs(np.asarray(out[k], np.float64) -
                                np.asarray(reference[k], np.float64)).max()) for k in out)
        rows.append({"check": "plan", "num_envs": num_envs, "variant": "batch_rule",
                     "chunk": chunk, "seconds": t, "compile_seconds": c,
                     "needs_branch": needs, "max_abs_difference": diff})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", type=Path, required=True, help="where to write the results")
    p.add_argument("--num-envs", type=int, nargs="+", default=[256],
                   help="batch sizes to time")
    p.add_argument("--chunks", type=int, nargs="+", default=[16, 64],
                   help="rows per pass of the batch rules to time")
    p.add_argument("--scene", default="clutter.xml", help="obstacle scene")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per variant")
    p.add_argument("--checks", nargs="+", choices=("shield", "plan"),
                   default=["shield", "plan"], help="which checks to time")
    args = p.parse_args(argv)
    if min(args.num_envs) < 1 or min(args.chunks) < 1 or args.repeats < 1:
        p.error("--num-envs, --chunks and --repeats must be positive")
    env = make_env(scene=args.scene, action_mode="residual")
    if not env.has_obstacles:
        p.error(f"the scene {args.scene!r} has no obstacles: nothing to check")
    rows = []
    for num_envs in args.num_envs:
        for check in args.checks:
            made = (shield_rows if check == "shield" else plan_rows)(
                env, num_envs, args.chunks, args.repeats)
            for row in made:
                print(f"[batched_checks] {row['check']} {row['num_envs']} envs "
                      f"{row['variant']} chunk {row['chunk']}: {row['seconds']:.3f} s "
                      f"(compile {row['compile_seconds']:.1f} s, needs {row['needs_branch']:.2f},"
                      f" diff {row['max_abs_difference']:.2g})", flush=True)
            rows += made
    now = datetime.datetime.now(datetime.UTC)
    document = {"benchmark": "batched_checks", "schema_version": 1,
                "timestamp": now.isoformat(timespec="seconds"), "date": now.date().isoformat(),
                "device": device_info(), "versions": versions(ENV_PACKAGES),
                "settings": {k: v for k, v in vars(args).items() if k != "json"},
                "scene": args.scene, "rows": rows}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(document, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
