"""Entry point of ``train.py``: flags -> RunConfig -> train -> summary line."""

from __future__ import annotations

import shlex
import signal

import jax

from mjx_ur5._xla import (
    add_compile_cache_flag,
    add_verbose_flag,
    apply_compile_cache,
    quiet_library_logs,
)
from mjx_ur5.checkpoints import CheckpointError, locate, newest_config
from mjx_ur5.cli import build_parser, config_from_args
from mjx_ur5.config import PRESETS, default_preset
from mjx_ur5.messages import OneLineParser
from mjx_ur5.training.imitate import ImitationError
from mjx_ur5.training.run import NothingToDo, TrainingDiverged, train
from mjx_ur5.training.sharding import DeviceError, initialize_distributed


def add_distributed_flags(parser) -> None:
    """A multi-process run's flags (process settings, not part of the run's configuration)."""
    parser.add_argument("--coordinator-address", default=None, metavar="HOST:PORT",
                        help="multi-process (multi-host) training: process 0's address, "
                             "which every process names (env JAX_COORDINATOR_ADDRESS); "
                             "process 0 alone logs, evaluates and writes the run's files")
    parser.add_argument("--num-processes", type=int, default=None,
                        help="processes of a multi-process run (env JAX_NUM_PROCESSES)")
    parser.add_argument("--process-id", type=int, default=None,
                        help="this process's index, 0 to --num-processes - 1 (env "
                             "JAX_PROCESS_ID)")


def main(argv: list[str]) -> int:
    """Run ``train.py`` with ``argv``; returns the exit status (0 done or nothing to do, 130
    or 143 stopped by SIGINT or SIGTERM; bad input exits via SystemExit 2, divergence 3)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C outside the training loop (which stops cleanly)
        print("train.py: interrupted", flush=True)
        return 128 + signal.SIGINT


def _main(argv: list[str]) -> int:
    # jax.distributed must start before any backend does.
    dist = OneLineParser(prog="train.py", add_help=False)
    add_distributed_flags(dist)
    known = dist.parse_known_args(argv)[0]
    try:
        initialize_distributed(known.coordinator_address, known.num_processes,
                               known.process_id)
    except (ValueError, RuntimeError) as err:
        dist.exit(2, f"train.py: error: cannot start the multi-process run: "
                     f"{' '.join(str(err).split())}\n")
    backend = jax.default_backend()
    # The preset decides the defaults that --help shows, so it is read first.
    pre = OneLineParser(prog="train.py", add_help=False)
    pre.add_argument("--preset", choices=sorted(PRESETS), default=default_preset(backend))
    preset = pre.parse_known_args(argv)[0].preset
    parser = build_parser("Train DDPG or TD3 on the MJX UR5 reach task of Liu et al. (2021). "
                          f"Defaults shown are those of the preset {preset!r} (backend found: "
                          f"{backend}).", preset)
    parser.add_argument("--preset", choices=sorted(PRESETS), default=default_preset(backend),
                        help="settings to start from: 'cpu' and 'gpu' are the defaults of "
                             "their backends, 'paper' is the paper's Algorithm 1 (one env, "
                             "batch 512, one update per env step, 43,000 env steps); flags "
                             "override any of them")
    add_compile_cache_flag(parser)
    add_verbose_flag(parser)
    add_distributed_flags(parser)
    args = parser.parse_args(argv)
    apply_compile_cache(parser, args)
    quiet_library_logs(args.verbose)
    base = None
    if getattr(args, "resume", False) and "--preset" in " ".join(argv):
        parser.error("--preset starts a new run; a resumed run keeps its saved settings")
    if getattr(args, "resume", False):
        # Resuming continues the saved configuration; only the flags given change it.
        if not getattr(args, "run_dir", ""):
            parser.error("--resume needs --run-dir naming the run to continue")
        try:
            run_dir, _ = locate(args.run_dir)
            base = newest_config(run_dir)
        except CheckpointError as err:
            parser.exit(2, f"train.py: error: {err}\n")
    try:
        cfg = config_from_args(args, preset, base)
    except (ValueError, TypeError) as err:
        parser.error(str(err))
    try:
        result = train(cfg)
    except NothingToDo as err:
        print(f"nothing to do: {err}")
        return 0
    except (CheckpointError, DeviceError, ImitationError) as err:
        parser.exit(2, f"train.py: error: {' '.join(str(err).split())}\n")
    except TrainingDiverged as err:
        parser.exit(3, f"train.py: training diverged: {err}\n")
    if jax.process_index() != 0:  # process 0 alone reports
        return 128 + signal.Signals[result.stopped_by] if result.stopped_by in (
            "SIGINT", "SIGTERM") else 0
    if result.stopped_by in ("SIGINT", "SIGTERM"):
        print(f"stopped by {result.stopped_by} at {result.env_steps:,} env steps; resume "
              f"with: python train.py --run-dir {shlex.quote(str(result.run_dir))} --resume",
              flush=True)
        return 128 + signal.Signals[result.stopped_by]
    print(f"done: {result.env_steps:,} env steps in {result.wall_seconds:.0f} s "
          f"(compile {result.compile_seconds:.0f} s) | held-out pose success "
          f"{100 * result.eval_pose_success_rate:.1f}%, arrival "
          f"{100 * result.eval_success_rate:.1f}% on {result.num_eval_targets} targets | "
          f"joint-limit violations {result.limit_violations} | checkpoint {result.checkpoint}")
    return 0
