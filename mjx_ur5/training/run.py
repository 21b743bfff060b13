"""The training run: the Python loop around the jit'd iteration (the one impure boundary).

It logs, evaluates on the held-out targets, checkpoints, and stops cleanly on a NaN. SIGINT
and SIGTERM end the run after the current iteration, with a checkpoint, summary and plots
(``stopped_by`` names the signal); a second SIGINT ends the process at once (status 130).
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from mjx_ur5.checkpoints import (
    Checkpointer,
    CheckpointError,
    ResumeRefused,
    locate,
    newest_config,
    read_config,
    restore_newest,
    set_aside_newer,
)
from mjx_ur5.config import RunConfig
from mjx_ur5.env.reach import make_env
from mjx_ur5.evaluation.rollout import held_out_evaluator
from mjx_ur5.jsonutil import clean_json
from mjx_ur5.learner.agent import policy_fn
from mjx_ur5.training.imitate import imitate
from mjx_ur5.training.loop import TrainState, make_iteration, plan_train_state, probe_restart
from mjx_ur5.training.records import METRICS_CSV, MetricsLog, plot_curves
from mjx_ur5.training.sharding import (
    DeviceError,
    agree,
    barrier,
    first_local,
    is_primary,
    local_shapes,
    make_mesh,
    make_sharded_iteration,
    plan_sharded_train_state,
    resolve_devices,
)

# Fields that may differ between a run and its resumption; all others must match.
RESUMABLE_FIELDS = {"total_env_steps", "run_dir", "resume", "progress", "eval_every",
                    "checkpoint_every", "time_limit_minutes"}
LOG_ROWS = 200  # aim for about this many metric rows per run


class TrainingDiverged(RuntimeError):
    """A loss or a parameter became NaN or infinite."""


class NothingToDo(Exception):
    """A resumed run whose checkpoint already holds its total_env_steps; nothing was changed."""


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
STOPS = ("budget", "time_limit", "stop_when", "SIGINT", "SIGTERM")  # TrainResult.stopped_by


@dataclasses.dataclass
class TrainResult:
    run_dir: Path
    checkpoint: Path
    env_steps: int
    eval_success_rate: float       # arrival on the held-out targets
    eval_pose_success_rate: float  # arrival with the tool down
    num_eval_targets: int
    wall_seconds: float     # from before compilation to the end
    # Until the iteration is compiled, the initial state built and the metrics log open.
    compile_seconds: float
    limit_violations: int
    limit_stops: int
    # Start-up outside compile_seconds, both inside wall_seconds: before compiling, tracing
    # the initial state's shapes and opening the checkpoint folder (a resumed run: restoring
    # its state); after it, the first iteration's call (its first execution on the device,
    # metrics fetched).
    setup_seconds: float = 0.0
    first_iteration_seconds: float = 0.0
    started_at: float = 0.0  # time.time() at the start of wall_seconds (metrics' wall_seconds)
    # 'budget' (total_env_steps), 'time_limit', 'stop_when', or the signal: 'SIGINT', 'SIGTERM'
    stopped_by: str = "budget"


def policy_tree(state: TrainState, evaluated: bool = False) -> dict:
    """What acting needs, saved apart from the full state: actor parameters and normaliser.
    ``evaluated``: the snapshot that the state's probe last evaluated instead
    (``TrainConfig.eval_inline``), for a run that stops on that evaluation."""
    if evaluated:
        return {"actor_params": state.probe.params, "normalizer": state.probe.normalizer}
    return {"actor_params": state.policy, "normalizer": state.normalizer}


def default_run_dir(cfg: RunConfig) -> Path:
    """runs/<algo>-<time>, or runs/imitate-<teacher>-<time> for a ``--teacher`` run."""
    kind = f"imitate-{cfg.train.teacher}" if cfg.train.teacher else cfg.learner.algo
    return Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}"


def _refuse_existing(run_dir: Path, resumable: bool) -> None:
    """CheckpointError if ``run_dir`` already holds a run: a new run never writes over one."""
    if (run_dir / "checkpoints").exists():
        hint = "pass --resume to continue it or choose" if resumable else "choose"
        raise CheckpointError(f"{run_dir} already holds a run; {hint} another --run-dir "
                              f"(nothing was overwritten)")


def make_evaluator(env, cfg: RunConfig):
    """Jit'd ``(actor_params, normalizer) -> summary`` of DDPG's actor on the fixed
    held-out target set."""
    return held_out_evaluator(
        env, lambda params, normalizer, obs: policy_fn(cfg.learner, params, normalizer,
                                                       env.action_size)(obs),
        cfg.train.eval_seed, cfg.train.num_eval_targets)


def _check_devices(saved: int, given: int) -> None:
    if saved != given:
        raise ResumeRefused(
            f"cannot resume: the checkpoint was trained on {saved} device(s) and this run asks "
            f"for {given}; its env states and replay buffer are split per device, so resume "
            f"with --devices {saved}")


def _check_resumable(saved: RunConfig, cfg: RunConfig) -> None:
    _check_devices(saved.train.devices, cfg.train.devices)
    for part in ("env", "learner", "train"):
        a, b = dataclasses.asdict(getattr(saved, part)), dataclasses.asdict(getattr(cfg, part))
        diff = [k for k in a if a[k] != b[k] and k not in RESUMABLE_FIELDS]
        if diff:
            raise ResumeRefused(
                f"cannot resume: {part} settings {diff} differ from the saved run "
                f"(saved: {[a[k] for k in diff]}, given: {[b[k] for k in diff]}); drop "
                f"those flags to resume as saved")


def train(cfg: RunConfig, log=print,
          stop_when: Callable[[dict], bool] | None = None) -> TrainResult:
    """Train per ``cfg``; returns where the final checkpoint is and its held-out success.

    ``stop_when``, if given, sees each held-out evaluation's summary (``summarize``: success
    and pose success rates, ...) and ends the run there, with a checkpoint, when it returns
    True (a benchmark's "train until 99%").
    """
    with _StopSignals() as stop:
        if cfg.train.teacher:
            return _imitate(cfg, log, stop)
        return _train(cfg, log, stop_when, stop)


def _imitate(cfg: RunConfig, log, stop: _StopSignals) -> TrainResult:
    """A ``--teacher`` run (``training.imitate``): a new run directory, its config, the
    rounds, the summary."""
    tc = cfg.train
    run_dir = Path(tc.run_dir) if tc.run_dir else default_run_dir(cfg)
    _refuse_existing(run_dir, resumable=False)   # an imitation run does not resume
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(tc, run_dir=str(run_dir)))
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(cfg.dumps())
    t_start = time.time()
    out = imitate(cfg, run_dir, lambda: stop.name, log)
    result = TrainResult(
        run_dir=run_dir, checkpoint=out.checkpoint, env_steps=out.env_steps,
        eval_success_rate=out.summary["success_rate"],
        eval_pose_success_rate=out.summary["pose_success_rate"],
        num_eval_targets=tc.num_eval_targets, wall_seconds=time.time() - t_start,
        compile_seconds=out.compile_seconds, limit_violations=out.limit_violations,
        limit_stops=out.limit_stops, started_at=t_start, stopped_by=out.stopped_by)
    write_summary(run_dir, result)
    return result


def _train(cfg: RunConfig, log, stop_when, stop: _StopSignals) -> TrainResult:
    tc = cfg.train
    run_dir = Path(tc.run_dir) if tc.run_dir else default_run_dir(cfg)
    if tc.resume:
        run_dir, _ = locate(run_dir)
    else:
        _refuse_existing(run_dir, resumable=True)
    devices = resolve_devices(tc.devices)
    try:
        tc = dataclasses.replace(tc, run_dir=str(run_dir), devices=devices)
    except ValueError as err:  # --devices 0 found a count that the sizes do not divide by
        raise DeviceError(f"{err} (--devices {tc.devices} found {devices} devices)") from err
    if tc.eval_inline and devices > 1:
        raise DeviceError(f"--eval-inline runs on one device and --devices {tc.devices} found "
                          f"{devices}; pass --devices 1 or drop --eval-inline")
    cfg = dataclasses.replace(cfg, train=tc)
    barrier("mjx_ur5: run directory checked")  # before any process writes into it
    if not is_primary():  # process 0 alone logs and writes the run's files
        log = _quiet

    env = make_env(cfg.env)
    t_start = time.time()
    if tc.resume:  # before looking for the devices
        _check_devices(newest_config(run_dir).train.devices, tc.devices)
    mesh = make_mesh(tc.devices) if tc.devices > 1 else None
    if mesh is None:
        state_shape, build_state = plan_train_state(env, cfg)
    else:
        state_shape, build_state = plan_sharded_train_state(env, cfg, mesh)
    resume_step = state = None
    wall_before = 0.0  # the restored checkpoint's wall_seconds: the timeline continues from it
    if tc.resume:
        checkpointer = Checkpointer(run_dir, tc.keep_checkpoints, create=False)

        def restore(step):
            _check_resumable(read_config(run_dir / "checkpoints" / str(step)), cfg)
            return checkpointer.restore_state(state_shape, step)[0]

        try:
            state, resume_step = restore_newest(run_dir, restore, log)
        except CheckpointError:
            checkpointer.close()
            raise
        total = math.ceil(tc.total_env_steps / tc.env_steps_per_iteration)
        if int(state.iteration) >= total:
            checkpointer.close()
            raise NothingToDo(f"{run_dir} already holds its {resume_step:,} env steps "
                              f"(--total-env-steps {tc.total_env_steps:,}); nothing was "
                              f"changed. Pass a larger --total-env-steps to train on")
        wall_before = _restored_wall_seconds(checkpointer, run_dir, resume_step)
        moved = set_aside_newer(run_dir, resume_step)
        if moved:  # the manager lists the steps it found when it opened: open it again
            checkpointer.close()
            checkpointer = Checkpointer(run_dir, tc.keep_checkpoints)
            log(f"moved the unusable checkpoints {', '.join(p.name for p in moved)} to "
                f"{moved[0].parent}")
        log(f"resumed {run_dir} at {resume_step:,} env steps")
    else:
        if is_primary():
            run_dir.mkdir(parents=True, exist_ok=True)
        barrier("mjx_ur5: run directory made")
        checkpointer = Checkpointer(run_dir, tc.keep_checkpoints)
    if is_primary():
        (run_dir / "config.json").write_text(cfg.dumps())
    iteration = make_iteration(env, cfg) if mesh is None else \
        make_sharded_iteration(env, cfg, mesh)
    # The held-out evaluation runs on one device (process 0's first), on a copy of the
    # replicated policy.
    eval_shape = (state_shape.policy, state_shape.normalizer)
    if mesh is not None:
        eval_shape = local_shapes(eval_shape)

    t0 = time.time()
    # Worker threads build the evaluator (its held-out keys, then its program), the initial
    # state and the metrics log (the TensorBoard writer's first import pulls in grpc and
    # google-cloud-storage) while the iteration compiles, which XLA does outside the GIL. The
    # first evaluation waits for its program, the first iteration for the state and the log.
    # With eval_inline the iteration evaluates, and the program compiled beside it is the
    # small one that starts the final evaluation.
    with concurrent.futures.ThreadPoolExecutor(max_workers=3) as pool:
        if tc.eval_inline:
            evaluator_future = pool.submit(lambda: probe_restart(env, cfg).lower(
                state_shape).compile())
        else:
            evaluator_future = pool.submit(lambda: make_evaluator(env, cfg).lower(
                *eval_shape).compile())
        state_future = pool.submit(build_state) if state is None else None
        metrics_future = pool.submit(MetricsLog if is_primary() else _NoMetrics, run_dir,
                                     resume_step)
        iteration = iteration.lower(state_shape).compile()
        if state_future is not None:
            state = state_future.result()
        metrics_log = metrics_future.result()
        compile_seconds = time.time() - t0
        log(f"compiled the training iteration in {compile_seconds:.1f} s, the initial state "
            f"beside it ({jax.default_backend()}, {tc.num_envs} envs, {tc.steps_per_iteration} "
            f"steps and {tc.updates_per_iteration} updates per iteration)")
        if mesh is not None:
            log(f"data-parallel over {tc.devices} devices ({jax.process_count()} process(es)): "
                f"{tc.num_envs // tc.devices} envs, a buffer of {tc.buffer_size // tc.devices:,} "
                f"and {tc.batch_size // tc.devices} transitions per update on each")
        if tc.policy_average > 0:
            log(f"saving a moving average of the actor ({tc.policy_average:g} per iteration: "
                f"about the last {tc.policy_average_horizon:,.0f} env steps)")
        result = _loop(cfg, state, iteration, evaluator_future, checkpointer, metrics_log,
                       run_dir, t_start, t0, compile_seconds, log, stop_when, stop,
                       wall_before)
    if is_primary():
        write_summary(run_dir, result)
    return result


def _quiet(*_args) -> None:
    """The log of a process other than 0."""


class _NoMetrics:
    """The metrics log of a process other than 0: writes nothing."""

    def __init__(self, *_args):
        pass

    def write(self, row: dict) -> None:
        pass

    def close(self) -> None:
        pass


def write_summary(run_dir: Path, result: TrainResult) -> Path:
    """``run_dir/summary.json``: strict JSON (NaN as null), written to a temporary file and
    renamed over the old one, so that a reader sees the old summary or the new, whole."""
    blob = clean_json({k: str(v) if isinstance(v, Path) else v
                       for k, v in dataclasses.asdict(result).items()})
    path = run_dir / "summary.json"
    tmp = run_dir / ".summary.json.tmp"
    tmp.write_text(json.dumps(blob, indent=2, allow_nan=False))
    os.replace(tmp, path)
    return path


def _restored_wall_seconds(checkpointer: Checkpointer, run_dir: Path, step: int) -> float:
    """The run's wall_seconds at ``step``: recorded beside the checkpoint's digests, else the
    last metrics row up to ``step``, else 0."""
    wall = checkpointer.info(step).get("wall_seconds")
    if isinstance(wall, (int, float)):
        return float(wall)
    try:
        with (run_dir / METRICS_CSV).open() as f:
            rows = [r for r in csv.DictReader(f) if int(r["env_steps"]) <= step]
        return float(rows[-1]["wall_seconds"]) if rows else 0.0
    except (OSError, KeyError, ValueError):
        return 0.0


class _StopSignals:
    """SIGINT and SIGTERM set ``signum`` for the loop to stop at; a second SIGINT ends the
    process at once with status 130. The previous handlers come back on exit. Outside the
    main thread (where Python cannot install handlers) it does nothing."""

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    @property
    def name(self) -> str | None:
        return signal.Signals(self.signum).name if self.signum is not None else None

    def __enter__(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum, frame) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            os.write(2, b"stopped at once by a second SIGINT; the last finished checkpoint "
                        b"is kept\n")
            os._exit(128 + signal.SIGINT)
        if self.signum is None:
            self.signum = signum
            if signum == signal.SIGINT:
                os.write(2, b"SIGINT: finishing this iteration, then saving a checkpoint "
                            b"(Ctrl-C again stops at once)\n")


def _loop(cfg, state, iteration, evaluator_future, checkpointer, metrics_log, run_dir,
          t_start, t0, compile_seconds, log, stop_when, stop, wall_before) -> TrainResult:
    tc = cfg.train
    evaluate_c = None

    per_iter = tc.env_steps_per_iteration
    total_iters = math.ceil(tc.total_env_steps / per_iter)
    done_iters = int(state.iteration)
    log_every = max(1, total_iters // LOG_ROWS)
    eval_every = tc.eval_iterations
    ckpt_every = max(1, tc.checkpoint_every // per_iter)
    deadline = t0 + 60 * tc.time_limit_minutes if tc.time_limit_minutes else math.inf

    bar = _progress(tc, done_iters * per_iter) if is_primary() else None
    sharded = tc.devices > 1
    window: list[dict] = []
    last_eval = {"success_rate": math.nan, "pose_success_rate": math.nan,
                 "final_distance": math.nan}
    totals = {"limit_violations": 0, "limit_stops": 0}
    t_window = time.time()
    prev_updates = int(state.learner.updates)  # a fresh run: waits for the init program
    stopped_by = "budget"
    setup_s, first_iteration_s = t0 - t_start, None
    t_loop = time.time()
    try:
        while done_iters < total_iters:
            state, metrics = iteration(state)
            metrics = jax.device_get(metrics)
            if first_iteration_s is None:
                first_iteration_s = time.time() - t_loop
                log(f"first iteration {first_iteration_s:.2f} s (set-up before compiling "
                    f"{setup_s:.1f} s)")
            done_iters += 1
            if not bool(metrics["finite"]):
                checkpointer.wait()
                last = checkpointer.latest_step()
                kept = (f"the last checkpoint ({last:,} env steps, in "
                        f"{checkpointer.directory}) is intact" if last is not None else
                        "no checkpoint was written before it")
                raise TrainingDiverged(
                    f"NaN or inf in the losses or parameters at iteration {done_iters} "
                    f"({done_iters * per_iter:,} env steps); training stopped, {kept}. "
                    f"Lower the learning rates or set --max-grad-norm.")
            window.append(metrics)
            for key in totals:
                totals[key] += int(metrics[key])
            env_steps = int(state.env_steps)
            final = done_iters == total_iters or time.time() > deadline
            if final and done_iters < total_iters:
                stopped_by = "time_limit"
            if stop.signum is not None and not final:
                final, stopped_by = True, stop.name
            # A stop by signal evaluates only with an evaluator already compiled.
            at_end = final and (stop.signum is None or evaluator_future.done())
            evaluated_policy = False
            if tc.eval_inline:
                evaluating = bool(metrics["eval_done"])
                if evaluating:
                    last_eval = _probe_summary(metrics)
                    if not final and stop_when is not None and stop_when(last_eval):
                        final, stopped_by, evaluated_policy = True, "stop_when", True
                if final and not evaluated_policy and at_end:
                    evaluating, last_eval = True, _final_probe(
                        state, iteration, evaluator_future.result(), cfg)
            else:
                evaluating = done_iters % eval_every == 0 or at_end
            if evaluating and is_primary() and not tc.eval_inline:
                if evaluate_c is None:
                    evaluate_c = evaluator_future.result()
                policy = (state.policy, state.normalizer)
                last_eval = jax.device_get(evaluate_c(*(first_local(policy) if sharded
                                                        else policy)))
                if not final and stop_when is not None and stop_when(last_eval):
                    final, stopped_by = True, "stop_when"
            if jax.process_count() > 1:  # every process stops where process 0 does
                final, code = agree(final, STOPS.index(stopped_by))
                stopped_by = STOPS[code]
            if done_iters % log_every == 0 or evaluating or final:
                now = time.time()
                row = _row(window, env_steps, wall_before + now - t_start, now - t_window,
                           per_iter, prev_updates, last_eval, evaluating)
                prev_updates = row["updates"]
                metrics_log.write(row)
                if bar is not None:
                    bar.update(env_steps - bar.n)
                    bar.set_postfix(sps=f"{row['env_steps_per_second']:.3g}",
                                    reward=f"{row['reward_mean']:.4f}",
                                    success=f"{row['train_success_rate']:.2f}",
                                    pose=f"{float(last_eval['pose_success_rate']):.2f}",
                                    eval=f"{float(last_eval['success_rate']):.2f}")
                window, t_window = [], now
            if done_iters % ckpt_every == 0 or final:
                checkpointer.save(env_steps, state, policy_tree(state, evaluated_policy), cfg)
                checkpointer.annotate(env_steps,
                                      {"wall_seconds": wall_before + time.time() - t_start})
            if final:
                break
    finally:
        checkpointer.close()
        metrics_log.close()
        if bar is not None:
            bar.close()
    if stopped_by == "time_limit":
        log(f"stopped at the time limit of {tc.time_limit_minutes} min")
    try:
        if is_primary():
            plot_curves(run_dir)
    except ImportError as err:  # matplotlib is a dependency; a bare GPU image may lack it
        log(f"no plots: {err}")
    step = int(state.env_steps)
    result = TrainResult(
        run_dir=run_dir, checkpoint=checkpointer.directory / str(step), env_steps=step,
        eval_success_rate=float(last_eval["success_rate"]),
        eval_pose_success_rate=float(last_eval["pose_success_rate"]),
        num_eval_targets=tc.num_eval_targets, wall_seconds=wall_before + time.time() - t_start,
        compile_seconds=compile_seconds, limit_violations=totals["limit_violations"],
        limit_stops=totals["limit_stops"], setup_seconds=setup_s,
        first_iteration_seconds=first_iteration_s or 0.0, started_at=t_start,
        stopped_by=stopped_by)
    return result


def _probe_summary(metrics: dict) -> dict:
    """The summary of the evaluation that the iteration's probe reports (``eval/...``)."""
    return {k.removeprefix("eval/"): float(v) for k, v in metrics.items()
            if k.startswith("eval/")}


def _final_probe(state: TrainState, iteration, restart, cfg: RunConfig) -> dict:
    """The held-out summary of ``state``'s policy, from iterations on a copy of ``state``
    whose probe starts at once (their training is dropped)."""
    tc = cfg.train
    trial = restart(state)
    for _ in range(math.ceil(cfg.env.episode_length / tc.steps_per_iteration) + 1):
        trial, metrics = iteration(trial)
        metrics = jax.device_get(metrics)
        if bool(metrics["eval_done"]):
            return _probe_summary(metrics)
    raise AssertionError("the final held-out evaluation did not end within an episode")


def _row(window, env_steps, wall, window_seconds, per_iter, prev_updates, last_eval,
         with_eval):
    """One metrics row aggregated over the iterations since the last row."""
    stack = {k: np.array([m[k] for m in window], dtype=np.float64) for k in window[0]}
    episodes = stack["episodes"].sum()
    ret_mean = stack["return_sum"].sum() / max(episodes, 1)
    ret_var = stack["return_sq_sum"].sum() / max(episodes, 1) - ret_mean**2
    learned = stack["learning"] > 0
    seconds = max(window_seconds, 1e-9)
    mean_if = lambda key: stack[key][learned].mean() if learned.any() else math.nan  # noqa: E731
    return {
        "env_steps": env_steps,
        "updates": int(stack["updates"][-1]),
        "wall_seconds": wall,
        "env_steps_per_second": len(window) * per_iter / seconds,
        "updates_per_second": (stack["updates"][-1] - prev_updates) / seconds,
        "reward_mean": stack["reward"].mean(),
        "reward_std": stack["reward_std"].mean(),
        "episode_return_mean": ret_mean if episodes else math.nan,
        "episode_return_std": math.sqrt(max(ret_var, 0.0)) if episodes else math.nan,
        "episodes": int(episodes),
        "train_success_rate": stack["successes"].sum() / max(episodes, 1),
        "train_arrival_rate": stack["arrivals"].sum() / max(episodes, 1),
        "train_pose_success_rate": stack["pose_successes"].sum() / max(episodes, 1),
        "q_mean": mean_if("q_mean"),
        "q_std": mean_if("q_std"),
        "critic_loss": mean_if("critic_loss"),
        "actor_loss": mean_if("actor_loss"),
        "limit_stops": int(stack["limit_stops"].sum()),
        "limit_violations": int(stack["limit_violations"].sum()),
        "eval_success_rate": float(last_eval["success_rate"]) if with_eval else "",
        "eval_pose_success_rate": float(last_eval["pose_success_rate"]) if with_eval else "",
        "eval_final_distance": float(last_eval["final_distance"]) if with_eval else "",
        "train_collision_rate": stack["collisions"].sum() / max(episodes, 1)
        if "collisions" in stack else "",
        "eval_collision_rate": float(last_eval["collision_rate"])
        if with_eval and "collision_rate" in last_eval else "",
    }


def _progress(tc, initial):
    if not tc.progress:
        return None
    from tqdm import tqdm
    return tqdm(total=tc.total_env_steps, initial=initial, unit="step", unit_scale=True,
                dynamic_ncols=True, desc="train")
