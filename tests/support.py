"""Helpers shared by the tests: numpy references, a trace-counting jit and batched rollouts.

Everything here computes its reference independently of ``mjx_ur5.env``: kinematics come from
the numpy DH model (``mjx_ur5.kinematics``), joint indices from the C MuJoCo model by name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env

from mjx_ur5 import kinematics
from mjx_ur5.env import AutoResetVmap, EnvConfig

DOWN = np.array([0.0, 0.0, -1.0])
NUM_ENVS = 256  # batch size of every batched test (one compilation per action mode)
ROLLOUT_STEPS = 300  # longer than an episode (200), so every env auto-resets at least once


def bounds32(cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    """The allowable range (low, high) of the actuated joints as the float32 env stores it."""
    return (np.asarray(cfg.allowable_low, np.float32), np.asarray(cfg.allowable_high, np.float32))


def qpos_index(model: mujoco.MjModel, names: tuple[str, ...]) -> np.ndarray:
    """qpos addresses of the named joints, looked up in the C model."""
    return np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]
                     for n in names])


def absolute_action(cfg: EnvConfig, q: np.ndarray) -> np.ndarray:
    """The 'absolute'-mode action whose joint goal is ``q``: the inverse of the affine map of
    [-1, 1] onto [allowable_low, allowable_high]."""
    low, high = np.asarray(cfg.allowable_low), np.asarray(cfg.allowable_high)
    return 2.0 * (np.asarray(q, np.float64) - low) / (high - low) - 1.0


def in_range_ik(cfg: EnvConfig, target: np.ndarray, start: np.ndarray) -> np.ndarray | None:
    """The 4 actuated angles of the in-range reach-down IK solution nearest ``start``
    (max-norm, i.e. the quickest under a per-joint rate limit); None if there is none."""
    low, high = np.asarray(cfg.allowable_low), np.asarray(cfg.allowable_high)
    solutions = [q[:4] for q in kinematics.reach_down_ik(np.asarray(target, np.float64))
                 if np.all(q[:4] >= low) and np.all(q[:4] <= high)]
    if not solutions:
        return None
    return min(solutions, key=lambda q: np.abs(q - start).max())


def dh_reference(q: np.ndarray) -> dict[str, np.ndarray]:
    """Sites of the arm at angles ``q`` (6,) from the numpy DH model, float64."""
    q = np.asarray(q, np.float64)
    tool = kinematics.forward_kinematics(q)
    return {
        "elbow": kinematics.elbow_position(q),
        "wrist_2": kinematics.wrist_2_position(q),
        "end_effector": tool[:3, 3],
        "orientation_error": np.linalg.norm(tool[:3, 2] - DOWN),
    }


class CountingJit:
    """``jax.jit(fn)`` that counts how many times JAX traces ``fn`` (each trace compiles)."""

    def __init__(self, fn: Callable):
        self.traces = 0

        def traced(*args):
            self.traces += 1  # a Python side effect: runs only while tracing
            return fn(*args)

        self.jitted = jax.jit(traced)

    def __call__(self, *args):
        return self.jitted(*args)


@dataclasses.dataclass
class Batch:
    """A batch of environments behind ``AutoResetVmap``, with its jitted reset and step."""

    env: Env
    wrapper: AutoResetVmap
    reset: CountingJit
    step: CountingJit
    arm_index: np.ndarray  # qpos addresses of the six arm joints in UR's order

    @classmethod
    def of(cls, env: Env, num_envs: int) -> Batch:
        wrapper = AutoResetVmap(env, num_envs)
        return cls(env, wrapper, CountingJit(wrapper.reset), CountingJit(wrapper.step),
                   qpos_index(env.mj_model, kinematics.JOINT_NAMES))


@dataclasses.dataclass
class Rollout:
    """What a batch did: ``first`` is the reset state, ``steps[...][t]`` the state after action
    ``actions[t]``. Leaves of ``steps`` have shape (T, num_envs, ...)."""

    key: jax.Array  # the key the batch was reset with
    first: dict
    steps: dict
    actions: np.ndarray  # (T, num_envs, action_size)

    def before(self, name: str, group: str | None = None) -> np.ndarray:
        """Field ``name`` of the state each step started from, shape (T, num_envs, ...)."""
        first = self.first[group][name] if group else self.first[name]
        steps = self.steps[group][name] if group else self.steps[name]
        return np.concatenate([first[None], steps[:-1]])


def record(batch: Batch, state) -> dict:
    """The fields of a batched State the tests look at, as numpy arrays."""
    data = state.pipeline_state
    fields = {
        "qpos": data.qpos[:, batch.arm_index],  # (N, 6) in UR's joint order
        "qvel": data.qvel,
        "target": data.mocap_pos[:, 0],  # (N, 3)
        "obs": state.obs,
        "reward": state.reward,
        "done": state.done,
        "metrics": state.metrics,
        "info": {k: v for k, v in state.info.items() if k != "rng"},
    }
    return jax.device_get(fields)


def rollout(batch: Batch, key: jax.Array, policy: Callable[[int, dict], np.ndarray],
            steps: int) -> Rollout:
    """Run ``policy(t, record_of_current_state) -> actions (N, A)`` for ``steps`` steps."""
    state = batch.reset(key)
    first = current = record(batch, state)
    records, actions = [], []
    for t in range(steps):
        action = np.asarray(policy(t, current), np.float32)
        state = batch.step(state, jnp.asarray(action))
        current = record(batch, state)
        records.append(current)
        actions.append(action)
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *records)
    return Rollout(key, first, stacked, np.stack(actions))


class HeldRandomPolicy:
    """Random actions, uniform in [-scale, scale]^A, each held for a geometric number of steps
    (mean 1 / switch_prob), so that joints travel to their range ends instead of dithering.
    A scale above 1 also exercises the env's clipping of actions to [-1, 1]."""

    def __init__(self, num_envs: int, action_size: int, seed: int, scale: float = 1.5,
                 switch_prob: float = 0.05):
        self.rng = np.random.default_rng(seed)
        self.scale, self.switch_prob = scale, switch_prob
        self.action = self._draw((num_envs, action_size))

    def _draw(self, shape):
        return self.rng.uniform(-self.scale, self.scale, shape)

    def __call__(self, t: int, current: dict) -> np.ndarray:
        switch = self.rng.random(self.action.shape[0]) < self.switch_prob
        self.action[switch] = self._draw((int(switch.sum()), self.action.shape[1]))
        return self.action.copy()


class IKPolicy:
    """'absolute'-mode policy that, at the start of every episode, aims each env at its new
    target's in-range reach-down IK solution and holds that action for the episode."""

    def __init__(self, cfg: EnvConfig, num_envs: int):
        assert cfg.actuated_joints == kinematics.JOINT_NAMES[:4] and cfg.action_mode == "absolute"
        self.cfg = cfg
        self.action = np.zeros((num_envs, len(cfg.actuated_joints)))

    def __call__(self, t: int, current: dict) -> np.ndarray:
        new = np.ones(len(self.action), bool) if t == 0 else current["done"].astype(bool)
        for i in np.flatnonzero(new):
            q = in_range_ik(self.cfg, current["target"][i], current["qpos"][i, :4])
            assert q is not None, f"no in-range IK solution for target {current['target'][i]}"
            self.action[i] = absolute_action(self.cfg, q)
        return self.action.copy()


def servo_reference(cfg: EnvConfig, model: mujoco.MjModel, home: np.ndarray,
                    num_steps: int = 100, seed: int = 1):
    """(start pose, servo targets (num_steps, 6), C MuJoCo's [qpos, qvel] after each control
    step): targets that move like the env's (rate-limited, held directions) with two
    one-step jumps that saturate the actuators, stepped by ``mj_step`` in float64. The
    targets are rounded to float32 so that a float32 simulator sees the same ones."""
    rng = np.random.default_rng(seed)
    q0 = home + rng.uniform(-0.3, 0.3, 6)
    max_step = cfg.max_joint_speed * cfg.control_dt
    directions = np.repeat(rng.choice([-1.0, 0.0, 1.0], (num_steps // 25, 6)), 25, axis=0)
    ctrl = q0 + np.cumsum(directions * max_step, axis=0)
    ctrl[[30, 60]] += rng.uniform(-0.5, 0.5, (2, 6))  # one-step jumps
    ctrl = ctrl.astype(np.float32).astype(np.float64)
    data = mujoco.MjData(model)
    data.qpos[:] = q0
    reference = []
    for c in ctrl:
        data.ctrl[:] = c
        for _ in range(cfg.physics_substeps):
            mujoco.mj_step(model, data)
        reference.append(np.concatenate([data.qpos, data.qvel]))
    return q0, ctrl, np.array(reference)
