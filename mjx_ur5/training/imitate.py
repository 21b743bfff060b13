"""Imitation of the via-pose planner by DAgger (Ross et al. 2011): ``--teacher via``.

In a scene whose obstacles change every episode, reinforcement learning on the CPU does not
find the detours in 15 minutes, while a planner that sees the boxes does
(``baselines.via``). This run teaches the actor network to act as that planner does, from
the observation alone:

  round 0:  the planner drives every env for one episode each; each step's observation and
            the planner's command (its absolute action) go into the data set;
  round r:  each env is driven by the planner with probability beta_r (0.5 - 0.1 r, down to
            0) and by the network otherwise, and every step is labelled with what the
            planner commands there (its plan from the episode's start, advanced as the servo
            targets pass the via), so the network learns to recover from its own mistakes;
  each round: ``imitation_updates`` Adam steps (``actor_lr``) on minibatches of
            ``batch_size`` drawn from all the data so far, minimising the squared error
            between the network's action and the label; with ``imitation_starts`` S,
            each round also adds S episode starts, reset and labelled but not run;
  with ``imitation_replans`` K, every ``REPLAN_EVERY`` steps up to K episodes whose
            plan no longer holds from where the arm was taken (off the plan's path by the
            network, or held by the safety shield) are re-planned from there, and their
            later steps labelled with the new plan (``ViaPlanner.replan``).

The observation normaliser takes round 0's statistics. The network, the normaliser and the
checkpoint are those of DDPG's actor, so ``eval.py``, the benchmarks and ``export.py`` read
the result as they read any run; its env steps are the episodes' steps, every round's.
After every round the policy is evaluated on the held-out targets and a checkpoint saved;
with ``time_limit_minutes`` the run stops before a round that would, at the last round's
pace, end past the limit; SIGINT and SIGTERM stop it after the round in progress.
An imitation run does not resume: its data set is not saved.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.envs.base import Env

from mjx_ur5.baselines.via import ViaPlanner, replan_blocked
from mjx_ur5.checkpoints import Checkpointer, CheckpointError
from mjx_ur5.config import RunConfig
from mjx_ur5.env.reach import make_env
from mjx_ur5.evaluation.rollout import held_out_evaluator
from mjx_ur5.learner.agent import init_learner, policy_action
from mjx_ur5.learner.normalizer import Normalizer
from mjx_ur5.training.loop import joint_limit_violations
from mjx_ur5.training.records import MetricsLog

REPLAN_EVERY = 5   # steps between two checks of the plans (``imitation_replans``)


class ImitationError(ValueError):
    """A ``--teacher`` run that cannot start (e.g. a scene without obstacles)."""


@dataclasses.dataclass
class ImitationResult:
    """What an imitation run leaves: its last checkpoint and the numbers of ``TrainResult``."""

    checkpoint: Path
    env_steps: int
    summary: dict            # the last held-out evaluation (``summarize``)
    wall_seconds: float
    compile_seconds: float   # compiling the collection, the fit and the evaluation
    limit_violations: int
    limit_stops: int
    stopped_by: str
    policy: dict             # the last round's {"actor_params", "normalizer"}
    head: ImitationHead      # the network fitted: ``head.act(params, normalizer, obs)``


@dataclasses.dataclass(frozen=True)
class ImitationHead:
    """The network an imitation run fits and how: ``init(key) -> params``; ``act(params,
    normalizer, obs (B, obs)) -> actions (B, n)``; ``label_of(state) -> (label, command)``
    for one env's state (what the step is labelled with and the action that label stands
    for); ``loss_fn(params, normalizer, obs, labels) -> scalar``; ``label_shape`` and
    ``label_dtype`` of one label. ``start_label_of(state) -> label``, where given, labels the
    labelled starts (``imitation_starts``) from the env's own reset, without the planner's
    plan: a head whose labels do not read the plan saves planning starts that are never run.
    ``actor_head`` is what ``--teacher`` runs fit."""

    init: Callable
    act: Callable
    label_of: Callable
    loss_fn: Callable
    label_shape: tuple[int, ...]
    label_dtype: type = np.float32
    start_label_of: Callable | None = None


def actor_head(cfg: RunConfig, teacher: ViaPlanner) -> ImitationHead:
    """DDPG's actor (so the checkpoint reads as any run's), fitted by squared error to the
    planner's commands."""
    env = teacher.env
    n, obs_size = env.action_size, env.observation_size

    def act(params, normalizer, obs):
        return policy_action(cfg.learner, params, normalizer.apply(obs), n)

    def label_of(state):
        command = teacher.command(state)
        return command, command

    def loss_fn(params, normalizer, obs, label):
        return jnp.square(act(params, normalizer, obs) - label).sum(-1).mean()

    return ImitationHead(
        init=lambda key: init_learner(key, cfg.learner, obs_size, n).actor_params,
        act=act, label_of=label_of, loss_fn=loss_fn, label_shape=(n,))


def beta(round_index: int) -> float:
    """Share of the envs the planner drives in round ``round_index`` (module doc)."""
    return 1.0 if round_index == 0 else max(0.0, 0.5 - 0.1 * round_index)


def make_collect(teacher: ViaPlanner, cfg: RunConfig, head: ImitationHead | None = None):
    """Jit'd ``(actor_params, normalizer, key, beta) -> (obs, labels, alive, counts)`` of
    one round: num_envs episodes of episode_length steps, each env driven by the planner
    (probability beta) or the network (``head``, by default ``actor_head``); obs (T * B +
    S, obs), labels (T * B + S, *label_shape), alive (T * B + S,) 1 where the episode was
    still running; the last S = ``imitation_starts`` rows are the first states of episodes
    that are reset and labelled but not run. counts: the round's successes, collisions,
    hard-stop activations, joint-limit violations and re-plans (``imitation_replans``)."""
    env = teacher.env
    n_envs, length = cfg.train.num_envs, env.cfg.episode_length
    starts, replans = cfg.train.imitation_starts, cfg.train.imitation_replans
    head = head or actor_head(cfg, teacher)

    def collect(actor_params, normalizer, key, share):
        k_reset, k_mix, k_starts = jax.random.split(key, 3)
        state = jax.vmap(teacher.reset)(jax.random.split(k_reset, n_envs))
        by_planner = jax.random.uniform(k_mix, (n_envs,)) < share

        def body(carry, t):
            state, alive = carry
            label, command = jax.vmap(head.label_of)(state)
            # Where the planner drives every env (round 0) the network is not run.
            own = jax.lax.cond(share < 1.0,
                               lambda: head.act(actor_params, normalizer, state.obs),
                               lambda: jnp.zeros((n_envs, env.action_size), state.obs.dtype))
            new = jax.vmap(teacher.step)(state, jnp.where(by_planner[:, None], command, own))
            keep = alive > 0
            # An ended episode stays as it ended (its steps no longer count).
            state_next = jax.tree.map(
                lambda a, b: jnp.where(keep.reshape(keep.shape + (1,) * (a.ndim - 1)), a, b),
                new, state)
            counts = {"successes": new.metrics["success"], "collisions": new.metrics["collision"],
                      "limit_stops": new.metrics["limit_stops"],
                      "limit_violations": joint_limit_violations(env, new.obs)}
            counts = {k: (v * alive).sum() for k, v in counts.items()}
            live = alive * (1.0 - new.done)
            if replans:   # a check costs about half an env step: every REPLAN_EVERY
                state_next, counts["replans"] = replan_blocked(
                    teacher, state_next, live, replans, t % REPLAN_EVERY == 0)
            return (state_next, live), (state.obs, label, alive, counts)

        _, (obs, label, alive, counts) = jax.lax.scan(
            body, (state, jnp.ones(n_envs)), jnp.arange(length))
        obs, label = obs.reshape(-1, obs.shape[-1]), label.reshape(-1, *label.shape[2:])
        alive = alive.reshape(-1)
        if starts:   # labelled first states of episodes that are not run
            keys = jax.random.split(k_starts, starts)
            if head.start_label_of is None:
                first = jax.vmap(teacher.reset)(keys)
                first_label = jax.vmap(head.label_of)(first)[0]
            else:    # the planner's reset is the env's plus a plan these labels do not read
                first = jax.vmap(env.reset)(keys)
                first_label = jax.vmap(head.start_label_of)(first)
            obs = jnp.concatenate([obs, first.obs])
            label = jnp.concatenate([label, first_label])
            alive = jnp.concatenate([alive, jnp.ones(starts)])
        return obs, label, alive, {k: v.sum() for k, v in counts.items()}

    return jax.jit(collect)


def make_fit(cfg: RunConfig, optimizer: optax.GradientTransformation, loss_fn: Callable):
    """Jit'd ``(actor_params, opt_state, normalizer, obs, labels, count, key) -> (actor_params,
    opt_state, loss)``: ``imitation_updates`` steps of ``loss_fn(params, normalizer, obs,
    labels)`` (``ImitationHead.loss_fn``) on minibatches drawn uniformly from the first
    ``count`` rows of the fixed-size data arrays."""
    tc = cfg.train

    def fit(params, opt_state, normalizer, obs, labels, count, key):
        def update(carry, k):
            params, opt_state = carry
            rows = jax.random.randint(k, (tc.batch_size,), 0, count)
            loss, grads = jax.value_and_grad(loss_fn)(params, normalizer, obs[rows],
                                                      labels[rows])
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(
            update, (params, opt_state), jax.random.split(key, tc.imitation_updates))
        return params, opt_state, losses[-max(1, tc.imitation_updates // 10):].mean()

    return jax.jit(fit)


def teacher_of(cfg: RunConfig, env: Env | None = None) -> ViaPlanner:
    """The via-pose planner that ``imitate`` learns from under ``cfg`` (on ``env``, or on
    ``make_env(cfg.env)``); raises ``ImitationError`` where the env's action mode or
    residual range is one the planner cannot command."""
    tc = cfg.train
    try:
        return ViaPlanner(env if env is not None else make_env(cfg.env), num_via=tc.teacher_vias,
                          seed=tc.seed, clearance_weight=tc.teacher_clearance_weight)
    except ValueError as err:
        raise ImitationError(f"--teacher via: {err}") from err


def imitate(cfg: RunConfig, run_dir: Path,
            should_stop: Callable[[], str | None] = lambda: None,
            log: Callable[[str], None] = print,
            make_head: Callable[[RunConfig, ViaPlanner], ImitationHead] = actor_head
            ) -> ImitationResult:
    """Run DAgger per ``cfg`` (``train.teacher`` 'via') into the new ``run_dir``.

    ``should_stop()`` names a signal that asks the run to stop after the round (None: go
    on); ``make_head`` the network, how it acts and its loss (checkpoints of another head
    than ``actor_head`` are not runs that ``eval.py`` reads). Each round's held-out
    evaluation runs ``head.act``, as training runs evaluate DDPG's actor.
    """
    tc = cfg.train
    env = make_env(cfg.env)
    if not env.has_obstacles:
        raise ImitationError(f"--teacher via imitates a planner among obstacles; the scene "
                         f"{cfg.env.scene!r} has none (use an obstacle scene, e.g. "
                         "--scene clutter.xml)")
    teacher = teacher_of(cfg, env)
    head = make_head(cfg, teacher)
    obs_size = env.observation_size
    capacity = tc.imitation_rounds * (tc.num_envs * env.cfg.episode_length +
                                      tc.imitation_starts)
    key, k_init = jax.random.split(jax.random.PRNGKey(tc.seed))
    params = head.init(k_init)
    optimizer = optax.adam(cfg.learner.actor_lr)
    opt_state = optimizer.init(params)
    normalizer = Normalizer.create(obs_size, tc.normalize_observations)
    # Fixed-size arrays, filled from the front: every round's fit has the same shapes.
    data_obs = np.zeros((capacity, obs_size), np.float32)
    data_label = np.zeros((capacity, *head.label_shape), head.label_dtype)
    count = env_steps = 0   # rows of data; steps of the episodes run
    totals = {"limit_violations": 0, "limit_stops": 0}

    t0 = time.time()
    collect = make_collect(teacher, cfg, head).lower(params, normalizer, key, 1.0).compile()
    fit = make_fit(cfg, optimizer, head.loss_fn).lower(params, opt_state, normalizer, data_obs,
                                           data_label, 1, key).compile()
    evaluator = held_out_evaluator(env, head.act, tc.eval_seed, tc.num_eval_targets).lower(
        params, normalizer).compile()
    compile_seconds = time.time() - t0
    log(f"compiled the round's collection, fit and evaluation in {compile_seconds:.1f} s "
        f"({jax.default_backend()}, {tc.num_envs} episodes and {tc.imitation_updates} "
        f"updates of {tc.batch_size} per round)")
    checkpointer = Checkpointer(run_dir, tc.keep_checkpoints)
    metrics_log = MetricsLog(run_dir)
    deadline = t0 + 60.0 * tc.time_limit_minutes if tc.time_limit_minutes else None
    summary, step_dir, stopped_by = {}, None, "budget"
    try:
        for r in range(tc.imitation_rounds):
            round_start = time.time()
            key, k_collect, k_fit = jax.random.split(key, 3)
            share = beta(r)
            obs, label, alive, counts = jax.device_get(
                collect(params, normalizer, k_collect, share))
            keep = alive > 0
            obs, label = obs[keep], label[keep]
            if r == 0:
                normalizer = normalizer.update(jnp.asarray(obs))
            data_obs[count:count + len(obs)] = obs
            data_label[count:count + len(obs)] = label
            count += len(obs)
            env_steps += len(obs) - tc.imitation_starts
            for name in totals:
                totals[name] += int(counts[name])
            params, opt_state, loss = fit(params, opt_state, normalizer, jnp.asarray(data_obs),
                                          jnp.asarray(data_label), count, k_fit)
            if not np.isfinite(float(loss)):
                raise FloatingPointError(f"the imitation loss became {float(loss)} in "
                                         f"round {r}")
            summary = {k: float(v) for k, v in
                       jax.device_get(evaluator(params, normalizer)).items()}
            wall = time.time() - t0
            episodes = tc.num_envs
            metrics_log.write({
                "env_steps": env_steps, "updates": (r + 1) * tc.imitation_updates,
                "wall_seconds": wall, "episodes": episodes, "actor_loss": float(loss),
                "train_success_rate": float(counts["successes"]) / episodes,
                "train_collision_rate": float(counts["collisions"]) / episodes,
                "limit_stops": int(counts["limit_stops"]),
                "limit_violations": int(counts["limit_violations"]),
                "replans": int(counts.get("replans", 0)),
                **{f"eval_{k}": v for k, v in summary.items()}})
            log(f"round {r}: planner drives {100 * share:.0f}% of {episodes} episodes, "
                f"{len(obs) - tc.imitation_starts:,} steps (data {count:,}), their success "
                f"{100 * float(counts['successes']) / episodes:.1f}%"
                + (f", {int(counts['replans'])} re-plans" if "replans" in counts else "")
                + f", loss {float(loss):.4f} | "
                f"held-out success {100 * summary['success_rate']:.1f}%, collisions "
                f"{100 * summary.get('collision_rate', 0.0):.1f}% | {wall:.0f} s")
            checkpointer.save(env_steps, {"actor_params": params, "opt_state": opt_state,
                                      "normalizer": normalizer},
                              {"actor_params": params, "normalizer": normalizer}, cfg)
            checkpointer.annotate(env_steps, {"wall_seconds": wall})
            step_dir = checkpointer.directory / str(env_steps)
            if should_stop():
                stopped_by = should_stop()
                break
            # A round takes about as long as the last one: stop before one that would end
            # past the limit, not after it.
            round_seconds = time.time() - round_start
            if deadline is not None and r + 1 < tc.imitation_rounds and \
                    time.time() + round_seconds > deadline:
                stopped_by = "time_limit"
                log(f"stopped at the time limit of {tc.time_limit_minutes:g} min after "
                    f"round {r}")
                break
    finally:
        checkpointer.close()
        metrics_log.close()
    if step_dir is None:
        raise CheckpointError("the imitation run saved no checkpoint")
    return ImitationResult(checkpoint=step_dir, env_steps=env_steps, summary=summary,
                           wall_seconds=time.time() - t0, compile_seconds=compile_seconds,
                           stopped_by=stopped_by,
                           policy={"actor_params": params, "normalizer": normalizer},
                           head=head, **totals)
