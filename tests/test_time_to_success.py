"""benchmarks/time_to_success.py --from-run: a finished run's crossings read from its files."""

from __future__ import annotations

import csv
import json
import struct

import pytest

from benchmarks import time_to_success
from mjx_ur5.training.records import COLUMNS


def _f32(x: float) -> float:
    return struct.unpack("f", struct.pack("f", x))[0]


def _write_run(directory, evals, summary=True):
    """A run directory: metrics rows (evaluation every other row) and its summary.json."""
    directory.mkdir(parents=True)
    with (directory / "metrics.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for wall, steps, rate in evals:
            writer.writerow({"env_steps": steps - 10, "wall_seconds": wall - 1.0})
            writer.writerow({"env_steps": steps, "wall_seconds": wall,
                             "eval_success_rate": rate})
    if summary:
        (directory / "summary.json").write_text(json.dumps({
            "env_steps": evals[-1][1], "eval_success_rate": evals[-1][2],
            "num_eval_targets": 100, "wall_seconds": evals[-1][0] + 2.0,
            "compile_seconds": 12.5}))


def test_from_run_keeps_the_start_up_when_the_summary_has_it(tmp_path):
    evals = [(30.0, 1000, _f32(0.5)), (60.0, 2000, _f32(0.9))]
    _write_run(tmp_path / "old", evals)
    _write_run(tmp_path / "new", evals)
    summary = tmp_path / "new" / "summary.json"
    summary.write_text(json.dumps({**json.loads(summary.read_text()), "setup_seconds": 1.5,
                                   "first_iteration_seconds": 6.25}))
    old, new = (time_to_success.from_run(n, tmp_path / n) for n in ("old", "new"))
    assert "setup_s" not in old and "first_iteration_s" not in old
    assert (new["setup_s"], new["first_iteration_s"], new["compile_s"]) == (1.5, 6.25, 12.5)


def test_from_run_reads_the_curve_and_crossings(tmp_path):
    evals = [(30.0, 1000, _f32(0.5)), (60.0, 2000, _f32(0.9)), (90.0, 3000, _f32(0.99))]
    _write_run(tmp_path / "run", evals)
    (tmp_path / "run" / "config.json").write_text(json.dumps({"kind": "x"}))
    out = tmp_path / "tts.json"
    time_to_success.main(["--json", str(out), "--from-run", f"mine={tmp_path / 'run'}",
                          "--note", "fixture"])
    doc = json.loads(out.read_text())
    assert doc["minutes"] is None and doc["note"] == "fixture"
    # The versions that decide training numbers, not Python's alone.
    assert {"python", "jax", "jaxlib", "mujoco-mjx", "flax", "optax"} <= set(doc["versions"])
    (r,) = doc["results"]
    assert r["trainer"] == "mine" and r["compile_s"] == 12.5 and r["wall_s"] == 92.0
    assert r["config"] == {"kind": "x"} and r["flags"] == []
    assert r["curve"] == [[w, s, pytest.approx(x)] for w, s, x in evals]
    assert r["thresholds"] == {"0.9": {"wall_s": 60.0, "env_steps": 2000},
                               "0.95": {"wall_s": 90.0, "env_steps": 3000},
                               "0.99": {"wall_s": 90.0, "env_steps": 3000}}


def test_from_run_takes_a_copied_csv_beside_its_summary(tmp_path):
    _write_run(tmp_path / "run", [(30.0, 1000, 0.2), (60.0, 2000, 0.93)])
    (tmp_path / "run" / "metrics.csv").rename(tmp_path / "x_train_metrics.csv")
    (tmp_path / "run" / "summary.json").rename(tmp_path / "x_train_summary.json")
    r = time_to_success.from_run("x", tmp_path / "x_train_metrics.csv")
    assert r["thresholds"]["0.9"] == {"wall_s": 60.0, "env_steps": 2000}
    assert r["thresholds"]["0.95"] is None and "config" not in r


@pytest.mark.parametrize("spec, message", [
    ("noequals", "NAME=PATH"),
    ("x={missing}", "no metrics CSV"),
    ("x={nosummary}", "no summary JSON"),
])
def test_from_run_bad_input_is_one_line(tmp_path, capsys, spec, message):
    _write_run(tmp_path / "nosummary", [(30.0, 1000, 0.2)], summary=False)
    spec = spec.format(missing=tmp_path / "missing", nosummary=tmp_path / "nosummary")
    with pytest.raises(SystemExit) as exit_info:
        time_to_success.main(["--json", str(tmp_path / "o.json"), "--from-run", spec])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "o.json").exists()


def test_versions_need_the_packages_named():
    from benchmarks.provenance import versions
    with pytest.raises(ValueError, match="name the packages"):
        versions(())
    assert versions(("jax",))["jax"] != "not installed"
