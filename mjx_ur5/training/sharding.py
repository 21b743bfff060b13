"""Data-parallel training over several devices, of one host or of several, with jax.sharding.

A run with ``TrainConfig.devices`` D > 1 trains on a ``Mesh`` of D devices along one axis,
``'data'``:

  sharded along the env axis   env states, observations, episode returns, the replay buffer
                               (device d holds envs d*n .. (d+1)*n - 1, n = num_envs / D, and
                               its own buffer of buffer_size / D transitions)
  replicated                   networks, targets, optimisers, the policy's moving average,
                               the normaliser, the RNG key, the counters

The whole iteration is one program: ``shard_map`` of the single-device iteration body
(``loop.iteration_fn`` with ``axis_name='data'``) in which every device steps its envs, writes
its buffer shard, samples batch_size / D transitions from it per update, and averages its
gradients with the others' (``lax.pmean``); the normaliser sums counts and sums over the
devices (``lax.psum``), so every device applies the same update to the same parameters.

What is identical to the single-device run of the same seed, and what is only statistically
equal (tests/test_sharding.py tests both):

  identical      the initial state (parameters, optimisers, env states, normaliser); the
                 exploration noise and warm-up actions of every env (each device draws the
                 whole batch's noise from the shared key and keeps its rows); in the
                 warm-up, the observations, rewards and stored transitions (the buffer holds
                 the same rows, grouped by device)
  same maths     the physics state behind those observations agrees to rounding (XLA
                 vectorises n envs and num_envs envs apart), so trajectories may part at
                 rounding level later; one update on the D shares of a minibatch equals (to
                 rounding) the single-device update on the whole minibatch; the normaliser's
                 statistics equal (to rounding) those of the single-device run
  statistical    which transitions a minibatch holds (batch_size / D uniform draws from each
                 shard rather than batch_size from the whole buffer) and the TD3 smoothing
                 noise use other keys, so once updates begin the runs are two samples of the
                 same training, not the same numbers
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, SingleDeviceSharding
from jax.sharding import PartitionSpec as P

from mjx_ur5.config import RunConfig
from mjx_ur5.env.reach import UR5Reach
from mjx_ur5.training.loop import TrainState, _init_train_state, init_program, iteration_fn

AXIS = "data"


class DeviceError(ValueError):
    """The devices asked for are not there (count, or a multi-process run's layout)."""


def resolve_devices(devices: int) -> int:
    """The device count a run trains on: ``devices``, or for 0 every device of every process
    (a single-process CPU run: 1)."""
    if devices == 0:
        if jax.default_backend() == "cpu" and jax.process_count() == 1:
            return 1
        return jax.device_count()
    return devices


def make_mesh(devices: int) -> Mesh:
    """A 1-D mesh (axis 'data') over the first ``devices`` devices; DeviceError when there are
    fewer, or when a multi-process run would leave a process's devices out."""
    available = jax.devices()
    if devices > len(available):
        raise DeviceError(f"--devices {devices} asks for more devices than the "
                          f"{len(available)} {jax.default_backend()} devices found "
                          f"({jax.process_count()} process(es)); on a CPU, set XLA_FLAGS="
                          f"--xla_force_host_platform_device_count={devices} to split it")
    if jax.process_count() > 1 and devices != len(available):
        raise DeviceError(f"a run of {jax.process_count()} processes trains on all their "
                          f"{len(available)} devices; got --devices {devices}")
    return Mesh(np.array(available[:devices]), (AXIS,))


def state_specs(state: TrainState) -> TrainState:
    """PartitionSpecs of a TrainState (of arrays or shapes): env axis sharded, the rest
    replicated. Zero-size leaves (MJX's empty fields, e.g. ``act`` (num_envs, 0)) are
    replicated: JAX places them so whatever it is asked, and they hold nothing."""
    def rep(tree):
        return jax.tree.map(lambda _: P(), tree)

    def shard(tree):
        return jax.tree.map(lambda x: P() if _empty(x) else P(AXIS), tree)

    return state.replace(
        learner=rep(state.learner), policy_params=rep(state.policy_params),
        buffer=state.buffer.replace(data=shard(state.buffer.data), insert=P(), size=P()),
        normalizer=rep(state.normalizer), env_state=shard(state.env_state),
        episode_return=P(AXIS), rng=P(), env_steps=P(), iteration=P())


def state_shardings(state: TrainState, mesh: Mesh) -> TrainState:
    return jax.tree.map(lambda spec: NamedSharding(mesh, spec), state_specs(state),
                        is_leaf=lambda x: isinstance(x, P))


def plan_sharded_train_state(env: UR5Reach, cfg: RunConfig, mesh: Mesh
                             ) -> tuple[TrainState, Callable[[], TrainState]]:
    """``loop.plan_train_state`` for a mesh: the state's shapes with their shardings, and a
    function that builds it (one program whose outputs land sharded)."""
    key = np.asarray(jax.random.PRNGKey(cfg.train.seed))
    out_info = init_program(env, cfg).trace(key).out_info
    shardings = state_shardings(out_info, mesh)
    shapes = jax.tree.map(lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh),
                          out_info, shardings)
    program = jax.jit(lambda k: _init_train_state(env, cfg, k),
                      in_shardings=NamedSharding(mesh, P()), out_shardings=shardings)
    return shapes, lambda: program(key)


def make_sharded_iteration(env: UR5Reach, cfg: RunConfig, mesh: Mesh
                           ) -> Callable[[TrainState], tuple]:
    """The jit'd iteration ``TrainState -> (TrainState, metrics)`` over ``mesh``, state donated;
    the metrics come back replicated (sums and means over every device's envs)."""
    iteration = iteration_fn(env, cfg, axis_name=AXIS)
    shape = jax.eval_shape(lambda k: _init_train_state(env, cfg, k),
                           jax.ShapeDtypeStruct((2,), np.uint32))
    specs = state_specs(shape)
    shards = cfg.train.devices

    def resize(ts, local: bool):
        """The zero-size env leaves (replicated, so of num_envs rows inside the body) with
        this device's num_envs / devices rows, and back."""
        def one(x, spec):
            if not _empty(x) or spec != P() or x.ndim == 0:
                return x
            rows = x.shape[0] // shards if local else x.shape[0] * shards
            return jnp.zeros((rows,) + x.shape[1:], x.dtype)
        return ts.replace(env_state=jax.tree.map(one, ts.env_state, specs.env_state))

    def body(ts):
        ts, metrics = iteration(resize(ts, local=True))
        return resize(ts, local=False), metrics

    sharded = jax.shard_map(body, mesh=mesh, in_specs=(specs,), out_specs=(specs, P()),
                            check_vma=False)
    return jax.jit(sharded, donate_argnums=0)


def _empty(x) -> bool:
    return getattr(x, "size", 1) == 0


def first_local(tree):
    """Each (replicated) array of ``tree`` as its copy on this process's first device: what
    the held-out evaluation, run on one device, reads."""
    return jax.tree.map(lambda x: x.addressable_data(0), tree)


def local_shapes(tree):
    """ShapeDtypeStructs of ``tree`` placed on this process's first device."""
    placement = SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=placement),
                        tree)


def is_primary() -> bool:
    """True in process 0, which alone logs, evaluates and writes the run's files."""
    return jax.process_index() == 0


def agree(flag: bool, code: int) -> tuple[bool, int]:
    """Process 0's ``(flag, code)`` in every process (a multi-process run's stop decision)."""
    if jax.process_count() == 1:
        return flag, code
    from jax.experimental import multihost_utils
    got = multihost_utils.broadcast_one_to_all(np.array([int(flag), code], np.int32))
    return bool(got[0]), int(got[1])


def barrier(name: str) -> None:
    """Every process waits here for the others (nothing in a single-process run)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)


def initialize_distributed(coordinator_address: str | None, num_processes: int | None,
                           process_id: int | None) -> bool:
    """``jax.distributed.initialize`` when a coordinator address is given (flag, else
    ``JAX_COORDINATOR_ADDRESS``), with the process count and id (flags, else
    ``JAX_NUM_PROCESSES`` / ``JAX_PROCESS_ID``); on the CPU with the gloo collectives. Must
    run before JAX starts a backend. Returns True if it initialised."""
    import os
    address = coordinator_address or os.environ.get("JAX_COORDINATOR_ADDRESS")
    if not address:
        return False
    if num_processes is None and os.environ.get("JAX_NUM_PROCESSES"):
        num_processes = int(os.environ["JAX_NUM_PROCESSES"])
    if process_id is None and os.environ.get("JAX_PROCESS_ID"):
        process_id = int(os.environ["JAX_PROCESS_ID"])
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(address, num_processes, process_id)
    # Arrays made without a device (MJX's model and data among them) go to this process's
    # own first device, not to process 0's.
    jax.config.update("jax_default_device", jax.local_devices()[0])
    return True
