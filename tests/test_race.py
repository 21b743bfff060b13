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
                              sac_replay=1, brax_physics=None)
    entry = {"name": "td3", "kind": "ours", "seed": 0, "flags": ["--algo", "td3"]}

    def killed_worker(cmd, env, timeout):
        result = Path(cmd[cmd.index("--result") + 1])
        race._partial_path(result).write_text(json.dumps(
            {"run_dir": str(run_dir), "offset": 7.5, "flags": entry["flags"],
             "device": "cpu"}))
        raise subprocess.TimeoutExpired(cmd, timeout)

    monkeypatch.setattr(race.subprocess, "run", killed_worker)
    r = race.run_worker(entry, args, tmp_path)
    assert r["curve"] == [[9.5, 2_000_000, 0.5, 0.6], [11.5, 4_000_000, 0.991, 0.995]]
    assert r["seconds_to"] == {"0.9": 11.5, "0.95": 11.5, "0.99": 11.5}
    assert r["startup_s"] is None and r["compile_s"] is None and r["device"] == "cpu"
    assert "killed" in r["stopped"] and r["name"] == "td3"
    assert "td3 seed 0: 0.9: 11.5 s" in race.summary_line(r)
    assert not list(tmp_path.glob("*.partial.json"))
    # Without a partial file (Brax, or a worker that died before training) it is an error.
    monkeypatch.setattr(race.subprocess, "run", lambda cmd, env, timeout: (
        _ for _ in ()).throw(subprocess.TimeoutExpired(cmd, timeout)))
    assert "no result" in race.run_worker(entry, args, tmp_path)["error"]
