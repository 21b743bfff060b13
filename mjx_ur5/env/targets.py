"""Target and start sampling, reproducible from a JAX key; and the shared held-out target sets.

Targets are drawn in a cylindrical shell around the base (both half planes, the paper's Fig. 8):
radius area-uniform in ``target_radius``, azimuth uniform in ``target_azimuth``, height uniform in
``target_height`` above the table top. With the default allowable ranges every such point is
reachable with the tool pointing straight down (tests check this with the closed-form IK).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_ur5.env.config import EnvConfig

# Number of candidates drawn per reset; the first one far enough from the start is used.
_CANDIDATES = 8


def sample_workspace_points(key: jax.Array, cfg: EnvConfig,
                            shape: tuple[int, ...] = ()) -> jax.Array:
    """Uniform points of the target workspace, shape ``shape + (3,)``."""
    k_r, k_a, k_z = jax.random.split(key, 3)
    r_lo, r_hi = cfg.target_radius
    radius = jnp.sqrt(jax.random.uniform(k_r, shape, minval=r_lo**2, maxval=r_hi**2))
    azimuth = jax.random.uniform(k_a, shape, minval=cfg.target_azimuth[0],
                                 maxval=cfg.target_azimuth[1])
    height = jax.random.uniform(k_z, shape, minval=cfg.target_height[0],
                                maxval=cfg.target_height[1])
    return jnp.stack([radius * jnp.cos(azimuth), radius * jnp.sin(azimuth), height], axis=-1)


def sample_start(key: jax.Array, cfg: EnvConfig) -> jax.Array:
    """Start angles (n_actuated,) of the actuated joints: home plus uniform noise, in range."""
    home = jnp.asarray(cfg.home)
    noise = jax.random.uniform(key, home.shape, minval=-cfg.start_noise, maxval=cfg.start_noise)
    return jnp.clip(home + noise, jnp.asarray(cfg.allowable_low), jnp.asarray(cfg.allowable_high))


def sample_target(key: jax.Array, cfg: EnvConfig, start_ee: jax.Array) -> jax.Array:
    """A target (3,) at least ``min_start_distance`` from ``start_ee`` (else the farthest draw)."""
    points = sample_workspace_points(key, cfg, (_CANDIDATES,))
    gap = jnp.linalg.norm(points - start_ee, axis=-1)
    far_enough = gap >= cfg.min_start_distance
    index = jnp.where(far_enough.any(), jnp.argmax(far_enough), jnp.argmax(gap))
    return points[index]


def target_set_keys(seed: int, num_targets: int) -> jax.Array:
    """The reset keys of the held-out set ``(seed, num_targets)``: shape (num_targets, 2).

    This one function defines the episodes that ``eval.py`` and the OMPL sweep are judged on:
    episode i of a set is ``env.reset(keys[i])``, so its start and target are fixed by
    ``seed`` alone and the first k episodes of a larger set are the same as a set of size k.
    Training draws from ``jax.random.key(train_seed)`` streams, a different key space (the
    ``fold_in`` below), so held-out targets are not training targets.
    """
    if num_targets < 1:
        raise ValueError(f"num_targets must be >= 1, got {num_targets}")
    base = jax.random.fold_in(jax.random.PRNGKey(seed), 0x5EED)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(num_targets))


def held_out_episodes(env, seed: int, num_targets: int) -> dict[str, np.ndarray]:
    """Start joint angles and targets of the held-out set, as numpy arrays.

    Returns {'start_q': (num_targets, 6) all arm joints, 'target': (num_targets, 3)}; the
    planning baseline reads these so that it faces exactly the episodes the policy faces.
    """
    states = jax.jit(jax.vmap(env.reset))(target_set_keys(seed, num_targets))
    return {
        "start_q": np.asarray(states.pipeline_state.qpos[:, env.arm_qpos_index]),
        "target": np.asarray(states.pipeline_state.mocap_pos[:, 0]),
    }
