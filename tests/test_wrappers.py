"""AutoResetVmap: batched shapes, no retracing, and what happens when episodes end.

Brax's stock auto-reset restores each env's first state, so a reach env would keep its first
target forever; these tests pin down that every reset is a fresh one.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State
from support import NUM_ENVS, dh_reference, rollout

from mjx_ur5.env import (
    OBS_SIZE,
    OBS_SLICES,
    REWARD_TERMS,
    AutoResetVmap,
    default_reset_slots,
    make_env,
)

GOAL_DISTANCE = OBS_SLICES["goal_distance"].start  # d_c in the observation


def _ends(rollout):
    """(t, i) of every step that ended an episode."""
    return np.argwhere(rollout.steps["done"].astype(bool))


def test_batch_jit_smoke_and_no_retracing(batch):
    state = batch.reset(jax.random.PRNGKey(21))
    n, a = NUM_ENVS, batch.env.action_size
    for k in range(5):
        action = jax.random.uniform(jax.random.PRNGKey(k), (n, a), minval=-1.0, maxval=1.0)
        state = batch.step(state, action)
        assert state.obs.shape == (n, OBS_SIZE) and state.info["final_obs"].shape == (n, OBS_SIZE)
        assert state.reward.shape == (n,) and state.done.shape == (n,)
        assert state.pipeline_state.qpos.shape == (n, batch.env.mj_model.nq)
        assert all(value.shape == (n,) for value in state.metrics.values())
        for leaf in (state.obs, state.reward, state.done, state.pipeline_state.qpos):
            assert np.isfinite(np.asarray(leaf)).all()
    # One trace each for the whole session (reset and stepped states share one signature).
    assert batch.reset.traces == 1 and batch.step.traces == 1
    assert batch.step.jitted._cache_size() == 1


def test_rollouts_stay_finite(random_rollout, ik_rollout):
    for r in (random_rollout[1], ik_rollout):
        for name in ("qpos", "qvel", "obs", "reward"):
            assert np.isfinite(r.steps[name]).all(), name
        assert np.isfinite(r.steps["info"]["final_obs"]).all()


def test_ik_driven_episodes_all_end_by_arrival(ik_rollout, env):
    """Every episode aimed at its IK solution (tool down) terminates (terminated=1,
    truncation=0) with the arrive reward on pose success, at staggered steps, several times
    per env; an arrival with the tool still tilted does not end it."""
    cfg, steps = env.cfg, ik_rollout.steps
    done = steps["done"].astype(bool)
    info, metrics = steps["info"], steps["metrics"]
    np.testing.assert_array_equal(info["terminated"], done)
    assert not info["truncation"].any()
    np.testing.assert_array_equal(metrics["arrive_reward"], cfg.arrive_reward * done)
    np.testing.assert_array_equal(metrics["success"], done)
    assert cfg.success_rule == "pose"
    np.testing.assert_array_equal(metrics["pose_success"], done)
    assert (metrics["distance"][done] < cfg.arrive_threshold).all()
    assert (metrics["orientation_error"][done] < cfg.orientation_threshold).all()
    assert (metrics["arrived"][~done] == (metrics["distance"][~done] < cfg.arrive_threshold)).all()
    assert (done.sum(axis=0) >= 2).all()  # every env starts fresh episodes
    mixed = done.any(axis=1) & ~done.all(axis=1)
    assert mixed.sum() > 100  # most steps end some episodes and not others


@pytest.mark.parametrize("name", ["ik_rollout", "still_rollout"])
def test_every_reset_draws_a_fresh_start_and_target(name, request, env):
    r = request.getfixturevalue(name)
    cfg, steps = env.cfg, r.steps
    ends = _ends(r)
    assert len(ends) >= NUM_ENVS
    # Each env's episodes, in order: (start angles (6,), target (3,), start distance).
    episodes = [[(r.first["qpos"][i], r.first["target"][i], r.first["info"]["distance"][i])]
                for i in range(NUM_ENVS)]
    for t, i in ends:
        episodes[i].append((steps["qpos"][t, i], steps["target"][t, i],
                            steps["info"]["distance"][t, i]))
        # The new episode's bookkeeping starts over.
        assert steps["info"]["step"][t, i] == 0
        np.testing.assert_array_equal(steps["info"]["joint_target"][t, i], steps["qpos"][t, i, :4])
        np.testing.assert_array_equal(steps["qvel"][t, i], 0.0)

    home = np.array([*cfg.home, *cfg.held_positions])
    noise = np.array([cfg.start_noise] * 4 + [0.0, 0.0]) + 1e-6
    for env_episodes in episodes:
        for (old_q, old_target, _), (new_q, new_target, _) in itertools.pairwise(env_episodes):
            assert np.abs(new_q - old_q).max() > 1e-3
            assert np.abs(new_target - old_target).max() > 1e-3
        for q, target, distance in env_episodes:
            # Drawn from the start and target distributions of the config.
            assert (np.abs(q - home) <= noise).all()
            radius = np.hypot(target[0], target[1])
            assert cfg.target_radius[0] - 1e-6 <= radius <= cfg.target_radius[1] + 1e-6
            assert cfg.target_height[0] - 1e-6 <= target[2] <= cfg.target_height[1] + 1e-6
            assert distance >= cfg.min_start_distance
            assert distance == pytest.approx(
                np.linalg.norm(target - dh_reference(q)["end_effector"]), abs=1e-5)
    # No two episodes anywhere in the batch share a start or a target.
    all_q = np.array([e[0] for env_episodes in episodes for e in env_episodes])
    all_targets = np.array([e[1] for env_episodes in episodes for e in env_episodes])
    assert len(np.unique(all_q.round(5), axis=0)) == len(all_q)
    assert len(np.unique(all_targets.round(5), axis=0)) == len(all_targets)


def test_final_obs_is_the_observation_the_step_reached(ik_rollout, still_rollout, env):
    for r in (ik_rollout, still_rollout):
        steps = r.steps
        np.testing.assert_array_equal(r.first["info"]["final_obs"], r.first["obs"])
        final, obs = steps["info"]["final_obs"], steps["obs"]
        done = steps["done"].astype(bool)
        np.testing.assert_array_equal(final[~done], obs[~done])
        old_target = r.before("target")[done]
        # The pre-reset observation still sees the old target, at the distance just reached.
        goal = final[done][:, OBS_SLICES["elbow_position"]] + final[done][:, OBS_SLICES[
            "elbow_to_goal"]]
        np.testing.assert_allclose(goal, old_target, atol=1e-6)
        np.testing.assert_array_equal(final[done][:, GOAL_DISTANCE],
                                      steps["metrics"]["distance"][done])
        # The returned observation is already the new episode's.
        np.testing.assert_array_equal(obs[done][:, GOAL_DISTANCE],
                                      steps["info"]["distance"][done])
        assert (np.abs(obs[done] - final[done]).max(axis=1) > 1e-3).all()
    ik_done = ik_rollout.steps["done"].astype(bool)
    assert (ik_rollout.steps["info"]["final_obs"][ik_done][:, GOAL_DISTANCE]
            < env.cfg.arrive_threshold).all()


def test_reward_is_consistent_across_resets(ik_rollout, still_rollout):
    """The step that ends an episode is rewarded from the old episode's distances; the first
    step of the next one from the new start's distance (d_p), not the stale one."""
    for r in (ik_rollout, still_rollout):
        steps, metrics = r.steps, r.steps["metrics"]
        done = steps["done"].astype(bool)
        d_p = r.before("distance", "info")
        np.testing.assert_array_equal(metrics["distance_reward"][done],
                                      (d_p - steps["info"]["final_obs"][..., GOAL_DISTANCE])[done])
        np.testing.assert_allclose(steps["reward"], sum(metrics[n] for n in REWARD_TERMS),
                                   rtol=0, atol=1e-6)
        first_steps = np.zeros_like(done)
        first_steps[1:] = done[:-1]
        new_d_p = steps["info"]["distance"][:-1][done[:-1]]
        np.testing.assert_array_equal(metrics["distance_reward"][first_steps],
                                      new_d_p - metrics["distance"][first_steps])
        stale_d_p = metrics["distance"][:-1][done[:-1]]
        assert (np.abs(new_d_p - stale_d_p) > 1e-3).mean() > 0.95


@pytest.mark.parametrize("env_index", [0, 97, 255])
def test_each_batch_member_is_the_single_env_with_its_own_reset_keys(ik_rollout, reset, step,
                                                                     env_index):
    """Replaying one env of the batch by hand (single-env step; on done, reset with the
    episode's ``info['rng']``) reproduces its observations, pre-reset observations and
    rewards: the resets of the other envs leave it alone."""
    keys = jax.random.split(ik_rollout.key, NUM_ENVS)
    steps = ik_rollout.steps
    state = reset(keys[env_index])
    np.testing.assert_allclose(state.obs, ik_rollout.first["obs"][env_index], atol=1e-6)
    ends = 0
    # Measured: batched and single-env float32 results differ by ~2e-7 (a few ulps).
    for t, action in enumerate(ik_rollout.actions[:, env_index]):
        state = step(state, jnp.asarray(action))
        np.testing.assert_allclose(state.obs, steps["info"]["final_obs"][t, env_index],
                                   atol=1e-5)
        assert float(state.reward) == pytest.approx(steps["reward"][t, env_index], abs=1e-5)
        assert float(state.done) == steps["done"][t, env_index]
        if state.done:
            state = reset(state.info["rng"])
            ends += 1
        np.testing.assert_allclose(state.obs, steps["obs"][t, env_index], atol=1e-5)
    assert ends >= 2


def test_batch_determinism(batch):
    def policy(t, current):
        return np.random.default_rng(t).uniform(-1, 1, (NUM_ENVS, batch.env.action_size))

    a, b = (rollout(batch, jax.random.PRNGKey(8), policy, 10) for _ in range(2))
    for x, y in zip(jax.tree.leaves((a.first, a.steps)), jax.tree.leaves((b.first, b.steps)),
                    strict=True):
        np.testing.assert_array_equal(x, y)
    other = rollout(batch, jax.random.PRNGKey(9), policy, 1)
    assert (np.abs(other.first["target"] - a.first["target"]).max(axis=1) > 1e-3).all()
    assert len(np.unique(a.first["target"].round(5), axis=0)) == NUM_ENVS


@pytest.mark.parametrize("shape", [(NUM_ENVS, 3), (4,), (NUM_ENVS - 1, 4), (NUM_ENVS, 4, 1)])
def test_wrapper_rejects_a_wrong_action_shape(batch, shape):
    state = batch.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=rf"actions must have shape \({NUM_ENVS}, 4\)"):
        batch.wrapper.step(state, jnp.zeros(shape))


def test_wrapper_needs_an_env(env):
    with pytest.raises(ValueError, match="num_envs"):
        AutoResetVmap(env, 0)


class _CountdownEnv(Env):
    """Episodes of 1-6 steps drawn from each reset's key; the observation is (steps left,
    a number drawn from the key), so every reset shows in it."""

    def reset(self, rng):
        k_len, k_obs, k_next = jax.random.split(rng, 3)
        left = jax.random.randint(k_len, (), 1, 7).astype(jnp.float32)
        obs = jnp.stack([left, jax.random.uniform(k_obs)])
        zero = jnp.zeros(())
        return State(pipeline_state={"left": left, "drawn": obs[1:]}, obs=obs, reward=zero,
                     done=zero, metrics={}, info={"rng": k_next, "truncation": zero,
                                                  "terminated": zero})

    def step(self, state, action):
        left = state.pipeline_state["left"] - 1.0
        done = (left <= 0).astype(jnp.float32)
        obs = state.obs.at[0].set(left)
        return state.replace(pipeline_state=dict(state.pipeline_state, left=left), obs=obs,
                             reward=action.sum(), done=done,
                             info=dict(state.info, terminated=done))

    observation_size = 2
    action_size = 1
    backend = "none"


def test_reset_slots_give_the_states_of_resetting_every_env():
    """With 2 reset slots for 16 envs, steps where 1-2 episodes end (the gathered branch) and
    steps where more end (every env reset) both leave exactly the states of the plain batch."""
    n, steps = 16, 30
    plain, slotted = (jax.jit(AutoResetVmap(_CountdownEnv(), n, reset_slots=s).step)
                      for s in (None, 2))
    a = b = AutoResetVmap(_CountdownEnv(), n).reset(jax.random.PRNGKey(3))
    ended = []
    for _ in range(steps):
        a, b = plain(a, jnp.ones((n, 1))), slotted(b, jnp.ones((n, 1)))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(x, y)
        ended.append(int(a.done.sum()))
    ended = np.array(ended)
    assert ((ended >= 1) & (ended <= 2)).any() and (ended > 2).any(), ended
    # Every episode restarts with its fresh draw: ended envs show a new length.
    assert (np.asarray(a.obs[:, 0]) >= 1).all()


def test_reset_slots_are_checked_and_default_by_scene(env):
    with pytest.raises(ValueError, match="reset_slots must be in"):
        AutoResetVmap(env, 8, reset_slots=9)
    assert default_reset_slots(env, 64) is None
    assert default_reset_slots(make_env(scene="pillar.xml"), 64) == 8
    assert default_reset_slots(make_env(scene="pillar.xml"), 4) == 1
