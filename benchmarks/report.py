"""Markdown tables from benchmark results JSON files.

    python benchmarks/report.py benchmarks/results/env_sps_cpu.json [more.json ...]
    python benchmarks/report.py --readme docs/benchmarks.md

Each results file names its benchmark (``"benchmark": "env_sps"``, or ``"kind": "ompl_sweep"``
in the OMPL sweep's report); ``RENDERERS`` maps that name to a function ``document ->
markdown``: env_sps, env_overhead, train_sps, compile_time, time_to_success, peers,
ompl_sweep and race. A new benchmark adds its renderer there. Renderers leave out what an
older file does not record. With ``--readme``, every block of a markdown file between

    <!-- report: ../benchmarks/results/NAME.json -->
    <!-- /report -->

(the path relative to that file) is replaced by that file's tables, so the page's numbers
are always the JSON's.
"""

from __future__ import annotations

import argparse
import json
import math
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


def where(device: dict[str, Any]) -> str:
    """The device of a results file in words: the GPU's kind, or the CPU model and cores."""
    platform = device.get("platform", "unknown platform")
    if platform != "cpu":
        return f"{device.get('device_kind', 'unknown device')} ({platform})"
    cores = f", {device['cpu_cores']} cores" if device.get("cpu_cores") else ""
    return f"{device.get('cpu_model', 'CPU')}{cores} (cpu)"


def run_line(document: dict[str, Any]) -> str:
    """One line naming where and with what a results file was made.

    Older files lack some keys (``cpu_cores``, ``xla_flags``, ``source``); what a file does not
    record is left out rather than guessed (a missing ``xla_flags`` is not "unset").
    """
    versions = document.get("versions") or {}
    parts = [where(document.get("device") or {})]
    if versions:
        parts.append(", ".join(f"{name} {version}" for name, version in versions.items()))
    if "xla_flags" in document:
        parts.append(xla_flags(document["xla_flags"]))
    source = document.get("source") or {}
    if source.get("commit"):
        changes = " with local changes to the env" if source.get("env_code_modified") else ""
        parts.append(f"commit {source['commit'][:7]}{changes}")
    if document.get("timestamp"):
        parts.append(document["timestamp"])
    return "; ".join(parts)


def note(document: dict[str, Any]) -> list[str]:
    """The document's free-text ``note`` as a markdown paragraph, if it has one."""
    return [f"\nNote: {document['note']}"] if document.get("note") else []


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


def render_train_sps(document: dict[str, Any]) -> str:
    """Table of ``benchmarks/train_sps.py``: the fused iteration's env steps/s and updates/s."""
    rows = []
    for row in document["results"]:
        update_ms = row.get("update_ms")
        rows.append([
            row["algo"].upper(), f"{row['num_envs']:,}", f"{row['batch_size']:,}",
            row.get("hidden", "-"),
            f"{row.get('steps_per_iteration', '-')} / {row.get('updates_per_iteration', '-')}",
            count(row["env_steps_per_s"]), count(row["updates_per_s"]),
            "-" if update_ms is None else f"{update_ms:.2f}",
            f"{row['iteration_ms']:.1f}" if "iteration_ms" in row else "-",
            f"{row['compile_s']:.1f}" if "compile_s" in row else "-",
        ])
    iterations = (document.get("settings") or {}).get("iterations")
    timed = f"{iterations} timed iterations after one warm-up" if iterations else "timed"
    return "\n".join([
        run_line(document) + "\n",
        f"Rates of the jit'd training iteration ({timed}), compilation not included; "
        f"ms / update is an iteration's time less an env-only iteration's, per update.\n",
        markdown_table(["algo", "envs", "batch", "hidden", "env steps / updates per iteration",
                        "env steps/s", "updates/s", "ms / update", "iteration ms",
                        "compile s"], rows, align="l" + "r" * 9),
        *note(document),
    ])


DEFAULT_THRESHOLDS = ("0.9", "0.95", "0.99")


def threshold_keys(results: Sequence[dict[str, Any]]) -> list[str]:
    """The success thresholds the results were judged at, lowest first."""
    keys = {key for result in results for key in result.get("thresholds") or {}}
    return sorted(keys, key=float) if keys else list(DEFAULT_THRESHOLDS)


def reached(rate: float, threshold: float) -> bool:
    """Whether a held-out success rate meets ``threshold``.

    Rates are float32 means of per-episode successes, so 99 of 100 was logged as 0.98999995
    and 90 of 100 is 0.89999998; the 1e-6 slack is far below 1 / n for any set up to 100,000.
    """
    return rate >= threshold - 1e-6


def first_crossings(curve: Sequence[Sequence[float]],
                    thresholds: Sequence[float]) -> dict[str, dict[str, Any] | None]:
    """``{str(t): {"wall_s", "env_steps"} | None}``: the first point of a
    ``[[wall_s, env_steps, success], ...]`` curve that reached each threshold."""
    out = {}
    for t in thresholds:
        hit = next((point for point in curve if reached(point[2], t)), None)
        out[str(t)] = None if hit is None else {"wall_s": hit[0], "env_steps": hit[1]}
    return out


def first_reach(result: dict[str, Any], threshold: str) -> dict[str, Any] | None:
    """``{"wall_s", "env_steps"}`` when held-out success first reached ``threshold``, or None.

    Read from the result's ``thresholds``; a file without that key gets it from its curve.
    """
    thresholds = result.get("thresholds") or {}
    if threshold in thresholds:
        return thresholds[threshold]
    return first_crossings(result.get("curve") or [], [float(threshold)])[str(float(threshold))]


def best_success(result: dict[str, Any]) -> float | None:
    """The highest held-out success rate of a result's curve and its final evaluation."""
    rates = [point[2] for point in result.get("curve") or []]
    if result.get("final_success_rate") is not None:
        rates.append(result["final_success_rate"])
    return max(rates) if rates else None


def reach_cell(result: dict[str, Any], threshold: str) -> str:
    """'wall s / env steps' of a threshold's first crossing, or 'not reached (best X%)'."""
    hit = first_reach(result, threshold)
    if hit is None:
        best = best_success(result)
        return "not reached" if best is None else f"not reached (best {best:.1%})"
    steps = f" / {hit['env_steps']:,}" if hit.get("env_steps") is not None else ""
    return f"{hit['wall_s']:.0f} s{steps}"


def sentence(clauses: Sequence[str]) -> str:
    """Clauses joined by semicolons, as one sentence (only its first letter raised)."""
    text = "; ".join(clauses)
    return text[:1].upper() + text[1:] + "."


def percent(rate: float | None) -> str:
    """A success rate as a percentage with one decimal, '-' when missing."""
    return "-" if rate is None else f"{rate:.1%}"


def seconds(value: float | None) -> str:
    """Seconds without decimals, '-' when missing."""
    return "-" if value is None else f"{value:.0f}"


def threshold_header(keys: Sequence[str]) -> list[str]:
    """One column title per threshold."""
    return [f"{float(key):.0%} at (s / env steps)" for key in keys]


def render_time_to_success(document: dict[str, Any]) -> str:
    """Table of ``benchmarks/time_to_success.py``: wall-clock to 90 / 95 / 99% success."""
    results = document["results"]
    keys = threshold_keys(results)
    rows = []
    for result in results:
        rows.append([
            result["trainer"], seconds(result.get("compile_s")), seconds(result.get("wall_s")),
            f"{result['env_steps']:,}" if "env_steps" in result else "-",
            percent(result.get("final_success_rate")),
            *[reach_cell(result, key) for key in keys],
        ])
    limit = document.get("minutes")
    targets = sorted({r["num_eval_targets"] for r in results if r.get("num_eval_targets")})
    about = ["wall s counts from before compilation, so it includes compile s"]
    if limit:
        about.insert(0, f"{limit:g}-minute limit per trainer")
    if targets:
        about.append(f"held-out success on {' / '.join(f'{n:,}' for n in targets)} targets")
    flags = [f"`{r['trainer']}`: `{' '.join(r['flags'])}`" for r in results if r.get("flags")]
    parts = [
        run_line(document) + "\n",
        sentence(about) + "\n",
        markdown_table(["trainer", "compile s", "wall s", "env steps", "final success",
                        *threshold_header(keys)], rows),
    ]
    if flags:
        parts.append("\ntrain.py flags: " + "; ".join(flags))
    return "\n".join(parts + note(document))


def trainer_name(result: dict[str, Any]) -> str:
    """A result's trainer: its own name, or Brax's algorithm in capitals, with its seed where
    that is not the default 0 (so that two seeds of one trainer can be told apart)."""
    if result.get("trainer"):
        return result["trainer"]
    seed = (result.get("settings") or {}).get("seed", 0)
    return f"Brax {result['algo'].upper()}" + (f" (seed {seed})" if seed else "")


def render_peers(document: dict[str, Any]) -> str:
    """Table of ``benchmarks/peers.py``: Brax's PPO and SAC (and any of ours) against time."""
    results = document["results"]
    keys = threshold_keys(results)
    rows = []
    for result in results:
        startup = result.get("compile_s", (result.get("calibration") or {}).get("startup_s"))
        wall = seconds(result.get("wall_s"))
        if result.get("eval_s") is not None:
            wall += f" ({result['eval_s']:.0f})"
        rows.append([
            trainer_name(result),
            f"{(result.get('settings') or {}).get('num_envs', '-'):,}",
            seconds(startup), wall,
            f"{result['env_steps']:,}" if "env_steps" in result else "-",
            percent(result.get("final_success_rate")),
            *[reach_cell(result, key) for key in keys],
            result.get("stopped", "-"),
        ])
    about = []
    if document.get("minutes"):
        about.append(f"{document['minutes']:g} minutes per trainer")
    if document.get("eval_targets"):
        seed = f" (seed {document['eval_seed']})" if "eval_seed" in document else ""
        about.append(f"{document['eval_targets']:,} held-out targets{seed}")
    about.append("start-up s: compile s, or for Brax the calibration run's start-up (compile, "
                 "prefill, first evaluation)")
    return "\n".join([
        run_line(document) + "\n",
        sentence(about) + "\n",
        markdown_table(["trainer", "envs", "start-up s", "wall s (eval s)", "env steps",
                        "final success", *threshold_header(keys), "stopped by"], rows,
                       align="l" + "r" * (len(keys) + 6)),
        *note(document),
    ])


def success_with_interval(run: dict[str, Any]) -> str:
    """The success rate, with its 95% interval in brackets where the file records one."""
    interval = run.get("success_ci95") or run.get("ci95")
    if not interval:
        return percent(run.get("success_rate"))
    low, high = interval
    return f"{percent(run.get('success_rate'))} [{100 * low:.1f}, {100 * high:.1f}]"


def render_ompl_sweep(document: dict[str, Any]) -> str:
    """Table of ``mjx_ur5.baselines.ompl_sweep``: the planning baseline's success per run."""
    runs = document.get("runs") or [{**(document.get("primary") or {}), **document}]
    trial_counts = sorted({k for run in runs for k in run.get("trials") or {}}, key=int)
    rows = []
    for run in runs:
        trials = run.get("trials") or {}
        failures = run.get("failures") or {}
        median = {name: (run.get(name) or {}).get("median")
                  for name in ("plan_time", "time_to_arrival")}
        rows.append([
            run.get("planner", "-"),
            f"{run['time_limit']:g}" if "time_limit" in run else "-",
            f"{run.get('num_targets', document.get('num_targets', 0)):,}",
            success_with_interval(run), percent(run.get("success_rate_untimed")),
            " / ".join(percent(trials.get(k)) for k in trial_counts) or "-",
            " / ".join(str(failures.get(cause, "-")) for cause in
                       ("no_ik", "collision", "planning_timeout", "execution_miss")),
            "-" if median["plan_time"] is None else f"{1e3 * median['plan_time']:.1f}",
            "-" if median["time_to_arrival"] is None else f"{median['time_to_arrival']:.2f}",
        ])
    machine = document.get("machine") or {}
    line = [document.get("method", "OMPL baseline")]
    if "num_targets" in document:
        seed = f", seed {document['seed']}" if "seed" in document else ""
        line.append(f"{document['num_targets']:,} held-out targets{seed}")
    if "wall_clock_s" in document:
        workers = f" on {document['workers']} worker(s)" if "workers" in document else ""
        line.append(f"wall clock {document['wall_clock_s']:.1f} s{workers}")
    if machine:
        line.append(", ".join(filter(None, [
            machine.get("platform"),
            f"{machine['cpu_count']} CPUs" if machine.get("cpu_count") else None,
            f"Python {machine['python']}" if machine.get("python") else None])))
    trials_title = f"first {' / '.join(trial_counts)} targets" if trial_counts else "trials"
    return "\n".join([
        "; ".join(line) + "\n",
        markdown_table(["planner", "time limit s", "targets", "success", "untimed success",
                        trials_title, "failures: no IK / collision / timeout / miss",
                        "plan time median ms", "arrival median s"], rows,
                       align="l" + "r" * 8),
        *note(document),
    ])


def render_compile_time(document: dict[str, Any]) -> str:
    """Table of ``benchmarks/compile_time.py``: start-up phase by phase per XLA flag set."""
    rows = []
    for row in document["results"]:
        flags = f"`{row['xla_flags']}`" if row.get("xla_flags") else "(none)"
        if "error" in row:
            rows.append([flags, f"failed: {row['error']}", *["-"] * 9])
            continue
        phases = ("startup_s", "init_lower_s", "init_s", "iteration_lower_s",
                  "iteration_compile_s", "eval_lower_s", "eval_compile_s")
        rows.append([flags, *(f"{row.get(key, math.nan):.1f}" for key in phases),
                     f"{row['iteration_ms']:.1f}", count(row["env_steps_per_s"]),
                     count(row["updates_per_s"])])
    split = [r for r in document["results"] if "env_part_compile_s" in r]
    parts = []
    if split:
        first_order = any(r.get("parts_first") for r in split)
        order = "; the parts compiled before the iteration (`--parts-first`)" \
            if first_order else ""
        parts = [
            "The iteration's parts compiled as programs of their own (`--parts`): its env "
            "steps with their automatic resets, the same without them, and its gradient "
            "updates; within the env steps, their physics substeps alone (the env's "
            "`physics_step`: `mjx.step`, or the chain step) and one batched "
            "`mjx.kinematics` (files from before these two were measured show '-')"
            f"{order}.\n",
            markdown_table(["XLA_FLAGS", "iteration compile s", "env steps compile s",
                            "without resets s", "updates compile s", "physics s",
                            "mjx.kinematics s"],
                           [[f"`{r['xla_flags']}`" if r.get("xla_flags") else "(none)",
                             *(f"{r[k]:.1f}" if k in r else "-"
                               for k in ("iteration_compile_s", "env_part_compile_s",
                                         "step_part_compile_s", "update_part_compile_s",
                                         "physics_part_compile_s",
                                         "kinematics_part_compile_s"))]
                            for r in split], align="lrrrrrr") + "\n"]
    first = next((r for r in document["results"] if "error" not in r), {})
    shape = (f"{first['algo'].upper()}, {first['num_envs']:,} envs, batch "
             f"{first['batch_size']:,}, {first['steps_per_iteration']} env steps and "
             f"{first['updates_per_iteration']} updates per iteration, "
             f"{first['num_eval_targets']:,} held-out targets" if first else "")
    if first.get("physics"):
        shape += f", {first['physics']} physics"
    flags = document.get("settings", {}).get("train_flags")
    if flags:
        shape += f"; train.py flags `{' '.join(flags)}`"
    return "\n".join([
        run_line(document) + "\n",
        f"Start-up in seconds, a fresh process per flag set ({shape}), each phase timed apart; "
        f"start-up = the three lowerings + the largest of the three compiles (train.py "
        f"compiles the evaluator and the initial state beside the iteration). Rates after "
        f"compilation.\n",
        markdown_table(["XLA_FLAGS", "start-up s", "init lower s", "init compile + run s",
                        "iteration lower s", "iteration compile s", "eval lower s",
                        "eval compile s", "iteration ms", "env steps/s", "updates/s"], rows,
                       align="l" + "r" * 10) + ("\n" if parts else ""),
        *parts,
        *note(document),
    ])


def render_race(document: dict[str, Any]) -> str:
    """Table of ``benchmarks/race.py``: seconds from process start to each threshold."""
    results = document["trainers"]
    keys = sorted({k for r in results for k in r.get("seconds_to", {})}, key=float)
    rows = []
    for r in results:
        cells = []
        for key in keys:
            s = (r.get("seconds_to") or {}).get(key)
            steps = (r.get("env_steps_to") or {}).get(key)
            cells.append("-" if s is None else
                         f"{s:.1f} s" + (f" / {steps:,}" if steps is not None else ""))
        rows.append([f"{r['name']} ({r['kind']})", r["seed"], seconds(r.get("startup_s")),
                     seconds(r.get("compile_s")), *cells,
                     count(r["env_steps_per_s"]) if r.get("env_steps_per_s") else "-",
                     percent(r.get("final_success_rate")),
                     r.get("stopped") or (f"no result: {r['error']}" if "error" in r else "-")])
    versions = document.get("versions") or {}
    about = [f"{document['eval_targets']:,} held-out targets (seed {document['eval_seed']}), "
             f"success by the '{document['criterion']}' rule",
             f"a budget of {document['budget_s']:g} s per trainer",
             "every time counts from the trainer's process start (imports, compilation and "
             "evaluations included)"]
    summary = []
    if document.get("summary"):
        def cell(row, key):
            n, median = row["reached"][key], row["median_s"][key]
            text = f"{n}/{len(row['seeds'])}" + ("" if median is None else f", {median:.1f} s")
            ratio = (row.get("vs_best_brax") or {}).get(key)
            return text + ("" if ratio is None else f" ({ratio:.2f}x)")

        summary = [
            "\nOver seeds: how many reached each threshold, the median seconds (a miss counts "
            "as slower than any time; no median once half the seeds or more missed), and for "
            "ours the best Brax trainer's median over ours (above 1: ours sooner).\n",
            markdown_table(["trainer", "seeds",
                            *(f"{100 * float(k):g}%: reached, median (vs Brax)" for k in keys)],
                           [[f"{r['name']} ({r['kind']})", " ".join(map(str, r["seeds"])),
                             *(cell(r, k) for k in keys)] for r in document["summary"]],
                           align="ll" + "r" * len(keys))]
    merged = ([f"\nMerged from {', '.join(document['merged_from'])}."]
              if document.get("merged_from") else [])
    return "\n".join([
        f"{document['device']}; " + ", ".join(f"{k} {v}" for k, v in versions.items()) +
        f"; {document['date']}\n",
        sentence(about) + "\n",
        markdown_table(["trainer", "seed", "start-up s", "compile s",
                        *threshold_header(keys), "env steps/s", "final success",
                        "stopped by"], rows,
                       align="l" + "r" * (len(keys) + 6)),
        *summary,
        *merged,
        *note(document),
    ])


def render_startup(document: dict[str, Any]) -> str:
    """Tables of ``benchmarks/startup.py``: every run in order, then each tree's medians."""
    trees = {t["name"]: t for t in document["trees"]}

    def tree(name):
        t = trees.get(name, {})
        commit = t.get("commit") or "no git checkout"
        return f"{name} ({commit}{', modified' if t.get('modified') else ''})"

    runs = [[r["round"], tree(r["tree"]), seconds(r.get("process_wall_s")),
             seconds(r.get("compile_s")), seconds(r.get("first_eval_wall_s")),
             r["error"] if r.get("error") else "-"] for r in document["runs"]]
    medians = [[tree(m["tree"]), m["runs"], seconds(m["median_process_wall_s"]),
                seconds(m["median_compile_s"]), seconds(m["median_first_eval_wall_s"])]
               for m in document["summary"]]
    flags = " ".join(document["settings"]["train_flags"])
    return "\n".join([
        run_line(document) + "\n",
        f"`train.py {flags}`, a fresh process per run with the compilation cache off, the "
        f"trees taking turns; process = start to exit, compile = train.py's own count, first "
        f"evaluation = the run's wall-clock at its first held-out evaluation.\n",
        markdown_table(["round", "tree", "process s", "compile s", "first evaluation s",
                        "error"], runs, align="rlrrrl"),
        "",
        markdown_table(["tree", "runs", "median process s", "median compile s",
                        "median first evaluation s"], medians, align="lrrrr"),
    ])


RENDERERS: dict[str, Callable[[dict[str, Any]], str]] = {
    "env_sps": render_env_sps,
    "env_overhead": render_env_overhead,
    "train_sps": render_train_sps,
    "compile_time": render_compile_time,
    "time_to_success": render_time_to_success,
    "peers": render_peers,
    "ompl_sweep": render_ompl_sweep,
    "race": render_race,
    "startup": render_startup,
}


def render(path: Path) -> str:
    """The markdown of one results file; ValueError for a benchmark with no renderer.

    The benchmark is named by ``"benchmark"``, or by ``"kind"`` in files written by mjx_ur5
    itself (the OMPL sweep).
    """
    document = json.loads(path.read_text())
    name = document.get("benchmark", document.get("kind"))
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
