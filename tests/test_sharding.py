"""Data-parallel training over forced CPU devices (mjx_ur5.training.sharding).

JAX fixes its device count when its CPU client starts, so every multi-device check runs in a
subprocess (this file run as a script, ``python tests/test_sharding.py MODE DIR``) that sets
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` first; the workers share one persistent
XLA cache and report in ``DIR/report.json``. They reuse the tiny configuration of
tests/test_training.py (FLAGS).

What the sharded run shares with the single-device run of the same seed (the module
docstring of mjx_ur5/training/sharding.py has the reasons):
  identical (bit for bit)   the initial state; in the warm-up iteration (random actions)
                            the observations, rewards, episode ends and stored transitions
                            (the buffer holds the same rows, grouped by device) and counts
  equal to rounding         the physics state behind those observations (XLA vectorises 2
                            envs and 4 apart); the normaliser's statistics; one update on D
                            shares of a minibatch against the single-device update on the
                            whole minibatch
  statistically equal       each buffer row's chance of being drawn into a minibatch (the same
                            B / capacity under both samplers); the run's losses and Q values
                            once updates begin (the same order, not the same numbers)
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FAST = "--xla_cpu_use_fusion_emitters=false"


def _env(devices: int, cache: Path) -> dict[str, str]:
    env = dict(os.environ, XLA_FLAGS=f"{FAST} --xla_force_host_platform_device_count={devices}",
               JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(cache))
    env.pop("JAX_COORDINATOR_ADDRESS", None)
    return env


def _worker(mode: str, devices: int, out: Path, cache: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run([sys.executable, __file__, mode, str(out)], cwd=REPO,
                          env=_env(devices, cache), capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.getbasetemp() / "xla-cache-sharding"


@pytest.fixture(scope="module")
def compared(tmp_path_factory, cache):
    return _worker("compare", 2, tmp_path_factory.mktemp("compare"), cache)


@pytest.fixture(scope="module")
def four(tmp_path_factory, cache):
    return _worker("train4", 4, tmp_path_factory.mktemp("four"), cache)


# --- 2 devices against 1, same seed ----------------------------------------------------------
def test_two_devices_start_from_the_single_device_state(compared):
    assert compared["init_identical"]
    assert compared["sharded_env_axis"] == [["data"]] and compared["buffer_rows_per_device"] \
        == [1000, 1000]


def test_warm_up_iteration_agrees_and_the_normaliser_equal(compared):
    assert compared["warmup_signals_differing"] == []
    assert compared["warmup_physics_max_rel_diff"] < 1e-5, compared["warmup_physics_max_rel_diff"]
    assert compared["warmup_obs_max_rel_diff"] < 1e-5, compared["warmup_obs_max_rel_diff"]
    assert compared["warmup_transitions_identical"]
    assert compared["warmup_transition_obs_max_rel_diff"] < 1e-5
    assert compared["warmup_counts_identical"]
    assert compared["normalizer_max_rel_diff"] < 1e-5
    assert compared["normalizer_count"] == [16.0, 16.0]


def test_one_update_on_the_shares_is_the_update_on_the_whole_batch(compared):
    assert compared["update_max_abs_diff"] < 1e-5, compared["update_max_abs_diff"]
    assert compared["update_loss"][0] == pytest.approx(compared["update_loss"][1], rel=1e-5)


def test_replicated_state_stays_identical_on_every_device(compared, four):
    assert compared["replicated_identical_every_iteration"] == [True] * 8
    assert four["replicated_identical"]


def test_minibatches_draw_every_row_alike(compared):
    """Both samplers give each row of the buffer the same chance; the sharded one draws
    exactly batch / devices rows from each device's shard."""
    for name in ("single", "sharded"):
        assert compared["draw_chi2"][name] < compared["draw_chi2"]["bound"], compared["draw_chi2"]
    assert compared["draws_per_shard"] == [8, 8]


def test_sharded_run_learns_like_the_single_device_run(compared):
    """After updates begin the two runs differ in which rows each minibatch holds: their
    losses and Q values are of one size, and both stay finite."""
    single, sharded = compared["single_metrics"], compared["sharded_metrics"]
    assert all(single["finite"]) and all(sharded["finite"])
    assert single["episodes"][0] == sharded["episodes"][0]
    for key in ("critic_loss", "q_mean"):
        a, b = abs(single[key][-1]), abs(sharded[key][-1])
        assert 1 / 3 < (a + 1e-3) / (b + 1e-3) < 3, (key, single[key], sharded[key])
    assert abs(single["reward"][-1] - sharded["reward"][-1]) < 0.1


# --- 4 devices through train(): checkpoints, resume -------------------------------------------
def test_four_devices_train_and_checkpoint_round_trip(four):
    assert four["env_steps"] == 256 and four["finite"]
    assert four["restored_identical"] == {"128": True, "256": True}
    assert four["restored_env_sharding"] == ["data"]


def test_resume_on_the_same_device_count_continues_exactly(four):
    assert four["resumed_identical"]


def test_resume_on_another_device_count_is_refused(four, tmp_path):
    from mjx_ur5.training.main import main

    run_dir = Path(four["run_dir"])
    for argv, message in (
            (["--devices", "2"], r"cannot resume: the checkpoint was trained on 4 device\(s\) "
                                 r"and this run asks for 2; .* resume with --devices 4"),
            ([], r"--devices 4 asks for more devices than the 1 cpu devices found")):
        err = io.StringIO()
        with pytest.raises(SystemExit) as exit_info, contextlib.redirect_stderr(err):
            main(["--resume", "--run-dir", str(run_dir), "--total-env-steps", "512", *argv])
        assert exit_info.value.code == 2
        lines = err.getvalue().strip().splitlines()
        assert len(lines) == 1 and re.search(message, lines[0]), err.getvalue()


def test_devices_must_divide_the_env_count_and_batch():
    from mjx_ur5.config import TrainConfig

    with pytest.raises(ValueError, match=r"num_envs 6 does not divide by devices 4"):
        TrainConfig(num_envs=6, batch_size=16, devices=4)
    with pytest.raises(ValueError, match=r"batch_size 18 does not divide by devices 4"):
        TrainConfig(num_envs=8, batch_size=18, devices=4)
    assert TrainConfig().devices == 1


# --- two processes on localhost ---------------------------------------------------------------
def test_two_processes_train_and_write_one_checkpoint(tmp_path, cache):
    """jax.distributed on localhost with the gloo CPU collectives: one device per process."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sys.path.insert(0, str(REPO / "tests"))
    from test_training import FLAGS

    run_dir = tmp_path / "run"
    flags = [*FLAGS, "--devices", "2", "--total-env-steps", "64", "--checkpoint-every", "10000",
             "--eval-every", "10000", "--run-dir", str(run_dir), "--compile-cache", str(cache),
             "--coordinator-address", f"127.0.0.1:{port}", "--num-processes", "2"]
    procs = [subprocess.Popen([sys.executable, "train.py", *flags, "--process-id", str(i)],
                              cwd=REPO, env=_env(1, cache), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, out[-2000:] + err[-4000:]
    assert outs[0][0].strip().splitlines()[-1].startswith("done: 64 env steps")
    # Process 1 logs nothing (gloo prints its own connection line).
    assert [line for line in outs[1][0].splitlines() if not line.startswith("[Gloo]")] == []
    steps = sorted(p.name for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == ["64"]
    assert (run_dir / "checkpoints" / "64" / "digests.json").is_file()
    assert json.loads((run_dir / "summary.json").read_text())["env_steps"] == 64


# --- the workers (run as a script, in a process with forced devices) --------------------------
def _run_worker(mode: str, out: Path) -> None:
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tests"))
    import jax
    import numpy as np

    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    report = {"compare": _compare, "train4": _train4}[mode](out, jax, np)
    (out / "report.json").write_text(json.dumps(report, indent=1))


def _identical(np, a, b) -> bool:
    import jax
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y))
                                      for x, y in zip(la, lb, strict=True))


def _max_rel_diff(np, a, b) -> float:
    """Largest |x - y| / (|x| + 1) over the leaves of two trees of arrays."""
    import jax
    return float(max(
        np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))
               / (np.abs(np.asarray(x, np.float64)) + 1.0), initial=0.0)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)))


def _replicated_identical(np, state) -> bool:
    """Every replicated array of a sharded TrainState holds the same bits on every device."""
    import jax
    tree = (state.learner, state.policy_params, state.normalizer, state.rng, state.env_steps,
            state.iteration, state.buffer.insert, state.buffer.size)
    for leaf in jax.tree.leaves(tree):
        shards = [np.asarray(s.data) for s in leaf.addressable_shards]
        if len(shards) != len(jax.devices()) or not leaf.sharding.is_fully_replicated:
            return False
        if not all(np.array_equal(shards[0], s) for s in shards[1:]):
            return False
    return True


def _compare(out: Path, jax, np) -> dict:
    from jax.sharding import PartitionSpec as P
    from test_training import CFG

    from mjx_ur5.env import make_env
    from mjx_ur5.learner.agent import update
    from mjx_ur5.training import sharding
    from mjx_ur5.training.loop import init_train_state, make_iteration

    assert len(jax.devices()) == 2
    cfg2 = dataclasses.replace(CFG, train=dataclasses.replace(CFG.train, devices=2))
    env = make_env(CFG.env)
    mesh = sharding.make_mesh(2)
    shapes, build = sharding.plan_sharded_train_state(env, cfg2, mesh)
    s2, s1 = build(), init_train_state(env, CFG)
    report = {"init_identical": _identical(np, jax.device_get(s1), jax.device_get(s2)),
              "sharded_env_axis": [list(s2.env_state.obs.sharding.spec)],
              "buffer_rows_per_device": [s.data.shape[0] for s in
                                         s2.buffer.data.reward.addressable_shards]}
    it1 = make_iteration(env, CFG)
    it2 = sharding.make_sharded_iteration(env, cfg2, mesh).lower(shapes).compile()

    # Iteration 1 acts at random (learning_starts = one iteration's env steps): the same
    # trajectory. Its updates run on different minibatches.
    s1, m1 = it1(s1)
    s2, m2 = it2(s2)
    h1, h2 = jax.device_get(s1), jax.device_get(s2)
    # The physics state agrees to rounding (XLA vectorises 2 envs and 4 differently), and so
    # do the observations (the last ones of ended episodes too), which hold the joint
    # velocities; rewards, episode ends and the rest of the episode bookkeeping are
    # identical.
    def signals(state):
        info = {k: v for k, v in state.info.items() if k != "final_obs"}
        return jax.tree_util.tree_leaves_with_path((state.reward, state.done, info))

    report["warmup_signals_differing"] = [
        jax.tree_util.keystr(path) for (path, a), (_, b) in
        zip(signals(h1.env_state), signals(h2.env_state), strict=True)
        if not np.array_equal(np.asarray(a), np.asarray(b))]
    report["warmup_obs_max_rel_diff"] = _max_rel_diff(
        np, (h1.env_state.obs, h1.env_state.info["final_obs"]),
        (h2.env_state.obs, h2.env_state.info["final_obs"]))
    report["warmup_physics_max_rel_diff"] = _max_rel_diff(np, h1.env_state.pipeline_state,
                                                          h2.env_state.pipeline_state)
    k, n, d = CFG.train.steps_per_iteration, CFG.train.num_envs, 2
    local, rows = n // d, CFG.train.buffer_size // d
    single = jax.tree.map(lambda x: np.asarray(x)[:k * n].reshape((k, n) + x.shape[1:]),
                          h1.buffer.data)
    shards = jax.tree.map(lambda x: np.concatenate(
        [np.asarray(x)[i * rows:i * rows + k * local].reshape((k, local) + x.shape[1:])
         for i in range(d)], axis=1), h2.buffer.data)
    report["warmup_transitions_identical"] = _identical(
        np, (single.action, single.reward, single.discount),
        (shards.action, shards.reward, shards.discount))
    report["warmup_transition_obs_max_rel_diff"] = _max_rel_diff(
        np, (single.obs, single.next_obs), (shards.obs, shards.next_obs))
    report["warmup_counts_identical"] = all(float(m1[key]) == float(m2[key]) for key in
                                            ("episodes", "successes", "arrivals"))
    report["normalizer_max_rel_diff"] = float(max(
        np.max(np.abs(np.asarray(a) - np.asarray(b)) / (np.abs(np.asarray(a)) + 1e-6))
        for a, b in ((h1.normalizer.mean, h2.normalizer.mean),
                     (h1.normalizer.var, h2.normalizer.var))))
    report["normalizer_count"] = [float(h1.normalizer.count), float(h2.normalizer.count)]

    replicated = [_replicated_identical(np, s2)]
    metrics1, metrics2 = [m1], [m2]
    for _ in range(7):
        s1, m1 = it1(s1)
        s2, m2 = it2(s2)
        replicated.append(_replicated_identical(np, s2))
        metrics1.append(m1)
        metrics2.append(m2)
    report["replicated_identical_every_iteration"] = replicated

    def series(ms):
        return {key: [float(m[key]) for m in ms] for key in
                ("critic_loss", "q_mean", "reward", "episodes", "finite")}
    report["single_metrics"], report["sharded_metrics"] = series(metrics1), series(metrics2)

    # One update on two shares of a minibatch against the update on the whole of it, from
    # the single-device run's learner (Adam's moments filled, so its step is smooth in the
    # gradient).
    h1 = jax.device_get(s1)
    batch = jax.tree.map(lambda x: np.asarray(x)[:16], h1.buffer.data)
    lc, key = CFG.learner, np.asarray(jax.random.PRNGKey(7))
    whole = jax.jit(lambda lr, b, nz, kk: update(lc, lr, b, nz, kk))(
        h1.learner, batch, h1.normalizer, key)
    split = jax.jit(jax.shard_map(
        lambda lr, b, nz, kk: update(lc, lr, b, nz, kk, sharding.AXIS), mesh=mesh,
        in_specs=(P(), P(sharding.AXIS), P(), P()), out_specs=(P(), P()),
        check_vma=False))(h1.learner, batch, h1.normalizer, key)
    whole, split = jax.device_get(whole), jax.device_get(split)
    report["update_max_abs_diff"] = float(max(
        np.max(np.abs(np.asarray(a) - np.asarray(b)))
        for a, b in zip(jax.tree.leaves(whole[0]), jax.tree.leaves(split[0]), strict=True)))
    report["update_loss"] = [float(whole[1]["critic_loss"]), float(split[1]["critic_loss"])]

    # Draws: 4,000 minibatches of 16 from a buffer of 2,000 rows (1,000 per shard).
    draws, capacity = 4000, CFG.train.buffer_size

    def sample_indices(key, size, count):
        return jax.random.randint(key, (count,), 0, size)

    keys = jax.random.split(jax.random.PRNGKey(3), draws)
    single_idx = np.asarray(jax.vmap(lambda kk: sample_indices(kk, capacity, 16))(keys))

    def shard_draw(kk):
        kk = jax.random.fold_in(kk[0], jax.lax.axis_index(sharding.AXIS))
        idx = jax.vmap(lambda k2: sample_indices(k2, rows, 8))(jax.random.split(kk, draws))
        return (idx + jax.lax.axis_index(sharding.AXIS) * rows)[None]
    sharded_idx = np.asarray(jax.jit(jax.shard_map(
        shard_draw, mesh=mesh, in_specs=P(), out_specs=P(sharding.AXIS),
        check_vma=False))(jax.random.PRNGKey(3)[None]))
    expected = draws * 16 / capacity

    def chi2(idx):
        counts = np.bincount(idx.ravel(), minlength=capacity)
        return float(((counts - expected) ** 2 / expected).sum())
    # chi-square with capacity - 1 degrees of freedom (mean dof, std sqrt(2 dof)): bound at
    # 5 std.
    dof = capacity - 1
    report["draw_chi2"] = {"single": chi2(single_idx), "sharded": chi2(sharded_idx),
                           "bound": dof + 5 * (2 * dof) ** 0.5}
    report["draws_per_shard"] = [int(((sharded_idx[i] >= i * rows) &
                                      (sharded_idx[i] < (i + 1) * rows)).sum() // draws)
                                 for i in range(2)]
    return report


def _train4(out: Path, jax, np) -> dict:
    from test_training import FLAGS

    from mjx_ur5.checkpoints import Checkpointer, read_config
    from mjx_ur5.cli import build_parser, config_from_args
    from mjx_ur5.training import run as run_module
    from mjx_ur5.training.run import train

    assert len(jax.devices()) == 4
    saved, replicated = {}, []

    class Recording(Checkpointer):
        def save(self, step, state, policy, config):
            replicated.append(_replicated_identical(np, state))
            saved[step] = (jax.device_get(state), state.env_state.obs.sharding)
            super().save(step, state, policy, config)

    cfg = config_from_args(build_parser("", "cpu").parse_args(
        [*FLAGS, "--devices", "4", "--num-envs", "8", "--run-dir", str(out / "run")]), "cpu")
    run_module.Checkpointer = Recording
    result = train(cfg, log=lambda _: None)
    report = {"env_steps": result.env_steps, "run_dir": str(out / "run"),
              "replicated_identical": all(replicated) and len(replicated) == 2}
    template = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding),
                            _abstract_of(cfg, jax))
    checkpointer = Checkpointer(out / "run", create=False)
    report["restored_identical"] = {}
    for step in (128, 256):
        state, _ = checkpointer.restore_state(template, step)
        report["restored_identical"][str(step)] = _identical(np, jax.device_get(state),
                                                             saved[step][0])
        report["restored_env_sharding"] = list(state.env_state.obs.sharding.spec)
        report["finite"] = bool(np.isfinite(np.asarray(state.learner.critic_params[
            "params"]["Dense_0"]["kernel"])).all())
    checkpointer.close()

    # Resume from 128 to 256 in a copy: the same state at 256 as the uninterrupted run.
    resumed = out / "resumed"
    shutil.copytree(out / "run", resumed)
    shutil.rmtree(resumed / "checkpoints" / "256")
    first = saved.pop(256)
    again = dataclasses.replace(read_config(resumed / "checkpoints" / "128"))
    again = dataclasses.replace(again, train=dataclasses.replace(
        again.train, run_dir=str(resumed), resume=True, total_env_steps=256))
    train(again, log=lambda _: None)
    report["resumed_identical"] = _identical(np, saved[256][0], first[0])
    return report


def _abstract_of(cfg, jax):
    """The sharded TrainState shapes of ``cfg`` (what --resume restores into)."""
    from mjx_ur5.env import make_env
    from mjx_ur5.training import sharding

    mesh = sharding.make_mesh(cfg.train.devices)
    return sharding.plan_sharded_train_state(make_env(cfg.env), cfg, mesh)[0]


if __name__ == "__main__":
    _run_worker(sys.argv[1], Path(sys.argv[2]))
