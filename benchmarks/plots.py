"""PNG plots of the benchmark results JSON files.

    python benchmarks/plots.py [--results benchmarks/results] [--out benchmarks/results]

Every ``*.json`` of the results folder is read and sorted by its ``"benchmark"`` key, not its
file name, so files made later (``train_sps_gpu.json``, ``peers_h200.json``, ...) are picked
up by themselves. Writes

- ``env_throughput.png``: env and raw-physics control steps/s against num_envs (log-log), one
  colour per ``env_sps`` file, labelled by device;
- ``train_throughput.png``: the training iteration's env steps/s against num_envs and its
  gradient updates/s against batch size, per algorithm, from every ``train_sps`` file;
- ``success_vs_wallclock.png``: held-out success rate against wall-clock seconds of every
  trainer in the ``time_to_success`` and ``peers`` files, one panel per device, with the
  60-second and 99% marks dashed.

A plot whose inputs are missing is skipped with a note. Drawn with matplotlib's Agg canvas
(no display, no pyplot state).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if __package__ in (None, ""):   # run as `python benchmarks/plots.py`: the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.report import trainer_name  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
SUCCESS_TARGET = 0.99
TIME_BUDGET_S = 60.0

Document = dict[str, Any]


def load_benchmarks(folder: Path) -> dict[str, list[tuple[Path, Document]]]:
    """Every results document under ``folder``, by benchmark name, in file-name order.

    Files that are not JSON objects naming a ``"benchmark"`` (run summaries, the OMPL sweep's
    ``"kind"`` report) are left out.
    """
    found: dict[str, list[tuple[Path, Document]]] = defaultdict(list)
    for path in sorted(folder.glob("*.json")):
        try:
            document = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            print(f"note: {path} not read ({err})")
            continue
        if isinstance(document, dict) and isinstance(document.get("benchmark"), str):
            found[document["benchmark"]].append((path, document))
    return dict(found)


def device_label(document: Document) -> str:
    """Short device name of a results file: the GPU kind, or 'CPU, N cores'."""
    device = document.get("device") or {}
    if device.get("platform", "cpu") != "cpu":
        return device.get("device_kind") or device["platform"].upper()
    cores = device.get("cpu_cores")
    return f"CPU, {cores} cores" if cores else "CPU"


def run_labels(documents: Sequence[Document]) -> list[str]:
    """Each document's device label, with its date where several share a device (runs on
    different days are not to be read as one sweep)."""
    kinds = [((d.get("device") or {}).get("platform", "cpu"),
              (d.get("device") or {}).get("device_kind")) for d in documents]
    return [f"{device_label(d)}, {str(d.get('timestamp', ''))[:10]}" if kinds.count(kind) > 1
            else device_label(d) for kind, d in zip(kinds, documents)]


def _save(figure: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    FigureCanvasAgg(figure).print_png(str(path))
    print(f"wrote {path}")
    return path


def _finish_log_axes(axes: Axes, xlabel: str, ylabel: str, title: str) -> None:
    axes.set_xscale("log", base=2)
    axes.set_yscale("log")
    axes.set(xlabel=xlabel, ylabel=ylabel, title=title)
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize="small")


def _labelled_line(axes: Axes, xs: Sequence[float], ys: Sequence[float], label: str) -> None:
    """A line with each point's value written beside it (sweeps are often one or two sizes)."""
    (line,) = axes.plot(xs, ys, "o-", label=label)
    for x, y in zip(xs, ys):
        axes.annotate(f"{y:,.0f}", (x, y), textcoords="offset points", xytext=(5, 4),
                      fontsize="x-small", color=line.get_color())


def plot_env_throughput(documents: Sequence[Document], path: Path) -> Path:
    """Env (solid) and raw physics (dashed) control steps/s against num_envs, per file."""
    figure = Figure(figsize=(7, 4.5))
    axes = figure.add_subplot()
    for index, document in enumerate(documents):
        rows = [row for row in document["results"] if "skipped" not in row]
        envs = [row["num_envs"] for row in rows]
        colour = f"C{index}"
        label = device_label(document)
        axes.plot(envs, [row["env"]["control_steps_per_s"] for row in rows], "o-",
                  color=colour, label=f"{label}: env")
        axes.plot(envs, [row["raw"]["control_steps_per_s"] for row in rows], "s--",
                  color=colour, alpha=0.7, label=f"{label}: raw physics")
    _finish_log_axes(axes, "num_envs", "control steps / s",
                     "Env throughput against the raw MJX physics")
    return _save(figure, path)


def plot_train_throughput(documents: Sequence[Document], path: Path) -> Path:
    """Env steps/s against num_envs and updates/s against batch size, per algorithm.

    Each line holds the other size fixed (a batch size on the left, num_envs on the right),
    so a sweep over both sizes gives one line per fixed value.
    """
    figure = Figure(figsize=(11, 4.5))
    env_axes, update_axes = figure.subplots(1, 2)
    for document, device in zip(documents, run_labels(documents)):
        by_batch: dict[tuple[str, int], list[dict]] = defaultdict(list)
        by_envs: dict[tuple[str, int], list[dict]] = defaultdict(list)
        for row in document["results"]:
            by_batch[row["algo"], row["batch_size"]].append(row)
            by_envs[row["algo"], row["num_envs"]].append(row)
        for (algo, batch), rows in sorted(by_batch.items()):
            rows.sort(key=lambda row: row["num_envs"])
            _labelled_line(env_axes, [r["num_envs"] for r in rows],
                           [r["env_steps_per_s"] for r in rows],
                           f"{algo.upper()}, batch {batch:,} ({device})")
        for (algo, envs), rows in sorted(by_envs.items()):
            rows.sort(key=lambda row: row["batch_size"])
            _labelled_line(update_axes, [r["batch_size"] for r in rows],
                           [r["updates_per_s"] for r in rows],
                           f"{algo.upper()}, {envs:,} envs ({device})")
    _finish_log_axes(env_axes, "num_envs", "env steps / s", "Training: env steps / s")
    _finish_log_axes(update_axes, "batch size", "gradient updates / s",
                     "Training: gradient updates / s")
    return _save(figure, path)


def plot_success_vs_wallclock(documents: Sequence[Document], path: Path) -> Path:
    """Held-out success against wall-clock, one panel per device, one line per trainer."""
    by_device: dict[str, list[Document]] = defaultdict(list)
    for document in documents:
        by_device[device_label(document)].append(document)
    figure = Figure(figsize=(7 * len(by_device), 4.5))
    panels = figure.subplots(1, len(by_device), squeeze=False)[0]
    for axes, (device, device_documents) in zip(panels, by_device.items()):
        drawn = [(document, result) for document in device_documents
                 for result in document["results"] if _has_curve(result, device)]
        # tab20: enough distinct colours for every trainer of a panel (the default cycle
        # repeats after ten).
        colours = matplotlib.colormaps["tab20"].colors
        # A panel judged on more than one target-set size names each line's.
        sizes = {eval_targets(document, result) for document, result in drawn}
        for i, (document, result) in enumerate(drawn):
            curve = result["curve"]
            style = "--" if document.get("benchmark") == "peers" else "-"
            axes.plot([point[0] for point in curve], [point[2] for point in curve],
                      style, marker=".", label=curve_label(document, result, len(sizes) > 1),
                      color=colours[i % len(colours)])
        axes.axvline(TIME_BUDGET_S, color="grey", linestyle="--", linewidth=1)
        axes.axhline(SUCCESS_TARGET, color="grey", linestyle="--", linewidth=1)
        axes.set(xlabel="wall-clock s (compilation included)", ylabel="held-out success rate",
                 title=device, ylim=(0, 1.02))
        axes.set_xlim(left=0)
        axes.yaxis.set_major_formatter("{x:.0%}")
        axes.grid(True, alpha=0.3)
        axes.legend(fontsize="x-small", ncol=2 if len(drawn) > 8 else 1)
    return _save(figure, path)


def eval_targets(document: Document, result: dict) -> int | None:
    """How many held-out targets judged ``result``: time_to_success records it per trainer,
    peers per file; None where neither does."""
    return result.get("num_eval_targets", document.get("eval_targets"))


def curve_label(document: Document, result: dict, name_targets: bool) -> str:
    """The trainer's name, with its target-set size if ``name_targets`` and it is known."""
    size = eval_targets(document, result)
    return trainer_name(result) + (f", {size:,} targets" if name_targets and size else "")


def _has_curve(result: dict, device: str) -> bool:
    """Whether a result has a line to draw: two evaluations or more (a run stopped by its
    time limit right after compiling has one)."""
    points = len(result.get("curve") or [])
    if points < 2:
        print(f"note: {trainer_name(result)} ({device}) has {points} evaluation(s): not drawn")
    return points >= 2


PLOTS = (
    ("env_throughput.png", ("env_sps",), plot_env_throughput),
    ("train_throughput.png", ("train_sps",), plot_train_throughput),
    ("success_vs_wallclock.png", ("time_to_success", "peers"), plot_success_vs_wallclock),
)


def write_plots(results: Path, out: Path) -> list[Path]:
    """Every plot whose inputs exist under ``results``, written to ``out``; their paths."""
    found = load_benchmarks(results)
    written = []
    for name, benchmarks, plot in PLOTS:
        documents = [document for benchmark in benchmarks
                     for _, document in found.get(benchmark, [])]
        if not documents:
            print(f"note: no {' or '.join(benchmarks)} results in {results}: {name} skipped")
            continue
        written.append(plot(documents, out / name))
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", type=Path, default=RESULTS,
                        help="folder of results JSON files (default %(default)s)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for the PNG files (default: the results folder)")
    args = parser.parse_args(argv)
    write_plots(args.results, args.out or args.results)


if __name__ == "__main__":
    main()
