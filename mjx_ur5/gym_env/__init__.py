"""Gymnasium interfaces to the reach task.

  reach.py   ``UR5ReachEnv``: one env on C MuJoCo (``mujoco`` and numpy), the MJX env's scene,
             servos, observation, reward, termination and truncation; registered as
             ``mjx_ur5/UR5Reach-v0`` when ``mjx_ur5`` is imported
  vector.py  ``UR5ReachVectorEnv``: a ``gymnasium.vector.VectorEnv`` over the batched MJX env
             (``AutoResetVmap``), numpy arrays in and out

The submodules import gymnasium; this package itself imports nothing heavy.
"""

ENV_ID = "mjx_ur5/UR5Reach-v0"


def register() -> bool:
    """Register ``mjx_ur5/UR5Reach-v0`` with Gymnasium (entry points by name, so nothing is
    imported until ``gymnasium.make``); False when Gymnasium is not installed."""
    try:
        import gymnasium
    except ImportError:
        return False
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="mjx_ur5.gym_env.reach:UR5ReachEnv",
                           vector_entry_point="mjx_ur5.gym_env.vector:UR5ReachVectorEnv",
                           disable_env_checker=False)
    return True
