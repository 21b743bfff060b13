"""Training configuration, backend-dependent defaults, and the full run configuration.

``RunConfig`` (env + learner + train) is what a checkpoint saves and what training,
checkpoints and evaluation all read, so it sits below all three.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np

from mjx_ur5.env.config import EnvConfig
from mjx_ur5.learner.agent import LearnerConfig

CONFIG_KIND = "mjx_ur5.run_config"
TEACHERS = ("", "via")  # TrainConfig.teacher
CONFIG_VERSION = 2
# Env settings added in version 2, with the values that rebuild a version-1 run's env as it
# trained (success on arrival alone, the paper's r_o).
V1_ENV = {"success_rule": "arrive", "orientation_penalty": 0.0}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """How long and how the learner trains; env steps count single-environment steps."""

    seed: int = 0
    """Seed of networks, exploration and training targets."""
    num_envs: int = 64
    """Environments stepped in parallel."""
    total_env_steps: int = 2_000_000
    """Training budget in single-environment control steps."""
    steps_per_iteration: int = 16
    """Batched env steps per jit'd training iteration (K)."""
    updates_per_step: float = 1.0
    """Gradient updates per batched env step; an iteration does round(K * this) updates."""
    batch_size: int = 256
    """Minibatch size of each gradient update."""
    buffer_size: int = 1_000_000
    """Replay buffer capacity, in transitions."""
    learning_starts: int = 10_000
    """Env steps of uniform random actions before the policy acts and updates begin."""
    exploration_noise: float = 0.1
    """Std of the Gaussian noise added to the policy's actions while training."""
    exploration_noise_max: float = 0.0
    """If above ``exploration_noise``: env i explores with a std spread evenly from
    ``exploration_noise`` (env 0) to this (the last env), so some envs explore widely while
    others act almost greedily. 0: every env uses ``exploration_noise``."""
    policy_average: float = 0.0
    """If > 0: the evaluated and saved policy is an exponential moving average of the actor's
    parameters, moved this fraction towards the online actor after every iteration (the
    online actor still acts and learns); it damps the swings of the final DDPG iterate.
    Being per iteration, it averages over about num_envs x steps_per_iteration / rate env
    steps. 0: the online actor itself."""
    normalize_observations: bool = True
    """Standardise observations with running statistics (kept in the checkpoint)."""
    eval_every: int = 200_000
    """Evaluate on the held-out targets every this many env steps (and at the end)."""
    num_eval_targets: int = 100
    """Size of the held-out target set used during training."""
    eval_seed: int = 1000
    """Seed of the held-out target set (eval.py and the OMPL sweep use the same function)."""
    eval_inline: bool = False
    """Evaluate inside the training iteration: the held-out episodes step in the same batched
    env step as the training envs, with a snapshot of the policy, so that no separate
    evaluator program is compiled. An evaluation starts every ``eval_every`` env steps, or
    when the running one ends if that is later, and the run ends with one of its final
    policy. One device only (``devices`` 0 finding more stops the run)."""
    checkpoint_every: int = 500_000
    """Save a checkpoint every this many env steps (and at the end)."""
    keep_checkpoints: int = 3
    """Checkpoints kept on disk."""
    time_limit_minutes: float = 0.0
    """Stop (with a final evaluation and checkpoint) after this much wall-clock; 0: no limit."""
    run_dir: str = ""
    """Run directory; empty means runs/<algo>-<time>."""
    resume: bool = False
    """Continue the run in ``run_dir`` from its latest checkpoint."""
    progress: bool = True
    """Show a progress bar."""
    reset_slots: int = 0
    """Envs reset at a time (``AutoResetVmap``): a step resets only the envs whose episodes
    ended, this many per round, instead of computing a reset for every env and selecting.
    Same states either way, only the cost differs. 0: one in eight of each device's envs in
    obstacle scenes, whose resets check candidate poses for collisions, and every env at once
    in free space, whose resets are cheap."""
    teacher: str = ""
    """'': reinforcement learning with the learner's algo. 'via': imitate the via-pose
    planner (mjx_ur5/baselines/via.py) by DAgger instead, in obstacle scenes: each round runs
    num_envs episodes, driven by the planner or the network, labels every step with the
    planner's command and fits the actor to all labels so far."""
    imitation_rounds: int = 12
    """--teacher via: DAgger rounds (collect, then fit), each ending with an evaluation and a
    checkpoint."""
    imitation_updates: int = 2000
    """--teacher via: Adam steps of batch_size per round."""
    imitation_starts: int = 0
    """--teacher via: episode starts per round that are reset and labelled with the
    planner's first command but not run, on top of the num_envs episodes: more examples
    of the choice that decides a detour, at the cost of a reset and a plan each."""
    imitation_replans: int = 0
    """--teacher via: episodes re-planned at most per check of the plans (every few steps,
    ``training.imitate.REPLAN_EVERY``), among those whose plan no longer holds from where
    their driver took the arm (``ViaPlanner.blocked``), so that their later steps are
    labelled with a plan from there; 0: each episode keeps the plan made at its start."""
    teacher_clearance_weight: float = 0.0
    """--teacher via: rad of path time that the planner trades for each m of a path's
    clearance, up to ``baselines.via.CLEARANCE_CAP`` (``ViaPlanner``'s clearance_weight):
    above 0 it teaches roomier paths, 0 the quickest clear one."""
    teacher_vias: int = 64
    """--teacher via: via poses the planner tries per plan besides the direct move
    (``ViaPlanner``'s num_via; its plans, re-plans and, for the choice heads, the number of
    candidate paths): more find detours from tighter poses, at a proportional cost per plan.
    The default is ``baselines.via.NUM_VIA`` (this layer cannot import it; a test keeps the
    two equal)."""
    devices: int = 1
    """Devices to train on, data-parallel: the envs, their observations and the replay buffer
    are split evenly over them, the networks and optimisers replicated, each update samples
    batch_size / devices transitions on every device and averages the gradients. 0: every
    local accelerator (1 on a CPU). num_envs, batch_size and buffer_size must divide by it."""

    def __post_init__(self) -> None:
        positive = ("num_envs", "total_env_steps", "steps_per_iteration", "batch_size",
                    "buffer_size", "eval_every", "num_eval_targets", "checkpoint_every",
                    "keep_checkpoints", "imitation_rounds", "imitation_updates")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("imitation_starts", "imitation_replans", "teacher_vias"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        if not self.teacher_clearance_weight >= 0:
            raise ValueError(f"teacher_clearance_weight must be >= 0, got "
                             f"{self.teacher_clearance_weight}")
        if self.updates_per_step < 0:
            raise ValueError(f"updates_per_step must be >= 0, got {self.updates_per_step}")
        if self.exploration_noise < 0:
            raise ValueError(f"exploration_noise must be >= 0, got {self.exploration_noise}")
        if self.exploration_noise_max < 0:
            raise ValueError(f"exploration_noise_max must be >= 0, got "
                             f"{self.exploration_noise_max}")
        if not 0.0 <= self.policy_average <= 1.0:
            raise ValueError(f"policy_average must lie in [0, 1], got {self.policy_average}")
        if self.time_limit_minutes < 0:
            raise ValueError(f"time_limit_minutes must be >= 0, got {self.time_limit_minutes}")
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts}")
        if self.buffer_size < self.num_envs * self.steps_per_iteration:
            raise ValueError(f"buffer_size {self.buffer_size} is smaller than one iteration's "
                             f"transitions ({self.num_envs} envs x {self.steps_per_iteration} "
                             f"steps); raise --buffer-size")
        if not isinstance(self.reset_slots, int) or not 0 <= self.reset_slots <= self.num_envs:
            raise ValueError(f"reset_slots must be an integer in [0, num_envs={self.num_envs}], "
                             f"got {self.reset_slots!r}")
        if self.eval_inline and self.devices > 1:
            raise ValueError(f"eval_inline runs on one device, got devices={self.devices}; "
                             f"drop --eval-inline or pass --devices 1")
        if self.eval_inline and self.teacher:
            raise ValueError("eval_inline is for reinforcement learning; an imitation run "
                             "(--teacher) evaluates after each round")
        if not isinstance(self.devices, int) or self.devices < 0:
            raise ValueError(f"devices must be a non-negative integer, got {self.devices!r}")
        if self.devices > 1:
            for name in ("num_envs", "batch_size", "buffer_size"):
                value = getattr(self, name)
                if value % self.devices:
                    raise ValueError(f"{name} {value} does not divide by devices "
                                     f"{self.devices}; choose a multiple of {self.devices}")
        if self.resume and not self.run_dir:
            raise ValueError("--resume needs --run-dir naming the run to continue")
        if self.teacher not in TEACHERS:
            raise ValueError(f"teacher must be one of {TEACHERS} ('' for reinforcement "
                             f"learning), got {self.teacher!r}")
        if self.teacher and self.resume:
            raise ValueError("an imitation run (--teacher) does not resume: its data set is "
                             "not saved; start a new run")
        if self.teacher and self.devices > 1:
            raise ValueError("an imitation run (--teacher) runs on one device; drop --devices")

    def noise_scales(self) -> np.ndarray:
        """Exploration noise std of each env (see ``exploration_noise_max``): (num_envs,)."""
        high = max(self.exploration_noise, self.exploration_noise_max)
        return np.linspace(self.exploration_noise, high, self.num_envs)

    @property
    def updates_per_iteration(self) -> int:
        return int(round(self.steps_per_iteration * self.updates_per_step))

    @property
    def env_steps_per_iteration(self) -> int:
        return self.num_envs * self.steps_per_iteration

    @property
    def eval_iterations(self) -> int:
        """Iterations between held-out evaluations (``eval_every`` rounded down, at least 1)."""
        return max(1, self.eval_every // self.env_steps_per_iteration)

    @property
    def policy_average_horizon(self) -> float:
        """Env steps the moving-average policy spans (1 / rate iterations); 0 when off."""
        if self.policy_average <= 0:
            return 0.0
        return self.env_steps_per_iteration / self.policy_average


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything needed to rebuild the env, the learner and the training run."""

    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    learner: LearnerConfig = dataclasses.field(default_factory=LearnerConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)

    def to_json(self) -> dict[str, Any]:
        return {"kind": CONFIG_KIND, "version": CONFIG_VERSION,
                "env": dataclasses.asdict(self.env), "learner": dataclasses.asdict(self.learner),
                "train": dataclasses.asdict(self.train)}

    @classmethod
    def from_json(cls, blob: dict[str, Any]) -> RunConfig:
        """Rebuild from ``to_json`` output; ValueError if it is not an mjx_ur5 run config."""
        if not isinstance(blob, dict) or blob.get("kind") != CONFIG_KIND:
            raise ValueError("not an mjx_ur5 run configuration (missing kind "
                             f"{CONFIG_KIND!r}); was this checkpoint written by mjx_ur5?")
        version = blob.get("version")
        if version not in (1, CONFIG_VERSION):
            raise ValueError(f"run configuration version {version} is not "
                             f"supported (expected 1 or {CONFIG_VERSION})")
        env = blob["env"] if version == CONFIG_VERSION else {**V1_ENV, **blob["env"]}
        return cls(env=_build(EnvConfig, env), learner=_build(LearnerConfig, blob["learner"]),
                   train=_build(TrainConfig, blob["train"]))

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=2)


def _build(cls, values: dict[str, Any]):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(values) - set(fields)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}")
    kwargs = {}
    for name, value in values.items():
        default = fields[name].default
        kwargs[name] = tuple(tuple(v) if isinstance(v, list) else v for v in value) \
            if isinstance(value, list) else value
        if isinstance(default, tuple) and isinstance(kwargs[name], tuple):
            kwargs[name] = tuple(kwargs[name])
    return cls(**kwargs)


# Defaults per backend (what each choice buys: docs/results.md, "Ablations"). The CPU preset
# buys gradient updates (the CPU's bottleneck) with narrower networks, learns at 1e-3 and saves
# a moving average of the actor over about 205k env steps (0.005 per 1,024-step iteration); the
# GPU preset fills a GPU with 4,096 envs and batch 4,096 at 4 updates per batched env step,
# spreads the exploration noise over the envs (0.02 on env 0 to 0.4 on the last), saves an
# average of the actor over about 1.3M env steps (0.05 per 65k-step iteration), learns with
# TD3, which reached 99% pose success in both cold GPU races where DDPG peaked below it, with
# 5-step returns, which reached 99% sooner than 3-step ones by the median of a seven-seed race
# and took the slowest seed from 58 s to 36 s, and steps the physics with the serial-chain
# step, which compiles in half the time of mjx.step (both: docs/results.md, "Time to success
# on one GPU"). Both observe the servos (EnvConfig's
# observe_servo: 25 values, the paper's 17 first), which takes the last points of success
# that the arm's lag behind its rate-limited targets otherwise costs (docs/results.md,
# "Observing the servos"); the paper preset keeps the paper's 17.
CPU_DEFAULTS: dict[str, dict[str, Any]] = {
    "train": {"num_envs": 64, "batch_size": 256, "updates_per_step": 1.0,
              "total_env_steps": 8_000_000, "time_limit_minutes": 13.5,
              "eval_every": 500_000, "checkpoint_every": 1_000_000, "num_eval_targets": 100,
              "policy_average": 0.005},
    "learner": {"actor_hidden": (128, 128, 128), "critic_hidden": (128, 128, 128),
                "actor_lr": 1e-3, "critic_lr": 1e-3},
    "env": {"observe_servo": True},
}
GPU_DEFAULTS: dict[str, dict[str, Any]] = {
    "train": {"num_envs": 4096, "batch_size": 4096, "updates_per_step": 4.0,
              "total_env_steps": 100_000_000, "num_eval_targets": 1000,
              "eval_every": 2_000_000, "checkpoint_every": 20_000_000,
              "exploration_noise": 0.02, "exploration_noise_max": 0.4, "policy_average": 0.05,
              "devices": 0},
    "learner": {"algo": "td3", "n_step": 5},
    "env": {"physics": "chain", "observe_servo": True},
}
# Algorithm 1 as the paper states it: one env, one update of batch 512 after every env step,
# the one-step target, N = 215 episodes of T = 200 steps (43,000 env steps), the paper's reward
# (success on arrival, eq. 3's r_o). Where the paper is silent, DDPG's published defaults
# (Lillicrap et al. 2016): Adam 1e-4 (actor) and 1e-3 (critic), tau 0.001, gamma 0.99, layers
# of 400 and 300 units (a third of 300, as the paper has three), exploration noise of std 0.2
# (their Ornstein-Uhlenbeck sigma, Gaussian here), replay 1e6, no observation normalisation.
PAPER_PRESET: dict[str, dict[str, Any]] = {
    "env": {"success_rule": "arrive", "orientation_penalty": 0.0},
    "train": {"num_envs": 1, "steps_per_iteration": 1, "updates_per_step": 1.0,
              "batch_size": 512, "learning_starts": 512, "total_env_steps": 43_000,
              "buffer_size": 1_000_000, "exploration_noise": 0.2, "policy_average": 0.0,
              "normalize_observations": False, "eval_every": 4_300,
              "checkpoint_every": 21_500, "num_eval_targets": 1000},
    "learner": {"algo": "ddpg", "n_step": 1, "gamma": 0.99, "tau": 0.001, "actor_lr": 1e-4,
                "critic_lr": 1e-3, "actor_hidden": (400, 300, 300),
                "critic_hidden": (400, 300, 300)},
}
PRESETS = {"cpu": CPU_DEFAULTS, "gpu": GPU_DEFAULTS, "paper": PAPER_PRESET}


def default_preset(backend: str) -> str:
    """The preset a run on ``backend`` ('cpu', 'gpu', 'cuda', 'tpu') gets by default."""
    return "cpu" if backend == "cpu" else "gpu"


def backend_defaults(name: str) -> dict[str, dict[str, Any]]:
    """The overrides of the preset ``name`` ('cpu', 'gpu', 'paper'), or of the default preset
    of the backend ``name`` ('cuda', 'tpu', ...)."""
    return PRESETS.get(name) or PRESETS[default_preset(name)]
