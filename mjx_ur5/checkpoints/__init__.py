"""Orbax checkpoints of a training run: the full training state, the policy, and the config.

Layout: ``RUN_DIR/checkpoints/<env_steps>/{state,policy,config}``. ``state`` is the whole
``TrainState`` (learner, targets, optimisers, replay buffer, normaliser, env states, RNG,
counters) so that ``--resume`` continues exactly; ``policy`` holds only what acting needs
(actor parameters and normaliser) so that evaluation restores little; ``config`` is the
``RunConfig`` JSON that rebuilds the env and the networks.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from mjx_ur5.config import RunConfig
from mjx_ur5.messages import first_line

CHECKPOINT_DIRNAME = "checkpoints"
ITEMS = ("state", "policy", "config")


class CheckpointError(ValueError):
    """A checkpoint that is missing, partial, or not written by mjx_ur5."""


class Checkpointer:
    """Saves and restores the checkpoints of one run directory (Orbax CheckpointManager)."""

    def __init__(self, run_dir: str | Path, max_to_keep: int = 3, create: bool = True):
        self.directory = Path(run_dir).resolve() / CHECKPOINT_DIRNAME
        if not create and not self.directory.is_dir():
            raise CheckpointError(f"no checkpoints in {run_dir}: {self.directory} does not exist")
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=ITEMS)

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, state: Any, policy: Any, config: RunConfig) -> None:
        """Start an asynchronous save of ``step``; ``wait`` or ``close`` finishes it."""
        self.manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(flatten(state)),
            policy=ocp.args.StandardSave(flatten(policy)),
            config=ocp.args.JsonSave(config.to_json()),
        ))

    def wait(self) -> None:
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.wait_until_finished()
        self.manager.close()

    def restore_state(self, abstract_state: Any, step: int | None = None) -> tuple[Any, int]:
        """The full training state of ``step`` (default: latest) shaped like ``abstract_state``."""
        step = self._step(step)
        _check_complete(self.directory / str(step), ("state", "config"))
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(
                state=ocp.args.StandardRestore(flatten(abstract_state))))
        except (ValueError, KeyError, FileNotFoundError) as err:
            what = _mismatch(self.directory / str(step) / "state", abstract_state, err)
            raise CheckpointError(f"checkpoint {self.directory / str(step)} does not match "
                                  f"this run's training state ({what}); was it written with "
                                  f"another configuration or an earlier mjx_ur5?") from err
        return unflatten(abstract_state, restored["state"]), step

    def restore_policy(self, abstract_policy: Any, step: int | None = None) -> Any:
        step = self._step(step)
        _check_complete(self.directory / str(step), ("policy", "config"))
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(
                policy=ocp.args.StandardRestore(flatten(abstract_policy))))
        except (ValueError, KeyError, FileNotFoundError) as err:
            raise CheckpointError(f"checkpoint {self.directory / str(step)} does not match "
                                  f"its own configuration ({first_line(err)})") from err
        return unflatten(abstract_policy, restored["policy"])

    def _step(self, step: int | None) -> int:
        steps = self.manager.all_steps()
        if not steps:
            raise CheckpointError(f"{self.directory} holds no finished checkpoint")
        if step is None:
            return max(steps)
        if step not in steps:
            raise CheckpointError(f"no checkpoint at step {step} in {self.directory}; "
                                  f"available: {sorted(steps)}")
        return step


def _check_complete(step_dir: Path, items: tuple[str, ...]) -> None:
    missing = [item for item in items if not (step_dir / item).exists()]
    if missing:
        raise CheckpointError(f"checkpoint {step_dir} is partial: missing {missing}")


def read_config(step_dir: Path) -> RunConfig:
    """The RunConfig saved in one checkpoint step directory."""
    path = step_dir / "config" / "metadata"
    if not path.is_file():
        candidates = list((step_dir / "config").glob("*")) if (step_dir / "config").is_dir() \
            else []
        files = [c for c in candidates if c.is_file()]
        if not files:
            raise CheckpointError(f"checkpoint {step_dir} has no saved configuration; it was "
                                  f"not written by mjx_ur5 or is partial")
        path = files[0]
    try:
        blob = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f"cannot read the configuration of {step_dir}: {err}") from err
    try:
        return RunConfig.from_json(blob)
    except (ValueError, TypeError, KeyError) as err:
        raise CheckpointError(f"{step_dir}: {err}") from err


def locate(path: str | Path) -> tuple[Path, int]:
    """Resolve a run directory, its checkpoints directory, or one step directory.

    Returns (run_dir, step); a directory means its latest finished checkpoint.
    """
    path = Path(path).resolve()
    if not path.exists():
        raise CheckpointError(f"checkpoint path {path} does not exist")
    if path.is_dir() and path.name.isdigit() and path.parent.name == CHECKPOINT_DIRNAME:
        return path.parent.parent, int(path.name)
    if path.name == CHECKPOINT_DIRNAME:
        path = path.parent
    ckpt_dir = path / CHECKPOINT_DIRNAME
    if not ckpt_dir.is_dir():
        raise CheckpointError(f"{path} is not an mjx_ur5 run directory (no {CHECKPOINT_DIRNAME}/"
                              f" inside); pass a run directory or a checkpoint step directory")
    # A step folder without all its items is an unfinished or damaged save: fall back to the
    # newest complete one, and name what is missing when none is complete.
    folders = sorted((p for p in ckpt_dir.iterdir() if p.is_dir() and p.name.isdigit()),
                     key=lambda p: int(p.name))
    complete = [p for p in folders if all((p / item).exists() for item in ITEMS)]
    if complete:
        return path, int(complete[-1].name)
    if folders:
        if not (folders[-1] / "config").exists():
            raise CheckpointError(f"checkpoint {folders[-1]} has no saved configuration; it was "
                                  f"not written by mjx_ur5 or is partial")
        _check_complete(folders[-1], ITEMS)
    raise CheckpointError(f"{ckpt_dir} holds no finished checkpoint")


def flatten(tree: Any) -> dict[str, Any]:
    """{path: leaf} of the non-empty leaves of ``tree``.

    Orbax refuses zero-size arrays, and MJX's Data has several (e.g. ``act`` of a model
    without activations); they carry no information and are rebuilt from the template.
    """
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(path): leaf for path, leaf in leaves
            if getattr(leaf, "size", 1) > 0}


def unflatten(template: Any, flat: dict[str, Any]) -> Any:
    """Inverse of ``flatten`` with the structure (and empty leaves) of ``template``."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for path, leaf in leaves:
        key = jax.tree_util.keystr(path)
        if getattr(leaf, "size", 1) == 0:
            out.append(jax.numpy.zeros(leaf.shape, leaf.dtype))
        elif key in flat:
            out.append(flat[key])
        else:
            raise CheckpointError(f"checkpoint lacks {key}: it was written for another "
                                  f"configuration")
    return jax.tree_util.tree_unflatten(treedef, out)


def abstract(tree: Any) -> Any:
    """ShapeDtypeStructs of ``tree`` (for restoring into that shape)."""
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


def _mismatch(item_dir: Path, template: Any, err: Exception) -> str:
    """Which top-level fields the saved tree lacks or has beyond ``template``; Orbax's first
    line when the trees have the same entries (a shape or dtype differs) or cannot be read."""
    try:
        saved = set(ocp.StandardCheckpointer().metadata(item_dir).item_metadata.tree)
    except Exception:  # noqa: BLE001 (unreadable metadata: fall back to Orbax's message)
        return first_line(err)
    wanted = set(flatten(template))

    def fields(keys: set[str]) -> str:
        return ", ".join(sorted({re.match(r"\.?(?:\[')?([^.\['\]]+)", key).group(1)
                                 for key in keys}))

    parts = [f"it lacks {fields(wanted - saved)}" if wanted - saved else "",
             f"it has {fields(saved - wanted)} beyond this run's" if saved - wanted else ""]
    return "; ".join(part for part in parts if part) or first_line(err)
