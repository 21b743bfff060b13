"""Entry point of ``train.py``: flags -> RunConfig -> train -> summary line."""

from __future__ import annotations

import jax

from mjx_ur5._xla import add_compile_cache_flag, apply_compile_cache
from mjx_ur5.checkpoints import CheckpointError, locate, read_config
from mjx_ur5.cli import build_parser, config_from_args
from mjx_ur5.training.run import TrainingDiverged, train


def main(argv: list[str]) -> int:
    backend = jax.default_backend()
    parser = build_parser("Train DDPG or TD3 on the MJX UR5 reach task of Liu et al. (2021). "
                          f"Defaults shown are those for the backend found ({backend}).",
                          backend)
    add_compile_cache_flag(parser)
    args = parser.parse_args(argv)
    apply_compile_cache(parser, args)
    base = None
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
        cfg = config_from_args(args, backend, base)
    except (ValueError, TypeError) as err:
        parser.error(str(err))
    try:
        result = train(cfg)
    except CheckpointError as err:
        parser.exit(2, f"train.py: error: {err}\n")
    except TrainingDiverged as err:
        parser.exit(3, f"train.py: training diverged: {err}\n")
    print(f"done: {result.env_steps:,} env steps in {result.wall_seconds:.0f} s "
          f"(compile {result.compile_seconds:.0f} s) | held-out success "
          f"{100 * result.eval_success_rate:.1f}% on {result.num_eval_targets} targets | "
          f"joint-limit violations {result.limit_violations} | checkpoint {result.checkpoint}")
    return 0
