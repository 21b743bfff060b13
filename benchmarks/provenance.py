"""What ran where: the device, the host CPU and package versions, recorded in every results JSON."""

from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

import jax


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def device_info() -> dict[str, Any]:
    """The accelerator JAX uses by default and the host CPU (cores usable by this process)."""
    device = jax.devices()[0]
    return {
        "platform": device.platform,
        "device_kind": device.device_kind,
        "device_count": jax.device_count(),
        "cpu_model": cpu_model(),
        "cpu_cores": len(os.sched_getaffinity(0)),
    }


# The packages that decide each benchmark's numbers.
ENV_PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx")
TRAINING_PACKAGES = (*ENV_PACKAGES, "flax", "optax")
PEER_PACKAGES = ("brax", "jax", "jaxlib", "mujoco-mjx")


def versions(packages: tuple[str, ...]) -> dict[str, str]:
    """Python's version and each of ``packages``' ("not installed" when absent)."""
    if not packages:
        raise ValueError("name the packages whose versions the results depend on")
    found = {"python": platform.python_version()}
    for package in packages:
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = "not installed"
    return found
