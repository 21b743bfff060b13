"""The reach environment: observation, reward (eqs. 1-5), joint ranges, action modes, episode
ends, determinism, jit behaviour and configuration errors."""

from __future__ import annotations

import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from support import (
    NUM_ENVS,
    absolute_action,
    bounds32,
    dh_reference,
    in_range_ik,
    qpos_index,
)

from mjx_ur5 import kinematics
from mjx_ur5.env import (
    OBS_SIZE,
    OBS_SLICES,
    REWARD_TERMS,
    EnvConfig,
    UR5Reach,
    held_out_episodes,
    make_env,
    target_set_keys,
)
from mjx_ur5.env.reach import observation_size
from mjx_ur5.env.success import success_flags


def _subsample(rollout, every=20):
    """(arm qpos (S, 6), target (S, 3), obs (S, 17)) of the reset state and every ``every``-th
    step of all envs."""
    def pick(name):
        states = np.concatenate([rollout.first[name][None], rollout.steps[name][::every]])
        return states.reshape(-1, states.shape[-1])

    return pick("qpos"), pick("target"), pick("obs")


# --- observation (section 2.2) --------------------------------------------------------------
def test_observation_layout(random_rollout):
    batch, rollout = random_rollout
    cfg = batch.env.cfg
    assert set(OBS_SLICES) == {"joint_angles", "elbow_position", "wrist_2_position",
                               "elbow_to_goal", "wrist_2_to_goal", "goal_distance"}
    covered = sorted(i for s in OBS_SLICES.values() for i in range(OBS_SIZE)[s])
    assert covered == list(range(OBS_SIZE)) == list(range(17))
    actuated = [kinematics.JOINT_NAMES.index(n) for n in cfg.actuated_joints]
    qpos, target, obs = _subsample(rollout)
    for q, goal, o in zip(qpos, target, obs, strict=True):
        ref = dh_reference(q)
        part = {name: o[s] for name, s in OBS_SLICES.items()}
        np.testing.assert_array_equal(part["joint_angles"], q[actuated])
        # float32 MJX kinematics against float64 DH: ~1e-6 m.
        np.testing.assert_allclose(part["elbow_position"], ref["elbow"], atol=1e-5)
        np.testing.assert_allclose(part["wrist_2_position"], ref["wrist_2"], atol=1e-5)
        np.testing.assert_allclose(part["elbow_to_goal"], goal - ref["elbow"], atol=1e-5)
        np.testing.assert_allclose(part["wrist_2_to_goal"], goal - ref["wrist_2"], atol=1e-5)
        np.testing.assert_allclose(part["goal_distance"],
                                   [np.linalg.norm(goal - ref["end_effector"])], atol=1e-5)


def _c_mujoco_sites(env, q):
    """(elbow, wrist_2, end effector, tool z axis) of C MuJoCo's mj_kinematics at arm q (6,)."""
    import mujoco
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[env.arm_qpos_index] = q
    mujoco.mj_kinematics(m, d)
    sid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
    ee = sid("end_effector")
    return (d.site_xpos[sid("elbow")].copy(), d.site_xpos[sid("wrist_2")].copy(),
            d.site_xpos[ee].copy(), d.site_xmat[ee].reshape(3, 3)[:, 2].copy())


def test_observation_and_orientation_match_c_mujoco(random_rollout):
    """Obs sites, goal distance and tool orientation of reset and stepped states against
    C MuJoCo's own kinematics of the same angles (independent of the DH chain the env uses)."""
    batch, rollout = random_rollout
    assert batch.env.dh_sites
    qpos, target, obs = _subsample(rollout, every=40)
    orient = np.concatenate([rollout.first["metrics"]["orientation_error"][None],
                             rollout.steps["metrics"]["orientation_error"][::40]]).reshape(-1)
    for q, goal, o, err in zip(qpos, target, obs, orient, strict=True):
        elbow, wrist_2, ee, z = _c_mujoco_sites(batch.env, q)
        np.testing.assert_allclose(o[OBS_SLICES["elbow_position"]], elbow, atol=1e-5)
        np.testing.assert_allclose(o[OBS_SLICES["wrist_2_position"]], wrist_2, atol=1e-5)
        np.testing.assert_allclose(o[16], np.linalg.norm(goal - ee), atol=1e-5)
        np.testing.assert_allclose(err, np.linalg.norm(z - [0.0, 0.0, -1.0]), atol=1e-5)


def test_observed_servo_state_is_the_targets_lag_and_c_mujocos_velocities():
    """With ``observe_servo`` the paper's 17 values are followed by the servo targets minus
    the actuated angles and the actuated velocities: zero at a reset, the rate-limited target
    that servo_target's rule gives for the action (worked out here) after a step, and the
    velocities C MuJoCo's own mj_step reaches from the same state and controls. The
    observation reads the physics' state alike for both step codes; the serial-chain one
    compiles in a fraction of mjx.step's time."""
    import mujoco
    env, plain = make_env(observe_servo=True, physics="chain"), make_env(physics="chain")
    n = len(env.cfg.actuated_joints)
    assert env.observation_size == OBS_SIZE + 2 * n == observation_size(env.cfg) == 25
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    states, base = jax.jit(jax.vmap(env.reset))(keys), jax.jit(jax.vmap(plain.reset))(keys)
    np.testing.assert_array_equal(states.obs[:, :OBS_SIZE], base.obs)
    np.testing.assert_array_equal(states.obs[:, OBS_SIZE:], 0.0)
    actions = jax.random.uniform(jax.random.PRNGKey(6), (4, n), minval=-1.0, maxval=1.0)
    new = jax.jit(jax.vmap(env.step))(states, actions)
    np.testing.assert_array_equal(new.obs[:, :OBS_SIZE],
                                  jax.jit(jax.vmap(plain.step))(base, actions).obs)
    act = env.actuated_qpos_index
    q0 = np.asarray(states.pipeline_state.qpos)[:, act]
    low, high = bounds32(env.cfg)
    goal = low + (np.asarray(actions) + 1.0) * 0.5 * (high - low)
    step = env.cfg.max_joint_speed * env.cfg.control_dt
    target = q0 + np.clip(goal - q0, -step, step)
    q1 = np.asarray(new.pipeline_state.qpos)[:, act]
    np.testing.assert_allclose(new.obs[:, OBS_SIZE:OBS_SIZE + n], target - q1, atol=1e-5)
    model = env.mj_model
    data = mujoco.MjData(model)
    for i in range(len(keys)):
        data.qpos[:] = np.asarray(states.pipeline_state.qpos[i], np.float64)
        data.qvel[:] = 0.0
        data.ctrl[:] = np.asarray(new.pipeline_state.ctrl[i], np.float64)
        for _ in range(env.cfg.physics_substeps):
            mujoco.mj_step(model, data)
        velocity = data.qvel[[model.jnt_dofadr[model.joint(j).id] for j in env.cfg.actuated_joints]]
        assert np.abs(velocity).max() > 0.1  # the servos are moving the arm
        np.testing.assert_allclose(new.obs[i, OBS_SIZE + n:], velocity, rtol=1e-3, atol=1e-3)


def test_a_scene_off_the_dh_chain_falls_back_to_mjx_kinematics(tmp_path):
    """A base moved 0.1 m along x breaks the DH shortcut: the env detects it from C MuJoCo and
    computes its sites with mjx.kinematics, so the observation stays right."""
    from mjx_ur5.env.config import SCENE_DIR
    (tmp_path / "reach.xml").write_text((SCENE_DIR / "reach.xml").read_text())
    arm = (SCENE_DIR / "ur5.xml").read_text()
    assert arm.count('<body name="base" childclass="ur5">') == 1
    (tmp_path / "ur5.xml").write_text(arm.replace('<body name="base" childclass="ur5">',
                                                  '<body name="base" childclass="ur5" '
                                                  'pos="0.1 0 0">'))
    moved = make_env(scene=str(tmp_path / "reach.xml"))
    assert not moved.dh_sites
    state = jax.jit(moved.reset)(jax.random.PRNGKey(3))
    q = np.asarray(state.pipeline_state.qpos)[moved.arm_qpos_index]
    elbow, wrist_2, ee, _ = _c_mujoco_sites(moved, q)
    obs = np.asarray(state.obs)
    np.testing.assert_allclose(obs[OBS_SLICES["elbow_position"]], elbow, atol=1e-5)
    np.testing.assert_allclose(obs[OBS_SLICES["wrist_2_position"]], wrist_2, atol=1e-5)
    goal = np.asarray(state.pipeline_state.mocap_pos[0])
    np.testing.assert_allclose(obs[16], np.linalg.norm(goal - ee), atol=1e-5)
    assert abs(elbow[0] - kinematics.elbow_position(q)[0] - 0.1) < 1e-9  # really moved


# --- reward, eqs. (1)-(5) -------------------------------------------------------------------
PAPER_REWARD = {"success_rule": "arrive", "orientation_penalty": 0.0}
# The paper's reward (PAPER_REWARD):
# (d_p, d_c, |o_e - o_d|) -> (r_d, r_o, r_a, r_k) with the defaults r_ah = 0.02, r_ap = 1,
# o_th = 0.1, r_op = 0.001, r_th = 0.01, r_j = 0.005.
REWARD_CASES = [
    ((0.500, 0.495, 0.050), (0.005, 0.001, 0.0, 0.0)),     # small progress, tool down
    ((0.500, 0.480, 0.150), (0.020, 0.0, 0.0, -0.005)),    # a jerk towards the goal
    ((0.480, 0.500, 0.099), (-0.020, 0.001, 0.0, -0.005)),  # a jerk away: |r_d| counts
    ((0.300, 0.305, 0.101), (-0.005, 0.0, 0.0, 0.0)),      # small retreat, tool tilted
    ((0.025, 0.019, 0.000), (0.006, 0.001, 1.0, 0.0)),     # arrival just inside r_ah
    ((0.025, 0.021, 2.000), (0.004, 0.0, 0.0, 0.0)),       # just outside r_ah, tool up
    ((0.050, 0.000, 0.020), (0.050, 0.001, 1.0, -0.005)),  # arrival with a jerk
]


# The default reward: success needs the tool down (|o_e - o_d| < o_th) as well, and r_o pays
# -k |o_e - o_d| at every step, k = 0.02.
POSE_REWARD_CASES = [
    ((0.500, 0.495, 0.050), (0.005, 0.001 - 0.001, 0.0, 0.0)),     # tool down, away
    ((0.025, 0.019, 0.000), (0.006, 0.001, 1.0, 0.0)),             # arrival, tool down
    ((0.025, 0.019, 0.099), (0.006, 0.001 - 0.00198, 1.0, 0.0)),   # just inside o_th
    ((0.025, 0.019, 0.101), (0.006, -0.00202, 0.0, 0.0)),          # arrived, tilted
    ((0.025, 0.019, 2.000), (0.006, -0.04, 0.0, 0.0)),             # arrived, tool up
    ((0.050, 0.000, 0.300), (0.050, -0.006, 0.0, -0.005)),         # tilted, with a jerk
]


@pytest.fixture(scope="module")
def paper_reward_env():
    return make_env(**PAPER_REWARD)


@pytest.mark.parametrize("inputs, expected", REWARD_CASES)
def test_reward_terms_follow_eqs_2_to_5(paper_reward_env, inputs, expected):
    terms = paper_reward_env.reward_terms(*(jnp.float32(x) for x in inputs))
    assert tuple(terms) == REWARD_TERMS
    for name, value in zip(REWARD_TERMS, expected, strict=True):
        assert terms[name].dtype == jnp.float32
        assert float(terms[name]) == pytest.approx(value, abs=1e-6), name


@pytest.mark.parametrize("inputs, expected", POSE_REWARD_CASES)
def test_default_reward_pays_arrival_only_with_the_tool_down(env, inputs, expected):
    assert env.cfg.success_rule == "pose" and env.cfg.orientation_penalty == 0.02
    terms = env.reward_terms(*(jnp.float32(x) for x in inputs))
    for name, value in zip(REWARD_TERMS, expected, strict=True):
        assert float(terms[name]) == pytest.approx(value, abs=1e-6), name


# (d_c, |o_e - o_d|) -> (arrived, pose_success); o_th = 0.1, r_ah = 0.02.
SUCCESS_CASES = [
    ((0.019, 0.05), (True, True)),    # neither far nor tilted
    ((0.019, 0.15), (True, False)),   # tilted
    ((0.021, 0.05), (False, False)),  # far
    ((0.300, 1.50), (False, False)),  # both
]


@pytest.mark.parametrize("inputs, expected", SUCCESS_CASES)
@pytest.mark.parametrize("rule", ["pose", "arrive"])
def test_success_rule_on_hand_built_states(inputs, expected, rule):
    cfg = EnvConfig(success_rule=rule)
    arrived, pose, success = success_flags(cfg, *(np.float32(x) for x in inputs))
    assert (bool(arrived), bool(pose)) == expected
    assert bool(success) == (expected[1] if rule == "pose" else expected[0])
    # The env's JAX path gives the same flags, as floats.
    env_flags = UR5Reach.success(SimpleNamespace(cfg=cfg), *(jnp.float32(x) for x in inputs))
    assert [float(f) for f in env_flags] == [float(arrived), float(pose), float(success)]


def test_reward_terms_use_the_configured_constants():
    cfg = EnvConfig(arrive_threshold=0.05, arrive_reward=10.0, orientation_threshold=0.3,
                    orientation_reward=0.2, orientation_penalty=0.5, smoothness_threshold=0.001,
                    smoothness_penalty=0.7)
    env = UR5Reach(cfg)
    d_p = jnp.array([0.50, 0.50, 0.06, 0.06], jnp.float32)
    d_c = jnp.array([0.4995, 0.49, 0.049, 0.051], jnp.float32)
    err = jnp.array([0.29, 0.31, 0.0, 1.0], jnp.float32)
    terms = {k: np.asarray(v) for k, v in env.reward_terms(d_p, d_c, err).items()}
    np.testing.assert_allclose(terms["distance_reward"], [0.0005, 0.01, 0.011, 0.009], atol=1e-6)
    np.testing.assert_allclose(terms["orientation_reward"],
                               np.float32([0.2 - 0.145, -0.155, 0.2, -0.5]), atol=1e-6)
    np.testing.assert_array_equal(terms["arrive_reward"], [0, 0, 10, 0])
    np.testing.assert_array_equal(terms["smoothness_reward"], np.float32([0, -0.7, -0.7, -0.7]))


def test_reward_of_real_steps_is_eq_1(random_rollout):
    """On real steps: r = r_d + r_o + r_a + r_k with r_d = d_p - d_c, d_p the distance of the
    state the step started from; and every term recomputed from the DH model of the new
    state, away from the thresholds."""
    batch, rollout = random_rollout
    cfg, steps = batch.env.cfg, rollout.steps
    metrics = steps["metrics"]
    np.testing.assert_allclose(steps["reward"], sum(metrics[n] for n in REWARD_TERMS),
                               rtol=0, atol=1e-6)
    d_p, d_c = rollout.before("distance", "info"), metrics["distance"]
    np.testing.assert_array_equal(metrics["distance_reward"], d_p - d_c)
    # Where an episode ended the state is already the next episode's (test_wrappers.py).
    same_episode = ~steps["done"].astype(bool)
    np.testing.assert_array_equal(steps["info"]["distance"][same_episode], d_c[same_episode])

    checked = 0
    for t in range(0, len(d_c), 10):
        for i in range(0, NUM_ENVS, 4):
            if not same_episode[t, i]:
                continue
            ref = dh_reference(steps["qpos"][t, i])
            distance = np.linalg.norm(steps["target"][t, i] - ref["end_effector"])
            r_d = d_p[t, i] - distance
            error = ref["orientation_error"]
            if (min(abs(error - cfg.orientation_threshold), abs(distance - cfg.arrive_threshold),
                    abs(abs(r_d) - cfg.smoothness_threshold)) < 1e-4):
                continue  # too close to a threshold for a float32 / float64 comparison
            down = error < cfg.orientation_threshold
            success = (distance < cfg.arrive_threshold) and (down or cfg.success_rule != "pose")
            expected = (r_d + cfg.orientation_reward * down - cfg.orientation_penalty * error
                        + cfg.arrive_reward * success
                        - cfg.smoothness_penalty * (abs(r_d) > cfg.smoothness_threshold))
            assert steps["reward"][t, i] == pytest.approx(expected, abs=1e-5)
            assert metrics["orientation_error"][t, i] == pytest.approx(error, abs=1e-5)
            checked += 1
    assert checked > 1500
    # Both sides of every threshold occur in these rollouts.
    down = metrics["orientation_error"] < cfg.orientation_threshold
    assert down.any() and (~down).any()
    assert (metrics["smoothness_reward"] != 0).any() and (metrics["smoothness_reward"] == 0).any()


# --- joint ranges and action modes ----------------------------------------------------------
def test_joint_ranges_hold_at_every_step(random_rollout):
    batch, rollout = random_rollout
    cfg = batch.env.cfg
    low, high = bounds32(cfg)
    q = rollout.steps["qpos"][..., :4]  # (T, N, 4): the actuated joints
    assert (q >= low).all() and (q <= high).all()
    target = rollout.steps["info"]["joint_target"]
    assert (target >= low).all() and (target <= high).all()
    # The rollouts do push the joints onto their range ends, so the check above is not idle.
    on_bound = (q == low) | (q == high)
    assert on_bound.any(axis=(0, 1)).sum() >= 3
    assert (np.abs(np.concatenate([rollout.first["qpos"][None], rollout.steps["qpos"]])[..., 4:]
                   - cfg.held_positions) < 0.01).all()  # held wrists stay put


def test_limit_stops_count_the_joints_put_back_on_a_bound(random_rollout, constant_rollout,
                                                         still_rollout, env):
    low, high = bounds32(env.cfg)
    for rollout in (random_rollout[1], constant_rollout, still_rollout):
        stops = rollout.steps["metrics"]["limit_stops"]
        assert (stops == np.round(stops)).all() and (stops >= 0).all() and (stops <= 4).all()
        q = rollout.steps["qpos"][..., :4]
        # A stop leaves its joint exactly on the bound (where the episode went on: at an
        # episode's end the state is already the next episode's).
        same_episode = ~rollout.steps["done"].astype(bool)
        on_bound = ((q == low) | (q == high)).sum(-1)
        assert (stops <= on_bound)[same_episode].all()
    # Driving into the range ends, the servos overshoot and the stop catches them ...
    assert (random_rollout[1].steps["metrics"]["limit_stops"] > 0).any()
    assert (constant_rollout.steps["metrics"]["limit_stops"][:, :128] > 0).any()
    # ... an arm that holds still inside its range never needs one.
    assert (still_rollout.steps["metrics"]["limit_stops"] == 0).all()


def test_hard_stop_on_a_constructed_state(env, reset, step):
    """Two joints moving fast out of their range a hair inside the bound, one moving into it
    from the bound: the first two end exactly on their bound with no outward velocity."""
    cfg = env.cfg
    low, high = bounds32(cfg)
    q_index = qpos_index(env.mj_model, cfg.actuated_joints)  # nq == nv: dof = qpos address
    state = reset(jax.random.PRNGKey(0))
    qpos, qvel = np.array(state.pipeline_state.qpos), np.array(state.pipeline_state.qvel)
    joint_target = np.array(state.info["joint_target"])
    qpos[q_index[0]], qvel[q_index[0]], joint_target[0] = high[0] - 1e-3, 3.0, high[0]
    qpos[q_index[2]], qvel[q_index[2]], joint_target[2] = low[2] + 1e-3, -3.0, low[2]
    qpos[q_index[3]], qvel[q_index[3]], joint_target[3] = high[3], -2.0, high[3] - 0.5
    state = state.replace(
        pipeline_state=state.pipeline_state.replace(qpos=jnp.asarray(qpos),
                                                    qvel=jnp.asarray(qvel)),
        info=dict(state.info, joint_target=jnp.asarray(joint_target)))
    action = absolute_action(cfg, joint_target).astype(np.float32)
    after = step(state, jnp.asarray(action))
    q, v = np.asarray(after.pipeline_state.qpos), np.asarray(after.pipeline_state.qvel)
    assert q[q_index[0]] == high[0] and v[q_index[0]] == 0.0
    assert q[q_index[2]] == low[2] and v[q_index[2]] == 0.0
    assert q[q_index[3]] < high[3] and v[q_index[3]] < 0.0  # moving inwards: left alone
    assert float(after.metrics["limit_stops"]) == 2.0


def test_absolute_actions_map_onto_the_allowable_ranges(constant_rollout, env):
    """Constant actions: -1 / +1 drive the joints to the range ends, any a to
    low + (a + 1) / 2 * (high - low)."""
    low, high = np.asarray(env.cfg.allowable_low), np.asarray(env.cfg.allowable_high)
    action = constant_rollout.actions[0]
    goal = low + (action + 1.0) / 2.0 * (high - low)
    np.testing.assert_allclose(goal[:64], np.broadcast_to(high, (64, 4)))
    np.testing.assert_allclose(goal[64:128], np.broadcast_to(low, (64, 4)))
    t = 198  # settled, before the time limit (200) resets the envs
    assert not constant_rollout.steps["done"][: t + 1].any()
    np.testing.assert_allclose(constant_rollout.steps["info"]["joint_target"][t], goal, atol=1e-6)
    # The pan's goal is up to 5 rad from the start, 1.6 s at pi rad/s; then the servo settles
    # (measured: within 8e-4 rad at step 198).
    np.testing.assert_allclose(constant_rollout.steps["qpos"][t, :, :4], goal, atol=2e-3)


def test_the_config_maps_absolute_actions_both_ways():
    """``EnvConfig.absolute_goal`` sends -1, 0, +1 to the range's ends and middle, and
    ``absolute_action`` inverts it (the tests' own reference map), in numpy float64 and in JAX
    float32 alike, keeping each input's dtype."""
    cfg = EnvConfig()
    low, high = np.asarray(cfg.allowable_low), np.asarray(cfg.allowable_high)
    np.testing.assert_allclose(cfg.absolute_goal(-np.ones(4)), low)
    np.testing.assert_allclose(cfg.absolute_goal(np.ones(4)), high)
    np.testing.assert_allclose(cfg.absolute_goal(np.zeros(4)), (low + high) / 2)
    q = np.random.default_rng(0).uniform(low, high, (32, 4))
    np.testing.assert_allclose(cfg.absolute_action(q), absolute_action(cfg, q), atol=1e-12)
    np.testing.assert_allclose(cfg.absolute_goal(cfg.absolute_action(q)), q, atol=1e-12)
    q32 = jnp.asarray(q, jnp.float32)
    back = jax.jit(lambda x: cfg.absolute_goal(cfg.absolute_action(x)))(q32)
    assert back.dtype == jnp.float32 and cfg.absolute_action(q).dtype == np.float64
    np.testing.assert_allclose(np.asarray(back), q, atol=1e-5)


def test_joint_targets_follow_the_action_rate_limited(random_rollout):
    """Per step the servo target moves by at most max_joint_speed * control_dt, towards the
    mapped goal ('absolute') or by the scaled action ('delta')."""
    batch, rollout = random_rollout
    cfg = batch.env.cfg
    low, high = np.asarray(cfg.allowable_low), np.asarray(cfg.allowable_high)
    max_step = cfg.max_joint_speed * cfg.control_dt
    prev = rollout.before("joint_target", "info").astype(np.float64)
    now = rollout.steps["info"]["joint_target"]
    same_episode = ~rollout.steps["done"].astype(bool)
    action = np.clip(rollout.actions.astype(np.float64), -1.0, 1.0)
    if cfg.action_mode == "absolute":
        goal = low + (action + 1.0) / 2.0 * (high - low)
    else:
        goal = np.clip(prev + action * max_step, low, high)
    expected = prev + np.clip(goal - prev, -max_step, max_step)
    np.testing.assert_allclose(now[same_episode], expected[same_episode], rtol=0, atol=2e-6)
    assert (np.abs(now - prev)[same_episode] <= max_step + 1e-6).all()
    assert (np.abs(now - prev)[same_episode] > max_step - 1e-6).any()  # the limit is reached


# --- episode ends ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ik_driven_episode_terminates_on_arrival(env, reset, step, seed):
    cfg = env.cfg
    state = reset(jax.random.PRNGKey(seed))
    q_index = qpos_index(env.mj_model, cfg.actuated_joints)
    goal = in_range_ik(cfg, np.asarray(state.pipeline_state.mocap_pos[0]),
                       np.asarray(state.pipeline_state.qpos[q_index]))
    action = jnp.asarray(absolute_action(cfg, goal), jnp.float32)
    for t in range(1, cfg.episode_length + 1):  # noqa: B007 (t is used after the loop)
        state = step(state, action)
        if state.done:
            break
        assert float(state.metrics["arrive_reward"]) == 0.0
        assert float(state.info["distance"]) >= cfg.arrive_threshold
    assert t < cfg.episode_length
    assert float(state.info["terminated"]) == 1.0 and float(state.info["truncation"]) == 0.0
    assert float(state.metrics["success"]) == 1.0
    assert float(state.info["distance"]) < cfg.arrive_threshold
    assert float(state.metrics["arrive_reward"]) == cfg.arrive_reward
    others = sum(float(state.metrics[n]) for n in REWARD_TERMS if n != "arrive_reward")
    assert float(state.reward) == pytest.approx(cfg.arrive_reward + others, abs=1e-6)


def test_still_episode_truncates_at_the_time_limit(env, reset, step):
    cfg = env.cfg
    state = reset(jax.random.PRNGKey(4))
    q_index = qpos_index(env.mj_model, cfg.actuated_joints)
    start = np.asarray(state.pipeline_state.qpos[q_index])
    hold = jnp.asarray(absolute_action(cfg, start), jnp.float32)
    for t in range(1, cfg.episode_length + 1):
        state = step(state, hold)
        if t < cfg.episode_length:
            assert float(state.done) == 0.0, f"episode ended at step {t}"
    assert int(state.info["step"]) == cfg.episode_length
    assert float(state.done) == 1.0
    assert float(state.info["truncation"]) == 1.0 and float(state.info["terminated"]) == 0.0
    np.testing.assert_allclose(np.asarray(state.pipeline_state.qpos[q_index]), start, atol=1e-5)


def test_still_batch_truncates_exactly_at_episode_length(still_rollout, delta_batch):
    """Zero 'delta' actions: every env, and nothing else, ends at step 200 by truncation."""
    length = delta_batch.env.cfg.episode_length
    info, done = still_rollout.steps["info"], still_rollout.steps["done"]
    ended = np.zeros_like(done)
    ended[length - 1] = 1.0
    np.testing.assert_array_equal(done, ended)
    np.testing.assert_array_equal(info["truncation"], ended)
    assert not info["terminated"].any() and not still_rollout.steps["metrics"]["success"].any()


# --- determinism ----------------------------------------------------------------------------
def test_same_key_same_episode(reset, step):
    key = jax.random.PRNGKey(42)
    runs = []
    for _ in range(2):
        state = reset(key)
        trajectory = [state]
        for k in range(10):
            action = jax.random.uniform(jax.random.PRNGKey(k), (4,), minval=-1.0, maxval=1.0)
            state = step(state, action)
            trajectory.append(state)
        runs.append(jax.device_get(trajectory))
    for a, b in zip(jax.tree.leaves(runs[0]), jax.tree.leaves(runs[1]), strict=True):
        np.testing.assert_array_equal(a, b)


def test_different_keys_different_episodes(reset):
    states = [reset(jax.random.PRNGKey(k)) for k in range(8)]
    targets = np.array([s.pipeline_state.mocap_pos[0] for s in states])
    starts = np.array([s.pipeline_state.qpos for s in states])
    for i in range(8):
        for j in range(i):
            assert np.abs(targets[i] - targets[j]).max() > 1e-3
            assert np.abs(starts[i] - starts[j]).max() > 1e-3


def test_held_out_target_sets(env, reset):
    keys = target_set_keys(3, 50)
    assert keys.shape == (50, 2)
    for k in (1, 7, 50):
        np.testing.assert_array_equal(target_set_keys(3, k), keys[:k])
    assert not np.array_equal(target_set_keys(4, 7), keys[:7])
    with pytest.raises(ValueError, match="num_targets"):
        target_set_keys(3, 0)
    # Episode i of a set is env.reset(keys[i]).
    episodes = held_out_episodes(env, 3, 8)
    assert episodes["start_q"].shape == (8, 6) and episodes["target"].shape == (8, 3)
    arm = qpos_index(env.mj_model, kinematics.JOINT_NAMES)
    for i in range(8):
        state = reset(keys[i])
        np.testing.assert_allclose(episodes["start_q"][i], state.pipeline_state.qpos[arm],
                                   atol=1e-6)
        np.testing.assert_allclose(episodes["target"][i], state.pipeline_state.mocap_pos[0],
                                   atol=1e-6)
    assert len(np.unique(episodes["target"].round(4), axis=0)) == 8


# --- jit ------------------------------------------------------------------------------------
def test_jit_smoke_and_no_retracing(env, reset, step):
    state = reset(jax.random.PRNGKey(9))
    assert state.obs.shape == (OBS_SIZE,) and state.reward.shape == () and state.done.shape == ()
    for k in range(5):
        action = jax.random.uniform(jax.random.PRNGKey(k), (env.action_size,), minval=-1,
                                    maxval=1)
        state = step(state, action)
        assert np.isfinite(np.asarray(state.obs)).all() and np.isfinite(float(state.reward))
        assert state.obs.dtype == jnp.float32
    # One trace each for the whole session: a reset state and a stepped state share one
    # signature, and no test feeds the jitted functions anything else.
    assert reset.traces == 1 and step.traces == 1
    assert reset.jitted._cache_size() == 1 and step.jitted._cache_size() == 1


# --- configuration errors -------------------------------------------------------------------
@pytest.mark.parametrize("overrides, message", [
    (dict(actuated_joints=("shoulder_pan", "shoulder_lift", "elbow", "wrist_9")),
     "unknown joint 'wrist_9'"),
    (dict(held_joints=("wrist_2", "gripper")), "unknown joint 'gripper'"),
    (dict(allowable_low=(-math.pi, -math.pi, 1.0, -math.pi),
          allowable_high=(math.pi, 0.0, 1.0, math.pi / 2), home=(0.0, -1.5, 1.0, -1.5)),
     "allowable range of elbow is empty"),
    (dict(allowable_low=(-math.pi, -math.pi, 0.0)), "allowable_low has 3 values"),
    (dict(target_radius=(0.5, 0.5)), "workspace target_radius"),
    (dict(target_height=(0.4, 0.05)), "workspace target_height"),
    (dict(arrive_threshold=-0.01), "arrive_threshold must be > 0"),
    (dict(orientation_threshold=0.0), "orientation_threshold must be > 0"),
    (dict(smoothness_threshold=-1.0), "smoothness_threshold must be > 0"),
    (dict(smoothness_penalty=-0.1), "smoothness_penalty must be >= 0"),
    (dict(action_mode="velocity"), "action_mode must be one of"),
    (dict(episode_length=0), "episode_length must be a positive integer"),
    (dict(home=(0.0, -1.5, 1.5, 2.0)), "home angle 2.0 of wrist_1"),
])
def test_bad_configuration_raises(overrides, message):
    with pytest.raises(ValueError, match=message):
        EnvConfig(**overrides)
    with pytest.raises(ValueError, match=message):
        EnvConfig().replace(**overrides)


def test_make_env_overrides():
    assert make_env(episode_length=50, action_mode="delta").cfg.episode_length == 50
    with pytest.raises(ValueError, match=r"unknown env setting\(s\) \['episode_lenght'\]"):
        make_env(episode_lenght=50)
    with pytest.raises(ValueError, match="scene file"):
        make_env(scene="no_such_scene.xml")


@pytest.mark.parametrize("shape", [(3,), (5,), (1, 4), (NUM_ENVS, 4)])
def test_step_rejects_a_wrong_action_shape(env, reset, shape):
    state = reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"action must have shape \(4,\)"):
        env.step(state, jnp.zeros(shape))
