"""Benchmark reports: each renderer's cells, README refilling, and the PNG plots."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from benchmarks import plots, report

CPU = {"platform": "cpu", "device_kind": "cpu", "cpu_model": "Test CPU", "cpu_cores": 2}
GPU = {"platform": "gpu", "device_kind": "NVIDIA H100 80GB HBM3", "cpu_model": "Test CPU"}


def env_sps_document(device: dict, scale: float) -> dict:
    rows = [{"num_envs": n,
             "env": {"control_steps_per_s": scale * n, "physics_steps_per_s": 5 * scale * n,
                     "lower_s": 1.0, "compile_s": 2.0, "run_s": [0.5], "steps": 100},
             "raw": {"control_steps_per_s": 1.2 * scale * n,
                     "physics_steps_per_s": 6 * scale * n, "lower_s": 0.5, "compile_s": 1.0,
                     "run_s": [0.4], "steps": 120},
             "env_overhead": 0.2} for n in (64, 1024)]
    rows.append({"num_envs": 4096, "skipped": "buffers exceed free memory"})
    return {"benchmark": "env_sps", "device": device, "versions": {"jax": "0.10.2"},
            "xla_flags": None, "settings": {"physics_substeps": 5, "physics_timestep": 0.002},
            "results": rows}


TRAIN_SPS = {
    "benchmark": "train_sps", "schema_version": 1, "timestamp": "2026-01-02T03:04:05Z",
    "device": {"platform": "cpu", "device_kind": "cpu", "cpu_model": "Test CPU"},
    "versions": {"jax": "0.10.2", "flax": "0.12.8"}, "settings": {"iterations": 5},
    "results": [
        {"algo": "td3", "num_envs": 1024, "batch_size": 4096, "hidden": 256,
         "steps_per_iteration": 16, "updates_per_iteration": 64, "compile_s": 33.26,
         "iteration_ms": 80.0, "collect_ms": 30.0, "env_steps_per_s": 12345.6,
         "updates_per_s": 800.4, "update_ms": 0.78125},
        {"algo": "ddpg", "num_envs": 64, "batch_size": 256, "compile_s": 20.0,
         "env_steps_per_s": 5616.1, "updates_per_s": 87.8},   # an older file: fewer keys
    ],
}

TIME_TO_SUCCESS = {
    "benchmark": "time_to_success", "schema_version": 1, "device": GPU,
    "versions": {"jax": "0.11.2"}, "minutes": 1.5,
    "results": [
        {"trainer": "ddpg_fast", "flags": ["--algo", "ddpg"], "compile_s": 12.4,
         "wall_s": 90.2, "env_steps": 3_000_000, "final_success_rate": 0.995,
         "num_eval_targets": 1000,
         "thresholds": {"0.9": {"wall_s": 42.4, "env_steps": 1_000_000},
                        "0.95": {"wall_s": 55.6, "env_steps": 2_000_000}, "0.99": None},
         "curve": [[20.0, 0, 0.1], [42.4, 1_000_000, 0.92], [55.6, 2_000_000, 0.96],
                   [90.2, 3_000_000, 0.985]]},
        {"trainer": "td3_slow", "compile_s": 15.0, "wall_s": 91.0, "env_steps": 2_000_000,
         "final_success_rate": 0.58,   # no "thresholds": read from the curve
         "curve": [[30.0, 500_000, 0.61], [91.0, 2_000_000, 0.58]]},
    ],
    "note": "fixture run, not a measurement",
}


def peers_result(algo: str, num_envs: int, success: list[float]) -> dict:
    curve = [[20.0 + 30 * i, 10_000 * i, rate] for i, rate in enumerate(success)]
    return {"algo": algo, "settings": {"num_envs": num_envs},
            "calibration": {"startup_s": 73.7, "env_steps_per_s": 7000.0},
            "stopped": "deadline", "wall_s": 147.4, "eval_s": 48.9,
            "env_steps": curve[-1][1], "final_success_rate": success[-1],
            "thresholds": {"0.9": None, "0.95": None, "0.99": None}, "curve": curve}


PEERS = {
    "benchmark": "peers", "schema_version": 1, "device": CPU,
    "versions": {"brax": "0.14.2"}, "minutes": 3.0, "eval_targets": 100, "eval_seed": 1000,
    "results": [peers_result("ppo", 128, [0.0, 0.3, 0.64]), peers_result("sac", 64, [0.0, 0.0])],
}

OMPL_SWEEP = {
    "kind": "ompl_sweep", "version": 1, "method": "OMPL planning + IK goal", "seed": 0,
    "num_targets": 200, "wall_clock_s": 55.53, "workers": 2,
    "machine": {"platform": "Linux-test", "cpu_count": 2, "python": "3.11.7"},
    "runs": [
        {"planner": "RRTConnect", "time_limit": 1.0, "num_targets": 200, "success_rate": 0.97,
         "success_ci95": [0.957, 0.979], "success_rate_untimed": 0.98,
         "trials": {"10": 1.0, "20": 0.95},
         "failures": {"no_ik": 1, "collision": 0, "planning_timeout": 2, "execution_miss": 3},
         "plan_time": {"median": 0.02371}, "time_to_arrival": {"median": 0.82}},
        {"planner": "PRM", "time_limit": 5.0, "num_targets": 200, "success_rate": 0.5},
    ],
}


def table_rows(markdown: str) -> list[list[str]]:
    """The cells of every markdown table row, header and rule lines included."""
    return [[cell.strip() for cell in line.strip("|").split("|")]
            for line in markdown.splitlines() if line.startswith("|")]


def row_of(markdown: str, first_cell: str) -> list[str]:
    (row,) = [row for row in table_rows(markdown) if row[0] == first_cell]
    return row


def test_train_sps_table():
    text = report.render_train_sps(TRAIN_SPS)
    header = table_rows(text)[0]
    td3 = dict(zip(header, row_of(text, "TD3")))
    assert td3["envs"] == "1,024" and td3["batch"] == "4,096"
    assert td3["env steps/s"] == "12,346" and td3["updates/s"] == "800"
    assert td3["ms / update"] == "0.78" and td3["compile s"] == "33.3"
    assert td3["env steps / updates per iteration"] == "16 / 64"
    ddpg = dict(zip(header, row_of(text, "DDPG")))
    assert ddpg["ms / update"] == "-" and ddpg["hidden"] == "-" and ddpg["env steps/s"] == "5,616"
    # No cpu_cores, no xla_flags in the file: neither is made up.
    first = text.splitlines()[0]
    assert first.startswith("Test CPU (cpu); jax 0.10.2, flax 0.12.8; 2026-01-02T03:04:05Z")
    assert "XLA_FLAGS" not in first and "cores" not in first
    assert "5 timed iterations" in text


def test_time_to_success_table():
    text = report.render_time_to_success(TIME_TO_SUCCESS)
    assert table_rows(text)[0][-3:] == ["90% at (s / env steps)", "95% at (s / env steps)",
                                        "99% at (s / env steps)"]
    assert row_of(text, "ddpg_fast") == ["ddpg_fast", "12", "90", "3,000,000", "99.5%",
                                         "42 s / 1,000,000", "56 s / 2,000,000",
                                         "not reached (best 99.5%)"]
    slow = row_of(text, "td3_slow")
    assert slow[4] == "58.0%" and slow[5:] == ["not reached (best 61.0%)"] * 3
    assert text.startswith("NVIDIA H100 80GB HBM3 (gpu); jax 0.11.2")
    assert "1.5-minute limit per trainer" in text and "1,000 targets" in text
    assert "`ddpg_fast`: `--algo ddpg`" in text
    assert text.endswith("Note: fixture run, not a measurement")


def test_threshold_read_from_curve_when_the_file_has_none():
    result = {"curve": [[10.0, 100, 0.5], [20.0, 200, 0.91], [30.0, 300, 0.97]]}
    assert report.first_reach(result, "0.95") == {"wall_s": 30.0, "env_steps": 300}
    assert report.first_reach(result, "0.99") is None
    assert report.reach_cell(result, "0.9") == "20 s / 200"


def test_float32_success_rates_reach_their_own_threshold():
    """Rates are float32 means: the TD3 CPU run logged 99 of 100 as 0.9899999499320984 and
    float32(0.9) is 0.8999999761581421; both reach their threshold, one target fewer does not."""
    logged_99_of_100, f32_90_of_100 = 0.9899999499320984, 0.8999999761581421
    assert logged_99_of_100 < 0.99 and f32_90_of_100 < 0.9   # the trap the slack is for
    assert report.reached(logged_99_of_100, 0.99) and report.reached(f32_90_of_100, 0.9)
    assert not report.reached(0.98, 0.99) and not report.reached(0.989, 0.99)
    curve = [[10.0, 100, 0.89], [20.0, 200, f32_90_of_100], [30.0, 300, logged_99_of_100]]
    assert report.first_crossings(curve, (0.9, 0.95, 0.99)) == {
        "0.9": {"wall_s": 20.0, "env_steps": 200}, "0.95": {"wall_s": 30.0, "env_steps": 300},
        "0.99": {"wall_s": 30.0, "env_steps": 300}}


def test_peers_table():
    text = report.render_peers(PEERS)
    ppo = row_of(text, "Brax PPO")
    assert ppo[:6] == ["Brax PPO", "128", "74", "147 (49)", "20,000", "64.0%"]
    assert ppo[6:] == ["not reached (best 64.0%)"] * 3 + ["deadline"]
    assert row_of(text, "Brax SAC")[1] == "64"
    assert "Test CPU, 2 cores (cpu); brax 0.14.2" in text
    assert "3 minutes per trainer; 100 held-out targets (seed 1000)" in text


def test_peers_table_takes_our_trainer_by_name():
    ours = {**peers_result("ppo", 4096, [0.5, 0.95]), "trainer": "ddpg", "compile_s": 30.2}
    del ours["calibration"], ours["thresholds"]   # the crossings come from the curve
    text = report.render_peers({**PEERS, "results": [ours]})
    assert row_of(text, "ddpg")[2] == "30" and row_of(text, "ddpg")[7] == "50 s / 10,000"


def test_ompl_sweep_rendered_by_kind(tmp_path):
    path = tmp_path / "ompl.json"
    path.write_text(json.dumps(OMPL_SWEEP))
    text = report.render(path)
    header = table_rows(text)[0]
    rrt = dict(zip(header, row_of(text, "RRTConnect")))
    assert rrt["success"] == "97.0% [95.7, 97.9]" and rrt["untimed success"] == "98.0%"
    assert rrt["first 10 / 20 targets"] == "100.0% / 95.0%"
    assert rrt["failures: no IK / collision / timeout / miss"] == "1 / 0 / 2 / 3"
    assert rrt["plan time median ms"] == "23.7" and rrt["arrival median s"] == "0.82"
    prm = dict(zip(header, row_of(text, "PRM")))
    assert prm["success"] == "50.0%" and prm["time limit s"] == "5"
    assert prm["plan time median ms"] == "-"
    assert "200 held-out targets, seed 0; wall clock 55.5 s on 2 worker(s)" in text
    assert "Linux-test, 2 CPUs, Python 3.11.7" in text


def test_unknown_benchmark_is_named(tmp_path):
    path = tmp_path / "mystery.json"
    path.write_text(json.dumps({"benchmark": "warp_drive", "results": []}))
    with pytest.raises(ValueError, match="warp_drive"):
        report.render(path)


def test_update_readme_refills_blocks(tmp_path):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "tts.json").write_text(json.dumps(TIME_TO_SUCCESS))
    (tmp_path / "results" / "env.json").write_text(json.dumps(env_sps_document(CPU, 10.0)))
    readme = tmp_path / "README.md"
    readme.write_text("# Title\n\nintro\n\n<!-- report: results/tts.json -->\nstale table\n"
                      "<!-- /report -->\n\nmiddle\n\n<!-- report: results/env.json -->\n"
                      "<!-- /report -->\nend\n")
    assert report.update_readme(readme) == 2
    text = readme.read_text()
    assert "stale table" not in text
    assert text.startswith("# Title\n\nintro\n\n<!-- report: results/tts.json -->\nNVIDIA H100")
    assert "| ddpg_fast | 12 | 90 |" in text and "| 1,024 | 10,240 | 12,288 |" in text
    assert "\nmiddle\n" in text and text.endswith("<!-- /report -->\nend\n")
    assert report.update_readme(readme) == 2 and readme.read_text() == text   # idempotent


def png_width(path: Path) -> int:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">I", data[16:20])[0]


def write_fixtures(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    documents = {"env_sps_cpu.json": env_sps_document(CPU, 10.0),
                 "gpu_throughput.json": env_sps_document(GPU, 1000.0),   # found by its key
                 "train_sps_gpu.json": {**TRAIN_SPS, "device": GPU},
                 "time_to_success_gpu.json": TIME_TO_SUCCESS,
                 "peers_cpu.json": PEERS,
                 "ompl_sweep_cpu.json": OMPL_SWEEP,
                 "summary.json": {"env_steps": 5}}
    for name, document in documents.items():
        (folder / name).write_text(json.dumps(document))
    (folder / "broken.json").write_text("{not json")


def test_load_benchmarks_sorts_by_key(tmp_path):
    write_fixtures(tmp_path)
    found = plots.load_benchmarks(tmp_path)
    assert sorted(found) == ["env_sps", "peers", "time_to_success", "train_sps"]
    assert [path.name for path, _ in found["env_sps"]] == ["env_sps_cpu.json",
                                                           "gpu_throughput.json"]
    assert [plots.device_label(doc) for _, doc in found["env_sps"]] == [
        "CPU, 2 cores", "NVIDIA H100 80GB HBM3"]


def test_plots_written(tmp_path, capsys):
    write_fixtures(tmp_path / "results")
    written = plots.write_plots(tmp_path / "results", tmp_path / "out")
    assert [path.name for path in written] == ["env_throughput.png", "train_throughput.png",
                                               "success_vs_wallclock.png"]
    widths = {path.name: png_width(path) for path in written}
    assert all(path.stat().st_size > 10_000 for path in written)
    # Two devices (the GPU's time_to_success, the CPU's peers): two panels side by side.
    one_device = plots.plot_success_vs_wallclock([PEERS], tmp_path / "one.png")
    assert widths["success_vs_wallclock.png"] > 1.8 * png_width(one_device)
    assert "not read" in capsys.readouterr().out   # the broken file is named, not fatal


def test_curve_labels_name_the_target_set_where_a_panel_mixes_sizes():
    ddpg, ppo = TIME_TO_SUCCESS["results"][0], PEERS["results"][0]
    assert plots.eval_targets(TIME_TO_SUCCESS, ddpg) == 1000     # per trainer
    assert plots.eval_targets(PEERS, ppo) == 100                 # per file
    assert plots.eval_targets({}, {}) is None
    assert plots.curve_label(PEERS, ppo, True) == "Brax PPO, 100 targets"
    assert plots.curve_label(TIME_TO_SUCCESS, ddpg, True) == "ddpg_fast, 1,000 targets"
    assert plots.curve_label(PEERS, ppo, False) == "Brax PPO"
    assert plots.curve_label({}, ppo, True) == "Brax PPO"
    seed1 = {**ppo, "settings": {**ppo.get("settings", {}), "seed": 1}}
    assert plots.curve_label(PEERS, seed1, True) == "Brax PPO (seed 1), 100 targets"


def test_plots_skip_missing_inputs(tmp_path, capsys):
    (tmp_path / "env.json").write_text(json.dumps(env_sps_document(CPU, 10.0)))
    plots.main(["--results", str(tmp_path), "--out", str(tmp_path / "png")])
    assert [path.name for path in (tmp_path / "png").iterdir()] == ["env_throughput.png"]
    out = capsys.readouterr().out
    assert "train_throughput.png skipped" in out and "success_vs_wallclock.png skipped" in out


COMPILE_TIME = {
    "benchmark": "compile_time", "schema_version": 1, "device": GPU,
    "versions": {"jax": "0.11.0"}, "settings": {"train_flags": [], "iterations": 10},
    "results": [
        {"xla_flags": None, "init_lower_s": 1.5, "init_s": 4.0, "iteration_lower_s": 3.0,
         "iteration_compile_s": 30.0,
         "eval_lower_s": 1.0, "eval_compile_s": 12.0, "startup_s": 38.0, "iteration_ms": 57.25,
         "env_steps_per_s": 1144800.0, "updates_per_s": 1117.9, "algo": "ddpg",
         "num_envs": 4096, "batch_size": 4096, "steps_per_iteration": 16,
         "updates_per_iteration": 64, "num_eval_targets": 1000},
        {"xla_flags": "--xla_gpu_no_such_flag", "error": "exit -6: unknown flag"},
    ],
}


def test_compile_time_table():
    text = report.render_compile_time(COMPILE_TIME)
    header = table_rows(text)[0]
    default = dict(zip(header, row_of(text, "(none)")))
    assert default["start-up s"] == "38.0" and default["iteration compile s"] == "30.0"
    assert default["init lower s"] == "1.5" and default["init compile + run s"] == "4.0"
    assert default["env steps/s"] == "1,144,800" and default["updates/s"] == "1,118"
    failed = row_of(text, "`--xla_gpu_no_such_flag`")
    assert failed[1] == "failed: exit -6: unknown flag"
    assert "DDPG, 4,096 envs, batch 4,096, 16 env steps and 64 updates" in text
    assert "train.py flags" not in text
    with_flags = dict(COMPILE_TIME, settings={"train_flags": ["--physics", "chain"]})
    assert "targets; train.py flags `--physics chain`)" in report.render_compile_time(with_flags)


def test_run_labels_date_the_runs_that_share_a_device():
    cpu = {"device": {"platform": "cpu", "cpu_cores": 2}}
    gpu = {"device": {"platform": "gpu", "device_kind": "NVIDIA H200"}}
    # The older CPU file records no core count: still the same device kind.
    docs = [{"device": {"platform": "cpu"}, "timestamp": "2026-12-14T01:35:19Z"},
            {**gpu, "timestamp": "2026-12-15T22"},
            {**cpu, "timestamp": "2026-12-16T14:59:28Z"}]
    assert plots.run_labels(docs) == ["CPU, 2026-12-14", "NVIDIA H200",
                                      "CPU, 2 cores, 2026-12-16"]
    assert plots.run_labels(docs[1:]) == ["NVIDIA H200", "CPU, 2 cores"]


RACE = {"benchmark": "race", "device": "NVIDIA H200", "date": "2026-12-19",
        "eval_targets": 1000, "eval_seed": 1000, "criterion": "pose", "budget_s": 110.0,
        "versions": {"jax": "0.11.2"}, "trainers": [
            {"name": "td3", "kind": "ours", "seed": 0, "startup_s": 55.3, "compile_s": 44.8,
             "seconds_to": {"0.9": 67.38, "0.95": 73.39, "0.99": 95.5},
             "env_steps_to": {"0.9": 9830400, "0.95": 17694720, "0.99": 39321600},
             "env_steps_per_s": 979766.2, "final_success_rate": 0.99, "stopped": "success"},
            {"name": "sac", "kind": "brax", "seed": 1, "startup_s": 35.4, "compile_s": None,
             "seconds_to": {"0.9": None, "0.95": None, "0.99": None},
             "env_steps_to": {"0.9": None, "0.95": None, "0.99": None},
             "env_steps_per_s": 191582.8, "final_success_rate": 0.002,
             "stopped": "budget"},
            {"name": "td3_variant", "kind": "ours", "seed": 1, "flags": ["--algo", "td3"],
             "error": "the worker left no result (exit status killed)"}]}


def test_race_table(tmp_path):
    path = tmp_path / "race.json"
    path.write_text(json.dumps(RACE))
    text = report.render(path)
    assert row_of(text, "td3 (ours)") == [
        "td3 (ours)", "0", "55", "45", "67.4 s / 9,830,400", "73.4 s / 17,694,720",
        "95.5 s / 39,321,600", "979,766", "99.0%", "success"]
    assert row_of(text, "sac (brax)")[3:7] == ["-", "-", "-", "-"]
    # A worker that left no result keeps its row, with why.
    assert row_of(text, "td3_variant (ours)") == [
        "td3_variant (ours)", "1", "-", "-", "-", "-", "-", "-", "-",
        "no result: the worker left no result (exit status killed)"]
    assert text.startswith("NVIDIA H200; jax 0.11.2; 2026-12-19")
    assert "1,000 held-out targets (seed 1000), success by the 'pose' rule" in text
    assert "a budget of 110 s per trainer" in text
