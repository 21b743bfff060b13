"""Session fixtures: each environment is built, and each of its functions jit-compiled, once.

Compilation dominates the cost of these tests on a 2-core CPU, so every test shares the same
few compiled functions, with the same shapes, and the batched rollouts that several tests
inspect are run once per session.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

# train.py and eval.py keep a persistent compilation cache under ~/.cache by default; the tests
# leave the user's home alone (test_training shares its own cache with its subprocesses).
os.environ.setdefault("MJX_UR5_COMPILE_CACHE", "")
# One persistent XLA cache for the session and the processes it starts, removed at its end:
# tests that build the same env or benchmark apart from one another (and in subprocesses)
# compile the same programs, which XLA then compiles once. Set before JAX reads it on import;
# the race and compile-time benchmarks take it out of their workers' environment themselves.
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="mjx-ur5-tests-xla-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], True)

# The tests compile far more than they run: XLA's CPU backend compiles their programs with
# LLVM at -O0 and without its expensive passes, which costs run time that these short
# rollouts barely pay. Appended to the package's own flags (set on import, before any
# backend starts); a user's XLA_FLAGS are left as they are. Results differ from the
# optimised programs' by rounding (which training carries on), and tests that compare two
# programs compiled apart allow for it (docs/design.md, "Tests").
TEST_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
USER_XLA_FLAGS = "XLA_FLAGS" in os.environ
import mjx_ur5  # noqa: E402,F401,I001  (sets the package's XLA flags)

if not USER_XLA_FLAGS:
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAGS}".strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from jax.experimental.compilation_cache import compilation_cache  # noqa: E402

if os.environ.get("MJX_UR5_TEST_COMPILE_LOG"):   # opt-in: tests/compile_log.py says what
    import compile_log  # noqa: E402

    compile_log.start(os.environ["MJX_UR5_TEST_COMPILE_LOG"])

from support import (  # noqa: E402
    NUM_ENVS,
    ROLLOUT_STEPS,
    Batch,
    CountingJit,
    HeldRandomPolicy,
    IKPolicy,
    rollout,
)

from mjx_ur5.env import make_env  # noqa: E402


@pytest.fixture(scope="module")
def xla_cache(tmp_path_factory):
    """A persistent XLA cache for one module's tests and the processes they start (their
    environments name it), shared between modules and switched back off after each."""
    path = tmp_path_factory.getbasetemp() / "xla-cache"
    previous = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(path))
    yield path
    jax.config.update("jax_compilation_cache_dir", previous)
    compilation_cache.reset_cache()


@pytest.fixture(scope="session")
def env():
    """The default environment ('absolute' actions)."""
    return make_env()


@pytest.fixture(scope="session")
def reset(env):
    """``jax.jit(env.reset)`` of one environment, counting its traces."""
    return CountingJit(env.reset)


@pytest.fixture(scope="session")
def step(env):
    """``jax.jit(env.step)`` of one environment, counting its traces."""
    return CountingJit(env.step)


@pytest.fixture(scope="session")
def batch(env):
    """NUM_ENVS default environments behind AutoResetVmap."""
    return Batch.of(env, NUM_ENVS)


@pytest.fixture(scope="session")
def delta_batch():
    """NUM_ENVS 'delta'-mode environments behind AutoResetVmap."""
    return Batch.of(make_env(action_mode="delta"), NUM_ENVS)


@pytest.fixture(scope="session", params=["absolute", "delta"])
def random_rollout(request):
    """Held random actions in both action modes, NUM_ENVS x ROLLOUT_STEPS."""
    b = request.getfixturevalue("batch" if request.param == "absolute" else "delta_batch")
    policy = HeldRandomPolicy(NUM_ENVS, b.env.action_size, seed=11)
    return b, rollout(b, jax.random.PRNGKey(11), policy, ROLLOUT_STEPS)


@pytest.fixture(scope="session")
def constant_rollout(batch):
    """Constant absolute actions: +1 in the first quarter of the envs, -1 in the second, a
    random constant in [-1, 1]^4 in the other half."""
    actions = np.random.default_rng(5).uniform(-1.0, 1.0, (NUM_ENVS, batch.env.action_size))
    quarter = NUM_ENVS // 4
    actions[:quarter], actions[quarter:2 * quarter] = 1.0, -1.0
    return rollout(batch, jax.random.PRNGKey(5), lambda t, s: actions, ROLLOUT_STEPS)


@pytest.fixture(scope="session")
def ik_rollout(batch):
    """Every episode driven to its target by the IK solution: staggered terminations."""
    return rollout(batch, jax.random.PRNGKey(3), IKPolicy(batch.env.cfg, NUM_ENVS),
                   ROLLOUT_STEPS)


@pytest.fixture(scope="session")
def still_rollout(delta_batch):
    """Zero 'delta' actions: every arm holds its start, every episode runs to its time limit."""
    actions = np.zeros((NUM_ENVS, delta_batch.env.action_size))
    return rollout(delta_batch, jax.random.PRNGKey(7), lambda t, s: actions, ROLLOUT_STEPS)
