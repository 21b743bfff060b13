"""Batching and automatic reset for the reach environment, explicit about what resets do.

Brax's stock ``AutoResetWrapper`` restores each env's *first* state, so a reach env would keep
its first target forever (it keeps ``info['first_pipeline_state']`` from ``reset`` and puts it
back). ``AutoResetVmap`` instead draws a fresh start and target
from each env's own key on every reset.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper


class AutoResetVmap(Wrapper):
    """A batch of ``num_envs`` environments; each one that ends starts a fresh episode.

    ``reset(rng)`` takes one key and returns a batched State (leading axis num_envs).
    ``step(state, action)`` takes actions (num_envs, action_size). In the returned State,
    ``reward``, ``done``, ``metrics`` and ``info['truncation'|'terminated']`` describe the step
    just taken; where ``done`` is 1 the ``obs`` and ``pipeline_state`` are already those of
    the new episode, and ``info['final_obs']`` (num_envs, obs_size) holds the observation
    reached by the step, which is what a learner must bootstrap from.
    """

    def __init__(self, env: Env, num_envs: int):
        super().__init__(env)
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = num_envs

    def reset(self, rng: jax.Array) -> State:
        state = jax.vmap(self.env.reset)(jax.random.split(rng, self.num_envs))
        state.info["final_obs"] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        if action.shape != (self.num_envs, self.env.action_size):
            raise ValueError(f"actions must have shape ({self.num_envs}, "
                             f"{self.env.action_size}), got {action.shape}")
        stepped = jax.vmap(self.env.step)(state, action)
        fresh = jax.vmap(self.env.reset)(stepped.info["rng"])
        done = stepped.done.astype(bool)

        def where_done(new, old):
            mask = done.reshape(done.shape + (1,) * (old.ndim - 1))
            return jnp.where(mask, new, old)

        pipeline_state = jax.tree.map(where_done, fresh.pipeline_state, stepped.pipeline_state)
        obs = where_done(fresh.obs, stepped.obs)
        # Per-episode bookkeeping (key, step count, servo targets, d_p) restarts; the flags
        # saying how the step ended are kept.
        info = {key: where_done(fresh.info[key], value) for key, value in stepped.info.items()
                if key not in ("truncation", "terminated", "final_obs")}
        info.update(truncation=stepped.info["truncation"], terminated=stepped.info["terminated"],
                    final_obs=stepped.obs)
        return stepped.replace(pipeline_state=pipeline_state, obs=obs, info=info)
