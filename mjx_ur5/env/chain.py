"""One MuJoCo physics step of a serial chain of hinge joints, written out for that case.

``mjx.step`` is MuJoCo's whole pipeline in JAX: general trees, every joint type, sparse
and dense mass matrices, constraints. For the UR5 scenes (hinges in one chain, contacts and
constraints disabled, position servos, the Euler integrator without implicit damping) almost
all of it does nothing, yet XLA compiles all of it, and on a GPU each stage is kernels of its
own. ``ChainPhysics`` computes the same step from the same ``MjModel`` for that case alone:

  forward kinematics   each moving body's frame, its centre of mass, its joint axis in world
  mass matrix          M = sum_b m_b Jv_b' Jv_b + Jw_b' I_b Jw_b, plus each joint's armature
  bias forces          Newton-Euler over the bodies' COM accelerations at zero joint
                       acceleration (from a forward-mode derivative of Jv qdot and Jw qdot
                       along qdot), gravity times (1 - gravcomp)
  passive forces       joint damping and stiffness
  actuators            MuJoCo's affine position/motor servos on joint transmissions, with
                       the control and force ranges clamped as MuJoCo clamps them
  integration          qacc = M^-1 f by an unrolled Cholesky factorisation, then
                       semi-implicit Euler (qvel first, then qpos), as ``mj_Euler`` does with
                       ``mjDSBL_EULERDAMP``

It is MuJoCo's model (the same masses, inertias, frames and servo gains), not an
approximation: tests compare it with C MuJoCo's ``mj_step`` on the env's model. Anything
outside the case above is refused by ``ChainPhysics.from_model`` with the reason, and the env
then keeps ``mjx.step``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _axis_rotation(axis: np.ndarray, angle: jax.Array) -> jax.Array:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = jnp.asarray(np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                              [-axis[1], axis[0], 0]]), jnp.float32)
    return jnp.eye(3) + jnp.sin(angle) * k + (1 - jnp.cos(angle)) * (k @ k)


def cholesky_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """x with a x = b for a small symmetric positive definite ``a`` (n, n), unrolled.

    Unrolled into elementwise operations so that XLA fuses it with the rest of the step
    instead of calling a batched linear-algebra library per substep."""
    n = a.shape[0]
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        s = a[j, j] - sum(low[j][k] * low[j][k] for k in range(j))
        low[j][j] = jnp.sqrt(s)
        for i in range(j + 1, n):
            low[i][j] = (a[i, j] - sum(low[i][k] * low[j][k] for k in range(j))) / low[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    return jnp.stack(x)


@dataclasses.dataclass(frozen=True, eq=False)
class ChainPhysics:
    """MuJoCo's step for a model whose degrees of freedom are hinges in one serial chain.

    Build it with ``from_model``; ``step(qpos, qvel, ctrl)`` advances one physics timestep
    (applied forces, ``qfrc_applied`` and ``xfrc_applied``, are not read: the env sets none).
    The arrays are NumPy constants read from the model (they become constants of the
    compiled program, as ``mjx.Model``'s static fields do).
    """

    timestep: float
    gravity: np.ndarray            # (3,), zero when the model disables gravity
    # The bodies whose frames are needed (the moving bodies and their ancestors), parents
    # first; ``parent`` indexes this list (-1: the world).
    parent: tuple[int, ...]
    body_pos: np.ndarray           # (B, 3) in the parent's frame
    body_rot: np.ndarray           # (B, 3, 3)
    joint_dof: tuple[int, ...]     # dof of each body's hinge, -1 for none
    joint_axis: np.ndarray         # (B, 3) in the body's frame
    joint_pos: np.ndarray          # (B, 3) anchor in the body's frame
    qpos0: np.ndarray              # (nv,) angle of each hinge at the model's reference pose
    mass: np.ndarray               # (B,)
    com: np.ndarray                # (B, 3) in the body's frame
    inertia: np.ndarray            # (B, 3, 3) about the COM, in the body's frame
    gravity_share: np.ndarray      # (B,) 1 - gravcomp
    ancestry: np.ndarray           # (B, nv) 1.0 where the dof moves the body
    armature: np.ndarray           # (nv,)
    damping: np.ndarray            # (nv,)
    stiffness: np.ndarray          # (nv,)
    springref: np.ndarray          # (nv,)
    act_dof: np.ndarray            # (nu,) dof each actuator drives
    act_gear: np.ndarray           # (nu,)
    act_gain: np.ndarray           # (nu,)
    act_bias: np.ndarray           # (nu, 3) affine bias: b0 + b1 length + b2 velocity
    ctrl_range: np.ndarray         # (nu, 2), +-inf where unlimited
    force_range: np.ndarray        # (nu, 2), +-inf where unlimited

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> ChainPhysics:
        """The chain of ``m``; ValueError with the reason if ``m`` is not such a model."""
        why = unsupported(m)
        if why:
            raise ValueError(f"the serial-chain step cannot simulate this model: {why}")
        moving = np.zeros(m.nbody, bool)
        for b in range(1, m.nbody):
            moving[b] = m.body_jntnum[b] > 0 or moving[m.body_parentid[b]]
        keep = np.zeros(m.nbody, bool)
        for b in np.flatnonzero(moving):
            while b > 0:
                keep[b] = True
                b = m.body_parentid[b]
        bodies = np.flatnonzero(keep)  # MuJoCo numbers parents before children
        index = {b: i for i, b in enumerate(bodies)}
        joint_dof, axis, anchor = [], [], []
        for b in bodies:
            if m.body_jntnum[b]:
                j = m.body_jntadr[b]
                joint_dof.append(int(m.jnt_dofadr[j]))
                axis.append(m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j]))
                anchor.append(m.jnt_pos[j])
            else:
                joint_dof.append(-1)
                axis.append(np.zeros(3))
                anchor.append(np.zeros(3))
        ancestry = np.zeros((len(bodies), m.nv))
        for i, b in enumerate(bodies):
            a = b
            while a > 0:
                if m.body_jntnum[a]:
                    ancestry[i, m.jnt_dofadr[m.body_jntadr[a]]] = 1.0
                a = m.body_parentid[a]
        inertia = []
        for b in bodies:
            r = _quat_to_mat(m.body_iquat[b])
            inertia.append(r @ np.diag(m.body_inertia[b]) @ r.T)
        qpos0 = np.zeros(m.nv)
        for j in range(m.njnt):
            qpos0[m.jnt_dofadr[j]] = m.qpos0[m.jnt_qposadr[j]]
        dof_joint = m.dof_jntid
        no_gravity = m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_GRAVITY
        clamp_ctrl = not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL
        inf = np.inf
        ctrl_range = np.where((m.actuator_ctrllimited[:, None] > 0) & clamp_ctrl,
                              m.actuator_ctrlrange, [[-inf, inf]])
        force_range = np.where(m.actuator_forcelimited[:, None] > 0, m.actuator_forcerange,
                               [[-inf, inf]])
        f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
        return cls(
            timestep=float(m.opt.timestep),
            gravity=f32(np.zeros(3) if no_gravity else m.opt.gravity),
            parent=tuple(index.get(int(m.body_parentid[b]), -1) for b in bodies),
            body_pos=f32(m.body_pos[bodies]),
            body_rot=f32([_quat_to_mat(m.body_quat[b]) for b in bodies]),
            joint_dof=tuple(joint_dof), joint_axis=f32(axis), joint_pos=f32(anchor),
            qpos0=f32(qpos0), mass=f32(m.body_mass[bodies]), com=f32(m.body_ipos[bodies]),
            inertia=f32(inertia), gravity_share=f32(1.0 - m.body_gravcomp[bodies]),
            ancestry=f32(ancestry), armature=f32(m.dof_armature),
            damping=f32(m.dof_damping), stiffness=f32(m.jnt_stiffness[dof_joint]),
            springref=f32(m.qpos_spring[m.jnt_qposadr[dof_joint]]),
            act_dof=np.asarray(m.jnt_dofadr[m.actuator_trnid[:, 0]]),
            act_gear=f32(m.actuator_gear[:, 0]), act_gain=f32(m.actuator_gainprm[:, 0]),
            act_bias=f32(m.actuator_biasprm[:, :3]), ctrl_range=f32(ctrl_range),
            force_range=f32(force_range))

    # --- the step ----------------------------------------------------------------------
    def _frames(self, qpos: jax.Array):
        """World (rotation, COM, joint axis, joint anchor) of every body; qpos (nv,)."""
        rots, origins, coms, axes, anchors = [], [], [], [], []
        for i, p in enumerate(self.parent):
            r_parent = rots[p] if p >= 0 else jnp.eye(3)
            x_parent = origins[p] if p >= 0 else jnp.zeros(3)
            x = x_parent + r_parent @ self.body_pos[i]
            r = r_parent @ self.body_rot[i]
            dof = self.joint_dof[i]
            if dof >= 0:
                anchor = x + r @ self.joint_pos[i]
                axes.append(r @ self.joint_axis[i])
                anchors.append(anchor)
                r = r @ _axis_rotation(self.joint_axis[i], qpos[dof] - self.qpos0[dof])
                x = anchor - r @ self.joint_pos[i]
            else:
                axes.append(jnp.zeros(3))
                anchors.append(x)
            rots.append(r)
            origins.append(x)
            coms.append(x + r @ self.com[i])
        return jnp.stack(rots), jnp.stack(coms), jnp.stack(axes), jnp.stack(anchors)

    def _jacobians(self, qpos: jax.Array):
        """(rotations (B,3,3), Jv (B,3,nv) of each COM, Jw (B,3,nv))."""
        rots, coms, axes, anchors = self._frames(qpos)
        # Column k: the axis and anchor of the hinge of dof k.
        dof_body = np.zeros(self.armature.shape[0], int)
        for i, dof in enumerate(self.joint_dof):
            if dof >= 0:
                dof_body[dof] = i
        w = axes[dof_body]                                   # (nv, 3)
        lever = coms[:, None, :] - anchors[dof_body][None]    # (B, nv, 3)
        mask = jnp.asarray(self.ancestry)[..., None]          # (B, nv, 1)
        jv = (jnp.cross(jnp.broadcast_to(w, lever.shape), lever) * mask).transpose(0, 2, 1)
        jw = (jnp.broadcast_to(w, lever.shape) * mask).transpose(0, 2, 1)
        return rots, jv, jw

    def forward(self, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array) -> jax.Array:
        """qacc (nv,) at (qpos, qvel) under ``ctrl`` (nu,)."""
        # The Jacobians and their rates along qvel in one pass; the COM and angular
        # accelerations at zero joint acceleration are (dJ/dt) qvel.
        (rots, jv, jw), (_, djv, djw) = jax.jvp(self._jacobians, (qpos,), (qvel,))
        omega = jnp.einsum("bij,j->bi", jw, qvel)
        acc, alpha = (jnp.einsum("bij,j->bi", d, qvel) for d in (djv, djw))
        inertia = jnp.einsum("bij,bjk,blk->bil", rots, self.inertia, rots)  # world frame
        mass = jnp.asarray(self.mass)
        m_matrix = (jnp.einsum("b,bik,bil->kl", mass, jv, jv)
                    + jnp.einsum("bik,bij,bjl->kl", jw, inertia, jw)
                    + jnp.diag(self.armature))
        spin = jnp.einsum("bij,bj->bi", inertia, omega)
        torque = jnp.einsum("bij,bj->bi", inertia, alpha) + jnp.cross(omega, spin)
        weight = (mass * self.gravity_share)[:, None] * self.gravity
        force = mass[:, None] * acc - weight
        bias = jnp.einsum("bik,bi->k", jv, force) + jnp.einsum("bik,bi->k", jw, torque)
        passive = -self.damping * qvel - self.stiffness * (qpos - self.springref)
        c = jnp.clip(ctrl, self.ctrl_range[:, 0], self.ctrl_range[:, 1])
        length, speed = self.act_gear * qpos[self.act_dof], self.act_gear * qvel[self.act_dof]
        act = (self.act_gain * c + self.act_bias[:, 0] + self.act_bias[:, 1] * length
               + self.act_bias[:, 2] * speed)
        act = jnp.clip(act, self.force_range[:, 0], self.force_range[:, 1])
        actuation = jnp.zeros_like(qvel).at[self.act_dof].add(self.act_gear * act)
        return cholesky_solve(m_matrix, actuation + passive - bias)

    def step(self, qpos: jax.Array, qvel: jax.Array,
             ctrl: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(qpos, qvel) one timestep later: semi-implicit Euler, velocity first."""
        qvel = qvel + self.timestep * self.forward(qpos, qvel, ctrl)
        return qpos + self.timestep * qvel, qvel


def unsupported(m: mujoco.MjModel) -> str:
    """Why ``ChainPhysics`` cannot simulate ``m`` exactly, or '' if it can."""
    flags = mujoco.mjtDisableBit
    needed = (flags.mjDSBL_CONTACT, flags.mjDSBL_CONSTRAINT, flags.mjDSBL_EULERDAMP)
    for flag in needed:
        if not m.opt.disableflags & flag:
            return f"it needs {flag.name} set (contacts, constraints and implicit damping off)"
    for flag in (flags.mjDSBL_SPRING, flags.mjDSBL_DAMPER, flags.mjDSBL_ACTUATION):
        if m.opt.disableflags & flag:
            return f"{flag.name} is not modelled"
    if m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        return "it integrates with Euler only"
    if m.opt.density > 0 or m.opt.viscosity > 0 or m.ntendon:
        return "fluid forces and tendons are not modelled"
    if m.nq != m.nv or np.any(m.jnt_type != mujoco.mjtJoint.mjJNT_HINGE):
        return "every joint must be a hinge"
    for b in range(1, m.nbody):
        if m.body_jntnum[b] > 1:
            return f"body {b} has more than one joint"
    # One chain: each dof's body descends from the body of the dof before it.
    bodies = [m.jnt_bodyid[j] for j in range(m.njnt)]
    for prev, body in zip(bodies, bodies[1:]):
        b = body
        while b > 0 and b != prev:
            b = m.body_parentid[b]
        if b != prev:
            return "the joints do not form one serial chain"
    if m.nu and (np.any(m.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT)
                 or np.any(m.actuator_dyntype != mujoco.mjtDyn.mjDYN_NONE)
                 or np.any(m.actuator_gaintype != mujoco.mjtGain.mjGAIN_FIXED)
                 or np.any(m.actuator_biastype == mujoco.mjtBias.mjBIAS_MUSCLE)
                 or np.any(m.actuator_biastype == mujoco.mjtBias.mjBIAS_USER)):
        return "actuators must be fixed-gain, affine-bias servos on joints without dynamics"
    if np.any(m.jnt_actfrclimited):
        return "joint actuator-force limits are not modelled"
    if m.body_gravcomp.any() and np.any(m.jnt_actgravcomp):
        return "gravity compensation through actuators is not modelled"
    if np.any(m.body_mocapid[np.flatnonzero(m.body_jntnum)] >= 0):
        return "a mocap body has a joint"
    return ""
