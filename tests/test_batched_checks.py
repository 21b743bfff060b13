"""benchmarks/batched_checks.py end to end on a tiny batch: every batch rule gives what the
every-branch reference gives, and the file says what was timed."""

from __future__ import annotations

import json

from benchmarks import batched_checks


def test_batch_rules_match_the_every_branch_reference(tmp_path):
    out = tmp_path / "checks.json"
    assert batched_checks.main(["--json", str(out), "--num-envs", "12", "--chunks", "5",
                                "--repeats", "1"]) == 0
    document = json.loads(out.read_text())
    assert document["benchmark"] == "batched_checks" and document["scene"] == "clutter.xml"
    rows = {(r["check"], r["variant"]): r for r in document["rows"]}
    assert set(rows) == {(c, v) for c in ("shield", "plan") for v in ("every_branch",
                                                                       "batch_rule")}
    for check in ("shield", "plan"):
        rule = rows[check, "batch_rule"]
        assert rule["chunk"] == 5 and rule["num_envs"] == 12 and rule["seconds"] > 0
        # Random poses block some steps, and some clutter episodes detour, not all.
        assert 0 < rule["needs_branch"] < 1, (check, rule["needs_branch"])
    assert rows["shield", "batch_rule"]["max_abs_difference"] == 0.0
    assert rows["plan", "batch_rule"]["max_abs_difference"] <= 1e-6
