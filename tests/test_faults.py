"""Fault injection: damaged, truncated, partial and foreign checkpoints, SIGINT / SIGTERM
sent to a tiny ``train.py`` mid-run, and SIGKILL while it writes a checkpoint.

Every case asserts the exit status, the one-line message, no traceback, and that no earlier
good checkpoint, metrics row or summary was lost. One uninterrupted run (``base``) is the
reference: a run stopped by SIGTERM and resumed, and a run resumed past a damaged checkpoint,
end with its final training state bit for bit. The runs use test_training's flags and the
same persistent XLA cache path, so that a session running both modules compiles once.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest
from test_training import FLAGS, PER_ITER

from mjx_ur5.checkpoints import DIGESTS, UNUSABLE_DIRNAME, Checkpointer, read_config
from mjx_ur5.env import make_env
from mjx_ur5.evaluation.policy import load_policy
from mjx_ur5.training.loop import plan_train_state
from mjx_ur5.training.main import main

REPO = Path(__file__).resolve().parents[1]
TOTAL = 1024  # 64 iterations: time enough to land a signal mid-run
RUN_FLAGS = [*FLAGS, "--total-env-steps", str(TOTAL), "--keep-checkpoints", "20"]
STOP_LINE = (r"stopped by (SIGINT|SIGTERM) at ([\d,]+) env steps; resume with: python "
             r"train\.py --run-dir \S+ --resume")


# --- helpers -------------------------------------------------------------------------------
def _env(cache: Path) -> dict[str, str]:
    return dict(os.environ, JAX_PLATFORMS="cpu", MJX_UR5_COMPILE_CACHE=str(cache),
                PYTHONUNBUFFERED="1")


def _train(cache: Path, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "train.py", *args], cwd=REPO, env=_env(cache),
                          capture_output=True, text=True, timeout=timeout)


def _steps(run_dir: Path) -> list[int]:
    return sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def _digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def _strict_json(path: Path) -> dict:
    def refuse(constant):
        raise AssertionError(f"{path} holds {constant}: not strict JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


def _largest_file(directory: Path) -> Path:
    return max((p for p in directory.rglob("*") if p.is_file() and p.name != DIGESTS),
               key=lambda p: p.stat().st_size)


def _flip_bits(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _copy(run_dir: Path, to: Path) -> Path:
    shutil.copytree(run_dir, to)
    return to


def _tree_equal(a, b) -> None:
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _interrupt(cache: Path, run_dir: Path, sig: int, seed: int, again: bool = False):
    """``train.py RUN_FLAGS`` sent ``sig`` at a random moment after its first iteration (and,
    with ``again``, a second SIGINT once it acknowledged the first)."""
    proc = subprocess.Popen([sys.executable, "train.py", *RUN_FLAGS, "--run-dir", str(run_dir)],
                            cwd=REPO, env=_env(cache), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    out = []
    deadline = time.time() + 600
    for line in proc.stdout:
        out.append(line)
        if line.startswith("first iteration") or time.time() > deadline:
            break
    time.sleep(random.Random(seed).uniform(0.0, 0.3))
    proc.send_signal(sig)
    if again:
        for line in proc.stdout:
            out.append(line)
            if line.startswith("SIGINT: finishing"):
                break
        try:
            proc.send_signal(signal.SIGINT)
        except ProcessLookupError:
            pass
    rest, _ = proc.communicate(timeout=600)
    return SimpleNamespace(returncode=proc.returncode, output="".join(out) + rest,
                           run_dir=run_dir)


# A persistent XLA cache (conftest's `xla_cache`), shared with test_training and subprocesses.
pytestmark = pytest.mark.usefixtures("xla_cache")


# --- fixtures ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def base(tmp_path_factory, xla_cache):
    """An uninterrupted run of TOTAL env steps, checkpointed every 128."""
    run_dir = tmp_path_factory.mktemp("base") / "run"
    proc = _train(xla_cache, *RUN_FLAGS, "--run-dir", str(run_dir))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _steps(run_dir) == list(range(128, TOTAL + 1, 128))
    return run_dir


@pytest.fixture(scope="module")
def template(base):
    """The abstract TrainState of the runs, to restore their checkpoints into."""
    cfg = read_config(base / "checkpoints" / str(TOTAL))
    return plan_train_state(make_env(cfg.env), cfg)[0]


@pytest.fixture(scope="module")
def terminated(tmp_path_factory, xla_cache):
    """A run sent SIGTERM mid-run, with copies of what it left, then resumed."""
    root = tmp_path_factory.mktemp("sigterm")
    stopped = _interrupt(xla_cache, root / "run", signal.SIGTERM, seed=1)
    assert stopped.returncode == 128 + signal.SIGTERM, stopped.output[-3000:]
    left = _copy(stopped.run_dir, root / "as_stopped")
    resumed = _train(xla_cache, "--run-dir", str(stopped.run_dir), "--resume")
    return SimpleNamespace(stopped=stopped, left=left, resumed=resumed,
                           run_dir=stopped.run_dir)


def _final_state(run_dir: Path, template, step: int = TOTAL):
    checkpointer = Checkpointer(run_dir, create=False)
    try:
        return checkpointer.restore_state(template, step)[0]
    finally:
        checkpointer.close()


# --- signals -------------------------------------------------------------------------------
def test_sigterm_stops_cleanly_with_a_checkpoint_and_one_line(terminated):
    stopped, left = terminated.stopped, terminated.left
    lines = stopped.output.strip().splitlines()
    match = re.fullmatch(STOP_LINE, lines[-1])
    assert match and match.group(1) == "SIGTERM", stopped.output[-3000:]
    assert "Traceback" not in stopped.output
    step = int(match.group(2).replace(",", ""))
    assert 0 < step < TOTAL and step % PER_ITER == 0
    assert _steps(left)[-1] == step
    assert _steps(left) == [*range(128, step, 128), step]  # every earlier checkpoint kept
    assert (left / "checkpoints" / str(step) / DIGESTS).is_file()
    summary = _strict_json(left / "summary.json")
    assert summary["stopped_by"] == "SIGTERM" and summary["env_steps"] == step
    assert [int(r["env_steps"]) for r in _rows(left)] == list(range(PER_ITER, step + 1,
                                                                    PER_ITER))
    assert (left / "reward.png").is_file()


def test_resume_after_sigterm_ends_as_the_uninterrupted_run(terminated, base, template):
    resumed, run_dir = terminated.resumed, terminated.run_dir
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "Traceback" not in resumed.stderr
    _tree_equal(_final_state(run_dir, template), _final_state(base, template))
    # One timeline: rows up to the stop are kept as they were, none is written twice, and
    # the wall time goes on from the stop's.
    stopped_rows = _rows(terminated.left)
    rows = _rows(run_dir)
    assert rows[:len(stopped_rows)] == stopped_rows
    assert [int(r["env_steps"]) for r in rows] == list(range(PER_ITER, TOTAL + 1, PER_ITER))
    walls = [float(r["wall_seconds"]) for r in rows]
    assert walls == sorted(walls)
    before = _strict_json(terminated.left / "summary.json")["wall_seconds"]
    after = _strict_json(run_dir / "summary.json")
    assert after["wall_seconds"] > before and after["stopped_by"] == "budget"


def test_sigint_stops_cleanly_with_a_checkpoint_and_one_line(tmp_path, xla_cache):
    stopped = _interrupt(xla_cache, tmp_path / "run", signal.SIGINT, seed=2)
    assert stopped.returncode == 128 + signal.SIGINT, stopped.output[-3000:]
    assert "Traceback" not in stopped.output and "KeyboardInterrupt" not in stopped.output
    match = re.fullmatch(STOP_LINE, stopped.output.strip().splitlines()[-1])
    assert match and match.group(1) == "SIGINT", stopped.output[-3000:]
    step = int(match.group(2).replace(",", ""))
    assert _steps(stopped.run_dir)[-1] == step
    assert _strict_json(stopped.run_dir / "summary.json")["stopped_by"] == "SIGINT"


def test_second_sigint_stops_at_once_without_traceback(tmp_path, xla_cache):
    stopped = _interrupt(xla_cache, tmp_path / "run", signal.SIGINT, seed=3, again=True)
    assert stopped.returncode == 128 + signal.SIGINT, stopped.output[-3000:]
    assert "Traceback" not in stopped.output and "KeyboardInterrupt" not in stopped.output
    assert "SIGINT: finishing" in stopped.output
    # Whatever it finished before the second signal is whole: every checkpoint verifies.
    for step in _steps(stopped.run_dir):
        load_policy(stopped.run_dir / "checkpoints" / str(step))


# --- damaged, partial and foreign checkpoints ----------------------------------------------
def _damage(run_dir: Path, how: str, step: int = TOTAL, item: str = "policy") -> None:
    step_dir = run_dir / "checkpoints" / str(step)
    if how == "bit flips":
        _flip_bits(_largest_file(step_dir / item))
    elif how == "truncated":
        path = _largest_file(step_dir / item)
        os.truncate(path, path.stat().st_size // 2)
    elif how == "missing part":
        shutil.rmtree(step_dir / item)
    elif how == "foreign":  # another program's Orbax checkpoint, newer than the run's
        manager = ocp.CheckpointManager(step_dir.parent.resolve())
        manager.save(step + 128, args=ocp.args.StandardSave({"w": np.ones(3)}))
        manager.wait_until_finished()
        manager.close()
    else:
        raise ValueError(how)


CAUSES = {"bit flips": "does not match the SHA-256", "truncated": "bytes",
          "missing part": "is partial", "foreign": "has no saved configuration"}


@pytest.mark.parametrize("how", sorted(CAUSES))
def test_eval_falls_back_past_a_bad_checkpoint(base, tmp_path, how):
    run_dir = _copy(base, tmp_path / "run")
    _damage(run_dir, how)
    bad = TOTAL + 128 if how == "foreign" else TOTAL
    good = TOTAL if how == "foreign" else TOTAL - 128
    before = {s: _digest(run_dir / "checkpoints" / str(s)) for s in _steps(run_dir)}
    lines: list[str] = []
    policy = load_policy(run_dir, log=lines.append)
    assert policy.step == good
    assert len(lines) == 2, lines
    assert lines[0].startswith(f"skipped checkpoint {bad}: ") and CAUSES[how] in lines[0]
    assert lines[1].startswith(f"using checkpoint {good}, the newest good one")
    after = {s: _digest(run_dir / "checkpoints" / str(s)) for s in _steps(run_dir)}
    assert after == before  # evaluation changes nothing


@pytest.mark.parametrize("how", ["bit flips", "truncated", "missing part"])
def test_a_bad_step_directory_is_refused_without_fallback(base, tmp_path, how):
    run_dir = _copy(base, tmp_path / "run")
    _damage(run_dir, how)
    with pytest.raises(Exception, match=CAUSES[how]) as err:
        load_policy(run_dir / "checkpoints" / str(TOTAL), log=lambda _: None)
    assert "\n" not in str(err.value)


def test_checkpoint_without_digests_is_accepted(base, tmp_path):
    run_dir = _copy(base, tmp_path / "run")
    (run_dir / "checkpoints" / str(TOTAL) / DIGESTS).unlink()
    lines: list[str] = []
    assert load_policy(run_dir, log=lines.append).step == TOTAL and lines == []


def test_no_good_checkpoint_exits_2_in_one_line_and_changes_nothing(base, tmp_path, capsys):
    run_dir = _copy(base, tmp_path / "run")
    for step in _steps(run_dir):
        _damage(run_dir, "bit flips", step, "state")
        _damage(run_dir, "truncated", step, "policy")
    before = _digest(run_dir)
    for argv, prog in ((["--resume", "--run-dir", str(run_dir)], "train"),
                       (["--checkpoint", str(run_dir)], "eval")):
        with pytest.raises(SystemExit) as exit_info:
            if prog == "train":
                main(argv)
            else:
                from mjx_ur5.evaluation.main import main as eval_main
                eval_main(argv, log=lambda _: None)
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "holds no usable checkpoint" in err, err
        assert "Traceback" not in err
    assert _digest(run_dir) == before


def test_resume_falls_back_past_a_damaged_state_and_ends_as_uninterrupted(
        base, tmp_path, template, capsys, terminated):
    # (after ``terminated``: its resumed run compiled the resumed program into the cache)
    run_dir = _copy(base, tmp_path / "run")
    _damage(run_dir, "bit flips", TOTAL, "state")
    rows_before = [r for r in _rows(run_dir) if int(r["env_steps"]) <= TOTAL - 128]
    kept = {s: _digest(run_dir / "checkpoints" / str(s)) for s in _steps(run_dir)[:-1]}
    assert main(["--resume", "--run-dir", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert re.search(rf"skipped checkpoint {TOTAL}: .*does not match the SHA-256", out), out
    assert f"using checkpoint {TOTAL - 128}, the newest good one" in out
    assert (run_dir / UNUSABLE_DIRNAME / str(TOTAL)).is_dir()  # set aside, not deleted
    assert {s: _digest(run_dir / "checkpoints" / str(s)) for s in kept} == kept
    assert _rows(run_dir)[:len(rows_before)] == rows_before
    _tree_equal(_final_state(run_dir, template), _final_state(base, template))


def test_resume_of_a_finished_run_changes_nothing(base, tmp_path, capsys):
    run_dir = _copy(base, tmp_path / "run")
    before = _digest(run_dir)
    assert main(["--resume", "--run-dir", str(run_dir)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1].startswith("nothing to do: ") and "nothing was changed" in out[-1]
    assert _digest(run_dir) == before
    _strict_json(run_dir / "summary.json")


def test_divergence_before_any_checkpoint_says_none_was_written(tmp_path, monkeypatch, base):
    # (after ``base``: its run compiled the fresh program into the cache)
    import test_training

    from mjx_ur5.training import run as run_module
    monkeypatch.setattr(test_training, "POISON_AT", 1)
    monkeypatch.setattr(run_module, "make_iteration",
                        test_training._poisoning(run_module.make_iteration))
    cfg = test_training._with_train(test_training.CFG, run_dir=str(tmp_path / "run"))
    with pytest.raises(run_module.TrainingDiverged) as err:
        run_module.train(cfg, log=lambda _: None)
    message = str(err.value)
    assert "no checkpoint was written before it" in message and "intact" not in message
    assert not _steps(tmp_path / "run")


# --- SIGKILL during a save -----------------------------------------------------------------
EXTENDED = TOTAL + 256  # the finished base run, resumed for two more checkpoints
KILLED_AT = TOTAL + 128  # the save that SIGKILL interrupts
# ``python -c HOLD_SAVE STEP MARKER train.py ARGS...`` runs train.py with Orbax's commit of
# checkpoint STEP held: every file of the step is written under its temporary folder, MARKER
# is created, and the rename that would finish the save waits (an hour) for the kill.
HOLD_SAVE = """
import asyncio, runpy, sys
from pathlib import Path
import mjx_ur5  # the CPU XLA flag before JAX starts, as train.py sets it
from orbax.checkpoint._src.path import atomicity

step, marker = sys.argv[1], Path(sys.argv[2])
commit = atomicity.AtomicRenameTemporaryPath.finalize

async def held_commit(self):
    if self.get_final().name == step:
        marker.write_text(str(self.get()))
        await asyncio.sleep(3600)
    await commit(self)

atomicity.AtomicRenameTemporaryPath.finalize = held_commit
sys.argv = sys.argv[3:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def _kill_during_save(cache: Path, run_dir: Path, step: int, *args: str) -> str:
    """``train.py ARGS --run-dir RUN_DIR`` killed by SIGKILL while it saves checkpoint ``step``
    (its files written, its commit held); returns what it printed."""
    marker = run_dir.parent / f"saving-{step}"
    log = run_dir.parent / f"killed-{step}.log"
    with log.open("w") as out:
        proc = subprocess.Popen([sys.executable, "-c", HOLD_SAVE, str(step), str(marker),
                                 "train.py", *args, "--run-dir", str(run_dir)],
                                cwd=REPO, env=_env(cache), stdout=out,
                                stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 900  # a guard against a hang, not a timing requirement
        while not marker.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.2)
        held = marker.exists()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    output = log.read_text()
    assert held, f"the save of step {step} was never held (exit {proc.returncode}):\n" \
                 f"{output[-3000:]}"
    assert proc.returncode == -signal.SIGKILL, output[-3000:]
    return output


@pytest.fixture(scope="module")
def killed(base, tmp_path_factory, xla_cache):
    """The finished base run resumed to EXTENDED env steps and killed by SIGKILL during the
    save of KILLED_AT, with a copy of what it left; then ``eval.py`` on it, then ``--resume``
    with the same command line."""
    root = tmp_path_factory.mktemp("sigkill")
    run_dir = _copy(base, root / "run")
    extend = ("--resume", "--total-env-steps", str(EXTENDED))
    _kill_during_save(xla_cache, run_dir, KILLED_AT, *extend)
    left = _copy(run_dir, root / "as_killed")
    evaluated = subprocess.run([sys.executable, "eval.py", "--checkpoint", str(run_dir),
                                "--num-targets", "4"], cwd=REPO, env=_env(xla_cache),
                               capture_output=True, text=True, timeout=900)
    after_eval = _digest(run_dir)
    resumed = _train(xla_cache, *extend, "--run-dir", str(run_dir), timeout=900)
    return SimpleNamespace(run_dir=run_dir, left=left, evaluated=evaluated,
                           after_eval=after_eval, resumed=resumed)


def _unfinished(run_dir: Path) -> list[str]:
    return sorted(p.name for p in (run_dir / "checkpoints").iterdir() if "tmp" in p.name)


def test_sigkill_during_a_save_loses_nothing_written_before_it(killed, base):
    left = killed.left
    assert _steps(left) == _steps(base)  # the interrupted step is not among the finished
    assert _unfinished(left) == [f"{KILLED_AT}.orbax-checkpoint-tmp"]
    for step in _steps(base):  # every earlier checkpoint as it was
        assert _digest(left / "checkpoints" / str(step)) == \
            _digest(base / "checkpoints" / str(step)), step
    assert (left / "summary.json").read_bytes() == (base / "summary.json").read_bytes()
    assert _rows(left)[:len(_rows(base))] == _rows(base)


def test_eval_after_sigkill_during_a_save_uses_the_newest_good_checkpoint(killed):
    evaluated = killed.evaluated
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert "Traceback" not in evaluated.stdout and evaluated.stderr == "", evaluated.stderr
    lines = evaluated.stdout.splitlines()
    skipped = [line for line in lines if line.startswith("skipped checkpoint")]
    assert skipped == [f"skipped checkpoint {KILLED_AT}: its save did not finish (the process "
                       f"stopped while writing it, or is writing it now)"], lines
    assert any(line.startswith(f"using checkpoint {TOTAL}, the newest good one")
               for line in lines), lines
    assert f"DDPG checkpoint {killed.run_dir.resolve()}/checkpoints/{TOTAL} " \
           f"({TOTAL:,} env steps)" in evaluated.stdout
    assert killed.after_eval == _digest(killed.left)  # evaluation changes nothing


def test_resume_after_sigkill_during_a_save_redoes_the_lost_step_and_finishes(
        killed, base, template):
    resumed, run_dir = killed.resumed, killed.run_dir
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "Traceback" not in resumed.stdout and resumed.stderr == "", resumed.stderr
    out = resumed.stdout
    assert f"skipped checkpoint {KILLED_AT}: its save did not finish" in out, out
    assert f"using checkpoint {TOTAL}, the newest good one" in out, out
    assert f"resumed {run_dir.resolve()} at {TOTAL:,} env steps" in out, out
    assert _steps(run_dir) == list(range(128, EXTENDED + 1, 128)) and not _unfinished(run_dir)
    for step in _steps(base):
        assert _digest(run_dir / "checkpoints" / str(step)) == \
            _digest(base / "checkpoints" / str(step)), step
    rows = _rows(run_dir)
    assert rows[:len(_rows(base))] == _rows(base)
    assert [int(r["env_steps"]) for r in rows] == list(range(PER_ITER, EXTENDED + 1, PER_ITER))
    summary = _strict_json(run_dir / "summary.json")
    assert summary["env_steps"] == EXTENDED and summary["stopped_by"] == "budget"
    # The interrupted save is set aside, not deleted, and the resumed run wrote the same
    # state at its step, bit for bit.
    aside = run_dir / UNUSABLE_DIRNAME / f"{KILLED_AT}.orbax-checkpoint-tmp"
    assert aside.is_dir()
    redone = shutil.copytree(aside, run_dir.parent / "interrupted" / "checkpoints" /
                             str(KILLED_AT))
    _tree_equal(_final_state(redone.parents[1], template, KILLED_AT),
                _final_state(run_dir, template, KILLED_AT))


def test_resume_drops_a_metrics_row_cut_short(tmp_path):
    """A row a kill cut off mid-line (here inside its step count) is dropped on resume, whole
    rows up to the restored step are kept, and the rewrite leaves no temporary file."""
    from mjx_ur5.training.records import COLUMNS, METRICS_CSV, MetricsLog, read_metrics

    path = tmp_path / METRICS_CSV
    whole = [",".join(["1024"] + ["0.5"] * (len(COLUMNS) - 1)),
             ",".join(["2048"] + ["0.25"] * (len(COLUMNS) - 1))]
    path.write_text(",".join(COLUMNS) + "\n" + "\n".join(whole) + "\n30")
    log = MetricsLog(tmp_path, resume_step=4096)
    log.close()
    m = read_metrics(tmp_path)
    assert list(m["env_steps"]) == [1024.0, 2048.0]
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".tmp"] == []
