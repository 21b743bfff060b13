"""The serial-chain physics step against C MuJoCo, and the env on it against the env on MJX."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from support import servo_reference

from mjx_ur5.env import EnvConfig, load_model
from mjx_ur5.env.chain import ChainPhysics, cholesky_solve, unsupported
from mjx_ur5.env.reach import UR5Reach

HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])


def _random_states(model, rng, count):
    for _ in range(count):
        qpos = rng.uniform(-3.0, 3.0, model.nq)
        qvel = rng.uniform(-4.0, 4.0, model.nv)
        # Targets near and far from the pose: some servos saturate at their force range.
        ctrl = qpos + rng.uniform(-0.4, 0.4, model.nu) * rng.choice([0.1, 1.0], model.nu)
        yield qpos, qvel, ctrl


def _compare_accelerations(model, rng, count=30):
    """Largest |qacc - C MuJoCo's qacc| relative to the largest |qacc|, over random states."""
    chain = ChainPhysics.from_model(model)
    forward = jax.jit(chain.forward)
    data = mujoco.MjData(model)
    worst = 0.0
    for qpos, qvel, ctrl in _random_states(model, rng, count):
        data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, ctrl
        mujoco.mj_forward(model, data)
        got = np.asarray(forward(*(jnp.asarray(x, jnp.float32) for x in (qpos, qvel, ctrl))))
        worst = max(worst, np.abs(got - data.qacc).max() / np.abs(data.qacc).max())
    return worst


def test_accelerations_match_c_mujoco_on_the_env_model():
    """qacc of mj_forward (float64) at random poses, speeds and servo targets, the env's
    model (gravity compensated on every link, position servos with force ranges)."""
    model = load_model(EnvConfig())
    # Measured: 4e-6 of the largest acceleration (hundreds of rad/s^2), float32's rounding.
    assert _compare_accelerations(model, np.random.default_rng(0)) < 5e-5


def test_gravity_and_springs_match_c_mujoco():
    """The terms the env's model zeroes (gravity without compensation, joint springs, an
    unlimited actuator) are MuJoCo's too."""
    model = load_model(EnvConfig())
    model.body_gravcomp[:] = 0.0
    model.body_gravcomp[3] = 0.5
    model.jnt_stiffness[:] = [5.0, 10.0, 3.0, 1.0, 0.5, 0.2]
    model.qpos_spring[:] = np.linspace(-0.5, 0.5, model.nq)
    model.actuator_forcelimited[0] = 0
    model.actuator_ctrllimited[1] = 0
    assert _compare_accelerations(model, np.random.default_rng(1)) < 5e-5
    # The gravity really acts: with the arm at rest and servos at the pose, the only
    # acceleration is gravity's.
    chain = ChainPhysics.from_model(model)
    still = np.asarray(chain.forward(jnp.asarray(HOME, jnp.float32), jnp.zeros(6),
                                     jnp.asarray(HOME, jnp.float32)))
    assert np.abs(still).max() > 1.0


def test_trajectory_matches_c_mujoco():
    """100 control steps of 5 substeps under rate-limited servo targets with two jumps, the
    same protocol and tolerances as MJX's own test against C MuJoCo (test_scene.py)."""
    cfg = EnvConfig()
    model = load_model(cfg)
    q0, ctrl, reference = servo_reference(cfg, model, HOME)
    chain = ChainPhysics.from_model(model)

    def control_step(x, c):
        x = jax.lax.fori_loop(0, cfg.physics_substeps, lambda _, x: chain.step(*x, c), x)
        return x, jnp.concatenate(x)

    x0 = (jnp.asarray(q0, jnp.float32), jnp.zeros(6))
    _, states = jax.jit(lambda x, c: jax.lax.scan(control_step, x, c))(
        x0, jnp.asarray(ctrl, jnp.float32))
    states = np.asarray(states)
    assert np.abs(reference[:, :6] - q0).max() > 0.5  # the arm really moved
    np.testing.assert_allclose(states[:, :6], reference[:, :6], rtol=0, atol=5e-6)
    np.testing.assert_allclose(states[:, 6:], reference[:, 6:], rtol=0, atol=1e-4)


def test_cholesky_solve():
    a = np.random.default_rng(2).normal(size=(6, 6))
    a = a @ a.T + 0.5 * np.eye(6)
    b = np.arange(6.0) - 2.0
    np.testing.assert_allclose(np.asarray(cholesky_solve(jnp.asarray(a), jnp.asarray(b))),
                               np.linalg.solve(a, b), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("edit, reason", [
    (lambda m: setattr(m.opt, "disableflags", 0), "mjDSBL_CONTACT"),
    (lambda m: setattr(m.opt, "integrator", mujoco.mjtIntegrator.mjINT_RK4), "Euler"),
    (lambda m: m.actuator_dyntype.__setitem__(0, mujoco.mjtDyn.mjDYN_FILTER), "actuators"),
    (lambda m: setattr(m.opt, "viscosity", 0.1), "fluid"),
    (lambda m: setattr(m.opt, "disableflags", m.opt.disableflags
                       | mujoco.mjtDisableBit.mjDSBL_DAMPER), "mjDSBL_DAMPER"),
])
def test_models_outside_the_case_are_refused(edit, reason):
    model = load_model(EnvConfig())
    edit(model)
    assert reason in unsupported(model)
    with pytest.raises(ValueError, match="serial-chain step cannot simulate"):
        ChainPhysics.from_model(model)


def test_a_free_joint_is_refused():
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><option integrator='Euler'><flag contact='disable' constraint='disable' "
        "eulerdamp='disable'/></option><worldbody><body><freejoint/><geom size='0.1'/>"
        "</body></worldbody></mujoco>")
    assert "hinge" in unsupported(model)


def test_bad_physics_name_is_refused():
    with pytest.raises(ValueError, match="physics must be one of"):
        UR5Reach(EnvConfig(physics="warp"))


@pytest.mark.parametrize("scene", ["reach.xml", "pillar.xml"])
def test_env_on_the_chain_matches_the_env_on_mjx(scene):
    """The same episodes (resets, random actions, 60 control steps) on both physics give the
    same observations, rewards and collision flags."""
    rollouts = {}
    for physics in ("mjx", "chain"):
        env = UR5Reach(dataclasses.replace(EnvConfig(scene=scene), physics=physics))
        keys = jax.random.split(jax.random.PRNGKey(3), 8)
        actions = jax.random.uniform(jax.random.PRNGKey(4), (60, 8, env.action_size),
                                     minval=-1.0, maxval=1.0)

        def roll(keys, actions, env=env):
            def body(state, action):
                state = jax.vmap(env.step)(state, action)
                return state, (state.obs, state.reward, state.done)
            return jax.lax.scan(body, jax.vmap(env.reset)(keys), actions)[1]

        rollouts[physics] = [np.asarray(x) for x in jax.jit(roll)(keys, actions)]
    (obs_m, rew_m, done_m), (obs_c, rew_c, done_c) = rollouts["mjx"], rollouts["chain"]
    assert np.abs(obs_m[-1] - obs_m[0]).max() > 0.1  # the arms moved
    np.testing.assert_allclose(obs_c, obs_m, rtol=0, atol=1e-4)
    np.testing.assert_allclose(rew_c, rew_m, rtol=0, atol=1e-3)
    np.testing.assert_array_equal(done_c, done_m)


@pytest.mark.parametrize("scene", ["reach.xml", "pillar.xml", "shelf.xml", "window.xml",
                                   "clutter.xml"])
def test_every_scene_is_in_the_chains_case(scene):
    """The GPU preset steps the chain on every shipped scene: each one's env model is a
    chain of the arm's six hinges (obstacles and the target are bodies without joints)."""
    model = load_model(EnvConfig(scene=scene))
    assert unsupported(model) == ""
    chain = ChainPhysics.from_model(model)
    assert sorted(d for d in chain.joint_dof if d >= 0) == list(range(6))
