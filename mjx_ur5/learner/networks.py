"""Actor and critic networks of the paper's Figs. 2-3, in Flax linen."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax.numpy as jnp


class Actor(nn.Module):
    """phi(s | eta): observation -> dense ReLU layers -> tanh action in [-1, 1]."""

    action_size: int
    hidden: Sequence[int] = (256, 256, 256)

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:  # (..., obs) -> (..., action)
        x = obs
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.tanh(nn.Dense(self.action_size)(x))


class Critic(nn.Module):
    """Q(s, a | xi): state and action in -> dense ReLU layers -> one linear Q value."""

    hidden: Sequence[int] = (256, 256, 256)

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:  # -> (...,)
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]
