"""The fused training iteration, the training run and train.py, on one tiny configuration.

Compilation dominates on a 2-core CPU (tens of seconds per iteration or evaluator), so every
test here shares one configuration, parsed from the same flags the CLI smoke run is given,
and a persistent XLA cache shared with the subprocesses: the iteration and the evaluator
compile once for the whole module (the resumed run once more: restored arrays are committed
to the device, which changes the lowered program). Episodes last 5 steps and a generous
arrival threshold ends many of them by arrival, so that one short run holds both
terminations and truncations.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_ur5.checkpoints import Checkpointer, abstract, read_config
from mjx_ur5.cli import SECTIONS, build_parser, config_from_args, field_docs
from mjx_ur5.config import RunConfig
from mjx_ur5.env import OBS_SLICES, make_env
from mjx_ur5.training import run as run_module
from mjx_ur5.training.loop import init_train_state, make_iteration, plan_train_state
from mjx_ur5.training.main import main
from mjx_ur5.training.run import TrainingDiverged, train

REPO = Path(__file__).resolve().parents[1]
ARRIVE = 0.6  # metres: about 40% of fresh episodes start inside it and end on their 1st step
FLAGS = ["--num-envs", "4", "--total-env-steps", "256", "--steps-per-iteration", "4",
         "--learning-starts", "16", "--batch-size", "16", "--buffer-size", "2000",
         "--actor-hidden", "16", "--critic-hidden", "16", "--eval-every", "128",
         "--checkpoint-every", "128", "--num-eval-targets", "4", "--episode-length", "5",
         "--arrive-threshold", str(ARRIVE), "--n-step", "1", "--no-progress",
         # Arrival ends an episode, so its end can be read off the observation (d_c).
         "--success-rule", "arrive"]
CFG = config_from_args(build_parser("", "cpu").parse_args(FLAGS), "cpu")
PER_ITER = CFG.train.env_steps_per_iteration  # 16 env steps per iteration
ITERATIONS = 8
POISON_AT = 11  # the NaN-guard run breaks at this iteration, after the checkpoint at 8
GOAL_DISTANCE = OBS_SLICES["goal_distance"].start


def _with_train(cfg: RunConfig, **changes) -> RunConfig:
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, **changes))


def _tree_equal(a, b) -> None:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb) and jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def _subprocess_env(cache: Path) -> dict[str, str]:
    return dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(cache))


# A persistent XLA cache (conftest's `xla_cache`) for every test and subprocess here.
pytestmark = pytest.mark.usefixtures("xla_cache")


# --- shared fixtures -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_env():
    return make_env(CFG.env)


@pytest.fixture(scope="module")
def iterated(tiny_env):
    """ITERATIONS calls of the jit'd iteration from init_train_state, with what they stored."""
    iteration = make_iteration(tiny_env, CFG)
    state = init_train_state(tiny_env, CFG)
    first_obs = np.asarray(state.env_state.obs)
    actors = [jax.device_get(state.learner.actor_params)]  # before donation frees them
    metrics, cache_sizes = [], []
    for _ in range(ITERATIONS):
        previous = state
        state, m = iteration(state)
        metrics.append(jax.device_get(m))
        actors.append(jax.device_get(state.learner.actor_params))
        cache_sizes.append(iteration._cache_size())
    steps, n = ITERATIONS * CFG.train.steps_per_iteration, CFG.train.num_envs
    # The buffer never wrapped: row t * num_envs + i is env i's step t.
    stored = jax.tree.map(lambda x: np.asarray(x)[:steps * n].reshape((steps, n) + x.shape[1:]),
                          state.buffer.data)
    return SimpleNamespace(state=state, metrics=metrics, cache_sizes=cache_sizes,
                           first_obs=first_obs, stored=stored, previous=previous, actors=actors)


@pytest.fixture(scope="module")
def template(iterated):
    """The abstract TrainState of CFG, to restore checkpoints into."""
    return abstract(iterated.state)


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory, xla_cache):
    """``python train.py FLAGS`` in a subprocess: the smoke run the other tests reuse."""
    run_dir = tmp_path_factory.mktemp("cli") / "run"
    # The cache reaches this process through the flag (not JAX's own variable).
    env = {k: v for k, v in _subprocess_env(xla_cache).items()
           if k != "JAX_COMPILATION_CACHE_DIR"}
    proc = subprocess.run([sys.executable, "train.py", *FLAGS, "--run-dir", str(run_dir),
                           "--compile-cache", str(xla_cache)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    return SimpleNamespace(run_dir=run_dir, proc=proc)


class RecordingCheckpointer(Checkpointer):
    """Keeps a host copy of every state it is asked to save."""

    saved: dict[int, object] = {}

    def save(self, step, state, policy, config):
        RecordingCheckpointer.saved[step] = jax.device_get(state)
        super().save(step, state, policy, config)


@pytest.fixture(scope="module")
def resumed(cli_run, tmp_path_factory):
    """The smoke run rolled back to its first checkpoint (128) and resumed to 384 steps."""
    assert cli_run.proc.returncode == 0, cli_run.proc.stderr[-3000:]
    run_dir = tmp_path_factory.mktemp("resumed") / "run"
    shutil.copytree(cli_run.run_dir, run_dir)
    shutil.rmtree(run_dir / "checkpoints" / "256")
    saved = read_config(run_dir / "checkpoints" / "128")
    cfg = _with_train(saved, run_dir=str(run_dir), resume=True, total_env_steps=384)
    lines: list[str] = []
    RecordingCheckpointer.saved = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_module, "Checkpointer", RecordingCheckpointer)
        result = train(cfg, log=lines.append)
    return SimpleNamespace(run_dir=run_dir, result=result, lines=lines,
                           saved=dict(RecordingCheckpointer.saved))


def _poisoning(make):
    """``make_iteration`` whose compiled iteration gets NaN critics at call POISON_AT.

    It wraps the real compiled iteration (so the persistent cache serves it) behind the
    ``make_iteration(env, cfg).lower(state).compile()`` calls that ``train`` makes; the NaN then
    reaches the iteration's own finiteness check like a real divergence would.
    """
    def poisoned_make_iteration(env, cfg):
        real = make(env, cfg)

        def lower(state):
            lowered = real.lower(state)

            def compile():
                compiled, calls = lowered.compile(), itertools.count(1)

                def iteration(ts):
                    if next(calls) == POISON_AT:
                        nan = jax.tree.map(lambda x: x * jnp.nan, ts.learner.critic_params)
                        ts = ts.replace(learner=ts.learner.replace(critic_params=nan))
                    return compiled(ts)
                return iteration
            return SimpleNamespace(compile=compile)
        return SimpleNamespace(lower=lower)
    return poisoned_make_iteration


@pytest.fixture(scope="module")
def diverged(tmp_path_factory):
    """A run whose critics turn NaN at iteration POISON_AT: the error and the run dir."""
    run_dir = tmp_path_factory.mktemp("nan") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_module, "make_iteration", _poisoning(make_iteration))
        with pytest.raises(TrainingDiverged) as err:
            train(_with_train(CFG, run_dir=str(run_dir)), log=lambda _: None)
    return SimpleNamespace(run_dir=run_dir, error=err.value)


# --- the iteration -------------------------------------------------------------------------
def test_iteration_compiles_once_from_init_train_state(iterated):
    assert iterated.cache_sizes == [1] * ITERATIONS
    state = iterated.state
    assert int(state.env_steps) == ITERATIONS * PER_ITER and int(state.iteration) == ITERATIONS
    # Learning starts once learning_starts (16) env steps are in: from the first iteration.
    assert [float(m["learning"]) for m in iterated.metrics] == [1.0] * ITERATIONS
    assert int(state.learner.updates) == ITERATIONS * CFG.train.updates_per_iteration
    assert int(state.buffer.size) == ITERATIONS * PER_ITER
    assert all(bool(m["finite"]) for m in iterated.metrics)
    assert iterated.previous.buffer.data.obs.is_deleted()  # the input state was donated
    # The saved policy is the moving average of the actor after each iteration (the CPU
    # preset's rate), starting from the initial actor.
    rate = CFG.train.policy_average
    assert rate > 0
    average = iterated.actors[0]
    for actor in iterated.actors[1:]:
        average = jax.tree.map(lambda a, o: a + rate * (o - a), average, actor)
    for got, want in zip(jax.tree.leaves(state.policy_params), jax.tree.leaves(average),
                         strict=True):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-7)
    assert not np.allclose(np.asarray(state.policy_params["params"]["Dense_0"]["kernel"]),
                           np.asarray(state.learner.actor_params["params"]["Dense_0"]["kernel"]))


def test_stored_transitions_mask_termination_not_truncation(iterated):
    """discount is 0 exactly on arrival, 1 on a time-limit truncation; next_obs is the
    observation the step reached (info['final_obs']), not the next episode's first one."""
    stored, n = iterated.stored, CFG.train.num_envs
    steps = len(stored.reward)
    np.testing.assert_array_equal(stored.obs[0], iterated.first_obs)
    following = np.concatenate([stored.obs[1:], np.asarray(iterated.state.env_state.obs)[None]])
    length = CFG.env.episode_length
    step_in_episode = np.zeros(n, int)
    ends = {"terminated": 0, "truncated": 0}
    for t, i in itertools.product(range(steps), range(n)):
        step_in_episode[i] += 1
        arrived = stored.next_obs[t, i, GOAL_DISTANCE] < np.float32(ARRIVE)
        truncated = not arrived and step_in_episode[i] == length
        assert stored.discount[t, i] == (0.0 if arrived else 1.0), (t, i)
        assert (stored.reward[t, i] > 0.5) == arrived  # r_ap = 1 dominates the other terms
        if arrived or truncated:
            ends["terminated" if arrived else "truncated"] += 1
            step_in_episode[i] = 0
            # The next row starts a fresh episode: a new target, so the goal vector changes.
            assert not np.array_equal(following[t, i], stored.next_obs[t, i]), (t, i)
        else:
            np.testing.assert_array_equal(following[t, i], stored.next_obs[t, i])
    assert ends["terminated"] >= 5 and ends["truncated"] >= 5, ends
    assert sum(int(m["successes"]) for m in iterated.metrics) == ends["terminated"]
    assert sum(int(m["episodes"]) for m in iterated.metrics) == sum(ends.values())


# --- CLI -----------------------------------------------------------------------------------
def test_cli_smoke_run_writes_the_run_directory(cli_run):
    proc, run_dir = cli_run.proc, cli_run.run_dir
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("config.json", "metrics.csv", "reward.png", "q_value.png", "summary.json"):
        assert (run_dir / name).is_file(), name
    assert any((run_dir / "tensorboard").iterdir())
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit()) \
        == ["128", "256"]
    saved = RunConfig.from_json(json.loads((run_dir / "config.json").read_text()))
    assert saved == _with_train(CFG, run_dir=str(run_dir))
    assert read_config(run_dir / "checkpoints" / "256") == saved
    rows = _rows(run_dir)
    assert [int(r["env_steps"]) for r in rows] == list(range(PER_ITER, 257, PER_ITER))
    assert [r["env_steps"] for r in rows if r["eval_success_rate"] != ""] == ["128", "256"]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env_steps"] == 256 and summary["num_eval_targets"] == 4
    # The start-up's parts lie inside the wall time, apart from one another: set-up, then
    # compilation, then the first iteration's call (logged as it ends).
    parts = [summary[k] for k in ("setup_seconds", "compile_seconds", "first_iteration_seconds")]
    assert all(p > 0 for p in parts) and sum(parts) < summary["wall_seconds"], summary
    assert re.search(r"first iteration \d+\.\d\d s \(set-up before compiling \d+\.\d s\)",
                     proc.stdout + proc.stderr)
    last = proc.stdout.strip().splitlines()[-1]
    checkpoint = run_dir.resolve() / "checkpoints" / "256"
    assert re.fullmatch(rf"done: 256 env steps .* held-out pose success \d+\.\d%, arrival "
                        rf"\d+\.\d% on 4 targets "
                        rf".* checkpoint {re.escape(str(checkpoint))}", last), last
    assert summary["checkpoint"] == str(checkpoint)


def test_cli_help_documents_every_config_field(xla_cache):
    proc = subprocess.run([sys.executable, "train.py", "--help"], cwd=REPO, timeout=300,
                          env=_subprocess_env(xla_cache), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    squeezed = re.sub(r"\s+", "", proc.stdout)
    for _, cls in SECTIONS:
        docs = field_docs(cls)
        for field in dataclasses.fields(cls):
            flag = "--" + field.name.replace("_", "-")
            assert re.search(rf"{flag}\b", proc.stdout), flag
            assert field.name in docs, f"{cls.__name__}.{field.name} has no docstring"
            assert re.sub(r"\s+", "", docs[field.name]) in squeezed, flag
            if field.type in (bool, "bool"):
                assert f"--no-{flag[2:]}" in proc.stdout


@pytest.mark.parametrize("argv, named", [
    (["--num-envs", "0"], r"num[-_]envs"),
    (["--gamma", "1.5"], r"gamma"),
    (["--algo", "foo"], r"--algo"),
    (["--action-mode", "foo"], r"--action-mode"),
    (["--resume"], r"--resume.*--run-dir"),
])
def test_bad_flags_exit_2_with_one_line_naming_the_flag(argv, named, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert re.search(r"error: ", last) and re.search(named, last), err
    assert "Traceback" not in err


def test_bad_flag_in_a_real_process_exits_2_without_traceback(xla_cache):
    proc = subprocess.run([sys.executable, "train.py", "--gamma", "1.5"], cwd=REPO,
                          env=_subprocess_env(xla_cache), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert re.fullmatch(r"train\.py: error: .*gamma.*1\.5.*", last), proc.stderr


def test_cli_refuses_to_overwrite_a_run_and_to_resume_with_other_settings(cli_run, capsys):
    assert cli_run.proc.returncode == 0, cli_run.proc.stderr[-3000:]
    before = _digest(cli_run.run_dir)
    with pytest.raises(SystemExit) as exit_info:
        main([*FLAGS, "--run-dir", str(cli_run.run_dir)])
    assert exit_info.value.code == 2
    assert "already holds a run; pass --resume" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["--resume", "--run-dir", str(cli_run.run_dir), "--critic-lr", "5e-4"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "cannot resume: learner settings ['critic_lr'] differ" in err, err
    assert _digest(cli_run.run_dir) == before


def test_cli_reports_divergence_with_exit_3(monkeypatch, capsys, tmp_path):
    def diverge(cfg, log=print):
        raise TrainingDiverged("NaN at iteration 3")
    monkeypatch.setattr("mjx_ur5.training.main.train", diverge)
    with pytest.raises(SystemExit) as exit_info:
        main([*FLAGS, "--run-dir", str(tmp_path / "run")])
    assert exit_info.value.code == 3
    assert "training diverged: NaN at iteration 3" in capsys.readouterr().err


# --- checkpoints of a real run -------------------------------------------------------------
def test_checkpoint_restores_the_saved_state_bit_for_bit(resumed, template):
    checkpointer = Checkpointer(resumed.run_dir, create=False)
    assert sorted(resumed.saved) == [256, 384]
    for step in (256, 384):
        state, restored_step = checkpointer.restore_state(template, step)
        assert restored_step == step and int(state.env_steps) == step
        _tree_equal(state, resumed.saved[step])
    latest, step = checkpointer.restore_state(template)
    assert step == 384
    policy = checkpointer.restore_policy(abstract(run_module.policy_tree(latest)))
    _tree_equal(policy, run_module.policy_tree(resumed.saved[384]))
    checkpointer.close()


def test_resume_continues_exactly_where_the_checkpoint_left_off(resumed, cli_run, template):
    assert resumed.lines[0].startswith(f"resumed {resumed.run_dir} at 128 env steps")
    assert resumed.result.env_steps == 384
    assert resumed.result.checkpoint == resumed.run_dir.resolve() / "checkpoints" / "384"
    # The uninterrupted smoke run saved 256 too: resuming from 128 reproduces it exactly.
    original = Checkpointer(cli_run.run_dir, create=False)
    state, _ = original.restore_state(template, 256)
    original.close()
    _tree_equal(state, resumed.saved[256])
    assert int(resumed.saved[384].iteration) == 384 // PER_ITER


def test_resume_rewrites_metrics_after_the_checkpoint_once(resumed, cli_run):
    rows, original = _rows(resumed.run_dir), _rows(cli_run.run_dir)
    steps = [int(r["env_steps"]) for r in rows]
    assert steps == list(range(PER_ITER, 385, PER_ITER))  # continuous, nothing duplicated
    kept = [r for r in original if int(r["env_steps"]) <= 128]
    assert rows[:len(kept)] == kept  # rows up to the checkpoint are carried over verbatim
    # Rows 144..256 were dropped and written again by the resumed run: the same training.
    deterministic = ("updates", "reward_mean", "episodes", "critic_loss", "q_mean",
                     "eval_success_rate")
    for old, new in zip(original[len(kept):], rows[len(kept):len(original)], strict=True):
        assert {k: old[k] for k in deterministic} == {k: new[k] for k in deterministic}


def test_nan_guard_stops_before_saving_and_keeps_the_last_checkpoint(diverged, template):
    message = str(diverged.error)
    assert f"iteration {POISON_AT} ({POISON_AT * PER_ITER:,} env steps)" in message
    assert "the last checkpoint" in message
    checkpoints = diverged.run_dir / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir() if p.name.isdigit()) == ["128"]
    checkpointer = Checkpointer(diverged.run_dir, create=False)
    state, step = checkpointer.restore_state(template)
    checkpointer.close()
    assert step == 128 and int(state.env_steps) == 128
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(state.learner))
    steps = [int(r["env_steps"]) for r in _rows(diverged.run_dir)]
    assert steps == list(range(PER_ITER, POISON_AT * PER_ITER, PER_ITER))
    assert not (diverged.run_dir / "summary.json").exists()


def test_n_step_iteration_stores_the_summed_returns(tiny_env):
    """With n_step = 2 and no updates (so both runs act alike), every stored row is the
    2-step return of the 1-step run's rows: r_t + gamma r_{t+1} unless the episode ended at t
    or t is the last step of its iteration's chunk."""
    gamma, k, n = CFG.learner.gamma, CFG.train.steps_per_iteration, CFG.train.num_envs

    def run(n_step: int, iterations: int = 3):
        cfg = dataclasses.replace(_with_train(CFG, updates_per_step=0.0),
                                  learner=dataclasses.replace(CFG.learner, n_step=n_step))
        iteration, state = make_iteration(tiny_env, cfg), init_train_state(tiny_env, cfg)
        for _ in range(iterations):
            state, _ = iteration(state)
        rows = iterations * k * n
        return jax.tree.map(lambda x: np.asarray(x)[:rows].reshape((iterations, k, n)
                                                                   + x.shape[1:]),
                            state.buffer.data)

    one, two = run(1), run(2)
    # The same trajectories; the two programs are compiled apart, so to rounding, which the
    # observed joint velocities (up to a few rad/s) carry further than the angles (an
    # episode's reset moves the observation by far more).
    same = functools.partial(np.testing.assert_allclose, rtol=1e-5, atol=1e-5)
    same(one.obs, two.obs)
    following = np.concatenate([one.obs[:, 1:], np.concatenate(
        [one.obs[1:, :1], np.full_like(one.obs[:1, :1], np.nan)])], axis=1)
    ended = ~np.all(np.isclose(following, one.next_obs, rtol=0, atol=1e-6), axis=-1) | \
        (one.discount == 0)
    checked = 0
    for j, t, i in itertools.product(range(one.reward.shape[0]), range(k), range(n)):
        if t == k - 1 or ended[j, t, i]:
            assert two.reward[j, t, i] == pytest.approx(one.reward[j, t, i], rel=1e-6,
                                                        abs=1e-6)
            assert two.discount[j, t, i] == one.discount[j, t, i]
            same(two.next_obs[j, t, i], one.next_obs[j, t, i])
        else:
            checked += 1
            assert two.reward[j, t, i] == pytest.approx(
                one.reward[j, t, i] + gamma * one.reward[j, t + 1, i], rel=1e-5, abs=1e-6)
            assert two.discount[j, t, i] == pytest.approx(gamma * one.discount[j, t + 1, i])
            same(two.next_obs[j, t, i], one.next_obs[j, t + 1, i])
    assert checked >= 5, checked


def test_policy_average_moves_by_its_rate():
    from mjx_ur5.training.loop import average_policy
    average = {"w": jnp.array([0.0, 10.0])}
    actor = {"w": jnp.array([1.0, 0.0])}
    np.testing.assert_allclose(average_policy(average, actor, 0.25)["w"], [0.25, 7.5])
    assert average_policy(average, actor, 0.0) is actor
    with pytest.raises(ValueError, match="policy_average"):
        _with_train(CFG, policy_average=1.5)


def test_policy_average_horizon_in_env_steps():
    """1 / rate iterations of num_envs x K env steps: the CPU preset's 0.005 at 64 envs x 16
    spans 204,800 env steps; 0.01 at 4,096 x 16, 6,553,600."""
    from mjx_ur5.config import TrainConfig
    assert TrainConfig(num_envs=64, policy_average=0.005).policy_average_horizon == \
        pytest.approx(204_800)
    assert TrainConfig(num_envs=4096, policy_average=0.01).policy_average_horizon == \
        pytest.approx(6_553_600)
    assert TrainConfig(policy_average=0.0).policy_average_horizon == 0.0


def test_without_averaging_the_state_keeps_no_policy_copy(tiny_env):
    """policy_average 0: no second copy of the actor in the state (or its checkpoints); the
    evaluated and saved policy is the online actor."""
    state = init_train_state(tiny_env, _with_train(CFG, policy_average=0.0))
    assert state.policy_params is None
    assert state.policy is state.learner.actor_params
    assert run_module.policy_tree(state)["actor_params"] is state.learner.actor_params


def test_programs_do_not_depend_on_the_seed(tiny_env):
    """The seed enters the initial state's program as an argument, so a run with another seed
    lowers the same iteration, evaluator and init programs and reuses their compiled forms
    from the persistent cache (a seed sweep compiles once); the held-out set is part of the
    evaluator, so another eval seed is another program."""
    from mjx_ur5.training.loop import init_program
    from mjx_ur5.training.run import make_evaluator

    def programs(cfg):
        shapes, _ = plan_train_state(tiny_env, cfg)
        key = jax.random.PRNGKey(cfg.train.seed)
        return {"iteration": make_iteration(tiny_env, cfg).lower(shapes).as_text(),
                "evaluator": make_evaluator(tiny_env, cfg).lower(
                    shapes.policy, shapes.normalizer).as_text(),
                "init": init_program(tiny_env, cfg).lower(key).as_text()}

    base = programs(CFG)
    assert programs(_with_train(CFG, seed=7)) == base
    assert programs(_with_train(CFG, eval_seed=7))["evaluator"] != base["evaluator"]
