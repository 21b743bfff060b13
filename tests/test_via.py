"""The via-pose planner: its path model against the env's servos, its commands, and its
episodes against the dense C MuJoCo re-check."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_ur5.baselines.direct import direct_actor
from mjx_ur5.baselines.via import ViaPlanner, via_actor
from mjx_ur5.env import make_env
from mjx_ur5.evaluation.evaluate import evaluate


def test_servo_path_by_hand():
    """Every joint at the same top speed, each stopping where it arrives: with samples at
    s = 0, 0.5, 1 of the largest move (1 rad), the 0.5-rad and -0.2-rad joints have arrived
    by the middle sample."""
    planner = ViaPlanner(make_env(scene="pillar.xml"), samples=3)
    path = np.asarray(planner.servo_path(jnp.zeros(4), jnp.array([1.0, 0.5, -0.2, 0.0])))
    np.testing.assert_allclose(path, [[0, 0, 0, 0], [0.5, 0.5, -0.2, 0], [1, 0.5, -0.2, 0]],
                               atol=1e-7)


def test_servo_path_is_what_the_env_does_with_a_held_command():
    """The env's rate limit moves the servo targets along the planner's path model: with the
    largest move ten steps long, the targets after k steps of one absolute command are the
    path's k-th of 11 samples."""
    env = make_env(scene="pillar.xml")
    state = env.reset(jax.random.PRNGKey(2))
    start = np.asarray(state.info["joint_target"], np.float64)
    low, high = np.array(env.cfg.allowable_low), np.array(env.cfg.allowable_high)
    move = 10 * env.max_joint_step * np.array([1.0, -0.3, 0.55, 0.1])
    # Each joint moves the way that stays inside its range.
    move = np.where(start + move <= high, move, -move)
    aim = start + move
    assert ((aim >= low) & (aim <= high)).all()
    path = np.asarray(ViaPlanner(env, samples=11).servo_path(jnp.asarray(start),
                                                            jnp.asarray(aim)))
    command = env.cfg.absolute_action(jnp.asarray(aim, jnp.float32))
    for k in range(1, 11):
        state = env.step(state, command)
        np.testing.assert_allclose(np.asarray(state.info["joint_target"]), path[k], atol=2e-5)


def test_plan_and_commands_in_both_action_modes():
    """The plan's via lies within reach of the goal and inside the ranges; the command is
    the via (absolute mode) or its offset from the goal (residual mode), and the goal, or
    0, once the via is passed."""
    for mode in ("absolute", "residual"):
        env = make_env(scene="clutter.xml", action_mode=mode)
        planner = ViaPlanner(env, reach=0.8)
        states = jax.vmap(planner.reset)(jax.random.split(jax.random.PRNGKey(5), 6))
        via, goal = np.asarray(states.info["via"]), np.asarray(states.info["via_goal"])
        assert (np.abs(via - goal) <= 0.8 + 1e-6).all()
        assert (via >= np.array(env.cfg.allowable_low) - 1e-6).all()
        assert (via <= np.array(env.cfg.allowable_high) + 1e-6).all()
        direct = np.asarray(states.info["via_passed"]) > 0
        np.testing.assert_array_equal(direct, np.abs(via - goal).max(axis=1) == 0)
        np.testing.assert_array_equal(direct, np.asarray(states.info["via_index"]) == 0)
        np.testing.assert_allclose(goal, np.asarray(states.info["goal_q"]), atol=1e-7)
        # Candidate k > 0 is the goal offset by offset k - 1, clipped to the ranges.
        index = np.asarray(states.info["via_index"])
        offsets = np.asarray(planner.offsets)[np.maximum(index - 1, 0)]
        expected = np.clip(goal + offsets, env.cfg.allowable_low, env.cfg.allowable_high)
        np.testing.assert_allclose(via[~direct], expected[~direct], atol=1e-6)
        command = np.asarray(jax.vmap(planner.command)(states))
        passed = states.replace(info=dict(states.info, via_passed=jnp.ones(6)))
        after = np.asarray(jax.vmap(planner.command)(passed))
        if mode == "residual":
            np.testing.assert_allclose(command, (via - goal) / env.cfg.residual_range,
                                       atol=1e-6)
            np.testing.assert_allclose(after, 0.0, atol=1e-7)
        else:
            np.testing.assert_allclose(command, env.cfg.absolute_action(via), atol=1e-6)
            np.testing.assert_allclose(after, env.cfg.absolute_action(goal), atol=1e-6)


def test_planner_goes_round_what_the_direct_move_hits():
    """On the pillar's held-out episodes the direct move runs into the pillar now and then;
    the planner's paths keep clear of it in the env and in the dense C MuJoCo re-check of
    every physics substep, and reach at least as many targets."""
    env = make_env(scene="pillar.xml")
    act, params = direct_actor(env)
    direct = evaluate(env, act, params, seed=0, num_targets=48).per_episode
    planner = ViaPlanner(env, drive=True)
    act, params = via_actor(planner)
    via = evaluate(planner, act, params, seed=0, num_targets=48).per_episode
    assert direct["collision"].sum() >= 3        # the test has something to go round
    assert via["collision"].sum() == 0
    assert (via["recheck_obstacle_contacts"] == 0).all()
    assert (via["recheck_self_contacts"] == 0).all()
    assert via["success"].sum() >= direct["success"].sum() + direct["collision"].sum() - 2


def test_a_batch_gets_the_plans_each_episode_gets_alone():
    """Over a batch the planner checks every episode's direct move and searches the other
    candidates only where it does not hold, ``chunk`` episodes at a time: each episode's
    plan is the one it gets alone, where every candidate is checked (the same candidate,
    found or not, by the same margin). The batch holds
    detours (several passes of 3) and direct moves; a 1-via planner's too, and one that
    trades time for clearance, whose direct move holds by another bound."""
    env = make_env(scene="clutter.xml", action_mode="residual")
    keys = jax.random.split(jax.random.PRNGKey(4), 24)
    for planner in (ViaPlanner(env, chunk=3), ViaPlanner(env, num_via=1, chunk=3),
                    ViaPlanner(env, chunk=3, clearance_weight=20.0)):
        batch = jax.jit(jax.vmap(planner.reset))(keys)
        one = jax.jit(planner.reset)
        alone = [one(k) for k in keys]
        index = np.asarray(batch.info["via_index"])
        if planner.offsets.shape[0] > 1:
            assert 4 <= (index > 0).sum() <= 20, index
        for name in ("via", "via_goal", "via_index", "via_found", "via_margin", "via_passed"):
            # The reset's own IK rounds a batch's goals apart from one episode's by an ulp.
            np.testing.assert_allclose(
                np.asarray(batch.info[name]), np.stack([np.asarray(a.info[name]) for a in alone]),
                rtol=0, atol=1e-6 if name in ("via", "via_goal", "via_margin") else 0,
                err_msg=name)


def test_a_clearance_weight_keeps_the_clear_path_of_least_cost():
    """With clearance_weight w the plan is, among the candidates clear by its margin, the
    one of least time - w * min(clearance, cap), by hand from ``candidates``; on clutter's
    starts it keeps paths with more room than the quickest, at some cost in time."""
    from mjx_ur5.baselines.via import CLEARANCE_CAP

    env = make_env(scene="clutter.xml", action_mode="residual")
    keys = jax.random.split(jax.random.PRNGKey(7), 48)
    quickest = jax.vmap(ViaPlanner(env).reset)(keys)
    planner = ViaPlanner(env, clearance_weight=20.0)
    states = jax.vmap(planner.reset)(keys)
    _, clear, time = (np.asarray(a) for a in jax.vmap(planner.candidates)(states))
    margin = np.asarray(states.info["via_margin"])[:, None]
    cost = np.where(clear >= margin, time - 20.0 * np.minimum(clear, CLEARANCE_CAP), np.inf)
    found = (clear >= margin).any(axis=1)
    expected = np.where(found, cost.argmin(axis=1), 0)
    np.testing.assert_array_equal(states.info["via_index"], expected)
    np.testing.assert_array_equal(states.info["via_found"], found)
    rows = np.arange(len(keys))
    fast = np.asarray(quickest.info["via_index"])
    changed = expected != fast
    assert changed.sum() >= 3, (expected, fast)
    assert (clear[rows, expected] > clear[rows, fast])[changed].all()
    assert (time[rows, expected] >= time[rows, fast])[changed].all()


def test_planner_refuses_what_it_cannot_plan():
    with pytest.raises(ValueError, match="none"):
        ViaPlanner(make_env())
    with pytest.raises(ValueError, match="absolute"):
        ViaPlanner(make_env(scene="pillar.xml", action_mode="delta"))
    with pytest.raises(ValueError, match="reach"):
        ViaPlanner(make_env(scene="pillar.xml", action_mode="residual", residual_range=0.5))
    with pytest.raises(ValueError, match="drive"):
        via_actor(ViaPlanner(make_env(scene="pillar.xml")))
    with pytest.raises(ValueError, match="chunk"):
        ViaPlanner(make_env(scene="pillar.xml"), chunk=0)
    with pytest.raises(ValueError, match="clearance_weight"):
        ViaPlanner(make_env(scene="pillar.xml"), clearance_weight=-1.0)


def _detour_states(planner: ViaPlanner, count: int):
    """Reset states of clutter episodes whose direct move is not clear (the plan detours),
    batched, with the direct move's clearance from their start."""
    states = jax.vmap(planner.reset)(jax.random.split(jax.random.PRNGKey(11), 48))
    _, clear, _ = jax.vmap(planner.candidates)(states)
    direct_blocked = np.asarray(clear[:, 0] < states.info["via_margin"])
    found = np.asarray(states.info["via_found"]) > 0
    rows = np.nonzero(direct_blocked & found)[0][:count]
    assert len(rows) == count, "too few detours to test with"
    return jax.tree.map(lambda a: a[rows], states)


def test_a_plan_holds_from_its_start_and_is_made_again_where_it_does_not():
    """A fresh plan is not blocked: its first leg is the path checked. Commanding the goal
    straight away (the via skipped, as a network might) is blocked exactly where the direct
    move was not clear; re-planning that state makes the start's plan again, counted once,
    and it holds."""
    planner = ViaPlanner(make_env(scene="clutter.xml", action_mode="residual"))
    states = _detour_states(planner, 3)
    assert not np.asarray(jax.vmap(planner.blocked)(states)).any()
    skipped = states.replace(info=dict(states.info, via_passed=jnp.ones(3)))
    assert np.asarray(jax.vmap(planner.blocked)(skipped)).all()
    again = jax.vmap(planner.replan)(skipped)
    np.testing.assert_array_equal(again.info["via_index"], states.info["via_index"])
    np.testing.assert_allclose(again.info["via"], states.info["via"], atol=1e-7)
    np.testing.assert_array_equal(again.info["via_passed"], 0.0)
    np.testing.assert_array_equal(again.info["via_replans"], 1)
    np.testing.assert_array_equal(states.info["via_replans"], 0)
    assert not np.asarray(jax.vmap(planner.blocked)(again)).any()


def test_replan_blocked_takes_the_first_k_due_and_waits_out_the_cooldown():
    """Of four blocked episodes, one ended (not live): with k = 2 the first two live ones
    are re-planned and the rest left as they were; straight after, with all four blocked
    again, only the live one not yet re-planned qualifies, the other two being within
    ``REPLAN_COOLDOWN`` steps of their re-plan."""
    from mjx_ur5.baselines.via import REPLAN_COOLDOWN, replan_blocked

    planner = ViaPlanner(make_env(scene="clutter.xml", action_mode="residual"))
    states = _detour_states(planner, 4)
    step = jnp.full(4, 3, jnp.int32)
    skipped = states.replace(info=dict(states.info, via_passed=jnp.ones(4), step=step))
    live = jnp.array([1.0, 0.0, 1.0, 1.0])
    first, count = jax.jit(replan_blocked, static_argnums=(0, 3))(planner, skipped, live, 2)
    assert int(count) == 2
    np.testing.assert_array_equal(first.info["via_replans"], [1, 0, 1, 0])
    np.testing.assert_array_equal(first.info["via_replanned_at"], [3, 0, 3, 0])
    np.testing.assert_array_equal(first.info["via_passed"], [0, 1, 0, 1])
    np.testing.assert_allclose(first.info["via"][1], skipped.info["via"][1])
    blocked_again = first.replace(info=dict(first.info, via_passed=jnp.ones(4),
                                            step=step + REPLAN_COOLDOWN - 1))
    second, count = replan_blocked(planner, blocked_again, live, 4)
    assert int(count) == 1
    np.testing.assert_array_equal(second.info["via_replans"], [1, 0, 1, 1])
    later = blocked_again.replace(info=dict(blocked_again.info, step=step + REPLAN_COOLDOWN))
    third, count = replan_blocked(planner, later, live, 4)
    assert int(count) == 3
    np.testing.assert_array_equal(third.info["via_replans"], [2, 0, 2, 1])
