"""The race: seconds from a cold process start to 90 / 95 / 99% held-out success, per trainer.

    python benchmarks/race.py --out DIR [--trainers ddpg td3 ppo sac] [--seeds 0 1] \
        [--budget 120] [--variant NAME -- train.py flags ...]
    python benchmarks/race.py --replot DIR/race_....json     # its plot again, from the JSON
    python benchmarks/race.py --merge OUT.json RACE.json ...  # one race of several calls

Every trainer runs in a fresh Python process of its own (``--worker``), with JAX's persistent
compilation cache off, and is timed from just before that process is started (imports,
set-up, compilation and every evaluation included) to the first held-out evaluation at or
above each threshold. All trainers face the same env (that of ``train.py``'s preset on the
backend: its physics code and observation, ``--brax-physics`` and ``--brax-observe-servo``
to change Brax's), the same held-out episodes (``target_set_keys(eval_seed,
eval_targets)``) and the same evaluation rule (our ``rollout`` with the deterministic
policy), judged by ``--criterion``: ``pose`` (arrival with the tool down, the success rule
the default env trains for) or ``arrival``.

- ``ddpg``, ``td3``: ``train.py``'s preset of the backend (``--algo``), evaluating every
  ``--eval-every`` env steps; ``--variant NAME -- flags`` adds ours with extra flags.
- ``ppo``, ``sac``: Brax's trainers on our env through ``benchmarks/peers.py``'s adapter, with
  ``--brax-evals`` evaluations spread over ``--brax-steps`` env steps (their own schedule).

A trainer stops at the first evaluation at or above the highest threshold, or once
``--budget`` seconds have passed since its process started; the parent kills a worker that
outlives the budget by ``--grace`` seconds (one of ours then keeps the evaluations its run's
metrics.csv holds, with null start-up and compile times). Trainers run seed by seed, in the
order given.

Output: ``DIR/race_<device>_<date>.json`` and ``DIR/race_<device>_<date>.png``:
{"benchmark": "race", "device", "date", "eval_targets", "eval_seed", "criterion",
"budget_s", "versions", "trainers": [{"name", "kind": "ours" | "brax", "seed", "flags" |
"settings", "seconds_to": {"0.9": s | null, ...}, "env_steps_to": {...}, "compile_s" (ours:
the training programs; Brax: null, not separable), "startup_s" (process start to the first
training step: imports, set-up, compilation), "env_steps_per_s" (between the first and last
evaluation, evaluations included), "final_success_rate", "final_arrival_rate", "stopped",
"curve": [[s, env_steps, rate, arrival_rate], ...]}], "summary": [...]}; ``rate`` follows
the criterion. ``summary`` has one row per trainer name over its seeds (``race_summary``):
{"name", "kind", "seeds", "reached": {"0.9": n, ...}, "median_s": {"0.9": s | null, ...}},
and for ours "vs_best_brax": {"0.9": ratio | null, ...}, the best Brax trainer's median over
ours (above 1: ours sooner). A trainer that did not reach a threshold counts as slower than
every one that did, so a median is null once half the seeds or more missed it.

``--merge`` joins race files of one card, day and protocol (calls split by seed, say) into
one, with the summary over all their trainers; it refuses files that differ in any of them.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

if __package__ in (None, ""):   # run as a script (and as its workers): the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.argsplit import split_dashdash, split_groups  # noqa: E402

THRESHOLDS = (0.9, 0.95, 0.99)
OURS = ("ddpg", "td3")
BRAX = ("ppo", "sac")
RATE_KEYS = {"pose": "pose_success_rate", "arrival": "success_rate"}
T0_ENV = "MJX_UR5_RACE_T0"  # time.time() just before the worker process was started


def cold_cache_env() -> dict[str, str]:
    """This process's environment with JAX's persistent compilation cache off, train.py's
    default one included: for a child process whose compile is timed."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("JAX_COMPILATION_CACHE_DIR", "MJX_UR5_COMPILE_CACHE")}
    env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
    return env


# --- the summary over seeds -------------------------------------------------------------------
def _median_or_none(values: list[float | None]) -> float | None:
    """The median of ``values`` with None (not reached) above every number; None when the
    median falls on a miss."""
    ranked = sorted(values, key=lambda v: (v is None, v if v is not None else 0.0))
    n = len(ranked)
    if n == 0:
        return None
    middle = ranked[(n - 1) // 2: n // 2 + 1]
    if any(v is None for v in middle):
        return None
    return sum(middle) / len(middle)


def race_summary(trainers: list[dict]) -> list[dict]:
    """One row per trainer name, in order of first appearance: its seeds, how many reached
    each threshold and the median seconds; ours also against the best Brax median."""
    names = list(dict.fromkeys(r["name"] for r in trainers))
    keys = [str(t) for t in THRESHOLDS]
    rows = []
    for name in names:
        runs = [r for r in trainers if r["name"] == name]
        times = {k: [(r.get("seconds_to") or {}).get(k) for r in runs] for k in keys}
        rows.append({"name": name, "kind": runs[0]["kind"], "seeds": [r["seed"] for r in runs],
                     "reached": {k: sum(v is not None for v in times[k]) for k in keys},
                     "median_s": {k: _median_or_none(times[k]) for k in keys}})
    for row in rows:
        if row["kind"] != "ours":
            continue
        row["vs_best_brax"] = {}
        for k in keys:
            brax = [b["median_s"][k] for b in rows
                    if b["kind"] == "brax" and b["median_s"][k] is not None]
            ours = row["median_s"][k]
            row["vs_best_brax"][k] = min(brax) / ours if brax and ours else None
    return rows


PROTOCOL = ("benchmark", "device", "date", "eval_targets", "eval_seed", "criterion",
            "budget_s")


def merge(paths: list[Path]) -> dict:
    """One race document of the trainers of ``paths`` (the same card, day and protocol), with
    its summary; ValueError naming the first field in which two files differ."""
    documents = [json.loads(p.read_text()) for p in paths]
    first = documents[0]
    for path, doc in zip(paths[1:], documents[1:]):
        for key in PROTOCOL:
            if doc.get(key) != first.get(key):
                raise ValueError(f"{path} has {key} {doc.get(key)!r}, {paths[0]} "
                                 f"{first.get(key)!r}: merge races of one protocol only")
    merged = {key: first.get(key) for key in PROTOCOL}
    merged["versions"] = first.get("versions")
    merged["merged_from"] = [p.name for p in paths]
    merged["trainers"] = [r for doc in documents for r in doc["trainers"]]
    merged["summary"] = race_summary(merged["trainers"])
    return merged


def merge_main(argv: list[str]) -> int:
    """``--merge OUT.json RACE.json ...``: write the merged race and its plot."""
    if len(argv) < 3:
        print("race.py --merge OUT.json RACE.json [RACE.json ...]: name the output and at "
              "least two race files", file=sys.stderr)
        return 2
    out, paths = Path(argv[0]), [Path(a) for a in argv[1:]]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        print(f"race.py --merge: no such file: {', '.join(missing)}", file=sys.stderr)
        return 2
    try:
        document = merge(paths)
    except (ValueError, KeyError, json.JSONDecodeError) as err:
        print(f"race.py --merge: {err}", file=sys.stderr)
        return 2
    out.write_text(json.dumps(document, indent=1))
    try:
        plot(document, out.with_suffix(".png"))
    except ImportError as err:
        print(f"[race] no plot ({err})")
    print(f"[race] wrote {out}")
    return 0


# --- the parent: one fresh process per trainer ------------------------------------------------
def plan(trainers: list[str], variants: list[tuple[str, list[str]]],
         seeds: list[int]) -> list[dict[str, Any]]:
    """The race's entries in running order: every trainer and variant for each seed."""
    entries = []
    for seed in seeds:
        for name in trainers:
            kind = "ours" if name in OURS else "brax"
            flags = ["--algo", name] if kind == "ours" else []
            entries.append({"name": name, "kind": kind, "seed": seed, "flags": flags})
        for name, flags in variants:
            entries.append({"name": name, "kind": "ours", "seed": seed, "flags": list(flags)})
    return entries


def run_worker(entry: dict, args: argparse.Namespace, out: Path) -> dict:
    """Start one worker process for ``entry``; its result (or why it has none)."""
    result_path = out / f".race_{entry['name']}_{entry['seed']}.json"
    result_path.unlink(missing_ok=True)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", entry["kind"],
           "--name", entry["name"], "--seed", str(entry["seed"]), "--result", str(result_path),
           "--budget", str(args.budget), "--criterion", args.criterion,
           "--eval-targets", str(args.eval_targets), "--eval-seed", str(args.eval_seed),
           "--eval-every", str(args.eval_every), "--brax-steps", str(args.brax_steps),
           "--brax-evals", str(args.brax_evals), "--brax-envs", str(args.brax_envs),
           "--sac-batch", str(args.sac_batch), "--sac-updates", str(args.sac_updates),
           "--sac-replay", str(args.sac_replay),
           *(["--brax-physics", args.brax_physics] if args.brax_physics else []),
           *([] if args.brax_observe_servo is None else
             ["--brax-observe-servo" if args.brax_observe_servo else "--no-brax-observe-servo"]),
           "--", *entry["flags"]]
    env = cold_cache_env()
    env[T0_ENV] = repr(time.time())
    print(f"[race] {entry['name']} seed {entry['seed']}: starting", flush=True)
    try:
        proc = subprocess.run(cmd, env=env, timeout=args.budget + args.grace)
        status = proc.returncode
    except subprocess.TimeoutExpired:
        status = "killed"
    partial_path = _partial_path(result_path)
    if result_path.is_file():
        result = json.loads(result_path.read_text())
        result_path.unlink()
        partial_path.unlink(missing_ok=True)
        return result
    if partial_path.is_file():  # ours, stopped before it wrote its result
        salvaged = salvage(json.loads(partial_path.read_text()), args.criterion, status)
        partial_path.unlink()
        if salvaged is not None:
            return {**entry, **salvaged}
    return {**entry, "error": f"the worker left no result (exit status {status})"}


def _partial_path(result_path: Path) -> Path:
    return result_path.with_name(result_path.stem + ".partial.json")


def run_dir_of(out: Path, name: str, seed: int) -> Path:
    """The run directory a worker of ours trains in, under the race's ``--out``."""
    return out / f".race_run_{name}_{seed}"


def used_run_dirs(entries: list[dict], out: Path) -> list[Path]:
    """The run directories of our ``entries`` that already exist under ``out``: an earlier
    race's runs, which train.py refuses to overwrite and whose metrics must not be read as
    this race's."""
    return [d for e in entries if e["kind"] == "ours"
            if (d := run_dir_of(out, e["name"], e["seed"])).exists()]


def our_curve(run_dir: Path, offset: float, criterion: str) -> list[list[float]]:
    """[[s from process start, env steps, rate, arrival rate], ...] of the evaluated rows of
    a run's metrics.csv, whose wall_seconds count from the run's start, ``offset`` s after
    the process's. A row cut short by a kill mid-write lacks its evaluation and is left out."""
    from mjx_ur5.training.records import read_metrics  # no JAX backend starts

    m = read_metrics(run_dir)
    column = {"pose": "eval_pose_success_rate", "arrival": "eval_success_rate"}[criterion]
    return [[float(m["wall_seconds"][i]) + offset, int(m["env_steps"][i]),
             float(m[column][i]), float(m["eval_success_rate"][i])]
            for i in range(len(m["env_steps"])) if m[column][i] == m[column][i]]


def salvage(partial: dict, criterion: str, status) -> dict | None:
    """What a worker of ours that was stopped (killed past its grace, or failed) before
    writing its result leaves: the evaluations its run's metrics.csv holds, timed from the
    offset it recorded before training. Its start-up and compile time are unknown (null)."""
    from mjx_ur5.training.records import METRICS_CSV

    run_dir = Path(partial["run_dir"])
    if not (run_dir / METRICS_CSV).is_file():
        return None
    curve = our_curve(run_dir, partial["offset"], criterion)
    return {"device": partial["device"], "xla_flags": partial.get("xla_flags"),
            **outcome(curve, None, compile_s=None, flags=partial["flags"],
                      stopped=f"worker stopped (exit status {status}); curve from its "
                              f"metrics.csv")}


def summary_line(r: dict) -> str:
    if "error" in r:
        return f"{r['name']} seed {r['seed']}: {r['error']}"
    hits = ", ".join(f"{t}: {'-' if s is None else f'{s:.1f} s'}"
                     for t, s in r["seconds_to"].items())
    final = "-" if r["final_success_rate"] is None else f"{100 * r['final_success_rate']:.1f}%"
    startup = "-" if r["startup_s"] is None else f"{r['startup_s']:.1f} s"
    sps = "-" if r["env_steps_per_s"] is None else f"{r['env_steps_per_s']:,.0f}"
    return (f"{r['name']} seed {r['seed']}: {hits} | final {final} | start-up {startup} | "
            f"{sps} env steps/s" + (f" | {r['stopped']}" if "worker stopped" in
                                     str(r.get("stopped")) else ""))


def parent(argv: list[str]) -> None:
    own, variants = split_groups(argv, "--variant")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="folder for the JSON and the plot")
    p.add_argument("--trainers", nargs="*", choices=(*OURS, *BRAX), default=["ddpg", "ppo"],
                   help="built-in trainers: ours (ddpg, td3) and Brax's (ppo, sac)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--name", default="", help="file name stem (default race_<device>_<date>)")
    p.add_argument("--label-suffix", default="",
                   help="appended to every trainer's name in the results (the workers run "
                        "under their own names), so that races run under different settings "
                        "of the environment, e.g. XLA_FLAGS, can be merged side by side")
    _shared_flags(p)
    p.add_argument("--grace", type=float, default=60.0,
                   help="seconds past the budget before a worker is killed")
    args = p.parse_args(own)
    if not args.trainers and not variants:
        p.error("name at least one trainer (--trainers) or --variant NAME -- flags")
    # The parent never starts a JAX backend (on a GPU it would hold the workers' memory): the
    # device is the one the workers report.
    from benchmarks.provenance import PEER_PACKAGES, TRAINING_PACKAGES, versions
    date = datetime.date.today().isoformat()
    args.out.mkdir(parents=True, exist_ok=True)
    document = {"benchmark": "race", "device": None, "date": date,
                "eval_targets": args.eval_targets, "eval_seed": args.eval_seed,
                "criterion": args.criterion, "budget_s": args.budget,
                "versions": versions(tuple(dict.fromkeys((*TRAINING_PACKAGES,
                                                          *PEER_PACKAGES)))),
                "trainers": []}
    entries = plan(args.trainers, variants, args.seeds)
    used = used_run_dirs(entries, args.out)
    if used:
        p.error(f"{args.out} already holds the runs of an earlier race "
                f"({', '.join(d.name for d in used)}); pass another --out, or move them away "
                f"(nothing was started or removed)")
    path = None
    for entry in entries:
        result = run_worker(entry, args, args.out)
        if args.label_suffix:
            result = {**result, "name": entry["name"] + args.label_suffix}
        document["trainers"].append(result)
        if path is None and result.get("device"):
            document["device"] = result["device"]
            stem = args.name or f"race_{result['device'].replace(' ', '_')}_{date}"
            path = args.out / f"{stem}.json"
        document["summary"] = race_summary(document["trainers"])
        if path is not None:  # after each trainer: a run cut short keeps its rows
            path.write_text(json.dumps(document, indent=1))
        print("[race] " + summary_line(result), flush=True)
    if path is None:
        path = args.out / f"{args.name or 'race_' + date}.json"
        path.write_text(json.dumps(document, indent=1))
        stem = path.stem
    try:
        plot(document, args.out / f"{stem}.png")
    except ImportError as err:  # matplotlib is a dependency; a bare GPU image may lack it
        print(f"[race] no plot ({err}); make it later with --replot {path}")
    print(f"[race] wrote {path}")


def plot(document: dict, path: Path) -> None:
    """Held-out success against seconds from process start, one line per trainer and seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    for r in document["trainers"]:
        if not r.get("curve"):
            continue
        t, rate = [c[0] for c in r["curve"]], [c[2] for c in r["curve"]]
        style = "-" if r["kind"] == "ours" else "--"
        ax.plot(t, rate, style, marker=".", label=f"{r['name']} (seed {r['seed']})")
    for threshold in THRESHOLDS:
        ax.axhline(threshold, color="grey", lw=0.5)
    ax.set_xlabel("seconds from process start (cold: imports and compilation included)")
    ax.set_ylabel(f"held-out {document['criterion']} success "
                  f"({document['eval_targets']} targets)")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"race on {document['device']}, {document['date']}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# --- a worker: one trainer in this process ----------------------------------------------------
def _shared_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--budget", type=float, default=120.0,
                   help="seconds from each worker's process start before it stops")
    p.add_argument("--criterion", choices=sorted(RATE_KEYS), default="pose")
    p.add_argument("--eval-targets", type=int, default=1000)
    p.add_argument("--eval-seed", type=int, default=1000)
    p.add_argument("--eval-every", type=int, default=2_000_000,
                   help="our trainers: env steps between held-out evaluations")
    p.add_argument("--brax-steps", type=int, default=100_000_000,
                   help="Brax's num_timesteps (the budget usually stops it first)")
    p.add_argument("--brax-evals", type=int, default=50,
                   help="Brax's num_evals, spread evenly over --brax-steps")
    p.add_argument("--brax-envs", type=int, default=4096)
    p.add_argument("--sac-batch", type=int, default=4096,
                   help="SAC's minibatch (default: our GPU preset's batch)")
    p.add_argument("--sac-updates", type=int, default=4,
                   help="SAC's gradient updates per actor step of --brax-envs transitions "
                        "(default: our GPU preset's 4 samples per transition)")
    p.add_argument("--sac-replay", type=int, default=1_000_000,
                   help="SAC's replay capacity (default: our buffer size)")
    from mjx_ur5.env.config import PHYSICS

    p.add_argument("--brax-physics", choices=PHYSICS, default=None,
                   help="the env's physics code for Brax's trainers (EnvConfig.physics; "
                        "default: that of train.py's preset on this backend)")
    p.add_argument("--brax-observe-servo", action=argparse.BooleanOptionalAction,
                   default=None,
                   help="whether Brax's trainers observe the servos (EnvConfig.observe_servo; "
                        "default: as train.py's preset on this backend)")


def race_clock() -> float:
    """Seconds since the parent started this process (since now if run by hand)."""
    return time.time() - float(os.environ.get(T0_ENV, _START))


_START = time.time()


def outcome(curve: list[list[float]], startup_s: float, **extra) -> dict:
    """The fields every trainer reports, from its curve [[s, env_steps, rate, arrival], ...]."""
    seconds_to, steps_to = {}, {}
    for t in THRESHOLDS:
        hit = next((c for c in curve if c[2] >= t - 1e-9), None)
        seconds_to[str(t)] = None if hit is None else hit[0]
        steps_to[str(t)] = None if hit is None else hit[1]
    sps = None
    if len(curve) >= 2 and curve[-1][0] > curve[0][0]:
        sps = (curve[-1][1] - curve[0][1]) / (curve[-1][0] - curve[0][0])
    last = curve[-1] if curve else [None, 0, None, None]
    return {"seconds_to": seconds_to, "env_steps_to": steps_to, "startup_s": startup_s,
            "env_steps_per_s": sps, "final_success_rate": last[2],
            "final_arrival_rate": last[3], "curve": curve, **extra}


def worker_ours(args: argparse.Namespace, flags: list[str]) -> dict:
    import jax

    import mjx_ur5  # noqa: F401  (the CPU XLA flag before JAX starts)
    from mjx_ur5.cli import build_parser, config_from_args
    from mjx_ur5.config import default_preset
    from mjx_ur5.training.run import train

    preset = default_preset(jax.default_backend())
    run_dir = run_dir_of(Path(args.result).parent, args.name, args.seed)
    if run_dir.exists():
        # No partial file: the parent must not read another run's metrics as this worker's.
        raise SystemExit(f"[{args.name}] {run_dir} already holds a run; nothing was started")
    given = ["--seed", str(args.seed), "--run-dir", str(run_dir), "--no-progress",
             "--num-eval-targets", str(args.eval_targets), "--eval-seed", str(args.eval_seed),
             "--eval-every", str(args.eval_every), "--checkpoint-every", str(10**12),
             "--time-limit-minutes", str(max(args.budget - race_clock(), 1.0) / 60.0), *flags]
    cfg = config_from_args(build_parser("race", preset).parse_args(given), preset)
    key = RATE_KEYS[args.criterion]
    # For the parent, should this process be stopped before it writes its result.
    _partial_path(Path(args.result)).write_text(json.dumps(
        {"run_dir": str(run_dir), "offset": race_clock(), "flags": flags,
         "device": jax.devices()[0].device_kind, "xla_flags": os.environ.get("XLA_FLAGS")}))
    result = train(cfg, log=lambda msg: print(f"[{args.name}] {msg}", flush=True),
                   stop_when=lambda summary: float(summary[key]) >= THRESHOLDS[-1])
    offset = result.started_at - float(os.environ.get(T0_ENV, _START))
    curve = our_curve(run_dir, offset, args.criterion)
    startup = offset + result.setup_seconds + result.compile_seconds
    return outcome(curve, startup, compile_s=result.compile_seconds, flags=flags,
                   stopped=result.stopped_by, config=json.loads(cfg.dumps()))


def brax_env_fields(backend: str, physics: str | None = None,
                    observe_servo: bool | None = None) -> dict:
    """The env fields of Brax's trainers: those of the env ``train.py``'s preset on
    ``backend`` trains on (its physics code and observation), where not given."""
    from mjx_ur5.config import backend_defaults
    from mjx_ur5.env import EnvConfig

    preset_env = backend_defaults(backend).get("env", {})
    default = EnvConfig()
    return {"physics": physics or preset_env.get("physics", default.physics),
            "observe_servo": preset_env.get("observe_servo", default.observe_servo)
            if observe_servo is None else observe_servo}


def worker_brax(args: argparse.Namespace) -> dict:
    import jax

    import mjx_ur5  # noqa: F401
    from benchmarks import _brax_compat
    from benchmarks.peers import SETTINGS, _train, held_out_evaluation
    from mjx_ur5.env import make_env, target_set_keys

    _brax_compat.install()
    own = {"sac": dict(batch_size=args.sac_batch, grad_updates_per_step=args.sac_updates,
                       max_replay_size=args.sac_replay)}
    s = SETTINGS[args.name](args.brax_envs, args.seed, **own.get(args.name, {}))
    fields = brax_env_fields(jax.default_backend(), args.brax_physics, args.brax_observe_servo)
    env = make_env(**fields)
    keys = target_set_keys(args.eval_seed, args.eval_targets)
    key = RATE_KEYS[args.criterion]
    curve: list[list[float]] = []
    state = {"stopped": "budget"}

    class Stop(Exception):
        pass

    def progress(step: int, metrics: dict) -> None:
        now = race_clock()
        curve.append([now, int(step), float(metrics[f"eval/{key}"]),
                      float(metrics["eval/success_rate"])])
        print(f"[{args.name}] {now:6.1f} s {int(step):>11,} steps {key} "
              f"{100 * curve[-1][2]:5.1f}%", flush=True)
        if curve[-1][2] >= THRESHOLDS[-1] and step > 0:
            state["stopped"] = "stop_when"
            raise Stop
        if now > args.budget:
            state["stopped"] = "time_limit"
            raise Stop

    with held_out_evaluation(env, keys):
        try:
            _train(args.name, env, s, args.brax_steps, args.brax_evals, progress)
        except Stop:
            pass
    jax.effects_barrier()
    # Brax evaluates once before training (step 0): its start-up is counted to there; the
    # compilation of its training step falls in its first epoch.
    startup = curve[0][0] if curve else race_clock()
    return outcome(curve, startup, compile_s=None, settings=dict(s, env_physics=fields["physics"],
                                                      env_observe_servo=fields["observe_servo"]),
                   stopped=state["stopped"])


def worker(argv: list[str]) -> None:
    own, flags = split_dashdash(argv)
    p = argparse.ArgumentParser()
    p.add_argument("--worker", choices=("ours", "brax"), required=True)
    p.add_argument("--name", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--result", required=True)
    _shared_flags(p)
    args = p.parse_args(own)
    entry = {"name": args.name, "kind": args.worker, "seed": args.seed}
    result = worker_ours(args, flags) if args.worker == "ours" else worker_brax(args)
    import jax  # started by the trainer already

    # XLA_FLAGS as the backend read them: the user's, or those importing mjx_ur5 set.
    Path(args.result).write_text(json.dumps({**entry, "device": jax.devices()[0].device_kind,
                                             "xla_flags": os.environ.get("XLA_FLAGS"),
                                             **result}))


if __name__ == "__main__":
    if "--worker" in sys.argv[1:]:
        worker(sys.argv[1:])
    elif sys.argv[1:2] == ["--merge"]:
        raise SystemExit(merge_main(sys.argv[2:]))
    elif sys.argv[1:2] == ["--replot"] and len(sys.argv) == 3:
        race_json = Path(sys.argv[2])
        plot(json.loads(race_json.read_text()), race_json.with_suffix(".png"))
    else:
        parent(sys.argv[1:])
