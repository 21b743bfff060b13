"""Where the test suite's compile time goes: an opt-in record of every JAX compilation.

With ``MJX_UR5_TEST_COMPILE_LOG=DIR`` set, ``conftest.py`` calls ``start`` in each pytest
process (every xdist worker), which appends one JSON line per event to ``DIR/<pid>.jsonl``:
each trace, lowering and XLA compilation with its seconds and function name, and each
persistent-cache lookup with its key and whether it hit, all tagged with the test running
(``PYTEST_CURRENT_TEST``). Processes that tests start (``train.py`` runs) are not recorded.

``python tests/compile_log.py DIR`` then prints the tests that compiled longest and the
programs that cost most compile time over their cache misses, each with its number of keys:
one function under several keys is compiled at several shapes or settings, which a shared
shape would compile once.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import re
import sys
from pathlib import Path

EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile"}
CACHE_LINE = re.compile(r"^(PERSISTENT COMPILATION CACHE MISS|Persistent compilation cache hit)"
                        r" for '(.+)' with key '(.+)'$")


def _test() -> str:
    # "tests/test_x.py::test_y (call)": the phase stays, so fixtures' setups show apart.
    return os.environ.get("PYTEST_CURRENT_TEST", "(collection)")


def start(folder: str | Path) -> None:
    """Record this process's compilations under ``folder`` (module doc)."""
    from jax import monitoring

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = (folder / f"{os.getpid()}.jsonl").open("a", buffering=1)

    def write(**row) -> None:
        out.write(json.dumps({"test": _test(), **row}) + "\n")

    def on_duration(event: str, seconds: float, **kwargs) -> None:
        if event in EVENTS:
            write(kind=EVENTS[event], name=str(kwargs.get("fun_name", "")), seconds=seconds)

    class CacheLines(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            match = CACHE_LINE.match(record.getMessage())
            if match:
                write(kind="hit" if match[1].startswith("Persistent") else "miss",
                      name=match[2], key=match[3])

    monitoring.register_event_duration_secs_listener(on_duration)
    logger = logging.getLogger("jax._src.compiler")
    logger.addHandler(CacheLines(logging.DEBUG))
    logger.setLevel(logging.DEBUG)


def summary(folder: Path, top: int = 25) -> str:
    """The report ``python tests/compile_log.py DIR`` prints (module doc)."""
    files = [[json.loads(line) for line in path.read_text().splitlines() if line]
             for path in sorted(folder.glob("*.jsonl"))]
    rows = [r for f in files for r in f]
    per_test: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for r in rows:
        if r["kind"] in ("trace", "lower", "compile"):
            per_test[r["test"]][r["kind"]] += r["seconds"]
    # A miss's compile seconds are those of the next compilation in the same process.
    paid: dict[str, dict[str, float]] = collections.defaultdict(dict)
    where: dict[str, set] = collections.defaultdict(set)
    for f in files:
        pending = None
        for r in f:
            if r["kind"] == "miss":
                pending = r
            elif r["kind"] == "compile" and pending is not None:
                by_key = paid[pending["name"]]
                by_key[pending["key"]] = by_key.get(pending["key"], 0.0) + r["seconds"]
                where[pending["name"]].add(pending["test"].split(" ")[0].split("::")[-1])
                pending = None
    lines = [f"{len(rows)} events from {len(files)} processes", "",
             "tests by XLA compile seconds (lowering and tracing beside):"]
    ranked = sorted(per_test.items(), key=lambda kv: -kv[1]["compile"])
    total = collections.Counter()
    for _, c in ranked:
        total.update(c)
    lines.append(f"  all tests: compile {total['compile']:.0f} s, lower {total['lower']:.0f} s, "
                 f"trace {total['trace']:.0f} s")
    for test, c in ranked[:top]:
        lines.append(f"  {c['compile']:7.1f} {c['lower']:6.1f} {c['trace']:6.1f}  {test}")
    lines += ["", "programs by compile seconds over their cache misses "
              "(seconds, keys, tests that paid them):"]
    for name, by_key in sorted(paid.items(), key=lambda kv: -sum(kv[1].values()))[:top]:
        tests = sorted(where[name])
        lines.append(f"  {sum(by_key.values()):7.1f} s {len(by_key):4d} keys  {name}: "
                     + ", ".join(tests[:5]) + (f" +{len(tests) - 5}" if len(tests) > 5 else ""))
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_dir():
        sys.exit("usage: python tests/compile_log.py DIR  (the MJX_UR5_TEST_COMPILE_LOG folder)")
    print(summary(Path(sys.argv[1])))
