"""DDPG (the paper's Algorithm 1) and TD3 sharing one pure, jit-able update step.

DDPG is the special case of TD3 with one critic, no target-policy smoothing and a policy delay
of 1. With ``n`` critics Q_1..Q_n, target networks phi', Q'_i:

  a'  = clip(phi'(s') + clip(eps, -c, c), -1, 1),  eps ~ N(0, sigma_target)   (TD3 smoothing)
  y   = r + gamma * discount * min_i Q'_i(s', a')                           (Algorithm 1, l.10)
  L   = 1/2 * mean_j sum_i (y_j - Q_i(s_j, a_j))^2                          (l.12)
  J   = mean_j Q_1(s_j, phi(s_j))  ascended every ``policy_delay`` updates    (l.14)
  eta' <- tau eta + (1 - tau) eta',  xi' <- tau xi + (1 - tau) xi'          (l.16-17)

With ``critic_atoms`` N > 0 each critic is distributional instead (C51, Bellemare et al. 2017,
as in FastTD3): it outputs a categorical distribution p_i(s, a) over N atoms z_k spaced evenly
on [v_min, v_max], and Q_i is its mean sum_k p_ik z_k. The target is the distribution of the
critic with the lower mean at (s', a'), shifted to r + gamma * discount * z_k and projected
back onto the atoms (each shifted atom's mass split between its two nearest atoms, linearly
in distance; values past the ends go to the end atoms); L is the cross-entropy
-mean_j sum_i sum_k m_jk log p_ik(s_j, a_j), and J ascends the mean of the first critic.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import flax.struct
import jax
import jax.numpy as jnp
import optax

from mjx_ur5.learner.networks import Actor, Critic
from mjx_ur5.learner.normalizer import Normalizer
from mjx_ur5.learner.replay import Transition

ALGOS = ("ddpg", "td3")


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """Hyper-parameters of the learner (TD3's defaults of Fujimoto et al. 2018 where they apply)."""

    algo: str = "ddpg"
    """'ddpg' (Algorithm 1 of the paper) or 'td3' (twin critics, target-policy smoothing, a
    delayed actor)."""
    actor_hidden: tuple[int, ...] = (256, 256, 256)
    """Widths of the actor's dense ReLU layers (the paper's Fig. 2 has three)."""
    critic_hidden: tuple[int, ...] = (256, 256, 256)
    """Widths of each critic's dense ReLU layers."""
    actor_final_init: float = 0.0
    """> 0: the actor's output layer starts uniform in +-this (DDPG's paper: 3e-3), so the
    first policy acts near 0 (in the 'residual' action mode: the direct move); 0: Flax's
    default initialisers."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic(s)."""
    gamma: float = 0.95
    """Discount factor of the critic's target (the paper gives none; docs/task.md)."""
    tau: float = 0.005
    """Polyak rate of the target networks."""
    target_noise: float = 0.2
    """TD3 target-policy smoothing noise std (ignored by DDPG)."""
    target_noise_clip: float = 0.5
    """TD3 clip of the smoothing noise (ignored by DDPG)."""
    policy_delay: int = 2
    """TD3: critic updates per actor and target update (DDPG always uses 1)."""
    max_grad_norm: float = 0.0
    """Global gradient-norm clip; 0 disables it."""
    critic_warmup: int = 0
    """Critic updates before the actor's first one (the targets follow on schedule): the
    critic first learns the initial policy's values, so the actor's first steps follow a
    trained critic (with ``actor_final_init``, a policy that starts as a good controller
    keeps it). 0: the actor learns from the first update."""
    action_penalty: float = 0.0
    """lambda: the actor's loss gains lambda mean |phi(s)|^2, a pull towards the zero action
    (in the 'residual' action mode: towards the direct move) that the critic's gain must
    outweigh. 0: the plain DDPG / TD3 actor loss."""
    n_step: int = 3
    """Steps of reward summed before bootstrapping (n-step returns, cut at episode ends and at
    the end of each training iteration's chunk of env steps); 1 is Algorithm 1's target."""
    lr_decay_updates: int = 0
    """> 0: both learning rates fall linearly to lr_final_fraction of themselves over this
    many learner updates (the actor's over its share of them, one in policy_delay, counted from
    its own first step, so after a critic_warmup its decay ends that much later), then stay
    there; 0: constant rates."""
    lr_final_fraction: float = 0.1
    """With lr_decay_updates: the fraction of each learning rate left at the decay's end."""
    critic_atoms: int = 0
    """0: each critic outputs Q(s, a) and learns by squared error (Algorithm 1); N >= 2: each
    critic is distributional (C51): a categorical distribution of the return over N atoms
    spaced evenly on [critic_v_min, critic_v_max], learnt by cross-entropy against the
    projected target distribution, Q being its mean (FastTD3 uses 101)."""
    critic_v_min: float = -3.0
    """Lowest atom of a distributional critic. The reach task's discounted returns lie inside
    the defaults: the discounted progress terms (eq. 2) telescope to within the largest
    tool-to-target distance (under 2 m) either way, the arrival bonus (1) is paid once, and
    the penalties of eqs. 3 and 5 cost at most 0.025 a step, 0.5 over any discounted horizon
    at gamma 0.95."""
    critic_v_max: float = 3.0
    """Highest atom of a distributional critic."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        for name in ("actor_lr", "critic_lr", "tau"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must lie in [0, 1), got {self.gamma}")
        if self.tau > 1.0:
            raise ValueError(f"tau must be <= 1, got {self.tau}")
        if not isinstance(self.n_step, int) or self.n_step < 1:
            raise ValueError(f"n_step must be a positive integer, got {self.n_step!r}")
        if self.policy_delay < 1:
            raise ValueError(f"policy_delay must be >= 1, got {self.policy_delay}")
        if min(self.actor_hidden + self.critic_hidden, default=1) < 1:
            raise ValueError("network widths must be positive")
        if self.target_noise < 0 or self.target_noise_clip < 0 or self.max_grad_norm < 0:
            raise ValueError("target_noise, target_noise_clip and max_grad_norm must be >= 0")
        if not isinstance(self.critic_warmup, int) or self.critic_warmup < 0:
            raise ValueError(f"critic_warmup must be an integer >= 0, got {self.critic_warmup!r}")
        if self.action_penalty < 0:
            raise ValueError(f"action_penalty must be >= 0, got {self.action_penalty}")
        if self.actor_final_init < 0:
            raise ValueError(f"actor_final_init must be >= 0, got {self.actor_final_init}")
        if not isinstance(self.lr_decay_updates, int) or self.lr_decay_updates < 0:
            raise ValueError(f"lr_decay_updates must be an integer >= 0, got "
                             f"{self.lr_decay_updates!r}")
        if not 0.0 < self.lr_final_fraction <= 1.0:
            raise ValueError(f"lr_final_fraction must lie in (0, 1], got "
                             f"{self.lr_final_fraction}")
        if not isinstance(self.critic_atoms, int) or self.critic_atoms < 0 or \
                self.critic_atoms == 1:
            raise ValueError(f"critic_atoms must be 0 (a scalar critic) or an integer >= 2, "
                             f"got {self.critic_atoms!r}")
        if not self.critic_v_min < self.critic_v_max:
            raise ValueError(f"critic_v_min must be below critic_v_max, got "
                             f"{self.critic_v_min} and {self.critic_v_max}")

    @property
    def num_critics(self) -> int:
        return 2 if self.algo == "td3" else 1

    @property
    def effective_policy_delay(self) -> int:
        return self.policy_delay if self.algo == "td3" else 1

    @property
    def smoothing(self) -> bool:
        return self.algo == "td3"

    @property
    def distributional(self) -> bool:
        return self.critic_atoms > 0


@flax.struct.dataclass
class LearnerState:
    """Parameters, targets and optimiser states; critic leaves are stacked (num_critics, ...)."""

    actor_params: dict
    critic_params: dict
    target_actor_params: dict
    target_critic_params: dict
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    updates: jnp.ndarray  # () int32, critic updates done so far


def _networks(cfg: LearnerConfig, action_size: int) -> tuple[Actor, Critic]:
    return (Actor(action_size, tuple(cfg.actor_hidden), cfg.actor_final_init),
            Critic(tuple(cfg.critic_hidden), cfg.critic_atoms))


def _optimizer(lr: float, max_grad_norm: float, decay_steps: int = 0,
               final_fraction: float = 1.0) -> optax.GradientTransformation:
    """Adam at ``lr``, or falling linearly to ``final_fraction * lr`` over ``decay_steps`` of
    its own updates (its state then also counts them); after a global-norm clip if
    ``max_grad_norm``."""
    rate = optax.linear_schedule(lr, lr * final_fraction, decay_steps) if decay_steps else lr
    adam = optax.adam(rate)
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam) if max_grad_norm else adam


def critic_optimizer(cfg: LearnerConfig) -> optax.GradientTransformation:
    """The critics' optimiser: one step per learner update."""
    return _optimizer(cfg.critic_lr, cfg.max_grad_norm, cfg.lr_decay_updates,
                      cfg.lr_final_fraction)


def actor_optimizer(cfg: LearnerConfig) -> optax.GradientTransformation:
    """The actor's optimiser: one step per ``effective_policy_delay`` learner updates, so its
    decay spans the same updates as the critics'."""
    steps = cfg.lr_decay_updates and max(1, cfg.lr_decay_updates // cfg.effective_policy_delay)
    return _optimizer(cfg.actor_lr, cfg.max_grad_norm, steps, cfg.lr_final_fraction)


def init_learner(key: jax.Array, cfg: LearnerConfig, obs_size: int,
                 action_size: int) -> LearnerState:
    """Fresh networks (targets equal to the online networks) and optimiser states."""
    actor, critic = _networks(cfg, action_size)
    k_actor, k_critic = jax.random.split(key)
    obs, act = jnp.zeros((1, obs_size)), jnp.zeros((1, action_size))
    actor_params = actor.init(k_actor, obs)
    critic_params = jax.vmap(lambda k: critic.init(k, obs, act))(
        jax.random.split(k_critic, cfg.num_critics))
    return LearnerState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=actor_params,
        target_critic_params=critic_params,
        actor_opt_state=actor_optimizer(cfg).init(actor_params),
        critic_opt_state=critic_optimizer(cfg).init(critic_params),
        updates=jnp.zeros((), jnp.int32),
    )


def policy_action(cfg: LearnerConfig, actor_params: dict, obs: jnp.ndarray,
                  action_size: int) -> jnp.ndarray:
    """Deterministic action phi(s) in [-1, 1] for (already normalised) ``obs`` (..., obs)."""
    actor, _ = _networks(cfg, action_size)
    return actor.apply(actor_params, obs)


def policy_fn(cfg: LearnerConfig, actor_params: dict, normalizer: Normalizer,
              action_size: int) -> Callable[[jnp.ndarray], jnp.ndarray]:
    """The deterministic policy on raw observations (normalisation included)."""
    return lambda obs: policy_action(cfg, actor_params, normalizer.apply(obs), action_size)


def critic_outputs(cfg: LearnerConfig, critic_params: dict, obs: jnp.ndarray,
                   action: jnp.ndarray) -> jnp.ndarray:
    """Every critic's output: Q_i(s, a) (num_critics, batch), or with ``critic_atoms`` the
    logits of each return distribution (num_critics, batch, atoms)."""
    _, critic = _networks(cfg, action.shape[-1])
    return jax.vmap(lambda p: critic.apply(p, obs, action))(critic_params)


def atoms(cfg: LearnerConfig) -> jnp.ndarray:
    """The support z_1..z_N of a distributional critic: (critic_atoms,)."""
    return jnp.linspace(cfg.critic_v_min, cfg.critic_v_max, cfg.critic_atoms)


def _mean(cfg: LearnerConfig, probs: jnp.ndarray) -> jnp.ndarray:
    """The mean of distributions over the atoms (..., atoms) -> (...)."""
    return (probs * atoms(cfg)).sum(-1)


def q_values(cfg: LearnerConfig, critic_params: dict, obs: jnp.ndarray,
             action: jnp.ndarray) -> jnp.ndarray:
    """Q_i(s, a) of every critic (a distributional critic's mean): (num_critics, batch)."""
    out = critic_outputs(cfg, critic_params, obs, action)
    return _mean(cfg, jax.nn.softmax(out, axis=-1)) if cfg.distributional else out


def project(cfg: LearnerConfig, reward: jnp.ndarray, bootstrap: jnp.ndarray,
            probs: jnp.ndarray) -> jnp.ndarray:
    """C51's projection of the distribution of r + bootstrap * Z onto the atoms, where Z takes
    atom z_k with probability ``probs[:, k]``: z'_k = clip(r + bootstrap z_k, v_min, v_max)
    gives atom z_i the mass sum_k probs_k max(0, 1 - |z'_k - z_i| / dz), so each z'_k's mass
    splits between its two neighbouring atoms in proportion to nearness. (batch, atoms)."""
    z = atoms(cfg)
    dz = (cfg.critic_v_max - cfg.critic_v_min) / (cfg.critic_atoms - 1)
    shifted = jnp.clip(reward[:, None] + bootstrap[:, None] * z, cfg.critic_v_min,
                       cfg.critic_v_max)                                    # (batch, k)
    share = jnp.clip(1.0 - jnp.abs(shifted[:, None, :] - z[:, None]) / dz, 0.0, 1.0)
    return jnp.einsum("bik,bk->bi", share, probs)


def td_target(cfg: LearnerConfig, state: LearnerState, batch: Transition,
              key: jax.Array) -> jnp.ndarray:
    """y = r + gamma * discount * min_i Q'_i(s', a') with TD3 smoothing when enabled: (batch,).
    A distributional critic's target is the projected distribution of r + gamma * discount * Z
    for the target critic of lower mean, row by row: (batch, atoms)."""
    action_size = batch.action.shape[-1]
    next_action = policy_action(cfg, state.target_actor_params, batch.next_obs, action_size)
    if cfg.smoothing:
        noise = cfg.target_noise * jax.random.normal(key, next_action.shape)
        noise = jnp.clip(noise, -cfg.target_noise_clip, cfg.target_noise_clip)
        next_action = jnp.clip(next_action + noise, -1.0, 1.0)
    out = critic_outputs(cfg, state.target_critic_params, batch.next_obs, next_action)
    bootstrap = cfg.gamma * batch.discount
    if not cfg.distributional:
        return batch.reward + bootstrap * out.min(0)
    probs = jax.nn.softmax(out, axis=-1)                       # (num_critics, batch, atoms)
    lower = jnp.argmin(_mean(cfg, probs), axis=0)                          # (batch,)
    return project(cfg, batch.reward, bootstrap,
                   jnp.take_along_axis(probs, lower[None, :, None], axis=0)[0])


def critic_loss(critic_params: dict, cfg: LearnerConfig, batch: Transition,
                target: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """1/2 mean_j sum_i (y_j - Q_i(s_j, a_j))^2 (a distributional critic's: the cross-entropy
    -mean_j sum_i sum_k m_jk log p_ik(s_j, a_j) against the target distributions m), and the
    Q values (num_critics, batch)."""
    out = critic_outputs(cfg, critic_params, batch.obs, batch.action)
    if cfg.distributional:
        log_p = jax.nn.log_softmax(out, axis=-1)
        return -(target[None] * log_p).sum(-1).sum(0).mean(), _mean(cfg, jnp.exp(log_p))
    return 0.5 * ((out - target[None]) ** 2).sum(0).mean(), out


def actor_loss(actor_params: dict, cfg: LearnerConfig, critic_params: dict,
               obs: jnp.ndarray, action_size: int) -> jnp.ndarray:
    """-mean_j Q_1(s_j, phi(s_j)): descending it ascends J of Algorithm 1, line 14; with
    ``action_penalty`` lambda > 0, plus lambda mean_j |phi(s_j)|^2."""
    action = policy_action(cfg, actor_params, obs, action_size)
    first_critic = jax.tree.map(lambda leaf: leaf[:1], critic_params)
    loss = -q_values(cfg, first_critic, obs, action)[0].mean()
    if cfg.action_penalty > 0:
        loss = loss + cfg.action_penalty * jnp.sum(action**2, axis=-1).mean()
    return loss


def polyak(target: dict, online: dict, tau: float) -> dict:
    """tau * online + (1 - tau) * target, leaf by leaf."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def update(cfg: LearnerConfig, state: LearnerState, batch: Transition, normalizer: Normalizer,
           key: jax.Array, axis_name: str | None = None
           ) -> tuple[LearnerState, dict[str, jnp.ndarray]]:
    """One gradient update: critics always; actor and targets every ``policy_delay`` updates.

    ``batch`` holds raw observations; they are normalised here with ``normalizer``.
    Returns the new state and scalar diagnostics (losses, mean Q, whether the actor moved).
    ``axis_name``: inside ``shard_map``, each device holds an equal share of the minibatch;
    gradients and diagnostics are averaged over that mesh axis (the gradient of the mean loss
    over the whole minibatch), so every device applies the same step.
    """
    mean = (lambda tree: tree) if axis_name is None else \
        (lambda tree: jax.lax.pmean(tree, axis_name))
    action_size = batch.action.shape[-1]
    batch = batch.replace(obs=normalizer.apply(batch.obs),
                          next_obs=normalizer.apply(batch.next_obs))
    target = jax.lax.stop_gradient(td_target(cfg, state, batch, key))
    (c_loss, q), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(
        state.critic_params, cfg, batch, target)
    c_grads = mean(c_grads)
    c_updates, critic_opt_state = critic_optimizer(cfg).update(
        c_grads, state.critic_opt_state, state.critic_params)
    critic_params = optax.apply_updates(state.critic_params, c_updates)

    def actor_step(_):
        a_loss, a_grads = jax.value_and_grad(actor_loss)(
            state.actor_params, cfg, critic_params, batch.obs, action_size)
        a_grads = mean(a_grads)
        a_updates, actor_opt_state = actor_optimizer(cfg).update(
            a_grads, state.actor_opt_state, state.actor_params)
        return optax.apply_updates(state.actor_params, a_updates), actor_opt_state, a_loss

    def hold(_):
        return state.actor_params, state.actor_opt_state, jnp.zeros(())

    # The targets follow every policy_delay updates (lines 16-17), towards the actor just
    # updated; during the critic's warm-up (critic_warmup) they follow while the actor waits.
    periodic = (state.updates % cfg.effective_policy_delay) == 0
    actor_due = periodic & (state.updates >= cfg.critic_warmup)
    actor_params, actor_opt_state, a_loss = jax.lax.cond(actor_due, actor_step, hold, None)
    target_actor, target_critic = jax.lax.cond(
        periodic,
        lambda: (polyak(state.target_actor_params, actor_params, cfg.tau),
                 polyak(state.target_critic_params, critic_params, cfg.tau)),
        lambda: (state.target_actor_params, state.target_critic_params))
    new_state = LearnerState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=target_actor,
        target_critic_params=target_critic,
        actor_opt_state=actor_opt_state,
        critic_opt_state=critic_opt_state,
        updates=state.updates + 1,
    )
    info = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": q[0].mean(), "q_std": q[0].std(),
            "actor_updated": actor_due.astype(jnp.float32)}
    return new_state, mean(info)


def param_count(tree: dict) -> int:
    """Number of scalars in a parameter tree."""
    return sum(x.size for x in jax.tree.leaves(tree))


def finite(tree) -> jnp.ndarray:
    """True when every leaf of ``tree`` is finite."""
    leaves = [jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]
    return jnp.stack(leaves).all() if leaves else jnp.array(True)


