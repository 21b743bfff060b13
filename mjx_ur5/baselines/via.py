"""A one-via-pose planner in JAX: the direct move, or a detour through one via pose.

The direct move (``baselines.direct``) fails wherever the servos' straight run to the goal
meets an obstacle. This planner keeps the same way of moving and adds one choice: a via pose
to command first. At each episode's start it checks ``num_via`` + 1 candidate paths with the
env's own capsule distances (``UR5Reach.clearance``) against the episode's boxes and the
table, and keeps the quickest that keeps ``margin`` of clearance (or, where the start or
the goal is closer than that to an obstacle, their clearance):

  - the direct move: command the goal (the tool-down IK pose that the env's reset found clear);
  - for each via pose v: command v until the servo targets reach it, then the goal. The via
    poses are the goal offset by a fixed set of ``num_via`` offsets, drawn uniformly within
    +-``reach`` rad on every joint from ``seed``, and clipped to the allowable ranges.

A held command moves every joint towards it at ``max_joint_speed`` until that joint arrives
(the env's rate limit), so a leg from a to b is the "servo path" a + clip(b - a, -s, s) for
s from 0 to max|b - a|: straight while every joint moves, bending as joints arrive. Each leg
is checked at ``samples`` poses along it. A path's time is the sum over its legs of the
largest joint move (each leg runs at top speed). Where no candidate is clear, the direct
move is kept.

In the 'absolute' action mode the planner commands its poses as they are; in the 'residual'
mode, as offsets from the goal (``(pose - goal) / residual_range``, which ``reach`` <=
``residual_range`` keeps within +-1), so that once past the via its command is exactly 0.

``ViaPlanner`` wraps the env: ``reset`` plans and keeps the plan in ``state.info``,
``command(state)`` is the action the plan gives now, and ``step`` advances the plan from via
to goal once the arm's actuated joints are within ``tolerance`` of the via, or once the servo
path from the arm's pose to the goal is clear (checked after every step). With
``drive=True`` its ``step`` ignores the action it is given and applies ``command`` (the
planner as a baseline, through ``evaluate``); with ``drive=False`` the given action moves the
arm and the plan only labels states (the teacher of ``training.imitate``). Its information
about the episode is privileged: the servo targets and the boxes' exact poses.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper

from mjx_ur5.env.obstacles import least

NAME = "via-pose planner (JAX)"
NUM_VIA = 64      # via poses tried per episode, besides the direct move
REACH = 1.0       # rad: largest offset of a via pose from the goal, per joint
SAMPLES = 24      # poses checked along each leg, both ends included
MARGIN = 0.02     # m: clearance every checked pose keeps
TOLERANCE = 0.05  # rad: the arm this close to the via (every joint) counts as there


class ViaPlanner(Wrapper):
    """``env`` (an obstacle-scene ``UR5Reach`` in the 'absolute' or 'residual' action mode)
    with a direct-or-one-via plan made at every reset (module doc)."""

    def __init__(self, env: Env, num_via: int = NUM_VIA, samples: int = SAMPLES,
                 margin: float = MARGIN, tolerance: float = TOLERANCE, reach: float = REACH,
                 seed: int = 0, drive: bool = False):
        super().__init__(env)
        cfg = env.cfg
        if not getattr(env, "has_obstacles", False):
            raise ValueError(f"the via planner avoids obstacles: the env's scene has none "
                             f"({cfg.scene!r})")
        if cfg.action_mode not in ("absolute", "residual"):
            raise ValueError("the via planner commands joint angles: it needs action_mode "
                             f"'absolute' or 'residual', not {cfg.action_mode!r}")
        if num_via < 0 or samples < 2 or not margin > 0 or not tolerance > 0 or not reach > 0:
            raise ValueError(f"need num_via >= 0, samples >= 2 and margin, tolerance, reach "
                             f"> 0, got {num_via}, {samples}, {margin}, {tolerance}, {reach}")
        if cfg.action_mode == "residual" and reach > cfg.residual_range:
            raise ValueError(f"via poses up to {reach} rad from the goal cannot be commanded "
                             f"with residual_range {cfg.residual_range}: lower the reach")
        rng = np.random.default_rng(seed)
        n = len(cfg.actuated_joints)
        self.offsets = jnp.asarray(rng.uniform(-reach, reach, (num_via, n)), jnp.float32)
        self.fractions = jnp.linspace(0.0, 1.0, samples)
        self.margin, self.tolerance, self.drive = margin, tolerance, drive

    def candidates(self, state: State) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(nodes (N, n), clearance (N,), time (N,)) of the N = ``num_via`` + 1 candidate
        paths from the servo targets of ``state`` (the direct move first): the pose each
        commands first (the goal itself for the direct move), the least clearance checked
        along its legs, and its time (rad of the largest joint move, summed over its legs)."""
        env = self.env
        data = state.pipeline_state
        start = state.info["joint_target"]
        goal = state.info["goal_q"]        # the reset's collision-free tool-down IK pose
        vias = jnp.clip(goal + self.offsets, jnp.asarray(env.cfg.allowable_low, goal.dtype),
                        jnp.asarray(env.cfg.allowable_high, goal.dtype))
        nodes = jnp.concatenate([goal[None], vias])                  # (N, n), direct first
        legs = jnp.concatenate([self.servo_path(jnp.broadcast_to(start, nodes.shape), nodes),
                                self.servo_path(nodes, jnp.broadcast_to(goal, nodes.shape))],
                               axis=1)                               # (N, 2 samples, n)
        boxes = state.info["obstacles"]

        def clearance(q):
            return env.clearance(data.qpos.at[env.actuated_qpos_index].set(q), boxes)

        # One candidate at a time: the whole set at once would hold N x 2 samples x capsules
        # x boxes distances per episode of a batch.
        least_clearance = jax.lax.map(lambda poses: least(jax.vmap(clearance)(poses)), legs)
        largest = lambda d: jnp.abs(d).max(axis=-1)  # noqa: E731
        return nodes, least_clearance, largest(nodes - start) + largest(goal - nodes)

    def plan(self, state: State) -> tuple[jax.Array, ...]:
        """(via (n,), goal (n,), index, found, margin) for an episode's first ``state``: the
        via to command first, its index among the candidates (0: the direct move, whose via
        is the goal itself; k: offset k - 1), whether any candidate was clear, and the margin
        the check kept."""
        nodes, clearance, time = self.candidates(state)
        # Every path starts and ends at the same two poses, so the margin is at most their
        # own clearance (the reset checked both to be at least collision_margin clear).
        margin = jnp.minimum(self.margin, jnp.minimum(state.metrics["clearance"],
                                                      state.info["goal_clearance"]))
        clear = clearance >= margin
        time_of = jnp.where(clear, time, jnp.inf)
        best = jnp.where(clear.any(), jnp.argmin(time_of), 0)
        return nodes[best], state.info["goal_q"], best, clear.any(), margin

    def servo_path(self, a: jax.Array, b: jax.Array) -> jax.Array:
        """Poses (..., samples, n) of the servo path from ``a`` to ``b`` (..., n)."""
        move = b - a
        reach = jnp.abs(move).max(axis=-1)[..., None, None] * self.fractions[:, None]
        return a[..., None, :] + jnp.clip(move[..., None, :], -reach, reach)

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        via, goal, index, found, margin = self.plan(state)
        return state.replace(info=dict(state.info, via=via, via_goal=goal, via_index=index,
                                       via_passed=(index == 0).astype(jnp.float32),
                                       via_found=found.astype(jnp.float32), via_margin=margin))

    def command(self, state: State) -> jax.Array:
        """The action of the plan in ``state``: the via, or once passed the goal (module
        doc for the two action modes)."""
        cfg = self.env.cfg
        goal = state.info["via_goal"]
        node = jnp.where(state.info["via_passed"] > 0, goal, state.info["via"])
        if cfg.action_mode == "residual":
            return jnp.clip((node - goal) / cfg.residual_range, -1.0, 1.0)
        return cfg.absolute_action(node)

    def step(self, state: State, action: jax.Array) -> State:
        new = self.env.step(state, self.command(state) if self.drive else action)
        # Passed once the arm itself (not only its servo targets, which it lags: turning them
        # earlier would cut the corner) is at the via, or once the servo path from where the
        # arm is to the goal is clear. The second makes the switch a function of the pose
        # and the boxes, which a network that sees them can learn, and it shortcuts the
        # detour where it can.
        passed = jnp.maximum(state.info["via_passed"], self.passes(new).astype(jnp.float32))
        return new.replace(info=dict(new.info, via_passed=passed))

    def passes(self, state: State) -> jax.Array:
        """Whether the arm in ``state`` is at the via or has a clear servo path to the goal."""
        env = self.env
        data = state.pipeline_state
        q = env.joint_angles(data)
        boxes = state.info["obstacles"]
        poses = self.servo_path(q, state.info["via_goal"])
        clear = least(jax.vmap(lambda p: env.clearance(
            data.qpos.at[env.actuated_qpos_index].set(p), boxes))(poses))
        return (jnp.abs(q - state.info["via"]).max() < self.tolerance) | \
            (clear >= state.info["via_margin"])


def via_actor(planner: ViaPlanner):
    """(act, params) for ``evaluate(planner, act, params, ...)`` with a driving planner: the
    actions are ignored (zeros), the plan moves the arm."""
    if not planner.drive:
        raise ValueError("evaluate the planner with ViaPlanner(env, drive=True)")
    n = planner.action_size
    return (lambda params, obs: jnp.zeros((*obs.shape[:-1], n), obs.dtype)), {}
