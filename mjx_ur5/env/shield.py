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

A policy that keeps pushing into an obstacle gets held again and again: it stalls. With
``slide`` (the default) the shield also offers the step with the part that lowers the
clearance taken out (the clearance's gradient in joint space, at the step's end, from the
env's own capsule distances), and that step moved away from the obstacle by the first-order
move back to twice the margin, each in full and halved: a step along the obstacle instead of
into it. These candidates are checked like the others, and the pick is still the clear
candidate whose step keeps most of the wanted one (its projection on it), so a slide is taken
only where it keeps more than every clear step on fewer joints.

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

Over a batch (``jax.vmap``) the choice does not run every env's fallback: it checks every
env's whole step, then runs the subset search only for the envs whose step is not clear, in
chunks of ``chunk`` envs (a ``custom_vmap`` rule, ``env/batching.py``). Each env gets the
targets it would get alone.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper

from mjx_ur5.env.batching import broadcast_args, default_chunk, masked_rows
from mjx_ur5.env.config import EnvConfig

MARGIN = 0.01  # m: clearance the shield keeps along each step's segment
OVERSHOOT = 0.02  # rad: how far past the target the segment runs (largest joint)
SAMPLES = 8  # poses checked from the present pose to the target, both included


class Shield(Wrapper):
    """``env`` (a ``UR5Reach`` of an obstacle scene, not another wrapper: the shield steps it
    with ``step_to``) with each step's servo targets filtered to ones whose motion stays
    clear."""

    def __init__(self, env: Env, margin: float = MARGIN, overshoot: float = OVERSHOOT,
                 samples: int = SAMPLES, chunk: int | None = None,
                 slide: bool = EnvConfig.shield_slide):  # one default, the config's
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
        if chunk is None:
            chunk = default_chunk()
        if chunk < 1:
            raise ValueError(f"need chunk >= 1, got {chunk}")
        self.margin, self.overshoot, self.samples, self.chunk = margin, overshoot, samples, chunk
        self.slide = slide
        n = env.action_size
        # Joint subsets; the last row (no joint moves) is the hold.
        masks = sorted(itertools.product((1.0, 0.0), repeat=n), key=lambda m: -sum(m))
        self._masks = jnp.asarray(np.array(masks, np.float32))
        self._fractions = jnp.linspace(0.0, 1.0, samples)
        self._choose = jax.custom_batching.custom_vmap(self._choose_one)
        self._choose.def_vmap(self._choose_batch)

    def step(self, state: State, action: jax.Array) -> State:
        return self.env.step_to(state, self.target(state, action))

    def target(self, state: State, action: jax.Array) -> jax.Array:
        """The servo targets (n,) the shield lets through for ``action`` (n,) in ``state``."""
        data = state.pipeline_state
        return self._choose(self.env.joint_angles(data), data.qpos, state.info["joint_target"],
                            self.env.servo_target(state, action), state.info["obstacles"])

    def _least(self, q, qpos, boxes, cands):
        """(C,) the least clearance of each of ``cands`` (C, n): over poses from the present
        angles ``q`` to it, and one past it."""
        ahead = cands - q
        reach = jnp.maximum(jnp.abs(ahead).max(axis=-1, keepdims=True), self.overshoot)
        past = cands + self.overshoot * ahead / reach
        poses = jnp.concatenate([q + self._fractions[:, None] * ahead[:, None],
                                 past[:, None]], axis=1)
        return jax.vmap(lambda path: self.env.path_clearance(qpos, path, boxes))(poses)

    def _clear(self, q, qpos, wanted, boxes):
        """Whether the whole step to ``wanted`` keeps the margin."""
        return self._least(q, qpos, boxes, wanted[None])[0] >= self.margin

    def _fallback(self, q, qpos, last, wanted, boxes):
        """The targets where the whole step is not clear: the clear candidate on fewer
        joints that keeps most of the step. The hold (which keeps none of it) is allowed
        unchecked: the previous step checked its targets."""
        # (M - 1, n) candidates: the wanted targets on a proper subset of the joints, the
        # last ones on the rest, the most joints first and the hold last. All lie in the
        # allowable box within one rate-limited step of the last targets, as step_to needs.
        candidates = self._masks[1:] * wanted + (1.0 - self._masks[1:]) * last
        if self.slide:
            candidates = jnp.concatenate([self._slides(qpos, last, wanted, boxes),
                                          candidates])
        ok = jnp.append(self._least(q, qpos, boxes, candidates[:-1]) >= self.margin, True)
        # How much of the wanted step each candidate keeps: its step's projection on it
        # (for a subset of the joints, the squared length of the step on those joints).
        kept = jnp.where(ok, (candidates - last) @ (wanted - last), -1.0)
        return candidates[jnp.argmax(kept)]

    def _slides(self, qpos, last, wanted, boxes):
        """(4, n) slides of the wanted step (module doc): the step with the part that lowers
        the clearance at its end taken out, then that step moved away from the nearest
        obstacle, each in full and halved. Each is clipped into the allowable box within one
        rate-limited step of ``last``, as ``step_to`` needs."""
        env = self.env
        step = wanted - last
        clear, grad = jax.value_and_grad(
            lambda p: env.path_clearance(qpos, p[None], boxes))(wanted)
        norm = jnp.maximum(grad @ grad, 1e-12)
        along = step - jnp.minimum(step @ grad, 0.0) / norm * grad
        # and away from the obstacle, to first order back to twice the margin at the end
        away = along + jnp.maximum(2.0 * self.margin - clear, 0.0) / norm * grad
        limit = env.max_joint_step
        cands = last + jnp.stack([along, away, 0.5 * along, 0.5 * away])
        return jnp.clip(jnp.clip(cands, last - limit, last + limit), env._low, env._high)

    def _choose_one(self, q, qpos, last, wanted, boxes):
        """The shield's targets for one env (``target``'s arguments, taken apart)."""
        # The whole step, one check, is mostly clear: for one env the branch is real.
        return jax.lax.cond(self._clear(q, qpos, wanted, boxes), lambda: wanted,
                            lambda: self._fallback(q, qpos, last, wanted, boxes))

    def _choose_batch(self, size, batched, *args):
        """``_choose_one`` over a batch of ``size`` envs (module doc): every env's whole
        step is checked, in chunks; the fallback runs, ``chunk`` envs at a time, only on
        those whose step is not clear."""
        args = broadcast_args(size, batched, args)
        q, qpos, last, wanted, boxes = args
        clear = jax.lax.map(lambda a: self._clear(*a), (q, qpos, wanted, boxes),
                            batch_size=min(self.chunk, size))
        return masked_rows(self._fallback, ~clear, args,
                           jnp.where(clear[:, None], wanted, last), self.chunk), True
