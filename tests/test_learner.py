"""DDPG and TD3 math against numpy references, the replay buffer, the normaliser, and two
probe tasks that a correct learner solves in seconds.

The references run the networks' layers in plain numpy from the same Flax parameters, so a
wrong critic, a wrong min, a missing discount or a target network swapped for the online one
shows up as a numerical mismatch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mjx_ur5.learner.agent import (
    LearnerConfig,
    actor_loss,
    actor_optimizer,
    critic_loss,
    critic_optimizer,
    init_learner,
    policy_action,
    polyak,
    project,
    td_target,
    update,
)
from mjx_ur5.learner.normalizer import Normalizer
from mjx_ur5.learner.replay import ReplayBuffer, Transition

OBS, ACT, BATCH = 5, 3, 32
TINY = {"actor_hidden": (8, 8), "critic_hidden": (8, 8)}


# --- numpy references ----------------------------------------------------------------------
def _dense_layers(params: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    layers = params["params"]
    return [(np.asarray(layers[f"Dense_{i}"]["kernel"], np.float64),
             np.asarray(layers[f"Dense_{i}"]["bias"], np.float64)) for i in range(len(layers))]


def _mlp(layers, x: np.ndarray) -> np.ndarray:
    for kernel, bias in layers[:-1]:
        x = np.maximum(x @ kernel + bias, 0.0)
    kernel, bias = layers[-1]
    return x @ kernel + bias


def np_actor(params: dict, obs: np.ndarray) -> np.ndarray:
    """phi(s): ReLU layers, tanh output."""
    return np.tanh(_mlp(_dense_layers(params), np.asarray(obs, np.float64)))


def np_critic_outputs(stacked: dict, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Each critic's last layer for a stacked (num_critics, ...) tree: (num_critics, batch,
    outputs)."""
    n = jax.tree.leaves(stacked)[0].shape[0]
    x = np.concatenate([obs, action], -1).astype(np.float64)
    return np.stack([_mlp(_dense_layers(jax.tree.map(lambda leaf, i=i: leaf[i], stacked)), x)
                     for i in range(n)])


def np_critics(stacked: dict, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Q_i(s, a) for each critic of a stacked (num_critics, ...) tree: (num_critics, batch)."""
    return np_critic_outputs(stacked, obs, action)[..., 0]


def np_softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def np_project(reward, bootstrap, probs, v_min: float, v_max: float) -> np.ndarray:
    """C51's projection as Bellemare et al. (2017, Algorithm 1) write it, row by row: each
    shifted atom's mass goes to the atoms at floor and ceil of its index, by distance."""
    n = probs.shape[-1]
    z, dz = np.linspace(v_min, v_max, n), (v_max - v_min) / (n - 1)
    m = np.zeros(probs.shape, np.float64)
    for j in range(len(reward)):
        for k in range(n):
            b = (np.clip(reward[j] + bootstrap[j] * z[k], v_min, v_max) - v_min) / dz
            low, up = int(np.floor(b)), int(np.ceil(b))
            if low == up:
                m[j, low] += probs[j, k]
            else:
                m[j, low] += probs[j, k] * (up - b)
                m[j, up] += probs[j, k] * (b - low)
    return m


def _batch(seed: int, n: int = BATCH, obs: int = OBS, act: int = ACT) -> Transition:
    rng = np.random.default_rng(seed)
    return Transition(
        obs=jnp.asarray(rng.normal(size=(n, obs)), jnp.float32),
        action=jnp.asarray(rng.uniform(-1, 1, (n, act)), jnp.float32),
        reward=jnp.asarray(rng.normal(size=n), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(n, obs)), jnp.float32),
        discount=jnp.asarray(rng.integers(0, 2, n), jnp.float32),  # terminal rows mixed in
    )


def _state(cfg: LearnerConfig, seed: int = 0):
    """A learner whose target networks differ from its online ones (as after training)."""
    online = init_learner(jax.random.PRNGKey(seed), cfg, OBS, ACT)
    other = init_learner(jax.random.PRNGKey(seed + 100), cfg, OBS, ACT)
    return online.replace(target_actor_params=other.actor_params,
                          target_critic_params=other.critic_params)


def _leaves_equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b),
                                                    strict=True))


# --- initialisation ------------------------------------------------------------------------
def test_actor_final_init_bounds_the_output_layer_and_the_first_actions():
    """actor_final_init > 0: the output layer's weights and biases lie in +-that bound (not
    all equal), the hidden layers keep Flax's init, and the first actions are near 0; the
    policy is still the numpy reference's. 0 keeps Flax's output layer."""
    obs = np.random.default_rng(0).normal(size=(64, OBS))
    small = init_learner(jax.random.PRNGKey(0), LearnerConfig(**TINY, actor_final_init=3e-3),
                         OBS, ACT)
    plain = init_learner(jax.random.PRNGKey(0), LearnerConfig(**TINY), OBS, ACT)
    (*hidden, (kernel, bias)) = _dense_layers(small.actor_params)
    (*plain_hidden, (plain_kernel, _)) = _dense_layers(plain.actor_params)
    for leaf in (kernel, bias):
        assert np.abs(leaf).max() <= 3e-3 and np.ptp(leaf) > 1e-3
    assert np.abs(plain_kernel).max() > 3e-2
    for (k, b), (pk, pb) in zip(hidden, plain_hidden, strict=True):
        np.testing.assert_array_equal(k, pk)
        np.testing.assert_array_equal(b, pb)
    cfg = LearnerConfig(**TINY, actor_final_init=3e-3)
    action = np.asarray(policy_action(cfg, small.actor_params, jnp.asarray(obs, jnp.float32),
                                      ACT))
    np.testing.assert_allclose(action, np_actor(small.actor_params, obs), atol=1e-5)
    assert np.abs(action).max() < 0.05
    with pytest.raises(ValueError, match="actor_final_init"):
        LearnerConfig(actor_final_init=-1.0)


# --- TD targets and losses -----------------------------------------------------------------
def test_td3_target_without_noise_is_min_of_target_critics():
    cfg = LearnerConfig(algo="td3", target_noise=0.0, gamma=0.9, **TINY)
    state, batch = _state(cfg), _batch(1)
    assert jax.tree.leaves(state.critic_params)[0].shape[0] == 2
    next_action = np_actor(state.target_actor_params, batch.next_obs)
    q_next = np_critics(state.target_critic_params, np.asarray(batch.next_obs), next_action)
    assert not np.allclose(q_next[0], q_next[1])  # the min has something to choose
    expected = np.asarray(batch.reward) + 0.9 * np.asarray(batch.discount) * q_next.min(0)
    y = td_target(cfg, state, batch, jax.random.PRNGKey(3))
    assert y.shape == (BATCH,)
    np.testing.assert_allclose(y, expected, rtol=1e-5, atol=1e-5)
    # Terminal rows (discount 0) are the bare reward.
    terminal = np.asarray(batch.discount) == 0
    assert terminal.any() and (~terminal).any()
    np.testing.assert_array_equal(np.asarray(y)[terminal], np.asarray(batch.reward)[terminal])


def test_ddpg_target_uses_one_critic_and_no_smoothing():
    cfg = LearnerConfig(algo="ddpg", target_noise=0.5, gamma=0.95, **TINY)  # noise is ignored
    state, batch = _state(cfg), _batch(2)
    assert jax.tree.leaves(state.critic_params)[0].shape[0] == 1
    next_action = np_actor(state.target_actor_params, batch.next_obs)
    q_next = np_critics(state.target_critic_params, np.asarray(batch.next_obs), next_action)[0]
    expected = np.asarray(batch.reward) + 0.95 * np.asarray(batch.discount) * q_next
    y1 = td_target(cfg, state, batch, jax.random.PRNGKey(0))
    y2 = td_target(cfg, state, batch, jax.random.PRNGKey(1))
    np.testing.assert_allclose(y1, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(y1, y2)


def _linear_in_action_state(cfg: LearnerConfig):
    """One action dimension; the target actor outputs 0 and both target critics equal
    Q'(s, a) = a + 10 on [-1, 1] (a ReLU unit biased into its linear part), so that
    y = r + gamma * discount * (a' + 10) reveals the smoothed target action a'."""
    state = init_learner(jax.random.PRNGKey(0), cfg, OBS, 1)
    zero_actor = jax.tree.map(jnp.zeros_like, state.actor_params)  # tanh(0) = 0
    critic = jax.tree.map(jnp.zeros_like, state.critic_params)
    layers = critic["params"]
    layers["Dense_0"]["kernel"] = layers["Dense_0"]["kernel"].at[:, OBS, 0].set(1.0)
    layers["Dense_0"]["bias"] = layers["Dense_0"]["bias"].at[:, 0].set(10.0)
    layers["Dense_1"]["kernel"] = layers["Dense_1"]["kernel"].at[:, 0, 0].set(1.0)
    return state.replace(target_actor_params=zero_actor, target_critic_params=critic)


def _revealed_target_action(cfg, noise_key, n=2048):
    state = _linear_in_action_state(cfg)
    batch = _batch(4, n=n, act=1).replace(reward=jnp.zeros(n), discount=jnp.ones(n))
    y = np.asarray(td_target(cfg, state, batch, noise_key), np.float64)
    return y / cfg.gamma - 10.0


def test_td3_smoothing_noise_is_clipped_then_the_action_is_clipped():
    common = {"algo": "td3", "gamma": 0.5, "actor_hidden": (4,), "critic_hidden": (4,)}
    quiet = _revealed_target_action(LearnerConfig(target_noise=0.0, **common),
                                    jax.random.PRNGKey(0))
    np.testing.assert_allclose(quiet, 0.0, atol=1e-5)
    # Wide noise, clip 0.3: the noise saturates at +-0.3 (clipped, not rescaled).
    a = _revealed_target_action(LearnerConfig(target_noise=10.0, target_noise_clip=0.3,
                                              **common), jax.random.PRNGKey(1))
    assert np.abs(a).max() <= 0.3 + 1e-5
    at_clip = np.isclose(np.abs(a), 0.3, atol=1e-5)
    assert 0.9 < at_clip.mean() < 1.0 and (a > 0.1).any() and (a < -0.1).any()
    # Noise clip above 1: the smoothed action itself is clipped to [-1, 1].
    a = _revealed_target_action(LearnerConfig(target_noise=100.0, target_noise_clip=5.0,
                                              **common), jax.random.PRNGKey(2))
    assert np.abs(a).max() <= 1.0 + 1e-5
    assert np.isclose(np.abs(a), 1.0, atol=1e-5).mean() > 0.95
    # Moderate noise: a' ~ N(0, 0.2) inside the clip.
    a = _revealed_target_action(LearnerConfig(target_noise=0.2, target_noise_clip=0.5,
                                              **common), jax.random.PRNGKey(3))
    assert abs(a.std() - 0.2) < 0.02 and abs(a.mean()) < 0.02


@pytest.mark.parametrize("algo", ["ddpg", "td3"])
def test_critic_loss_is_half_mean_of_summed_squared_errors(algo):
    cfg = LearnerConfig(algo=algo, **TINY)
    state, batch = _state(cfg), _batch(5)
    target = jnp.asarray(np.random.default_rng(6).normal(size=BATCH), jnp.float32)
    loss, q = critic_loss(state.critic_params, cfg, batch, target)
    q_ref = np_critics(state.critic_params, np.asarray(batch.obs), np.asarray(batch.action))
    np.testing.assert_allclose(q, q_ref, rtol=1e-5, atol=1e-6)
    expected = 0.5 * ((np.asarray(target)[None] - q_ref) ** 2).sum(0).mean()
    np.testing.assert_allclose(float(loss), expected, rtol=1e-5)


# --- the distributional critic -----------------------------------------------------------
DIST = {"critic_atoms": 11, "critic_v_min": -2.0, "critic_v_max": 3.0}
V_MIN, V_MAX = DIST["critic_v_min"], DIST["critic_v_max"]
ATOMS = np.linspace(V_MIN, V_MAX, DIST["critic_atoms"])  # the support the learner builds


def test_projection_is_c51s():
    """The projection against the paper's loop: shifted atoms inside, between and past the
    support, terminal rows (bootstrap 0: all mass at the reward); each row's mass is 1 and,
    where nothing is clipped, its mean is r + bootstrap * E[Z]."""
    cfg = LearnerConfig(**TINY, **DIST)
    rng = np.random.default_rng(11)
    n = 64
    reward = rng.uniform(-3.0, 4.0, n)       # some rows shift past either end of the support
    bootstrap = rng.choice([0.0, 0.5, 0.9, 0.95], n)
    probs = np_softmax(rng.normal(size=(n, 11)) * 2.0)
    reward[:4], bootstrap[:4] = [0.5, V_MIN, V_MAX, 0.25], 0.0    # on an atom, the ends, between
    got = np.asarray(project(cfg, jnp.asarray(reward, jnp.float32),
                             jnp.asarray(bootstrap, jnp.float32), jnp.asarray(probs, jnp.float32)))
    np.testing.assert_allclose(got, np_project(reward, bootstrap, probs, V_MIN, V_MAX), atol=2e-6)
    np.testing.assert_allclose(got.sum(-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(got[0], np.eye(11)[5], atol=1e-6)      # 0.5 is atom 5
    np.testing.assert_allclose(got[1], np.eye(11)[0], atol=1e-6)
    np.testing.assert_allclose(got[2], np.eye(11)[10], atol=1e-6)
    np.testing.assert_allclose(got[3, 4:6], [0.5, 0.5], atol=1e-6)   # halfway from 0 to 0.5
    z = ATOMS
    shifted = reward[:, None] + bootstrap[:, None] * z
    inside = (shifted.min(-1) >= V_MIN) & (shifted.max(-1) <= V_MAX)
    assert inside.sum() >= 5 and (~inside).sum() >= 5
    np.testing.assert_allclose((got * z).sum(-1)[inside],
                               (reward + bootstrap * (probs * z).sum(-1))[inside], atol=1e-5)


def test_distributional_target_is_the_lower_critics_projected_distribution():
    """TD3 with a distributional critic: per row, the target critic of lower mean at (s', a')
    gives the distribution that is shifted by r + gamma * discount z and projected."""
    cfg = LearnerConfig(algo="td3", target_noise=0.0, gamma=0.9, **TINY, **DIST)
    state, batch = _state(cfg), _batch(12)
    next_action = np_actor(state.target_actor_params, batch.next_obs)
    logits = np_critic_outputs(state.target_critic_params, np.asarray(batch.next_obs),
                               next_action)
    assert logits.shape == (2, BATCH, 11)
    probs = np_softmax(logits)
    means = (probs * ATOMS).sum(-1)
    lower = means.argmin(0)
    assert 0 < lower.mean() < 1  # the rows choose both critics
    want = np_project(np.asarray(batch.reward), 0.9 * np.asarray(batch.discount),
                      probs[lower, np.arange(BATCH)], V_MIN, V_MAX)
    y = td_target(cfg, state, batch, jax.random.PRNGKey(3))
    assert y.shape == (BATCH, 11)
    np.testing.assert_allclose(y, want, atol=2e-5)


def test_distributional_losses_are_cross_entropy_and_the_first_critics_mean():
    cfg = LearnerConfig(algo="td3", **TINY, **DIST)
    state, batch = _state(cfg), _batch(13)
    target = np_softmax(np.random.default_rng(14).normal(size=(BATCH, 11)))
    loss, q = critic_loss(state.critic_params, cfg, batch, jnp.asarray(target, jnp.float32))
    logits = np_critic_outputs(state.critic_params, np.asarray(batch.obs),
                               np.asarray(batch.action))
    log_p = np.log(np_softmax(logits))
    z = ATOMS
    np.testing.assert_allclose(float(loss), -(target[None] * log_p).sum(-1).sum(0).mean(),
                               rtol=1e-5)
    np.testing.assert_allclose(q, (np.exp(log_p) * z).sum(-1), rtol=1e-5, atol=1e-6)
    a_loss = actor_loss(state.actor_params, cfg, state.critic_params, batch.obs, ACT)
    action = np_actor(state.actor_params, batch.obs)
    first = np_softmax(np_critic_outputs(state.critic_params, np.asarray(batch.obs), action)[0])
    np.testing.assert_allclose(float(a_loss), -(first * z).sum(-1).mean(), rtol=1e-5)
    for bad in ({"critic_atoms": 1}, {"critic_atoms": -2}, {"critic_atoms": 2.5}):
        with pytest.raises(ValueError, match="critic_atoms"):
            LearnerConfig(**bad)
    with pytest.raises(ValueError, match="critic_v_min"):
        LearnerConfig(critic_atoms=11, critic_v_min=1.0, critic_v_max=1.0)


def test_actor_loss_is_minus_mean_q1_of_the_policy_action():
    cfg = LearnerConfig(algo="td3", **TINY)
    state, batch = _state(cfg), _batch(7)
    loss = actor_loss(state.actor_params, cfg, state.critic_params, batch.obs, ACT)
    action = np_actor(state.actor_params, batch.obs)
    np.testing.assert_allclose(action, policy_action(cfg, state.actor_params, batch.obs, ACT),
                               rtol=1e-5, atol=1e-6)
    q = np_critics(state.critic_params, np.asarray(batch.obs), action)
    np.testing.assert_allclose(float(loss), -q[0].mean(), rtol=1e-5)
    assert not np.isclose(-q[1].mean(), -q[0].mean(), rtol=1e-3)  # Q_2 would give another value


def test_action_penalty_adds_lambda_mean_squared_action():
    cfg = LearnerConfig(algo="td3", action_penalty=0.3, **TINY)
    state, batch = _state(cfg), _batch(7)
    loss = actor_loss(state.actor_params, cfg, state.critic_params, batch.obs, ACT)
    action = np_actor(state.actor_params, batch.obs)
    q = np_critics(state.critic_params, np.asarray(batch.obs), action)
    want = -q[0].mean() + 0.3 * (action**2).sum(-1).mean()
    np.testing.assert_allclose(float(loss), want, rtol=1e-5)
    with pytest.raises(ValueError, match="action_penalty"):
        LearnerConfig(action_penalty=-0.1)


def test_polyak_is_tau_online_plus_one_minus_tau_target():
    rng = np.random.default_rng(8)
    target = {"a": rng.normal(size=(3, 4)), "b": {"c": rng.normal(size=5)}}
    online = {"a": rng.normal(size=(3, 4)), "b": {"c": rng.normal(size=5)}}
    out = polyak(jax.tree.map(jnp.asarray, target), jax.tree.map(jnp.asarray, online), 0.1)
    np.testing.assert_allclose(out["a"], 0.1 * online["a"] + 0.9 * target["a"], rtol=1e-6)
    np.testing.assert_allclose(out["b"]["c"], 0.1 * online["b"]["c"] + 0.9 * target["b"]["c"],
                               rtol=1e-6)
    assert _leaves_equal(polyak(target, online, 1.0), online)


# --- update schedule -----------------------------------------------------------------------
def _assert_targets_followed(new, old, tau: float) -> None:
    """Each target network of ``new`` is tau x its online network in ``new`` plus (1 - tau) x
    the target of ``old`` (Algorithm 1, lines 16-17; tau 0: the targets stayed put)."""
    for online, target in (("critic_params", "target_critic_params"),
                           ("actor_params", "target_actor_params")):
        for got, o, t in zip(jax.tree.leaves(getattr(new, target)),
                             jax.tree.leaves(getattr(new, online)),
                             jax.tree.leaves(getattr(old, target)), strict=True):
            np.testing.assert_allclose(got, tau * np.asarray(o) + (1 - tau) * np.asarray(t),
                                       rtol=1e-5, atol=1e-7)


def _learner_and_update(cfg: LearnerConfig):
    """A fresh learner of ``cfg`` and its jit'd ``update`` without normalisation."""
    normalizer = Normalizer.create(OBS, enabled=False)
    return (init_learner(jax.random.PRNGKey(0), cfg, OBS, ACT),
            jax.jit(lambda s, b, k: update(cfg, s, b, normalizer, k)))


@pytest.mark.parametrize("algo, actor_updates", [("td3", (0, 2, 4)), ("ddpg", tuple(range(6)))])
def test_policy_delay_schedules_actor_and_target_updates(algo, actor_updates):
    cfg = LearnerConfig(algo=algo, policy_delay=2, tau=0.1, **TINY)
    state, step = _learner_and_update(cfg)
    for i in range(6):
        new, info = step(state, _batch(10 + i), jax.random.PRNGKey(i))
        moved = i in actor_updates
        assert int(new.updates) == i + 1
        assert float(info["actor_updated"]) == float(moved)
        assert not _leaves_equal(new.critic_params, state.critic_params)  # every update
        for name in ("actor_params", "target_actor_params", "target_critic_params"):
            assert _leaves_equal(getattr(new, name), getattr(state, name)) != moved, (i, name)
        if moved:  # targets track the freshly updated online networks (lines 16-17)
            _assert_targets_followed(new, state, 0.1)
        else:
            assert float(info["actor_loss"]) == 0.0
        state = new
    assert step._cache_size() == 1


@pytest.mark.parametrize("algo, actor_updates", [("td3", (4,)), ("ddpg", (3, 4, 5))])
def test_critic_warmup_holds_the_actor_while_the_targets_follow(algo, actor_updates):
    """critic_warmup = 3: the actor and its optimiser stay put for the first 3 updates; the
    targets still move on schedule (every update for DDPG, every 2nd for TD3), towards the
    new critic and the unchanged actor; then the schedule is the usual one."""
    cfg = LearnerConfig(algo=algo, policy_delay=2, tau=0.1, critic_warmup=3, **TINY)
    state, step = _learner_and_update(cfg)
    for i in range(6):
        new, info = step(state, _batch(10 + i), jax.random.PRNGKey(i))
        moved = i in actor_updates
        periodic = i % cfg.effective_policy_delay == 0
        assert float(info["actor_updated"]) == float(moved)
        assert _leaves_equal(new.actor_params, state.actor_params) != moved, i
        assert _leaves_equal(new.actor_opt_state, state.actor_opt_state) != moved, i
        _assert_targets_followed(new, state, 0.1 if periodic else 0.0)
        state = new
    with pytest.raises(ValueError, match="critic_warmup"):
        LearnerConfig(critic_warmup=-1)


def _adam_steps(opt, n: int) -> np.ndarray:
    """The sizes of ``opt``'s first ``n`` steps on one parameter under a constant gradient,
    where Adam's bias-corrected direction is 1 and each step is the learning rate itself."""
    params, grad = jnp.zeros(()), jnp.ones(())
    state, sizes = opt.init(params), []
    for _ in range(n):
        step, state = opt.update(grad, state, params)
        sizes.append(-float(step))
    return np.array(sizes)


def test_learning_rates_decay_linearly_over_the_learner_updates():
    cfg = LearnerConfig(algo="td3", policy_delay=2, critic_lr=1e-2, actor_lr=2e-2,
                        lr_decay_updates=10, lr_final_fraction=0.1, **TINY)
    t = np.arange(13)
    np.testing.assert_allclose(_adam_steps(critic_optimizer(cfg), 13),
                               1e-2 * (1 - 0.9 * np.minimum(t, 10) / 10), rtol=1e-4)
    # The actor steps once in policy_delay updates: its decay spans 5 of its own steps.
    np.testing.assert_allclose(_adam_steps(actor_optimizer(cfg), 7),
                               2e-2 * (1 - 0.9 * np.minimum(t[:7], 5) / 5), rtol=1e-4)
    constant = LearnerConfig(critic_lr=1e-2, **TINY)
    np.testing.assert_allclose(_adam_steps(critic_optimizer(constant), 4), 1e-2, rtol=1e-4)
    # Without the decay the optimiser state is plain Adam's, as in checkpoints written before
    # the option existed; with it the state also counts the schedule's steps.
    plain = init_learner(jax.random.PRNGKey(0), constant, OBS, ACT)
    adam = optax.adam(1e-2).init(plain.critic_params)
    assert jax.tree.structure(plain.critic_opt_state) == jax.tree.structure(adam)
    state, step = _learner_and_update(cfg)
    for i in range(3):
        state, _ = step(state, _batch(20 + i), jax.random.PRNGKey(i))
    counts = [int(x) for x in jax.tree.leaves(state.critic_opt_state) if x.ndim == 0]
    assert counts and set(counts) == {3}
    for bad in ({"lr_decay_updates": -1}, {"lr_final_fraction": 0.0},
                {"lr_final_fraction": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LearnerConfig(**bad)


def test_update_normalises_obs_and_next_obs():
    """Updating on raw observations with statistics equals updating on pre-normalised ones."""
    cfg = LearnerConfig(algo="td3", target_noise=0.0, **TINY)
    state, batch = _state(cfg), _batch(20)
    normalizer = Normalizer(jnp.linspace(-1, 1, OBS), jnp.linspace(0.5, 4, OBS), jnp.array(100.0))
    pre = batch.replace(obs=normalizer.apply(batch.obs), next_obs=normalizer.apply(batch.next_obs))
    key = jax.random.PRNGKey(0)
    a, info_a = update(cfg, state, batch, normalizer, key)
    b, info_b = update(cfg, state, pre, Normalizer.create(OBS, enabled=False), key)
    np.testing.assert_allclose(info_a["critic_loss"], info_b["critic_loss"], rtol=1e-5)
    for x, y in zip(jax.tree.leaves((a.actor_params, a.critic_params)),
                    jax.tree.leaves((b.actor_params, b.critic_params)), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)


# --- replay buffer -------------------------------------------------------------------------
def _numbered(start: int, n: int) -> Transition:
    """n transitions whose every field holds its serial number start..start+n-1."""
    k = jnp.arange(start, start + n, dtype=jnp.float32)
    return Transition(obs=jnp.tile(k[:, None], (1, 2)), action=-k[:, None], reward=k,
                      next_obs=jnp.tile(k[:, None], (1, 2)) + 0.5, discount=k)


def test_replay_buffer_wraps_around_overwriting_the_oldest():
    buffer = ReplayBuffer.create(5, obs_size=2, action_size=1)
    assert buffer.capacity == 5 and int(buffer.size) == 0
    buffer = buffer.add(_numbered(0, 3))
    assert (int(buffer.insert), int(buffer.size)) == (3, 3)
    np.testing.assert_array_equal(buffer.data.reward, [0, 1, 2, 0, 0])
    buffer = jax.jit(ReplayBuffer.add)(buffer, _numbered(3, 3))
    assert (int(buffer.insert), int(buffer.size)) == (1, 5)
    np.testing.assert_array_equal(buffer.data.reward, [5, 1, 2, 3, 4])  # 0 was the oldest
    np.testing.assert_array_equal(buffer.data.action[:, 0], [-5, -1, -2, -3, -4])
    np.testing.assert_array_equal(buffer.data.next_obs[:, 1], [5.5, 1.5, 2.5, 3.5, 4.5])
    buffer = buffer.add(_numbered(6, 5))  # exactly one capacity: everything replaced
    assert (int(buffer.insert), int(buffer.size)) == (1, 5)
    np.testing.assert_array_equal(buffer.data.reward, [10, 6, 7, 8, 9])


def test_replay_buffer_samples_only_filled_entries():
    buffer = ReplayBuffer.create(100, obs_size=2, action_size=1).add(_numbered(1, 10))
    sample = jax.jit(lambda b, k: b.sample(k, 2000))(buffer, jax.random.PRNGKey(0))
    reward = np.asarray(sample.reward)
    assert set(np.unique(reward)) == set(range(1, 11))  # every filled row, nothing else
    np.testing.assert_array_equal(sample.obs[:, 0], reward)  # rows stay whole
    np.testing.assert_array_equal(sample.action[:, 0], -reward)
    np.testing.assert_array_equal(sample.next_obs[:, 1], reward + 0.5)
    counts = np.bincount(reward.astype(int))[1:]
    assert counts.min() > 120  # uniform: 200 expected per row


def test_replay_buffer_rejects_too_many_transitions_and_no_capacity():
    buffer = ReplayBuffer.create(4, obs_size=2, action_size=1)
    with pytest.raises(ValueError, match="capacity 4"):
        buffer.add(_numbered(0, 5))
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer.create(0, obs_size=2, action_size=1)


# --- normaliser ----------------------------------------------------------------------------
def test_normalizer_matches_numpy_over_concatenated_batches():
    rng = np.random.default_rng(0)
    batches = [rng.normal(loc=[1.0, -3.0, 10.0], scale=[0.1, 2.0, 5.0], size=(n, 3))
               for n in (1, 7, 64, 3, 200)]
    norm = Normalizer.create(3)
    step = jax.jit(Normalizer.update)
    for b in batches:
        norm = step(norm, jnp.asarray(b, jnp.float32))
    data = np.concatenate(batches)
    assert float(norm.count) == len(data)
    np.testing.assert_allclose(norm.mean, data.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(norm.var, data.var(0), rtol=1e-4)
    x = jnp.asarray(data[:5], jnp.float32)
    expected = np.clip((data[:5] - data.mean(0)) / np.sqrt(data.var(0) + 1e-8), -10, 10)
    np.testing.assert_allclose(norm.apply(x), expected, rtol=1e-4, atol=1e-4)
    far = jnp.asarray([[1e3, -1e3, 10.0]], jnp.float32)
    np.testing.assert_allclose(norm.apply(far)[0, :2], [10.0, -10.0])  # clipped to +-10


def test_disabled_normalizer_is_the_identity():
    norm = Normalizer.create(3, enabled=False)
    x = jnp.asarray(np.random.default_rng(1).normal(size=(4, 3)) * 50, jnp.float32)
    assert norm.update(x) is norm
    np.testing.assert_array_equal(norm.apply(x), x)


# --- probe tasks: a correct learner solves them in seconds ---------------------------------
def _bandit(key: jax.Array, n: int):
    """One step: s ~ U[-1, 1]^2, r = -|a - a*(s)|^2 with a*(s) = 0.8 (s_2, s_1), terminal."""
    ks, ka = jax.random.split(key)
    s = jax.random.uniform(ks, (n, 2), minval=-1, maxval=1)
    a = jax.random.uniform(ka, (n, 2), minval=-1, maxval=1)
    r = -((a - 0.8 * s[:, ::-1]) ** 2).sum(-1)
    data = Transition(obs=s, action=a, reward=r, next_obs=s, discount=jnp.zeros(n))
    probe = jax.random.uniform(jax.random.PRNGKey(99), (1000, 2), minval=-1, maxval=1)
    return data, probe, 0.8 * probe[:, ::-1]


def _chain(key: jax.Array, n: int):
    """Two steps, obs (c, x, phase). From (c, 0, 0) action a leads to (c, a, 1) with reward 0;
    from there any action ends the episode with reward -(x - 0.8 c)^2. The best first action
    0.8 c is learnable only by bootstrapping through the target networks."""
    kc, k0, k1 = jax.random.split(key, 3)
    c = jax.random.uniform(kc, (n,), minval=-1, maxval=1)
    a0 = jax.random.uniform(k0, (n, 1), minval=-1, maxval=1)
    a1 = jax.random.uniform(k1, (n, 1), minval=-1, maxval=1)
    zero, one = jnp.zeros(n), jnp.ones(n)
    s0, s1 = jnp.stack([c, zero, zero], -1), jnp.stack([c, a0[:, 0], one], -1)
    first = Transition(obs=s0, action=a0, reward=zero, next_obs=s1, discount=one)
    second = Transition(obs=s1, action=a1, reward=-(a0[:, 0] - 0.8 * c) ** 2, next_obs=s1,
                        discount=zero)
    data = jax.tree.map(lambda x, y: jnp.concatenate([x, y]), first, second)
    probe_c = jnp.linspace(-1, 1, 101)
    probe = jnp.stack([probe_c, 0 * probe_c, 0 * probe_c], -1)
    return data, probe, 0.8 * probe_c[:, None]


PROBES = [(algo, task, {}) for algo in ("ddpg", "td3") for task in (_bandit, _chain)] + [
    # The chain's returns lie in [-3.24, 0]; its value is learnt only through the projection.
    ("td3", _chain, {"critic_atoms": 51, "critic_v_min": -4.0, "critic_v_max": 1.0})]


@pytest.mark.parametrize("algo, task, extra", PROBES,
                         ids=["ddpg-bandit", "ddpg-chain", "td3-bandit", "td3-chain",
                              "td3-distributional-chain"])
def test_learner_solves_probe_task(algo, task, extra):
    data, probe, best = task(jax.random.PRNGKey(0), 2048)
    obs_size, action_size = data.obs.shape[1], data.action.shape[1]
    cfg = LearnerConfig(algo=algo, actor_hidden=(64, 64), critic_hidden=(64, 64),
                        actor_lr=1e-3, critic_lr=1e-3, gamma=0.9, tau=0.05, **extra)
    buffer = ReplayBuffer.create(8192, obs_size, action_size).add(data)
    normalizer = Normalizer.create(obs_size).update(data.obs)
    state = init_learner(jax.random.PRNGKey(1), cfg, obs_size, action_size)

    def error(state):
        action = policy_action(cfg, state.actor_params, normalizer.apply(probe), action_size)
        return float(jnp.abs(action - best).mean())

    @jax.jit
    def train(state, key):
        def one(state, key):
            k_sample, k_update = jax.random.split(key)
            return update(cfg, state, buffer.sample(k_sample, 128), normalizer, k_update)
        return jax.lax.scan(one, state, jax.random.split(key, 2000))

    before = error(state)
    state, infos = train(state, jax.random.PRNGKey(2))
    assert before > 0.25
    assert error(state) < 0.1, (before, error(state))
    assert int(state.updates) == 2000
    assert float(infos["actor_updated"].sum()) == (1000 if algo == "td3" else 2000)
