"""Markdown tables from benchmark results JSON files.

    python benchmarks/report.py benchmarks/results/env_sps_cpu.json [more.json ...]
    python benchmarks/report.py --readme benchmarks/README.md

Each results file names its benchmark (``"benchmark": "env_sps"``); ``RENDERERS`` maps that name
to a function ``document -> markdown``. A new benchmark adds its renderer there. With
``--readme``, every block of the README between

    <!-- report: results/NAME.json -->
    <!-- /report -->

(the path relative to the README) is replaced by that file's tables, so the README's numbers
are always the JSON's.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

BLOCK = re.compile(r"(<!-- report: (?P<path>\S+) -->\n)(?P<body>.*?)(<!-- /report -->)", re.S)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]],
                   align: str | None = None) -> str:
    """A GitHub markdown table; ``align`` has one letter per column, 'l' or 'r' (default r)."""
    align = align or "l" + "r" * (len(header) - 1)
    rule = ["---:" if a == "r" else ":---" for a in align]
    lines = [header, rule, *[[str(cell) for cell in row] for row in rows]]
    return "\n".join("| " + " | ".join(line) + " |" for line in lines)


def count(value: float) -> str:
    """A rate with thousands separators, no decimals."""
    return f"{value:,.0f}"


def xla_flags(value: str | None) -> str:
    """XLA_FLAGS as markdown: quoted, or said to be empty or unset."""
    if value is None:
        return "XLA_FLAGS unset"
    return f"XLA_FLAGS=`{value}`" if value else "XLA_FLAGS empty"


def run_line(document: dict[str, Any]) -> str:
    """One line naming where and with what a results file was made."""
    device, versions = document["device"], document["versions"]
    packages = ", ".join(f"{name} {version}" for name, version in versions.items())
    where = device["device_kind"]
    if device["platform"] == "cpu":
        where = f"{device['cpu_model']}, {device['cpu_cores']} cores"
    source = document.get("source") or {}
    commit = f"commit {source['commit'][:7]}; " if source.get("commit") else ""
    if source.get("env_code_modified"):
        commit = commit[:-2] + " with local changes to the env; "
    return (f"{where} ({device['platform']}); {packages}; "
            f"{xla_flags(document.get('xla_flags'))}; {commit}{document.get('timestamp', '')}")


def rate_basis(document: dict[str, Any]) -> str:
    """Which timed run the rates come from, and how loaded the machine was."""
    rows = [row for row in document["results"] if "skipped" not in row]
    if not rows or "control_steps_per_s_median" not in rows[0]["env"]:
        return "rates from the median of the timed runs."
    loads = [load for row in rows for load in row.get("load_average", [])]
    load = f" (1-minute load average {min(loads):.1f}-{max(loads):.1f})" if loads else ""
    return (f"rates from the fastest of the timed runs, env and raw taking turns{load}; the "
            f"overhead also from the median runs and from process CPU time.")


def render_env_sps(document: dict[str, Any]) -> str:
    """Tables of ``benchmarks/env_sps.py``: env vs raw physics, and the CPU flag's speed-up."""
    settings = document["settings"]
    rows = []
    for row in document["results"]:
        if "skipped" in row:
            rows.append([row["num_envs"], "skipped", row["skipped"], "", "", "", "", ""])
            continue
        env, raw = row["env"], row["raw"]
        rows.append([
            f"{row['num_envs']:,}", count(env["control_steps_per_s"]),
            count(raw["control_steps_per_s"]), count(raw["physics_steps_per_s"]),
            f"{row['env_overhead']:+.1%}",
            " / ".join(f"{row[key]:+.0%}" if key in row else "-"
                       for key in ("env_overhead_median", "env_overhead_cpu_time")),
            f"{env['lower_s'] + env['compile_s']:.1f} / {raw['lower_s'] + raw['compile_s']:.1f}",
            f"{len(env['run_s'])} x {env['steps']} / {raw['steps']}",
        ])
    retried = [f"{row['num_envs']:,} envs: {'; '.join(row['failed_attempts'])}"
               for row in document["results"] if row.get("failed_attempts")]
    parts = [
        run_line(document) + "\n",
        f"{settings['physics_substeps']} physics steps of {settings['physics_timestep']:g} s "
        f"per control step; {rate_basis(document)}\n",
        markdown_table(["envs", "env control steps/s", "raw physics control steps/s",
                        "raw physics steps/s", "env overhead",
                        "overhead: median run / CPU time", "compile s (env / raw)",
                        "runs x control steps (env / raw)"], rows),
    ]
    if retried:
        parts.append("\nWorkers started again: " + " | ".join(retried))
    comparison = document.get("flag_compare")
    if comparison:
        fast = {r["num_envs"]: r for r in comparison["with_flag"]["results"]}
        slow = {r["num_envs"]: r for r in comparison["without_flag"]["results"]}
        flag_rows = []
        for speedup in comparison["speedup"]:
            n = speedup["num_envs"]
            flag_rows.append([
                f"{n:,}",
                count(fast[n]["env"]["control_steps_per_s"]),
                count(slow[n]["env"]["control_steps_per_s"]), f"{speedup['env']:.0f}x",
                count(fast[n]["raw"]["control_steps_per_s"]),
                count(slow[n]["raw"]["control_steps_per_s"]), f"{speedup['raw']:.0f}x",
                f"{fast[n]['env']['compile_s']:.1f} / {slow[n]['env']['compile_s']:.1f}",
            ])
        parts += [
            f"\nWith {xla_flags(comparison['with_flag']['xla_flags'])} against "
            f"{xla_flags(comparison['without_flag']['xla_flags'])} (XLA's defaults, in a child "
            f"process), control steps/s, {comparison['settings']['chunk']}-step calls for "
            f"about {comparison['settings']['seconds']:g} s:\n",
            markdown_table(["envs", "env, flag", "env, no flag", "speed-up", "raw, flag",
                            "raw, no flag", "speed-up", "env compile s (flag / none)"],
                           flag_rows),
        ]
    return "\n".join(parts)


def render_env_overhead(document: dict[str, Any]) -> str:
    """Table of ``benchmarks/env_overhead.py``: each part's rate and cost against the physics."""
    names = list(document["results"][0]["variants"])
    header = ["variant"]
    columns = []
    for row in document["results"]:
        header += [f"{row['num_envs']:,} envs: control steps/s", "time / physics"]
        columns.append(row["variants"])
    rows = []
    for name in names:
        cells = [name]
        for variants in columns:
            rate = variants[name]["control_steps_per_s"]
            cells += [count(rate), f"{variants['physics']['control_steps_per_s'] / rate:.2f}"]
        rows.append(cells)
    return "\n".join([run_line(document) + "\n", markdown_table(header, rows)])


RENDERERS: dict[str, Callable[[dict[str, Any]], str]] = {
    "env_sps": render_env_sps,
    "env_overhead": render_env_overhead,
}


def render(path: Path) -> str:
    """The markdown of one results file; ValueError for a benchmark with no renderer."""
    document = json.loads(path.read_text())
    name = document.get("benchmark")
    if name not in RENDERERS:
        raise ValueError(f"{path}: no renderer for benchmark {name!r} "
                         f"(known: {', '.join(RENDERERS)})")
    return RENDERERS[name](document)


def update_readme(readme: Path) -> int:
    """Refill every report block of ``readme`` from its JSON file; returns how many."""
    text = readme.read_text()
    blocks = 0

    def refill(match: re.Match) -> str:
        nonlocal blocks
        blocks += 1
        body = render(readme.parent / match["path"])
        return f"{match[1]}{body}\n{match[4]}"

    readme.write_text(BLOCK.sub(refill, text))
    return blocks


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, nargs="*", help="results JSON files to render")
    parser.add_argument("--readme", type=Path, help="refill this README's report blocks")
    args = parser.parse_args(argv)
    if not args.results and not args.readme:
        parser.error("name results files, or --readme")
    for path in args.results:
        print(f"### {path.name}\n\n{render(path)}\n")
    if args.readme:
        print(f"refilled {update_readme(args.readme)} report block(s) of {args.readme}")


if __name__ == "__main__":
    main()
