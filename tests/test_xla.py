"""The process-level XLA flag that keeps MJX fast on the CPU (FIELD-NOTES, "JAX / MJX")."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from mjx_ur5._xla import CPU_FAST_FLAG, FLAG_JAXLIB_RANGE, configure_xla, jaxlib_version


def test_flag_is_the_fusion_emitter_switch():
    assert CPU_FAST_FLAG == "--xla_cpu_use_fusion_emitters=false"


@pytest.mark.parametrize("version", [(0, 7), (0, 10)])  # slow without the flag (FIELD-NOTES)
def test_sets_the_flag_when_xla_flags_is_unset(monkeypatch, version):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert configure_xla(version) is True
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=false"


@pytest.mark.parametrize("version", [(0, 7), (0, 10), (0, 11)])
def test_leaves_the_users_xla_flags_alone(monkeypatch, version):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    assert configure_xla(version) is False
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2"


@pytest.mark.parametrize("version", [(0, 11), (0, 4), None])
def test_no_flag_for_a_jaxlib_that_rejects_it(monkeypatch, version):
    """jaxlib 0.11 aborts on the (removed) flag; None: version unknown."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr("mjx_ur5._xla.jaxlib_version", lambda: None)
    assert configure_xla(version) is False
    assert "XLA_FLAGS" not in os.environ


def test_importing_any_part_of_the_package_sets_the_flag():
    """In a fresh interpreter without XLA_FLAGS, importing a submodule runs the package's
    ``configure_xla`` before anything of JAX computes."""
    code = "import mjx_ur5.env, os; print(os.environ.get('XLA_FLAGS', '<unset>'))"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=120)
    accepted = FLAG_JAXLIB_RANGE[0] <= jaxlib_version() < FLAG_JAXLIB_RANGE[1]
    assert out.stdout.strip().splitlines()[-1] == (CPU_FAST_FLAG if accepted else "<unset>")
