"""Process-level XLA settings that must be in place before JAX initialises a backend."""

from __future__ import annotations

import os

# MJX on XLA's CPU backend is ~100x slower with the new fusion emitters (jax >= 0.7; measured in
# ../shared/FIELD-NOTES.md, upstream jax-ml/jax #26145). The flag only touches the CPU backend.
CPU_FAST_FLAG = "--xla_cpu_use_fusion_emitters=false"


def configure_xla() -> bool:
    """Set XLA_FLAGS to the fast CPU setting unless the user chose XLA_FLAGS themselves.

    Returns True if this call set the flag. Must run before JAX creates its CPU client.
    """
    if "XLA_FLAGS" in os.environ:
        return False
    os.environ["XLA_FLAGS"] = CPU_FAST_FLAG
    return True
