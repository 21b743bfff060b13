"""Entry point of ``train.py``: flags -> RunConfig -> train -> summary line."""

from __future__ import annotations

import argparse

import jax

from mjx_ur5._xla import add_compile_cache_flag, apply_compile_cache
from mjx_ur5.checkpoints import CheckpointError, locate, read_config
from mjx_ur5.cli import build_parser, config_from_args
from mjx_ur5.config import PRESETS, default_preset
from mjx_ur5.training.run import TrainingDiverged, train


def main(argv: list[str]) -> int:
    backend = jax.default_backend()
    # The preset decides the defaults that --help shows, so it is read first.
    pre = argparse.ArgumentParser(add_help=False)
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
    args = parser.parse_args(argv)
    apply_compile_cache(parser, args)
    base = None
    if getattr(args, "resume", False) and "--preset" in " ".join(argv):
        parser.error("--preset starts a new run; a resumed run keeps its saved settings")
    if getattr(args, "resume", False):
        # Resuming continues the saved configuration; only the flags given change it.
        if not getattr(args, "run_dir", ""):
            parser.error("--resume needs --run-dir naming the run to continue")
        try:
            run_dir, step = locate(args.run_dir)
            base = read_config(run_dir / "checkpoints" / str(step))
        except CheckpointError as err:
            parser.exit(2, f"train.py: error: {err}\n")
    try:
        cfg = config_from_args(args, preset, base)
    except (ValueError, TypeError) as err:
        parser.error(str(err))
    try:
        result = train(cfg)
    except CheckpointError as err:
        parser.exit(2, f"train.py: error: {err}\n")
    except TrainingDiverged as err:
        parser.exit(3, f"train.py: training diverged: {err}\n")
    print(f"done: {result.env_steps:,} env steps in {result.wall_seconds:.0f} s "
          f"(compile {result.compile_seconds:.0f} s) | held-out pose success "
          f"{100 * result.eval_pose_success_rate:.1f}%, arrival "
          f"{100 * result.eval_success_rate:.1f}% on {result.num_eval_targets} targets | "
          f"joint-limit violations {result.limit_violations} | checkpoint {result.checkpoint}")
    return 0
