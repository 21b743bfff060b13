"""n-step transitions from a chunk of consecutive batched env steps.

For transition t of one env, with m = the number of steps until the first of: n steps, the
episode's end (arrival or time limit), or the end of the chunk,

    reward   = sum_{i<m} gamma^i r_{t+i}
    next_obs = s_{t+m}                       (the state reached before any reset)
    discount = gamma^(m-1) * (0 if the episode ended by arrival at step t+m-1 else 1)

so that the learner's unchanged target ``y = r + gamma * discount * Q'(s', a')`` is the n-step
target ``sum_{i<m} gamma^i r_{t+i} + gamma^m Q'(s_{t+m}, a')``. With n = 1 every transition is
returned unchanged. The actions stay those taken at t, so the extra steps are on-policy only
approximately (the usual bias of n-step returns in off-policy learners, small for small n).
"""

from __future__ import annotations

import jax.numpy as jnp

from mjx_ur5.learner.replay import Transition


def n_step_transitions(chunk: Transition, done: jnp.ndarray, gamma: float,
                       n: int) -> Transition:
    """``chunk`` fields (T, num_envs, ...) in time order; ``done`` (T, num_envs), 1 where the
    step ended the episode (arrival or truncation). Returns the same shapes."""
    if n < 1:
        raise ValueError(f"n-step must be >= 1, got {n}")
    if n == 1:
        return chunk
    horizon = chunk.reward.shape[0]

    def shifted(x: jnp.ndarray, i: int) -> jnp.ndarray:
        """x[t + i] at row t, zeros past the chunk's end."""
        if i == 0:
            return x
        pad = jnp.zeros((min(i, horizon),) + x.shape[1:], x.dtype)
        return jnp.concatenate([x[i:], pad])

    reward = jnp.zeros_like(chunk.reward)
    next_obs = chunk.next_obs
    discount = chunk.discount
    alive = jnp.ones_like(chunk.reward)      # no episode end before step t + i
    for i in range(n):
        in_chunk = (jnp.arange(horizon) + i < horizon).astype(reward.dtype)
        in_chunk = in_chunk.reshape((horizon,) + (1,) * (reward.ndim - 1))
        use = alive * in_chunk                # step t + i belongs to this n-step return
        reward = reward + use * gamma**i * shifted(chunk.reward, i)
        take = use[..., None] > 0
        next_obs = jnp.where(take, shifted(chunk.next_obs, i), next_obs)
        discount = jnp.where(use > 0, gamma**i * shifted(chunk.discount, i), discount)
        alive = alive * (1.0 - shifted(done, i))
    return chunk.replace(reward=reward, next_obs=next_obs, discount=discount)
