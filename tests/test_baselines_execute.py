"""Time parameterisation, execution on the env's physics and the motion metrics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_ur5 import kinematics
from mjx_ur5.baselines.execute import ExecutionConfig, Executor, time_parameterise
from mjx_ur5.env import EnvConfig, UR5Reach, load_model
from mjx_ur5.evaluation import metrics

HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])


def _sample(trajectory, dt=1e-3):
    t = np.arange(0.0, trajectory.duration + 5 * dt, dt)
    return t, np.array([trajectory.position(x) for x in t])


@pytest.mark.parametrize("move", [0.05, 3.0])   # triangular and trapezoidal profiles
def test_single_segment_timing(move):
    cfg = ExecutionConfig()
    v, a = cfg.max_velocity, cfg.max_acceleration
    path = np.array([HOME, HOME + np.array([move, -0.5 * move, 0.0, 0.2 * move, 0.0, 0.0])])
    trajectory = time_parameterise(path, cfg)
    expected = 2 * np.sqrt(move / a) if move < v * v / a else move / v + v / a
    assert trajectory.duration == pytest.approx(expected)
    np.testing.assert_allclose(trajectory.position(0.0), path[0])
    np.testing.assert_allclose(trajectory.position(trajectory.duration), path[1])
    # The segment stays straight: every joint covers the same fraction.
    q = trajectory.position(0.37 * trajectory.duration)
    fraction = (q - path[0])[0] / move
    np.testing.assert_allclose(q, path[0] + fraction * (path[1] - path[0]), atol=1e-12)


def test_limits_hold_and_waypoints_are_reached_at_rest():
    cfg = ExecutionConfig()
    rng = np.random.default_rng(0)
    path = HOME + np.cumsum(rng.uniform(-1.5, 1.5, (4, 6)), axis=0)
    trajectory = time_parameterise(path, cfg)
    dt = 1e-3
    t, q = _sample(trajectory, dt)
    velocity = np.diff(q, axis=0) / dt
    acceleration = np.diff(velocity, axis=0) / dt
    assert np.abs(velocity).max() <= cfg.max_velocity * (1 + 1e-6)
    assert np.abs(acceleration).max() <= cfg.max_acceleration * (1 + 1e-3)
    for time_at, waypoint in zip(trajectory.times, path, strict=True):
        np.testing.assert_allclose(trajectory.position(time_at), waypoint, atol=1e-9)
        # At rest there: a millisecond later it has moved by at most a dt^2 / 2.
        moved = np.abs(trajectory.position(time_at + dt) - waypoint).max()
        assert moved <= 0.5 * cfg.max_acceleration * dt**2 + 1e-12


def test_metrics_by_hand():
    dt = 0.01
    t = np.arange(10) * dt
    q = np.stack([t**3, np.zeros_like(t)], axis=1)   # jerk 6 on joint 0
    rms, peak = metrics.jerk_stats(q, dt)
    assert rms == pytest.approx(6.0) and peak == pytest.approx(6.0)
    assert metrics.jerk_stats(q[:3], dt) == (0.0, 0.0)
    excess, steps = metrics.limit_excess(np.array([[0.0, 0.0], [1.5, 0.0], [0.0, -2.5]]),
                                         np.array([-1.0, -2.0]), np.array([1.0, 2.0]))
    assert excess == pytest.approx(0.5) and steps == 2
    assert metrics.path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 1.0]])) == pytest.approx(6)


@pytest.fixture(scope="module")
def executor():
    cfg = EnvConfig()
    return Executor(cfg, load_model(cfg))


def test_executed_motion_arrives_and_settles(executor):
    from mjx_ur5.kinematics import forward_kinematics

    goal = HOME + np.array([0.8, 0.3, -0.4, 0.1, 0.0, 0.0])
    target = forward_kinematics(goal)[:3, 3]
    trajectory = time_parameterise(np.array([HOME, goal]), ExecutionConfig())
    rollout = executor.run(trajectory, HOME, target, max_steps=300)
    np.testing.assert_allclose(rollout.q[0], HOME)
    assert rollout.arrival_step is not None
    assert rollout.arrival_step * 0.01 > trajectory.duration * 0.5
    assert rollout.distance[-1] < EnvConfig().arrive_threshold
    assert len(rollout.q) == rollout.arrival_step + 1   # the episode ends at arrival
    # Held still, the servos keep the arm at the start.
    still = time_parameterise(HOME[None], ExecutionConfig())
    rollout = executor.run(still, HOME, target + 1.0, max_steps=50)
    assert rollout.arrival_step is None and np.abs(rollout.q - HOME).max() < 1e-3


def test_execution_matches_the_mjx_env_step():
    """Same servo targets into the RL env (MJX, 4 actuated joints + held wrists) and into the
    executor (C MuJoCo, load_model): same joint trajectory, i.e. same actuators, gains,
    timestep, substeps and control rate."""
    env = UR5Reach()
    cfg = env.cfg
    low, high = np.array(cfg.allowable_low), np.array(cfg.allowable_high)
    state = jax.jit(env.reset)(jax.random.PRNGKey(4))
    start = np.asarray(state.pipeline_state.qpos)[env.arm_qpos_index].astype(np.float64)
    goal = start.copy()
    goal[:4] = np.clip(start[:4] + np.array([0.9, 0.35, -0.4, 0.3]), low + 0.05, high - 0.05)
    trajectory = time_parameterise(np.array([start, goal]), ExecutionConfig())
    executor = Executor(cfg, load_model(cfg))
    steps = 80
    target = np.asarray(state.pipeline_state.mocap_pos[0], np.float64) + 5.0   # never arrive
    rollout = executor.run(trajectory, start, target, max_steps=steps)
    step = jax.jit(env.step)
    env_q = [start]
    for k in range(1, steps + 1):
        servo = trajectory.position(k * cfg.control_dt)[:4]
        action = 2.0 * (servo - low) / (high - low) - 1.0
        state = step(state, np.asarray(action, np.float32))
        env_q.append(np.asarray(state.pipeline_state.qpos)[env.arm_qpos_index])
    env_q = np.array(env_q)
    assert np.abs(rollout.q[:, :4] - env_q[:, :4]).max() < 1e-4   # float32 MJX vs float64: ~5e-7
    assert np.abs(rollout.q - rollout.q[0]).max() > 0.5             # and the arm did move


class _ServoTargets:
    """The env's rate-limited servo targets for a constant absolute action, as the executor's
    trajectory (``position(t)`` of the six arm joints, the wrists held)."""

    def __init__(self, cfg: EnvConfig, start: np.ndarray, goal: np.ndarray, steps: int):
        step = cfg.max_joint_speed * cfg.control_dt
        target, self.targets = np.array(start[:4], np.float64), [start.copy()]
        for _ in range(steps):
            target = target + np.clip(goal - target, -step, step)
            self.targets.append(np.concatenate([target, start[4:]]))
        self.dt = cfg.control_dt

    def position(self, t: float) -> np.ndarray:
        return self.targets[min(int(round(t / self.dt)), len(self.targets) - 1)]


class _TargetAt(UR5Reach):
    """The reach env with every episode's target put at ``target`` (3,)."""

    def __init__(self, target: np.ndarray):
        super().__init__()
        self._fixed_target = jnp.asarray(target, jnp.float32)

    def reset(self, rng):
        state = super().reset(rng)
        data = state.pipeline_state.replace(
            mocap_pos=state.pipeline_state.mocap_pos.at[0].set(self._fixed_target))
        distance = self._distance(data)
        return state.replace(pipeline_state=data, obs=self._obs(data),
                             info={**state.info, "distance": distance},
                             metrics={**state.metrics, "distance": distance})


@pytest.mark.parametrize("wrist_offset", [0.0, 0.3])   # tool down, tool tilted ~17 deg
def test_pose_success_agrees_between_env_eval_and_executor(wrist_offset):
    """One trajectory, three judges: the MJX env's step metrics, eval.py's episode metrics of
    the recorded rollout, and the OMPL baseline's C MuJoCo executor give the same first
    arrival and first pose-success steps."""
    from support import absolute_action, in_range_ik

    from mjx_ur5.env import target_set_keys
    from mjx_ur5.evaluation.rollout import rollout

    key = target_set_keys(0, 1)
    probe = UR5Reach()
    state = probe.reset(key[0])
    start = np.asarray(state.pipeline_state.qpos)[probe.arm_qpos_index].astype(np.float64)
    target = np.asarray(state.pipeline_state.mocap_pos[0], np.float64)
    goal = in_range_ik(probe.cfg, target, start[:4]) + np.array([0.0, 0.0, 0.0, wrist_offset])
    # The target moves to where the (possibly tilted) goal puts the tip, so both arrive.
    target = kinematics.forward_kinematics(np.concatenate([goal, start[4:]]))[:3, 3]
    env = _TargetAt(target)
    cfg = env.cfg
    action = np.asarray(absolute_action(cfg, goal), np.float32)
    # The env reaches exactly the goal's float32 value; the executor gets the same targets.
    goal32 = np.asarray(cfg.allowable_low, np.float32) + (action + 1) * 0.5 * (
        np.asarray(cfg.allowable_high, np.float32) - np.asarray(cfg.allowable_low, np.float32))
    traj = jax.jit(lambda k: rollout(env, lambda obs: jnp.broadcast_to(action, (1, 4)), k))(key)
    per_episode = metrics.episode_metrics(jax.device_get(traj), cfg)
    executed = Executor(cfg, load_model(cfg)).run(
        _ServoTargets(cfg, start, goal32.astype(np.float64), cfg.episode_length), start, target,
        cfg.episode_length)
    env_arrival = per_episode["steps_to_arrival"][0]
    env_pose = per_episode["steps_to_pose"][0]
    assert np.isfinite(env_arrival)   # both trajectories arrive
    assert executed.arrival_step == int(env_arrival)
    if wrist_offset == 0.0:
        assert per_episode["pose_success"][0] and executed.pose_step == int(env_pose)
        assert int(traj.steps[0]) == int(env_pose)   # the env's episode ends there
    else:
        assert not per_episode["pose_success"][0] and executed.pose_step is None
        assert per_episode["arrival_orientation_angle_deg"][0] > 5.7
