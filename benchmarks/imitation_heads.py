"""Which network imitates the via-pose planner better: a regression of its command or a
choice among its candidate paths.

    python benchmarks/imitation_heads.py --json benchmarks/results/imitation_heads_<date>.json \
        [--scene clutter.xml] [--heads actor choice] [--rounds 12] [--num-envs 256] \
        [--updates 2000] [--starts 0] [--observe-clearance] [--observe-goal-pose] \
        [--num-targets 1000] [--shield 0 0.01] [--threshold 0.03]

The heads are trained by the same DAgger rounds (``training.imitate``, the settings of
``train.py --teacher via --action-mode residual``) on the same scene, one after the other
in this process:

- ``actor``: DDPG's actor (tanh outputs), fitted by squared error to the planner's command,
  as ``train.py --teacher via`` does;
- ``choice``: the same hidden layers with one logit per candidate of the planner (the direct
  move and its ``NUM_VIA`` via offsets), fitted by cross-entropy to the index of the
  candidate the planner commands (0 once the via is passed); it acts by commanding the
  offset of its most likely candidate. A regression of a choice between paths that part
  round an obstacle on different sides averages them; a choice cannot;
- ``clearance`` (asked for by name): the same hidden layers with one output per candidate,
  fitted by squared error to the least clearance the planner's check finds along it
  (``ViaPlanner.candidates``); it acts by the planner's own rule on its predictions, the
  quickest candidate predicted at least ``--threshold`` clear. Where the choice head learns
  which candidate the planner picks, this one learns what the pick rests on: 65 clearances
  per labelled state, not one index.

Each run's last policy is then judged as ``benchmarks/obstacles.py`` judges a policy
(``actor_row``: ``evaluate`` on ``valid_target_set_keys(env, --seed, --num-targets)`` with
the dense C MuJoCo re-check; time per query from the batch-1 action latency), once per
``--shield`` margin: 0 in its own env, a margin behind the safety shield (``env.shield``),
whose batch-1 latency the time per query then includes.

Output: {"benchmark": "imitation_heads", "device", "date", "versions", "scene", "settings",
"runs": [{"head", "threshold" (null but for the clearance head), "shield_margin",
"success_rate", "pose_success_rate", "collision_rate", "recheck_contact_rate",
"seconds_per_query", "train_seconds", "env_steps", "rounds",
"curve": [[wall_s, env_steps, eval_success_rate], ...], ...}]}.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import json
import sys
import tempfile
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

import mjx_ur5  # noqa: E402,F401  (sets the XLA flags before JAX starts)
from benchmarks.obstacles import actor_row, shield_margins  # noqa: E402
from benchmarks.provenance import TRAINING_PACKAGES, device_info, versions  # noqa: E402
from mjx_ur5.baselines.via import ViaPlanner  # noqa: E402
from mjx_ur5.cli import build_parser, config_from_args  # noqa: E402
from mjx_ur5.config import RunConfig  # noqa: E402
from mjx_ur5.env import make_env  # noqa: E402
from mjx_ur5.training.imitate import (  # noqa: E402
    ImitationError,
    ImitationHead,
    actor_head,
    imitate,
    teacher_of,
)

HEADS = ("actor", "choice", "clearance")


class ChoiceNet(nn.Module):
    """An MLP with one output per candidate path (a logit, or a predicted clearance)."""

    hidden: tuple[int, ...]
    choices: int

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        x = obs
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.choices)(x)


def choice_head(cfg: RunConfig, teacher: ViaPlanner) -> ImitationHead:
    """One logit per candidate of ``teacher`` (module doc); 'residual' action mode only,
    where candidate k's command is its fixed offset from the goal."""
    if cfg.env.action_mode != "residual":
        raise ImitationError("the choice head commands offsets from the goal: it needs "
                             f"--action-mode residual, not {cfg.env.action_mode!r}")
    n = teacher.action_size
    # Candidate 0: the goal itself (residual 0); k: offset k - 1 (the env clips the target
    # to the allowable ranges, as the planner's clipped via).
    table = jnp.concatenate([jnp.zeros((1, n)), teacher.offsets / cfg.env.residual_range])
    net = ChoiceNet(tuple(cfg.learner.actor_hidden), table.shape[0])

    def act(params, normalizer, obs):
        return table[jnp.argmax(net.apply(params, normalizer.apply(obs)), axis=-1)]

    def label_of(state):
        index = jnp.where(state.info["via_passed"] > 0, 0, state.info["via_index"])
        return index.astype(jnp.int32), teacher.command(state)

    def loss_fn(params, normalizer, obs, label):
        logits = net.apply(params, normalizer.apply(obs))
        return optax.softmax_cross_entropy_with_integer_labels(logits, label).mean()

    return ImitationHead(
        init=lambda key: net.init(key, jnp.zeros((1, teacher.observation_size))),
        act=act, label_of=label_of, loss_fn=loss_fn, label_shape=(), label_dtype=np.int32)


CLEARANCE_CAP = 0.1   # m: clearances are learned up to this; past it a path is simply clear


def candidate_times(to_goal: jax.Array, offsets: jax.Array) -> jax.Array:
    """Time (..., N), rad, of each candidate path from the arm: the largest joint move to its
    via (``to_goal`` (..., n), the goal's pose less the joint angles, plus its offset
    (N, n)) and then to the goal (the offset), as ``ViaPlanner.candidates`` times them from
    the servo targets, before the via's clip to the allowable ranges."""
    return jnp.abs(to_goal[..., None, :] + offsets).max(-1) + jnp.abs(offsets).max(-1)


def choose(clearance: jax.Array, time: jax.Array,
           threshold: float | jax.Array) -> jax.Array:
    """Index (...,) of the quickest candidate whose ``clearance`` (..., N) is at least
    ``threshold``, or where none is, of the clearest."""
    clear = clearance >= threshold
    return jnp.where(clear.any(-1), jnp.argmin(jnp.where(clear, time, jnp.inf), -1),
                     jnp.argmax(clearance, -1))


def clearance_network(cfg: RunConfig, teacher: ViaPlanner):
    """``(net, predict, act)`` of the path-clearance head: ``net`` gives one output per
    candidate path of ``teacher`` (the direct move first, then its via offsets);
    ``predict(params, normalizer, obs)`` is the predicted clearance (B, N), m, and each
    candidate's time (B, N), rad; ``act(params, normalizer, obs, threshold)`` commands the
    candidate ``choose`` picks, with the acting threshold an input, so that one compiled
    rollout serves every threshold. Raises ``ImitationError`` unless the action mode is
    'residual' and the goal pose is observed (see ``path_clearance_head``)."""
    if cfg.env.action_mode != "residual" or not cfg.env.observe_goal_pose:
        raise ImitationError("the path-clearance head commands offsets from the goal and "
                             "times them from the goal's pose: it needs --action-mode "
                             "residual and --observe-goal-pose")
    n = teacher.action_size
    offsets = jnp.concatenate([jnp.zeros((1, n)), teacher.offsets])     # (N, n), direct first
    goal_pose = teacher.env.goal_pose_slice
    table = offsets / cfg.env.residual_range
    net = ChoiceNet(tuple(cfg.learner.actor_hidden), offsets.shape[0])

    def predict(params, normalizer, obs):
        clearance = CLEARANCE_CAP * net.apply(params, normalizer.apply(obs))
        return clearance, candidate_times(obs[..., goal_pose], offsets)

    def act(params, normalizer, obs, threshold):
        return table[choose(*predict(params, normalizer, obs), threshold)]

    return net, predict, act


def path_clearance_head(cfg: RunConfig, teacher: ViaPlanner,
                        threshold: float = 0.03) -> ImitationHead:
    """A network that predicts, for each candidate path of ``teacher``, the least clearance
    the planner's check finds along it from the state's servo targets (capped at
    ``CLEARANCE_CAP``), one output each, as ``choice_head``'s layers give one logit each;
    fitted by squared error to the planner's checks (``ViaPlanner.candidates``) at every
    labelled state. It acts as the planner does, on its own predictions: the quickest
    candidate predicted at least ``threshold`` clear, or where none is, the one predicted
    clearest, and commands that candidate's offset. Needs the 'residual' action mode and
    ``observe_goal_pose`` (the goal pose's move from the arm, the observation's last n
    values, gives each candidate's time); raises ``ImitationError`` otherwise."""
    net, predict, act_at = clearance_network(cfg, teacher)

    def act(params, normalizer, obs):
        return act_at(params, normalizer, obs, threshold)

    def start_label_of(state):   # reads no plan: a state of the env's own reset will do
        _, clearance, _ = teacher.candidates(state)
        return jnp.clip(clearance, -CLEARANCE_CAP, CLEARANCE_CAP) / CLEARANCE_CAP

    def label_of(state):
        return start_label_of(state), teacher.command(state)

    def loss_fn(params, normalizer, obs, label):
        clearance, _ = predict(params, normalizer, obs)
        return jnp.square(clearance / CLEARANCE_CAP - label).mean()

    return ImitationHead(init=lambda key: net.init(key, jnp.zeros((1, teacher.observation_size))),
                         act=act, label_of=label_of, loss_fn=loss_fn,
                         label_shape=(net.choices,), start_label_of=start_label_of)


MAKE_HEAD = {"actor": actor_head, "choice": choice_head, "clearance": path_clearance_head}


def train_argv(args) -> list[str]:
    argv = ["--scene", args.scene, "--action-mode", "residual", "--teacher", "via",
            "--num-envs", str(args.num_envs), "--imitation-rounds", str(args.rounds),
            "--imitation-updates", str(args.updates), "--imitation-starts", str(args.starts),
            "--batch-size", str(args.batch_size),
            "--actor-hidden", *map(str, args.hidden), "--seed", str(args.train_seed),
            "--no-progress"]
    if args.observe_clearance:
        argv.append("--observe-clearance")
    if args.observe_goal_pose:
        argv.append("--observe-goal-pose")
    if args.num_eval_targets:
        argv += ["--num-eval-targets", str(args.num_eval_targets)]
    if args.episode_length:
        argv += ["--episode-length", str(args.episode_length)]
    return argv


def head_act(head: ImitationHead):
    """``head``'s deterministic policy as ``evaluate`` calls it: (policy, obs) -> actions."""
    return lambda policy, obs: head.act(policy["actor_params"], policy["normalizer"], obs)


def run_head(name: str, cfg: RunConfig, seed: int, num_targets: int,
             shields: tuple[float, ...] = (0.0,),
             thresholds: tuple[float, ...] = (0.03,)) -> list[dict]:
    """Train head ``name`` per ``cfg`` (in a scratch run directory) and judge its policy once
    per margin of ``shields`` (0: its own env, no shield) and, for the path-clearance head,
    per acting ``thresholds`` (the first is the one its rounds are evaluated with): one row
    each, sharing the run."""
    if name == "clearance":
        def make_head(c, teacher):
            return path_clearance_head(c, teacher, thresholds[0])
    else:
        make_head = MAKE_HEAD[name]
    with tempfile.TemporaryDirectory() as scratch:
        run_dir = Path(scratch) / name
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train,
                                                                 run_dir=str(run_dir)))
        result = imitate(cfg, run_dir, log=lambda line: print(f"[{name}] {line}", flush=True),
                         make_head=make_head)
        with (run_dir / "metrics.csv").open() as f:
            curve = [[float(r["wall_seconds"]), int(r["env_steps"]),
                      float(r["eval_success_rate"])] for r in csv.DictReader(f)]

    if name == "clearance":   # the one network, acting at each threshold
        _, _, act_at = clearance_network(cfg, teacher_of(cfg))   # imitate's own teacher

        def act(policy, obs):   # the threshold travels in the policy: one compile for all
            return act_at(policy["actor_params"], policy["normalizer"], obs,
                          policy["threshold"])

        policies = {t: {**result.policy, "threshold": jnp.float32(t)} for t in thresholds}
    else:
        act, policies = head_act(result.head), {None: result.policy}
    run = {"train_seconds": result.wall_seconds, "compile_seconds": result.compile_seconds,
           "env_steps": result.env_steps, "rounds": len(curve),
           "stopped_by": result.stopped_by, "curve": curve}
    # The shield picks servo targets, so it filters the head's residual commands exactly
    # as it does the actor's (mjx_ur5/env/shield.py).
    # One env per margin: the evaluator's compiled rollout is keyed on the env's identity.
    envs = {margin: make_env(cfg.env.replace(shield_margin=margin)) for margin in shields}
    return [{"head": name, "threshold": t,
             **actor_row(envs[margin], act, policy, seed, num_targets), **run}
            for t, policy in policies.items() for margin in shields]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path, required=True, help="where to write the results")
    p.add_argument("--scene", default="clutter.xml", help="obstacle scene under scenes/")
    p.add_argument("--heads", nargs="+", choices=HEADS, default=["actor", "choice"],
                   help="the networks to train, in turn")
    p.add_argument("--rounds", type=int, default=12, help="DAgger rounds per head")
    p.add_argument("--num-envs", type=int, default=256, help="episodes per round")
    p.add_argument("--updates", type=int, default=2000, help="Adam steps per round")
    p.add_argument("--starts", type=int, default=0,
                   help="episode starts per round labelled but not run (--imitation-starts)")
    p.add_argument("--batch-size", type=int, default=1024, help="minibatch of each step")
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256, 256],
                   help="hidden layer widths of both heads")
    p.add_argument("--observe-clearance", action=argparse.BooleanOptionalAction,
                   default=False, help="train and judge with --observe-clearance")
    p.add_argument("--observe-goal-pose", action=argparse.BooleanOptionalAction,
                   default=False, help="train and judge with --observe-goal-pose")
    p.add_argument("--train-seed", type=int, default=0, help="seed of the training runs")
    p.add_argument("--num-eval-targets", type=int, default=0,
                   help="held-out targets of each round's evaluation (0: the preset's)")
    p.add_argument("--episode-length", type=int, default=0,
                   help="steps per episode (0: the env's default)")
    p.add_argument("--seed", type=int, default=0, help="held-out set of the final judgement")
    p.add_argument("--num-targets", type=int, default=1000,
                   help="held-out targets of the final judgement")
    p.add_argument("--shield", type=float, nargs="+", default=[0.0], metavar="MARGIN",
                   help="judge each head's final policy behind the safety shield keeping "
                        "each MARGIN m of clearance (0: without the shield), a row each")
    p.add_argument("--threshold", type=float, nargs="+", default=[0.03], metavar="M",
                   help="the path-clearance head acts on the quickest candidate predicted "
                        "at least M m clear; a row per M (the first also in training)")
    args = p.parse_args(argv)
    margins = shield_margins(p, args.shield)
    thresholds = list(dict.fromkeys(args.threshold))
    parser = build_parser("imitation heads", jax.default_backend())
    try:
        cfg = config_from_args(parser.parse_args(train_argv(args)), jax.default_backend())
    except ValueError as err:
        p.error(str(err))
    document = {"benchmark": "imitation_heads", "device": device_info(),
                "date": datetime.date.today().isoformat(),
                "versions": versions(TRAINING_PACKAGES), "scene": args.scene,
                "settings": {"train_argv": train_argv(args), "seed": args.seed,
                             "num_targets": args.num_targets, "shield": margins,
                             "threshold": thresholds},
                "runs": []}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    for name in args.heads:
        try:
            rows = run_head(name, cfg, args.seed, args.num_targets, tuple(margins),
                            tuple(thresholds))
        except ImitationError as err:   # raised before any training: no obstacles, or a
            # head the settings do not serve (the clearance head without the goal pose)
            p.error(str(err))
        document["runs"] += rows
        args.json.write_text(json.dumps(document, indent=1))   # after each head
        for row in rows:
            behind = f" behind a {row['shield_margin']:g}-m shield" if row["shield_margin"] \
                else ""
            if row["threshold"] is not None:
                behind = f" at {row['threshold']:g} m" + behind
            print(f"{name}{behind}: success {100 * row['success_rate']:.1f}%, collisions "
                  f"{100 * row['collision_rate']:.1f}%, touching "
                  f"{100 * row['recheck_contact_rate']:.1f}% of {args.num_targets} held-out "
                  f"episodes after {row['train_seconds']:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
