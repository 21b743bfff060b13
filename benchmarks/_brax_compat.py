"""COMPATIBILITY SHIM for running Brax 0.14.2's trainers on jax >= 0.10 (benchmarks only).

brax 0.14.2's ``training.agents.ppo`` and ``sac`` call ``jax.device_put_replicated``, which
jax 0.10 no longer has: ``AttributeError: module 'jax' has no attribute
'device_put_replicated'`` (google/brax#671, fixed on brax's main after the 0.14.2 release).
``install()`` puts the stand-in below on the ``jax`` module, and only when jax lacks the
function. It is for ``benchmarks/peers.py``; the mjx_ur5 library neither needs nor installs it.
Delete this file once a Brax release with the fix is pinned.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """Each leaf of ``x`` stacked ``len(devices)`` times, one copy per device.

    What the removed jax function returned: leaves of shape (len(devices), *leaf.shape),
    sharded along the new leading axis, the layout ``jax.pmap`` takes and Brax's ``_unpmap``
    (``addressable_shards[0].data.squeeze(0)``) reads back. The mesh axis is named ``'i'``,
    Brax's pmap axis name: jax 0.10's ``pmap`` returns arrays sharded over a mesh of that
    name, and a differently named input would compile each pmap'd epoch a second time.
    """
    sharding = NamedSharding(Mesh(np.asarray(devices), ("i",)), PartitionSpec("i"))
    return jax.tree.map(
        lambda leaf: jax.device_put(jnp.stack([jnp.asarray(leaf)] * len(devices)), sharding), x)


def install() -> bool:
    """Put ``device_put_replicated`` on ``jax`` if it is missing; True if it was installed."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True
