"""Imitation of the via-pose planner (``--teacher via``): the rounds' data, the fit, and the
run through train.py into a checkpoint that eval.py reads."""

from __future__ import annotations

import csv
import dataclasses
import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from benchmarks import obstacles as obstacles_benchmark
from mjx_ur5.baselines.via import NUM_VIA, ViaPlanner
from mjx_ur5.cli import build_parser, config_from_args
from mjx_ur5.config import RunConfig, TrainConfig
from mjx_ur5.env import make_env
from mjx_ur5.env.config import EnvConfig
from mjx_ur5.env.targets import valid_target_set_keys
from mjx_ur5.evaluation.main import main as eval_main
from mjx_ur5.evaluation.policy import load_policy
from mjx_ur5.evaluation.rollout import rollout, summarize
from mjx_ur5.learner.agent import init_learner, policy_action
from mjx_ur5.learner.normalizer import Normalizer
from mjx_ur5.training.imitate import (
    ImitationError,
    actor_head,
    beta,
    imitate,
    make_collect,
    make_fit,
    teacher_of,
)
from mjx_ur5.training.main import main as train_main

TINY = ["--scene", "pillar.xml", "--action-mode", "residual", "--teacher", "via",
        "--num-envs", "8", "--imitation-rounds", "2", "--imitation-updates", "30",
        "--batch-size", "64", "--actor-hidden", "32", "32", "--num-eval-targets", "4",
        "--episode-length", "40", "--no-progress"]


def _config(argv: list[str]) -> RunConfig:
    parser = build_parser("test", "cpu")
    return config_from_args(parser.parse_args(argv), "cpu")


def test_beta_schedule():
    """The planner drives every episode of round 0, half less a tenth per round after."""
    assert [round(beta(r), 6) for r in range(7)] == [1.0, 0.4, 0.3, 0.2, 0.1, 0.0, 0.0]


def test_round_with_the_planner_driving_is_the_planners_episodes():
    """With beta 1 the collected steps are the driving planner's own episodes (same resets,
    same commands): observations and labels match a rollout of ``ViaPlanner(drive=True)``
    step for step, and a step is kept exactly while its episode runs. With
    imitation_starts S the round ends with S more rows, all kept: the first states of the
    planner's resets of the round's third key, labelled with its first command."""
    starts = 5
    cfg = _config(TINY + ["--imitation-starts", str(starts)])
    env = make_env(cfg.env)
    teacher = ViaPlanner(env, seed=cfg.train.seed)
    n = env.action_size
    params = init_learner(jax.random.PRNGKey(0), cfg.learner, env.observation_size,
                          n).actor_params
    normalizer = Normalizer.create(env.observation_size)
    key = jax.random.PRNGKey(7)
    obs, label, alive, counts = make_collect(teacher, cfg)(params, normalizer, key, 1.0)
    n_envs, length = cfg.train.num_envs, cfg.env.episode_length
    rows = n_envs * length
    assert len(obs) == len(label) == len(alive) == rows + starts
    k_reset, _, k_starts = jax.random.split(key, 3)
    first = jax.vmap(teacher.reset)(jax.random.split(k_starts, starts))
    np.testing.assert_allclose(obs[rows:], first.obs, atol=1e-6)
    np.testing.assert_allclose(label[rows:], jax.vmap(teacher.command)(first), atol=1e-6)
    np.testing.assert_array_equal(alive[rows:], 1.0)
    obs = np.asarray(obs[:rows]).reshape(length, n_envs, -1)
    label = np.asarray(label[:rows]).reshape(length, n_envs, n)
    alive = np.asarray(alive[:rows]).reshape(length, n_envs)

    driver = ViaPlanner(env, seed=cfg.train.seed, drive=True)
    state = jax.vmap(driver.reset)(jax.random.split(k_reset, n_envs))
    running = np.ones(n_envs, bool)
    step = jax.jit(jax.vmap(driver.step))
    command = jax.jit(jax.vmap(driver.command))
    for t in range(length):
        np.testing.assert_array_equal(alive[t] > 0, running)
        np.testing.assert_allclose(obs[t][running], np.asarray(state.obs)[running], atol=1e-5)
        np.testing.assert_allclose(label[t][running], np.asarray(command(state))[running],
                                   atol=1e-6)
        state = step(state, jnp.zeros((n_envs, n)))
        running &= ~(np.asarray(state.done) > 0)
    assert int(counts["successes"]) + int(counts["collisions"]) <= n_envs
    with pytest.raises(ValueError, match="imitation_starts"):
        TrainConfig(imitation_starts=-1)


def test_starts_of_a_head_without_a_plan_come_from_the_envs_reset():
    """A head with ``start_label_of`` has its labelled starts reset by the env itself (no
    plan) and labelled by that function: the rows are the env's resets of the round's third
    key, whose observations are the planner's resets' too."""
    starts = 3
    cfg = _config(TINY + ["--imitation-starts", str(starts), "--num-envs", "2",
                          "--episode-length", "5"])
    env = make_env(cfg.env)
    teacher = ViaPlanner(env, seed=cfg.train.seed)
    head = dataclasses.replace(actor_head(cfg, teacher),
                               start_label_of=lambda state: state.info["goal_q"])
    params = head.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(3)
    obs, label, alive, _ = make_collect(teacher, cfg, head)(
        params, Normalizer.create(env.observation_size), key, 1.0)
    rows = 2 * 5
    assert len(obs) == len(label) == len(alive) == rows + starts
    keys = jax.random.split(jax.random.split(key, 3)[2], starts)
    first = jax.vmap(env.reset)(keys)
    np.testing.assert_allclose(label[rows:], first.info["goal_q"], atol=1e-6)
    np.testing.assert_allclose(obs[rows:], jax.vmap(teacher.reset)(keys).obs, atol=1e-6)
    np.testing.assert_array_equal(alive[rows:], 1.0)


def test_replans_change_the_labels_of_the_networks_episodes_and_nothing_else():
    """With the network driving every env, re-planning changes only what the steps are
    labelled with: the same key gives the same observations with ``imitation_replans`` 2
    as with 0, the first step's labels agree, and later labels differ (the untrained
    network leaves its plans' paths), with at most 2 re-plans a step."""
    argv = TINY + ["--scene", "clutter.xml", "--num-envs", "16", "--episode-length", "30"]
    runs = []
    for k in (0, 2):
        cfg = _config(argv + ["--imitation-replans", str(k)])
        env = make_env(cfg.env)
        teacher = ViaPlanner(env, seed=cfg.train.seed)
        params = init_learner(jax.random.PRNGKey(0), cfg.learner, env.observation_size,
                              env.action_size).actor_params
        runs.append(make_collect(teacher, cfg)(params, Normalizer.create(env.observation_size),
                                               jax.random.PRNGKey(4), 0.0))
    (obs0, label0, alive0, counts0), (obs2, label2, alive2, counts2) = runs
    np.testing.assert_array_equal(alive0, alive2)
    # To rounding: the two collections are compiled apart, and the observed joint
    # velocities carry it furthest.
    np.testing.assert_allclose(obs0, obs2, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(label0[:16], label2[:16], atol=1e-7)
    live = np.asarray(alive0) > 0
    assert (np.abs(np.asarray(label0) - np.asarray(label2)).max(-1)[live] > 1e-4).any()
    assert "replans" not in counts0
    assert 1 <= int(counts2["replans"]) <= 2 * 30
    with pytest.raises(ValueError, match="imitation_replans"):
        TrainConfig(imitation_replans=-1)
    with pytest.raises(ValueError, match="teacher_clearance_weight"):
        TrainConfig(teacher_clearance_weight=-0.5)


def test_fit_moves_the_actor_onto_its_labels():
    """The fit lowers the squared error to a fixed labelled set, drawing only from its first
    ``count`` rows (the rest of the arrays, labelled far off, never pull the actor)."""
    cfg = _config(TINY + ["--imitation-updates", "300"])
    n, obs_size, count = 4, 8, 256
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2 * count, obs_size)).astype(np.float32)
    labels = np.tanh(obs[:, :n] @ rng.normal(size=(n, n)).astype(np.float32) * 0.5)
    labels[count:] = 0.99  # beyond count: never drawn
    params = init_learner(jax.random.PRNGKey(1), cfg.learner, obs_size, n).actor_params
    optimizer = optax.adam(1e-3)
    normalizer = Normalizer.create(obs_size)

    def error(p, rows):
        own = policy_action(cfg.learner, p, normalizer.apply(jnp.asarray(obs[rows])), n)
        return float(jnp.square(own - labels[rows]).sum(-1).mean())

    def loss_fn(p, norm, o, label):
        return jnp.square(policy_action(cfg.learner, p, norm.apply(o), n) - label).sum(-1).mean()

    before = error(params, slice(0, count))
    fit = make_fit(cfg, optimizer, loss_fn)
    params, _, loss = fit(params, optimizer.init(params), normalizer, jnp.asarray(obs),
                          jnp.asarray(labels), count, jax.random.PRNGKey(2))
    after = error(params, slice(0, count))
    assert after < 0.25 * before
    assert abs(float(loss) - after) < 0.5 * before
    assert error(params, slice(count, 2 * count)) > after


def test_actor_head_fits_ddpg_actor_to_the_planners_commands():
    """The default head is DDPG's actor (same parameters as the learner's), labelled with
    the planner's command, and its loss is the squared error summed over joints."""
    cfg = _config(TINY)
    env = make_env(cfg.env)
    teacher = ViaPlanner(env, seed=0)
    head = actor_head(cfg, teacher)
    n = env.action_size
    params = head.init(jax.random.PRNGKey(4))
    want = init_learner(jax.random.PRNGKey(4), cfg.learner, env.observation_size, n)
    assert jax.tree.structure(params) == jax.tree.structure(want.actor_params)
    state = teacher.reset(jax.random.PRNGKey(5))
    label, command = head.label_of(state)
    np.testing.assert_array_equal(label, teacher.command(state))
    np.testing.assert_array_equal(command, label)
    assert head.label_shape == (n,)
    rng = np.random.default_rng(1)
    obs = jnp.asarray(rng.normal(size=(5, env.observation_size)), jnp.float32)
    labels = rng.uniform(-1, 1, size=(5, n)).astype(np.float32)
    normalizer = Normalizer.create(env.observation_size)
    own = np.asarray(policy_action(cfg.learner, params, obs, n))
    np.testing.assert_allclose(float(head.loss_fn(params, normalizer, obs, labels)),
                               ((own - labels) ** 2).sum(-1).mean(), rtol=1e-5)


def test_each_rounds_evaluation_runs_the_heads_own_policy(tmp_path):
    """``imitate`` judges a round by ``head.act``, not by DDPG's actor: a head that always
    commands the goal pose itself (residual 0) gets the held-out summary of the direct
    move on the same targets, whatever its fitted parameters."""
    cfg = _config(TINY + ["--imitation-rounds", "1"])
    env = make_env(cfg.env)

    def still_head(c, teacher):
        return dataclasses.replace(
            actor_head(c, teacher),
            act=lambda params, normalizer, obs: jnp.zeros((obs.shape[0], env.action_size)))

    result = imitate(cfg, tmp_path / "run", log=lambda line: None, make_head=still_head)
    keys = valid_target_set_keys(env, cfg.train.eval_seed, cfg.train.num_eval_targets)
    want = summarize(rollout(env, lambda obs: jnp.zeros((obs.shape[0], env.action_size)),
                             keys))
    assert set(result.summary) == set(want)
    for k, v in want.items():
        assert result.summary[k] == pytest.approx(float(v), abs=1e-6), k
    obs = jnp.zeros((3, env.observation_size))
    assert np.all(np.asarray(result.head.act(result.policy["actor_params"],
                                             result.policy["normalizer"], obs)) == 0)


def test_train_py_teacher_run_writes_a_checkpoint_eval_reads(tmp_path, capsys):
    run_dir = tmp_path / "run"
    # A collision margin wider than the standard one, which the judges can set back.
    assert train_main(TINY + ["--imitation-replans", "2", "--collision-margin", "0.008",
                              "--run-dir", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert "round 1:" in out and "done:" in out
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    # Each round's re-plans, as its log line gives them.
    logged = [int(n) for n in re.findall(r"(\d+) re-plans", out)]
    assert [int(r["replans"]) for r in rows] == logged and len(logged) == 2
    steps = [int(r["env_steps"]) for r in rows]
    assert 0 < steps[0] < steps[1] <= 2 * 8 * 40
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env_steps"] == steps[1] and summary["stopped_by"] == "budget"
    policy = load_policy(run_dir)
    assert policy.step == steps[1] and policy.config.train.teacher == "via"
    assert policy.config.env.action_mode == "residual"
    report = tmp_path / "eval.json"
    assert eval_main(["--checkpoint", str(run_dir), "--num-targets", "4",
                      "--json", str(report)]) == 0
    own = json.loads(report.read_text())
    assert own["num_targets"] == 4 and own["collision_margin"] == 0.008
    # Judged at the standard margin: eval.py's flag and the obstacles benchmark, which
    # judges every row so, give the same episodes the same outcomes.
    standard = EnvConfig.collision_margin
    assert eval_main(["--checkpoint", str(run_dir), "--num-targets", "4",
                      "--collision-margin", str(standard), "--json", str(report)]) == 0
    judged = json.loads(report.read_text())
    assert judged["collision_margin"] == standard
    assert f"judging collisions at {standard:g} m of clearance (trained at 0.008 m)" in \
        capsys.readouterr().out
    row = obstacles_benchmark.policy_row(run_dir, "pillar.xml", 0, 4)
    assert row["train_collision_margin"] == 0.008
    for key in ("success_rate", "pose_success_rate", "collision_rate"):
        assert row[key] == pytest.approx(judged[key]), key
    # Behind the shield, which slides by default: the report says so.
    assert eval_main(["--checkpoint", str(run_dir), "--num-targets", "4", "--shield", "0.01",
                      "--json", str(report)]) == 0
    shielded = json.loads(report.read_text())
    assert shielded["shield_margin"] == 0.01 and shielded["shield_slide"] is True
    captured = capsys.readouterr()
    assert "shield, keeping 0.01 m of clearance, sliding" in captured.out + captured.err
    # The same directory again is refused, and nothing in it changes.
    before = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    with pytest.raises(SystemExit) as exit_info:
        train_main(TINY + ["--run-dir", str(run_dir)])
    assert exit_info.value.code == 2
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == before


@pytest.mark.parametrize("argv, named", [
    (["--teacher", "via"], r"no(ne)? .*obstacles|has none"),
    (["--teacher", "via", "--scene", "pillar.xml", "--action-mode", "delta"], r"absolute"),
    (["--teacher", "foo"], r"--teacher"),
])
def test_teacher_flags_that_cannot_run_exit_2_in_one_line(argv, named, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        train_main(argv + ["--run-dir", str(tmp_path / "r"), "--no-progress"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert "error" in last and re.search(named, last), err


def test_imitation_config_refuses_resume_and_devices():
    with pytest.raises(ValueError, match="does not resume"):
        TrainConfig(teacher="via", resume=True, run_dir="x")
    with pytest.raises(ValueError, match="one device"):
        TrainConfig(teacher="via", devices=2)
    with pytest.raises(ValueError, match="teacher"):
        TrainConfig(teacher="rrt")


def test_the_teacher_is_the_via_planner_the_config_names():
    """``teacher_of`` builds imitate's planner: --teacher-vias via poses, drawn from the run's
    seed (fewer poses are the first of more), and the run's clearance weight. A negative
    count is refused, and a residual range the vias cannot be commanded with is an
    ImitationError."""
    few = teacher_of(_config(TINY + ["--teacher-vias", "8", "--teacher-clearance-weight", "5"]))
    default = teacher_of(_config(TINY))
    assert TrainConfig().teacher_vias == NUM_VIA == 64
    assert few.offsets.shape == (8, 4) and default.offsets.shape == (64, 4)
    np.testing.assert_array_equal(np.asarray(few.offsets), np.asarray(default.offsets[:8]))
    other_seed = teacher_of(_config(TINY + ["--seed", "1"]))
    assert not np.array_equal(np.asarray(other_seed.offsets), np.asarray(default.offsets))
    assert few.clearance_weight == 5.0 and default.clearance_weight == 0.0
    with pytest.raises(ValueError, match="teacher_vias"):
        TrainConfig(teacher_vias=-1)
    with pytest.raises(ImitationError, match="residual_range"):
        teacher_of(_config(TINY + ["--residual-range", "0.5"]))


def test_imitation_runs_get_a_run_name_of_their_own():
    """Without --run-dir a --teacher run goes to runs/imitate-via-<time>, a DDPG run to
    runs/ddpg-<time>."""
    from mjx_ur5.training.run import default_run_dir

    assert default_run_dir(_config(TINY)).name.startswith("imitate-via-")
    assert default_run_dir(_config(["--scene", "pillar.xml"])).name.startswith("ddpg-")

