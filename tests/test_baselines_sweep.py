"""The OMPL sweep: same episodes as eval, report format, command-line errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mjx_ur5.baselines import ompl_sweep
from mjx_ur5.env import UR5Reach, held_out_episodes
from mjx_ur5.evaluation.metrics import trial_rates
from mjx_ur5.jsonutil import dumps_report

SEED = 3
NUM_TARGETS = 4


def _sweep_command(*args):
    return [sys.executable, "-m", "mjx_ur5.baselines.ompl_sweep", *args]


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """One real sweep process: worker pool, progress bar, table and JSON. PRM gets many goals,
    which would hang without its reversed query."""
    out = tmp_path_factory.mktemp("sweep") / "sweep.json"
    done = subprocess.run(
        _sweep_command("--num-targets", str(NUM_TARGETS), "--seed", str(SEED), "--json",
                       str(out), "--planner", "rrtconnect", "PRM", "--time-limit", "1",
                       "--workers", "2", "--first-solution"),
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done, json.loads(out.read_text())


def test_sweep_faces_the_held_out_episodes(cli_run):
    _, report = cli_run
    reference = held_out_episodes(UR5Reach(), SEED, NUM_TARGETS)
    for run in ("RRTConnect", "PRM"):
        rows = [r for r in report["rows"] if r["planner"] == run]
        assert [r["index"] for r in rows] == list(range(NUM_TARGETS))
        np.testing.assert_array_equal(np.array([r["target"] for r in rows]),
                                      reference["target"])
        np.testing.assert_array_equal(np.array([r["start_q"] for r in rows]),
                                      reference["start_q"])


def test_command_line_output(cli_run):
    done, report = cli_run
    assert "| RRTConnect | 1 |" in done.stdout and "| PRM | 1 |" in done.stdout
    assert "ompl sweep" in done.stderr   # the tqdm bar
    assert [r["planner"] for r in report["runs"]] == ["RRTConnect", "PRM"]
    assert len(report["rows"]) == 2 * NUM_TARGETS and report["workers"] == 2


def test_report_format(cli_run):
    _, report = cli_run
    assert report["kind"] == "ompl_sweep"
    assert report["seed"] == SEED and report["num_targets"] == NUM_TARGETS
    assert report["primary"] == {"planner": "RRTConnect", "time_limit": 1.0}
    assert report["trials"] == {}   # fewer than 10 targets: no Table 1 column applies
    run = report["runs"][0]
    assert report["success_rate"] == run["success_rate"]
    successes = [r["success"] for r in report["rows"] if r["planner"] == "RRTConnect"]
    assert run["success_rate"] == pytest.approx(np.mean(successes))
    assert sum(run["failures"].values()) == len(successes) - sum(successes)
    for row in report["rows"]:
        assert row["failure"] in (None, "no_ik", "collision", "planning_timeout",
                                  "execution_miss")
        assert (row["failure"] is None) == row["success"]
    text = dumps_report(report)
    assert json.loads(text) == json.loads(json.dumps(report))   # strict JSON, same content
    table = ompl_sweep.markdown_table(report)
    assert table.count("\n") == 3 and "| PRM | 1 |" in table


def test_trial_rates_are_table_1_prefixes():
    successes = [True] * 8 + [False] * 2 + [True] * 5 + [False] * 5 + [True] * 20 + [False] * 3
    assert trial_rates(successes) == {"10": 0.8, "20": 0.65, "40": 33 / 40}
    assert trial_rates(successes[:25]) == {"10": 0.8, "20": 0.65}


@pytest.mark.parametrize("argv, message", [
    (["--planner", "RRTConect"], "unknown planner 'RRTConect'"),
    (["--time-limit", "0"], "time limit must be a positive"),
    (["--time-limit", "1", "-2"], "time limit must be a positive"),
    (["--time-limit", "nan"], "time limit must be a positive"),
    (["--num-targets", "0"], "num-targets must be >= 1"),
    (["--workers", "-1"], "workers must be >= 0"),
    (["--num-targets", "ten"], "invalid int value"),
])
def test_bad_input_exits_2_with_a_message(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        ompl_sweep.main([*argv, "--json", str(tmp_path / "out.json")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "out.json").exists()


def test_unwritable_json_path_exits_2(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for path in (blocker / "out.json", tmp_path):   # below a file; a directory
        with pytest.raises(SystemExit) as exit_info:
            ompl_sweep.main(["--num-targets", "2", "--json", str(path)])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert "--json" in err and "Traceback" not in err


def test_bad_planner_in_a_real_process_exits_2(tmp_path):
    bad = subprocess.run(_sweep_command("--planner", "Dijkstra", "--json",
                                        str(tmp_path / "x.json")),
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2
    assert "unknown planner 'Dijkstra'" in bad.stderr and "Traceback" not in bad.stderr
