"""Clearance between the UR5 and box obstacles, in JAX: what the obstacle scenes collide with.

The arm's collision geometry is read from the scene (every capsule and cylinder on the bodies
from ``base`` down, the base's own cylinder left out: it stands still and obstacles are kept
off it). Each geom becomes a capsule: a capsule as it is, a cylinder of radius r and half
length h as the capsule of the same r and h, which contains it (so the check is conservative
by at most r at the cylinder's flat ends). Obstacles are boxes turned only about the vertical
(rows of 7: centre, half sizes, yaw): the scene's static geoms named ``obstacle*`` and, for a
randomised scene, one box per mocap body named ``obstacle*`` whose pose and size each episode
draws. The table (geom ``table``) is a half space below its top: it is wider than the arm
reaches, so the two agree wherever the arm can be.

Distance of a capsule to a box is the minimum over the capsule's segment of the box's signed
distance function, minus the radius. The signed distance of a convex set is convex, so along
a segment it has one minimum, found by golden-section search (``_GOLDEN_STEPS`` steps bound
the error by 0.618^steps of the segment length: below 0.4 mm for the longest link).
Negative clearance is penetration depth.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_ur5.env.config import EnvConfig

OBSTACLE_PREFIX = "obstacle"
TABLE_GEOM = "table"
BOX_FIELDS = 7            # centre (3), half sizes (3), yaw (1): one row of a Boxes array
OBS_PER_OBSTACLE = 8      # centre (3), half sizes (3), cos yaw, sin yaw
_GOLDEN_STEPS = 14
_ARM_REACH = 1.0          # m: farther than any arm capsule gets from the base axis
_INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0
_CAPSULE, _CYLINDER = int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)


@dataclasses.dataclass(frozen=True)
class ArmGeometry:
    """The arm's kinematic chain and its capsules, as constants read from a scene model."""

    parent: tuple[int, ...]        # index of each body's parent in the chain (-1: the world)
    body_pos: np.ndarray           # (n, 3) body offset in its parent's frame
    body_rot: np.ndarray           # (n, 3, 3) body rotation in its parent's frame
    joint_qpos: tuple[int, ...]    # qpos address of each body's hinge about its z (-1: none)
    capsule_body: np.ndarray       # (c,) chain index of each capsule's body
    capsule_center: np.ndarray     # (c, 3) centre in the body frame
    capsule_axis: np.ndarray       # (c, 3) unit axis in the body frame
    capsule_half: np.ndarray       # (c,) half length of the segment
    capsule_radius: np.ndarray     # (c,)
    capsule_names: tuple[str, ...]

    @functools.cached_property
    def table_capsules(self) -> np.ndarray:
        """Indices of the capsules whose height above the table can change: not those on the
        first jointed body when its joint turns about the vertical (the shoulder spins in
        place, at a fixed height)."""
        first = next(i for i, q in enumerate(self.joint_qpos) if q >= 0)
        turn, body = np.eye(3), first
        while body >= 0:             # the body's rotation in the world, parents first
            turn = self.body_rot[body] @ turn
            body = self.parent[body]
        fixed_height = np.allclose(turn[:, 2], (0, 0, 1))
        keep = [i for i, b in enumerate(self.capsule_body) if not (fixed_height and b == first)]
        return np.array(keep, dtype=int)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, root: str = "base") -> ArmGeometry:
        root_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root)
        if root_id < 0:
            raise ValueError(f"scene has no body {root!r} to read the arm from")
        chain = [root_id]
        for b in range(root_id + 1, model.nbody):
            if model.body_parentid[b] in chain:
                chain.append(b)
        index = {b: i for i, b in enumerate(chain)}
        joint_qpos = []
        for b in chain:
            if model.body_jntnum[b] == 0:
                joint_qpos.append(-1)
                continue
            j = model.body_jntadr[b]
            hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
            if model.body_jntnum[b] != 1 or int(model.jnt_type[j]) != hinge \
                    or not np.allclose(model.jnt_axis[j], (0, 0, 1)) \
                    or not np.allclose(model.jnt_pos[j], 0):
                raise ValueError("the arm's bodies must each turn on one hinge about their own "
                                 "z axis through their origin")
            joint_qpos.append(int(model.jnt_qposadr[j]))
        rot = np.zeros(9)
        body_rot = []
        for b in chain:
            mujoco.mju_quat2Mat(rot, model.body_quat[b])
            body_rot.append(rot.reshape(3, 3).copy())
        caps = {"body": [], "center": [], "axis": [], "half": [], "radius": [], "name": []}
        for g in range(model.ngeom):
            b = model.geom_bodyid[g]
            if b not in index or b == root_id:
                continue
            if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
                continue
            kind = int(model.geom_type[g])
            if kind not in (_CAPSULE, _CYLINDER):
                name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
                raise ValueError(f"arm geom {name!r} is neither a capsule nor a cylinder")
            mujoco.mju_quat2Mat(rot, model.geom_quat[g])
            caps["body"].append(index[b])
            caps["center"].append(model.geom_pos[g].copy())
            caps["axis"].append(rot.reshape(3, 3)[:, 2].copy())
            caps["radius"].append(model.geom_size[g, 0])
            caps["half"].append(model.geom_size[g, 1])
            caps["name"].append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g))
        return cls(parent=tuple(index.get(int(model.body_parentid[b]), -1) for b in chain),
                   body_pos=np.array([model.body_pos[b] for b in chain]),
                   body_rot=np.array(body_rot), joint_qpos=tuple(joint_qpos),
                   capsule_body=np.array(caps["body"], dtype=int),
                   capsule_center=np.array(caps["center"]),
                   capsule_axis=np.array(caps["axis"]), capsule_half=np.array(caps["half"]),
                   capsule_radius=np.array(caps["radius"]), capsule_names=tuple(caps["name"]))

    def body_frames(self, qpos: jax.Array) -> tuple[jax.Array, jax.Array]:
        """World rotations (n, 3, 3) and positions (n, 3) of the chain's bodies at ``qpos``."""
        rots, poss = [], []
        for i, parent in enumerate(self.parent):
            local = jnp.asarray(self.body_rot[i], qpos.dtype)
            if self.joint_qpos[i] >= 0:
                c, s = jnp.cos(qpos[self.joint_qpos[i]]), jnp.sin(qpos[self.joint_qpos[i]])
                # local @ Rz(q): the columns x, y turn about z.
                x, y = local[:, 0] * c + local[:, 1] * s, local[:, 1] * c - local[:, 0] * s
                local = jnp.stack([x, y, local[:, 2]], axis=1)
            offset = jnp.asarray(self.body_pos[i], qpos.dtype)
            if parent < 0:
                rots.append(local)
                poss.append(offset)
            else:
                rots.append(rots[parent] @ local)
                poss.append(poss[parent] + rots[parent] @ offset)
        return jnp.stack(rots), jnp.stack(poss)

    def capsules(self, qpos: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Segment ends a, b (c, 3) and radii (c,) of the arm's capsules at ``qpos``."""
        rots, poss = self.body_frames(qpos)
        rot, pos = rots[self.capsule_body], poss[self.capsule_body]
        centre = pos + jnp.einsum("cij,cj->ci", rot, jnp.asarray(self.capsule_center))
        axis = jnp.einsum("cij,cj->ci", rot, jnp.asarray(self.capsule_axis))
        half = jnp.asarray(self.capsule_half)[:, None] * axis
        return centre - half, centre + half, jnp.asarray(self.capsule_radius)


def box_sdf(point: jax.Array, half: jax.Array) -> jax.Array:
    """Signed distance of ``point`` (..., 3), in a box's frame, to the box of ``half`` sizes."""
    return _sdf(*(point[..., i] for i in range(3)), *(half[..., i] for i in range(3)))


def _sdf(x, y, z, hx, hy, hz):
    """``box_sdf`` on coordinates held apart (broadcasting arrays), the layout the
    vectorised search below runs on."""
    qx, qy, qz = jnp.abs(x) - hx, jnp.abs(y) - hy, jnp.abs(z) - hz
    outside = jnp.sqrt(jnp.maximum(qx, 0.0) ** 2 + jnp.maximum(qy, 0.0) ** 2
                       + jnp.maximum(qz, 0.0) ** 2)
    return outside + jnp.minimum(jnp.maximum(jnp.maximum(qx, qy), qz), 0.0)


def segment_box_distance(a: jax.Array, b: jax.Array, boxes: jax.Array) -> jax.Array:
    """Least signed distance from segments ``a``-``b`` (..., 3) to ``boxes`` (..., 7), the
    shapes broadcasting against each other (module doc)."""
    yaw = boxes[..., 6]
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    hx, hy, hz = boxes[..., 3], boxes[..., 4], boxes[..., 5]

    def local(p):   # Rz(yaw)^T (p - centre), coordinate by coordinate
        dx, dy = p[..., 0] - boxes[..., 0], p[..., 1] - boxes[..., 1]
        return c * dx + s * dy, c * dy - s * dx, p[..., 2] - boxes[..., 2]

    (ax, ay, az), (bx, by, bz) = local(a), local(b)
    ux, uy, uz = bx - ax, by - ay, bz - az

    def f(t):
        return _sdf(ax + t * ux, ay + t * uy, az + t * uz, hx, hy, hz)

    # Golden-section search for the minimum over t in [0, 1], unrolled: on the CPU a rolled
    # loop of such small steps costs more in dispatch than in arithmetic.
    lo, hi = jnp.zeros_like(ax), jnp.ones_like(ax)
    t1, t2 = lo + (1.0 - _INV_PHI), lo + _INV_PHI
    f1, f2 = f(t1), f(t2)
    for _ in range(_GOLDEN_STEPS):
        left = f1 <= f2
        lo, hi = jnp.where(left, lo, t1), jnp.where(left, t2, hi)
        t_new = jnp.where(left, hi - _INV_PHI * (hi - lo), lo + _INV_PHI * (hi - lo))
        f_new = f(t_new)
        t1, t2, f1, f2 = (jnp.where(left, t_new, t2), jnp.where(left, t1, t_new),
                          jnp.where(left, f_new, f2), jnp.where(left, f1, f_new))
    return jnp.minimum(jnp.minimum(f1, f2), jnp.minimum(f(0.0), f(1.0)))


def clearance(arm: ArmGeometry, qpos: jax.Array, boxes: jax.Array,
              table_top: float | None = None) -> jax.Array:
    """Least distance between the arm's capsules at ``qpos`` and ``boxes`` (K, 7) and, unless
    None, the table's top plane at height ``table_top``; < 0 is penetration."""
    a, b, radius = arm.capsules(qpos)
    out = least(_pairs(a, b, radius, boxes)) if boxes.shape[0] else jnp.inf
    if table_top is not None:
        low = arm.table_capsules
        out = jnp.minimum(out, least(jnp.minimum(a[low, 2], b[low, 2]) - radius[low]
                                     - table_top))
    return out


def least(x: jax.Array) -> jax.Array:
    """The minimum of a small 1-D or 2-D array ``x`` as a chain of elementwise minima (rows
    first): XLA's CPU backend fuses the search into a reduction (``x.min()``) as scalar
    code, several times slower."""
    out = x[0]
    for i in range(1, x.shape[0]):
        out = jnp.minimum(out, x[i])
    return least(out) if out.ndim else out


def pair_clearance(arm: ArmGeometry, qpos: jax.Array, boxes: jax.Array) -> jax.Array:
    """Distance (c, K) of each of the arm's capsules to each box."""
    return _pairs(*arm.capsules(qpos), boxes)


def _pairs(a, b, radius, boxes):
    return segment_box_distance(a[:, None], b[:, None], boxes[None]) - radius[:, None]


@dataclasses.dataclass(frozen=True)
class SceneObstacles:
    """What a scene's arm can hit besides itself: static boxes, randomised ones, the table.

    ``static`` (S, 7) holds the scene's static ``obstacle*`` boxes; ``random_names`` the mocap
    bodies whose box each episode draws (``random_geoms`` their geoms); ``table_top`` the
    height of the table's top (None without a table).
    """

    static: np.ndarray
    static_names: tuple[str, ...]
    table_top: float | None
    random_names: tuple[str, ...]
    random_mocap: np.ndarray        # (R,) mocap ids of the random obstacles' bodies
    random_geoms: np.ndarray        # (R,) their box geoms

    @property
    def any(self) -> bool:
        """Whether the scene has obstacles at all (the free-space task has none)."""
        return self.count > 0

    @property
    def count(self) -> int:
        """Obstacles per episode: the static ones first, then the randomised ones."""
        return len(self.static_names) + len(self.random_names)

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> SceneObstacles:
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        static, names, random_names, mocap, geoms = [], [], [], [], []
        table_top = None
        for g in range(model.ngeom):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            if name != TABLE_GEOM and not name.startswith(OBSTACLE_PREFIX):
                continue
            if int(model.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_BOX):
                raise ValueError(f"obstacle geom {name!r} must be a box")
            body = model.geom_bodyid[g]
            if name == TABLE_GEOM:
                table_top = float(data.geom_xpos[g, 2] + model.geom_size[g, 2])
                if body != 0 or min(model.geom_size[g, :2]) < _ARM_REACH or \
                        not np.allclose(data.geom_xmat[g], np.eye(3).ravel()):
                    raise ValueError("the table must be an unturned box in the world, at "
                                     f"least {_ARM_REACH} m wide each side of the base")
                continue
            if model.body_mocapid[body] >= 0:
                if not (np.allclose(model.geom_pos[g], 0) and
                        np.allclose(model.geom_quat[g], (1, 0, 0, 0))):
                    raise ValueError(f"randomised obstacle {name!r} must sit at its mocap "
                                     "body's origin, unturned")
                random_names.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body))
                mocap.append(model.body_mocapid[body])
                geoms.append(g)
                continue
            if model.body_dofnum[body] or model.body_parentid[body] != 0 and body != 0:
                raise ValueError(f"obstacle {name!r} must be fixed in the world or on a "
                                 "mocap body")
            rot = data.geom_xmat[g].reshape(3, 3)
            if not np.allclose(rot[:, 2], (0, 0, 1), atol=1e-9):
                raise ValueError(f"obstacle {name!r} may turn only about the vertical")
            static.append([*data.geom_xpos[g], *model.geom_size[g],
                           math.atan2(rot[1, 0], rot[0, 0])])
            names.append(name)
        return cls(static=np.array(static, dtype=np.float64).reshape(-1, BOX_FIELDS),
                   static_names=tuple(names), table_top=table_top,
                   random_names=tuple(random_names), random_mocap=np.array(mocap, dtype=int),
                   random_geoms=np.array(geoms, dtype=int))


def sample_boxes(key: jax.Array, cfg: EnvConfig, count: int) -> jax.Array:
    """``count`` random obstacles (count, 7) standing on the table (EnvConfig ``obstacle_*``):
    centre at a horizontal distance in ``obstacle_radius`` from the base axis, any azimuth
    and yaw, half widths in ``obstacle_half_width``, height in ``obstacle_height``."""
    # One draw of six uniforms per box (a single random-bits call is far cheaper on the CPU
    # than one call per quantity).
    u = jax.random.uniform(key, (count, 6))
    span = lambda lo_hi, x: lo_hi[0] + x * (lo_hi[1] - lo_hi[0])  # noqa: E731
    lo, hi = cfg.obstacle_radius
    radius = jnp.sqrt(lo**2 + u[:, 0] * (hi**2 - lo**2))
    azimuth = jnp.pi * (2.0 * u[:, 1] - 1.0)
    half_x, half_y = span(cfg.obstacle_half_width, u[:, 2]), span(cfg.obstacle_half_width, u[:, 3])
    height = span(cfg.obstacle_height, u[:, 4])
    yaw = jnp.pi * (u[:, 5] - 0.5)
    return jnp.stack([radius * jnp.cos(azimuth), radius * jnp.sin(azimuth), height / 2,
                      half_x, half_y, height / 2, yaw], axis=-1)


def observe(boxes: jax.Array) -> jax.Array:
    """The observation's description of obstacles (K, 7) -> (K * 8,): per obstacle its centre,
    half sizes, cos and sin of its yaw."""
    return jnp.concatenate([boxes[:, :6], jnp.cos(boxes[:, 6:]), jnp.sin(boxes[:, 6:])],
                           axis=-1).reshape(-1)


def observe_clearance(arm: ArmGeometry, qpos: jax.Array, boxes: jax.Array,
                      cap: float) -> jax.Array:
    """The observation's clearances at ``qpos``: each arm capsule's distance to each of
    ``boxes`` (K, 7), capped at ``cap``, capsule by capsule -> (c * K,)."""
    return jnp.minimum(pair_clearance(arm, qpos, boxes), cap).reshape(-1)


def set_boxes_in_mujoco(model: mujoco.MjModel, data: mujoco.MjData,
                        obstacles: SceneObstacles, boxes: np.ndarray) -> None:
    """Place an episode's random obstacles ``boxes`` (R, 7) into a C MuJoCo model and data
    (mocap pose, geom size and the bounding volumes C MuJoCo's broad phase reads), so that
    C MuJoCo collides what the env collided."""
    for mocap, geom, box in zip(obstacles.random_mocap, obstacles.random_geoms,
                                np.asarray(boxes, np.float64), strict=True):
        data.mocap_pos[mocap] = box[:3]
        data.mocap_quat[mocap] = (math.cos(box[6] / 2), 0.0, 0.0, math.sin(box[6] / 2))
        model.geom_size[geom] = box[3:6]
        model.geom_rbound[geom] = float(np.linalg.norm(box[3:6]))
        # The box sits at its body's origin, unturned (``from_model`` checks): its bounding
        # box and its body's are the same, centred on the origin.
        model.geom_aabb[geom] = (0.0, 0.0, 0.0, *box[3:6])
        body = model.geom_bodyid[geom]
        first = model.body_bvhadr[body]
        model.bvh_aabb[first:first + model.body_bvhnum[body]] = (0.0, 0.0, 0.0, *box[3:6])
