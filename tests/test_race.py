"""benchmarks/race.py: the race's plan, its argument split and the numbers it reads off a curve."""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import pytest

from benchmarks import race
from benchmarks.argsplit import split_groups
from mjx_ur5.training.records import COLUMNS, METRICS_CSV


def test_variants_are_split_from_the_race_flags():
    own, variants = split_groups(
        ["--out", "x", "--variant", "wide", "--", "--num-envs", "16384", "--variant", "few",
         "--updates-per-step", "2", "--seeds", "0"], "--variant")
    assert own == ["--out", "x"]
    assert variants == [("wide", ["--num-envs", "16384"]),
                        ("few", ["--updates-per-step", "2", "--seeds", "0"])]
    with pytest.raises(ValueError, match="NAME"):
        split_groups(["--variant"], "--variant")


def test_plan_runs_every_trainer_seed_by_seed():
    entries = race.plan(["ddpg", "ppo"], [("wide", ["--num-envs", "16384"])], [0, 1])
    assert [(e["name"], e["seed"], e["kind"]) for e in entries] == [
        ("ddpg", 0, "ours"), ("ppo", 0, "brax"), ("wide", 0, "ours"),
        ("ddpg", 1, "ours"), ("ppo", 1, "brax"), ("wide", 1, "ours")]
    assert entries[0]["flags"] == ["--algo", "ddpg"] and entries[1]["flags"] == []


def test_outcome_reads_first_crossings_and_rate_off_the_curve():
    # [seconds, env steps, rate under the criterion, arrival rate]
    curve = [[20.0, 0, 0.0, 0.0], [30.0, 2_000_000, 0.92, 0.95],
             [40.0, 4_000_000, 0.89, 0.97], [50.0, 6_000_000, 0.99, 1.0]]
    out = race.outcome(curve, startup_s=18.5, compile_s=12.0)
    assert out["seconds_to"] == {"0.9": 30.0, "0.95": 50.0, "0.99": 50.0}
    assert out["env_steps_to"] == {"0.9": 2_000_000, "0.95": 6_000_000, "0.99": 6_000_000}
    assert out["env_steps_per_s"] == pytest.approx(6_000_000 / 30.0)
    assert out["final_success_rate"] == 0.99 and out["final_arrival_rate"] == 1.0
    assert out["startup_s"] == 18.5 and out["compile_s"] == 12.0
    never = race.outcome([[25.0, 0, 0.5, 0.6]], startup_s=25.0)
    assert never["seconds_to"] == {"0.9": None, "0.95": None, "0.99": None}
    assert never["env_steps_per_s"] is None


def _metrics_csv(path, rows, cut_last=False):
    """A run's metrics.csv with ``rows`` [(wall s, env steps, pose rate|'', arrival|'')]."""
    header = list(COLUMNS)
    lines = [",".join(header)]
    for wall, steps, pose, arrival in rows:
        row = dict.fromkeys(header, "0")
        row.update(wall_seconds=wall, env_steps=steps, eval_pose_success_rate=pose,
                   eval_success_rate=arrival)
        lines.append(",".join(str(row[k]) for k in header))
    text = "\n".join(lines) + "\n"
    if cut_last:  # killed mid-write: the last row stops half-way
        text = text[:-len(lines[-1]) // 2]
    path.write_text(text)


def test_a_worker_killed_before_its_result_keeps_its_curve(tmp_path, monkeypatch):
    """The parent reads the evaluations of a killed worker of ours off its run's metrics.csv,
    timed by the offset the worker recorded before training; rows without an evaluation and
    a row cut short are left out, and its start-up and compile time are unknown."""
    run_dir = tmp_path / ".race_run_td3_0"
    run_dir.mkdir()
    _metrics_csv(run_dir / METRICS_CSV,
                 [(1.0, 65536, "", ""), (2.0, 2_000_000, 0.5, 0.6), (3.0, 2_500_000, "", ""),
                  (4.0, 4_000_000, 0.991, 0.995), (5.0, 6_000_000, 0.98, 0.99)], cut_last=True)
    args = argparse.Namespace(criterion="pose", budget=10.0, grace=1.0, eval_targets=1000,
                              eval_seed=1000, eval_every=2_000_000, brax_steps=1,
                              brax_evals=1, brax_envs=1, sac_batch=1, sac_updates=1,
                              sac_replay=1, brax_physics=None, brax_observe_servo=None)
    entry = {"name": "td3", "kind": "ours", "seed": 0, "flags": ["--algo", "td3"]}

    def killed_worker(cmd, env, timeout):
        result = Path(cmd[cmd.index("--result") + 1])
        race._partial_path(result).write_text(json.dumps(
            {"run_dir": str(run_dir), "offset": 7.5, "flags": entry["flags"],
             "device": "cpu", "xla_flags": "--xla_gpu_enable_triton_gemm=false"}))
        raise subprocess.TimeoutExpired(cmd, timeout)

    monkeypatch.setattr(race.subprocess, "run", killed_worker)
    r = race.run_worker(entry, args, tmp_path)
    assert r["curve"] == [[9.5, 2_000_000, 0.5, 0.6], [11.5, 4_000_000, 0.991, 0.995]]
    assert r["seconds_to"] == {"0.9": 11.5, "0.95": 11.5, "0.99": 11.5}
    assert r["startup_s"] is None and r["compile_s"] is None and r["device"] == "cpu"
    assert r["xla_flags"] == "--xla_gpu_enable_triton_gemm=false"
    assert "killed" in r["stopped"] and r["name"] == "td3"
    assert "td3 seed 0: 0.9: 11.5 s" in race.summary_line(r)
    assert not list(tmp_path.glob("*.partial.json"))
    # Without a partial file (Brax, or a worker that died before training) it is an error.
    monkeypatch.setattr(race.subprocess, "run", lambda cmd, env, timeout: (
        _ for _ in ()).throw(subprocess.TimeoutExpired(cmd, timeout)))
    assert "no result" in race.run_worker(entry, args, tmp_path)["error"]


def _trainer(name, kind, seed, s90, s99):
    return {"name": name, "kind": kind, "seed": seed,
            "seconds_to": {"0.9": s90, "0.95": s90, "0.99": s99}}


def test_the_summary_takes_medians_with_misses_slowest_and_ratios_to_the_best_brax():
    trainers = [_trainer("td3", "ours", 0, 30.0, 60.0), _trainer("ppo", "brax", 0, 44.0, 50.0),
                _trainer("sac", "brax", 0, 80.0, None),
                _trainer("td3", "ours", 1, 32.0, None), _trainer("ppo", "brax", 1, 40.0, 42.0),
                _trainer("sac", "brax", 1, 70.0, None),
                _trainer("td3", "ours", 2, 34.0, 40.0), _trainer("ppo", "brax", 2, 40.0, 48.0),
                _trainer("sac", "brax", 2, 90.0, 99.0)]
    td3, ppo, sac = race.race_summary(trainers)
    assert td3["seeds"] == [0, 1, 2] and td3["reached"] == {"0.9": 3, "0.95": 3, "0.99": 2}
    # 99%: 40 and 60 reached, one miss above both: the median is 60.
    assert td3["median_s"] == {"0.9": 32.0, "0.95": 32.0, "0.99": 60.0}
    assert ppo["median_s"]["0.99"] == 48.0
    assert sac["median_s"]["0.99"] is None          # two misses of three
    # The best Brax median (PPO's) over ours.
    assert td3["vs_best_brax"]["0.9"] == pytest.approx(40.0 / 32.0)
    assert td3["vs_best_brax"]["0.99"] == pytest.approx(48.0 / 60.0)
    assert "vs_best_brax" not in ppo
    even = race.race_summary([_trainer("td3", "ours", s, 10.0 * s, 10.0 * s) for s in (1, 2)])
    assert even[0]["median_s"]["0.9"] == 15.0


def test_merge_joins_races_of_one_protocol_and_refuses_others(tmp_path):
    base = {"benchmark": "race", "device": "NVIDIA H200", "date": "2026-12-22",
            "eval_targets": 1000, "eval_seed": 1000, "criterion": "pose", "budget_s": 60.0,
            "versions": {"jax": "0.11.2"}}
    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    a.write_text(json.dumps({**base, "trainers": [_trainer("td3", "ours", 0, 30.0, 60.0)]}))
    b.write_text(json.dumps({**base, "trainers": [_trainer("td3", "ours", 1, 32.0, 40.0)]}))
    c.write_text(json.dumps({**base, "budget_s": 70.0, "trainers": []}))
    merged = race.merge([a, b])
    assert [r["seed"] for r in merged["trainers"]] == [0, 1]
    assert merged["summary"][0]["median_s"]["0.99"] == 50.0
    assert merged["merged_from"] == ["a.json", "b.json"]
    with pytest.raises(ValueError, match="budget_s"):
        race.merge([a, c])
    assert race.merge_main([str(tmp_path / "out.json"), str(a)]) == 2   # one file only
    assert race.merge_main([str(tmp_path / "out.json"), str(a), str(tmp_path / "no.json")]) == 2
    assert race.merge_main([str(tmp_path / "out.json"), str(a), str(b)]) == 0
    assert json.loads((tmp_path / "out.json").read_text())["summary"][0]["seeds"] == [0, 1]
    from benchmarks import report

    merged_out = tmp_path / "out.json"
    doc = json.loads(merged_out.read_text())
    for r in doc["trainers"]:
        r.update(startup_s=20.0, compile_s=15.0, env_steps_per_s=1e6, final_success_rate=0.99)
    merged_out.write_text(json.dumps(doc))
    table = report.render(merged_out)
    assert "| td3 (ours) | 0 1 | 2/2, 31.0 s | 2/2, 31.0 s | 2/2, 50.0 s |" in table
    assert "Merged from a.json, b.json." in table


def test_a_race_refuses_an_out_folder_holding_an_earlier_races_runs(tmp_path, monkeypatch,
                                                                    capsys):
    """A second race into the same --out would find its workers' run directories taken:
    train.py refuses them, and the parent would read the earlier runs' metrics.csv as the
    new workers' curves. The parent stops before starting any worker and removes nothing."""
    earlier = race.run_dir_of(tmp_path, "td3_fast", 1)
    earlier.mkdir()
    (earlier / "metrics.csv").write_text("env_steps\n")
    monkeypatch.setattr(race.subprocess, "run", lambda *a, **k: pytest.fail("worker started"))
    with pytest.raises(SystemExit) as stop:
        race.parent(["--out", str(tmp_path), "--trainers", "ppo", "--seeds", "0", "1",
                     "--variant", "td3_fast", "--", "--batch-size", "8192"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert ".race_run_td3_fast_1" in err and "another --out" in err
    assert (earlier / "metrics.csv").is_file()
    # Brax's workers keep no run directory; fresh seeds of ours pass.
    entries = race.plan(["td3", "ppo"], [], [0, 1])
    assert race.used_run_dirs(entries, tmp_path) == []
    race.run_dir_of(tmp_path, "td3", 0).mkdir()
    assert race.used_run_dirs(entries, tmp_path) == [tmp_path / ".race_run_td3_0"]


def test_a_worker_of_ours_leaves_no_partial_result_for_a_used_run_dir(tmp_path):
    """Were the parent's check bypassed, the worker stops before training and writes no
    partial file, so the parent reports no result instead of another run's curve."""
    race.run_dir_of(tmp_path, "td3", 0).mkdir()
    result = tmp_path / ".race_td3_0.json"
    args = argparse.Namespace(result=str(result), name="td3", seed=0)
    with pytest.raises(SystemExit, match="already holds a run"):
        race.worker_ours(args, [])
    assert not race._partial_path(result).exists() and not result.exists()


def test_a_label_suffix_names_the_results_not_the_workers(tmp_path, monkeypatch):
    """``--label-suffix`` renames every trainer in the race's file (so that two races run
    under different XLA_FLAGS merge side by side), while each worker still runs as its own
    trainer: Brax's settings and our run directories are looked up by that name."""
    started = []

    def fake_worker(entry, args, out):
        started.append(entry["name"])
        curve = [[10.0, 0, 0.5, 0.5], [20.0, 1_000_000, 0.995, 0.995]]
        return {**entry, "device": "cpu", "xla_flags": "", **race.outcome(curve, 9.0)}

    monkeypatch.setattr(race, "run_worker", fake_worker)
    race.parent(["--out", str(tmp_path), "--name", "r", "--trainers", "td3", "ppo", "--seeds",
                 "0", "--label-suffix", "_triton"])
    assert started == ["td3", "ppo"]
    doc = json.loads((tmp_path / "r.json").read_text())
    assert [t["name"] for t in doc["trainers"]] == ["td3_triton", "ppo_triton"]
    assert [s["name"] for s in doc["summary"]] == ["td3_triton", "ppo_triton"]
    # ppo_triton still counts as Brax's: ours is compared against it.
    assert doc["summary"][0]["vs_best_brax"]["0.99"] == pytest.approx(1.0)


def test_brax_trains_on_the_env_of_our_preset_unless_told_otherwise():
    """Brax's trainers get the physics code and the observation of the env train.py's
    preset on the backend trains on; the race's flags override each."""
    assert race.brax_env_fields("cpu") == {"physics": "mjx", "observe_servo": True}
    assert race.brax_env_fields("gpu") == {"physics": "chain", "observe_servo": True}
    assert race.brax_env_fields("gpu", "mjx", False) == {"physics": "mjx",
                                                         "observe_servo": False}
