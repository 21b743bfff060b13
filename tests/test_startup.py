"""benchmarks/startup.py: trees named and checked, the first evaluation read from a run's
metrics, medians per tree, and one real train.py run timed end to end."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from benchmarks import report, startup

ROOT = Path(__file__).resolve().parents[1]


def test_a_tree_is_a_name_and_a_directory_with_train_py(tmp_path):
    assert startup.parse_tree(f"this={ROOT}") == ("this", ROOT)
    with pytest.raises(argparse.ArgumentTypeError, match="NAME=DIR"):
        startup.parse_tree(str(ROOT))
    with pytest.raises(argparse.ArgumentTypeError, match="holds no train.py"):
        startup.parse_tree(f"empty={tmp_path}")


def test_a_tree_names_its_commit_only_where_it_is_the_top_of_a_checkout(tmp_path):
    """The repository's root is a checkout and names its commit; a folder inside it (a copy
    of the package, say) and a folder in no checkout name none."""
    top = startup.tree_info("this", ROOT)
    assert top["name"] == "this"
    if top["commit"] is None:
        pytest.skip("the repository is no git checkout here")
    assert len(top["commit"]) >= 7 and isinstance(top["modified"], bool)
    assert startup.tree_info("inner", ROOT / "mjx_ur5") == \
        {"name": "inner", "commit": None, "modified": None}
    assert startup.tree_info("none", tmp_path)["commit"] is None


def test_the_first_evaluation_is_the_first_row_that_holds_one(tmp_path):
    metrics = tmp_path / "metrics.csv"
    metrics.write_text("env_steps,wall_seconds,eval_pose_success_rate\n"
                       "1024,12.5,\n2048,14.0,0.25\n3072,15.5,0.5\n")
    assert startup.first_eval_wall(metrics) == 14.0
    metrics.write_text("env_steps,wall_seconds,eval_pose_success_rate\n1024,12.5,\n")
    assert startup.first_eval_wall(metrics) is None
    assert startup.first_eval_wall(tmp_path / "missing.csv") is None


def test_the_summary_takes_medians_of_the_runs_that_finished():
    runs = [{"tree": "a", "returncode": 0, "process_wall_s": 30.0, "compile_s": 10.0,
             "first_eval_wall_s": 20.0},
            {"tree": "a", "returncode": 0, "process_wall_s": 34.0, "compile_s": 12.0,
             "first_eval_wall_s": None},
            {"tree": "a", "returncode": 1, "process_wall_s": 1.0},
            {"tree": "b", "returncode": None, "error": "no exit within 5 s"}]
    a, b = startup.summarise([("a", ROOT), ("b", ROOT)], runs)
    assert a == {"tree": "a", "runs": 2, "median_process_wall_s": 32.0,
                 "median_compile_s": 11.0, "median_first_eval_wall_s": 20.0}
    assert b["runs"] == 0 and b["median_process_wall_s"] is None


def test_bad_arguments_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        startup.main(["--json", str(tmp_path / "x.json"), "--rounds", "0"])
    assert "give 1 or more" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        startup.main(["--json", str(tmp_path / "x.json"), "--tree", f"a={ROOT}",
                      "--tree", f"a={ROOT}"])
    assert "its own NAME" in capsys.readouterr().err


def test_one_round_of_a_tiny_run_is_timed_and_written(tmp_path):
    out = tmp_path / "startup.json"
    assert startup.main(["--json", str(out), "--rounds", "1", "--", "--num-envs", "4",
                         "--steps-per-iteration", "2", "--batch-size", "8",
                         "--buffer-size", "1000", "--actor-hidden", "8",
                         "--critic-hidden", "8", "--total-env-steps", "16",
                         "--eval-every", "8", "--num-eval-targets", "4"]) == 0
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "startup" and doc["device"]["platform"] == "cpu"
    (run,) = doc["runs"]
    assert run["returncode"] == 0, run
    # The compile is part of the process, and the first evaluation comes after it.
    assert 0 < run["compile_s"] < run["process_wall_s"]
    assert run["compile_s"] <= run["first_eval_wall_s"] < run["process_wall_s"]
    assert doc["summary"][0]["runs"] == 1
    assert doc["trees"][0]["name"] == "this"
    table = report.render(out)
    assert "| 0 | this (" in table and "median first evaluation s" in table
