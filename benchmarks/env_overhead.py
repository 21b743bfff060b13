"""Where the env's time goes on top of its physics: one rollout per part, same harness as env_sps.

    python benchmarks/env_overhead.py --num-envs 1 64 1024 --json PATH

Each variant is a jit'd ``lax.scan`` of control steps at one batch size, timed by
``env_sps.time_rollout`` (compile apart, one warm-up, median of ``--repeats`` runs):

  physics            vmap(fori_loop(physics_substeps, mjx.step)), the raw physics
  physics+kin        the same plus one ``mjx.kinematics`` per control step (the env runs one
                     after its hard stop, and ``reset`` runs another)
  env.step           ``vmap(UR5Reach.step)`` with random actions, no wrapper, no resets
  reset              ``vmap(UR5Reach.reset)`` alone, once per control step
  AutoResetVmap      the training wrapper: env.step, a fresh reset of every env, a select
  reset-when-done    a PROTOTYPE wrapper (defined below, not part of mjx_ur5): the same
                     semantics, but the resets run under ``lax.cond`` only when an env is done,
                     and only on the done envs (compacted to ``--max-resets`` slots) unless
                     more than that are done at once

Episode clocks start staggered (``info['step'] = i % episode_length``) so that, as in a long
training run, about 1/episode_length of the envs truncate at every step; only the prototype's
time depends on that.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import env_sps
import jax
import jax.numpy as jnp
from brax.envs.base import State
from mujoco import mjx

from mjx_ur5.env import AutoResetVmap, UR5Reach, make_env

if __package__ in (None, ""):   # run as `python benchmarks/env_overhead.py`: repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.provenance import ENV_PACKAGES, device_info, versions  # noqa: E402


class ResetWhenDone(AutoResetVmap):
    """PROTOTYPE of a cheaper AutoResetVmap with the same results, for measurement only.

    ``AutoResetVmap.step`` resets every env at every step and keeps the fresh state only where
    an env is done. Here the batch-level ``lax.cond`` skips the resets when no env is done; when
    at most ``max_resets`` are, only those are reset (gathered by ``jnp.nonzero`` into a fixed
    number of slots and scattered back); when more are, every env is reset as before.
    """

    def __init__(self, env, num_envs: int, max_resets: int):
        super().__init__(env, num_envs)
        self.max_resets = min(max_resets, num_envs)

    def step(self, state: State, action: jax.Array) -> State:
        stepped = jax.vmap(self.env.step)(state, action)
        done = stepped.done.astype(bool)
        done_count = done.sum()
        branch = jnp.where(done_count == 0, 0, jnp.where(done_count <= self.max_resets, 1, 2))
        episode_keys = [key for key in stepped.info if key not in
                        ("truncation", "terminated", "final_obs")]

        def carried(s: State):
            return s.pipeline_state, s.obs, {key: s.info[key] for key in episode_keys}

        def no_reset(s: State):
            return carried(s)

        def reset_few(s: State):
            slots = jnp.nonzero(done, size=self.max_resets, fill_value=self.num_envs)[0]
            fresh = jax.vmap(self.env.reset)(s.info["rng"][jnp.minimum(slots,
                                                                         self.num_envs - 1)])
            scatter = lambda old, new: old.at[slots].set(new, mode="drop")  # noqa: E731
            return jax.tree.map(scatter, carried(s), carried(fresh))

        def reset_all(s: State):
            fresh = jax.vmap(self.env.reset)(s.info["rng"])

            def where_done(new, old):
                return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)

            return jax.tree.map(where_done, carried(fresh), carried(s))

        pipeline_state, obs, info = jax.lax.switch(branch, (no_reset, reset_few, reset_all),
                                                   stepped)
        info.update(truncation=stepped.info["truncation"], terminated=stepped.info["terminated"],
                    final_obs=stepped.obs)
        return stepped.replace(pipeline_state=pipeline_state, obs=obs, info=info)


def staggered_reset(batched: AutoResetVmap, key: jax.Array) -> State:
    """A batched reset whose episode clocks are spread over the episode length."""
    state = batched.reset(key)
    clocks = jnp.arange(batched.num_envs, dtype=jnp.int32) % batched.env.cfg.episode_length
    state.info["step"] = clocks
    return state


def random_actions(key: jax.Array, batched: AutoResetVmap) -> tuple[jax.Array, jax.Array]:
    """The next key and actions (num_envs, action_size) uniform in [-1, 1]."""
    key, action_key = jax.random.split(key)
    action = jax.random.uniform(action_key, (batched.num_envs, batched.action_size),
                                minval=-1.0, maxval=1.0)
    return key, action


def batched_physics(model: mjx.Model, substeps: int) -> Callable:
    """``data -> data``: vmap of ``substeps`` ``mjx.step`` of ``model``."""
    return jax.vmap(lambda d: jax.lax.fori_loop(0, substeps, lambda _, x: mjx.step(model, x), d))


def variants(env: UR5Reach, batched: AutoResetVmap, max_resets: int) -> dict[str, Callable]:
    """Control-step functions ``(state, key) -> (state, key)`` of each part, by name."""
    model, substeps = env.mjx_model, env.cfg.physics_substeps
    physics = batched_physics(model, substeps)
    kinematics = jax.vmap(lambda d: mjx.kinematics(model, d))
    prototype = ResetWhenDone(env, batched.num_envs, max_resets)

    def physics_only(state, key):
        return state.replace(pipeline_state=physics(state.pipeline_state)), key


    def physics_kinematics(state, key):
        return state.replace(pipeline_state=kinematics(physics(state.pipeline_state))), key

    def env_step(state, key):
        key, action = random_actions(key, batched)
        return jax.vmap(env.step)(state, action), key

    def reset_only(state, key):
        fresh = jax.vmap(env.reset)(state.info["rng"])
        fresh.info["final_obs"] = fresh.obs
        return fresh, key

    def wrapper(step_fn):
        def control_step(state, key):
            key, action = random_actions(key, batched)
            return step_fn(state, action), key
        return control_step

    return {
        "physics": physics_only,
        "physics+kin": physics_kinematics,
        "env.step": env_step,
        "reset": reset_only,
        "AutoResetVmap": wrapper(batched.step),
        "reset-when-done": wrapper(prototype.step),
    }


def scan_of(control_step: Callable, chunk: int) -> Callable:
    """``carry -> carry``: ``chunk`` calls of ``control_step(state, key)``."""
    def rollout(carry):
        return jax.lax.scan(lambda c, _: (control_step(*c), None), carry, length=chunk)[0]
    return rollout


def measure(num_envs: int, args: argparse.Namespace) -> dict[str, Any]:
    """Control steps/s of every variant at ``num_envs``, their timed runs taking turns."""
    env = make_env()
    batched = AutoResetVmap(env, num_envs)
    reset = jax.jit(lambda key: staggered_reset(batched, key))
    # A fresh carry per variant: the rollouts donate theirs.
    make_carry = lambda: (reset(jax.random.PRNGKey(args.seed)),  # noqa: E731
                          jax.random.PRNGKey(args.seed + 1))
    shapes = jax.eval_shape(make_carry)
    prepared = {}
    for name, control_step in variants(env, batched, args.max_resets).items():
        print(f"[env_overhead] {num_envs} envs: {name}", file=sys.stderr, flush=True)
        prepared[name] = env_sps.prepare_rollout(scan_of(control_step, args.chunk), make_carry,
                                                 shapes, args.chunk, args.steps, args.seconds,
                                                 name)
    load_before = os.getloadavg()[0]
    env_sps.time_interleaved(list(prepared.values()), args.repeats)
    return {
        "num_envs": num_envs,
        "variants": {name: env_sps.rollout_record(rollout, num_envs, env.cfg.physics_substeps)
                     for name, rollout in prepared.items()},
        "load_average": [load_before, os.getloadavg()[0]],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024])
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--chunk", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-resets", type=int, default=32,
                        help="reset slots of the reset-when-done prototype")
    args = parser.parse_args()
    document = {
        "benchmark": "env_overhead",
        "schema_version": 1,
        "timestamp": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "device": device_info(),
        "versions": versions(ENV_PACKAGES),
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "settings": {key: value for key, value in vars(args).items() if key != "json"},
        "results": [measure(n, args) for n in args.num_envs],
    }
    for row in document["results"]:
        base = row["variants"]["physics"]["control_steps_per_s"]
        print(f"\n{row['num_envs']} envs        control steps/s   time per step vs physics")
        for name, record in row["variants"].items():
            rate = record["control_steps_per_s"]
            print(f"  {name:<16} {rate:>14,.0f}   {base / rate:>6.2f}x")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(document, indent=2) + "\n")


if __name__ == "__main__":
    main()
