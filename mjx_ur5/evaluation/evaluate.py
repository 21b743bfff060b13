"""One batched, deterministic rollout of a policy on a held-out target set, and its metrics."""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from mjx_ur5.env import targets
from mjx_ur5.env.reach import UR5Reach
from mjx_ur5.evaluation.metrics import episode_metrics
from mjx_ur5.evaluation.policy import CheckpointPolicy
from mjx_ur5.evaluation.recheck import recheck_trajectory
from mjx_ur5.evaluation.rollout import Trajectory, rollout
from mjx_ur5.learner.agent import policy_fn

# act(params, obs (B, 17)) -> actions (B, n_actuated) in [-1, 1]
Actor = Callable[[Any, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """The episodes of one held-out set under one policy."""

    seed: int
    trajectory: Trajectory                # numpy leaves, see ``Trajectory``
    per_episode: dict[str, np.ndarray]    # ``episode_metrics``, each (num_targets,)
    compile_seconds: float
    rollout_seconds: float
    recheck_seconds: float = 0.0          # the dense C MuJoCo re-check (obstacle scenes)

    @property
    def num_targets(self) -> int:
        return int(self.trajectory.steps.shape[0])


def checkpoint_actor(policy: CheckpointPolicy) -> tuple[Actor, dict]:
    """The deterministic actor of a restored checkpoint and its parameters."""
    cfg = policy.config
    action_size = len(cfg.env.actuated_joints)

    def act(params, obs):
        return policy_fn(cfg.learner, params["actor_params"], params["normalizer"],
                         action_size)(obs)

    return act, {"actor_params": policy.actor_params, "normalizer": policy.normalizer}


@functools.partial(jax.jit, static_argnums=(0, 1))
def _rollout(env: UR5Reach, act: Actor, params: Any, keys: jax.Array) -> Trajectory:
    # env and act are static (hashed by identity): calls with the same ones and the same
    # shapes reuse one compilation.
    return rollout(env, lambda obs: act(params, obs), keys)


def evaluate(env: UR5Reach, act: Actor, params: Any, seed: int, num_targets: int,
             log: Callable[[str], None] | None = None) -> Evaluation:
    """Run ``act`` on episodes ``env.reset(valid_target_set_keys(env, seed, num_targets)[i])``
    (``target_set_keys`` in free space), all at once.

    Compilation is timed apart from the rollout (``lower(...).compile()``).
    """
    keys = targets.valid_target_set_keys(env, seed, num_targets)
    if log:
        log(f"compiling the rollout of {num_targets} episodes on {jax.default_backend()}...")
    t0 = time.perf_counter()
    compiled = _rollout.lower(env, act, params, keys).compile()
    t1 = time.perf_counter()
    traj = jax.device_get(jax.block_until_ready(compiled(params, keys)))
    t2 = time.perf_counter()
    per_episode = episode_metrics(traj, env.cfg)
    if env.has_obstacles:
        if log:
            log(f"re-checking the {num_targets} executed paths in C MuJoCo...")
        per_episode.update(recheck_trajectory(traj, env.cfg))
    t3 = time.perf_counter()
    return Evaluation(seed=seed, trajectory=traj, per_episode=per_episode,
                      compile_seconds=t1 - t0, rollout_seconds=t2 - t1,
                      recheck_seconds=t3 - t2)
