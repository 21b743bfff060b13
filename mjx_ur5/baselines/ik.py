"""Closed-form inverse kinematics of the UR5 over all six joints (after Hawkins 2013).

Derived here from the DH parameters of ``mjx_ur5.kinematics`` (standard DH,
T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)). Three binary choices give up to 8 solutions:

  shoulder pan q1 (2): the wrist-2 origin p05 = p06 - d6 z6 lies at a signed distance d4 from
      the arm's vertical plane, p05 . z1 = d4 with z1 = (sin q1, -cos q1, 0).
  wrist 2 q5 (2): the tool axis z6 makes cos q5 = z6 . z1 with the shoulder-lift axis.
  elbow q3 (2): joints 2-4 are parallel, so the wrist-1 origin solves a planar two-link problem
      in frame 1; q4 then closes the planar angle sum q2 + q3 + q4.
  q6 follows from where z1 falls in the flange frame: (z1 . x6, z1 . y6) = s5 (cos q6, -sin q6).

The baseline's goal is "suction tip at the target, pointing straight down":
``reach_down_solutions``.
"""

from __future__ import annotations

import numpy as np

from mjx_ur5.kinematics import DH_A, DH_ALPHA, DH_D, GRIPPER_LENGTH, dh_transform

_D1, _D4, _D5, _D6 = DH_D[0], DH_D[3], DH_D[4], DH_D[5]
_A2, _A3 = DH_A[1], DH_A[2]
# Below this |sin q5| the wrist is singular (z6 parallel to z1) and q6 is chosen as 0.
_SINGULAR = 1e-10


def wrap_angle(q: np.ndarray) -> np.ndarray:
    """Angles mapped into [-pi, pi)."""
    return (np.asarray(q) + np.pi) % (2.0 * np.pi) - np.pi


def flange_ik(flange_pose: np.ndarray) -> np.ndarray:
    """All joint solutions (k, 6), k <= 8, whose flange (DH frame 6) has pose ``flange_pose``.

    Args:
      flange_pose: (4, 4) homogeneous pose of the flange in the base frame.
    Returns:
      (k, 6) solutions with every angle in [-pi, pi); (0, 6) if the pose is out of reach.
    """
    pose = np.asarray(flange_pose, dtype=np.float64)
    x6, y6, z6, p06 = pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3]
    p05 = p06 - _D6 * z6
    radius = np.hypot(p05[0], p05[1])
    if radius < _D4:
        return np.zeros((0, 6))
    phi = np.arctan2(p05[1], p05[0])
    offset = np.arcsin(_D4 / radius)
    solutions = []
    for q1 in (phi + offset, phi + np.pi - offset):
        z1 = np.array([np.sin(q1), -np.cos(q1), 0.0])
        c5 = np.clip(z6 @ z1, -1.0, 1.0)
        for q5 in (np.arccos(c5), -np.arccos(c5)):
            s5 = np.sin(q5)
            if abs(s5) < _SINGULAR:
                q6 = 0.0
            else:
                q6 = np.arctan2(-(z1 @ y6) / s5, (z1 @ x6) / s5)
            t01 = dh_transform(q1, _D1, 0.0, DH_ALPHA[0])
            t46 = dh_transform(q5, _D5, 0.0, DH_ALPHA[4]) @ dh_transform(q6, _D6, 0.0, DH_ALPHA[5])
            t14 = np.linalg.solve(t01, pose) @ np.linalg.inv(t46)
            # Frame-4 origin is the wrist-1 origin shifted d4 along z1 (= z of frame 1 here).
            px, py = t14[0, 3], t14[1, 3]
            c3 = (px * px + py * py - _A2 * _A2 - _A3 * _A3) / (2.0 * _A2 * _A3)
            if abs(c3) > 1.0 + 1e-12:
                continue
            c3 = np.clip(c3, -1.0, 1.0)
            for q3 in (np.arccos(c3), -np.arccos(c3)):
                q2 = np.arctan2(py, px) - np.arctan2(_A3 * np.sin(q3), _A2 + _A3 * np.cos(q3))
                q234 = np.arctan2(t14[1, 0], t14[0, 0])
                solutions.append([q1, q2, q3, q234 - q2 - q3, q5, q6])
    return wrap_angle(np.array(solutions).reshape(-1, 6))


def tool_ik(tool_pose: np.ndarray, tool_length: float = GRIPPER_LENGTH) -> np.ndarray:
    """All joint solutions (k, 6) putting the tool frame (``tool_length`` past the flange along
    its z axis, as ``forward_kinematics``) at ``tool_pose`` (4, 4)."""
    tool = np.eye(4)
    tool[2, 3] = -tool_length
    return flange_ik(np.asarray(tool_pose, dtype=np.float64) @ tool)


def down_pose(position: np.ndarray, yaw: float) -> np.ndarray:
    """Tool pose (4, 4) at ``position`` (3,) with its z axis straight down and its x axis at
    angle ``yaw`` about the vertical: x = (cos yaw, sin yaw, 0), z = (0, 0, -1)."""
    pose = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    pose[:3, 0] = (c, s, 0.0)
    pose[:3, 1] = (s, -c, 0.0)
    pose[:3, 2] = (0.0, 0.0, -1.0)
    pose[:3, 3] = position
    return pose


def reach_down_solutions(position: np.ndarray, wrist_3: float = 0.0,
                         tool_length: float = GRIPPER_LENGTH) -> np.ndarray:
    """IK solutions (k, 6), k <= 8, for the tip at ``position`` pointing straight down, with
    wrist 3 at ``wrist_3``; angles in [-pi, pi).

    The yaw of a downward tool does not change q1..q5: the pan branches follow from p05, which
    sits straight above the tip; q5 from z6 . z1; and the wrist-1 origin from z4, which is
    normal to both z1 and the vertical. Only q6 depends on yaw, and wrist 3 turns the tool
    about its own axis through the tip. So each of the 8 branches reaches the target pointing
    down with wrist 3 at any angle: the held one (the RL env's) is chosen, since the suction
    cup is symmetric about its axis and a yaw-free goal should not make the wrist spin.
    """
    solutions = tool_ik(down_pose(position, 0.0), tool_length)
    solutions[:, 5] = wrap_angle(wrist_3)
    return solutions


def nearest_equivalent(q: np.ndarray, reference: np.ndarray, low: np.ndarray,
                       high: np.ndarray, same_turn: tuple[int, ...] = ()) -> np.ndarray | None:
    """The joint vector equal to ``q`` modulo 2 pi per joint that lies in [low, high] and is
    closest to ``reference`` joint by joint; None if some joint has no angle in its bounds.

    All arrays (6,). Revolute joints with +-2 pi bounds have two copies of most angles; the one
    nearest the start is what a seeded IK (as MoveIt's) would return. For the joints listed in
    ``same_turn`` the copy must instead lie within pi of the multiple of 2 pi nearest the
    reference: a joint that cannot pass through +-pi (the elbow, whose forearm would fold into
    the upper arm) can never reach a copy on the far side of that line.
    """
    q, reference = np.asarray(q, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    out = np.empty(6)
    for i in range(6):
        lo, hi = low[i], high[i]
        if i in same_turn:
            centre = 2 * np.pi * np.round(reference[i] / (2 * np.pi))
            lo, hi = max(lo, centre - np.pi), min(hi, centre + np.pi)
        # Candidates q + 2 pi k for every k that can land in [lo, hi].
        k = np.arange(np.ceil((lo - q[i]) / (2 * np.pi)), np.floor((hi - q[i]) / (2 * np.pi)) + 1)
        if k.size == 0:
            return None
        candidates = q[i] + 2 * np.pi * k
        out[i] = candidates[np.argmin(np.abs(candidates - reference[i]))]
    return out
