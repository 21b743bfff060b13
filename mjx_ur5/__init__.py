"""mjx_ur5: massively parallel DDPG/TD3 path planning for a UR5 arm on MuJoCo MJX.

Layout (one folder per part):
  env/          the UR5 reach environment on MJX (Brax interface), targets, wrappers
  learner/      Flax networks, DDPG and TD3 losses and updates, replay buffer, normaliser
  config.py     the run configuration (env + learner + train), presets, backend defaults
  training/     the fused jit'd training loop, run directory, logging, plots
  checkpoints/  Orbax save / restore of the whole training state and its config
  evaluation/   batched evaluation of a checkpoint, metrics, reports, rendering
  baselines/    the OMPL planning baseline swept over the same targets
  gym_env/      Gymnasium envs: the task on C MuJoCo (``mjx_ur5/UR5Reach-v0``), a vector env
  deploy/       the exported policy (ONNX, plain arrays) run with numpy or onnxruntime
  export.py, sim2sim.py   ``python -m mjx_ur5.export`` / ``python -m mjx_ur5.sim2sim``
"""

from mjx_ur5._xla import configure_xla, import_mjx_quietly

configure_xla()
import_mjx_quietly()

from mjx_ur5.env import EnvConfig, UR5Reach, make_env  # noqa: E402
from mjx_ur5.gym_env import register as _register_gym  # noqa: E402

_register_gym()  # gymnasium.make("mjx_ur5/UR5Reach-v0"); entry points by name, imports nothing

__all__ = ["EnvConfig", "UR5Reach", "make_env"]
