"""Evaluation metrics against hand-computed cases: Wilson intervals, jerk of polynomial motion,
joint-limit excess, path length, orientation angle, trial rates, Table 1 markdown."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mjx_ur5.env import EnvConfig
from mjx_ur5.evaluation import metrics, report
from mjx_ur5.evaluation.render import choose_episodes

Z = metrics.Z_95


def test_wilson_interval_known_values():
    # At 0 and n successes the interval has closed forms: [0, z^2/(n+z^2)], [n/(n+z^2), 1].
    assert metrics.wilson_interval(0, 10) == (0.0, pytest.approx(Z**2 / (10 + Z**2)))
    assert metrics.wilson_interval(10, 10) == (pytest.approx(10 / (10 + Z**2)), 1.0)
    # Published values (e.g. scipy.stats.binomtest(k, n).proportion_ci(method='wilson')).
    assert metrics.wilson_interval(8, 10) == pytest.approx((0.4901624715, 0.9433178485))
    assert metrics.wilson_interval(3, 40) == pytest.approx((0.0258360258, 0.1986423352))
    low, high = metrics.wilson_interval(31, 40)
    assert (1 - high, 1 - low) == pytest.approx(metrics.wilson_interval(9, 40))
    for bad in ((1, 0), (-1, 5), (6, 5)):
        with pytest.raises(ValueError):
            metrics.wilson_interval(*bad)


def test_jerk_of_a_cubic_is_exact():
    dt = 0.01
    t = np.arange(12) * dt
    a = np.array([2.0, -3.0, 0.5])
    q = a * t[:, None] ** 3 + 0.7 * t[:, None] ** 2 - t[:, None] + 1.0
    np.testing.assert_allclose(metrics.jerk(q, dt), np.tile(6 * a, (9, 1)), rtol=1e-6)


def test_jerk_of_a_quartic_is_the_forward_difference():
    # q = t^4: q(t+3h) - 3q(t+2h) + 3q(t+h) - q(t) = 24 t h^3 + 36 h^4, divided by h^3.
    dt = 0.01
    t = np.arange(10) * dt
    jerk = metrics.jerk(t[:, None] ** 4, dt)[:, 0]
    np.testing.assert_allclose(jerk, 24 * t[:7] + 36 * dt, rtol=1e-6)


def test_jerk_stats_use_only_the_alive_part_of_each_episode():
    dt = 0.01
    t = np.arange(11) * dt                          # T = 10 control steps
    a = np.array([1.0, 2.0])
    cubic = a * t[:, None] ** 3
    frozen = cubic.copy()
    frozen[7:] = cubic[6]                           # episode ended after 6 steps
    short = cubic.copy()
    short[3:] = cubic[2]                            # 2 steps: too short for a jerk
    q = np.stack([cubic, frozen, short], axis=1)   # (11, 3, 2)
    rms, peak = metrics.jerk_stats(q, dt, np.array([10, 6, 2]))
    expected = 6 * np.linalg.norm(a)
    np.testing.assert_allclose(rms[:2], expected, rtol=1e-6)
    np.testing.assert_allclose(peak[:2], expected, rtol=1e-6)
    assert rms[2] == peak[2] == 0.0
    # Counting the frozen tail would add the stop's large jerk.
    assert metrics.jerk_stats(q[:, 1:2], dt, np.array([10]))[1][0] > 10 * expected


def test_limit_excess_counts_samples_outside_in_the_envs_precision():
    low, high = (-math.pi, 0.0), (math.pi, 2.8)
    q = np.zeros((6, 2, 2), np.float32)
    q[:, :, 1] = 1.0
    q[2, 0] = (np.float32(math.pi), 1.0)            # on the float32 bound: inside
    q[3, 0] = (3.3, 1.0)                            # pi + 0.158 outside
    q[4, 0] = (0.0, -0.05)                          # 0.05 below the second joint's low
    q[5, 1] = (0.0, 3.5)                            # episode 1 has ended by then: ignored
    excess, count = metrics.limit_excess(q, low, high, np.array([5, 4]))
    np.testing.assert_allclose(excess, [3.3 - np.float32(math.pi), 0.0], rtol=1e-6)
    np.testing.assert_array_equal(count, [2, 0])


def test_path_length_of_a_polyline():
    points = np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12], [3, 4, 12], [9, 9, 9]], float)
    both = np.stack([points, points], axis=1)       # (5, 2, 3)
    np.testing.assert_allclose(metrics.path_length(both, np.array([3, 1])), [17.0, 5.0])


def test_orientation_angle_from_the_norm_to_down():
    err = np.array([0.0, math.sqrt(2.0), 2.0, 2.0 + 1e-7])
    np.testing.assert_allclose(metrics.orientation_angle(err), [0, math.pi / 2, math.pi, math.pi])


def test_trial_summaries_and_stats():
    success = np.array([True] * 8 + [False] * 2 + [True] * 10)
    out = metrics.trial_summaries(success, (10, 20))
    assert out["10"]["rate"] == 0.8 and out["10"]["ci95"] == pytest.approx([0.49016, 0.94332],
                                                                           abs=1e-5)
    assert out["20"] == metrics.success_summary(success)
    with pytest.raises(ValueError, match="trials 21"):
        metrics.trial_summaries(success, (21,))
    assert metrics.stats(np.array([np.nan, np.nan])) is None
    assert metrics.stats(np.array([1.0, np.nan, 3.0])) == {"mean": 2.0, "median": 2.0,
                                                          "p95": pytest.approx(2.9), "max": 3.0}
    assert report.default_trials(25) == (10, 20) and report.default_trials(5) == ()


def test_choose_episodes_alternates_half_planes_successes_first():
    sides = np.array(["right", "right", "left", "right", "left", "left"])
    success = np.array([False, True, False, True, True, False])
    assert choose_episodes(success, sides, 4) == [1, 4, 3, 2]
    assert choose_episodes(success, np.array(["left"] * 6), 3) == [1, 3, 4]


def _eval_report(algo="td3", step=1000, rates=(1.0, 0.95), rate=0.9, n=40, pose=None):
    pose_fields = {} if pose is None else {"pose_success_rate": pose[2],
                                           "pose_trials": {"10": pose[0], "20": pose[1]}}
    return {"kind": report.KIND, "algo": algo, "step": step, "seed": 0, "num_targets": n,
            "success_rate": rate, "trials": {"10": rates[0], "20": rates[1]}, **pose_fields,
            "metrics": {"time_to_arrival": {"median": 0.8}, "jerk_rms": {"median": 900.0},
                        "jerk_max": {"median": 4000.0}, "ee_path_length": {"median": 0.6},
                        "episodes_outside_allowable": 0, "limit_excess_max": {"max": 0.0},
                        "limit_stops": 3}}


def test_table_1_markdown_with_full_and_minimal_ompl_files():
    rows = [{"planner": "RRTConnect", "time_limit": 1.0, "index": i, "success": i % 4 != 0,
             "pose_success": i % 4 != 0 and i % 5 != 1, "jerk_rms": 2000.0 + i,
             "limit_excess_steps": int(i == 3), "limit_excess_max": 0.5 * (i == 3)}
            for i in range(40)]
    full = {"kind": "ompl_sweep", "seed": 0, "num_targets": 40, "success_rate": 0.75,
            "trials": {"10": 0.7, "20": 0.75, "40": 0.75},
            "primary": {"planner": "RRTConnect", "time_limit": 1.0},
            "runs": [{"planner": "RRTConnect", "time_limit": 1.0, "num_targets": 40,
                      "success_rate": 0.75, "trials": {"10": 0.7, "20": 0.75},
                      "jerk_rms": {"median": 2019.5}, "episodes_outside_allowable": 1}],
            "rows": rows}
    minimal = {"kind": "ompl_sweep", "seed": 0, "num_targets": 40, "success_rate": 0.5}
    text = report.markdown_comparison(_eval_report(pose=(0.9, 0.9, 0.8)), [full, minimal],
                                      [_eval_report("ddpg", 2000, (0.9, 0.9), 0.85)])
    lines = [line for line in text.splitlines() if line.startswith("| ") and "---" not in line]
    # Pose success first; a file without it (the minimal OMPL one, the DDPG report) has '-'.
    assert lines[0] == "| Method | 10 trials | 20 trials | 40 targets |"
    # Episodes miss arrival at i % 4 == 0 and pose at i % 5 == 1 too: 5 of the first 10 and
    # 12 of the first 20 have pose success; the run's summary has no pose rate.
    assert lines[1] == "| OMPL RRTConnect 1 s | 50.0 [23.7, 76.3] | 60.0 [38.7, 78.1] | - |"
    assert lines[2] == "| OMPL | - | - | - |"
    assert lines[3].startswith("| TD3 (1,000 env steps) | 90.0 [59.6, 98.2] | 90.0 [69.9, 97.2]")
    assert lines[3].endswith("| 80.0 [65.2, 89.5] |")
    assert lines[4] == "| DDPG (2,000 env steps) | - | - | - |"
    lines = lines[5:]
    assert lines[0] == "| Method | 10 trials | 20 trials | 40 targets |"
    assert lines[1].startswith("| OMPL RRTConnect 1 s | 70.0 [39.7, 89.2] | 75.0 [53.1, 88.8] |")
    assert lines[2] == "| OMPL | - | - | 50.0 [35.2, 64.8] |"
    assert lines[3].startswith("| TD3 (1,000 env steps) | 100.0 [72.2, 100.0] | 95.0 [76.4, 99.1]")
    assert lines[4].startswith("| DDPG (2,000 env steps) | 90.0")
    smooth = lines[5:]
    assert smooth[1] == "| OMPL RRTConnect 1 s | - | 2019.5 | - | - | 1 | 0.5 | - |"
    assert smooth[2] == "| OMPL | - | - | - | - | - | - | - |"
    assert smooth[3] == "| TD3 (1,000 env steps) | 0.80 | 900.0 | 4000.0 | 0.600 | 0 | 0 | 3 |"


def test_comparison_files_must_share_set_and_success_criterion(tmp_path):
    cfg = EnvConfig()
    good = {"kind": "ompl_sweep", "seed": 0, "num_targets": 40, "success_rate": 0.5}
    assert report.check_comparable(good, "x.json", "ompl_sweep", 0, 40, cfg) is good
    cases = [({"kind": report.KIND}, "pass other evaluations with --extra-eval"),
             ({"kind": "something"}, "has kind 'something'"),
             ({"seed": 1}, "seed 1 with 40 targets, this evaluation on seed 0 with 40"),
             ({"num_targets": 1000}, "same held-out set"),
             ({"config": {"env": {"arrive_threshold": 0.05}}}, "arrive_threshold 0.05 vs 0.02")]
    for change, message in cases:
        with pytest.raises(report.ReportError, match=message):
            report.check_comparable({**good, **change}, "x.json", "ompl_sweep", 0, 40, cfg)
    del good["success_rate"]
    with pytest.raises(report.ReportError, match="lacks the field 'success_rate'"):
        report.check_comparable(good, "x.json", "ompl_sweep", 0, 40, cfg)
    targets = np.array([[0.3, 0.2, 0.1], [0.4, -0.2, 0.2]])
    blob = {"rows": [{"index": 0, "target": [0.3, 0.2, 0.1]}, {"index": 1, "target": None}]}
    report.check_targets(blob, "x.json", targets, "--compare")
    blob["rows"][1]["target"] = [0.4, 0.2, 0.2]
    with pytest.raises(report.ReportError, match="faced other targets \\(episode 1"):
        report.check_targets(blob, "x.json", targets, "--compare")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(report.ReportError, match="is not JSON"):
        report.read_json(tmp_path / "bad.json", "--compare")
    with pytest.raises(report.ReportError, match="cannot read --compare"):
        report.read_json(tmp_path / "missing.json", "--compare")


def test_failure_breakdown_bins_by_start_distance_and_names_the_failures():
    per_episode = {
        "success": np.array([True, False, True, True, False, False, True]),
        "initial_distance": np.array([0.2, 0.4, 0.5, 0.9, 1.1, 1.3, 1.25]),
        "final_orientation_angle_deg": np.array([1.0, 10.0, 2.0, 3.0, 150.0, 91.0, 0.5]),
        "limit_stops": np.array([0, 3, 0, 1, 0, 0, 0]),
        "final_distance": np.array([0.01, 0.05, 0.01, 0.015, 0.2, 0.11, 0.019]),
    }
    out = metrics.failure_breakdown(per_episode, edges=(0.5, 1.0, 1.2))
    # [0, 0.5): 0.2 ok, 0.4 failed; [0.5, 1.0): 0.5 and 0.9 ok; [1.0, 1.2): 1.1 failed;
    # [1.2, inf): 1.3 failed, 1.25 ok.
    assert [(b["from"], b["to"], b["episodes"], b["successes"]) for b in out["by_start_distance"]] \
        == [(0.0, 0.5, 2, 1), (0.5, 1.0, 2, 2), (1.0, 1.2, 1, 0), (1.2, None, 2, 1)]
    assert [b["rate"] for b in out["by_start_distance"]] == [0.5, 1.0, 0.0, 0.5]
    assert out["failures"] == 3
    assert out["tool_flipped"] == 2      # 150 and 91 degrees; the success at 0.5 deg not counted
    assert out["limit_stopped"] == 1     # the failure with 3 stops; the success with 1 not counted
    assert out["final_distance"]["median"] == pytest.approx(0.11)
    assert out["final_distance"]["max"] == pytest.approx(0.2)
    empty = metrics.failure_breakdown(per_episode, edges=(5.0,))
    assert empty["by_start_distance"][1] == {"from": 5.0, "to": None, "episodes": 0,
                                             "successes": 0, "rate": None,
                                             "pose_successes": 0, "pose_rate": None}
    with pytest.raises(ValueError, match="must increase"):
        metrics.failure_breakdown(per_episode, edges=(1.0, 0.5))
    text = report.failure_lines(out)
    assert text[0].startswith("arrival by start distance: 0.0-0.5 m 50.0% (2) | ")
    assert "1.2+ m 50.0% (2)" in text[0]
    assert text[1].startswith("3 failures: 2 end with the tool flipped")
    assert "median 110 mm, max 200 mm" in text[1]


def test_stalled_episodes_timed_out_at_rest():
    """An episode stalls when it timed out and no joint moved more than STALL_RAD over its
    last STALL_STEPS steps: one at rest, one still moving (one joint by 0.02 rad), one at
    rest that did not time out, one that moved early and then rested for the whole window."""
    T, w = 30, metrics.STALL_STEPS
    q = np.zeros((T + 1, 4, 4))
    q[:, 1, 2] = np.linspace(0.0, 0.02 * T / w, T + 1)      # 0.02 rad per window: moving
    q[: T - w, 3, 0] = np.linspace(-1.0, 0.5, T - w)        # moved, then held from T - w on
    q[T - w:, 3, 0] = 0.5 + 0.5 * metrics.STALL_RAD
    timed_out = np.array([True, True, False, True])
    assert metrics.stalled(q, timed_out).tolist() == [True, False, False, True]
    # A trajectory shorter than the window is measured from its start.
    assert metrics.stalled(q[:5], timed_out).tolist() == [True, True, False, False]
    per_episode = {
        "success": np.array([False, False, True, False]),
        "initial_distance": np.array([0.2, 0.4, 0.5, 0.9]),
        "final_orientation_angle_deg": np.zeros(4), "limit_stops": np.zeros(4),
        "final_distance": np.array([0.3, 0.2, 0.01, 0.4]),
        "timed_out": timed_out, "stalled": metrics.stalled(q, timed_out)}
    out = metrics.failure_breakdown(per_episode)
    assert (out["failures"], out["timed_out"], out["stalled"]) == (3, 3, 2)
    assert "3 ran out of time without arriving or colliding; 2 of them ended at rest" in \
        "\n".join(report.failure_lines(out))


def test_pose_failures_are_named_far_tilted_or_both():
    # Hand-built episodes, o_th = 0.1: (arrived, pose success, final |o_e - o_d|).
    per_episode = {
        "success": np.array([True, True, False, False, False, True]),
        "pose_success": np.array([True, False, False, False, False, True]),
        "final_orientation_error": np.array([0.02, 0.3, 0.05, 0.5, 1.9, 0.09]),
        "initial_distance": np.array([0.2, 0.4, 0.5, 0.9, 1.1, 1.3]),
        "final_orientation_angle_deg": np.zeros(6), "limit_stops": np.zeros(6),
        "final_distance": np.array([0.01, 0.01, 0.3, 0.2, 0.4, 0.015]),
    }
    assert metrics.pose_failure_causes(per_episode, 0.1) == {"tilted": 1, "far": 1, "both": 2}
    out = metrics.failure_breakdown(per_episode, orientation_threshold=0.1)
    assert out["pose_failures"] == {"tilted": 1, "far": 1, "both": 2}
    assert [b["pose_successes"] for b in out["by_start_distance"]] == [1, 0, 0, 0, 1]
    assert "1 arrived tilted, 1 far (tool down), 2 far and tilted" in \
        "\n".join(report.failure_lines(out))


def test_closest_distance_and_receding_steps_of_a_circling_failure():
    """Hand-built goal distances (T+1 = 6 samples, three episodes): one closing steadily and
    ending early (steps 3: samples past its end ignored), one that comes to 2.5 cm and then
    circles (away on 2 of its 5 steps), one that stands still (growth below RECEDING_M)."""
    d = np.array([[0.30, 0.50, 0.20],
                  [0.20, 0.10, 0.20 + 0.5 * metrics.RECEDING_M],
                  [0.10, 0.025, 0.20],
                  [0.015, 0.06, 0.20],
                  [0.90, 0.03, 0.20],
                  [0.00, 0.08, 0.20]])
    steps = np.array([3, 5, 5])
    assert metrics.closest_distance(d, steps).tolist() == pytest.approx([0.015, 0.025, 0.20])
    assert metrics.receding_fraction(d, steps).tolist() == pytest.approx([0.0, 0.4, 0.0])
    # d[3] 0.06 > 0.025, d[5] 0.08 > 0.03: two of five steps; d[4] 0.03 < 0.06 is closing.
    assert np.isnan(metrics.receding_fraction(d, np.array([0, 5, 5]))[0])
    per_episode = {
        "success": np.array([True, False, False]),
        "initial_distance": d[0], "final_orientation_angle_deg": np.zeros(3),
        "limit_stops": np.zeros(3), "final_distance": np.array([0.015, 0.08, 0.20]),
        "closest_distance": metrics.closest_distance(d, steps),
        "receding_fraction": metrics.receding_fraction(d, steps)}
    out = metrics.failure_breakdown(per_episode)
    assert out["closest_distance"]["median"] == pytest.approx(0.1125)   # of 0.025 and 0.20
    assert out["receding_fraction"] == {"failures": pytest.approx(0.2), "successes": 0.0}
    assert ("the failures came within 112 mm of their targets (median) and moved away on 20% "
            "of their steps (successes: 0%)") in "\n".join(report.failure_lines(out))
