"""The policy of a checkpoint, rebuilt from the configuration saved beside it."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import jax

from mjx_ur5.checkpoints import (
    CHECKPOINT_DIRNAME,
    Checkpointer,
    CheckpointError,
    locate,
    read_config,
    restore_newest,
)
from mjx_ur5.config import RunConfig
from mjx_ur5.env.reach import observation_size
from mjx_ur5.learner import Normalizer, init_learner
from mjx_ur5.messages import first_line


@dataclasses.dataclass(frozen=True)
class CheckpointPolicy:
    """A restored policy: what acting needs, the run's configuration, and where it came from."""

    config: RunConfig
    run_dir: Path
    step: int           # env steps of training at the checkpoint
    actor_params: dict
    normalizer: Normalizer

    @property
    def path(self) -> Path:
        """The checkpoint's step directory."""
        return self.run_dir / CHECKPOINT_DIRNAME / str(self.step)

    @property
    def algo(self) -> str:
        return self.config.learner.algo


def policy_shapes(cfg: RunConfig) -> dict:
    """Shapes of the checkpoint's ``policy`` item for ``cfg``, placed on the default device.

    The placement is explicit so that a checkpoint written on one backend restores on another.
    """
    action_size = len(cfg.env.actuated_joints)
    obs_size = observation_size(cfg.env)

    def build(key):
        return {"actor_params": init_learner(key, cfg.learner, obs_size, action_size).actor_params,
                "normalizer": Normalizer.create(obs_size, cfg.train.normalize_observations)}

    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=device),
                        jax.eval_shape(build, jax.random.PRNGKey(0)))


def load_policy(path: str | Path, log: Callable[[str], None] = print) -> CheckpointPolicy:
    """Restore the policy of ``path``: a run directory or its ``checkpoints/`` folder (the
    newest checkpoint that verifies and restores, ``restore_newest``'s rule, logging each one
    skipped), or one step directory (that checkpoint only).

    Raises ``CheckpointError`` with a one-line reason when no such checkpoint is usable
    (missing, partial, damaged, foreign, or written for other networks).
    """
    run_dir, step = locate(path)
    if Path(path).resolve() == run_dir / CHECKPOINT_DIRNAME / str(step):
        return _restore(run_dir, step)
    policy, _ = restore_newest(run_dir, lambda s: _restore(run_dir, s), log)
    return policy


def _restore(run_dir: Path, step: int) -> CheckpointPolicy:
    step_dir = run_dir / CHECKPOINT_DIRNAME / str(step)
    cfg = read_config(step_dir)
    try:
        shapes = policy_shapes(cfg)
    except ValueError as err:  # a config that parses but cannot build networks
        raise CheckpointError(f"the configuration saved in {step_dir} is unusable: "
                              f"{err}") from err
    checkpointer = Checkpointer(run_dir, create=False)
    try:
        restored = checkpointer.restore_policy(shapes, step)
    except CheckpointError:
        raise
    except Exception as err:  # Orbax raises many types for foreign or torn checkpoints
        raise CheckpointError(f"cannot restore the policy of {step_dir}: "
                              f"{first_line(err, typed=True)}") from err
    finally:
        # An unclosed manager's background threads fail noisily at interpreter exit.
        checkpointer.close()
    return CheckpointPolicy(config=cfg, run_dir=run_dir, step=step,
                            actor_params=restored["actor_params"],
                            normalizer=restored["normalizer"])
