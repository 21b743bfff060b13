"""The no-planning baseline: command the tool-down IK pose at once and let the servos go.

Without a planner, a user sends the arm the joint angles of the goal pose and lets its
servos move there. This baseline does that in the RL env itself, as a deterministic actor
for ``evaluation.evaluate``: from its first step it outputs, in the env's 'absolute' action
mode, the tool-down IK pose that the env's reset checks clear (``UR5Reach.tool_down_goal``);
the env's rate limit then moves every joint towards it at up to ``max_joint_speed``. It
needs no training and no search, and it shows how many of a scene's episodes need planning
at all: on its misses a straight servo move would run into an obstacle or the table.
"""

from __future__ import annotations

import jax

from mjx_ur5.env.config import EnvConfig
from mjx_ur5.env.reach import OBS_SLICES, UR5Reach

NAME = "direct move (no planning)"


def direct_actor(env: UR5Reach):
    """(act, params) of the direct move on ``env``: act(params, obs (..., obs_size)) gives
    the absolute action (..., 4) of the goal's tool-down IK pose, read from the observation
    (elbow position plus elbow-to-goal)."""
    cfg = env.cfg
    if cfg.action_mode != "absolute":
        raise ValueError("the direct move commands joint angles: it needs "
                         f"action_mode 'absolute', not {cfg.action_mode!r}")
    if tuple(cfg.actuated_joints) != EnvConfig().actuated_joints:
        raise ValueError("the direct move's IK drives the default four actuated joints "
                         f"{EnvConfig().actuated_joints}, not {tuple(cfg.actuated_joints)}")
    joints = len(cfg.actuated_joints)

    def act(params, obs):
        del params
        goal = obs[..., OBS_SLICES["elbow_position"]] + obs[..., OBS_SLICES["elbow_to_goal"]]
        q, _ = jax.vmap(env.tool_down_goal)(goal.reshape(-1, 3))
        action = cfg.absolute_action(q[:, :joints])
        return action.reshape(*obs.shape[:-1], joints)

    return act, {}
