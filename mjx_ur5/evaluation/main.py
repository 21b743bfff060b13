"""Entry point of ``eval.py``: checkpoint -> one batched rollout -> report, tables, pictures.

    python eval.py --checkpoint RUN_DIR_OR_STEP_DIR [--num-targets 1000] [--seed 0]
        [--trials 10 20 40] [--json PATH] [--render DIR] [--compare OMPL_JSON ...]
        [--extra-eval OTHER_EVAL_JSON ...] [--shield MARGIN] [--physics mjx|chain]

The environment is the one the checkpoint was trained in, rebuilt from its saved
configuration; no flag changes the task (``--shield`` puts a safety layer between the policy
and the servos, ``env.shield``, and leaves the env itself as it was; ``--physics`` swaps only
the code that steps the same MuJoCo model, ``EnvConfig.physics``, so that a policy trained
on one can be judged on the other). Bad input exits with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import jax

from mjx_ur5._xla import (
    add_compile_cache_flag,
    add_verbose_flag,
    apply_compile_cache,
    quiet_library_logs,
)
from mjx_ur5.checkpoints import CheckpointError
from mjx_ur5.env.config import PHYSICS
from mjx_ur5.env.reach import make_env, scene_has_obstacles
from mjx_ur5.evaluation import render as rendering
from mjx_ur5.evaluation.evaluate import checkpoint_actor, evaluate
from mjx_ur5.evaluation.policy import load_policy
from mjx_ur5.evaluation.report import (
    KIND,
    OMPL_KIND,
    ReportError,
    build_report,
    check_comparable,
    check_targets,
    check_writable,
    checked_trials,
    markdown_comparison,
    read_json,
    text_summary,
)
from mjx_ur5.jsonutil import dumps_report
from mjx_ur5.messages import OneLineParser

PROG = "eval.py"
RENDER_EPISODES = 4  # filmstrips: two episodes in each half plane


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog=PROG, description=(
        "Evaluate a DDPG/TD3 checkpoint on a held-out target set: success (Wilson 95% "
        "intervals), time to arrival, final position and orientation error, joint jerk, "
        "end-effector path and joint-limit compliance, in one batched deterministic rollout."))
    p.add_argument("--checkpoint", required=True, type=Path,
                   help="run directory (its latest checkpoint), its checkpoints/ folder, or "
                        "one checkpoint step directory")
    p.add_argument("--num-targets", type=int, default=1000,
                   help="episodes of the held-out set (default %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="held-out set seed, as the OMPL sweep's (default %(default)s)")
    p.add_argument("--trials", type=int, nargs="+", default=None,
                   help="also report success over the first k targets for each k "
                        "(default: those of 10 20 40 the set has, the paper's Table 1)")
    p.add_argument("--json", type=Path, default=None, help="write the report here")
    p.add_argument("--render", type=Path, default=None, metavar="DIR",
                   help="write PNG filmstrips and a GIF of episodes from both half planes")
    p.add_argument("--compare", type=Path, action="append", default=[], metavar="OMPL_JSON",
                   help="an OMPL sweep report on the same held-out set: print Table 1 with "
                        "it (repeatable)")
    p.add_argument("--extra-eval", type=Path, action="append", default=[],
                   metavar="EVAL_JSON",
                   help="another eval.py --json report on the same set, e.g. DDPG beside "
                        "TD3, added to the comparison (repeatable)")
    p.add_argument("--shield", type=float, default=None, metavar="MARGIN",
                   help="obstacle scenes: run the policy behind the safety shield, which "
                        "lets a servo step through only if its motion keeps MARGIN m of "
                        "clearance (env/shield.py); it replaces the margin of a policy trained "
                        "behind the shield, and 0 runs without one")
    p.add_argument("--shield-slide", action=argparse.BooleanOptionalAction, default=None,
                   help="with the shield: offer a blocked step's slide along the obstacle "
                        "besides its steps on fewer joints (EnvConfig.shield_slide; default: "
                        "the checkpoint's own setting)")
    p.add_argument("--collision-margin", type=float, default=None, metavar="M",
                   help="obstacle scenes: end an episode as a collision when an arm capsule "
                        "comes closer than M m to an obstacle or the table (EnvConfig."
                        "collision_margin; default: the checkpoint's own), e.g. to judge a "
                        "policy trained with a wider margin at the standard one")
    p.add_argument("--physics", choices=PHYSICS, default=None,
                   help="step the checkpoint's env with this physics code instead of its own "
                        "(EnvConfig.physics: the same model through mjx.step or the "
                        "serial-chain step)")
    add_compile_cache_flag(p)
    add_verbose_flag(p)
    return p


def main(argv: Sequence[str] | None = None, log: Callable[[str], None] = print) -> int:
    """Run ``eval.py`` with ``argv``; returns the exit status (errors exit via SystemExit 2)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    apply_compile_cache(parser, args)
    quiet_library_logs(args.verbose)
    try:
        return _run(args, log)
    except (CheckpointError, ReportError, rendering.RenderError) as err:
        parser.exit(2, f"{PROG}: error: {_one_line(err)}\n")


def _one_line(err: Exception, limit: int = 400) -> str:
    """``err``'s message on one line, cut at ``limit`` characters (Orbax's run to pages)."""
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_flags(args: argparse.Namespace) -> tuple[int, ...]:
    """The trial counts to report; ReportError for flag values that cannot work."""
    trials = checked_trials(args.num_targets, args.trials)
    if args.json is not None:
        check_writable(args.json)
    if args.render is not None:
        check_writable(args.render / "filmstrips.png", "--render")
    return trials


def _run(args: argparse.Namespace, log: Callable[[str], None]) -> int:
    trials = _check_flags(args)
    policy = load_policy(args.checkpoint, log)
    env_cfg = policy.config.env
    if args.physics is not None and args.physics != env_cfg.physics:
        log(f"stepping the {env_cfg.physics} physics' checkpoint on the {args.physics} physics")
        env_cfg = env_cfg.replace(physics=args.physics)
    if args.collision_margin is not None:   # the value first, then the scene, then the log
        try:
            judged = env_cfg.replace(collision_margin=args.collision_margin)
        except ValueError as err:
            raise ReportError(f"--collision-margin {args.collision_margin:g}: {err}") from None
        if not scene_has_obstacles(env_cfg):
            raise ReportError(f"--collision-margin judges collisions with obstacles, and "
                              f"{env_cfg.scene} has none: leave it out")
        if judged.collision_margin != env_cfg.collision_margin:
            log(f"judging collisions at {args.collision_margin:g} m of clearance "
                f"(trained at {env_cfg.collision_margin:g} m)")
        env_cfg = judged
    log(f"restored the {policy.algo.upper()} policy of {policy.path}")
    others = []
    for kind, flag, paths in ((OMPL_KIND, "--compare", args.compare),
                              (KIND, "--extra-eval", args.extra_eval)):
        for path in paths:
            blob = check_comparable(read_json(path, flag), path, kind, args.seed,
                                    args.num_targets, env_cfg)
            others.append((kind, flag, path, blob))
    if args.render is not None:
        rendering.check_gl()  # fail before the rollout, not after it

    if args.shield_slide and not (env_cfg.shield_margin if args.shield is None
                                  else args.shield) > 0:
        raise ReportError("--shield-slide changes how the safety shield steps, and this run has "
                          "none: add --shield MARGIN (m of clearance, > 0)")
    if args.shield_slide is not None:
        env_cfg = env_cfg.replace(shield_slide=args.shield_slide)
    if args.shield is not None:
        # Replaces the margin of a policy trained behind the shield rather than wrapping it
        # twice; 0 runs such a policy without its shield.
        try:
            env_cfg = env_cfg.replace(shield_margin=args.shield)
            env = make_env(env_cfg)
        except ValueError as err:
            raise ReportError(f"--shield {args.shield:g}: {err}") from None
    else:
        env = make_env(env_cfg)
    margin = env_cfg.shield_margin
    if margin > 0:
        log(f"behind the safety shield, keeping {margin:g} m of clearance"
            + (", sliding" if env_cfg.shield_slide else ""))
    act, params = checkpoint_actor(policy)
    evaluation = evaluate(env, act, params, args.seed, args.num_targets, log=log)
    report = build_report(
        evaluation, env_cfg, trials, policy.algo,
        source={"checkpoint": str(policy.path), "run_dir": str(policy.run_dir),
                "step": policy.step},
        config=policy.config.to_json(), backend=jax.default_backend())
    report["shield_margin"] = margin or None
    report["shield_slide"] = bool(margin and env_cfg.shield_slide)
    report["physics"] = env_cfg.physics
    report["collision_margin"] = env_cfg.collision_margin if env.has_obstacles else None
    if args.json is not None:
        args.json.write_text(dumps_report(report))
    log("")
    log(text_summary(report))
    if args.json is not None:
        log(f"\nwrote {args.json}")

    if others:
        for _, flag, path, blob in others:
            check_targets(blob, path, evaluation.trajectory.target, flag)
        log("")
        log(markdown_comparison(report, [b for k, _, _, b in others if k == OMPL_KIND],
                                [b for k, _, _, b in others if k == KIND]))
    if args.render is not None:
        m = evaluation.per_episode
        clips = rendering.make_clips(env_cfg, evaluation.trajectory, m["success"],
                                     m["final_distance"], RENDER_EPISODES)
        written = rendering.render(env_cfg, clips, args.render)
        log(f"\nrendered episodes {', '.join(str(c.index) for c in clips)} "
            f"({', '.join(c.half_plane for c in clips)} half planes): "
            + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
