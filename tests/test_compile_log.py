"""The opt-in compile record of the test suite (tests/compile_log.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import compile_log

PROGRAM = """
import sys, jax, jax.numpy as jnp
sys.path.insert(0, {tests!r})
import compile_log
compile_log.start({folder!r})
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
def double_sin(x):
    return jnp.sin(x) * 2
f = jax.jit(double_sin)
f(jnp.ones(3)); f(jnp.ones(4))
jax.clear_caches()   # the in-memory cache forgets: the next call looks in the persistent one
f(jnp.ones(3))
"""


def test_records_each_compile_miss_and_hit_under_the_running_test(tmp_path):
    """A function compiled at two shapes, then at the first again after the in-memory caches
    are cleared: two misses under two keys, each paired with a compilation, then a hit on the
    first key, every event tagged with the test the process says is running."""
    folder = tmp_path / "log"
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "xla"),
           "PYTEST_CURRENT_TEST": "tests/test_x.py::test_y (call)"}
    program = PROGRAM.format(tests=str(Path(__file__).parent), folder=str(folder))
    subprocess.run([sys.executable, "-c", program], check=True, env=env, timeout=300)
    (log,) = folder.glob("*.jsonl")
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert {r["test"] for r in rows} == {"tests/test_x.py::test_y (call)"}
    mine = [r for r in rows if r.get("name") in ("jit_double_sin", "jit(double_sin)", "double_sin")]
    misses = [r for r in mine if r["kind"] == "miss"]
    hits = [r for r in mine if r["kind"] == "hit"]
    assert len(misses) == 2 and misses[0]["key"] != misses[1]["key"]
    assert [h["key"] for h in hits] == [misses[0]["key"]]
    assert all(r["seconds"] > 0 for r in mine if r["kind"] in ("trace", "lower", "compile"))
    report = compile_log.summary(folder)
    assert "tests/test_x.py::test_y (call)" in report
    (line,) = [ln for ln in report.splitlines() if "jit_double_sin:" in ln]
    assert " 2 keys " in line and line.endswith("test_y")
