"""Evaluation of policies on held-out episodes: rollouts, metrics, reports, rendering.

  rollout.py   batched deterministic rollouts that record every step (``Trajectory``)
  metrics.py   per-episode metrics and aggregates, pure numpy (success intervals, jerk, limits)
  policy.py    restore a checkpoint's policy and configuration
  evaluate.py  one rollout of a policy on a held-out target set, timed, with its metrics
  report.py    the JSON report, the terminal summary, Table 1 against the OMPL sweep
  render.py    PNG filmstrips and a GIF of episodes, drawn off-screen with MuJoCo
  main.py      the ``eval.py`` command line
"""

from mjx_ur5.evaluation.rollout import Trajectory, rollout, summarize

__all__ = ["Trajectory", "rollout", "summarize"]
