"""Actor and critic networks of the paper's Figs. 2-3, in Flax linen."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class Actor(nn.Module):
    """phi(s | eta): observation -> dense ReLU layers -> tanh action in [-1, 1]."""

    action_size: int
    hidden: Sequence[int] = (256, 256, 256)
    final_init: float = 0.0
    """> 0: the output layer's weights and biases start uniform in +-final_init (Lillicrap et
    al. 2016 use 3e-3), so the first actions are near 0; 0: Flax's default initialisers."""

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:  # (..., obs) -> (..., action)
        x = obs
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        if self.final_init > 0:
            init = _symmetric_uniform(self.final_init)
            out = nn.Dense(self.action_size, kernel_init=init, bias_init=init)
        else:
            out = nn.Dense(self.action_size)
        return nn.tanh(out(x))


def _symmetric_uniform(scale: float):
    """A Flax initialiser drawing uniformly from [-scale, scale)."""
    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -scale, scale)
    return init


class Critic(nn.Module):
    """Q(s, a | xi): state and action in -> dense ReLU layers -> one linear Q value, or with
    ``atoms`` > 0 the logits of a categorical distribution of the return over that many atoms."""

    hidden: Sequence[int] = (256, 256, 256)
    atoms: int = 0

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        # -> (...,), or (..., atoms) logits
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        if self.atoms:
            return nn.Dense(self.atoms)(x)
        return nn.Dense(1)(x)[..., 0]
