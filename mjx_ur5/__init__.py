"""mjx_ur5: massively parallel DDPG/TD3 path planning for a UR5 arm on MuJoCo MJX.

Layout (one folder per part):
  env/          the UR5 reach environment on MJX (Brax interface), targets, wrappers
  learner/      Flax networks, DDPG and TD3 losses and updates, replay buffer, normaliser
  config.py     the run configuration (env + learner + train), presets, backend defaults
  training/     the fused jit'd training loop, run directory, logging, plots
  checkpoints/  Orbax save / restore of the whole training state and its config
  evaluation/   batched evaluation of a checkpoint, metrics, reports, rendering
  baselines/    the OMPL planning baseline swept over the same targets
"""

from mjx_ur5._xla import configure_xla, import_mjx_quietly

configure_xla()
import_mjx_quietly()

from mjx_ur5.env import EnvConfig, UR5Reach, make_env  # noqa: E402

__all__ = ["EnvConfig", "UR5Reach", "make_env"]
