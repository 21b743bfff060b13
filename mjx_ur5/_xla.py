"""Process-level XLA settings that must be in place before JAX initialises a backend."""

from __future__ import annotations

import os
from importlib import metadata

# MJX on XLA's CPU backend is ~100x slower with the new fusion emitters (measured with jaxlib
# 0.9-0.10 in ../shared/FIELD-NOTES.md; upstream jax-ml/jax #26145). The flag only touches the
# CPU backend, but jaxlib 0.11 no longer knows it and aborts on unknown XLA flags, so it is set
# only for the jaxlib releases that accept it.
CPU_FAST_FLAG = "--xla_cpu_use_fusion_emitters=false"
FLAG_JAXLIB_RANGE = ((0, 5), (0, 11))  # [first, last) jaxlib (major, minor) that take it


def jaxlib_version() -> tuple[int, int] | None:
    """(major, minor) of the installed jaxlib, read without importing it; None if absent."""
    try:
        parts = metadata.version("jaxlib").split(".")
        return int(parts[0]), int(parts[1])
    except (metadata.PackageNotFoundError, ValueError, IndexError):
        return None


def configure_xla(version: tuple[int, int] | None = None) -> bool:
    """Set XLA_FLAGS to the fast CPU setting unless the user chose XLA_FLAGS themselves.

    Returns True if this call set the flag. Must run before JAX creates its CPU client.
    """
    if "XLA_FLAGS" in os.environ:
        return False
    version = jaxlib_version() if version is None else version
    if version is None or not FLAG_JAXLIB_RANGE[0] <= version < FLAG_JAXLIB_RANGE[1]:
        return False
    os.environ["XLA_FLAGS"] = CPU_FAST_FLAG
    return True
