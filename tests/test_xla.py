"""The process-level XLA flags: the one that keeps MJX fast on the CPU (upstream jax-ml/jax
#26145) and the one that shortens a GPU program's compile (cuBLAS for its matrix products)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from mjx_ur5._xla import (
    CACHE_ENV,
    CPU_FAST_FLAG,
    FLAG_JAXLIB_RANGE,
    GPU_FAST_START_FLAG,
    configure_xla,
    default_compile_cache,
    enable_compile_cache,
    jaxlib_version,
)


def test_flags_are_the_fusion_emitter_and_triton_gemm_switches():
    assert CPU_FAST_FLAG == "--xla_cpu_use_fusion_emitters=false"
    assert GPU_FAST_START_FLAG == "--xla_gpu_enable_triton_gemm=false"


@pytest.mark.parametrize("version", [(0, 7), (0, 10)])  # slow without the flag
def test_sets_both_flags_when_xla_flags_is_unset(monkeypatch, version):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert configure_xla(version) is True
    assert os.environ["XLA_FLAGS"] == (
        "--xla_cpu_use_fusion_emitters=false --xla_gpu_enable_triton_gemm=false")


@pytest.mark.parametrize("version", [(0, 7), (0, 10), (0, 11)])
def test_leaves_the_users_xla_flags_alone(monkeypatch, version):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    assert configure_xla(version) is False
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2"


@pytest.mark.parametrize("version", [(0, 11), (0, 4), None])
def test_no_cpu_flag_for_a_jaxlib_that_rejects_it(monkeypatch, version):
    """jaxlib 0.11 aborts on the (removed) CPU flag; None: version unknown. The GPU flag is
    set all the same."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr("mjx_ur5._xla.jaxlib_version", lambda: None)
    assert configure_xla(version) is True
    assert os.environ["XLA_FLAGS"] == "--xla_gpu_enable_triton_gemm=false"


def test_an_empty_xla_flags_keeps_xlas_own_defaults(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "")
    assert configure_xla((0, 10)) is False
    assert os.environ["XLA_FLAGS"] == ""


def test_importing_any_part_of_the_package_sets_the_flags():
    """In a fresh interpreter without XLA_FLAGS, importing a submodule runs the package's
    ``configure_xla`` before anything of JAX computes."""
    code = "import mjx_ur5.env, os; print(os.environ.get('XLA_FLAGS', '<unset>'))"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=120)
    accepted = FLAG_JAXLIB_RANGE[0] <= jaxlib_version() < FLAG_JAXLIB_RANGE[1]
    expected = f"{CPU_FAST_FLAG} {GPU_FAST_START_FLAG}" if accepted else GPU_FAST_START_FLAG
    assert out.stdout.strip().splitlines()[-1] == expected


# --- persistent compilation cache (train.py / eval.py --compile-cache) ---------------------
@pytest.fixture
def restore_cache_dir():
    import jax
    previous = jax.config.jax_compilation_cache_dir
    yield
    jax.config.update("jax_compilation_cache_dir", previous)


def test_default_cache_dir_is_under_home_unless_the_variable_says(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert default_compile_cache() == str(tmp_path / ".cache" / "mjx_ur5" / "xla")
    monkeypatch.setenv(CACHE_ENV, "")
    assert default_compile_cache() == ""


def test_enable_sets_jax_cache_dir_and_empty_turns_it_off(monkeypatch, tmp_path,
                                                          restore_cache_dir):
    import jax
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    before = jax.config.jax_compilation_cache_dir
    assert enable_compile_cache("") is None
    assert jax.config.jax_compilation_cache_dir == before
    target = tmp_path / "new" / "cache"
    assert enable_compile_cache(str(target)) == str(target)
    assert target.is_dir() and jax.config.jax_compilation_cache_dir == str(target)


def test_the_users_jax_cache_variable_wins(monkeypatch, tmp_path, restore_cache_dir):
    import jax
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "theirs"))
    before = jax.config.jax_compilation_cache_dir
    assert enable_compile_cache(str(tmp_path / "ours")) == str(tmp_path / "theirs")
    assert jax.config.jax_compilation_cache_dir == before
    assert not (tmp_path / "ours").exists()


@pytest.mark.parametrize("script", ["train", "eval"])
def test_cli_flag_reaches_jax_and_a_bad_directory_is_one_line(script, monkeypatch, tmp_path,
                                                              capsys, restore_cache_dir):
    import jax

    from mjx_ur5.evaluation.main import main as eval_main
    from mjx_ur5.training.main import main as train_main
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    main = train_main if script == "train" else eval_main
    # A flag error after the cache flag: the cache is set up, then the run stops at once.
    bad = ["--gamma", "1.5"] if script == "train" else ["--checkpoint", str(tmp_path / "none")]
    with pytest.raises(SystemExit):
        main(["--compile-cache", str(tmp_path / "c"), *bad])
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
    capsys.readouterr()
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SystemExit) as exit_info:
        main(["--compile-cache", str(blocker / "sub"), *bad])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "compilation cache directory" in err and "--compile-cache ''" in err
    assert "Traceback" not in err
