"""The exported policy (mjx_ur5.deploy, python -m mjx_ur5.export): plain arrays and ONNX give
the JAX actor's actions, with the normaliser folded in, and policy.json describes them."""

from __future__ import annotations

import json

import jax
import numpy as np
import onnx
import pytest

from mjx_ur5.checkpoints import Checkpointer
from mjx_ur5.config import RunConfig, TrainConfig
from mjx_ur5.deploy import Policy, PolicyError
from mjx_ur5.deploy.policy import JSON_NAME, NPZ_NAME, ONNX_NAME
from mjx_ur5.env import OBS_SIZE, EnvConfig
from mjx_ur5.env.reach import observation_size
from mjx_ur5.evaluation.evaluate import checkpoint_actor
from mjx_ur5.evaluation.policy import load_policy
from mjx_ur5.export import main as export_main
from mjx_ur5.learner import LearnerConfig, Normalizer, init_learner

STEP = 64


def _run_dir(tmp_path, action_mode="absolute", normalize=True, **env):
    """A run directory with one checkpoint of random networks and a non-trivial normaliser
    (``env``: more EnvConfig fields, which set the observation's size)."""
    env_cfg = EnvConfig(action_mode=action_mode, **env)
    obs_size = observation_size(env_cfg)
    cfg = RunConfig(env=env_cfg,
                    learner=LearnerConfig(actor_hidden=(32, 24), critic_hidden=(8,)),
                    train=TrainConfig(normalize_observations=normalize))
    learner = init_learner(jax.random.PRNGKey(3), cfg.learner, obs_size, 4)
    rng = np.random.default_rng(0)
    norm = Normalizer(mean=rng.normal(0, 0.5, obs_size).astype(np.float32),
                      var=rng.uniform(0.01, 2.0, obs_size).astype(np.float32),
                      count=np.float32(1000.0), enabled=normalize)
    run = tmp_path / "run"
    ckpt = Checkpointer(run)
    ckpt.save(STEP, {"unused": np.zeros(1)},
              {"actor_params": learner.actor_params, "normalizer": norm}, cfg)
    ckpt.close()
    return run


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("deploy")
    run = _run_dir(root)
    out = root / "export"
    assert export_main(["--checkpoint", str(run), "--out", str(out)], log=lambda s: None) == 0
    return run, out


def _random_obs(policy, n, scale=1.0, seed=1):
    mean = np.asarray(policy.normalizer.mean)
    std = np.sqrt(np.asarray(policy.normalizer.var) + 1e-8)
    rng = np.random.default_rng(seed)
    return (mean + scale * std * rng.normal(size=(n, OBS_SIZE))).astype(np.float32)


@pytest.mark.parametrize("backend", ["numpy", "onnx"])
def test_exported_actions_match_the_jax_policy(exported, backend):
    run, out = exported
    policy = load_policy(run, log=lambda s: None)
    act, params = checkpoint_actor(policy)
    deployed = Policy.load(out, backend)
    assert deployed.backend == backend and deployed.action_size == 4
    obs = _random_obs(policy, 2000)
    # far outside the statistics too: the clip at +-10 std acts there
    obs[:50] = _random_obs(policy, 50, scale=30.0, seed=2)
    want = np.asarray(jax.jit(act)(params, obs))
    got = deployed(obs)
    assert got.dtype == np.float32 and got.shape == (2000, 4)
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    assert np.abs(got).max() <= 1.0
    # one observation in, one action out
    np.testing.assert_allclose(deployed(obs[7]), want[7], atol=1e-5, rtol=0)


def test_a_policy_without_normaliser_exports_too(tmp_path):
    run = _run_dir(tmp_path, action_mode="delta", normalize=False)
    out = tmp_path / "export"
    assert export_main(["--checkpoint", str(run), "--out", str(out)], log=lambda s: None) == 0
    policy = load_policy(run, log=lambda s: None)
    act, params = checkpoint_actor(policy)
    obs = np.random.default_rng(4).normal(size=(100, OBS_SIZE)).astype(np.float32)
    want = np.asarray(jax.jit(act)(params, obs))
    for backend in ("numpy", "onnx"):
        np.testing.assert_allclose(Policy.load(out, backend)(obs), want, atol=1e-5, rtol=0)
    assert Policy.load(out).meta["action"]["mode"] == "delta"


def test_a_policy_observing_the_servos_exports_its_25_values(tmp_path):
    run = _run_dir(tmp_path, observe_servo=True)
    out = tmp_path / "export"
    assert export_main(["--checkpoint", str(run), "--out", str(out)], log=lambda s: None) == 0
    act, params = checkpoint_actor(load_policy(run, log=lambda s: None))
    obs = np.random.default_rng(5).normal(size=(50, OBS_SIZE + 8)).astype(np.float32)
    want = np.asarray(jax.jit(act)(params, obs))
    for backend in ("numpy", "onnx"):
        np.testing.assert_allclose(Policy.load(out, backend)(obs), want, atol=1e-5, rtol=0)
    meta = Policy.load(out).meta["observation"]
    assert meta["size"] == 25
    assert meta["layout"]["servo_target_minus_angles"] == [17, 21]
    assert meta["layout"]["joint_velocities"] == [21, 25]


def test_an_obstacle_scenes_policy_is_refused_with_its_reason(tmp_path, capsys):
    run = _run_dir(tmp_path, scene="pillar.xml")
    with pytest.raises(SystemExit) as exit_info:
        export_main(["--checkpoint", str(run), "--out", str(tmp_path / "o")],
                    log=lambda s: None)
    assert exit_info.value.code == 2
    assert "obstacle scene 'pillar.xml'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_files_and_description(exported):
    run, out = exported
    assert {p.name for p in out.iterdir()} == {NPZ_NAME, ONNX_NAME, JSON_NAME}
    model = onnx.load(out / ONNX_NAME)
    onnx.checker.check_model(model)
    (inp,), (outp,) = model.graph.input, model.graph.output
    dims = lambda v: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]  # noqa
    assert (inp.name, dims(inp)) == ("observation", ["batch", OBS_SIZE])
    assert (outp.name, dims(outp)) == ("action", ["batch", 4])
    assert [n.op_type for n in model.graph.node][:3] == ["Sub", "Div", "Clip"]
    assert model.graph.node[-1].op_type == "Tanh"
    meta = json.loads((out / JSON_NAME).read_text())
    assert meta["source"]["step"] == STEP and meta["source"]["algo"] == "ddpg"
    assert meta["source"]["checkpoint"].endswith(f"checkpoints/{STEP}")
    assert meta["observation"]["layout"]["goal_distance"] == [16, 17]
    assert meta["action"]["mode"] == "absolute"
    assert meta["action"]["allowable_low"] == list(EnvConfig().allowable_low)
    assert meta["action"]["rate_limit"] == EnvConfig().max_joint_speed
    assert meta["control_dt"] == EnvConfig().control_dt
    assert EnvConfig(**{k: tuple(v) if isinstance(v, list) else v
                        for k, v in meta["env"].items()}) == EnvConfig()
    assert RunConfig.from_json(meta["run_config"]).learner.actor_hidden == (32, 24)
    assert meta["network"] == {"hidden": [32, 24], "activation": "relu", "output": "tanh"}
    # the file itself, not the folder, can be named
    assert Policy.load(out / ONNX_NAME).backend == "onnx"


def test_bad_paths_are_clear_errors(tmp_path, capsys):
    with pytest.raises(PolicyError, match="no exported policy"):
        Policy.load(tmp_path)
    with pytest.raises(PolicyError, match="backend"):
        Policy.load(tmp_path, "torch")
    with pytest.raises(SystemExit) as exit_info:
        export_main(["--checkpoint", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    assert exit_info.value.code == 2
    assert "error" in capsys.readouterr().err
