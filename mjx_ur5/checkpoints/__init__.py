"""Orbax checkpoints of a training run: the full training state, the policy, and the config.

Layout: ``RUN_DIR/checkpoints/<env_steps>/{state,policy,config}``. ``state`` is the whole
``TrainState`` (learner, targets, optimisers, replay buffer, normaliser, env states, RNG,
counters) so that ``--resume`` continues exactly; ``policy`` holds only what acting needs
(actor parameters and normaliser) so that evaluation restores little; ``config`` is the
``RunConfig`` JSON that rebuilds the env and the networks.

Once Orbax has finished a step, ``digests.json`` beside the items records the size and
SHA-256 of every file in them (and the run's wall time at the step); restoring verifies the
items it reads against it. A step without that file is accepted as it is.
``restore_newest`` is the one rule by which ``--resume`` and ``eval.py`` choose a checkpoint:
the newest that verifies and restores, each one skipped (an unfinished save among them) named
in one line with its cause.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import jax
import orbax.checkpoint as ocp

from mjx_ur5.config import RunConfig
from mjx_ur5.messages import first_line

CHECKPOINT_DIRNAME = "checkpoints"
ITEMS = ("state", "policy", "config")
DIGESTS = "digests.json"
DIGESTS_KIND = "mjx_ur5.checkpoint_digests"
T = TypeVar("T")


class CheckpointError(ValueError):
    """A checkpoint that is missing, partial, damaged, or not written by mjx_ur5."""


class ResumeRefused(CheckpointError):
    """The request, not the checkpoint, is at fault (e.g. settings that differ from the saved
    run): ``restore_newest`` stops at it instead of trying an older checkpoint."""


class Checkpointer:
    """Saves and restores the checkpoints of one run directory (Orbax CheckpointManager)."""

    def __init__(self, run_dir: str | Path, max_to_keep: int = 3, create: bool = True):
        self.directory = Path(run_dir).resolve() / CHECKPOINT_DIRNAME
        if not create and not self.directory.is_dir():
            raise CheckpointError(f"no checkpoints in {run_dir}: {self.directory} does not exist")
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=ITEMS)
        self._unrecorded: dict[int, dict] = {}  # saved steps whose digests are not written

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, state: Any, policy: Any, config: RunConfig) -> None:
        """Start an asynchronous save of ``step``; ``wait``, ``close`` or the next ``save``
        finishes it and writes its digests."""
        self._finish()
        saving = self.manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(flatten(state)),
            policy=ocp.args.StandardSave(flatten(policy)),
            config=ocp.args.JsonSave(config.to_json()),
        ))
        if saving:  # False: Orbax skips a step at or before its latest
            self._unrecorded[step] = {}

    def annotate(self, step: int, info: dict) -> None:
        """Record ``info`` (JSON values) beside the digests of ``step``, saved by ``save`` and
        not finished yet; a step that was not saved is left alone."""
        if step in self._unrecorded:
            self._unrecorded[step].update(info)

    def wait(self) -> None:
        self._finish()

    def close(self) -> None:
        self._finish()
        self.manager.close()

    def _finish(self) -> None:
        """Wait for Orbax's save in flight, then record the digests of the steps it wrote
        (process 0 of a multi-process run alone writes them)."""
        self.manager.wait_until_finished()
        for step, info in self._unrecorded.items():
            step_dir = self.directory / str(step)
            # not already dropped by max_to_keep
            if step_dir.is_dir() and jax.process_index() == 0:
                write_digests(step_dir, info)
        self._unrecorded.clear()

    def info(self, step: int) -> dict:
        """What ``save`` recorded beside the digests of ``step`` ({} for a step without)."""
        return _read_digests(self.directory / str(step)).get("info", {})

    def restore_state(self, abstract_state: Any, step: int | None = None) -> tuple[Any, int]:
        """The full training state of ``step`` (default: latest) shaped like ``abstract_state``."""
        step = self._step(step)
        step_dir = self.directory / str(step)
        verify(step_dir, ("state", "config"))
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(
                state=ocp.args.StandardRestore(flatten(abstract_state))))
        except (ValueError, KeyError, FileNotFoundError) as err:
            what = _mismatch(step_dir / "state", abstract_state, err)
            raise CheckpointError(f"checkpoint {step_dir} does not match this run's training "
                                  f"state ({what}); was it written with another configuration "
                                  f"or an earlier mjx_ur5?") from err
        except Exception as err:  # noqa: BLE001 (Orbax and TensorStore raise many types)
            _drop_abandoned_reads()
            raise CheckpointError(f"cannot read the state of {step_dir} (damaged or "
                                  f"truncated?): {_orbax_cause(err)}") from err
        return unflatten(abstract_state, restored["state"]), step

    def restore_policy(self, abstract_policy: Any, step: int | None = None) -> Any:
        step = self._step(step)
        step_dir = self.directory / str(step)
        verify(step_dir, ("policy", "config"))
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(
                policy=ocp.args.StandardRestore(flatten(abstract_policy))))
        except (ValueError, KeyError, FileNotFoundError) as err:
            raise CheckpointError(f"checkpoint {step_dir} does not match its own "
                                  f"configuration ({first_line(err)})") from err
        except Exception as err:  # noqa: BLE001 (Orbax and TensorStore raise many types)
            _drop_abandoned_reads()
            raise CheckpointError(f"cannot read the policy of {step_dir} (damaged or "
                                  f"truncated?): {_orbax_cause(err)}") from err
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


def _drop_abandoned_reads() -> None:
    """After a failed restore, Orbax leaves the reads of the other arrays as coroutines that
    fail again when collected; keep their "Exception ignored" dumps (one TensorStore spec
    each) out of stderr. Other unraisable exceptions go to the hook in place before."""
    previous = sys.unraisablehook
    if getattr(previous, "drops_orbax_reads", False):
        return

    def hook(unraisable):
        code = getattr(unraisable.object, "cr_code", None)
        if code is not None and "orbax" in code.co_filename:
            return
        previous(unraisable)

    hook.drops_orbax_reads = True
    sys.unraisablehook = hook


def _orbax_cause(err: BaseException) -> str:
    """The first line of an Orbax or TensorStore error, without the TensorStore spec that
    follows it."""
    return first_line(err, typed=True).split(" See full TensorStore details")[0]


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _item_files(step_dir: Path, items: tuple[str, ...] = ITEMS) -> list[Path]:
    return sorted(p for item in items if (step_dir / item).is_dir()
                  for p in (step_dir / item).rglob("*") if p.is_file())


def write_digests(step_dir: Path, info: dict | None = None) -> Path:
    """Record the size and SHA-256 of every file of ``step_dir``'s items in ``digests.json``
    (written to a temporary file, then renamed over it), with ``info`` beside them."""
    files = {p.relative_to(step_dir).as_posix(): {"bytes": p.stat().st_size,
                                                 "sha256": _sha256(p)}
             for p in _item_files(step_dir)}
    blob = {"kind": DIGESTS_KIND, "version": 1, "files": files, "info": dict(info or {})}
    path = step_dir / DIGESTS
    tmp = step_dir / f".{DIGESTS}.tmp"
    tmp.write_text(json.dumps(blob, indent=1, allow_nan=False))
    os.replace(tmp, path)
    return path


def _read_digests(step_dir: Path) -> dict:
    """``step_dir``'s digests.json ({} when it has none); CheckpointError when unreadable."""
    path = step_dir / DIGESTS
    if not path.is_file():
        return {}
    try:
        blob = json.loads(path.read_text())
        if blob.get("kind") != DIGESTS_KIND or not isinstance(blob.get("files"), dict):
            raise ValueError("not an mjx_ur5 digest file")
    except (OSError, ValueError, AttributeError) as err:
        raise CheckpointError(f"checkpoint {step_dir} has an unreadable {DIGESTS} "
                              f"({first_line(err)})") from err
    return blob


def verify(step_dir: Path, items: tuple[str, ...] = ITEMS) -> None:
    """CheckpointError naming the first of ``items`` that is missing, or a file of them whose
    size or SHA-256 differs from ``digests.json`` (a step without digests passes as it is)."""
    _check_complete(step_dir, items)
    files = _read_digests(step_dir).get("files", {})
    for name, want in files.items():
        if name.split("/", 1)[0] not in items:
            continue
        path = step_dir / name
        if not path.is_file():
            raise CheckpointError(f"checkpoint {step_dir} is partial: {name} is missing")
        size = path.stat().st_size
        if size != want.get("bytes"):
            raise CheckpointError(f"checkpoint {step_dir} is damaged: {name} holds {size:,} "
                                  f"bytes, {want.get('bytes'):,} were written (truncated?)")
        if _sha256(path) != want.get("sha256"):
            raise CheckpointError(f"checkpoint {step_dir} is damaged: {name} does not match "
                                  f"the SHA-256 recorded when it was written")


def step_dirs(run_dir: str | Path) -> list[Path]:
    """The step directories of ``run_dir``'s checkpoints, newest first (Orbax's unfinished
    saves, named ``<step>.orbax-checkpoint-tmp-*``, are not among them)."""
    ckpt_dir = Path(run_dir) / CHECKPOINT_DIRNAME
    if not ckpt_dir.is_dir():
        return []
    return sorted((p for p in ckpt_dir.iterdir() if p.is_dir() and p.name.isdigit()),
                  key=lambda p: -int(p.name))


_UNFINISHED = re.compile(r"(\d+)\.orbax-checkpoint-tmp")
UNFINISHED_CAUSE = ("its save did not finish (the process stopped while writing it, or is "
                    "writing it now)")


def unfinished_saves(run_dir: str | Path) -> dict[int, Path]:
    """{step: directory} of Orbax's unfinished saves in ``run_dir``'s checkpoints (the
    ``<step>.orbax-checkpoint-tmp*`` directories a killed or running save leaves)."""
    ckpt_dir = Path(run_dir) / CHECKPOINT_DIRNAME
    if not ckpt_dir.is_dir():
        return {}
    return {int(m.group(1)): p for p in ckpt_dir.iterdir()
            if p.is_dir() and (m := _UNFINISHED.match(p.name))}


def restore_newest(run_dir: str | Path, restore: Callable[[int], T],
                   log: Callable[[str], None] = print) -> tuple[T, int]:
    """``(restore(step), step)`` for the newest step of ``run_dir`` where ``restore`` succeeds.

    ``restore`` raises CheckpointError for a checkpoint it cannot use (partial, damaged,
    unreadable, foreign); each such step, and each unfinished save newer than the step used,
    is logged in one line with its cause and the next older one is tried, and a fallback is
    logged in one line. ResumeRefused ends the search. CheckpointError, listing every step's
    cause, when no step can be used.
    """
    ckpt_dir = Path(run_dir).resolve() / CHECKPOINT_DIRNAME
    steps = [int(p.name) for p in step_dirs(run_dir)]
    if not steps:
        raise CheckpointError(f"{ckpt_dir} holds no finished checkpoint")
    unfinished = set(unfinished_saves(run_dir)) - set(steps)
    causes = []
    for step in sorted({*steps, *unfinished}, reverse=True):
        if step in unfinished:
            log(f"skipped checkpoint {step}: {UNFINISHED_CAUSE}")
            causes.append(f"{step}: {UNFINISHED_CAUSE}")
            continue
        try:
            value = restore(step)
        except ResumeRefused:
            raise
        except CheckpointError as err:
            cause = " ".join(str(err).split())
            log(f"skipped checkpoint {step}: {cause}")
            causes.append(f"{step}: {cause}")
            continue
        if causes:
            log(f"using checkpoint {step}, the newest good one in {ckpt_dir}")
        return value, step
    raise CheckpointError(f"{ckpt_dir} holds no usable checkpoint ({'; '.join(causes)})")


UNUSABLE_DIRNAME = "unusable_checkpoints"


def set_aside_newer(run_dir: str | Path, step: int) -> list[Path]:
    """Move the step directories and unfinished saves of ``run_dir`` newer than ``step``
    (those ``restore_newest`` skipped) into ``run_dir/unusable_checkpoints/``, so that a run
    resumed from ``step`` writes those steps anew; returns where they went."""
    moved = []
    newer = [*(p for p in step_dirs(run_dir) if int(p.name) > step),
             *(p for s, p in unfinished_saves(run_dir).items() if s > step)]
    for step_dir in newer:
        target = Path(run_dir) / UNUSABLE_DIRNAME / step_dir.name
        n = 1
        while target.exists():
            target, n = target.with_name(f"{step_dir.name}-{n}"), n + 1
        target.parent.mkdir(exist_ok=True)
        step_dir.rename(target)
        moved.append(target)
    return moved


def newest_config(run_dir: str | Path) -> RunConfig:
    """The saved configuration of the newest step of ``run_dir`` whose configuration reads
    (``restore_newest`` reports the steps it skips when it restores)."""
    config, _ = restore_newest(run_dir, lambda step: read_config(
        Path(run_dir) / CHECKPOINT_DIRNAME / str(step)), log=lambda _: None)
    return config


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
