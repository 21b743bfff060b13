"""eval.py and the evaluation package on real rollouts: scripted policies with known outcomes,
the shared held-out target sets, rendering, a tiny trained run evaluated end to end through
eval.py, and the errors that bad checkpoints, comparison files and flags must give.

Compilation dominates on a 2-core CPU, so one open-loop rollout is compiled for all scripted
policies (same shapes), and one tiny training run serves every checkpoint test. That run
trains in a child process started when the module starts (XLA compiles on one core), so it
overlaps the scripted rollouts; the tests that need it come last and wait for it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest
from support import absolute_action, in_range_ik

from mjx_ur5.env import held_out_episodes, target_set_keys
from mjx_ur5.evaluation import main as eval_main
from mjx_ur5.evaluation import render, report
from mjx_ur5.evaluation.evaluate import evaluate
from mjx_ur5.jsonutil import dumps_report

ROOT = Path(__file__).resolve().parents[1]
SEED = 0
NUM_TARGETS = 24  # the scripted and the checkpoint evaluations share this set
TRAIN_FLAGS = ("--algo", "td3", "--num-envs", "4", "--total-env-steps", "64",
               "--steps-per-iteration", "4", "--learning-starts", "16", "--batch-size", "16",
               "--buffer-size", "256",
               "--actor-hidden", "16", "16", "--critic-hidden", "16", "16",
               "--eval-every", "64", "--checkpoint-every", "64", "--num-eval-targets", "4",
               "--no-progress")
# Child processes share the accelerator, if any, with this one.
CHILD_ENV = {**os.environ, "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}


@pytest.fixture(scope="module", autouse=True)
def training(tmp_path_factory):
    """``train.py`` on a tiny budget, running in the background: (process, run_dir, log)."""
    root = tmp_path_factory.mktemp("run")
    run_dir, log = root / "td3", root / "train.log"
    with open(log, "w") as out:
        process = subprocess.Popen(
            [sys.executable, str(ROOT / "train.py"), *TRAIN_FLAGS, "--run-dir", str(run_dir)],
            cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=CHILD_ENV)
    yield process, run_dir, log
    if process.poll() is None:
        process.kill()
        process.wait()


def open_loop(actions, obs):
    """Policy that plays fixed per-episode actions (num_targets, 4), whatever it observes."""
    return actions


@pytest.fixture(scope="module")
def episodes(env):
    """The held-out set as the OMPL sweep reads it (``held_out_episodes``)."""
    return held_out_episodes(env, SEED, NUM_TARGETS)


@pytest.fixture(scope="module")
def ik_eval(env, episodes):
    """Each episode aims straight at its target's in-range reach-down IK solution."""
    cfg = env.cfg
    goals = [in_range_ik(cfg, t, q[:4]) for t, q in zip(episodes["target"], episodes["start_q"])]
    assert all(g is not None for g in goals)
    actions = np.stack([absolute_action(cfg, g) for g in goals]).astype(np.float32)
    return evaluate(env, open_loop, jnp.asarray(actions), SEED, NUM_TARGETS)


@pytest.fixture(scope="module")
def still_eval(env, episodes):
    """Each episode's action is its start angles: the arm never moves."""
    actions = np.stack([absolute_action(env.cfg, q[:4]) for q in episodes["start_q"]])
    return evaluate(env, open_loop, jnp.asarray(actions.astype(np.float32)), SEED, NUM_TARGETS)


def _report(evaluation, env, algo):
    return report.build_report(evaluation, env.cfg, (10, 20), algo,
                               source={"checkpoint": None, "step": 0}, backend="cpu")


# --- scripted policies ---------------------------------------------------------------------
def test_ik_policy_arrives_everywhere_with_the_expected_metrics(env, ik_eval):
    m, cfg = ik_eval.per_episode, env.cfg
    assert m["success"].all()
    assert (m["final_distance"] < cfg.arrive_threshold).all()
    assert (m["steps"] < cfg.episode_length).all() and (m["steps"] > 0).all()
    np.testing.assert_allclose(m["time_to_arrival"], m["steps"] * cfg.control_dt)
    # Arrival happens on the way down to a pointing-down goal: nearly vertical by then.
    assert (m["final_orientation_angle_deg"] < 10.0).all()
    assert (m["limit_excess_max"] == 0).all() and (m["limit_excess_steps"] == 0).all()
    # The path is at least as long as the straight line it closes.
    assert (m["ee_path_length"] >= m["initial_distance"] - m["final_distance"] - 1e-6).all()
    assert np.isfinite(m["jerk_rms"]).all() and (m["jerk_rms"] > 0).all()
    assert (m["jerk_max"] >= m["jerk_rms"]).all()

    out = json.loads(dumps_report(_report(ik_eval, env, "ik")))
    assert out["success_rate"] == 1.0 and out["trials"] == {"10": 1.0, "20": 1.0}
    assert out["success_ci95"] == pytest.approx([NUM_TARGETS / (NUM_TARGETS + 1.96**2), 1.0],
                                                abs=1e-4)
    assert out["metrics"]["episodes_outside_allowable"] == 0
    assert out["metrics"]["time_to_arrival"]["max"] < cfg.episode_length * cfg.control_dt


def test_still_policy_fails_everywhere_and_keeps_its_distance(env, still_eval):
    m, cfg = still_eval.per_episode, env.cfg
    assert not m["success"].any()
    assert (m["steps"] == cfg.episode_length).all()
    assert np.isnan(m["time_to_arrival"]).all()
    np.testing.assert_allclose(m["final_distance"], m["initial_distance"], atol=1e-4)
    assert (m["initial_distance"] >= cfg.min_start_distance - 1e-6).all()
    assert (m["ee_path_length"] < 1e-3).all() and (m["jerk_max"] < 1.0).all()

    out = json.loads(dumps_report(_report(still_eval, env, "still")))
    assert out["success_rate"] == 0.0 and out["metrics"]["time_to_arrival"] is None
    assert all(row["time_to_arrival"] is None for row in out["rows"])
    assert out["rows"][3]["final_distance"] == pytest.approx(float(m["final_distance"][3]))


def test_targets_are_the_ompl_sweeps_and_depend_only_on_the_seed(env, episodes, ik_eval,
                                                                 still_eval):
    targets = np.asarray(ik_eval.trajectory.target)
    # The same targets, drawn by programs compiled apart: equal to rounding (m).
    np.testing.assert_allclose(targets, episodes["target"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(still_eval.trajectory.target, targets, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ik_eval.trajectory.joint_angles[0], episodes["start_q"][:, :4],
                               atol=1e-6)
    np.testing.assert_array_equal(target_set_keys(SEED, 10), target_set_keys(SEED, 24)[:10])
    stay = jnp.zeros((NUM_TARGETS, env.action_size))
    other = evaluate(env, open_loop, stay, SEED + 1, NUM_TARGETS)  # reuses the compilation
    assert other.compile_seconds < 0.5 * max(ik_eval.compile_seconds, 1.0)
    assert np.linalg.norm(np.asarray(other.trajectory.target) - targets, axis=1).min() > 1e-3


# --- rendering -----------------------------------------------------------------------------
def _gl_available() -> bool:
    try:
        render.check_gl()
    except render.RenderError:
        return False
    return True


def test_render_filmstrips_and_gif_of_both_half_planes(env, ik_eval, tmp_path):
    if not _gl_available():
        pytest.skip("no off-screen OpenGL here (see README: rendering)")
    from PIL import Image

    m = ik_eval.per_episode
    clips = render.make_clips(env.cfg, ik_eval.trajectory, m["success"], m["final_distance"], 2)
    assert {c.half_plane for c in clips} == {"left", "right"}
    # Every 5th state only: software OpenGL draws ~5 pictures/s, and the plumbing is the test.
    clips = [dataclasses.replace(c, joint_angles=c.joint_angles[::5]) for c in clips]
    written = render.render(env.cfg, clips, tmp_path)
    names = sorted(p.name for p in written)
    assert names == sorted([f"filmstrip_{c.index}.png" for c in clips]
                           + ["filmstrips.png", "episodes.gif"])
    width, height = render.FRAME_SIZE
    strip = Image.open(tmp_path / f"filmstrip_{clips[0].index}.png")
    assert strip.size == (5 * width + 4 * 4, height)
    pixels = np.asarray(strip.convert("RGB"), float)
    assert pixels.std() > 10  # a scene, not a blank canvas
    assert Image.open(tmp_path / "filmstrips.png").size == (strip.width, 2 * height + 6)
    gif = Image.open(tmp_path / "episodes.gif")
    assert gif.n_frames > 4


def test_missing_opengl_is_a_clear_error():
    with pytest.raises(render.RenderError, match="libegl1.*libosmesa6"):
        render.check_gl("no-such-backend")


# --- a tiny trained run, evaluated through eval.py -----------------------------------------
@pytest.fixture(scope="module")
def trained_run(training):
    """The run directory of the tiny training run, once it has finished."""
    process, run_dir, log = training
    code = process.wait(timeout=900)
    assert code == 0, log.read_text()[-3000:]
    return run_dir


def _ompl_file(tmp_path, episodes, **changes) -> Path:
    rows = [{"planner": "RRTConnect", "time_limit": 1.0, "index": i, "target": t.tolist(),
             "success": i % 5 != 0, "jerk_rms": 3000.0} for i, t in enumerate(episodes["target"])]
    blob = {"kind": "ompl_sweep", "version": 1, "seed": SEED, "num_targets": NUM_TARGETS,
            "primary": {"planner": "RRTConnect", "time_limit": 1.0}, "success_rate": 0.8,
            "trials": {"10": 0.8, "20": 0.8}, "rows": rows, **changes}
    path = tmp_path / "ompl.json"
    path.write_text(json.dumps(blob))
    return path


def test_train_then_eval_end_to_end(trained_run, env, episodes, ik_eval, tmp_path):
    out = tmp_path / "out" / "eval.json"
    extra = tmp_path / "ik.json"
    extra.write_text(dumps_report(_report(ik_eval, env, "ik")))
    lines = []
    code = eval_main.main(["--checkpoint", str(trained_run), "--num-targets", str(NUM_TARGETS),
                           "--seed", str(SEED), "--trials", "10", "20", "--json", str(out),
                           "--compare", str(_ompl_file(tmp_path, episodes)),
                           "--extra-eval", str(extra)], log=lines.append)
    assert code == 0
    stdout = "\n".join(lines)
    blob = json.loads(out.read_text())
    assert blob["kind"] == "mjx_ur5_eval" and blob["algo"] == "td3"
    assert blob["seed"] == SEED and blob["num_targets"] == NUM_TARGETS
    assert blob["step"] == 64 and blob["checkpoint"] == str(trained_run.resolve() /
                                                            "checkpoints" / "64")
    assert 0.0 <= blob["success_rate"] <= 1.0 and set(blob["trials"]) == {"10", "20"}
    assert blob["config"] == json.loads((trained_run / "config.json").read_text())
    for key in ("time_to_arrival", "final_distance", "final_orientation_angle_deg", "jerk_rms",
                "jerk_max", "limit_excess_max", "episodes_outside_allowable", "limit_stops",
                "ee_path_length"):
        assert key in blob["metrics"]
    bins = blob["failures"]["by_start_distance"]
    assert sum(b["episodes"] for b in bins) == NUM_TARGETS
    assert sum(b["successes"] for b in bins) == blob["successes"]
    assert blob["failures"]["failures"] == NUM_TARGETS - blob["successes"]
    assert "arrival by start distance: " in stdout
    assert len(blob["rows"]) == NUM_TARGETS
    assert np.allclose([r["target"] for r in blob["rows"]], episodes["target"], atol=1e-6)
    assert set(blob["rows"][0]) >= {"index", "success", "steps", "time_to_arrival",
                                    "final_distance", "final_orientation_angle_deg",
                                    "jerk_rms", "jerk_max", "limit_excess_max",
                                    "limit_excess_steps", "limit_stops", "ee_path_length"}
    assert 0.0 <= blob["pose_success_rate"] <= blob["success_rate"]
    assert blob["pose_successes"] == sum(r["pose_success"] for r in blob["rows"])
    assert set(blob["failures"]["pose_failures"]) == {"far", "tilted", "both"}
    assert sum(blob["failures"]["pose_failures"].values()) == \
        NUM_TARGETS - blob["pose_successes"]
    table = [line for line in stdout.splitlines() if line.startswith("| ")]
    # Pose success, then arrival; this OMPL file predates the pose columns.
    assert table[0] == f"| Method | 10 trials | 20 trials | {NUM_TARGETS} targets |"
    assert table[2] == "| OMPL RRTConnect 1 s | - | - | - |"
    assert table[3].startswith("| TD3 (64 env steps) |")
    assert table[4].startswith("| IK | 100.0 [72.2, 100.0] |")
    table = table[5:]
    assert table[0] == f"| Method | 10 trials | 20 trials | {NUM_TARGETS} targets |"
    assert table[2].startswith("| OMPL RRTConnect 1 s | 80.0 [49.0, 94.3] |")
    assert table[3].startswith("| TD3 (64 env steps) |")
    assert table[4].startswith("| IK | 100.0 [72.2, 100.0] |")
    assert "success " in stdout and "joint jerk RMS" in stdout


def test_eval_on_the_other_physics_gives_the_same_episodes(trained_run, tmp_path):
    """--physics chain judges the MJX-trained checkpoint on the serial-chain step of the same
    model: the same successes, and each episode's final distance within a millimetre."""
    reports = {}
    for physics in ("mjx", "chain"):
        out = tmp_path / f"{physics}.json"
        assert eval_main.main(["--checkpoint", str(trained_run), "--num-targets",
                               str(NUM_TARGETS), "--seed", str(SEED), "--json", str(out),
                               "--physics", physics], log=lambda _: None) == 0
        reports[physics] = json.loads(out.read_text())
    mjx_rows, chain_rows = reports["mjx"]["rows"], reports["chain"]["rows"]
    assert reports["mjx"]["physics"] == "mjx" and reports["chain"]["physics"] == "chain"
    assert [r["success"] for r in chain_rows] == [r["success"] for r in mjx_rows]
    np.testing.assert_allclose([r["final_distance"] for r in chain_rows],
                               [r["final_distance"] for r in mjx_rows], atol=1e-3)
    # The arm moved: the episodes end away from where they started.
    assert max(r["ee_path_length"] for r in mjx_rows) > 0.05


# --- errors: one line on stderr, status 2, no traceback -------------------------------------
def _fails(capsys, argv, match):
    with pytest.raises(SystemExit) as exit_info:
        eval_main.main([str(a) for a in argv], log=lambda _: None)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert err.count("\n") == 1 and err.startswith("eval.py: error: "), err
    assert "Traceback" not in err
    assert match in err, err


def _broken_checkpoints(run: Path, root: Path) -> dict[str, tuple[Path, str]]:
    """Checkpoints that must be refused, each with a phrase of its error message."""
    step = run / "checkpoints" / "64"
    cases = {"missing": (root / "nowhere", "does not exist")}
    (root / "empty").mkdir()
    cases["empty dir"] = (root / "empty", "not an mjx_ur5 run directory")
    (root / "no_steps" / "checkpoints").mkdir(parents=True)
    cases["no steps"] = (root / "no_steps", "holds no finished checkpoint")
    shutil.copytree(run, root / "partial")
    shutil.rmtree(root / "partial" / "checkpoints" / "64" / "policy")
    cases["no policy"] = (root / "partial", "is partial: missing ['policy']")
    manager = ocp.CheckpointManager((root / "foreign" / "checkpoints").resolve())
    manager.save(3, args=ocp.args.StandardSave({"w": np.ones(3)}))
    manager.wait_until_finished()
    manager.close()
    cases["foreign orbax run"] = (root / "foreign", "has no saved configuration")
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save((root / "plain").resolve(), {"w": np.ones(3)})
    checkpointer.wait_until_finished()
    cases["plain orbax checkpoint"] = (root / "plain", "not an mjx_ur5 run directory")
    shutil.copytree(run, root / "alien_config")
    (root / "alien_config" / "checkpoints" / "64" / "config" / "metadata").write_text("{}")
    cases["foreign config"] = (root / "alien_config", "not an mjx_ur5 run configuration")
    shutil.copytree(run, root / "wider")
    metadata = root / "wider" / "checkpoints" / "64" / "config" / "metadata"
    blob = json.loads(metadata.read_text())
    blob["learner"]["actor_hidden"] = [32, 32]
    metadata.write_text(json.dumps(blob))
    cases["other networks"] = (root / "wider", "does not match")
    cases["step dir without policy"] = (root / "partial" / "checkpoints" / "64", "partial")
    assert step.is_dir()
    return cases


def test_bad_checkpoints_are_refused(trained_run, tmp_path, capsys):
    for name, (path, match) in _broken_checkpoints(trained_run, tmp_path).items():
        try:
            _fails(capsys, ["--checkpoint", path, "--num-targets", 4], match)
        except AssertionError as err:
            raise AssertionError(f"{name}: {err}") from None


def test_bad_flags_and_comparison_files_are_refused(trained_run, episodes, tmp_path, capsys):
    run = ["--checkpoint", trained_run]
    _fails(capsys, [*run, "--num-targets", 0], "--num-targets must be >= 1")
    _fails(capsys, [*run, "--num-targets", 20, "--trials", 10, 40], "--trials 40")
    _fails(capsys, [*run, "--num-targets", "many"], "invalid int value")
    _fails(capsys, ["--num-targets", 4], "the following arguments are required: --checkpoint")
    (tmp_path / "file").write_text("")
    _fails(capsys, [*run, "--json", tmp_path / "file" / "eval.json"], "cannot write --json")
    _fails(capsys, [*run, "--json", tmp_path], "is a directory")
    n = ["--num-targets", NUM_TARGETS]
    wrong_kind = _ompl_file(tmp_path, episodes, kind="mjx_ur5_eval")
    _fails(capsys, [*run, *n, "--compare", wrong_kind], "pass other evaluations with --extra-eval")
    _fails(capsys, [*run, *n, "--compare", _ompl_file(tmp_path, episodes, seed=7)], "seed 7")
    _fails(capsys, [*run, "--num-targets", 30, "--compare", _ompl_file(tmp_path, episodes)],
           "same held-out set")
    _fails(capsys, [*run, *n, "--extra-eval", _ompl_file(tmp_path, episodes)],
           "pass OMPL sweeps with --compare")
    _fails(capsys, [*run, *n, "--compare", tmp_path / "absent.json"], "cannot read --compare")
    _fails(capsys, [*run, *n, "--shield", 0.01], "the shield checks obstacles")
    _fails(capsys, [*run, *n, "--shield-slide"], "add --shield MARGIN")
    _fails(capsys, [*run, *n, "--collision-margin", -0.01], "collision_margin must be >= 0")
    _fails(capsys, [*run, *n, "--collision-margin", 0.01], "reach.xml has none")


def test_render_without_opengl_fails_before_the_rollout(trained_run, tmp_path, capsys,
                                                       monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    _fails(capsys, ["--checkpoint", trained_run, "--render", tmp_path / "pictures"],
           "MuJoCo cannot render off-screen")


def test_eval_script_reports_errors_in_one_line(tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "eval.py"), "--checkpoint",
                             str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                            timeout=300, env={**CHILD_ENV, "JAX_PLATFORMS": "cpu"})
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"eval.py: error: {tmp_path.resolve()} is not an mjx_ur5 run directory (no "
        f"checkpoints/ inside); pass a run directory or a checkpoint step directory"]
