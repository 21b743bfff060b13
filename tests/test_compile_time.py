"""benchmarks/compile_time.py: the start-up sum (the largest of three parallel compiles), a
flag set that XLA refuses, and the iteration's parts compiled apart (``--parts``)."""

from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest

from benchmarks import compile_time, report
from mjx_ur5.cli import build_parser, config_from_args
from mjx_ur5.env import make_env
from mjx_ur5.training.loop import batched_env, plan_train_state


def test_startup_counts_the_largest_of_the_parallel_compiles():
    phases = {"init_lower_s": 2.0, "iteration_lower_s": 3.0, "eval_lower_s": 1.0,
              "iteration_compile_s": 20.0, "eval_compile_s": 8.0, "init_s": 4.0}
    assert compile_time.startup_seconds(phases) == 26.0
    phases["eval_compile_s"] = 25.0
    assert compile_time.startup_seconds(phases) == 31.0
    phases["init_s"] = 27.0
    assert compile_time.startup_seconds(phases) == 33.0


def test_a_flag_set_xla_refuses_is_recorded_not_raised():
    result = compile_time.run_set("--xla_mjx_ur5_no_such_flag=1", [], iterations=1,
                                  timeout=120)
    assert result["xla_flags"] == "--xla_mjx_ur5_no_such_flag=1"
    assert result["error"].startswith("exit ")


def test_flag_sets_that_start_with_dashes_are_parsed_as_values():
    args = compile_time.build_parser().parse_args(
        ["--json", "out.json", "--xla-flags=default",
         "--xla-flags=--xla_gpu_autotune_level=0 --xla_gpu_enable_command_buffer="])
    assert args.xla_flags == ["default",
                              "--xla_gpu_autotune_level=0 --xla_gpu_enable_command_buffer="]
    assert compile_time.build_parser().parse_args(["--json", "x"]).xla_flags is None


def test_parts_first_without_parts_is_refused(monkeypatch, capsys):
    monkeypatch.setattr("sys.argv", ["compile_time.py", "--json", "x.json", "--parts-first"])
    with pytest.raises(SystemExit) as stop:
        compile_time.main()
    assert stop.value.code == 2
    assert "give --parts too" in capsys.readouterr().err


def test_parts_are_the_iterations_env_steps_and_updates():
    """``--parts``: the env part steps the batch as the iteration's env steps do (and without
    resets as the plain batched step does), the update part changes the learner, and the
    renderer adds their table."""
    cfg = config_from_args(build_parser("", "cpu").parse_args(
        ["--num-envs", "4", "--steps-per-iteration", "2", "--batch-size", "8",
         "--buffer-size", "1000", "--actor-hidden", "8", "--critic-hidden", "8"]), "cpu")
    env = make_env(cfg.env)
    shape, build = plan_train_state(env, cfg)
    state = build()
    parts = compile_time.iteration_parts(env, cfg, shape)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (2, 4, env.action_size),
                                 minval=-1.0, maxval=1.0)
    program, _ = parts["env_part"]
    stepped, _ = program(state.env_state, actions)
    step = jax.jit(batched_env(env, cfg).step)
    expected = step(step(state.env_state, actions[0]), actions[1])
    np.testing.assert_allclose(stepped.obs, expected.obs, rtol=1e-5, atol=1e-6)
    program, _ = parts["step_part"]  # no resets: where an episode ended, it stays ended
    unreset, _ = program(state.env_state, actions)
    plain = jax.jit(jax.vmap(env.step))
    np.testing.assert_allclose(unreset.obs, plain(plain(state.env_state, actions[0]),
                                                  actions[1]).obs, rtol=1e-5, atol=1e-6)
    program, _ = parts["update_part"]
    learner, losses = program(state.learner, state.buffer, state.normalizer,
                              jax.random.PRNGKey(2))
    assert losses.shape == (cfg.train.updates_per_iteration,)
    assert int(learner.updates) == cfg.train.updates_per_iteration
    # MJX's share: the physics of the K steps is their substeps of mjx.step, and the
    # kinematics part is mjx.kinematics on every env.
    data = state.env_state.pipeline_state
    program, _ = parts["physics_part"]
    moved = program(data)
    substeps = jax.jit(jax.vmap(env.physics_step))
    expected = data
    for _ in range(cfg.train.steps_per_iteration * cfg.env.physics_substeps):
        expected = substeps(expected)
    np.testing.assert_allclose(moved.qpos, expected.qpos, rtol=1e-5, atol=1e-6)
    program, _ = parts["kinematics_part"]
    posed = program(data)
    for i in range(cfg.train.num_envs):  # against C MuJoCo's body poses at each env's qpos
        c_data = mujoco.MjData(env.mj_model)
        c_data.qpos[:] = np.asarray(data.qpos[i])
        c_data.mocap_pos[:] = np.asarray(data.mocap_pos[i])
        mujoco.mj_kinematics(env.mj_model, c_data)
        np.testing.assert_allclose(np.asarray(posed.xpos[i]), c_data.xpos, atol=1e-5)
    row = {"xla_flags": None, "iteration_compile_s": 9.0, "env_part_compile_s": 4.3,
           "step_part_compile_s": 2.1, "update_part_compile_s": 3.5,
           "physics_part_compile_s": 1.8, "kinematics_part_compile_s": 0.9}
    table = report.render_compile_time({"benchmark": "compile_time", "results": [
        {**row, "algo": "ddpg", "num_envs": 4, "batch_size": 8, "steps_per_iteration": 2,
         "updates_per_iteration": 2, "num_eval_targets": 4, "iteration_ms": 1.0,
         "env_steps_per_s": 1.0, "updates_per_s": 1.0}]})
    assert "| (none) | 9.0 | 4.3 | 2.1 | 3.5 | 1.8 | 0.9 |" in table
