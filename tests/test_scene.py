"""The MJCF scene against UR's DH kinematics, and MJX against C MuJoCo on the env's model."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from support import servo_reference

from mjx_ur5 import kinematics
from mjx_ur5.env import EnvConfig, load_model
from mjx_ur5.env.config import SCENE_DIR

HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
# UR's published joint torque limits (Nm) and link masses (kg; the forearm is 2.275 in the DH
# table, 2.33 on Universal Robots' "DH parameters for calculations of kinematics and
# dynamics" page).
TORQUE_LIMITS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
LINK_MASSES = {"shoulder_link": 3.7, "upper_arm_link": 8.393, "forearm_link": 2.33,
               "wrist_1_link": 1.219, "wrist_2_link": 1.219, "wrist_3_link": 0.1879}


@pytest.fixture(scope="module")
def scene():
    """The task scene as written (contacts enabled)."""
    return mujoco.MjModel.from_xml_path(str(SCENE_DIR / "reach.xml"))


def _id(model, kind, name):
    index = mujoco.mj_name2id(model, kind, name)
    assert index >= 0, f"{name} missing from the model"
    return index


def qpos_of(model):
    """qpos addresses of the six arm joints, in UR's order."""
    return np.array([model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]
                     for n in kinematics.JOINT_NAMES])


@pytest.mark.parametrize("source", ["scene", "env_model"])
def test_sites_match_dh_forward_kinematics(source, scene):
    model = scene if source == "scene" else load_model(EnvConfig())
    data = mujoco.MjData(model)
    site = lambda name: _id(model, mujoco.mjtObj.mjOBJ_SITE, name)  # noqa: E731
    rng = np.random.default_rng(0)
    for q in rng.uniform(-2 * np.pi, 2 * np.pi, (300, 6)):
        data.qpos[qpos_of(model)] = q
        mujoco.mj_kinematics(model, data)
        tool = kinematics.forward_kinematics(q)
        # Measured agreement is ~1e-15: the body chain is the DH chain.
        np.testing.assert_allclose(data.site_xpos[site("end_effector")], tool[:3, 3], atol=1e-12)
        np.testing.assert_allclose(data.site_xmat[site("end_effector")].reshape(3, 3),
                                   tool[:3, :3], atol=1e-12)
        np.testing.assert_allclose(data.site_xpos[site("flange")],
                                   kinematics.forward_kinematics(q, tool_length=0.0)[:3, 3],
                                   atol=1e-12)
        np.testing.assert_allclose(data.site_xpos[site("elbow")], kinematics.elbow_position(q),
                                   atol=1e-12)
        np.testing.assert_allclose(data.site_xpos[site("wrist_2")],
                                   kinematics.wrist_2_position(q), atol=1e-12)


def test_home_pose_points_down_without_contacts(scene):
    assert not scene.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    data = mujoco.MjData(scene)
    data.qpos[qpos_of(scene)] = HOME
    mujoco.mj_forward(scene, data)
    ee = _id(scene, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
    np.testing.assert_allclose(data.site_xmat[ee].reshape(3, 3)[:, 2], [0, 0, -1], atol=1e-12)
    assert data.site_xpos[ee][2] > 0.1  # above the table top (z = 0)
    assert data.ncon == 0


def test_collisions_are_detected_when_the_arm_hits_the_table(scene):
    """Makes the no-contact checks meaningful: the same scene does report real contacts."""
    data = mujoco.MjData(scene)
    data.qpos[qpos_of(scene)] = [0.0, 0.5, 0.0, -np.pi / 2, -np.pi / 2, 0.0]  # arm tilted down
    mujoco.mj_forward(scene, data)
    pairs = {(scene.geom(c.geom1).name, scene.geom(c.geom2).name)
             for c in data.contact[:data.ncon]}
    assert ("upper_arm_geom", "table") in pairs


def test_target_is_a_mocap_body_that_never_collides(scene):
    body = _id(scene, mujoco.mjtObj.mjOBJ_BODY, "target")
    assert scene.body_mocapid[body] == 0
    geoms = np.flatnonzero(scene.geom_bodyid == body)
    assert len(geoms) == 1
    assert scene.geom_contype[geoms[0]] == 0 and scene.geom_conaffinity[geoms[0]] == 0
    # Put the disc right on the suction cup: still no contact.
    data = mujoco.MjData(scene)
    data.qpos[qpos_of(scene)] = HOME
    mujoco.mj_kinematics(scene, data)
    data.mocap_pos[0] = data.site_xpos[_id(scene, mujoco.mjtObj.mjOBJ_SITE, "end_effector")]
    mujoco.mj_forward(scene, data)
    assert data.ncon == 0


def test_six_hinge_joints_and_six_position_servos(scene):
    assert scene.njnt == 6 and scene.nq == 6 and scene.nv == 6 and scene.nu == 6
    for i, name in enumerate(kinematics.JOINT_NAMES):
        joint = _id(scene, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert scene.jnt_type[joint] == mujoco.mjtJoint.mjJNT_HINGE
        assert not scene.jnt_limited[joint]  # ranges are the env's job (no limit constraints)
        actuator = _id(scene, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        assert scene.actuator_trntype[actuator] == mujoco.mjtTrn.mjTRN_JOINT
        assert scene.actuator_trnid[actuator, 0] == joint
        # A position servo: force = kp * ctrl - kp * q - kv * qdot.
        kp = scene.actuator_gainprm[actuator, 0]
        assert scene.actuator_gaintype[actuator] == mujoco.mjtGain.mjGAIN_FIXED
        assert scene.actuator_biastype[actuator] == mujoco.mjtBias.mjBIAS_AFFINE
        assert kp > 0 and scene.actuator_biasprm[actuator, 1] == -kp
        assert scene.actuator_biasprm[actuator, 2] < 0
        assert scene.actuator_forcelimited[actuator]
        np.testing.assert_array_equal(scene.actuator_forcerange[actuator],
                                      [-TORQUE_LIMITS[i], TORQUE_LIMITS[i]])
        np.testing.assert_allclose(scene.actuator_ctrlrange[actuator], [-2 * np.pi, 2 * np.pi],
                                   atol=1e-6)


def test_link_masses_are_urs(scene):
    for name, mass in LINK_MASSES.items():
        assert scene.body_mass[_id(scene, mujoco.mjtObj.mjOBJ_BODY, name)] == pytest.approx(mass)


def test_env_physics_model():
    cfg = EnvConfig(control_dt=0.02, physics_substeps=4)
    model = load_model(cfg)
    assert model.opt.timestep == pytest.approx(0.005)
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert not model.geom_contype.any() and not model.geom_conaffinity.any()


def test_mjx_step_matches_c_mujoco():
    """The env's physics model stepped in C MuJoCo (float64) and MJX (float32) for 100 control
    steps of 5 substeps, with servo targets that move like the env's (rate-limited, held
    directions) and a few jumps that saturate the actuators."""
    cfg = EnvConfig()
    model = load_model(cfg)
    q0, ctrl, reference = servo_reference(cfg, model, HOME)

    mjx_model = mjx.put_model(model)

    def control_step(d, c):
        d = jax.lax.fori_loop(0, cfg.physics_substeps, lambda _, d: mjx.step(mjx_model, d),
                              d.replace(ctrl=c))
        return d, jnp.concatenate([d.qpos, d.qvel])

    d0 = mjx.make_data(mjx_model).replace(qpos=jnp.asarray(q0, jnp.float32))
    _, states = jax.jit(lambda d, c: jax.lax.scan(control_step, d, c))(
        d0, jnp.asarray(ctrl, jnp.float32))
    states = np.asarray(states)

    assert np.abs(reference[:, :6] - q0).max() > 0.5  # the arm really moved
    # Measured: max |dq| 4e-7 rad and |dqdot| 7e-6 rad/s, for speeds up to 5 rad/s.
    np.testing.assert_allclose(states[:, :6], reference[:, :6], rtol=0, atol=5e-6)
    np.testing.assert_allclose(states[:, 6:], reference[:, 6:], rtol=0, atol=1e-4)
