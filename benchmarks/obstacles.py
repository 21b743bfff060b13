"""RL and OMPL on the same cluttered scenes: success, collisions and time per query.

    python benchmarks/obstacles.py --json benchmarks/results/obstacles_<date>.json \
        --scene pillar.xml=runs/pillar_cpu --scene clutter.xml=runs/clutter_cpu \
        [--num-targets 1000] [--planners RRTConnect] [--time-limits 1] [--workers 2]

For each ``--scene SCENE[=RUN_DIR]`` (RUN_DIR: a run trained on that scene; without it the
scene gets OMPL rows only) on the held-out set ``valid_target_set_keys(env, --seed,
--num-targets)``, the same episodes for both methods:

- the policy (``eval.py``'s evaluation, at ``EnvConfig``'s collision margin, whatever margin
  its run trained with): success, pose success, the env's collision rate, the
  dense C MuJoCo re-check of every executed path, and time per query = the jit'd batch-1
  latency of one action times the episode's mean steps (a policy answers a query one
  action at a time); the episodes that ran out of time, and of those the ones that ended
  at rest (stalled: a shield that keeps holding a policy's steps stalls it); and pose
  success apart on the episodes where the via-pose planner detours and where it moves
  directly (which episodes need a detour at all);
- the direct move (``baselines.direct``: the tool-down IK pose commanded at once, no
  planning), judged as the policy is: how many episodes need planning at all;
- the via-pose planner (``baselines.via``: the direct move or a detour through one via pose,
  checked with the env's capsule distances at the episode's start, keeping ``--via-margin``
  m clear), unless ``--no-via-planner``; time per query = its batch-1 plan + its commands;
- with ``--shield MARGIN ...`` (m; 0 is no shield, the default), the policy and the direct
  move behind the safety shield (``env.shield``) of each margin, its batch-1 latency per step
  added to the action's;
- the OMPL sweep for each planner and time limit: its executed paths re-checked per physics
  substep in C MuJoCo, and time per query = IK + planning + simplification;
- env steps/s of the scene against the free-space task, timed in turn in this process
  (``--sps-envs`` envs, random actions, compile apart, ``--sps-physics``), with training's batch
  (``default_reset_slots``) and, for the record, one that resets every env on every step.

Output: {"benchmark": "obstacles", "device", "date", "versions", "seed", "scenes":
[{"scene", "num_targets", "env_steps_per_s", "free_space_env_steps_per_s", "sps_ratio",
"env_steps_per_s_reset_all", "sps_envs", "sps_physics",
"rows": [{"method", "success_rate", "pose_success_rate", "collision_rate",
"recheck_contact_rate", "seconds_per_query", "train_seconds", "timeout_rate",
"stalled_rate", "pose_success_rate_detoured", "pose_success_rate_direct", ...}]}]}.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path
from typing import Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import mjx_ur5  # noqa: E402,F401  (sets the XLA flags before JAX starts)
from benchmarks.env_sps import make_env_rollout  # noqa: E402
from benchmarks.provenance import TRAINING_PACKAGES, device_info, versions  # noqa: E402
from mjx_ur5.baselines.direct import NAME as DIRECT  # noqa: E402
from mjx_ur5.baselines.direct import direct_actor  # noqa: E402
from mjx_ur5.baselines.via import MARGIN as VIA_MARGIN  # noqa: E402
from mjx_ur5.baselines.via import NAME as VIA  # noqa: E402
from mjx_ur5.baselines.via import ViaPlanner, via_actor  # noqa: E402
from mjx_ur5.env import AutoResetVmap, default_reset_slots, make_env  # noqa: E402
from mjx_ur5.env.config import PHYSICS, EnvConfig  # noqa: E402
from mjx_ur5.env.shield import Shield  # noqa: E402
from mjx_ur5.env.targets import valid_target_set_keys  # noqa: E402
from mjx_ur5.evaluation.evaluate import checkpoint_actor, evaluate  # noqa: E402
from mjx_ur5.evaluation.policy import load_policy  # noqa: E402


def env_rates(scenes: list[str], num_envs: int, chunk: int = 20, repeats: int = 5,
              physics: str = "mjx") -> dict[str, dict[str, float]]:
    """Env steps/s of each scene under random actions (``env_sps``'s rollout), compilation
    excluded: ``{scene: {"default": ..., "reset_all": ...}}``, the batch as training builds it
    (``default_reset_slots``) and one that resets every env on every step. All rollouts are
    compiled first and then timed in turn, ``repeats`` rounds, best round kept, so that every
    rate sees the same machine load. ``physics`` is every env's ``EnvConfig.physics``."""
    rollouts = {}
    for scene in scenes:
        env = make_env(scene=scene, physics=physics)
        default = default_reset_slots(env, num_envs)
        # Free space's default batch is the one that resets every env: timed once.
        modes = {"default": default} if default is None else {"default": default,
                                                              "reset_all": None}
        for mode, slots in modes.items():
            batch = AutoResetVmap(env, num_envs, reset_slots=slots)
            carry = (jax.jit(batch.reset)(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
            t0 = time.perf_counter()
            step = jax.jit(make_env_rollout(batch, chunk)).lower(carry).compile()
            rollouts[scene, mode] = [step, jax.block_until_ready(step(carry)), float("inf")]
            # One line per compiled rollout: a run cut short still shows how far it got.
            print(f"[obstacles] env rate: {scene} ({mode} resets) compiled in "
                  f"{time.perf_counter() - t0:.1f} s", flush=True)
    for _ in range(repeats):
        for entry in rollouts.values():
            t0 = time.perf_counter()
            entry[1] = jax.block_until_ready(entry[0](entry[1]))
            entry[2] = min(entry[2], time.perf_counter() - t0)
    rates: dict[str, dict[str, float]] = {}
    for (scene, mode), entry in rollouts.items():
        rates.setdefault(scene, {})[mode] = num_envs * chunk / entry[2]
    for scene_rates in rates.values():
        scene_rates.setdefault("reset_all", scene_rates["default"])
    return rates


def _seconds_per_call(fn, *args, calls: int = 200) -> float:
    """Seconds per call of ``jax.jit(fn)(*args)``, after a warm-up call that compiles it."""
    fn = jax.jit(fn)
    jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(calls):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / calls


def action_latency(act, params, obs_size: int, calls: int = 200) -> float:
    """Seconds per action of ``act`` on one observation (jit'd, after a warm-up call)."""
    return _seconds_per_call(act, params, jnp.zeros((1, obs_size), jnp.float32), calls=calls)


def shield_latency(shield: Shield, calls: int = 200) -> float:
    """Seconds per step of ``shield``'s choice of targets on one episode's state (jit'd,
    warmed up)."""
    return _seconds_per_call(shield.target, shield.reset(jax.random.PRNGKey(0)),
                             jnp.zeros(shield.action_size, jnp.float32), calls=calls)


def planner_detours(scene: str, seed: int, num_targets: int) -> np.ndarray:
    """(num_targets,) whether the via-pose planner, with its defaults, plans a detour (not
    the direct move) for each episode of the scene's held-out set, as the scene's default env
    draws it (a run's set too, unless its env draws targets or boxes otherwise)."""
    env = make_env(scene=scene)
    planner = ViaPlanner(env)
    keys = valid_target_set_keys(env, seed, num_targets)
    index = jax.jit(jax.vmap(lambda k: planner.reset(k).info["via_index"]))(keys)
    return np.asarray(index) > 0


def actor_row(env, act, params, seed: int, num_targets: int,
              detoured: np.ndarray | None = None) -> dict[str, Any]:
    """The measures of deterministic actor ``act`` on the held-out set (``evaluate``, the
    dense C MuJoCo re-check included) in ``env``, which may be a ``Shield``; time per query =
    batch-1 latency (the shield's included) x mean steps. With ``detoured``
    (``planner_detours`` of the same set), pose success apart on the episodes where the
    planner detours and where it moves directly."""
    shield = env if isinstance(env, Shield) else None
    start = time.perf_counter()
    result = evaluate(env, act, params, seed, num_targets)
    evaluate_seconds = time.perf_counter() - start
    m = result.per_episode
    touched = (m["recheck_obstacle_contacts"] > 0) | (m["recheck_self_contacts"] > 0)
    per_action = action_latency(act, params, env.observation_size)
    if shield is not None:
        per_action += shield_latency(shield)
    return {
        "shield_margin": shield.margin if shield is not None else None,
        "shield_slide": shield.slide if shield is not None else None,
        "success_rate": float(m["success"].mean()),
        "pose_success_rate": float(m["pose_success"].mean()),
        "collision_rate": float(m["collision"].mean()),
        "recheck_contact_rate": float(touched.mean()),
        "recheck_obstacle_contact_episodes": int((m["recheck_obstacle_contacts"] > 0).sum()),
        "recheck_self_contact_episodes": int((m["recheck_self_contacts"] > 0).sum()),
        "min_clearance_median": float(np.median(m["min_clearance"])),
        "seconds_per_action": per_action,
        "seconds_per_query": per_action * float(m["steps"].mean()),
        "ee_path_length_median": float(np.median(m["ee_path_length"])),
        "jerk_rms_median": float(np.nanmedian(m["jerk_rms"])),
        # Where a row's time goes: the whole evaluation (the held-out set's draw, tracing,
        # compiling, the rollout and the dense re-check) and three of its parts.
        "eval_seconds": evaluate_seconds,
        "eval_compile_seconds": result.compile_seconds,
        "eval_rollout_seconds": result.rollout_seconds,
        "eval_recheck_seconds": result.recheck_seconds,
        "steps_mean": float(m["steps"].mean()),
        "timeout_rate": float(m["timed_out"].mean()),
        "stalled_rate": float(m["stalled"].mean()),
        **({} if detoured is None else {
            "detoured_episodes": int(detoured.sum()),
            "pose_success_rate_detoured":
                float(m["pose_success"][detoured].mean()) if detoured.any() else None,
            "pose_success_rate_direct":
                float(m["pose_success"][~detoured].mean()) if not detoured.all() else None}),
    }


def shield_margins(parser: argparse.ArgumentParser, margins: list[float]) -> list[float]:
    """``--shield``'s margins, each once, in the order given; a negative one is ``parser``'s
    one-line error (exit 2)."""
    if any(m < 0 for m in margins):
        parser.error(f"--shield margins must be >= 0 (a clearance in m), got {margins}")
    return list(dict.fromkeys(margins))


def policy_row(run_dir: Path, scene: str, seed: int, num_targets: int,
               shield_margin: float = 0.0, detoured: np.ndarray | None = None,
               slide: bool | None = None) -> dict[str, Any]:
    """The run's policy on the held-out set, behind the shield of ``shield_margin`` (0: its
    own env's setting), sliding with ``slide`` (None: as its env config says); ``detoured``
    as for ``actor_row``."""
    policy = load_policy(run_dir)
    if Path(policy.config.env.scene).name != Path(scene).name:
        raise SystemExit(f"error: {run_dir} was trained on {policy.config.env.scene!r}, "
                         f"not {scene!r}")
    cfg = policy.config.env
    # A run trained behind the shield is judged behind its own margin. Every row is judged
    # at the standard collision margin (EnvConfig's, as the direct move and OMPL are),
    # whatever margin the run trained with, so that all rows face the same check.
    env = make_env(cfg.replace(shield_margin=shield_margin or cfg.shield_margin,
                               shield_slide=cfg.shield_slide if slide is None else slide,
                               collision_margin=EnvConfig.collision_margin))
    act, params = checkpoint_actor(policy)
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    learned = f"imitation of the {policy.config.train.teacher} planner" \
        if policy.config.train.teacher else policy.algo
    method = learned + shield_label(env)
    row = {"method": method, "checkpoint": str(policy.path), "env_steps": policy.step,
           "train_collision_margin": cfg.collision_margin,
           **actor_row(env, act, params, seed, num_targets, detoured),
           "train_seconds": summary.get("wall_seconds")}
    return row


def _trained_shield(run_dir: Path) -> float:
    """The shield margin a run trained behind (its saved env config), 0 if none."""
    path = run_dir / "config.json"
    if not path.is_file():
        return 0.0   # load_policy says what is missing
    return float(json.loads(path.read_text())["env"].get("shield_margin", 0.0))


def shield_label(env) -> str:
    """What a row's method name says of its shield: nothing without one."""
    if not isinstance(env, Shield):
        return ""
    return " + sliding shield" if env.slide else " + shield"


def direct_row(scene: str, seed: int, num_targets: int,
               shield_margin: float = 0.0, detoured: np.ndarray | None = None,
               slide: bool | None = None) -> dict[str, Any]:
    """The no-planning baseline (``baselines.direct``) on the scene's default env, its
    shield sliding as ``slide`` says (None: the default)."""
    env = make_env(scene=scene, shield_margin=shield_margin,
                   **({} if slide is None else {"shield_slide": slide}))
    act, params = direct_actor(env)
    method = DIRECT + shield_label(env)
    return {"method": method, **actor_row(env, act, params, seed, num_targets, detoured),
            "train_seconds": None}


def via_row(scene: str, seed: int, num_targets: int, margin: float = VIA_MARGIN,
            clearance_weight: float = 0.0) -> dict[str, Any]:
    """The via-pose planner (``baselines.via``, keeping ``margin`` m clear and trading
    ``clearance_weight`` rad of time per m of clearance) driving the scene's default env;
    time per query = its plan at batch 1 (made once, at the episode's start) + each step's
    command and check of the way on."""
    planner = ViaPlanner(make_env(scene=scene), margin=margin, drive=True,
                         clearance_weight=clearance_weight)
    act, params = via_actor(planner)
    row = {"method": VIA, **actor_row(planner, act, params, seed, num_targets),
           "train_seconds": None, "via_margin": margin,
           "via_clearance_weight": clearance_weight}
    state = planner.reset(jax.random.PRNGKey(0))
    plan_seconds = _seconds_per_call(planner.plan, state, calls=20)
    per_command = _seconds_per_call(lambda s: (planner.command(s), planner.passes(s)), state)
    row.update(seconds_per_plan=plan_seconds, seconds_per_action=per_command,
               seconds_per_query=plan_seconds + per_command * row["steps_mean"])
    return row


def ompl_rows(scene: str, seed: int, num_targets: int, planners: list[str],
              limits: list[float], workers: int) -> list[dict[str, Any]]:
    from mjx_ur5.baselines.ompl_sweep import SweepConfig, run_sweep
    from mjx_ur5.baselines.pipeline import BaselineConfig

    env_cfg = make_env(scene=scene).cfg
    cfg = SweepConfig(num_targets=num_targets, seed=seed, planners=tuple(planners),
                      time_limits=tuple(limits), workers=workers,
                      baseline=BaselineConfig(env=env_cfg))
    report = run_sweep(cfg, progress=False)
    rows = []
    for run in report["runs"]:
        rows.append({
            "method": f"OMPL {run['planner']} {run['time_limit']:g} s",
            "success_rate": run["success_rate"], "pose_success_rate": run["pose_success_rate"],
            "collision_rate": run["collision_rate"],
            "recheck_contact_rate": run["collision_rate"],
            "seconds_per_query": run["seconds_per_query"],
            "failures": run.get("failures"), "train_seconds": None,
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path, required=True, help="where to write the report")
    p.add_argument("--scene", action="append", required=True, metavar="SCENE[=RUN_DIR]",
                   help="an obstacle scene and, optionally, a run trained on it (repeat)")
    p.add_argument("--seed", type=int, default=0, help="held-out set seed")
    p.add_argument("--num-targets", type=int, default=1000)
    p.add_argument("--planners", nargs="*", default=["RRTConnect"],
                   help="OMPL planners (none named: no OMPL rows)")
    p.add_argument("--time-limits", type=float, nargs="+", default=[1.0])
    p.add_argument("--workers", type=int, default=0, help="OMPL processes (0: one per core)")
    p.add_argument("--sps-envs", type=int, default=256,
                   help="envs of the env steps/s comparison (0 skips it)")
    p.add_argument("--sps-physics", choices=PHYSICS, default="mjx",
                   help="the physics code (EnvConfig.physics) of the env-rate comparison")
    p.add_argument("--rates-only", action="store_true",
                   help="measure only the env steps/s comparison (--sps-envs), no rows")
    p.add_argument("--via-planner", action=argparse.BooleanOptionalAction, default=True,
                   help="add a row for the via-pose planner (mjx_ur5/baselines/via.py)")
    p.add_argument("--via-margin", type=float, default=VIA_MARGIN, metavar="M",
                   help="clearance, m, that the via-pose planner's paths keep")
    p.add_argument("--via-clearance-weight", type=float, default=0.0, metavar="W",
                   help="rad of path time the via-pose planner trades for each m of "
                        "clearance (ViaPlanner's clearance_weight; 0: the quickest clear "
                        "path)")
    p.add_argument("--shield", type=float, nargs="+", default=[0.0], metavar="MARGIN",
                   help="judge the policy and the direct move behind the safety shield "
                        "keeping each MARGIN m of clearance (0: without the shield)")
    p.add_argument("--shield-slide", action=argparse.BooleanOptionalAction, default=None,
                   help="whether the shield also offers a blocked step's slide along the "
                        "obstacle (EnvConfig.shield_slide; default: the run's env config, "
                        "and for the direct move EnvConfig's default)")
    args = p.parse_args(argv)
    margins = shield_margins(p, args.shield)
    if args.rates_only and not args.sps_envs:
        p.error("--rates-only measures env steps/s: give --sps-envs a number of envs")
    if not args.via_margin > 0:
        p.error(f"--via-margin must be > 0 (a clearance in m), got {args.via_margin}")
    if not args.via_clearance_weight >= 0:
        p.error(f"--via-clearance-weight must be >= 0, got {args.via_clearance_weight}")
    pairs = []
    for item in args.scene:
        scene, _, run_dir = item.partition("=")
        if run_dir and not Path(run_dir).is_dir():
            p.error(f"--scene {item}: run directory {run_dir} not found")
        if not make_env(scene=scene).has_obstacles:
            p.error(f"--scene {item}: {scene} has no obstacles (geoms named obstacle*)")
        pairs.append((scene, Path(run_dir) if run_dir else None))
    if args.shield_slide and not any(m > 0 for m in margins) and not any(
            run_dir is not None and _trained_shield(run_dir) for _, run_dir in pairs):
        p.error("--shield-slide changes how the safety shield steps, and no row has one: "
                "add --shield MARGIN (m of clearance, > 0)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    rates = env_rates(["reach.xml"] + [scene for scene, _ in pairs],
                      args.sps_envs, physics=args.sps_physics) if args.sps_envs else {}
    free = rates.get("reach.xml", {}).get("default")
    print(f"[obstacles] env steps/s at {args.sps_envs} envs: {rates}", flush=True)
    document = {"benchmark": "obstacles", "device": device_info(),
                "date": datetime.date.today().isoformat(),
                "versions": versions(TRAINING_PACKAGES), "seed": args.seed, "scenes": []}
    direct_rows: dict[str, list[dict[str, Any]]] = {}  # one set per scene, however many runs
    via_rows: dict[str, dict[str, Any]] = {}
    detours: dict[str, np.ndarray] = {}

    def scene_rows(scene: str, run_dir: Path | None) -> list[dict[str, Any]]:
        """The scene's rows: the run's policy, the direct move, the via planner, OMPL."""
        rows = []
        if scene not in detours:
            detours[scene] = planner_detours(scene, args.seed, args.num_targets)
        detoured = detours[scene]
        # A run trained behind the shield keeps it in its env config: judged once, so.
        run_margins = [0.0] if run_dir is not None and _trained_shield(run_dir) else margins
        for margin in run_margins if run_dir is not None else []:
            rows.append(policy_row(run_dir, scene, args.seed, args.num_targets, margin,
                                   detoured, args.shield_slide))
        if scene not in direct_rows:
            direct_rows[scene] = [direct_row(scene, args.seed, args.num_targets, margin,
                                             detoured, args.shield_slide)
                                  for margin in margins]
        rows += direct_rows[scene]
        if args.via_planner:
            if scene not in via_rows:
                via_rows[scene] = via_row(scene, args.seed, args.num_targets,
                                          args.via_margin, args.via_clearance_weight)
            rows.append(via_rows[scene])
        if args.planners:
            rows += ompl_rows(scene, args.seed, args.num_targets, args.planners,
                              args.time_limits, args.workers)
        return rows

    for scene, run_dir in pairs:
        sps = rates.get(scene, {}).get("default")
        rows = [] if args.rates_only else scene_rows(scene, run_dir)
        document["scenes"].append({
            "scene": scene, "num_targets": args.num_targets, "env_steps_per_s": sps,
            "free_space_env_steps_per_s": free,
            "env_steps_per_s_reset_all": rates.get(scene, {}).get("reset_all"),
            "sps_envs": args.sps_envs, "sps_physics": args.sps_physics,
            "sps_ratio": sps / free if sps and free else None, "rows": rows})
        args.json.write_text(json.dumps(document, indent=1))   # after each scene
        for row in rows:
            print(f"[obstacles] {scene:12} {row['method']:35} success "
                  f"{100 * row['success_rate']:5.1f}% pose {100 * row['pose_success_rate']:5.1f}%"
                  f" collisions {100 * row['collision_rate']:4.1f}% | "
                  f"{1e3 * row['seconds_per_query']:.2f} ms/query", flush=True)
    print(f"[obstacles] wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
