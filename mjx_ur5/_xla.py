"""Process-level XLA settings that must be in place before JAX initialises a backend."""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
from importlib import metadata

# MJX on XLA's CPU backend is about 100x slower with the new fusion emitters (jaxlib 0.9-0.10;
# upstream jax-ml/jax #26145; docs/results.md, "Environment throughput"). The flag only touches the
# CPU backend, but jaxlib 0.11 no longer knows it and aborts on unknown XLA flags, so it is set
# only for the jaxlib releases that accept it.
CPU_FAST_FLAG = "--xla_cpu_use_fusion_emitters=false"
FLAG_JAXLIB_RANGE = ((0, 5), (0, 11))  # [first, last) jaxlib (major, minor) that take it
# On a GPU, XLA autotunes every matrix product of a program over Triton kernel configurations,
# compiling each candidate; for the GPU preset's training iteration that is most of its
# compile. With Triton's matrix kernels off, cuBLAS serves the products: the iteration
# compiles in about half the time and runs about 12% slower, and a cold run reaches its
# held-out thresholds sooner (docs/results.md, "Start-up and compilation"). The flag touches
# only the GPU backend; every jaxlib in the tested range accepts it.
GPU_FAST_START_FLAG = "--xla_gpu_enable_triton_gemm=false"


def jaxlib_version() -> tuple[int, int] | None:
    """(major, minor) of the installed jaxlib, read without importing it; None if absent."""
    try:
        parts = metadata.version("jaxlib").split(".")
        return int(parts[0]), int(parts[1])
    except (metadata.PackageNotFoundError, ValueError, IndexError):
        return None


def default_xla_flags(version: tuple[int, int] | None) -> str:
    """XLA_FLAGS for jaxlib ``version``: the GPU start-up flag, and the CPU flag where that
    jaxlib accepts it."""
    cpu = version is not None and FLAG_JAXLIB_RANGE[0] <= version < FLAG_JAXLIB_RANGE[1]
    return " ".join([CPU_FAST_FLAG] * cpu + [GPU_FAST_START_FLAG])


def configure_xla(version: tuple[int, int] | None = None) -> bool:
    """Set XLA_FLAGS to ``default_xla_flags`` unless the user chose XLA_FLAGS themselves (an
    empty XLA_FLAGS keeps XLA's own defaults).

    Returns True if this call set XLA_FLAGS. Must run before JAX creates its first client.
    """
    if "XLA_FLAGS" in os.environ:
        return False
    os.environ["XLA_FLAGS"] = default_xla_flags(jaxlib_version() if version is None
                                                else version)
    return True


# Persistent XLA compilation cache for train.py and eval.py. Compiling the training iteration
# is most of a short run's wall-clock; a second run with the same shapes and settings loads
# the compiled executables from here instead (what is left is tracing). JAX keys each entry
# by the program, the compile options, the device and the jax/jaxlib versions, so a stale
# entry is never used.
CACHE_ENV = "MJX_UR5_COMPILE_CACHE"


def default_compile_cache() -> str:
    """``$MJX_UR5_COMPILE_CACHE`` if set (empty: no cache), else ``~/.cache/mjx_ur5/xla``."""
    if CACHE_ENV in os.environ:
        return os.environ[CACHE_ENV]
    return os.path.join(os.path.expanduser("~"), ".cache", "mjx_ur5", "xla")


def enable_compile_cache(path: str) -> str | None:
    """Keep compiled programs under ``path`` (created if missing); '' turns the cache off.

    A user's own ``JAX_COMPILATION_CACHE_DIR`` wins over ``path``. Returns the directory in
    use, or None. Must run before the first compilation to take effect for it.
    """
    import jax  # after configure_xla: importing jax does not start a backend

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    if not path:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        raise ValueError(f"cannot create the compilation cache directory {path!r} ({err}); "
                         f"pass --compile-cache '' to run without it") from err
    # JAX caches every program that took at least a second to compile (its default); the
    # training iteration and the evaluator take 6-58 s.
    jax.config.update("jax_compilation_cache_dir", path)
    return path


def add_compile_cache_flag(parser) -> None:
    """``--compile-cache DIR``: a process setting, not part of the run's configuration."""
    parser.add_argument("--compile-cache", default=default_compile_cache(), metavar="DIR",
                        help="keep compiled XLA programs here so that a later run with the "
                             "same settings skips most of its compile time; '' turns it off "
                             "(env MJX_UR5_COMPILE_CACHE sets the default)")


def apply_compile_cache(parser, args) -> None:
    """``enable_compile_cache(args.compile_cache)``; a bad directory is ``parser``'s one-line
    error (exit 2)."""
    try:
        enable_compile_cache(args.compile_cache)
    except ValueError as err:
        parser.error(str(err))


# mujoco.mjx prints one line per optional GPU backend it cannot import (warp, mujoco_warp) on
# every import; this package does not use them.
MJX_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")
log = logging.getLogger("mjx_ur5")


def import_mjx_quietly() -> None:
    """Import ``mujoco.mjx`` with its MJX_NOTICES lines sent to the ``mjx_ur5`` logger (debug
    level) instead of stdout; anything else it prints is passed on, and errors propagate."""
    buffer = io.StringIO()
    try:
        with contextlib.redirect_stdout(buffer):
            import mujoco.mjx  # noqa: F401
    finally:
        for line in buffer.getvalue().splitlines(keepends=True):
            if line.startswith(MJX_NOTICES):
                log.debug("mujoco.mjx: %s", line.rstrip())
            else:
                sys.stdout.write(line)


def quiet_library_logs(verbose: bool = False) -> None:
    """Keep the log records of Orbax (its ``absl`` logger) out of the terminal; errors reach
    the user as the one-line messages of the exceptions they come with. ``verbose`` shows
    Orbax's records from INFO up and this package's debug records (MJX_NOTICES)."""
    logging.getLogger("absl").setLevel(logging.INFO if verbose else logging.CRITICAL + 1)
    if verbose:
        logging.basicConfig(format="%(name)s: %(message)s")
        log.setLevel(logging.DEBUG)


def add_verbose_flag(parser) -> None:
    """``--verbose``: show the libraries' log records (``quiet_library_logs``)."""
    parser.add_argument("--verbose", action="store_true",
                        help="show Orbax's log records and MuJoCo MJX's import notices, "
                             "which are kept out of the terminal by default")
