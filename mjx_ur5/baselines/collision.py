"""Collision checking of UR5 joint configurations with C MuJoCo on the task scene.

The reach scene's collision geometry (capsules and cylinders on every link, the suction
gripper, the table box whose top is z = 0, the floor) with contacts *enabled*, unlike
``mjx_ur5.env.load_model``, which switches contacts off for the simulation. Which pairs are
checked is the scene's own business: MuJoCo skips parent-child bodies and the scene's
``<exclude>`` pairs (base-world, base-shoulder, base-upper arm, the wrist neighbours).

Obstacle scenes (geoms named ``obstacle*``, ``mjx_ur5.env.obstacles``): the obstacles'
collision bits are set so that they collide with the arm only, not with the table or with
each other (a randomised box stands on the table and boxes may overlap; neither is the arm's
collision). An episode's randomised boxes are placed with ``set_obstacles`` before its
checks. A checker built with ``margin`` > 0 reports a contact wherever the arm comes closer
than ``margin`` to an obstacle, the table or the floor (MuJoCo's geom margin on those geoms;
the arm's self-collisions keep margin 0): the planner keeps that distance, and the dense
re-check of executed motions uses a checker of margin 0, which reports touching only.
A checker built with ``clearance_range`` > ``margin`` also measures the arm's clearance to
obstacles, table and floor (``inspect``): the geom margin is the range, so C MuJoCo reports
every pair closer than it as a contact with its signed distance, and only contacts closer
than ``margin`` (or between the arm's own links) count as collisions.
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_ur5.env import obstacles as scene_obstacles
from mjx_ur5.env.config import ARM_JOINTS, EnvConfig, scene_path

ARM_ROOT = "base"
OBSTACLE_BIT = 2      # contype of obstacles; the arm's geoms gain it in their conaffinity
# Tolerance on an episode's static boxes against the scene's (float32 round-off of the env).
_STATIC_TOLERANCE = 1e-4
CONTACT_KINDS = ("obstacle", "table", "self")


class CollisionChecker:
    """Kinematics-only collision test of arm configurations: ``is_valid(q)`` for q (6,).

    One instance owns one ``MjModel`` and ``MjData``; it is not thread-safe (the sweep uses
    one per process). ``margin`` (m): the distance to obstacles, table and floor below which
    a configuration counts as colliding; ``clearance_range`` (m): how far ``inspect``
    measures clearance (module doc).
    """

    def __init__(self, cfg: EnvConfig | None = None, margin: float = 0.0,
                 clearance_range: float = 0.0):
        cfg = cfg or EnvConfig()
        if not margin >= 0:
            raise ValueError(f"margin must be >= 0 m, got {margin}")
        if not clearance_range >= 0:
            raise ValueError(f"clearance_range must be >= 0 m, got {clearance_range}")
        self.margin = float(margin)
        self.clearance_range = max(float(clearance_range), self.margin)
        self.model = mujoco.MjModel.from_xml_path(str(scene_path(cfg)))
        self.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.data = mujoco.MjData(self.model)
        self.qpos_index = np.array([
            self.model.jnt_qposadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n)]
            for n in ARM_JOINTS
        ])
        self.obstacles = scene_obstacles.SceneObstacles.from_model(self.model)
        self._classify_geoms()
        self.num_checks = 0

    def _classify_geoms(self) -> None:
        """Sort the colliding geoms into arm, obstacles and the rest (table, floor); give the
        obstacles their collision bits and the environment geoms the margin."""
        m = self.model
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ARM_ROOT)
        arm_bodies = {root}
        for b in range(root + 1, m.nbody):
            if m.body_parentid[b] in arm_bodies:
                arm_bodies.add(b)
        colliding = [g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]
        name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""  # noqa: E731
        self.arm_geoms = frozenset(g for g in colliding if m.geom_bodyid[g] in arm_bodies)
        self.obstacle_geoms = frozenset(
            g for g in colliding if g not in self.arm_geoms
            and name(g).startswith(scene_obstacles.OBSTACLE_PREFIX))
        self.environment_geoms = frozenset(colliding) - self.arm_geoms - self.obstacle_geoms
        for g in self.obstacle_geoms:
            m.geom_contype[g], m.geom_conaffinity[g] = OBSTACLE_BIT, 0
        for g in self.arm_geoms:
            m.geom_conaffinity[g] |= OBSTACLE_BIT
        for g in self.obstacle_geoms | self.environment_geoms:
            m.geom_margin[g] = self.clearance_range
            # The broadphase bounds each body by its geoms' largest margin, set at compile time.
            body = m.geom_bodyid[g]
            m.body_margin[body] = max(m.body_margin[body], self.clearance_range)
        self._is_environment = np.zeros(m.ngeom, bool)
        self._is_environment[list(self.obstacle_geoms | self.environment_geoms)] = True
        self._is_obstacle = np.zeros(m.ngeom, bool)
        self._is_obstacle[list(self.obstacle_geoms)] = True

    def set_obstacles(self, boxes: np.ndarray | None) -> None:
        """Place an episode's obstacles ``boxes`` (K, 7) (``info['obstacles']``: the scene's
        static boxes first, then the randomised ones) for the checks that follow.

        The static rows must be the scene's own; the randomised ones move the scene's mocap
        boxes (``obstacles.set_boxes_in_mujoco``) and resize their bounding volumes, which
        MuJoCo's broadphase reads (without that, a box grown past the size in the XML is missed
        where it reaches beyond that size). None or an empty array: a free-space episode.
        """
        scene = self.obstacles
        if boxes is None or np.size(boxes) == 0:
            if scene.random_names:
                raise ValueError("this scene's obstacles are drawn per episode: pass them")
            return
        boxes = np.asarray(boxes, np.float64).reshape(-1, scene_obstacles.BOX_FIELDS)
        num_static = len(scene.static_names)
        if len(boxes) != scene.count:
            raise ValueError(f"the scene has {scene.count} obstacles, got {len(boxes)} boxes")
        if num_static and np.abs(boxes[:num_static] - scene.static).max() > _STATIC_TOLERANCE:
            raise ValueError("the episode's static boxes are not this scene's: another scene?")
        if not scene.random_names:
            return
        random = boxes[num_static:]
        scene_obstacles.set_boxes_in_mujoco(self.model, self.data, scene, random)

    def contact_kind(self, pairs: list[tuple[int, int]]) -> str | None:
        """What geom pairs ``pairs`` (ids) touch, the most telling first: 'obstacle' if any
        pair holds an obstacle, else 'table' (table or floor), else 'self'; None if none."""
        if not pairs:
            return None
        geoms = {g for pair in pairs for g in pair}
        if geoms & self.obstacle_geoms:
            return "obstacle"
        if geoms & self.environment_geoms:
            return "table"
        return "self"

    def contact_ids(self, q: np.ndarray) -> list[tuple[int, int]]:
        """Geom id pairs colliding at joint angles ``q`` (6,) (closer than ``margin``)."""
        self._collide(q)
        ncon = self.data.ncon
        if ncon == 0:
            return []
        # The contact arrays at once: a loop over the MjContact structs costs several times
        # the collision pass itself.
        geoms = self.data.contact.geom[:ncon]
        if self.clearance_range != self.margin:
            geoms = geoms[self.data.contact.dist[:ncon] < self.margin]
        return [(a, b) for a, b in geoms.tolist()]

    def contacts(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Names of the geom pairs in contact at joint angles ``q`` (6,)."""
        name = lambda g: mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, g)  # noqa: E731
        return [(name(a), name(b)) for a, b in self.contact_ids(q)]

    def is_valid(self, q) -> bool:
        """True if the arm at ``q`` (six angles, any sequence) touches nothing (comes no
        closer than ``margin`` to obstacles, table and floor)."""
        self._collide(q)
        return self._free()

    def inspect(self, q) -> tuple[bool, float, float]:
        """(``is_valid(q)``, clearance, obstacle clearance) from one collision pass: the arm's
        least signed distance (m) at ``q`` to obstacles, table and floor, and to obstacles
        alone, each capped at ``clearance_range`` (nan if that is 0)."""
        self._collide(q)
        valid, cap = self._free(), self.clearance_range
        if cap == 0:
            return valid, float("nan"), float("nan")
        ncon = self.data.ncon
        if ncon == 0:
            return valid, cap, cap
        geoms, dist = self.data.contact.geom[:ncon], self.data.contact.dist[:ncon]
        near = self._is_environment[geoms].any(axis=1)
        obstacle = self._is_obstacle[geoms].any(axis=1)
        return (valid, float(min(dist[near].min(initial=cap), cap)),
                float(min(dist[obstacle].min(initial=cap), cap)))

    def _free(self) -> bool:
        """Whether the last collision pass found no collision: no contact at all, or with a
        clearance range only contacts no closer than ``margin``."""
        ncon = self.data.ncon
        if ncon == 0 or self.clearance_range == self.margin:
            return ncon == 0
        return bool((self.data.contact.dist[:ncon] >= self.margin).all())

    def state_validity_fn(self):
        """OMPL validity callback (state -> bool) over this checker: writes the state straight
        into qpos and returns a Python bool, as the bindings need (np.bool_ raises)."""
        model, data, qpos = self.model, self.data, self.data.qpos
        index = [int(i) for i in self.qpos_index]
        free = self._free

        def is_valid(state) -> bool:
            for i, j in enumerate(index):
                qpos[j] = state[i]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_collision(model, data)
            self.num_checks += 1
            return data.ncon == 0 or free()

        return is_valid

    def first_collision(self, path: np.ndarray) -> int | None:
        """Index of the first colliding row of ``path`` (n, 6), or None if all are free."""
        for i, q in enumerate(np.asarray(path, dtype=np.float64)):
            if not self.is_valid(q):
                return i
        return None

    def _collide(self, q) -> None:
        self.num_checks += 1
        self.data.qpos[self.qpos_index] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_collision(self.model, self.data)


def densify(path: np.ndarray, step: float) -> np.ndarray:
    """Points along the polyline ``path`` (n, 6) at most ``step`` apart (L2), ends included."""
    path = np.asarray(path, dtype=np.float64)
    pieces = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        count = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        u = np.arange(1, count + 1)[:, None] / count
        pieces.append(a + u * (b - a))
    return np.concatenate(pieces, axis=0)
