"""The Gymnasium env on C MuJoCo (mjx_ur5/UR5Reach-v0): Gymnasium's checker, the held-out
episodes of the MJX env, and parity with the MJX env over whole episodes.

Parity: float64 C MuJoCo against float32 MJX, from the same start, target and actions.
Measured differences are about 2e-6 in the observation and 3e-7 in each reward term over
200 steps; the tolerances below leave a factor of about 50.
"""

from __future__ import annotations

import os

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from support import absolute_action, in_range_ik

import mjx_ur5  # noqa: F401  (registers the env)
from mjx_ur5.env import REWARD_TERMS, make_env, target_set_keys
from mjx_ur5.gym_env import ENV_ID
from mjx_ur5.gym_env.reach import UR5ReachEnv, episode_from_key

OBS_TOL = 1e-4      # m and rad
REWARD_TOL = 1e-5   # per term and step
STEPS = 200         # a whole default episode


def test_registered_and_passes_gymnasiums_checker():
    env = gymnasium.make(ENV_ID)
    assert isinstance(env.unwrapped, UR5ReachEnv)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (17,) and obs.dtype == np.float32
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, again)   # seeded resets repeat
    env.close()


def test_resets_are_the_mjx_envs_held_out_episodes():
    mjx_env = make_env()
    reset = jax.jit(mjx_env.reset)
    env = UR5ReachEnv()
    keys = target_set_keys(0, 4)
    for i, key in enumerate(keys):
        state = reset(key)
        q, target = episode_from_key(env.cfg, key)
        np.testing.assert_array_equal(q, state.pipeline_state.qpos[mjx_env.actuated_qpos_index])
        np.testing.assert_array_equal(target, state.pipeline_state.mocap_pos[0])
        for options in ({"key": key}, {"episode": i, "target_set_seed": 0}):
            obs, _ = env.reset(options=options)
            np.testing.assert_allclose(obs, state.obs, atol=1e-6)


@pytest.mark.parametrize("mode, servo", [("absolute", False), ("delta", False),
                                         ("absolute", True)])
def test_observations_and_rewards_match_the_mjx_env_over_an_episode(mode, servo):
    mjx_env = make_env(action_mode=mode, observe_servo=servo)
    reset, step = jax.jit(mjx_env.reset), jax.jit(mjx_env.step)
    env = UR5ReachEnv(mjx_env.cfg)
    rng = np.random.default_rng(0)
    for key in target_set_keys(5, 2):
        state = reset(key)
        obs, _ = env.reset(options={"key": key})
        np.testing.assert_allclose(obs, state.obs, atol=OBS_TOL)
        # a random walk of actions, pushing some joints into their hard stops
        actions = np.clip(np.cumsum(rng.normal(0, 0.15, (STEPS, 4)), 0), -1, 1)
        stops = 0.0
        for t in range(STEPS):
            state = step(state, jnp.asarray(actions[t], jnp.float32))
            obs, reward, terminated, truncated, info = env.step(actions[t].astype(np.float32))
            np.testing.assert_allclose(obs, state.obs, atol=OBS_TOL, err_msg=f"step {t}")
            for name in REWARD_TERMS:
                assert abs(info[name] - float(state.metrics[name])) < REWARD_TOL, (name, t)
            assert abs(reward - float(state.reward)) < 4 * REWARD_TOL
            assert terminated == bool(state.info["terminated"])
            assert truncated == bool(state.info["truncation"])
            assert info["limit_stops"] == float(state.metrics["limit_stops"])
            stops += info["limit_stops"]
            if terminated or truncated:
                break
        assert truncated or terminated
    assert np.all(env.joint_angles() >= np.asarray(env.cfg.allowable_low))


def test_a_success_terminates_as_in_the_mjx_env():
    """Drive the servos to the closed-form IK solution: pose success ends the episode."""
    mjx_env = make_env()
    env = UR5ReachEnv()
    key = target_set_keys(0, 1)[0]
    obs, _ = env.reset(options={"key": key})
    action = absolute_action(mjx_env.cfg, in_range_ik(mjx_env.cfg, env.target(),
                                                      env.joint_angles()))
    for _ in range(STEPS):
        obs, reward, terminated, truncated, info = env.step(np.float32(action))
        if terminated or truncated:
            break
    assert terminated and not truncated and info["pose_success"]
    assert info["arrive_reward"] == env.cfg.arrive_reward


def test_servo_gain_scale_changes_the_servos_only():
    soft = UR5ReachEnv(servo_gain_scale=0.5)
    base = UR5ReachEnv()
    np.testing.assert_allclose(soft.model.actuator_gainprm[:, 0],
                               0.5 * base.model.actuator_gainprm[:, 0])
    np.testing.assert_allclose(soft.model.actuator_biasprm[:, 1:3],
                               0.5 * base.model.actuator_biasprm[:, 1:3])
    with pytest.raises(ValueError, match="servo_gain_scale"):
        UR5ReachEnv(servo_gain_scale=0.0)
    with pytest.raises(ValueError, match="has obstacles"):
        UR5ReachEnv({"scene": "pillar.xml"})


def _gl_available() -> bool:
    try:
        import mujoco

        mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()
        return True
    except Exception:
        return False


@pytest.mark.skipif(not os.environ.get("MUJOCO_GL") or not _gl_available(),
                    reason="needs off-screen OpenGL (MUJOCO_GL=egl or osmesa)")
def test_rgb_array_rendering():
    env = gymnasium.make(ENV_ID, render_mode="rgb_array")
    check_env(env.unwrapped)  # the render checks included
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
