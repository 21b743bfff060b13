"""Obstacle scenes: the JAX clearance against C MuJoCo, and what the env does with it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_ur5 import kinematics
from mjx_ur5.env import make_env, obstacles
from mjx_ur5.env.config import scene_path
from mjx_ur5.env.reach import observation_size

SCENES = ("pillar.xml", "shelf.xml", "window.xml", "clutter.xml")
CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)


def _model(scene):
    return mujoco.MjModel.from_xml_path(str(scene_path(make_env().cfg.replace(scene=scene))))


def _geom(model, name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)


def _random_boxes(scene_obstacles, seed):
    """A randomised layout drawn as the env draws it (none for a fixed scene)."""
    count = len(scene_obstacles.random_names)
    if not count:
        return np.zeros((0, 7))
    cfg = make_env().cfg
    return np.asarray(obstacles.sample_boxes(jax.random.PRNGKey(seed), cfg, count))


@pytest.mark.parametrize("scene", SCENES)
def test_capsules_follow_c_mujoco_geoms(scene):
    model = _model(scene)
    data = mujoco.MjData(model)
    arm = obstacles.ArmGeometry.from_model(model)
    assert len(arm.capsule_names) == 8 and "base_geom" not in arm.capsule_names
    # The shoulder spins in place: its height above the table never changes, so the table
    # check leaves it out.
    assert [arm.capsule_names[i] for i in arm.table_capsules] == list(arm.capsule_names[1:])
    capsules = jax.jit(arm.capsules)
    ends = [np.asarray(capsules(jnp.asarray(q, jnp.float32))[:2])[:, 0, 2]
            for q in np.random.default_rng(0).uniform(-np.pi, np.pi, (10, 6))]
    shoulder_low = [e.min() for e in ends]
    assert np.ptp(shoulder_low) < 1e-6
    for q in np.random.default_rng(1).uniform(-np.pi, np.pi, (20, 6)):
        data.qpos[:6] = q
        mujoco.mj_kinematics(model, data)
        a, b, radius = (np.asarray(x) for x in capsules(jnp.asarray(q, jnp.float32)))
        for i, name in enumerate(arm.capsule_names):
            g = _geom(model, name)
            axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
            half = model.geom_size[g, 1]
            np.testing.assert_allclose(a[i], data.geom_xpos[g] - half * axis, atol=2e-6)
            np.testing.assert_allclose(b[i], data.geom_xpos[g] + half * axis, atol=2e-6)
            assert radius[i] == pytest.approx(model.geom_size[g, 0])


@pytest.mark.parametrize("scene", SCENES)
def test_clearance_matches_c_mujoco(scene):
    """Capsule-box distances equal mj_geomDistance where both are apart; cylinders (taken as
    capsules) are never farther than C MuJoCo says; every C MuJoCo contact of the arm with an
    obstacle or the table is a collision here (no misses)."""
    model = _model(scene)
    data = mujoco.MjData(model)
    arm = obstacles.ArmGeometry.from_model(model)
    scene_obs = obstacles.SceneObstacles.from_model(model)
    rng = np.random.default_rng(2)
    pairs = jax.jit(lambda q, boxes: obstacles.pair_clearance(arm, q, boxes))
    least = jax.jit(lambda q, boxes: obstacles.clearance(arm, q, boxes, scene_obs.table_top))
    names = [*scene_obs.static_names,
             *(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
               for g in scene_obs.random_geoms)]
    model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    arm_geoms = {_geom(model, n) for n in arm.capsule_names}
    obstacle_geoms = {_geom(model, n) for n in names} | {_geom(model, "table")}
    checked = contacts = 0
    for trial in range(60):
        boxes = np.concatenate([scene_obs.static, _random_boxes(scene_obs, trial)])
        obstacles.set_boxes_in_mujoco(model, data, scene_obs,
                                      boxes[len(scene_obs.static_names):])
        q = rng.uniform(-np.pi, np.pi, 6)
        data.qpos[:6] = q
        mujoco.mj_forward(model, data)
        ours = np.asarray(pairs(jnp.asarray(q, jnp.float32), jnp.asarray(boxes, jnp.float32)))
        for i, cap in enumerate(arm.capsule_names):
            for k, box in enumerate(names):
                ref = mujoco.mj_geomDistance(model, data, _geom(model, cap), _geom(model, box),
                                             10.0, None)
                if model.geom_type[_geom(model, cap)] == CAPSULE:
                    if ref > 0 and ours[i, k] > 0:
                        assert ours[i, k] == pytest.approx(ref, abs=1e-4)
                        checked += 1
                elif ref > 0:
                    assert ours[i, k] <= ref + 1e-4
        touching = {frozenset((c.geom1, c.geom2)) for c in data.contact[:data.ncon]}
        for i, cap in enumerate(arm.capsule_names):
            for k, box in enumerate(names):
                # A capsule just inside a box is a C MuJoCo contact too (with the episode's
                # boxes placed, broad phase included). Deep crossings are left out: C
                # MuJoCo's capsule-box test can miss a segment that passes right through.
                if -0.02 < ours[i, k] < -0.002 and \
                        model.geom_type[_geom(model, cap)] == CAPSULE:
                    assert frozenset((_geom(model, cap), _geom(model, box))) in touching
        hit = any({c.geom1, c.geom2} & arm_geoms and {c.geom1, c.geom2} & obstacle_geoms
                  for c in data.contact[:data.ncon])
        if hit:
            contacts += 1
            assert float(least(jnp.asarray(q, jnp.float32), jnp.asarray(boxes, jnp.float32))) < 0
    assert checked > 100 and contacts > 5


def test_segment_distance_against_dense_samples():
    rng = np.random.default_rng(3)
    box = jnp.array([0.1, -0.2, 0.3, 0.2, 0.05, 0.3, 0.4])
    t = jnp.linspace(0.0, 1.0, 20001)[:, None]
    c, s = np.cos(0.4), np.sin(0.4)
    for _ in range(50):
        a = jnp.asarray(rng.uniform(-0.8, 0.8, 3))
        b = a + jnp.asarray(rng.normal(0.0, 0.3, 3))
        d = a + t * (b - a) - box[:3]
        local = jnp.stack([c * d[:, 0] + s * d[:, 1], c * d[:, 1] - s * d[:, 0], d[:, 2]], -1)
        want = float(obstacles.box_sdf(local, box[3:6]).min())
        assert float(obstacles.segment_box_distance(a, b, box)) == pytest.approx(want, abs=2e-4)


def test_reach_down_branches_match_reach_down_ik():
    for p in np.random.default_rng(4).uniform((-0.8, -0.8, 0.0), (0.8, 0.8, 0.5), (40, 3)):
        q, ok = kinematics.reach_down_branches(p)
        want = kinematics.reach_down_ik(p)
        assert ok.sum() == len(want)
        for row in q[ok]:
            np.testing.assert_allclose(kinematics.forward_kinematics(row)[:3, 3], p, atol=1e-9)
            assert np.isclose(kinematics.forward_kinematics(row)[2, 2], -1.0)


@pytest.mark.parametrize("scene", SCENES)
def test_resets_are_clear_and_reachable(scene):
    """Every valid reset starts clear of the obstacles and its target has a tool-down IK pose
    in range that C MuJoCo finds free of contacts with obstacles and table."""
    env = make_env(scene=scene)
    assert env.has_obstacles
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), 64))
    k = env.scene_obstacles.count
    assert states.obs.shape == (64, 17 + 8 * k) and env.observation_size == 17 + 8 * k
    assert states.info["obstacles"].shape == (64, k, 7)
    np.testing.assert_allclose(states.obs[:, 17:23], states.info["obstacles"][:, 0, :6],
                               rtol=1e-6)
    valid = np.asarray(states.info["target_valid"]) > 0
    assert valid.mean() >= 0.95
    assert (np.asarray(states.metrics["clearance"])[valid] >= env.cfg.collision_margin).all()
    # The goal's clearance kept in info is that of the arm at goal_q in the episode's boxes.
    goal_clear = jax.vmap(lambda s: env.clearance(s.pipeline_state.qpos.at[
        env.actuated_qpos_index].set(s.info["goal_q"]), s.info["obstacles"]))(states)
    np.testing.assert_allclose(states.info["goal_clearance"], goal_clear, atol=1e-6)
    assert (np.asarray(goal_clear)[valid] >= env.cfg.collision_margin).all()
    model = _model(scene)
    model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    data = mujoco.MjData(model)
    arm_geoms = {_geom(model, n) for n in env.arm_geometry.capsule_names}
    goal = jax.jit(env.tool_down_goal)
    for i in np.flatnonzero(valid)[:20]:
        obstacles.set_boxes_in_mujoco(model, data, env.scene_obstacles,
                                      np.asarray(states.info["obstacles"][i])[
                                          len(env.scene_obstacles.static_names):])
        q, ok = goal(states.pipeline_state.mocap_pos[i, 0])
        assert bool(ok)
        low, high = np.asarray(env.cfg.allowable_low), np.asarray(env.cfg.allowable_high)
        assert ((np.asarray(q[:4]) >= low - 1e-6) & (np.asarray(q[:4]) <= high + 1e-6)).all()
        data.qpos[:6] = np.asarray(q, np.float64)
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.site_xpos[mujoco.mj_name2id(
            model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")],
            states.pipeline_state.mocap_pos[i, 0], atol=1e-4)
        assert not any({c.geom1, c.geom2} & arm_geoms and
                       {c.geom1, c.geom2} - arm_geoms for c in data.contact[:data.ncon])


def test_observed_clearance_matches_c_mujoco():
    """With ``observe_clearance`` the observation ends with each capsule's distance to each
    box, capped: equal to mj_geomDistance for true capsules, never above it for cylinders,
    after a reset and after steps; the values before it are those of the plain env."""
    cap = 0.2
    env = make_env(scene="clutter.xml", observe_clearance=True, clearance_cap=cap)
    plain = make_env(scene="clutter.xml")
    k, c = env.scene_obstacles.count, len(env.arm_geometry.capsule_names)
    head = 17 + 8 * k
    assert env.observation_size == head + c * k == observation_size(env.cfg)
    keys = jax.random.split(jax.random.PRNGKey(11), 6)
    states = jax.jit(jax.vmap(env.reset))(keys)
    np.testing.assert_array_equal(states.obs[:, :head], jax.jit(jax.vmap(plain.reset))(keys).obs)
    step = jax.jit(jax.vmap(env.step))
    actions = jax.random.uniform(jax.random.PRNGKey(12), (5, 6, env.action_size), minval=-1.0,
                                 maxval=1.0)
    model = _model("clutter.xml")
    data = mujoco.MjData(model)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
             for g in env.scene_obstacles.random_geoms]
    checked = capped = 0
    for t in range(6):
        if t:
            states = step(states, actions[t - 1])
        for i in range(len(keys)):
            obstacles.set_boxes_in_mujoco(model, data, env.scene_obstacles,
                                          np.asarray(states.info["obstacles"][i]))
            data.qpos[:] = np.asarray(states.pipeline_state.qpos[i], np.float64)
            mujoco.mj_forward(model, data)
            ours = np.asarray(states.obs[i, head:]).reshape(c, k)
            for a, geom in enumerate(env.arm_geometry.capsule_names):
                for b, box in enumerate(names):
                    ref = min(mujoco.mj_geomDistance(model, data, _geom(model, geom),
                                                     _geom(model, box), 10.0, None), cap)
                    if model.geom_type[_geom(model, geom)] == CAPSULE:
                        assert ours[a, b] == pytest.approx(ref, abs=1e-4)
                        checked += 1
                        capped += ref == cap
                    else:
                        assert ours[a, b] <= ref + 1e-4
    assert checked > 100 and 0 < capped < checked


def test_collision_ends_the_episode_as_a_failure():
    """Driving the arm into the pillar: the colliding step terminates, is no success, and
    carries -r_c; clearance is reported on every step."""
    env = make_env(scene="pillar.xml")
    state = env.reset(jax.random.PRNGKey(0))
    pillar = env.scene_obstacles.static[0]
    # Pan towards the pillar and stretch the arm out low, in the absolute action mode.
    target = np.array([np.arctan2(pillar[1], pillar[0]), -0.4, 0.6, -1.5])
    low, high = np.asarray(env.cfg.allowable_low), np.asarray(env.cfg.allowable_high)
    action = jnp.asarray(2 * (target - low) / (high - low) - 1, jnp.float32)
    step = jax.jit(env.step)
    for _ in range(150):
        state = step(state, action)
        assert np.isfinite(float(state.metrics["clearance"]))
        if float(state.done):
            break
    assert float(state.metrics["collision"]) == 1.0
    assert float(state.info["terminated"]) == 1.0 and float(state.metrics["success"]) == 0.0
    assert float(state.metrics["collision_reward"]) == pytest.approx(-env.cfg.collision_penalty)
    assert float(state.metrics["clearance"]) < env.cfg.collision_margin


def test_free_space_task_is_unchanged():
    env = make_env()
    assert not env.has_obstacles and env.observation_size == 17
    state = env.reset(jax.random.PRNGKey(0))
    assert "obstacles" not in state.info and "collision" not in state.metrics


def test_bad_obstacle_scene_is_refused(tmp_path):
    scene = tmp_path / "bad.xml"
    scene.write_text(f"""<mujoco><include file="{scene_path(make_env().cfg)}"/>
      <worldbody><geom name="obstacle_ball" type="sphere" size="0.1" pos="0.5 0 0.2"/>
      </worldbody></mujoco>""")
    with pytest.raises(ValueError, match="must be a box"):
        make_env(scene=str(scene))


def test_rollout_collisions_agree_with_the_dense_recheck():
    """A policy that swings into the pillar collides in the env and in C MuJoCo's re-check;
    one that holds the start pose touches nothing in either."""
    from mjx_ur5.env.targets import valid_target_set_keys
    from mjx_ur5.evaluation.metrics import episode_metrics
    from mjx_ur5.evaluation.recheck import recheck_trajectory
    from mjx_ur5.evaluation.rollout import rollout

    env = make_env(scene="pillar.xml", episode_length=120)
    keys = valid_target_set_keys(env, 0, 6)
    pillar = env.scene_obstacles.static[0]
    low, high = np.asarray(env.cfg.allowable_low), np.asarray(env.cfg.allowable_high)
    into = np.array([np.arctan2(pillar[1], pillar[0]), -0.4, 0.6, -1.5])
    swing = jnp.asarray(2 * (into - low) / (high - low) - 1, jnp.float32)
    home = jnp.asarray(2 * (np.asarray(env.cfg.home) - low) / (high - low) - 1, jnp.float32)
    for action, collides in ((swing, True), (home, False)):
        traj = jax.device_get(jax.jit(lambda k, a=action: rollout(
            env, lambda obs: jnp.broadcast_to(a, (obs.shape[0], 4)), k))(keys))
        collided = np.asarray(traj.collision) > 0.5
        recheck = recheck_trajectory(traj, env.cfg)
        touched = recheck["recheck_obstacle_contacts"] > 0
        assert collided.all() if collides else not collided.any()
        # The env is the stricter judge (margin, cylinders as capsules): C MuJoCo finds no
        # contact on a path the env let through.
        assert not (touched & ~collided).any()
        assert (np.asarray(traj.min_clearance) < env.cfg.collision_margin).all() == collides
        per_episode = episode_metrics(traj, env.cfg)
        assert (per_episode["collision"] == collided).all()
        assert not (per_episode["success"] & collided).any()


def test_dense_recheck_finds_a_path_through_the_pillar():
    from mjx_ur5.evaluation.recheck import DenseRecheck

    env = make_env(scene="pillar.xml")
    pillar = env.scene_obstacles.static[0]
    pan = np.arctan2(pillar[1], pillar[0])
    checker = DenseRecheck(env.cfg)
    through = np.array([[pan - 1.0, -0.4, 0.6, -1.5], [pan + 1.0, -0.4, 0.6, -1.5]])
    home = np.asarray(env.cfg.home)
    above = np.array([home + (-1.0, 0, 0, 0), home + (1.0, 0, 0, 0)])
    hit, clear = checker.check(through), checker.check(above)
    assert hit["obstacle"] > 0 and clear["obstacle"] == 0
    assert hit["configurations"] >= 2.0 / 0.01


def test_observed_goal_pose_is_the_tool_down_ik_pose_less_the_angles():
    """With ``observe_goal_pose`` the observation ends with goal_q - q: goal_q puts C
    MuJoCo's end effector on the target with the tool straight down, the values before it
    are those of the plain env, and the tail follows the arm as it moves."""
    env = make_env(scene="pillar.xml", observe_goal_pose=True)
    plain = make_env(scene="pillar.xml")
    n = len(env.cfg.actuated_joints)
    assert env.observation_size == plain.observation_size + n == observation_size(env.cfg)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    states = jax.jit(jax.vmap(env.reset))(keys)
    np.testing.assert_array_equal(states.obs[:, :-n], jax.jit(jax.vmap(plain.reset))(keys).obs)
    # ``goal_pose_slice`` finds that part before the servo values too, and nowhere else.
    servo = make_env(scene="pillar.xml", observe_goal_pose=True, observe_servo=True)
    assert env.goal_pose_slice == slice(env.observation_size - n, env.observation_size)
    servo_obs = jax.jit(jax.vmap(servo.reset))(keys).obs
    np.testing.assert_array_equal(servo_obs[:, servo.goal_pose_slice], states.obs[:, -n:])
    with pytest.raises(ValueError, match="observe_goal_pose"):
        _ = plain.goal_pose_slice
    model = _model("pillar.xml")
    data = mujoco.MjData(model)
    ee = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
    step = jax.jit(jax.vmap(env.step))
    for t in range(3):
        if t:
            states = step(states, jnp.full((4, env.action_size), 0.3 * t))
        for i in range(len(keys)):
            qpos = np.asarray(states.pipeline_state.qpos[i], np.float64)
            goal_q = qpos[env.actuated_qpos_index] + np.asarray(states.obs[i, -n:], np.float64)
            data.qpos[:] = qpos
            data.qpos[env.actuated_qpos_index] = goal_q
            mujoco.mj_kinematics(model, data)
            target = np.asarray(states.pipeline_state.mocap_pos[i, 0])
            np.testing.assert_allclose(data.site_xpos[ee], target, atol=2e-4)
            tool_axis = data.site_xmat[ee].reshape(3, 3)[:, 2]
            np.testing.assert_allclose(tool_axis, [0.0, 0.0, -1.0], atol=1e-3)
