"""A fixed-capacity circular replay buffer of device arrays, carried inside the training state."""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Transition:
    """One batch of transitions; every field has the same leading axis (n,)."""

    obs: jnp.ndarray        # (n, obs) observation s_t
    action: jnp.ndarray     # (n, action) action a_t taken (with exploration noise)
    reward: jnp.ndarray     # (n,) r_t
    next_obs: jnp.ndarray   # (n, obs) s_{t+1} reached by the step (before any reset)
    discount: jnp.ndarray   # (n,) 0 where s_{t+1} is terminal (arrival), else 1; a time-limit
                            # truncation keeps 1, so the learner bootstraps through it


@flax.struct.dataclass
class ReplayBuffer:
    """Circular storage; ``size`` entries from index 0 are valid, ``insert`` is the next slot."""

    data: Transition        # each field (capacity, ...)
    insert: jnp.ndarray     # () int32
    size: jnp.ndarray       # () int32

    @property
    def capacity(self) -> int:
        return self.data.reward.shape[0]

    @classmethod
    def create(cls, capacity: int, obs_size: int, action_size: int) -> ReplayBuffer:
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        data = Transition(
            obs=jnp.zeros((capacity, obs_size)),
            action=jnp.zeros((capacity, action_size)),
            reward=jnp.zeros((capacity,)),
            next_obs=jnp.zeros((capacity, obs_size)),
            discount=jnp.zeros((capacity,)),
        )
        return cls(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def add(self, batch: Transition) -> ReplayBuffer:
        """Write ``batch`` (n <= capacity) at the insert slot, wrapping around."""
        n = batch.reward.shape[0]
        if n > self.capacity:
            raise ValueError(f"cannot add {n} transitions to a buffer of capacity "
                             f"{self.capacity}")
        index = (self.insert + jnp.arange(n)) % self.capacity
        data = jax.tree.map(lambda store, new: store.at[index].set(new), self.data, batch)
        return self.replace(data=data, insert=(self.insert + n) % self.capacity,
                            size=jnp.minimum(self.size + n, self.capacity))

    def sample(self, key: jax.Array, batch_size: int) -> Transition:
        """``batch_size`` transitions drawn uniformly, with replacement, from valid entries."""
        index = jax.random.randint(key, (batch_size,), 0, jnp.maximum(self.size, 1))
        return jax.tree.map(lambda store: store[index], self.data)
