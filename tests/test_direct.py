"""The no-planning baseline: the tool-down IK pose commanded at once."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from benchmarks import obstacles as obstacles_benchmark
from mjx_ur5.baselines.direct import NAME, direct_actor
from mjx_ur5.baselines.via import NAME as VIA
from mjx_ur5.env import make_env
from mjx_ur5.evaluation.evaluate import evaluate


def test_action_decodes_to_the_tool_down_goal():
    """The env's absolute mapping (low + (a + 1) / 2 (high - low)) turns the actor's action
    back into the IK pose of the observed target."""
    env = make_env()
    act, params = direct_actor(env)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 8))
    action = np.asarray(act(params, states.obs))
    low, high = np.asarray(env.cfg.allowable_low), np.asarray(env.cfg.allowable_high)
    commanded = low + (action + 1.0) / 2.0 * (high - low)
    for i in range(8):
        q, ok = env.tool_down_goal(states.pipeline_state.mocap_pos[i, 0])
        assert bool(ok)
        np.testing.assert_allclose(commanded[i], np.asarray(q[:4]), atol=1e-5)
    assert (np.abs(action) <= 1.0 + 1e-6).all()


def test_direct_move_reaches_every_free_space_target_given_time():
    """In free space nothing blocks the servos: with episodes long enough for the largest
    pan (3 pi at pi rad/s), every episode ends in pose success at the IK pose."""
    env = make_env(episode_length=400)
    act, params = direct_actor(env)
    result = evaluate(env, act, params, seed=0, num_targets=16)
    assert result.per_episode["pose_success"].all()


def test_direct_move_needs_the_absolute_action_mode():
    with pytest.raises(ValueError, match="absolute"):
        direct_actor(make_env(action_mode="delta"))


def test_obstacles_benchmark_reports_the_direct_move(tmp_path, capsys):
    """The benchmark without a run or OMPL: a direct-move row per scene, its rates
    consistent (pose success within arrival, collisions and successes apart), and with
    ``--shield`` the same move behind the safety shield, which never collides."""
    out = tmp_path / "obstacles.json"
    assert obstacles_benchmark.main(["--json", str(out), "--scene", "pillar.xml",
                                     "--num-targets", "8", "--planners", "--sps-envs", "0",
                                     "--shield", "0", "0.01", "--via-margin", "0.03"]) == 0
    report = json.loads(out.read_text())
    (scene,) = report["scenes"]
    row, shielded, via = scene["rows"]
    assert row["method"] == NAME and row["train_seconds"] is None
    assert row["shield_margin"] is None
    for r in (row, shielded):
        assert 0.0 <= r["pose_success_rate"] <= r["success_rate"] <= 1.0
        # An episode arrives, collides or runs out of time; some of the last stall.
        assert r["success_rate"] + r["collision_rate"] + r["timeout_rate"] == \
            pytest.approx(1.0, abs=1e-9)
        assert 0.0 <= r["stalled_rate"] <= r["timeout_rate"]
        # Pose success apart on the planner's detours and direct moves adds up to the whole.
        k = r["detoured_episodes"]
        parts = [(k, r["pose_success_rate_detoured"]), (8 - k, r["pose_success_rate_direct"])]
        assert sum(n * rate for n, rate in parts if n) / 8 == \
            pytest.approx(r["pose_success_rate"], abs=1e-9)
        assert r["seconds_per_query"] > 0
        phases = [r[f"eval_{phase}_seconds"] for phase in ("compile", "rollout", "recheck")]
        assert min(phases) > 0 and sum(phases) < r["eval_seconds"]
    assert row["detoured_episodes"] == shielded["detoured_episodes"]
    assert "detoured_episodes" not in via
    # The shield slides by default.
    assert shielded["method"] == NAME + " + sliding shield" and shielded["shield_margin"] == 0.01
    assert shielded["collision_rate"] == 0.0 and shielded["recheck_contact_rate"] == 0.0
    # The via-pose planner's row: its plan's time is part of each query's.
    assert via["method"] == VIA and via["shield_margin"] is None and via["via_margin"] == 0.03
    assert via["seconds_per_query"] > via["seconds_per_plan"] > 0
    assert 0.0 <= via["pose_success_rate"] <= via["success_rate"] <= 1.0
    # --no-shield-slide: the shielded rows hold instead, and say so.
    assert obstacles_benchmark.main(["--json", str(out), "--scene", "pillar.xml",
                                     "--num-targets", "8", "--sps-envs", "0", "--planners",
                                     "--shield", "0.01", "--no-shield-slide",
                                     "--no-via-planner"]) == 0
    (held,) = json.loads(out.read_text())["scenes"][0]["rows"]
    assert held["method"] == NAME + " + shield" and held["shield_slide"] is False
    assert held["collision_rate"] == 0.0 and held["recheck_contact_rate"] == 0.0
    assert shielded["shield_slide"] is True and row["shield_slide"] is None
    for bad, match in ((["--shield", "-1"], "--shield"), (["--via-margin", "0"], "--via-margin"),
                       (["--shield", "0", "--shield-slide"], "add --shield MARGIN")):
        with pytest.raises(SystemExit) as exit_info:
            obstacles_benchmark.main(["--json", str(out), "--scene", "pillar.xml", *bad])
        err = capsys.readouterr().err
        assert exit_info.value.code == 2 and match in err and "Traceback" not in err, err


def test_residual_mode_offsets_the_ik_pose():
    """'residual': the reset keeps the target's IK pose, a zero action servoes towards it at
    the rate limit, +-1 towards the pose offset by residual_range (clipped to the range)."""
    env = make_env(action_mode="residual", residual_range=0.5)
    state = env.reset(jax.random.PRNGKey(4))
    goal_q = np.asarray(state.info["goal_q"])
    q, ok = env.tool_down_goal(state.pipeline_state.mocap_pos[0])
    assert bool(ok)
    np.testing.assert_allclose(goal_q, np.asarray(q[:4]), atol=1e-6)
    low, high = np.asarray(env.cfg.allowable_low), np.asarray(env.cfg.allowable_high)
    max_step = env.cfg.max_joint_speed * env.cfg.control_dt
    start = np.asarray(state.info["joint_target"])
    for action, offset in ((0.0, 0.0), (1.0, 0.5), (-1.0, -0.5)):
        new = env.step(state, np.full(4, action, np.float32))
        aim = np.clip(goal_q + offset, low, high)
        np.testing.assert_allclose(np.asarray(new.info["joint_target"]),
                                   start + np.clip(aim - start, -max_step, max_step), atol=1e-6)


def test_zero_residual_is_the_direct_move():
    """In the pillar scene, the residual mode's zero action and the direct move in the
    absolute mode drive the same episodes to the same ends."""
    residual = make_env(scene="pillar.xml", action_mode="residual")
    absolute = make_env(scene="pillar.xml")
    act, params = direct_actor(absolute)
    direct = evaluate(absolute, act, params, seed=0, num_targets=8).per_episode
    zero = evaluate(residual, lambda p, obs: jax.numpy.zeros((*obs.shape[:-1], 4)), {},
                    seed=0, num_targets=8).per_episode
    for key in ("success", "pose_success", "collision", "steps"):
        np.testing.assert_array_equal(direct[key], zero[key])
    np.testing.assert_allclose(direct["final_distance"], zero["final_distance"], atol=1e-4)


def test_residual_mode_is_refused_where_it_cannot_run(tmp_path):
    from mjx_ur5.gym_env.reach import UR5ReachEnv

    with pytest.raises(ValueError, match="residual"):
        UR5ReachEnv(make_env(action_mode="residual").cfg)
    with pytest.raises(ValueError, match="actuated joints"):
        make_env(action_mode="residual", actuated_joints=("shoulder_pan", "shoulder_lift",
                                                          "elbow"),
                 allowable_low=(-3.0, -2.3, 0.0), allowable_high=(3.0, 0.0, 2.8),
                 home=(0.0, -1.5, 1.5), held_joints=("wrist_1", "wrist_2", "wrist_3"),
                 held_positions=(-1.5, -1.5, 0.0))


def test_obstacles_benchmark_rates_only_writes_rates_and_no_rows(tmp_path, monkeypatch):
    """--rates-only: each scene's entry holds its env steps/s against free space (on the
    --sps-physics asked for) and no rows (the rates themselves come from ``env_rates``,
    stood in for here: the ratio is what the benchmark computes from them); without
    --sps-envs it is refused."""
    asked = []

    def rates(scenes, num_envs, physics):
        asked.append((scenes, num_envs, physics))
        return {"reach.xml": {"default": 1000.0, "reset_all": 1000.0},
                "pillar.xml": {"default": 600.0, "reset_all": 300.0}}
    monkeypatch.setattr(obstacles_benchmark, "env_rates", rates)
    out = tmp_path / "rates.json"
    assert obstacles_benchmark.main(["--json", str(out), "--scene", "pillar.xml",
                                     "--rates-only", "--sps-envs", "32",
                                     "--sps-physics", "chain"]) == 0
    assert asked == [(["reach.xml", "pillar.xml"], 32, "chain")]
    (scene,) = json.loads(out.read_text())["scenes"]
    assert scene["rows"] == [] and scene["sps_envs"] == 32 and scene["sps_physics"] == "chain"
    assert scene["env_steps_per_s"] == 600.0 and scene["env_steps_per_s_reset_all"] == 300.0
    assert scene["sps_ratio"] == pytest.approx(0.6)
    with pytest.raises(SystemExit):
        obstacles_benchmark.main(["--json", str(out), "--scene", "pillar.xml", "--rates-only",
                                  "--sps-envs", "0"])


def test_env_rates_time_every_scene_and_say_each_compile(capsys):
    """The rates themselves: free space once (its batch resets every env anyway), an
    obstacle scene under training's batch and under resets of every env, each rate positive,
    and one line per compiled rollout as it is ready."""
    rates = obstacles_benchmark.env_rates(["reach.xml", "pillar.xml"], num_envs=2, chunk=2,
                                          repeats=1, physics="chain")
    assert set(rates) == {"reach.xml", "pillar.xml"}
    assert rates["reach.xml"]["default"] == rates["reach.xml"]["reset_all"] > 0
    assert rates["pillar.xml"]["default"] > 0 and rates["pillar.xml"]["reset_all"] > 0
    lines = [line for line in capsys.readouterr().out.splitlines() if "env rate:" in line]
    assert [line.split("env rate: ")[1].split(" compiled")[0] for line in lines] == \
        ["reach.xml (default resets)", "pillar.xml (default resets)",
         "pillar.xml (reset_all resets)"]
