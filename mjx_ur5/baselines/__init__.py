"""The planning baselines: OMPL (the paper's "standard path planning method", rebuilt here)
and the direct move without planning.

  direct.py      the tool-down IK pose commanded at once, as an actor for ``evaluate``

  ik.py          closed-form UR5 inverse kinematics (8 solutions), the reach-down goal
  collision.py   C MuJoCo collision checking of joint configurations on the task scene,
                 with an episode's obstacles placed (obstacle scenes)
  planner.py     OMPL joint-space planning (RRTConnect and the other bound planners)
  execute.py     time parameterisation and execution on the RL env's physics model, with
                 a dense collision re-check at every physics substep
                 (scored by ``evaluation.metrics``, as the learned policy is)
  pipeline.py    one held-out episode end to end, with its failure cause
  ompl_sweep.py  planners x time limits over a held-out set: `python -m ...ompl_sweep`
"""
