"""UR5 (CB3) kinematics from Universal Robots' published DH parameters, in numpy.

This is the reference the MJCF in ``scenes/ur5.xml`` is tested against, and the forward model
that target sampling and the planning baseline's inverse kinematics build on. Joint angles are
UR's DH angles: q = (shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2, wrist_3).
"""

from __future__ import annotations

import numpy as np

from mjx_ur5.env.config import ARM_JOINTS

# Universal Robots' published DH parameters of the UR5 (CB3), metres and radians.
DH_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
DH_A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

# Length of the suction gripper from the flange to the suction tip (the end effector), metres.
GRIPPER_LENGTH = 0.1

JOINT_NAMES = ARM_JOINTS  # the order of q in every function here


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha), a (4, 4) matrix."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_frames(q: np.ndarray) -> list[np.ndarray]:
    """World poses of DH frames 0..6 for joint angles ``q`` (6,): a list of seven (4, 4)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (6,):
        raise ValueError(f"q must have shape (6,), got {q.shape}")
    frames = [np.eye(4)]
    for i in range(6):
        frames.append(frames[-1] @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i]))
    return frames


def forward_kinematics(q: np.ndarray, tool_length: float = GRIPPER_LENGTH) -> np.ndarray:
    """Pose (4, 4) of the end effector: the flange frame moved ``tool_length`` along its z."""
    tool = np.eye(4)
    tool[2, 3] = tool_length
    return dh_frames(q)[6] @ tool


def elbow_position(q: np.ndarray) -> np.ndarray:
    """Elbow joint position (3,): origin of DH frame 2, on the elbow axis."""
    return dh_frames(q)[2][:3, 3]


def wrist_2_position(q: np.ndarray) -> np.ndarray:
    """Wrist-2 joint position (3,): origin of DH frame 4, on the wrist-2 axis."""
    return dh_frames(q)[4][:3, 3]


def reach_down_ik(
    position: np.ndarray, tool_length: float = GRIPPER_LENGTH, wrist_2: float = -np.pi / 2
) -> np.ndarray:
    """Closed-form IK for the paper's 4-joint task: end effector at ``position``, pointing down.

    With wrist 2 held at -pi/2 and wrist 3 at 0, the tool points straight down exactly when
    wrist_1 = -pi/2 - shoulder_lift - elbow, and the end effector then sits at a fixed lateral
    offset d4 from the arm's vertical plane. That leaves a planar two-link problem.

    Args:
      position: (3,) target of the end effector in the base frame, metres.
    Returns:
      (k, 6) joint solutions (k <= 4: two pan branches x elbow up/down), each wrapped into
      (-pi, pi] except wrist_1, which follows from the others. Empty (0, 6) if unreachable.
    """
    if wrist_2 != -np.pi / 2:
        raise ValueError("reach_down_ik assumes wrist_2 = -pi/2")
    q, ok = reach_down_branches(np.asarray(position, dtype=np.float64), np, tool_length)
    q = q[ok]
    q[:, :3] = (q[:, :3] + np.pi) % (2 * np.pi) - np.pi
    q[:, 3] = -np.pi / 2 - q[:, 1] - q[:, 2]
    return q.reshape(-1, 6)


def reach_down_branches(position, xp=np, tool_length: float = GRIPPER_LENGTH):
    """The four tool-down IK branches of ``reach_down_ik`` as fixed-size arrays, for numpy or
    ``jax.numpy`` (jit and vmap): wrist 2 at -pi/2 and wrist 3 at 0 point the tool down when
    wrist_1 = -pi/2 - shoulder_lift - elbow, and the end effector then sits d4 off the arm's
    vertical plane, which leaves a planar two-link problem per pan branch.

    Returns (q (4, 6), reachable (4,)): pan forward/backward x elbow up/down, each row
    meaningful only where ``reachable``; the angles are not wrapped (each joint's 2 pi
    equivalents are the caller's choice).
    """
    # In the pan frame the end effector is at (x, -d4); q1 rotates it onto the target. The
    # wrist-1 joint (DH frame 3 origin) lies at (x + d5, z + d6 + tool - d1) in the arm plane;
    # DH a2 and a3 are negative, so the arm points along -x of the pan frame at q2 = q3 = 0,
    # and the positive-length planar angles map back to UR's as q2 = -phi2, q3 = -phi3.
    px, py, pz = position[0], position[1], position[2]
    d4 = DH_D[3]
    l2, l3 = -DH_A[1], -DH_A[2]
    rho2 = px * px + py * py
    lateral = xp.sqrt(xp.maximum(rho2 - d4 * d4, 0.0))
    base_angle = xp.arctan2(py, px)
    rows, ok = [], []
    for sign in (1.0, -1.0):
        forward = sign * lateral
        q1 = base_angle - xp.arctan2(xp.full_like(forward, -d4), forward)
        u = -(forward + DH_D[4])
        v = pz + DH_D[5] + tool_length - DH_D[0]
        c3 = (u * u + v * v - l2 * l2 - l3 * l3) / (2 * l2 * l3)
        s3_abs = xp.sqrt(xp.maximum(1.0 - c3 * c3, 0.0))
        for s3 in (s3_abs, -s3_abs):
            phi3 = xp.arctan2(s3, c3)
            phi2 = xp.arctan2(v, u) - xp.arctan2(l3 * s3, l2 + l3 * c3)
            q2, q3 = -phi2, -phi3
            rows.append(xp.stack([q1, q2, q3, -xp.pi / 2 - q2 - q3,
                                  xp.full_like(q1, -xp.pi / 2), xp.zeros_like(q1)]))
            ok.append((rho2 >= d4 * d4) & (xp.abs(c3) <= 1.0))
    return xp.stack(rows), xp.stack(ok)


def task_sites(q, xp=np, tool_length: float = GRIPPER_LENGTH):
    """The poses the reach task reads, for joint angles ``q`` (6,) in numpy or ``jax.numpy``.

    Returns (elbow (3,), wrist_2 (3,), end-effector position (3,), end-effector rotation
    (3, 3)): the origins of DH frames 2 and 4 and ``forward_kinematics(q)``. The frames are
    chained column by column with elementwise products only (each link's alpha is a constant,
    so the terms it zeroes are never formed): under ``jax.vmap`` this stays a few fused
    elementwise kernels, where 4x4 matrix products became batched dots that ran slower than
    ``mjx.kinematics`` on the CPU. The env checks the result against C MuJoCo before using it
    (``UR5Reach.dh_sites``).
    """
    one, zero = xp.ones_like(q[0]), xp.zeros_like(q[0])
    x, y, z = xp.stack([one, zero, zero]), xp.stack([zero, one, zero]), \
        xp.stack([zero, zero, one])   # columns of the frame's rotation
    p = xp.stack([zero, zero, zero])
    origins = []
    for i in range(6):
        ct, st = xp.cos(q[i]), xp.sin(q[i])
        ca, sa = round(float(np.cos(DH_ALPHA[i])), 12), round(float(np.sin(DH_ALPHA[i])), 12)
        # Rz(theta): the new x and y before the twist about x.
        x_new = x * ct + y * st
        y_rot = y * ct - x * st
        # Tz(d) Tx(a): the origin moves along the old z and the new x.
        p = p + DH_D[i] * z + DH_A[i] * x_new
        # Rx(alpha): y' = ca y + sa z, z' = -sa y + ca z (alpha is 0 or +-pi/2 for the UR5).
        y_new = _combine(ca, y_rot, sa, z)
        z = _combine(-sa, y_rot, ca, z)
        x, y = x_new, y_new
        origins.append(p)
    rotation = xp.stack([x, y, z], axis=1)
    return origins[1], origins[3], p + tool_length * z, rotation


def _combine(a: float, u, b: float, v):
    """a u + b v for constants a and b, leaving out a term whose constant is 0."""
    if a == 0.0:
        return b * v
    if b == 0.0:
        return a * u
    return a * u + b * v
