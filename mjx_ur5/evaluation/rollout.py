"""Batched deterministic rollouts of a policy on fixed episodes (held-out target sets).

Each episode runs until it terminates (success under the env's ``success_rule``, or in an
obstacle scene a collision) or truncates
(time limit); after that its state is frozen, so per-step records past the end repeat the last
state and ``alive`` is 0 there. Arrival and pose success are both recorded, whatever the rule.
"""

from __future__ import annotations

from collections.abc import Callable

import flax.struct
import jax
import jax.numpy as jnp

from mjx_ur5.env.reach import UR5Reach
from mjx_ur5.env.targets import valid_target_set_keys


@flax.struct.dataclass
class Trajectory:
    """Per-step records of a batch of episodes; T = episode_length, B = episodes."""

    joint_angles: jnp.ndarray       # (T + 1, B, n_actuated) executed angles, start included
    end_effector: jnp.ndarray       # (T + 1, B, 3) end-effector positions, start included
    distance: jnp.ndarray           # (T + 1, B) end-effector-to-target distance
    orientation_error: jnp.ndarray  # (T + 1, B) |o_e - o_d|
    reward: jnp.ndarray             # (T, B) reward of each step (0 once ended)
    alive: jnp.ndarray              # (T, B) 1 while the episode was still running at step t
    success: jnp.ndarray            # (B,) 1 if the end effector arrived (d_c < r_ah) at a step
    pose_success: jnp.ndarray       # (B,) 1 if it arrived with the tool down (within o_th)
    arrival_steps: jnp.ndarray      # (B,) first step of arrival (T + 1 if none)
    pose_steps: jnp.ndarray         # (B,) first step of pose success (T + 1 if none)
    steps: jnp.ndarray              # (B,) control steps taken (the success step, or T)
    limit_stops: jnp.ndarray        # (B,) hard-stop activations over the episode
    target: jnp.ndarray             # (B, 3)
    # Obstacle scenes only (None in free space):
    collision: jnp.ndarray | None = None      # (B,) 1 if the episode ended in a collision
    min_clearance: jnp.ndarray | None = None  # (B,) least clearance over the episode, m
    obstacles: jnp.ndarray | None = None      # (B, K, 7) the episode's boxes


def rollout(env: UR5Reach, policy: Callable[[jnp.ndarray], jnp.ndarray],
            keys: jax.Array) -> Trajectory:
    """Run ``policy`` (obs (B, obs_size) -> actions (B, n)) from ``env.reset(keys[i])`` for
    each i."""
    state0 = jax.vmap(env.reset)(keys)
    batch = keys.shape[0]

    def record(state):
        data = state.pipeline_state
        return (jax.vmap(env.joint_angles)(data), jax.vmap(env.end_effector)(data),
                state.metrics["distance"], state.metrics["orientation_error"])

    def body(carry, _):
        state, alive = carry
        new = jax.vmap(env.step)(state, policy(state.obs))
        keep = alive.astype(bool)
        state = jax.tree.map(
            lambda n, o: jnp.where(keep.reshape(keep.shape + (1,) * (o.ndim - 1)), n, o),
            new, state)
        reward = jnp.where(keep, new.reward, 0.0)
        stops = jnp.where(keep, new.metrics["limit_stops"], 0.0)
        if env.has_obstacles:
            collided = new.metrics["collision"] * alive
            clear = jnp.where(keep, new.metrics["clearance"], jnp.inf)
        else:
            collided = clear = jnp.zeros(batch)
        out = (*record(state), reward, alive, stops, new.metrics["arrived"] * alive,
               new.metrics["pose_success"] * alive, collided, clear)
        alive = alive * (1.0 - new.done)
        return (state, alive), out

    length = env.cfg.episode_length
    (_, _), (q, ee, dist, orient, reward, alive, stops, arrived, pose, collided, clear) = \
        jax.lax.scan(body, (state0, jnp.ones(batch)), None, length=length)
    extra = {}
    if env.has_obstacles:
        extra = {"collision": collided.max(0),
                 "min_clearance": jnp.minimum(clear.min(0), state0.metrics["clearance"]),
                 "obstacles": state0.info["obstacles"]}
    q0, ee0, d0, o0 = record(state0)
    cat = lambda first, rest: jnp.concatenate([first[None], rest], axis=0)  # noqa: E731
    return Trajectory(
        joint_angles=cat(q0, q), end_effector=cat(ee0, ee), distance=cat(d0, dist),
        orientation_error=cat(o0, orient), reward=reward, alive=alive,
        success=arrived.max(0), pose_success=pose.max(0),
        arrival_steps=_first_step(arrived, length), pose_steps=_first_step(pose, length),
        steps=alive.sum(0), limit_stops=stops.sum(0),
        target=state0.pipeline_state.mocap_pos[:, 0], **extra)


def _first_step(flags: jnp.ndarray, length: int) -> jnp.ndarray:
    """Step (1-based) of the first 1 in each column of ``flags`` (T, B); T + 1 where none."""
    hit = flags > 0.5
    return jnp.where(hit.any(0), jnp.argmax(hit, axis=0) + 1, length + 1).astype(jnp.int32)


def summarize(traj: Trajectory) -> dict[str, jnp.ndarray]:
    """Scalar summary used during training: arrival and pose success rates, final distance,
    episode return."""
    final = jnp.take_along_axis(traj.distance, traj.steps[None].astype(jnp.int32), axis=0)[0]
    out = {"success_rate": traj.success.mean(), "pose_success_rate": traj.pose_success.mean(),
           "final_distance": final.mean(), "return": traj.reward.sum(0).mean(),
           "steps": traj.steps.mean(), "limit_stops": traj.limit_stops.sum()}
    if traj.collision is not None:
        out["collision_rate"] = traj.collision.mean()
    return out


def held_out_evaluator(env: UR5Reach, act: Callable, seed: int, num_targets: int):
    """Jit'd ``(params, normalizer) -> summarize(...)`` of the deterministic policy
    ``act(params, normalizer, obs (B, obs)) -> actions (B, n)`` on the held-out set
    ``(seed, num_targets)``: the evaluation every training run logs."""
    keys = valid_target_set_keys(env, seed, num_targets)

    def evaluate(params, normalizer):
        return summarize(rollout(env, lambda obs: act(params, normalizer, obs), keys))

    return jax.jit(evaluate)
