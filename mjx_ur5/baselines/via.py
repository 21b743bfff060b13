"""A one-via-pose planner in JAX: the direct move, or a detour through one via pose.

The direct move (``baselines.direct``) fails wherever the servos' straight run to the goal
meets an obstacle. This planner keeps the same way of moving and adds one choice: a via pose
to command first. At each episode's start it checks ``num_via`` + 1 candidate paths with the
env's own capsule distances (``UR5Reach.clearance``) against the episode's boxes and the
table, and keeps the quickest that keeps ``margin`` of clearance (or, where the start or
the goal is closer than that to an obstacle, their clearance). With a ``clearance_weight``
w > 0 it keeps the clear path of least time - w * min(clearance, ``CLEARANCE_CAP``)
instead: a path with more room costs a little more time, which leaves a driver that follows
the path only roughly (the network being taught) more room for its errors. The candidates:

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

A plan made at the start holds only along its own path. Where another driver (the network
being taught, or a safety shield that held its steps) has taken the arm off that path, the
rest of the plan may run through a box: ``blocked`` tells so (the servo path from the present
servo targets to the node commanded now, checked at ``BLOCK_SAMPLES`` poses, comes within
half the plan's margin: a path the plan checked keeps the whole margin at its own samples
and cannot lose half of it between them), and ``replan`` plans again
from the present state as ``reset`` does from the first, with the margin again at most the
present pose's own clearance. ``replan_blocked`` does that for a batch of episodes, at most
``k`` of them per call and each at most once every ``REPLAN_COOLDOWN`` steps, since a plan
costs ``num_via`` + 1 path checks where the step's own checks cost one or two.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper

from mjx_ur5.env.batching import broadcast_args, default_chunk, masked_rows, update_rows

NAME = "via-pose planner (JAX)"
NUM_VIA = 64      # via poses tried per episode, besides the direct move
REACH = 1.0       # rad: largest offset of a via pose from the goal, per joint
SAMPLES = 24      # poses checked along each leg, both ends included
MARGIN = 0.02     # m: clearance every checked pose keeps
TOLERANCE = 0.05  # rad: the arm this close to the via (every joint) counts as there
CLEARANCE_CAP = 0.05  # m: clearance past this earns a path nothing more (clearance_weight)
REPLAN_COOLDOWN = 10  # steps: an episode re-planned is not re-planned again sooner
BLOCK_SAMPLES = 8     # poses checked along the rest of a plan's path, both ends included


class ViaPlanner(Wrapper):
    """``env`` (an obstacle-scene ``UR5Reach`` in the 'absolute' or 'residual' action mode)
    with a direct-or-one-via plan made at every reset (module doc)."""

    def __init__(self, env: Env, num_via: int = NUM_VIA, samples: int = SAMPLES,
                 margin: float = MARGIN, tolerance: float = TOLERANCE, reach: float = REACH,
                 seed: int = 0, drive: bool = False, chunk: int | None = None,
                 clearance_weight: float = 0.0):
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
        if not clearance_weight >= 0:
            raise ValueError(f"need clearance_weight >= 0 (rad of path time per m of "
                             f"clearance), got {clearance_weight}")
        if cfg.action_mode == "residual" and reach > cfg.residual_range:
            raise ValueError(f"via poses up to {reach} rad from the goal cannot be commanded "
                             f"with residual_range {cfg.residual_range}: lower the reach")
        rng = np.random.default_rng(seed)
        n = len(cfg.actuated_joints)
        self.offsets = jnp.asarray(rng.uniform(-reach, reach, (num_via, n)), jnp.float32)
        self.fractions = jnp.linspace(0.0, 1.0, samples)
        self._block_fractions = jnp.linspace(0.0, 1.0, BLOCK_SAMPLES)
        self.margin, self.tolerance, self.drive = margin, tolerance, drive
        self.clearance_weight = float(clearance_weight)
        self.chunk = default_chunk() if chunk is None else chunk
        if self.chunk < 1:
            raise ValueError(f"need chunk >= 1, got {chunk}")
        self._plan = jax.custom_batching.custom_vmap(self._plan_one)
        self._plan.def_vmap(self._plan_batch)

    def candidates(self, state: State) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(nodes (N, n), clearance (N,), time (N,)) of the N = ``num_via`` + 1 candidate
        paths from the servo targets of ``state`` (the direct move first): the pose each
        commands first (the goal itself for the direct move), the least clearance checked
        along its legs, and its time (rad of the largest joint move, summed over its legs)."""
        return self._candidates(state.pipeline_state.qpos, state.info["joint_target"],
                                state.info["goal_q"], state.info["obstacles"])

    def _candidates(self, qpos, start, goal, boxes):
        """``candidates`` from the arrays of one episode it reads: its qpos (the joints not
        actuated), the servo targets, the goal (the reset's collision-free tool-down IK
        pose) and the boxes."""
        nodes, time = self._nodes(start, goal)
        legs = jnp.concatenate([self.servo_path(jnp.broadcast_to(start, nodes.shape), nodes),
                                self.servo_path(nodes, jnp.broadcast_to(goal, nodes.shape))],
                               axis=1)                               # (N, 2 samples, n)

        # One candidate at a time: the whole set at once would hold N x 2 samples x capsules
        # x boxes distances per episode of a batch.
        least_clearance = jax.lax.map(lambda poses: self.env.path_clearance(qpos, poses, boxes),
                                      legs)
        return nodes, least_clearance, time

    def _nodes(self, start, goal):
        """(nodes (N, n), time (N,)) of the candidate paths from ``start`` to ``goal``: the
        pose each commands first (the direct move first) and its time."""
        env = self.env
        vias = jnp.clip(goal + self.offsets, jnp.asarray(env.cfg.allowable_low, goal.dtype),
                        jnp.asarray(env.cfg.allowable_high, goal.dtype))
        nodes = jnp.concatenate([goal[None], vias])                  # (N, n), direct first
        largest = lambda d: jnp.abs(d).max(axis=-1)  # noqa: E731
        return nodes, largest(nodes - start) + largest(goal - nodes)

    def plan(self, state: State) -> tuple[jax.Array, ...]:
        """(via (n,), goal (n,), index, found, margin) for an episode's first ``state``: the
        via to command first, its index among the candidates (0: the direct move, whose via
        is the goal itself; k: offset k - 1), whether any candidate was clear, and the margin
        the check kept."""
        return self._plan(*self._plan_inputs(state.pipeline_state.qpos, state.info,
                                             state.metrics["clearance"]))

    @staticmethod
    def _plan_inputs(qpos: jax.Array, info: dict,
                     clearance: jax.Array) -> tuple[jax.Array, ...]:
        """What ``plan`` reads of an episode (its qpos, info and pose clearance), in
        ``_plan``'s order."""
        return (qpos, info["joint_target"], info["goal_q"], info["obstacles"], clearance,
                info["goal_clearance"])

    def _margin(self, pose_clearance, goal_clearance):
        # Every path starts and ends at the same two poses, so the margin is at most their
        # own clearance (the reset checked both to be at least collision_margin clear).
        return jnp.minimum(self.margin, jnp.minimum(pose_clearance, goal_clearance))

    def _plan_one(self, qpos, start, goal, boxes, pose_clearance, goal_clearance):
        """``plan`` of one episode from its ``_plan_inputs``."""
        nodes, clearance, time = self._candidates(qpos, start, goal, boxes)
        margin = self._margin(pose_clearance, goal_clearance)
        clear = clearance >= margin
        cost = time - self.clearance_weight * jnp.minimum(clearance, CLEARANCE_CAP)
        best = jnp.where(clear.any(), jnp.argmin(jnp.where(clear, cost, jnp.inf)), 0)
        return nodes[best], goal, best, clear.any(), margin

    def _direct(self, qpos, start, goal, boxes, pose_clearance, goal_clearance):
        """Whether the plan of one episode is the direct move because that is clear and no
        candidate can cost less (with ``clearance_weight`` 0: none is quicker, which the
        max-norm triangle inequality makes so up to rounding; else none is quicker by more
        than the weight times the direct move's clearance short of the cap), and the plan's
        margin."""
        margin = self._margin(pose_clearance, goal_clearance)
        _, time = self._nodes(start, goal)
        legs = jnp.concatenate([self.servo_path(start, goal), self.servo_path(goal, goal)])
        clearance = self.env.path_clearance(qpos, legs, boxes)
        # Every other candidate's cost is at least its time - weight * cap.
        shortfall = self.clearance_weight * (CLEARANCE_CAP - jnp.minimum(clearance, CLEARANCE_CAP))
        cheapest = time[0] + shortfall <= time[1:].min() if time.shape[0] > 1 else True
        return (clearance >= margin) & cheapest, margin

    def _plan_batch(self, size, batched, *args):
        """``_plan_one`` over a batch of ``size`` episodes: the direct move is checked for
        every one, in chunks; the other candidates, ``chunk`` episodes at a time, only for
        those where it does not hold (``env/batching.py``). Each gets its plan alone."""
        args = broadcast_args(size, batched, args)
        goal = args[2]
        direct, margin = jax.lax.map(lambda a: self._direct(*a), tuple(args),
                                     batch_size=min(self.chunk, size))
        init = (goal, goal, jnp.zeros(size, jnp.int32), jnp.ones(size, bool), margin)
        return masked_rows(self._plan_one, ~direct, args, init, self.chunk), (True,) * 5

    def servo_path(self, a: jax.Array, b: jax.Array,
                   fractions: jax.Array | None = None) -> jax.Array:
        """Poses (..., samples, n) of the servo path from ``a`` to ``b`` (..., n), at
        ``fractions`` of its largest joint move (by default ``samples`` evenly spaced)."""
        fractions = self.fractions if fractions is None else fractions
        move = b - a
        reach = jnp.abs(move).max(axis=-1)[..., None, None] * fractions[:, None]
        return a[..., None, :] + jnp.clip(move[..., None, :], -reach, reach)

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return state.replace(info=dict(state.info, **self._plan_info(self.plan(state)),
                                       via_replans=jnp.zeros((), jnp.int32),
                                       via_replanned_at=jnp.zeros((), jnp.int32)))

    @staticmethod
    def _plan_info(plan: tuple[jax.Array, ...]) -> dict[str, jax.Array]:
        via, goal, index, found, margin = plan
        return {"via": via, "via_goal": goal, "via_index": index,
                "via_passed": (index == 0).astype(jnp.float32),
                "via_found": found.astype(jnp.float32), "via_margin": margin}

    def blocked(self, state: State) -> jax.Array:
        """Whether the plan of ``state`` no longer holds: the servo path from its servo
        targets to the node it commands now (the via, or once passed the goal) comes within
        half the plan's margin of the boxes or the table (module doc)."""
        return self._blocked(state.pipeline_state.qpos, state.info)

    def _blocked(self, qpos: jax.Array, info: dict) -> jax.Array:
        node = jnp.where(info["via_passed"] > 0, info["via_goal"], info["via"])
        poses = self.servo_path(info["joint_target"], node, self._block_fractions)
        return self.env.path_clearance(qpos, poses, info["obstacles"]) < 0.5 * info["via_margin"]

    def replan(self, state: State) -> State:
        """``state`` with a new plan made from it (``plan``: from its servo targets, the
        margin at most its pose's clearance), counted in ``info['via_replans']``."""
        info = state.info
        inputs = self._plan_inputs(state.pipeline_state.qpos, info, state.metrics["clearance"])
        return state.replace(info=dict(info, **self._replan_info(inputs, info["via_replans"],
                                                                 info["step"])))

    def _replan_info(self, inputs, replans, step) -> dict[str, jax.Array]:
        """The info entries ``replan`` changes, for one episode, from its ``_plan_inputs``,
        its re-plans so far and its step."""
        return dict(self._plan_info(self._plan(*inputs)), via_replans=replans + 1,
                    via_replanned_at=step)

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
        data = state.pipeline_state
        q = self.env.joint_angles(data)
        poses = self.servo_path(q, state.info["via_goal"])
        clear = self.env.path_clearance(data.qpos, poses, state.info["obstacles"])
        return (jnp.abs(q - state.info["via"]).max() < self.tolerance) | \
            (clear >= state.info["via_margin"])


PLAN_KEYS = ("via", "via_goal", "via_index", "via_passed", "via_found", "via_margin",
             "via_replans", "via_replanned_at")   # the info entries a re-plan writes


def replan_blocked(planner: ViaPlanner, states: State, live: jax.Array, k: int,
                   check: jax.Array | bool = True) -> tuple[State, jax.Array]:
    """(states, count): a batch of the planner's states with up to ``k`` of those whose plan
    is ``blocked`` re-planned (``replan``), and how many were. Only episodes still running
    (``live`` > 0) and not re-planned within the last ``REPLAN_COOLDOWN`` steps qualify, the
    lowest batch indices first. Where ``check`` is false (it may be traced), nothing is
    checked: the states come back as they are, at no cost."""
    info, qpos, clearance = states.info, states.pipeline_state.qpos, states.metrics["clearance"]
    k = min(k, live.shape[0])
    def plan_of(info):
        return {name: info[name] for name in PLAN_KEYS}

    # The branches take and give only the episodes' small arrays; the physics state stays
    # outside them.
    def check_all(qpos, info, clearance, live):
        since = info["step"] - info["via_replanned_at"]
        due = jax.vmap(planner._blocked)(qpos, info) & (live > 0) & (
            (info["via_replans"] == 0) | (since >= REPLAN_COOLDOWN))

        def replan_some():   # the first k due ones
            return update_rows(planner._replan_info, due,
                               (planner._plan_inputs(qpos, info, clearance),
                                info["via_replans"], info["step"]), plan_of(info), k)[0]

        plan = jax.lax.cond(due.any(), replan_some, lambda: plan_of(info))
        return plan, jnp.minimum(due.sum(), k).astype(jnp.int32)

    plan, count = jax.lax.cond(check, check_all,
                               lambda *_: (plan_of(info), jnp.zeros((), jnp.int32)),
                               qpos, info, clearance, live)
    return states.replace(info=dict(info, **plan)), count


def via_actor(planner: ViaPlanner):
    """(act, params) for ``evaluate(planner, act, params, ...)`` with a driving planner: the
    actions are ignored (zeros), the plan moves the arm."""
    if not planner.drive:
        raise ValueError("evaluate the planner with ViaPlanner(env, drive=True)")
    n = planner.action_size
    return (lambda params, obs: jnp.zeros((*obs.shape[:-1], n), obs.dtype)), {}
