"""Running mean and variance of observations (Chan et al.'s parallel update), as a pytree."""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Normalizer:
    """Observation statistics; ``apply`` standardises with them. Lives in the checkpoint."""

    mean: jnp.ndarray   # (obs,)
    var: jnp.ndarray    # (obs,)
    count: jnp.ndarray  # () number of observations seen
    enabled: bool = flax.struct.field(pytree_node=False, default=True)

    @classmethod
    def create(cls, size: int, enabled: bool = True) -> Normalizer:
        return cls(jnp.zeros(size), jnp.ones(size), jnp.zeros(()), enabled)

    def update(self, batch: jnp.ndarray, axis_name: str | None = None) -> Normalizer:
        """Fold a batch (n, obs) into the statistics; identity when disabled.

        ``axis_name``: inside ``shard_map``, ``batch`` is this device's share of the batch;
        counts and sums are summed over that mesh axis, so every device folds in the whole
        batch and keeps the same statistics.
        """
        if not self.enabled:
            return self
        if axis_name is None:
            n = batch.shape[0]
            batch_mean = batch.mean(0)
            batch_var = batch.var(0)
        else:
            n = batch.shape[0] * jax.lax.axis_size(axis_name)
            batch_mean = jax.lax.psum(batch.sum(0), axis_name) / n
            batch_var = jax.lax.psum(((batch - batch_mean) ** 2).sum(0), axis_name) / n
        total = self.count + n
        delta = batch_mean - self.mean
        mean = self.mean + delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        return self.replace(mean=mean, var=m2 / total, count=total)

    def apply(self, obs: jnp.ndarray) -> jnp.ndarray:
        """(obs - mean) / std, clipped to +-10; identity when disabled."""
        if not self.enabled:
            return obs
        return jnp.clip((obs - self.mean) / jnp.sqrt(self.var + 1e-8), -10.0, 10.0)
