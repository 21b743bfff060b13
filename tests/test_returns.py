"""n-step transitions against returns summed by hand on a small chunk."""

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_ur5.learner.replay import Transition
from mjx_ur5.learner.returns import n_step_transitions


def _chunk(rewards, terminated, truncated):
    """One env's chunk: s_t = t (so next_obs of step t is t + 1), given rewards and ends."""
    t = len(rewards)
    obs = np.arange(t, dtype=np.float32)[:, None, None]          # (T, 1 env, 1)
    chunk = Transition(obs=jnp.asarray(obs), action=jnp.zeros((t, 1, 1)),
                       reward=jnp.asarray(rewards, jnp.float32)[:, None],
                       next_obs=jnp.asarray(obs + 1.0),
                       discount=1.0 - jnp.asarray(terminated, jnp.float32)[:, None])
    done = jnp.maximum(jnp.asarray(terminated, jnp.float32), jnp.asarray(truncated, jnp.float32))
    return chunk, done[:, None]


def test_one_step_is_identity():
    chunk, done = _chunk([1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 0])
    out = n_step_transitions(chunk, done, 0.9, 1)
    np.testing.assert_array_equal(out.reward, chunk.reward)
    np.testing.assert_array_equal(out.discount, chunk.discount)


def test_three_step_sums_cut_at_chunk_end():
    g = 0.5
    chunk, done = _chunk([1.0, 2.0, 4.0, 8.0], [0, 0, 0, 0], [0, 0, 0, 0])
    out = n_step_transitions(chunk, done, g, 3)
    # t=0: 1 + g*2 + g^2*4, bootstrap from s_3 with gamma*discount = g^3
    expected_r = [1 + g * 2 + g * g * 4, 2 + g * 4 + g * g * 8, 4 + g * 8, 8]
    np.testing.assert_allclose(out.reward[:, 0], expected_r, rtol=1e-6)
    np.testing.assert_allclose(out.next_obs[:, 0, 0], [3, 4, 4, 4])
    np.testing.assert_allclose(out.discount[:, 0], [g * g, g * g, g, 1.0], rtol=1e-6)


def test_arrival_stops_the_sum_and_the_bootstrap():
    g = 0.9
    # Arrival at step 1: its return ends there, with discount 0; a new episode starts at 2.
    chunk, done = _chunk([1.0, 10.0, 3.0, 5.0], [0, 1, 0, 0], [0, 0, 0, 0])
    out = n_step_transitions(chunk, done, g, 3)
    np.testing.assert_allclose(out.reward[:, 0], [1 + g * 10, 10, 3 + g * 5, 5], rtol=1e-6)
    np.testing.assert_allclose(out.discount[:, 0], [0.0, 0.0, g, 1.0], rtol=1e-6)
    np.testing.assert_allclose(out.next_obs[:, 0, 0], [2, 2, 4, 4])


def test_time_limit_stops_the_sum_but_bootstraps():
    g = 0.9
    chunk, done = _chunk([1.0, 2.0, 3.0], [0, 0, 0], [1, 0, 0])   # truncated at step 0
    out = n_step_transitions(chunk, done, g, 2)
    np.testing.assert_allclose(out.reward[:, 0], [1.0, 2 + g * 3, 3.0], rtol=1e-6)
    np.testing.assert_allclose(out.discount[:, 0], [1.0, g, 1.0], rtol=1e-6)
    np.testing.assert_allclose(out.next_obs[:, 0, 0], [1, 3, 3])


def test_bad_n():
    chunk, done = _chunk([1.0], [0], [0])
    with pytest.raises(ValueError, match="n-step"):
        n_step_transitions(chunk, done, 0.9, 0)
