"""Evaluation of policies on held-out episodes: rollouts, metrics, reports, rendering."""

from mjx_ur5.evaluation.rollout import Trajectory, rollout, summarize

__all__ = ["Trajectory", "rollout", "summarize"]
