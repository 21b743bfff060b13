"""What a run writes besides checkpoints: metrics CSV, TensorBoard events, PNG plots."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

METRICS_CSV = "metrics.csv"
COLUMNS = (
    "env_steps", "updates", "wall_seconds", "env_steps_per_second", "updates_per_second",
    "reward_mean", "reward_std", "episode_return_mean", "episode_return_std", "episodes",
    "train_success_rate", "train_arrival_rate", "train_pose_success_rate", "q_mean", "q_std",
    "critic_loss", "actor_loss", "limit_stops", "limit_violations", "eval_success_rate",
    "eval_pose_success_rate", "eval_final_distance",
    # obstacle scenes only (empty in free space)
    "train_collision_rate", "eval_collision_rate",
    # imitation runs only: the round's re-plans (``imitation_replans``)
    "replans",
)


class MetricsLog:
    """Append-only CSV and TensorBoard log of one run directory.

    On resume, rows beyond the restored step (written after the last checkpoint) are dropped,
    so the curves continue exactly from the checkpoint; TensorBoard is told to purge its
    events past that step (``purge_step``), so that it shows one timeline.
    """

    def __init__(self, run_dir: Path, resume_step: int | None = None):
        self.path = run_dir / METRICS_CSV
        rows = []
        if resume_step is not None and self.path.is_file():
            with self.path.open() as f:
                # A row a kill cut short has missing cells (None): it is dropped, not kept
                # with a truncated step count.
                rows = [r for r in csv.DictReader(f)
                        if None not in r and None not in r.values()
                        and int(r["env_steps"]) <= resume_step]
        # Written beside and renamed over, so a kill here leaves the old file whole.
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS, restval="")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)
        try:
            from tensorboardX import SummaryWriter
            purge = None if resume_step is None else resume_step + 1
            self.tb = SummaryWriter(str(run_dir / "tensorboard"), purge_step=purge)
        except ImportError:  # tensorboardX is a dependency; stay usable without it
            self.tb = None

    def write(self, row: dict[str, float]) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=COLUMNS).writerow(
                {k: row.get(k, "") for k in COLUMNS})
        if self.tb is not None:
            for key, value in row.items():
                if key != "env_steps" and value not in ("", None) and math.isfinite(value):
                    self.tb.add_scalar(key, float(value), int(row["env_steps"]))
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """The metrics CSV (a run directory's, or a CSV file itself) as float columns (missing
    cells as NaN)."""
    path = Path(path)
    with (path / METRICS_CSV if path.is_dir() else path).open() as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) if r.get(k) not in (None, "") else math.nan
                         for r in rows]) for k in COLUMNS}


def plot_curves(run_dir: Path) -> list[Path]:
    """The paper's Figs. 6 and 7: average reward and average Q against env steps, +-1 std."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = read_metrics(run_dir)
    out = []
    panels = (
        ("reward.png", "episode_return_mean", "episode_return_std", "average episode reward"),
        ("q_value.png", "q_mean", "q_std", "average Q value"),
        ("success.png", "eval_pose_success_rate", None, "held-out success rate"),
    )
    for name, mean_key, std_key, label in panels:
        x, y = m["env_steps"], m[mean_key]
        keep = np.isfinite(y)
        if not keep.any():
            continue
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
        ax.plot(x[keep], y[keep], color="tab:blue",
                label="pose success" if name == "success.png" else None)
        if name == "success.png":
            arrival = np.isfinite(m["eval_success_rate"])
            ax.plot(x[arrival], m["eval_success_rate"][arrival], color="tab:orange",
                    label="arrival")
            ax.legend()
        if std_key is not None:
            s = np.nan_to_num(m[std_key][keep])
            ax.fill_between(x[keep], y[keep] - s, y[keep] + s, color="tab:blue", alpha=0.25)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(run_dir / name)
        plt.close(fig)
        out.append(run_dir / name)
    return out
