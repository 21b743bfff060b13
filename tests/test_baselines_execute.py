"""Time parameterisation, execution on the env's physics and the motion metrics."""

import jax
import numpy as np
import pytest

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
