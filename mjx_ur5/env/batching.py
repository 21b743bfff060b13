"""Batch rules for checks that most envs of a batch pass at once.

Under ``jax.vmap`` a ``lax.cond`` runs both branches for every env, so an expensive branch
that few envs need (the safety shield's subset search, the via planner's search past the
direct move) costs as much as if all needed it. ``masked_rows`` runs such a branch only on
the rows that need it, ``chunk`` rows at a time in a ``lax.while_loop`` (``update_rows``
makes one pass); a ``custom_vmap`` rule (``jax.custom_batching``) calls it, so that each
function keeps its one-env meaning and each env gets what it gets alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

# Rows per pass by backend, as benchmarks/batched_checks.py chose them (docs/results.md):
# narrow on the CPU; elsewhere narrower than a GPU batch of a few thousand rows, so that the
# branch runs for a few passes' rows rather than for every row.
CHUNK = {"cpu": 16}
CHUNK_OTHER = 1024


def default_chunk() -> int:
    """Rows per pass on the default backend."""
    return CHUNK.get(jax.default_backend(), CHUNK_OTHER)


def broadcast_args(size: int, batched: Sequence[bool], args: Sequence) -> list:
    """``args`` of a ``custom_vmap`` rule, each with a leading batch axis of ``size``
    (``batched``, a bool per array, tells which have one already)."""
    return [jax.tree.map(lambda a, b: a if b else jnp.broadcast_to(a, (size, *a.shape)), x, b)
            for x, b in zip(args, batched)]


def update_rows(fn: Callable, todo: jax.Array, args: Sequence, out, k: int):
    """(out, todo): ``out`` (a pytree of arrays with a leading axis B) with up to ``k`` of
    the rows where ``todo`` (B,) is true, the lowest first, replaced by ``jax.vmap(fn)`` of
    those rows of ``args`` (pytrees of arrays with a leading axis B), and ``todo`` with
    them cleared. Each leaf keeps its dtype."""
    rows = jnp.argsort(~todo, stable=True)[:k]   # distinct rows, the due ones first
    take = todo[rows]
    got = jax.vmap(fn)(*(jax.tree.map(lambda a: a[rows], x) for x in args))

    def put(old, new):
        keep = take.reshape(take.shape + (1,) * (new.ndim - 1))
        return old.at[rows].set(jnp.where(keep, new, old[rows]))

    return jax.tree.map(put, out, got), todo.at[rows].set(False)


def masked_rows(fn: Callable, todo: jax.Array, args: Sequence, init, chunk: int):
    """``init`` (a pytree of arrays with a leading axis B) with the rows where ``todo`` (B,)
    replaced by ``jax.vmap(fn)(*args)`` of those rows, computed ``chunk`` rows at a time
    (``args``: pytrees of arrays with a leading axis B)."""
    k = min(chunk, todo.shape[0])
    out, _ = jax.lax.while_loop(lambda carry: carry[1].any(),
                                lambda carry: update_rows(fn, carry[1], args, carry[0], k),
                                (init, todo))
    return out
