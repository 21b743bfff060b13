"""A Gymnasium vector env over the batched MJX env: numpy arrays in and out, JAX inside.

``gymnasium.make_vec("mjx_ur5/UR5Reach-v0", num_envs=N)`` builds it (the id's vector entry
point; ``vectorization_mode="sync"`` gives N C MuJoCo envs instead). Each step is one jit'd
call of ``AutoResetVmap.step``: N MJX envs step on the JAX device, and every env that ends
starts a fresh episode from its own key in the same step (Gymnasium's ``SAME_STEP``
autoreset mode): the returned observation is then the new episode's first one, and
``info["final_obs"]`` (with the mask ``info["_final_obs"]``) holds the observation the step
reached. ``info`` also has each reward term and the ``state.metrics`` of the step, as arrays.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from mjx_ur5.env.reach import make_env
from mjx_ur5.env.wrappers import AutoResetVmap
from mjx_ur5.gym_env.reach import as_env_config


class UR5ReachVectorEnv(VectorEnv):
    """``num_envs`` MJX reach envs behind ``AutoResetVmap``, with Gymnasium's vector API."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 64, cfg=None, **overrides):
        cfg = as_env_config(cfg)
        overrides.pop("max_episode_steps", None)  # the env truncates at cfg.episode_length
        self.env = make_env(cfg, **overrides)
        self.cfg = self.env.cfg
        self.batch = AutoResetVmap(self.env, num_envs)
        self.num_envs = num_envs
        n = self.env.action_size
        self.single_observation_space = spaces.Box(-np.inf, np.inf,
                                                 (self.env.observation_size,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._reset = jax.jit(self.batch.reset)
        self._step = jax.jit(self.batch.step)
        self._key = None
        self.state = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Fresh episodes for all envs; ``seed`` fixes the JAX key stream of this env."""
        super().reset(seed=seed)
        if seed is not None or self._key is None:
            self._key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**31 - 1))
                                           if seed is None else seed)
        self._key, key = jax.random.split(self._key)
        self.state = self._reset(key)
        return np.asarray(self.state.obs), {}

    def step(self, actions):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        actions = jnp.asarray(np.asarray(actions, np.float32).reshape(self.action_space.shape))
        self.state = s = self._step(self.state, actions)
        terminated = np.asarray(s.info["terminated"]) > 0.5
        truncated = np.asarray(s.info["truncation"]) > 0.5
        info = {name: np.asarray(value) for name, value in s.metrics.items()}
        info["final_obs"] = np.asarray(s.info["final_obs"])
        info["_final_obs"] = terminated | truncated
        return (np.asarray(s.obs), np.asarray(s.reward), terminated, truncated, info)
