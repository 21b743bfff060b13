"""The Gymnasium vector env over the batched MJX env (gymnasium.make_vec)."""

from __future__ import annotations

import gymnasium
import numpy as np

import mjx_ur5  # noqa: F401  (registers the env)
from mjx_ur5.gym_env import ENV_ID
from mjx_ur5.gym_env.vector import UR5ReachVectorEnv

NUM_ENVS = 4
LENGTH = 10


def test_vector_env_steps_resets_and_reports_final_observations():
    envs = gymnasium.make_vec(ENV_ID, num_envs=NUM_ENVS, episode_length=LENGTH)
    assert isinstance(envs, UR5ReachVectorEnv) and envs.num_envs == NUM_ENVS
    assert envs.action_space.shape == (NUM_ENVS, 4)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (NUM_ENVS, 17) and obs.dtype == np.float32
    again, _ = envs.reset(seed=0)
    np.testing.assert_array_equal(obs, again)
    ended = 0
    for _ in range(LENGTH):
        actions = envs.action_space.sample()
        obs, reward, terminated, truncated, info = envs.step(actions)
        assert isinstance(obs, np.ndarray) and obs.shape == (NUM_ENVS, 17)
        assert reward.shape == (NUM_ENVS,) and terminated.dtype == bool
        assert info["final_obs"].shape == (NUM_ENVS, 17)
        done = terminated | truncated
        np.testing.assert_array_equal(info["_final_obs"], done)
        # a reset env starts afresh: its observation is not the one the step reached
        assert not np.any(np.all(obs[done] == info["final_obs"][done], axis=-1))
        ended += int(done.sum())
    assert ended >= NUM_ENVS  # each env's first episode ends by step LENGTH
    envs.close()
