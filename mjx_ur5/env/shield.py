"""A safety shield between a policy and the servos of an obstacle scene.

A learned policy in an obstacle scene still collides now and then; a deployed arm has a
collision checker anyway (the planner baseline uses one). ``Shield`` puts that checker in
front of the servos. On every control step it takes the servo targets the policy's action
would set and checks the joint-space segment from the arm's present pose to them, and
``overshoot`` beyond, against the scene's boxes and the table with the env's own capsule
distances (the servos lag their targets by up to a few tenths of a radian at top speed, so
the arm is still on its way along that segment when later targets are set). The targets go
through only if the whole segment keeps ``margin`` of clearance. Otherwise the shield tries
the same step on fewer joints (every subset of the actuated joints, the others keeping their
last targets) and takes the clear subset that keeps most of the step; if none is clear, it
holds the last targets, which the previous step checked.

The shield chooses servo targets, not actions, and the env steps towards the chosen ones
(``UR5Reach.step_to``). So it works in every action mode (the env maps each joint's action to
that joint's target alone, so a step on fewer joints is the action on fewer joints), and its
hold is exact even where no action could express it (a 'residual' action cannot hold a
target farther than ``residual_range`` from the goal).

It changes only the targets; the env, its reward and its collision check stay as they are,
so an episode the shield cannot keep clear still ends as a collision, and ``evaluate`` with
the dense C MuJoCo re-check judges shielded paths exactly as unshielded ones. The shield
reads the env's state (the servo targets and the episode's boxes), so it wraps the env rather
than the policy: ``evaluate(Shield(env), act, params, ...)``.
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


class Shield(Wrapper):
    """``env`` (a ``UR5Reach`` of an obstacle scene, not another wrapper: the shield steps it
    with ``step_to``) with each step's servo targets filtered to ones whose motion stays
    clear."""

    def __init__(self, env: Env, margin: float = MARGIN, overshoot: float = OVERSHOOT,
                 samples: int = SAMPLES):
        super().__init__(env)
        if not getattr(env, "has_obstacles", False):
            raise ValueError("the shield checks obstacles: the env's scene has none "
                             f"({env.cfg.scene!r})")
        if isinstance(env, Wrapper) or not hasattr(env, "step_to"):
            raise ValueError(f"the shield wraps the env itself (a UR5Reach), not "
                             f"{type(env).__name__}")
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
        return self.env.step_to(state, self.target(state, action))

    def target(self, state: State, action: jax.Array) -> jax.Array:
        """The servo targets (n,) the shield lets through for ``action`` (n,) in ``state``."""
        env = self.env
        data = state.pipeline_state
        q = env.joint_angles(data)
        last = state.info["joint_target"]
        wanted = env.servo_target(state, action)
        # (M, n) candidates: the wanted targets on a subset of the joints, the last ones on
        # the rest, the whole step first and the hold last. All lie in the allowable box
        # within one rate-limited step of the last targets, as step_to needs.
        candidates = self._masks * wanted + (1.0 - self._masks) * last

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

        def fallback():
            # The clear candidate that keeps most of the step; the hold (which keeps none of
            # it) is allowed unchecked: the previous step checked its targets. The whole
            # step, checked already, is not clear.
            ok = jnp.append(least(candidates[1:-1]) >= self.margin, True)
            kept = jnp.where(ok, self._masks[1:] @ jnp.square(wanted - last), -1.0)
            return candidates[1:][jnp.argmax(kept)]

        # One check when the whole step is clear, as it mostly is (a policy on one arm calls
        # this with no batch, where the branch is real); batched, both sides run.
        return jax.lax.cond(least(candidates[:1])[0] >= self.margin, lambda: candidates[0],
                            fallback)
