"""Brax's PPO and SAC trainers on our reach env: held-out success against wall-clock.

    python benchmarks/peers.py --json PATH --minutes M [--algos ppo sac] [--num-envs N] \
        [--evals 10] [--eval-targets 100] [--eval-seed 1000] [--seed 0]

Each algorithm runs ``brax.training.agents.{ppo,sac}.train`` on ``make_env()`` (our defaults) on
JAX's default device, the one our own trainers use, and is judged like them
(``time_to_success.py``): success rate on the held-out episodes ``target_set_keys(eval_seed,
n)`` with our ``rollout``, the deterministic policy (``make_inference_fn(...)(params,
deterministic=True)``), against wall-clock from before ``train`` is called (compilation
included). Three things are done around Brax, all here and none in mjx_ur5:

- ``_brax_compat.install()``: jax 0.10 lacks ``jax.device_put_replicated`` (google/brax#671).
- ``wrap_env_fn=BraxAutoReset``: Brax's default wrapping would add its ``AutoResetWrapper``,
  which restores each env's first state, so targets would never change. The
  adapter batches the env, resets each ended env to a fresh start and target
  (``mjx_ur5.env.AutoResetVmap``), keeps our env's own 200-step time limit and its
  ``truncation`` flag (which Brax's PPO and SAC use to bootstrap / mask), and keeps the
  per-episode sums Brax's PPO unroll reads (``episode_metrics``, ``episode_done``).
- Brax's ``acting.Evaluator`` is replaced, for the duration of each ``train`` call, by
  ``HeldOutEvaluator``: where Brax would evaluate on fresh random episodes it evaluates on our
  held-out set; its result reaches ``progress_fn``, which records the curve.

Budget: a short calibration run (same settings, two small epochs) measures the start-up cost
(compile + first evaluation), the steady env steps/s of training and the seconds of one
evaluation, apart (``calibration``); the timed run then gets the ``num_timesteps`` that fits
``--minutes`` with its ``--evals`` evaluations (``plan_timesteps``) and stops by it. Should
it run past 1.5 x ``--minutes`` anyway (other load on the machine), ``progress_fn`` stops it
(``"stopped": "deadline"``).

JSON (schema_version 1): {"benchmark": "peers", "device", "versions", "minutes",
"eval_targets", "eval_seed", "results": [{"algo", "settings", "calibration": {"startup_s",
"env_steps_per_s", "eval_s"}, "num_timesteps", "stopped": "num_timesteps" | "deadline", "wall_s",
"eval_s", "env_steps", "final_success_rate", "thresholds": {"0.9": {"wall_s", "env_steps"} |
null, ...}, "curve": [[wall_s, env_steps, success_rate], ...]}]}
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper

import mjx_ur5  # noqa: F401  (XLA flag before JAX starts)

if __package__ in (None, ""):   # run as `python benchmarks/peers.py`: the repo root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import _brax_compat  # noqa: E402
from benchmarks.provenance import PEER_PACKAGES, device_info, versions  # noqa: E402
from benchmarks.report import first_crossings, render_peers  # noqa: E402
from mjx_ur5.env import AutoResetVmap, UR5Reach, make_env, target_set_keys  # noqa: E402
from mjx_ur5.evaluation.rollout import rollout, summarize  # noqa: E402
from mjx_ur5.jsonutil import clean_json  # noqa: E402

THRESHOLDS = (0.9, 0.95, 0.99)
DEADLINE_FACTOR = 1.5
HIDDEN = (128, 128, 128)   # the width of our TD3/DDPG CPU preset, for actor and critic alike


class BraxAutoReset(Wrapper):
    """Our env batched for Brax's trainers, with fresh starts and targets on every reset.

    ``reset(keys)`` takes Brax's one key per env, (num_envs, 2); ``step`` is
    ``AutoResetVmap.step`` (fresh reset where done, ``info['final_obs']`` the observation the
    step reached). On top it keeps the per-episode sums Brax's ``EpisodeWrapper`` keeps
    (``info['episode_metrics']``, ``info['episode_done']``, read by PPO's unroll), without
    that wrapper's own time limit: the env's 200-step limit and ``truncation`` flag stand.
    """

    def __init__(self, env: UR5Reach, num_envs: int):
        super().__init__(AutoResetVmap(env, num_envs))
        self.num_envs = num_envs

    def reset(self, rng: jax.Array) -> State:
        if rng.shape != (self.num_envs, 2):
            raise ValueError(f"expected one key per env, ({self.num_envs}, 2), got {rng.shape}")
        state = jax.vmap(self.env.env.reset)(rng)
        zeros = jnp.zeros(self.num_envs)
        state.info.update(final_obs=state.obs, episode_done=zeros,
                          episode_metrics={name: zeros for name in
                                           ("sum_reward", "length", *state.metrics)})
        return state

    def step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        sums, ended = info.pop("episode_metrics"), info.pop("episode_done")
        new = self.env.step(state.replace(info=info), action)
        keep = 1.0 - ended   # sums restart on the step after an episode ended
        sums = {"sum_reward": sums["sum_reward"] * keep + new.reward,
                "length": sums["length"] * keep + 1.0,
                **{name: sums[name] * keep + value for name, value in new.metrics.items()}}
        new.info.update(episode_metrics=sums, episode_done=new.done)
        return new


def wrap_for_brax(env: UR5Reach, num_envs: int) -> Callable[..., BraxAutoReset]:
    """The ``wrap_env_fn`` for Brax's ``train``: ``BraxAutoReset``, Brax's own arguments checked.

    Brax passes ``episode_length``, ``action_repeat`` and ``randomization_fn``; the adapter
    accepts only what it honours (the env's own episode length, no repeat, no randomization).
    """

    def wrap(environment, episode_length=None, action_repeat=1, randomization_fn=None):
        if environment is not env:
            raise ValueError("the adapter wraps the benchmark's env only")
        if episode_length not in (None, env.cfg.episode_length) or action_repeat != 1 \
                or randomization_fn is not None:
            raise ValueError("BraxAutoReset keeps the env's own time limit; no action repeat "
                             "or domain randomization")
        return BraxAutoReset(env, num_envs)

    return wrap


class HeldOutEvaluator:
    """Stands in for ``brax.training.acting.Evaluator``: our rollout on the held-out set.

    Brax builds it with ``eval_policy_fn = partial(make_policy, deterministic=...)`` and calls
    ``run_evaluation(params, training_metrics)`` before training and after every epoch, then
    hands the metrics to ``progress_fn``. Brax's own eval env and key are unused.
    """

    def __init__(self, eval_env, eval_policy_fn, num_eval_envs=None, episode_length=None,
                 action_repeat=1, key=None, *, env: UR5Reach, keys: jax.Array):
        del eval_env, num_eval_envs, episode_length, action_repeat, key
        if getattr(eval_policy_fn, "keywords", {}).get("deterministic") is not True:
            raise ValueError("call Brax's train with deterministic_eval=True")
        no_key = jax.random.PRNGKey(0)   # the deterministic policy ignores its key

        def evaluate(params):
            policy = eval_policy_fn(params)
            return summarize(rollout(env, lambda obs: policy(obs, no_key)[0], keys))

        self._evaluate = jax.jit(evaluate)
        self.eval_times: list[float] = []   # seconds of each evaluation, the first compiles

    def run_evaluation(self, policy_params, training_metrics, aggregate_episodes=True) -> dict:
        del aggregate_episodes
        start = time.perf_counter()
        # One placement for every call: params unpmapped from different epochs may carry
        # different shardings, and each new one would compile the rollout again.
        params = jax.device_put(policy_params, jax.devices()[0])
        summary = jax.device_get(self._evaluate(params))
        self.eval_times.append(time.perf_counter() - start)
        return {**training_metrics, **{f"eval/{k}": float(v) for k, v in summary.items()}}


@contextlib.contextmanager
def held_out_evaluation(env: UR5Reach, keys: jax.Array) -> Iterator[list[HeldOutEvaluator]]:
    """Within the block, Brax's trainers build a ``HeldOutEvaluator``; yields those built."""
    from brax.training import acting

    built: list[HeldOutEvaluator] = []

    def make(*args, **kwargs):
        built.append(HeldOutEvaluator(*args, **kwargs, env=env, keys=keys))
        return built[-1]

    original = acting.Evaluator
    acting.Evaluator = make
    try:
        yield built
    finally:
        acting.Evaluator = original


def ppo_settings(num_envs: int, seed: int = 0) -> dict[str, Any]:
    """Brax-style PPO for a short reach run: 8 unrolls of 10 steps per update, 4 epochs."""
    return dict(num_envs=num_envs, episode_length=200, unroll_length=10, batch_size=num_envs,
                num_minibatches=8, num_updates_per_batch=4, learning_rate=3e-4,
                entropy_cost=1e-2, discounting=0.97, gae_lambda=0.95, clipping_epsilon=0.3,
                reward_scaling=10.0, normalize_observations=True, policy_hidden=HIDDEN,
                value_hidden=HIDDEN, seed=seed)


def sac_settings(num_envs: int, seed: int = 0, batch_size: int = 256,
                 grad_updates_per_step: int = 8,
                 max_replay_size: int | None = None) -> dict[str, Any]:
    """Brax-style SAC: ``grad_updates_per_step`` updates of ``batch_size`` per actor step of
    num_envs transitions (defaults: the CPU run's 8 of 256). ``max_replay_size`` None is
    Brax's default (the whole run); on a GPU give our trainer's buffer size."""
    for flag, value in (("--sac-batch-size", batch_size),
                        ("--sac-updates-per-step", grad_updates_per_step)):
        if value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
    s = dict(num_envs=num_envs, episode_length=200, batch_size=batch_size,
             grad_updates_per_step=grad_updates_per_step, learning_rate=3e-4, discounting=0.97,
             tau=0.005, reward_scaling=10.0, min_replay_size=max(4096, batch_size),
             normalize_observations=True, hidden=HIDDEN, seed=seed)
    if max_replay_size is not None:
        if max_replay_size < s["min_replay_size"] + num_envs:
            raise ValueError(f"--sac-replay-size {max_replay_size} must hold the prefill "
                             f"({s['min_replay_size']}) and one actor step ({num_envs})")
        s["max_replay_size"] = max_replay_size
    return s


DEFAULT_NUM_ENVS = {"ppo": 128, "sac": 64}
SETTINGS = {"ppo": ppo_settings, "sac": sac_settings}


def _steps_per_epoch_unit(algo: str, s: dict) -> tuple[int, int]:
    """(env steps before the first epoch, env steps of one training step / actor step)."""
    if algo == "ppo":
        return 0, s["batch_size"] * s["unroll_length"] * s["num_minibatches"]
    return -(-s["min_replay_size"] // s["num_envs"]) * s["num_envs"], s["num_envs"]


def _train(algo: str, env: UR5Reach, s: dict, num_timesteps: int, num_evals: int,
           progress_fn: Callable[[int, dict], None]) -> None:
    """One call of Brax's ``train`` with settings ``s`` and our adapter."""
    if algo == "ppo":
        from brax.training.agents.ppo import networks as ppo_networks
        from brax.training.agents.ppo import train as ppo
        kwargs = {k: v for k, v in s.items() if k not in ("policy_hidden", "value_hidden")}
        factory = functools.partial(ppo_networks.make_ppo_networks,
                                    policy_hidden_layer_sizes=s["policy_hidden"],
                                    value_hidden_layer_sizes=s["value_hidden"])
        trainer = ppo.train
    else:
        from brax.training.agents.sac import networks as sac_networks
        from brax.training.agents.sac import train as sac
        kwargs = {k: v for k, v in s.items() if k != "hidden"}
        factory = functools.partial(sac_networks.make_sac_networks,
                                    hidden_layer_sizes=s["hidden"])
        trainer = sac.train
    trainer(environment=env, num_timesteps=num_timesteps, num_evals=num_evals,
            wrap_env_fn=wrap_for_brax(env, s["num_envs"]), deterministic_eval=True,
            network_factory=factory, progress_fn=progress_fn, **kwargs)


class _OutOfTime(Exception):
    pass


def timed_run(algo: str, env: UR5Reach, keys: jax.Array, s: dict, num_timesteps: int,
              num_evals: int, deadline_s: float) -> dict:
    """Train once; the curve [[wall_s, env_steps, success_rate], ...] and totals."""
    curve: list[list[float]] = []
    start = time.perf_counter()

    def progress(step: int, metrics: dict) -> None:
        wall = time.perf_counter() - start
        curve.append([wall, int(step), metrics["eval/success_rate"]])
        print(f"[{algo}] {wall:6.1f} s  {int(step):>9,} steps  success "
              f"{100 * metrics['eval/success_rate']:5.1f}%", flush=True)
        if wall > deadline_s:
            raise _OutOfTime

    stopped = "num_timesteps"
    with held_out_evaluation(env, keys) as evaluators:
        try:
            _train(algo, env, s, num_timesteps, num_evals, progress)
        except _OutOfTime:
            stopped = "deadline"
    return {"curve": curve, "stopped": stopped, "wall_s": time.perf_counter() - start,
            "eval_times": [t for e in evaluators for t in e.eval_times]}


def calibrate(algo: str, env: UR5Reach, keys: jax.Array, s: dict) -> dict:
    """Start-up seconds (compile, prefill, first evaluation), steady env steps/s of training
    alone, and seconds of one (compiled) evaluation."""
    prefill, unit = _steps_per_epoch_unit(algo, s)
    per_epoch = unit * (2 if algo == "ppo" else 20)
    run = timed_run(algo, env, keys, s, prefill + 2 * per_epoch, 3, math.inf)
    (_, _, _), (t1, n1, _), (t2, n2, _) = run["curve"]
    return calibration(t1, t2, n2 - n1, run["eval_times"][-1])


def calibration(t1: float, t2: float, epoch_steps: int, eval_s: float) -> dict:
    """The calibration run's numbers from its second and third evaluation points (wall
    seconds ``t1``, ``t2``; ``epoch_steps`` env steps between them) and the seconds of its last
    evaluation. The epoch between the points is training plus one evaluation: with 1,000
    held-out targets on a CPU the evaluation can outlast a small calibration epoch, so the
    training rate leaves it out (counting it would plan a run several times too short)."""
    epoch_s = t2 - t1
    train_s = max(epoch_s - eval_s, 1e-3 * epoch_s)
    return {"startup_s": t1 - epoch_s, "env_steps_per_s": epoch_steps / train_s,
            "eval_s": eval_s}


def plan_timesteps(cal: dict, prefill: int, unit: int, minutes: float,
                   evals: int) -> tuple[int, int]:
    """(num_timesteps, epochs) that fit ``minutes``: start-up, then ``epochs`` (at most
    ``evals``) of whole training units, each followed by one evaluation."""
    budget = minutes * 60.0
    train_s = max(budget - cal["startup_s"] - evals * cal["eval_s"], 0.1 * budget)
    units = max(int(cal["env_steps_per_s"] * train_s) - prefill, unit) // unit
    epochs = max(1, min(evals, units))
    return prefill + (units // epochs) * epochs * unit, epochs


def run_algo(algo: str, env: UR5Reach, keys: jax.Array, s: dict, minutes: float,
             evals: int) -> dict:
    """Calibrate, size num_timesteps to ``minutes``, run, and read the thresholds."""
    print(f"[{algo}] calibrating", flush=True)
    cal = calibrate(algo, env, keys, s)
    prefill, unit = _steps_per_epoch_unit(algo, s)
    num_timesteps, epochs = plan_timesteps(cal, prefill, unit, minutes, evals)
    print(f"[{algo}] start-up {cal['startup_s']:.0f} s, {cal['env_steps_per_s']:,.0f} env "
          f"steps/s training, {cal['eval_s']:.1f} s per evaluation -> num_timesteps "
          f"{num_timesteps:,} in {epochs} epochs", flush=True)
    run = timed_run(algo, env, keys, s, num_timesteps, epochs + 1,
                    DEADLINE_FACTOR * minutes * 60.0)
    curve = run["curve"]
    thresholds = first_crossings(curve, THRESHOLDS)
    return {"algo": algo, "settings": s, "calibration": cal, "num_timesteps": num_timesteps,
            "stopped": run["stopped"], "wall_s": run["wall_s"], "eval_s": sum(run["eval_times"]),
            "env_steps": curve[-1][1], "final_success_rate": curve[-1][2],
            "thresholds": thresholds, "curve": curve}


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True)
    p.add_argument("--minutes", type=float, default=3.0, help="wall-clock budget per trainer")
    p.add_argument("--algos", nargs="+", choices=sorted(SETTINGS), default=["ppo", "sac"])
    p.add_argument("--num-envs", type=int, default=None,
                   help=f"parallel envs for every trainer (default {DEFAULT_NUM_ENVS})")
    p.add_argument("--evals", type=int, default=10, help="held-out evaluations after start")
    p.add_argument("--eval-targets", type=int, default=100)
    p.add_argument("--eval-seed", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0,
                   help="seed of every trainer (networks, exploration, training targets)")
    p.add_argument("--sac-batch-size", type=int, default=256,
                   help="SAC's minibatch (on a GPU: our preset's 4096)")
    p.add_argument("--sac-updates-per-step", type=int, default=8,
                   help="SAC's gradient updates per actor step of num_envs transitions")
    p.add_argument("--sac-replay-size", type=int, default=None,
                   help="SAC's replay capacity (default Brax's: the whole run)")
    args = p.parse_args(argv)
    own_flags = {"sac": dict(batch_size=args.sac_batch_size,
                             grad_updates_per_step=args.sac_updates_per_step,
                             max_replay_size=args.sac_replay_size)}
    try:  # every trainer's settings before any trains: a bad flag costs no run
        settings = [(algo, SETTINGS[algo](args.num_envs or DEFAULT_NUM_ENVS[algo], args.seed,
                                          **own_flags.get(algo, {}))) for algo in args.algos]
    except ValueError as e:
        p.error(str(e))
    _brax_compat.install()
    env = make_env()
    keys = target_set_keys(args.eval_seed, args.eval_targets)
    results = [run_algo(algo, env, keys, s, args.minutes, args.evals) for algo, s in settings]
    document = {"benchmark": "peers", "schema_version": 1,
                "timestamp": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "device": device_info(),
                "versions": versions(PEER_PACKAGES),
                "minutes": args.minutes,
                "eval_targets": args.eval_targets, "eval_seed": args.eval_seed,
                "results": results}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(clean_json(document), indent=2))
    print(render_peers(document))


if __name__ == "__main__":
    main(sys.argv[1:])
