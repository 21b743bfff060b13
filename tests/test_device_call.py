"""benchmarks/device_call.sh refuses bad step lists before it installs or runs anything."""

import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "device_call.sh"
pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def _run(*steps: str, tmp_path: Path) -> subprocess.CompletedProcess:
    # OUT points at an empty folder: a script that got past its checks would write there.
    return subprocess.run(["bash", str(SCRIPT), *steps], cwd=SCRIPT.parents[1],
                          env={"PATH": "/usr/bin:/bin", "OUT": str(tmp_path)},
                          capture_output=True, text=True, timeout=30)


def test_no_steps_is_refused(tmp_path):
    proc = _run(tmp_path=tmp_path)
    assert proc.returncode == 2
    assert "name the steps: ddpg ppo sac train_sps compile_time" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_unknown_step_is_refused_before_any_step_runs(tmp_path):
    # The valid step first: the whole list is checked before anything is set up or run.
    proc = _run("ddpg", "ppo2", tmp_path=tmp_path)
    assert proc.returncode == 2
    assert "unknown step 'ppo2'" in proc.stderr
    assert "== ddpg" not in proc.stdout
    assert list(tmp_path.iterdir()) == []
