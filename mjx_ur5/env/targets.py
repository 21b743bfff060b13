"""Target and start sampling, reproducible from a JAX key; and the shared held-out target sets.

Targets are drawn in a cylindrical shell around the base (both half planes, the paper's Fig. 8):
radius area-uniform in ``target_radius``, azimuth uniform in ``target_azimuth``, height uniform in
``target_height`` above the table top. With the default allowable ranges every such point is
reachable with the tool pointing straight down (tests check this with the closed-form IK).
"""

from __future__ import annotations

import weakref

import jax
import jax.numpy as jnp
import numpy as np

from mjx_ur5.env.config import EnvConfig

# Number of candidates drawn per reset; the first one far enough from the start is used.
_CANDIDATES = 8
# The batched, compiled reset of each env that built a held-out set (``_batched_reset``).
_BATCHED_RESETS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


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


def valid_target_set_keys(env, seed: int, num_targets: int) -> jax.Array:
    """The reset keys (num_targets, 2) of the held-out set ``(seed, num_targets)`` of
    ``env``: the first ``num_targets`` keys of ``target_set_keys(seed, .)`` whose reset has
    ``info['target_valid']`` 1.

    In free space every episode is valid and this is ``target_set_keys(seed, num_targets)``.
    In an obstacle scene a larger key set is drawn and filtered (doubled until enough keys
    pass), so the set depends on ``seed`` alone and the first k keys of a larger set are the
    same as a set of size k, as with ``target_set_keys``. Both the policy's evaluation and the
    OMPL sweep skip the invalid episodes through this one function.
    """
    return _valid_resets(env, seed, num_targets)[0]


def _valid_resets(env, seed: int, num_targets: int):
    """(keys (num_targets, 2), their reset states) of ``valid_target_set_keys``; in free
    space the states are None (not computed)."""
    if not getattr(env, "has_obstacles", False):
        return target_set_keys(seed, num_targets), None
    if num_targets < 1:
        raise ValueError(f"num_targets must be >= 1, got {num_targets}")
    reset = _batched_reset(env)
    # Resets are valid >= 95% of the time (tests/test_obstacles.py): one draw mostly suffices.
    drawn = num_targets + num_targets // 8 + 16
    while True:
        keys = target_set_keys(seed, drawn)
        states = reset(keys)
        valid = np.flatnonzero(np.asarray(states.info["target_valid"]) > 0)
        if len(valid) >= num_targets:
            return _take(keys, states, valid[:num_targets])
        drawn *= 2


def _batched_reset(env):
    """``jax.jit(jax.vmap(env.reset))``, one per env, so that a second held-out set of the
    same size (``valid_target_set_keys`` then ``held_out_episodes``) reuses the compilation.
    The cached function holds the env weakly: the cache entry goes with the env."""
    try:
        return _BATCHED_RESETS[env]
    except KeyError:
        pass
    except TypeError:   # an env that takes no weak reference: compiled per call
        return jax.jit(jax.vmap(env.reset))
    ref = weakref.ref(env)
    reset = _BATCHED_RESETS[env] = jax.jit(jax.vmap(lambda key: ref().reset(key)))
    return reset


def _take(keys: jax.Array, states, rows: np.ndarray):
    """Rows ``rows`` of ``keys`` and of every leaf of ``states``."""
    return keys[rows], jax.tree_util.tree_map(lambda x: x[rows], states)


def held_out_episodes(env, seed: int, num_targets: int) -> dict[str, np.ndarray]:
    """Start joint angles and targets of the held-out set, as numpy arrays.

    Returns {'start_q': (num_targets, 6) all arm joints, 'target': (num_targets, 3)}; the
    planning baseline reads these so that it faces exactly the episodes the policy faces.
    Episode i is ``env.reset(valid_target_set_keys(env, seed, num_targets)[i])``. In an
    obstacle scene (``env.has_obstacles``) the dict also holds the episodes' boxes
    'obstacles' (num_targets, K, 7) (``info['obstacles']``: static boxes first, then the
    randomised ones) and 'target_valid' (num_targets,) (all 1: the invalid ones are skipped).
    """
    keys, states = _valid_resets(env, seed, num_targets)
    if states is None:
        states = _batched_reset(env)(keys)
    episodes = {
        "start_q": np.asarray(states.pipeline_state.qpos[:, env.arm_qpos_index]),
        "target": np.asarray(states.pipeline_state.mocap_pos[:, 0]),
    }
    if getattr(env, "has_obstacles", False):
        episodes["obstacles"] = np.asarray(states.info["obstacles"])
        episodes["target_valid"] = np.asarray(states.info["target_valid"])
    return episodes
