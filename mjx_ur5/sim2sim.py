"""``python -m mjx_ur5.sim2sim``: an exported policy in C MuJoCo on the held-out episodes.

    python -m mjx_ur5.sim2sim --policy EXPORT_DIR [--backend numpy|onnx] [--num-targets 1000]
        [--seed 0] [--json PATH] [--obs-noise STD] [--action-delay K]
        [--servo-gain-scale X]

Runs the policy written by ``python -m mjx_ur5.export`` in the Gymnasium env
``mjx_ur5/UR5Reach-v0`` (C MuJoCo, float64) on episode i = ``target_set_keys(seed, n)[i]`` for
i < n, the starts and targets of ``eval.py`` and the OMPL sweep, and reports eval.py's metrics
in eval.py's report format (``kind: "mjx_ur5_eval"``, with ``simulator`` and
``perturbations``), so ``eval.py --extra-eval`` puts it in Table 1 beside the MJX run.

Perturbations a user would try before a real robot, each off by default and each recorded:
``--obs-noise`` adds N(0, STD^2) to every observation value the policy sees (not to the env's
state); ``--action-delay K`` applies each action K control steps after the observation it
answers (the first K steps hold the start pose); ``--servo-gain-scale X`` multiplies every
servo's kp and kv. Bad input exits with status 2 and one line on stderr.
"""

from __future__ import annotations

import collections
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import gymnasium
import jax
import mujoco
import numpy as np

from mjx_ur5.deploy import Policy, PolicyError
from mjx_ur5.env.targets import target_set_keys
from mjx_ur5.evaluation.evaluate import Evaluation
from mjx_ur5.evaluation.metrics import episode_metrics
from mjx_ur5.evaluation.report import (
    ReportError,
    build_report,
    check_writable,
    checked_trials,
    text_summary,
)
from mjx_ur5.evaluation.rollout import Trajectory
from mjx_ur5.gym_env import ENV_ID, register
from mjx_ur5.gym_env.reach import _episode_sampler, as_env_config
from mjx_ur5.jsonutil import dumps_report
from mjx_ur5.messages import OneLineParser

PROG = "python -m mjx_ur5.sim2sim"
SIMULATOR = f"C MuJoCo {mujoco.__version__} (float64), Gymnasium env {ENV_ID}"


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description=(
        "Run an exported policy (python -m mjx_ur5.export) in the C MuJoCo Gymnasium env on "
        "the held-out episodes of eval.py and report eval.py's metrics."))
    p.add_argument("--policy", required=True, type=Path,
                   help="export directory (policy.npz, policy.onnx, policy.json)")
    p.add_argument("--backend", choices=("numpy", "onnx"), default="numpy",
                   help="run policy.npz with numpy or policy.onnx with onnxruntime "
                        "(default %(default)s)")
    p.add_argument("--num-targets", type=int, default=1000,
                   help="episodes of the held-out set (default %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="held-out set seed, as eval.py's (default %(default)s)")
    p.add_argument("--trials", type=int, nargs="+", default=None,
                   help="also report success over the first k targets (default: those of "
                        "10 20 40 the set has)")
    p.add_argument("--json", type=Path, default=None, help="write the report here")
    p.add_argument("--obs-noise", type=float, default=0.0, metavar="STD",
                   help="Gaussian noise std added to each observation value the policy sees "
                        "(rad and m; default 0)")
    p.add_argument("--action-delay", type=int, default=0, metavar="K",
                   help="control steps between an observation and its action (default 0)")
    p.add_argument("--servo-gain-scale", type=float, default=1.0, metavar="X",
                   help="multiply every servo's kp and kv (default 1)")
    p.add_argument("--noise-seed", type=int, default=0,
                   help="seed of the observation noise (default %(default)s)")
    return p


def held_out(cfg, seed: int, num_targets: int) -> tuple[np.ndarray, np.ndarray]:
    """(start angles (n, n_actuated), targets (n, 3)) of ``target_set_keys(seed, n)``: the MJX
    env's ``reset`` draws, computed in one batched call."""
    q, target = jax.jit(jax.vmap(_episode_sampler(cfg)))(target_set_keys(seed, num_targets))
    return np.asarray(q), np.asarray(target)


def hold_action(cfg, joint_target: np.ndarray) -> np.ndarray:
    """The action that keeps the servo targets at ``joint_target``."""
    if cfg.action_mode == "delta":
        return np.zeros_like(joint_target, dtype=np.float32)
    return cfg.absolute_action(np.asarray(joint_target, np.float64)).astype(np.float32)


def run_episodes(env: gymnasium.Env, policy: Callable[[np.ndarray], np.ndarray],
                 starts: np.ndarray, targets: np.ndarray, obs_noise: float = 0.0,
                 action_delay: int = 0, noise_seed: int = 0) -> Trajectory:
    """Each episode (start, target) until it terminates or truncates; a ``Trajectory`` with
    numpy leaves laid out as ``evaluation.rollout``'s (samples past an episode's end repeat
    its last state)."""
    base = env.unwrapped
    cfg = base.cfg
    length, batch, n = cfg.episode_length, len(starts), starts.shape[1]
    q = np.zeros((length + 1, batch, n))
    ee = np.zeros((length + 1, batch, 3))
    dist = np.zeros((length + 1, batch))
    orient = np.zeros((length + 1, batch))
    reward = np.zeros((length, batch))
    alive = np.zeros((length, batch))
    arrived = np.zeros((length, batch), bool)
    posed = np.zeros((length, batch), bool)
    stops = np.zeros(batch)
    for b in range(batch):
        rng = np.random.default_rng([noise_seed, b])
        obs, _ = env.reset(options={"start_q": starts[b], "target": targets[b]})
        q[0, b], ee[0, b] = base.joint_angles(), base.end_effector()
        dist[0, b], orient[0, b] = base.distance(), base.orientation_error()
        queue = collections.deque([hold_action(cfg, base.joint_target)] * action_delay)
        t = 0
        for t in range(length):
            seen = obs if obs_noise <= 0 else \
                (obs + rng.normal(0.0, obs_noise, obs.shape)).astype(np.float32)
            queue.append(policy(seen))
            obs, r, terminated, truncated, info = env.step(queue.popleft())
            q[t + 1, b], ee[t + 1, b] = base.joint_angles(), base.end_effector()
            dist[t + 1, b], orient[t + 1, b] = info["distance"], info["orientation_error"]
            reward[t, b], alive[t, b] = r, 1.0
            arrived[t, b], posed[t, b] = info["arrived"], info["pose_success"]
            stops[b] += info["limit_stops"]
            if terminated or truncated:
                break
        for x in (q, ee, dist, orient):  # frozen after the end, as the batched rollout's
            x[t + 2:, b] = x[t + 1, b]

    def first(flags):
        return np.where(flags.any(0), flags.argmax(0) + 1, length + 1).astype(np.int32)

    return Trajectory(joint_angles=q, end_effector=ee, distance=dist, orientation_error=orient,
                      reward=reward, alive=alive, success=arrived.any(0).astype(np.float32),
                      pose_success=posed.any(0).astype(np.float32),
                      arrival_steps=first(arrived), pose_steps=first(posed),
                      steps=alive.sum(0), limit_stops=stops, target=np.asarray(targets))


def _check_flags(args) -> tuple[int, ...]:
    n = args.num_targets
    trials = checked_trials(n, args.trials)
    if args.obs_noise < 0:
        raise ReportError(f"--obs-noise must be >= 0, got {args.obs_noise}")
    if args.action_delay < 0:
        raise ReportError(f"--action-delay must be >= 0, got {args.action_delay}")
    if not args.servo_gain_scale > 0:
        raise ReportError(f"--servo-gain-scale must be > 0, got {args.servo_gain_scale}")
    if args.json is not None:
        check_writable(args.json)
    return trials


def main(argv: Sequence[str] | None = None, log: Callable[[str], None] = print) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    try:
        trials = _check_flags(args)
        policy = Policy.load(args.policy, args.backend)
        if not policy.meta:
            raise PolicyError(f"{args.policy} has no policy.json: export with "
                              f"python -m mjx_ur5.export")
    except (PolicyError, ReportError) as err:
        parser.exit(2, f"{PROG}: error: {err}\n")
    meta = policy.meta
    cfg = as_env_config(meta["env"])
    register()
    env = gymnasium.make(ENV_ID, cfg=cfg, servo_gain_scale=args.servo_gain_scale,
                         disable_env_checker=True)
    starts, targets = held_out(cfg, args.seed, args.num_targets)
    t1 = time.perf_counter()
    traj = run_episodes(env, policy, starts, targets, args.obs_noise, args.action_delay,
                        args.noise_seed)
    t2 = time.perf_counter()
    env.close()
    evaluation = Evaluation(seed=args.seed, trajectory=traj,
                            per_episode=episode_metrics(traj, cfg), compile_seconds=t1 - t0,
                            rollout_seconds=t2 - t1)
    source = meta.get("source", {})
    perturbations = {"obs_noise_std": args.obs_noise, "action_delay_steps": args.action_delay,
                     "servo_gain_scale": args.servo_gain_scale, "noise_seed": args.noise_seed}
    changed = [f"{k} {v:g}" for k, v in perturbations.items()
               if k != "noise_seed" and v != (1.0 if k == "servo_gain_scale" else 0)]
    report = build_report(
        evaluation, cfg, trials, source.get("algo", "?"),
        source={"checkpoint": source.get("checkpoint"), "run_dir": source.get("run_dir"),
                "step": source.get("step")},
        config=meta.get("run_config"), backend=f"cpu, policy in {policy.backend}")
    label = f"{str(source.get('algo', '?')).upper()} in C MuJoCo (sim2sim" + \
        (", " + ", ".join(changed) if changed else "") + ")"
    steps = int(np.asarray(traj.steps).sum())
    report.update(
        label=label, simulator=SIMULATOR, policy=str(args.policy),
        policy_backend=policy.backend, perturbations=perturbations,
        timing={**report["timing"], "setup_s": t1 - t0, "total_s": time.perf_counter() - t0,
                "export_s": meta.get("export_seconds"), "control_steps": steps,
                "us_per_control_step": 1e6 * (t2 - t1) / max(steps, 1)})
    report = {k: report[k] for k in [*(k for k in report if k != "rows"), "rows"]}
    if args.json is not None:
        args.json.write_text(dumps_report(report))
    log(f"{label}: {args.num_targets} episodes of seed {args.seed} in {t2 - t1:.1f} s "
        f"({steps:,} control steps, {report['timing']['us_per_control_step']:.0f} us each)")
    log("")
    log(text_summary(report))
    if args.json is not None:
        log(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
