"""The reach task as a Gymnasium env on C MuJoCo: the MJX env (``env/reach.py``) in float64.

Same scene (``load_model``), servos (rate-limited joint targets in 'absolute' or 'delta' mode,
wrists held), ideal hard stops at the allowable ranges, observation (17 values, 25 with
``observe_servo``), reward terms, success (``success_flags``), termination on success and
truncation at ``episode_length``.
What differs from the MJX env is the arithmetic (float64 C MuJoCo against float32 MJX) and the
task sites (``mj_kinematics`` here, UR's DH chain there; they agree to 1e-9 m, checked when
the MJX env is built): from the same start, target and actions the observations agree to
about 1e-4 over a whole episode (``tests/test_gym_env.py``).

Episodes: ``reset(options={"key": k})`` draws the start and target the MJX env's
``reset(k)`` draws (JAX, the same sampling functions); ``options={"episode": i,
"target_set_seed": s}`` is episode i of the held-out set ``target_set_keys(s, n)``;
``options={"start_q": q, "target": p}`` sets them directly; without options the key comes
from ``self.np_random``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from mjx_ur5.env.config import ARM_JOINTS, EnvConfig
from mjx_ur5.env.reach import REWARD_TERMS, load_model, observation_size, scene_has_obstacles
from mjx_ur5.env.success import DOWN, success_flags

CAMERA = "overview"


def as_env_config(cfg: EnvConfig | dict | None) -> EnvConfig:
    """An ``EnvConfig`` from itself, ``dataclasses.asdict`` output (lists for tuples) or None."""
    if cfg is None:
        return EnvConfig()
    if isinstance(cfg, EnvConfig):
        return cfg
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(cfg) - fields)
    if unknown:
        raise ValueError(f"unknown env setting(s) {unknown}; valid: {sorted(fields)}")
    return EnvConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})


@functools.lru_cache(maxsize=8)
def _episode_sampler(cfg: EnvConfig):
    """jit'd key -> (start angles of the actuated joints, target): ``UR5Reach.reset``'s draws.

    The start's end effector (which the target keeps its distance from) comes from the same
    float32 DH chain as the MJX env's.
    """
    import jax
    import jax.numpy as jnp

    from mjx_ur5 import kinematics
    from mjx_ur5.env import targets

    model = load_model(cfg)
    index = {n: model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]
             for n in ARM_JOINTS}
    qpos0 = jnp.asarray(model.qpos0, jnp.float32)
    q_index = np.array([index[n] for n in cfg.actuated_joints])
    held_index = np.array([index[n] for n in cfg.held_joints], dtype=int)
    arm_index = np.array([index[n] for n in ARM_JOINTS])
    held = jnp.asarray(cfg.held_positions, jnp.float32)

    def sample(key):
        k_start, k_target, _ = jax.random.split(key, 3)
        q = targets.sample_start(k_start, cfg)
        qpos = qpos0.at[q_index].set(q).at[held_index].set(held)
        ee = kinematics.task_sites(qpos[arm_index], jnp)[2]
        return q, targets.sample_target(k_target, cfg, ee)

    return jax.jit(sample)


def episode_from_key(cfg: EnvConfig, key) -> tuple[np.ndarray, np.ndarray]:
    """(start angles (n_actuated,), target (3,)) of the MJX env's ``reset(key)``, float32."""
    import jax

    if isinstance(key, (int, np.integer)):
        key = jax.random.PRNGKey(int(key))
    q, target = _episode_sampler(cfg)(key)
    return np.asarray(q), np.asarray(target)


class UR5ReachEnv(gymnasium.Env):
    """Reach a random target with the UR5's suction tip, pointing down, on C MuJoCo.

    ``cfg``: an ``EnvConfig`` (or its dict, as in an export's ``policy.json``);
    ``servo_gain_scale`` multiplies every servo's kp and kv (1: the trained servos);
    ``render_mode='rgb_array'`` draws the ``overview`` camera (needs off-screen OpenGL, e.g.
    ``MUJOCO_GL=egl``). ``info`` holds each reward term, ``distance``, ``orientation_error``,
    ``arrived``, ``pose_success``, ``success``, ``limit_stops`` and ``step``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, cfg: EnvConfig | dict | None = None, render_mode: str | None = None,
                 servo_gain_scale: float = 1.0, width: int = 640, height: int = 480):
        self.cfg = cfg = as_env_config(cfg)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not servo_gain_scale > 0:
            raise ValueError(f"servo_gain_scale must be > 0, got {servo_gain_scale}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / cfg.control_dt)}
        self.model = m = load_model(cfg)
        if scene_has_obstacles(cfg, m):
            raise ValueError(f"scene {cfg.scene!r} has obstacles; the Gymnasium env covers the "
                             "free-space task only (train and evaluate obstacle scenes with "
                             "train.py and eval.py)")
        if cfg.action_mode == "residual":
            raise ValueError("the Gymnasium env takes the 'absolute' and 'delta' action modes, "
                             "not 'residual' (train and evaluate it with train.py and eval.py)")
        self.servo_gain_scale = servo_gain_scale
        if servo_gain_scale != 1.0:
            # Position servo: force = kp * ctrl - kp * q - kv * qdot.
            m.actuator_gainprm[:, 0] *= servo_gain_scale
            m.actuator_biasprm[:, 1:3] *= servo_gain_scale
        self.data = mujoco.MjData(m)

        def joint(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

        def actuator(name):
            return next(i for i in range(m.nu) if m.actuator_trnid[i, 0] == joint(name))

        self._q_index = np.array([m.jnt_qposadr[joint(n)] for n in cfg.actuated_joints])
        self._v_index = np.array([m.jnt_dofadr[joint(n)] for n in cfg.actuated_joints])
        self._held_q_index = np.array([m.jnt_qposadr[joint(n)] for n in cfg.held_joints],
                                      dtype=int)
        self._ctrl_index = np.array([actuator(n) for n in cfg.actuated_joints])
        self._held_ctrl_index = np.array([actuator(n) for n in cfg.held_joints], dtype=int)
        self.arm_qpos_index = np.array([m.jnt_qposadr[joint(n)] for n in ARM_JOINTS])
        site = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
        self._elbow, self._wrist_2, self._ee = site("elbow"), site("wrist_2"), site("end_effector")
        self._low = np.asarray(cfg.allowable_low, np.float64)
        self._high = np.asarray(cfg.allowable_high, np.float64)
        self._held = np.asarray(cfg.held_positions, np.float64)
        self._max_step = cfg.max_joint_speed * cfg.control_dt
        n = len(cfg.actuated_joints)
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (observation_size(cfg, m),),
                                            np.float32)
        self.joint_target = np.zeros(n)
        self._distance = 0.0
        self._step = 0
        self._renderer = None

    # --- Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        if "start_q" in options or "target" in options:
            start = np.asarray(options["start_q"], np.float64)
            target = np.asarray(options["target"], np.float64)
            n = len(self.cfg.actuated_joints)
            if start.shape == (6,):
                start = start[[ARM_JOINTS.index(j) for j in self.cfg.actuated_joints]]
            if start.shape != (n,) or target.shape != (3,):
                raise ValueError(f"options start_q must have shape ({n},) or (6,) and target "
                                 f"(3,), got {start.shape} and {target.shape}")
        else:
            if "key" in options:
                key = options["key"]
            elif "episode" in options:
                from mjx_ur5.env.targets import target_set_keys

                i = int(options["episode"])
                key = target_set_keys(int(options.get("target_set_seed", 0)), i + 1)[i]
            else:
                key = int(self.np_random.integers(0, 2**31 - 1))
            start, target = episode_from_key(self.cfg, key)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._q_index] = start
        d.qpos[self._held_q_index] = self._held
        self.joint_target = np.array(start, np.float64)
        self._set_ctrl()
        d.mocap_pos[0] = target
        mujoco.mj_kinematics(m, d)
        self._step = 0
        self._distance = self.distance()
        info = {name: 0.0 for name in REWARD_TERMS}
        info.update(distance=self._distance, orientation_error=self.orientation_error(),
                    arrived=False, pose_success=False, success=False, limit_stops=0, step=0)
        return self._obs(), info

    def step(self, action):
        cfg, m, d = self.cfg, self.model, self.data
        action = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got "
                             f"{action.shape}")
        target = self.joint_target
        if cfg.action_mode == "absolute":
            goal = cfg.absolute_goal(action)
        else:
            goal = np.clip(target + action * self._max_step, self._low, self._high)
        self.joint_target = target + np.clip(goal - target, -self._max_step, self._max_step)
        self._set_ctrl()
        mujoco.mj_step(m, d, nstep=cfg.physics_substeps)
        stops = self._hard_stop()
        mujoco.mj_kinematics(m, d)
        d_p, d_c = self._distance, self.distance()
        orientation_error = self.orientation_error()
        terms = reward_terms(cfg, d_p, d_c, orientation_error)
        reward = float(sum(terms.values()))
        self._distance = d_c
        self._step += 1
        arrived, pose, success = (bool(x) for x in success_flags(cfg, d_c, orientation_error))
        terminated = success
        truncated = not terminated and self._step >= cfg.episode_length
        info = dict(terms, distance=d_c, orientation_error=orientation_error, arrived=arrived,
                    pose_success=pose, success=success, limit_stops=stops, step=self._step)
        return self._obs(), reward, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=self._size()[1],
                                             width=self._size()[0])
        cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        self._renderer.update_scene(self.data, camera=cam if cam >= 0 else -1)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- state -----------------------------------------------------------------------------
    def joint_angles(self) -> np.ndarray:
        return self.data.qpos[self._q_index].copy()

    def end_effector(self) -> np.ndarray:
        return self.data.site_xpos[self._ee].copy()

    def target(self) -> np.ndarray:
        return self.data.mocap_pos[0].copy()

    def distance(self) -> float:
        return float(np.linalg.norm(self.data.mocap_pos[0] - self.data.site_xpos[self._ee]))

    def orientation_error(self) -> float:
        tool_axis = self.data.site_xmat[self._ee].reshape(3, 3)[:, 2]
        return float(np.linalg.norm(tool_axis - DOWN))

    def _size(self) -> tuple[int, int]:
        vis = self.model.vis.global_
        return min(640, vis.offwidth), min(480, vis.offheight)

    def _set_ctrl(self) -> None:
        self.data.ctrl[self._ctrl_index] = self.joint_target
        self.data.ctrl[self._held_ctrl_index] = self._held

    def _hard_stop(self) -> int:
        d = self.data
        q, v = d.qpos[self._q_index], d.qvel[self._v_index]
        below, above = q < self._low, q > self._high
        d.qvel[self._v_index] = np.where((below & (v < 0)) | (above & (v > 0)), 0.0, v)
        d.qpos[self._q_index] = np.clip(q, self._low, self._high)
        return int((below | above).sum())

    def _obs(self) -> np.ndarray:
        d = self.data
        goal = d.mocap_pos[0]
        elbow, wrist_2 = d.site_xpos[self._elbow], d.site_xpos[self._wrist_2]
        q = d.qpos[self._q_index]
        parts = [q, elbow, wrist_2, goal - elbow, goal - wrist_2, [self.distance()]]
        if self.cfg.observe_servo:  # the MJX env's order: servo targets - q, then velocities
            parts += [self.joint_target - q, d.qvel[self._v_index]]
        return np.concatenate(parts).astype(np.float32)


def reward_terms(cfg: EnvConfig, d_p: float, d_c: float,
                 orientation_error: float) -> dict[str, float]:
    """``UR5Reach.reward_terms`` in numpy: r_d, r_o, r_a, r_k of eqs. (2)-(5)."""
    r_d = d_p - d_c
    success = success_flags(cfg, d_c, orientation_error)[2]
    return {
        "distance_reward": float(r_d),
        "orientation_reward": float(
            (cfg.orientation_reward if orientation_error < cfg.orientation_threshold else 0.0)
            - cfg.orientation_penalty * orientation_error),
        "arrive_reward": float(cfg.arrive_reward * success),
        "smoothness_reward": float(-cfg.smoothness_penalty
                                   if math.fabs(r_d) > cfg.smoothness_threshold else 0.0),
    }
