"""A safety shield between a policy and the servos of an obstacle scene.

A learned policy in an obstacle scene still collides now and then; a deployed arm has a
collision checker anyway (the planner baseline uses one). ``Shield`` puts that checker in
front of the servos. On every control step it takes the servo target the policy's action
would set and checks the joint-space segment from the arm's present pose to that target, and
``overshoot`` beyond it, against the scene's boxes and the table with the env's own capsule
distances (the servos lag their targets by up to a few tenths of a radian at top speed, so
the arm is still on its way along that segment when later targets are set). The target goes
through only if the whole segment keeps ``margin`` of clearance. Otherwise the shield tries
the same step on fewer joints (every subset of the actuated joints) and takes the clear
subset that keeps most of the step; if none is clear, it holds the last target, which the
previous step checked.

The candidates are actions: the given action on a subset of the joints and, on the others,
the action that holds the joint's servo target. The shield checks the target the env will
set for each. In the 'absolute' action mode that is exactly the step on fewer joints. In the
'residual' mode (actions offset the goal's IK pose by up to ``residual_range``) a joint whose
target lies farther than ``residual_range`` from the goal cannot be held: its hold action
moves it towards the goal. Where no candidate is clear and the hold is not exact, the shield
takes the candidate with the most clearance. That happens only early in a long move.

It changes only the action; the env, its reward and its collision check stay as they are, so
an episode the shield cannot keep clear still ends as a collision, and ``evaluate`` with the
dense C MuJoCo re-check judges shielded paths exactly as unshielded ones. The shield reads
the env's state (the servo targets and the episode's boxes), so it wraps the env rather than
the policy: ``evaluate(Shield(env), act, params, ...)``.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper

MARGIN = 0.01  # m: clearance the shield keeps along each step's segment
OVERSHOOT = 0.02  # rad: how far past the target the segment runs (largest joint)
SAMPLES = 8  # poses checked from the present pose to the target, both included
ACTION_MODES = ("absolute", "residual")  # the modes whose actions set servo targets directly


class Shield(Wrapper):
    """``env`` (a ``UR5Reach``) with each step's action filtered to one whose servo motion
    stays clear."""

    def __init__(self, env: Env, margin: float = MARGIN, overshoot: float = OVERSHOOT,
                 samples: int = SAMPLES):
        super().__init__(env)
        if not getattr(env, "has_obstacles", False):
            raise ValueError("the shield checks obstacles: the env's scene has none "
                             f"({env.cfg.scene!r})")
        if env.cfg.action_mode not in ACTION_MODES:
            raise ValueError("the shield filters servo targets in the 'absolute' or 'residual' "
                             f"action mode, not {env.cfg.action_mode!r}")
        if not margin > 0 or not overshoot >= 0 or samples < 2:
            raise ValueError(f"need margin > 0, overshoot >= 0 and samples >= 2, got "
                             f"{margin}, {overshoot}, {samples}")
        self.margin, self.overshoot, self.samples = margin, overshoot, samples
        n = env.action_size
        # Joint subsets; the last row (no joint moves) is the hold.
        masks = sorted(itertools.product((1.0, 0.0), repeat=n), key=lambda m: -sum(m))
        self._masks = jnp.asarray(np.array(masks, np.float32))
        self._fractions = jnp.linspace(0.0, 1.0, samples)

    def step(self, state: State, action: jax.Array) -> State:
        return self.env.step(state, self.filter(state, action))

    def filter(self, state: State, action: jax.Array) -> jax.Array:
        """The action the shield lets through for ``action`` (n,) in ``state``."""
        env = self.env
        cfg = env.cfg
        data = state.pipeline_state
        q = env.joint_angles(data)
        target = state.info["joint_target"]
        low = jnp.asarray(cfg.allowable_low, target.dtype)
        high = jnp.asarray(cfg.allowable_high, target.dtype)

        def goal_of(a):
            """The joint angles the env aims its servos at for actions ``a`` (..., n)."""
            a = jnp.clip(a, -1.0, 1.0)
            if cfg.action_mode == "residual":
                return jnp.clip(state.info["goal_q"] + a * cfg.residual_range, low, high)
            return cfg.absolute_goal(a)

        if cfg.action_mode == "residual":   # the action that holds each joint, or nearest
            hold = jnp.clip((target - state.info["goal_q"]) / cfg.residual_range, -1.0, 1.0)
        else:
            hold = cfg.absolute_action(target)
        action = jnp.clip(action, -1.0, 1.0)
        step = jnp.clip(goal_of(action) - target, -env.max_joint_step, env.max_joint_step)
        # (M, n) candidate actions: the given one on a subset of the joints, the hold on the
        # rest, the whole action first; and the targets the env sets for them, which lie in
        # the allowable box, as the last target and every goal do. The env maps each joint's
        # action to its goal alone, so a moving joint's target is the given action's.
        actions = self._masks * action + (1.0 - self._masks) * hold
        candidates = target + jnp.clip(goal_of(actions) - target, -env.max_joint_step,
                                       env.max_joint_step)

        def least(cands):
            """(C,) the least clearance of each of ``cands`` (C, n): over poses from the
            present angles to it, and one past it."""
            ahead = cands - q
            reach = jnp.maximum(jnp.abs(ahead).max(axis=-1, keepdims=True), self.overshoot)
            past = cands + self.overshoot * ahead / reach
            poses = jnp.concatenate([q + self._fractions[:, None] * ahead[:, None],
                                     past[:, None]], axis=1)
            full = jnp.broadcast_to(data.qpos, (*poses.shape[:2], data.qpos.shape[0]))
            full = full.at[..., env.actuated_qpos_index].set(poses)
            boxes = state.info["obstacles"]
            return jax.vmap(jax.vmap(lambda p: env.clearance(p, boxes)))(full).min(axis=1)

        # Whether the hold sets the last target (always, in the absolute mode, up to the
        # float32 rounding of the action's round trip, far below 1e-4 rad).
        exact_hold = jnp.all(jnp.abs(candidates[-1] - target) <= 1e-4)

        def fallback():
            dist = least(candidates)
            # An exact hold is safe: the previous step checked its target.
            ok = (dist >= self.margin).at[-1].set((dist[-1] >= self.margin) | exact_hold)
            # The clear candidate that keeps most of the step (the hold keeps none of it);
            # where none is clear, the one with the most clearance.
            kept = jnp.where(ok, self._masks @ jnp.square(step), -1.0)
            return actions[jnp.where(ok.any(), jnp.argmax(kept), jnp.argmax(dist))]

        # One check when the whole step is clear, as it mostly is (a policy on one arm calls
        # this with no batch, where the branch is real); batched, both sides run. The
        # action returned sets the chosen target: within one rate-limited step of the last
        # target, the env sets exactly its goal.
        return jax.lax.cond(least(candidates[:1])[0] >= self.margin, lambda: actions[0],
                            fallback)
