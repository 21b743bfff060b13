"""Collision checking of UR5 joint configurations with C MuJoCo on the task scene.

The reach scene's collision geometry (capsules and cylinders on every link, the suction
gripper, the table box whose top is z = 0, the floor) with contacts *enabled*, unlike
``mjx_ur5.env.load_model``, which switches contacts off for the simulation. Which pairs are
checked is the scene's own business: MuJoCo skips parent-child bodies and the scene's
``<exclude>`` pairs (base-world, base-shoulder, base-upper arm, the wrist neighbours).
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_ur5.env.config import ARM_JOINTS, EnvConfig, scene_path


class CollisionChecker:
    """Kinematics-only collision test of arm configurations: ``is_valid(q)`` for q (6,).

    One instance owns one ``MjData``; it is not thread-safe (the sweep uses one per process).
    """

    def __init__(self, cfg: EnvConfig | None = None):
        cfg = cfg or EnvConfig()
        self.model = mujoco.MjModel.from_xml_path(str(scene_path(cfg)))
        self.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.data = mujoco.MjData(self.model)
        self.qpos_index = np.array([
            self.model.jnt_qposadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n)]
            for n in ARM_JOINTS
        ])
        self.num_checks = 0

    def contacts(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Names of the geom pairs in contact at joint angles ``q`` (6,)."""
        self._collide(q)
        name = lambda g: mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, g)  # noqa: E731
        return [(name(c.geom1), name(c.geom2)) for c in self.data.contact[: self.data.ncon]]

    def is_valid(self, q) -> bool:
        """True if the arm at ``q`` (six angles, any sequence) touches nothing."""
        self._collide(q)
        return self.data.ncon == 0

    def state_validity_fn(self):
        """OMPL validity callback (state -> bool) over this checker: writes the state straight
        into qpos and returns a Python bool, as the bindings need (np.bool_ raises)."""
        model, data, qpos = self.model, self.data, self.data.qpos
        index = [int(i) for i in self.qpos_index]

        def is_valid(state) -> bool:
            for i, j in enumerate(index):
                qpos[j] = state[i]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_collision(model, data)
            self.num_checks += 1
            return data.ncon == 0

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
