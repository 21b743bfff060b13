"""Checkpoints without training: round trips of small trees, and every way a checkpoint can be
missing, partial or foreign, each giving a CheckpointError that says what is wrong.

The run-level refusals (an existing run without --resume, a resume with other settings) are
checked here on a fabricated run directory: train() must refuse before it builds anything.
A round trip of a real training state lives in test_training.py.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_ur5.checkpoints import (
    Checkpointer,
    CheckpointError,
    abstract,
    flatten,
    locate,
    read_config,
    unflatten,
)
from mjx_ur5.config import CONFIG_KIND, RunConfig, TrainConfig
from mjx_ur5.env import EnvConfig
from mjx_ur5.learner.agent import LearnerConfig
from mjx_ur5.training.main import main
from mjx_ur5.training.run import train

CFG = RunConfig(env=EnvConfig(episode_length=7),
                learner=LearnerConfig(algo="td3", actor_hidden=(16, 8), critic_hidden=(16,)),
                train=TrainConfig(num_envs=4, total_env_steps=256, steps_per_iteration=4,
                                  learning_starts=16, batch_size=16, buffer_size=2000,
                                  progress=False))


def _state(scale: float = 1.0) -> dict:
    """A small stand-in for a TrainState: nested, mixed dtypes, a key, an empty leaf."""
    return {"learner": {"w": scale * jnp.arange(6.0).reshape(2, 3), "updates": jnp.array(7)},
            "rng": jax.random.PRNGKey(3), "empty": jnp.zeros((0, 3)),
            "steps": jnp.array(scale * 10, jnp.int32)}


def _policy(scale: float = 1.0) -> dict:
    return {"actor": scale * jnp.ones(3)}


def _equal(a, b) -> None:
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _fabricate(run_dir: Path, steps=(16, 32), cfg: RunConfig = CFG) -> Path:
    """A run directory holding checkpoints of the stand-in state, a config and a metrics file."""
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, run_dir=str(run_dir)))
    checkpointer = Checkpointer(run_dir, max_to_keep=5)
    for step in steps:
        checkpointer.save(step, _state(step), _policy(step), cfg)
    checkpointer.close()
    (run_dir / "config.json").write_text(cfg.dumps())
    (run_dir / "metrics.csv").write_text("env_steps,updates\n16,4\n32,8\n")
    return run_dir


def _digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


# --- round trips ---------------------------------------------------------------------------
def test_flatten_unflatten_rebuilds_empty_leaves():
    state = _state()
    flat = flatten(state)
    assert "['empty']" not in flat and len(flat) == len(jax.tree.leaves(state)) - 1
    _equal(unflatten(state, flat), state)
    del flat["['learner']['w']"]
    with pytest.raises(CheckpointError, match=r"lacks \['learner'\]\['w'\]"):
        unflatten(state, flat)


def test_save_restore_round_trip_is_bit_identical(tmp_path):
    _fabricate(tmp_path, steps=(16, 32))
    checkpointer = Checkpointer(tmp_path, create=False)
    assert checkpointer.latest_step() == 32
    state, step = checkpointer.restore_state(abstract(_state()))
    assert step == 32
    _equal(state, _state(32))
    state, step = checkpointer.restore_state(abstract(_state()), step=16)
    _equal(state, _state(16))
    _equal(checkpointer.restore_policy(abstract(_policy())), _policy(32))
    checkpointer.close()
    assert read_config(tmp_path / "checkpoints" / "32").learner == CFG.learner
    assert locate(tmp_path) == (tmp_path.resolve(), 32)
    assert locate(tmp_path / "checkpoints") == (tmp_path.resolve(), 32)
    assert locate(tmp_path / "checkpoints" / "16") == (tmp_path.resolve(), 16)


def test_only_the_newest_checkpoints_are_kept(tmp_path):
    checkpointer = Checkpointer(tmp_path, max_to_keep=2)
    for step in (1, 2, 3, 4):
        checkpointer.save(step, _state(step), _policy(step), CFG)
    checkpointer.close()
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["3", "4"]


def test_run_config_json_round_trip():
    blob = json.loads(CFG.dumps())
    assert blob["kind"] == CONFIG_KIND
    assert RunConfig.from_json(blob) == CFG  # tuples come back as tuples


# --- missing, partial, foreign -------------------------------------------------------------
def test_missing_checkpoints_are_reported(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        locate(tmp_path / "nowhere")
    with pytest.raises(CheckpointError, match="is not an mjx_ur5 run directory"):
        locate(tmp_path)
    with pytest.raises(CheckpointError, match="no checkpoints in"):
        Checkpointer(tmp_path, create=False)
    (tmp_path / "checkpoints").mkdir()
    with pytest.raises(CheckpointError, match="holds no finished checkpoint"):
        locate(tmp_path)
    with pytest.raises(CheckpointError, match="holds no finished checkpoint"):
        Checkpointer(tmp_path, create=False).restore_state(abstract(_state()))


def test_unknown_step_lists_the_available_ones(tmp_path):
    checkpointer = Checkpointer(_fabricate(tmp_path), create=False)
    with pytest.raises(CheckpointError, match=r"no checkpoint at step 99 .*available: \[16, 32\]"):
        checkpointer.restore_state(abstract(_state()), step=99)


def test_partial_step_directory_is_reported(tmp_path):
    _fabricate(tmp_path)
    shutil.rmtree(tmp_path / "checkpoints" / "32" / "state")
    checkpointer = Checkpointer(tmp_path, create=False)
    with pytest.raises(CheckpointError, match=r"32 is partial: missing \['state'\]"):
        checkpointer.restore_state(abstract(_state()))
    _equal(checkpointer.restore_policy(abstract(_policy())), _policy(32))  # policy is intact
    shutil.rmtree(tmp_path / "checkpoints" / "32" / "config")
    with pytest.raises(CheckpointError, match="has no saved configuration"):
        read_config(tmp_path / "checkpoints" / "32")


@pytest.mark.parametrize("blob, message", [
    ({"kind": "someone.else", "version": 1}, "not an mjx_ur5 run configuration"),
    ("not json at all {", "cannot read the configuration"),
    (None, "version 99 is not supported"),
])
def test_foreign_configuration_is_refused(tmp_path, blob, message):
    _fabricate(tmp_path)
    path = tmp_path / "checkpoints" / "32" / "config" / "metadata"
    if blob is None:
        blob = dict(json.loads(path.read_text()), version=99)
    path.write_text(blob if isinstance(blob, str) else json.dumps(blob))
    with pytest.raises(CheckpointError, match=message):
        read_config(tmp_path / "checkpoints" / "32")
    resume = dataclasses.replace(CFG, train=dataclasses.replace(
        CFG.train, run_dir=str(tmp_path), resume=True))
    with pytest.raises(CheckpointError, match=message):
        train(resume)


def test_state_of_another_shape_is_refused(tmp_path):
    # One leaf only: Orbax would abandon the reads of the other leaves when one fails, and
    # their coroutines would warn at interpreter exit.
    checkpointer = Checkpointer(tmp_path)
    checkpointer.save(1, {"w": jnp.zeros((2, 3))}, _policy(), CFG)
    checkpointer.wait()
    with pytest.raises(CheckpointError, match="does not match this run's training state"):
        checkpointer.restore_state(abstract({"w": jnp.zeros((2, 4))}))
    with pytest.raises(CheckpointError, match="does not match"):
        checkpointer.restore_state(abstract({"w": jnp.zeros((2, 3)), "extra": jnp.zeros(2)}))
    # A state saved before TrainState had policy_params: one line that says so, not Orbax's
    # dump of every leaf.
    with pytest.raises(CheckpointError, match="lacks policy_params.*earlier mjx_ur5") as err:
        checkpointer.restore_state(abstract({"w": jnp.zeros((2, 3)),
                                             "policy_params": {"b": jnp.zeros(2)}}))
    assert "\n" not in str(err.value)
    checkpointer.close()


# --- run-level refusals --------------------------------------------------------------------
def test_new_run_in_an_existing_run_dir_is_refused_untouched(tmp_path):
    run_dir = _fabricate(tmp_path / "run")
    before = _digest(run_dir)
    fresh = dataclasses.replace(CFG, train=dataclasses.replace(CFG.train, run_dir=str(run_dir)))
    with pytest.raises(CheckpointError, match="already holds a run; pass --resume"):
        train(fresh)
    assert _digest(run_dir) == before


@pytest.mark.parametrize("part, change, named", [
    ("learner", {"critic_lr": 1e-3}, "learner settings ['critic_lr']"),
    ("learner", {"algo": "ddpg"}, "learner settings ['algo']"),
    ("train", {"batch_size": 32, "seed": 5}, "train settings ['seed', 'batch_size']"),
    ("env", {"episode_length": 9}, "env settings ['episode_length']"),
])
def test_resume_with_changed_settings_is_refused_untouched(tmp_path, part, change, named):
    run_dir = _fabricate(tmp_path / "run")
    before = _digest(run_dir)
    changed = dataclasses.replace(CFG, **{part: dataclasses.replace(getattr(CFG, part),
                                                                    **change)})
    changed = dataclasses.replace(changed, train=dataclasses.replace(
        changed.train, run_dir=str(run_dir), resume=True, total_env_steps=512))
    with pytest.raises(CheckpointError, match="cannot resume: " + named.replace("[", r"\[")):
        train(changed)
    assert _digest(run_dir) == before


def test_cli_resume_of_a_foreign_directory_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--resume", "--run-dir", str(tmp_path)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "is not an mjx_ur5 run directory" in err and "Traceback" not in err
