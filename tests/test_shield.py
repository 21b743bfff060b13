"""The safety shield: clear steps pass unchanged, blocked ones are cut, and the direct move's
collisions go, judged by the env and by C MuJoCo's dense re-check."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mjx_ur5.baselines.direct import direct_actor
from mjx_ur5.env import make_env
from mjx_ur5.env.shield import Shield
from mjx_ur5.evaluation.evaluate import evaluate

EPISODES = 64


@pytest.fixture(scope="module")
def pillar():
    return make_env(scene="pillar.xml")


@pytest.fixture(scope="module")
def vstep(pillar):
    """The pillar env's step over a batch, compiled once for the module."""
    return jax.jit(jax.vmap(pillar.step))


@pytest.fixture(scope="module")
def direct_runs(pillar):
    """The direct move on the same pillar episodes, without and with the shield."""
    act, params = direct_actor(pillar)
    plain = evaluate(pillar, act, params, seed=0, num_targets=EPISODES)
    shielded = evaluate(Shield(pillar, margin=0.01), act, params, seed=0,
                        num_targets=EPISODES)
    return plain, shielded


@pytest.fixture(scope="module")
def clutter_direct_runs():
    """The direct move on clutter episodes (boxes drawn per episode, many in its way)
    behind the shield, holding and sliding."""
    clutter = make_env(scene="clutter.xml")
    act, params = direct_actor(clutter)
    return [evaluate(Shield(clutter, margin=0.01, slide=slide), act, params, seed=0,
                     num_targets=EPISODES) for slide in (False, True)]


def _states_and_actions(env, count=32, seed=5):
    """Episode states moved to random poses in the allowable box, each with a servo target
    up to 0.2 rad ahead (the servos' lag at speed), and random actions: many of them start
    near the pillar or the table."""
    k_reset, k_q, k_lag, k_act = jax.random.split(jax.random.PRNGKey(seed), 4)
    states = jax.vmap(env.reset)(jax.random.split(k_reset, count))
    low, high = np.asarray(env.cfg.allowable_low), np.asarray(env.cfg.allowable_high)
    n = env.action_size
    q = jax.random.uniform(k_q, (count, n), minval=low, maxval=high)
    lag = jax.random.uniform(k_lag, (count, n), minval=-0.2, maxval=0.2)
    target = np.clip(q + lag, low, high)
    data = states.pipeline_state
    states = states.replace(
        pipeline_state=data.replace(qpos=data.qpos.at[:, env.actuated_qpos_index].set(q)),
        info=dict(states.info, joint_target=jax.numpy.asarray(target, jax.numpy.float32)))
    actions = jax.random.uniform(k_act, (count, n), minval=-1.0, maxval=1.0)
    return states, actions


def _segment_clearance(env, state, target, samples, overshoot):
    """Least clearance, by the env's own capsule distances, over ``samples`` poses from the
    present angles q to ``target`` and one ``overshoot`` rad past it (largest joint)."""
    return _pose_segment_clearance(env, np.asarray(env.joint_angles(state.pipeline_state)),
                                   state.pipeline_state.qpos, state.info["obstacles"], target,
                                   samples, overshoot)


def _pose_segment_clearance(env, q, qpos, boxes, target, samples, overshoot):
    """``_segment_clearance`` from angles ``q``, the other joints as in ``qpos``."""
    ahead = target - q
    past = target + overshoot * ahead / max(np.abs(ahead).max(), overshoot)
    poses = np.stack([q + f * ahead for f in np.linspace(0.0, 1.0, samples)] + [past])
    full = np.repeat(np.asarray(qpos)[None], len(poses), axis=0)
    full[:, np.asarray(env.actuated_qpos_index)] = poses
    return float(np.min(_clearances(env)(full, boxes)))


_CLEARANCES = {}


def _clearances(env):
    """The env's clearance of each of a batch of poses, jit'd once per env."""
    if id(env) not in _CLEARANCES:
        _CLEARANCES[id(env)] = jax.jit(jax.vmap(env.clearance, in_axes=(0, None)))
    return _CLEARANCES[id(env)]


MODES = {"absolute": {}, "residual": {"action_mode": "residual", "residual_range": 0.1},
         "delta": {"action_mode": "delta"}}


def _mode_env(pillar, mode):
    return pillar if mode == "absolute" else make_env(scene="pillar.xml", **MODES[mode])


@pytest.mark.parametrize("mode", list(MODES))
def test_clear_steps_pass_and_blocked_steps_are_cut(mode, pillar, vstep):
    """For random actions from random poses: where the step's whole segment (checked here
    at 57 poses, a superset of the shield's 8, and as far past the targets) keeps the
    margin, the shield lets through the very targets the action sets; otherwise the targets
    it lets through keep the margin at the shield's poses, or they are the last ones (the
    hold). In every action mode, the residual one with targets beyond residual_range of the
    goal included."""
    margin, overshoot = 0.03, 0.02
    env = _mode_env(pillar, mode)
    shield = Shield(env, margin=margin, overshoot=overshoot, samples=8, slide=False)
    states, actions = _states_and_actions(env)
    wanted = np.asarray(jax.vmap(env.servo_target)(states, actions))
    got = np.asarray(jax.jit(jax.vmap(shield.target))(states, actions))
    last = np.asarray(states.info["joint_target"])
    if mode == "absolute":  # the env's own step sets the targets servo_target gives
        np.testing.assert_allclose(np.asarray(vstep(states, actions).info["joint_target"]),
                                   wanted, atol=1e-6)
    passed = cut = held = 0
    for i in range(actions.shape[0]):
        state = jax.tree.map(lambda x, i=i: x[i], states)
        if _segment_clearance(env, state, wanted[i], 57, overshoot) >= margin + 1e-4:
            np.testing.assert_allclose(got[i], wanted[i], atol=1e-6)
            passed += 1
        elif np.array_equal(got[i], last[i]):
            held += 1
        else:
            # a step on fewer joints: each joint keeps its wanted or its last target, and
            # the shield's own poses keep the margin
            assert not np.allclose(got[i], wanted[i], atol=1e-6)
            assert np.all((got[i] == wanted[i]) | (got[i] == last[i]))
            assert _segment_clearance(env, state, got[i], 8, overshoot) >= margin - 1e-5
            cut += 1
    assert passed >= 4 and cut + held >= 4, (passed, cut, held)


@pytest.mark.parametrize("mode", ["absolute", "residual"])
def test_nothing_clear_means_an_exact_hold(mode, pillar):
    """With a margin no pose can keep, the shield holds the last targets exactly, in the
    residual mode too, where most of these targets lie beyond residual_range of the goal
    (so that no action could hold them)."""
    env = _mode_env(pillar, mode)
    shield = Shield(env, margin=5.0)
    states, actions = _states_and_actions(env)
    last = np.asarray(states.info["joint_target"])
    if mode == "residual":
        far = np.abs(last - np.asarray(states.info["goal_q"])).max(axis=1) > 0.1
        assert far.sum() >= len(far) // 2
    got = np.asarray(jax.jit(jax.vmap(shield.target))(states, actions))
    np.testing.assert_array_equal(got, last)


def test_shield_steps_the_env_to_the_targets_it_picks(pillar):
    """``Shield.step`` steps the env to the targets ``target`` picks: they are the servo
    targets it leaves in the state, where some of them differ from the action's own."""
    shield = Shield(pillar, margin=0.03)
    states, actions = _states_and_actions(pillar, count=8)
    picked = np.asarray(jax.jit(jax.vmap(shield.target))(states, actions))
    wanted = np.asarray(jax.vmap(pillar.servo_target)(states, actions))
    assert not np.allclose(picked, wanted)
    after = jax.jit(jax.vmap(shield.step))(states, actions)
    np.testing.assert_array_equal(np.asarray(after.info["joint_target"]), picked)


@pytest.mark.parametrize("chunk, slide", [(3, False), (64, False), (3, True)])
def test_a_batch_gets_what_each_env_gets_alone(chunk, slide, pillar):
    """Over a batch the shield checks every whole step and searches the subsets only for
    the blocked ones, ``chunk`` envs at a time; each env gets the very targets it gets
    alone, where the choice is a real branch. With chunk 3 the blocked envs take several
    passes; with 64, one. Boxes shared by the batch (not batched) give the same. So too
    with the slides among the candidates."""
    shield = Shield(pillar, margin=0.03, chunk=chunk, slide=slide)
    states, actions = _states_and_actions(pillar, count=24, seed=7)
    batch = np.asarray(jax.jit(jax.vmap(shield.target))(states, actions))
    one = jax.jit(shield.target)
    alone = np.stack([np.asarray(one(jax.tree.map(lambda x, i=i: x[i], states), actions[i]))
                      for i in range(actions.shape[0])])
    wanted = np.asarray(jax.vmap(pillar.servo_target)(states, actions))
    blocked = ~np.all(alone == wanted, axis=1)
    assert 4 <= blocked.sum() <= 20, blocked.sum()
    np.testing.assert_array_equal(batch, alone)
    data, boxes = states.pipeline_state, states.info["obstacles"][0]
    shared = jax.jit(jax.vmap(shield._choose, in_axes=(0, 0, 0, 0, None)))(
        jax.vmap(pillar.joint_angles)(data), data.qpos, states.info["joint_target"],
        jax.numpy.asarray(wanted), boxes)
    np.testing.assert_array_equal(np.asarray(shared), alone)   # pillar's boxes are fixed


def _pushes_into_the_pillar(env, margin, count=32, seed=3):
    """(q, qpos, wanted, boxes): clear poses within a few cm of the margin from the pillar
    (the servo targets on the pose, no lag) and servo targets one rate-limited step into
    it, turned partly aside at random: where the plain shield cuts or holds."""
    state = env.reset(jax.random.PRNGKey(0))
    qpos, boxes = state.pipeline_state.qpos, state.info["obstacles"]
    low, high = np.asarray(env.cfg.allowable_low), np.asarray(env.cfg.allowable_high)
    k_q, k_side = jax.random.split(jax.random.PRNGKey(seed))
    q = jax.random.uniform(k_q, (4096, env.action_size), minval=low, maxval=high)
    clearance = jax.jit(jax.vmap(jax.value_and_grad(
        lambda p: env.path_clearance(qpos, p[None], boxes))))
    clear, grad = (np.asarray(x) for x in clearance(q))
    near = np.flatnonzero((clear > margin + 0.005) & (clear < margin + 0.03))[:count]
    assert len(near) >= count // 2, len(near)
    into = -grad[near] / np.linalg.norm(grad[near], axis=1, keepdims=True)
    side = np.array(jax.random.normal(k_side, into.shape))
    side -= np.sum(side * into, axis=1, keepdims=True) * into
    push = into + 0.5 * side / np.linalg.norm(side, axis=1, keepdims=True)
    push *= env.max_joint_step / np.abs(push).max(axis=1, keepdims=True)
    wanted = np.clip(np.asarray(q)[near] + push, low, high).astype(np.float32)
    return np.asarray(q)[near], qpos, wanted, boxes


def test_slides_keep_the_margin_and_the_rate_limit(pillar):
    """With ``slide``, for steps pushing into the pillar from clear poses: every target
    let through lies in the allowable box within one rate-limited step of the last targets
    and keeps the margin at the shield's poses (or is the hold); each keeps at least as
    much of the wanted step (its projection on it) as the plain shield's pick, since the
    slides only add candidates; and some picks are slides, moving joints the plain shield
    can only move whole or not at all."""
    margin, overshoot = 0.03, 0.02
    plain = Shield(pillar, margin=margin, overshoot=overshoot, slide=False)
    sliding = Shield(pillar, margin=margin, overshoot=overshoot)  # slides by default
    q, qpos, wanted, boxes = _pushes_into_the_pillar(pillar, margin)
    last = q
    pick = {s: np.asarray(jax.jit(jax.vmap(s._choose, in_axes=(0, None, 0, 0, None)))(
        q, qpos, last, wanted, boxes)) for s in (plain, sliding)}
    got, got_plain = pick[sliding], pick[plain]
    low, high = np.asarray(pillar.cfg.allowable_low), np.asarray(pillar.cfg.allowable_high)
    slid = 0
    for i in range(len(q)):
        assert np.all(np.abs(got[i] - last[i]) <= pillar.max_joint_step + 1e-6)
        assert np.all((got[i] >= low - 1e-6) & (got[i] <= high + 1e-6))
        ahead = wanted[i] - last[i]
        assert (got[i] - last[i]) @ ahead >= (got_plain[i] - last[i]) @ ahead - 1e-6
        if np.array_equal(got[i], last[i]):
            continue
        assert _pose_segment_clearance(pillar, q[i], qpos, boxes, got[i], 8,
                                       overshoot) >= margin - 1e-5
        slid += not np.all((got[i] == wanted[i]) | (got[i] == last[i]))
    assert slid >= 2, slid


def test_sliding_shield_stalls_less_and_never_collides(clutter_direct_runs):
    """On clutter the direct move pushes into boxes and the plain shield stalls it; the
    sliding shield stalls it less and succeeds at least as often, still with no collision
    in the env and no touching path in C MuJoCo's dense re-check."""
    holding, sliding = (r.per_episode for r in clutter_direct_runs)
    assert holding["stalled"].sum() >= 5
    assert sliding["stalled"].sum() < holding["stalled"].sum()
    assert sliding["pose_success"].sum() >= holding["pose_success"].sum()
    for m in (holding, sliding):
        assert m["collision"].sum() == 0
        assert (m["recheck_obstacle_contacts"] > 0).sum() == 0
        assert (m["recheck_self_contacts"] > 0).sum() == 0


def test_shield_removes_the_direct_moves_collisions(direct_runs):
    """The direct move runs into the pillar on some episodes; shielded, no episode collides
    in the env and no executed path touches an obstacle in C MuJoCo's dense re-check."""
    plain, shielded = (r.per_episode for r in direct_runs)
    assert plain["collision"].sum() >= 3
    assert (plain["recheck_obstacle_contacts"] > 0).sum() >= 1
    assert shielded["collision"].sum() == 0
    assert (shielded["recheck_obstacle_contacts"] > 0).sum() == 0
    assert (shielded["recheck_self_contacts"] > 0).sum() == 0


def test_shield_leaves_far_episodes_alone(direct_runs):
    """Episodes that never come near an obstacle run exactly as without the shield."""
    plain, shielded = direct_runs
    far = plain.per_episode["min_clearance"] >= 0.03
    assert far.sum() >= EPISODES // 2
    np.testing.assert_allclose(shielded.trajectory.joint_angles[:, far],
                               plain.trajectory.joint_angles[:, far], atol=1e-4)
    np.testing.assert_array_equal(shielded.per_episode["pose_success"][far],
                                  plain.per_episode["pose_success"][far])


def test_shield_needs_obstacles_and_the_env_itself(pillar):
    with pytest.raises(ValueError, match="obstacles"):
        Shield(make_env())
    with pytest.raises(ValueError, match="UR5Reach"):
        Shield(Shield(pillar))
    with pytest.raises(ValueError, match="margin"):
        Shield(pillar, margin=0.0)
    with pytest.raises(ValueError, match="chunk"):
        Shield(pillar, chunk=0)


def test_env_config_puts_the_shield_in_front(pillar):
    """``shield_margin`` > 0 makes ``make_env`` (and so training and evaluation) shielded."""
    env = make_env(scene="pillar.xml", shield_margin=0.02)
    assert isinstance(env, Shield) and env.margin == 0.02 and env.slide  # slides by default
    assert not make_env(scene="pillar.xml", shield_margin=0.02, shield_slide=False).slide
    assert not isinstance(env.env, Shield)  # eval.py --shield replaces the margin, one layer
    assert env.observation_size == pillar.observation_size and env.has_obstacles
    assert not isinstance(make_env(scene="pillar.xml"), Shield)
    with pytest.raises(ValueError, match="obstacles"):
        make_env(shield_margin=0.01)
    with pytest.raises(ValueError, match="shield_margin"):
        make_env(scene="pillar.xml", shield_margin=-0.01)
