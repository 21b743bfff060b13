"""benchmarks/race.py: the race's plan, its argument split and the numbers it reads off a curve."""

from __future__ import annotations

import pytest

from benchmarks import race
from benchmarks.argsplit import split_groups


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
