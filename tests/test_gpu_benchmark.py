"""benchmarks/gpu.py runs on a machine without a GPU (``--device cpu --quick``), so that the script cannot rot there."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def table(out: str, heading: str) -> dict[str, str]:
    """The table rows of the subsection that starts with ``heading``, by their first cell."""
    part = out.split(heading, 1)[1].split("\n### ", 1)[0]
    return {line.split("|")[1].strip(): line for line in part.splitlines() if line.startswith("| ")}


@pytest.mark.slow  # 27-50 s on two loaded cores: the 10 s training budget, the paper-size model's updates, env workers
def test_gpu_benchmark_quick_on_cpu():
    doc = ROOT / "docs" / "benchmarks.md"
    before = doc.read_text()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run(
        [sys.executable, "benchmarks/gpu.py", "--device", "cpu", "--quick", "--no-write"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    out = result.stdout
    assert out.startswith("<!-- gpu -->") and out.rstrip().endswith("<!-- /gpu -->")
    assert "python benchmarks/gpu.py --device cpu --quick --no-write" in out  # the exact command
    assert "torch " in out and "Date: " in out
    # 1. update time: fp32, bf16 autocast and torch.compile rows, each with numbers or the reason it failed
    rows = table(out, "### 1. Update time")
    assert "mode" in rows
    assert rows["fp32"].count("|") == 12 and "does not" not in rows["fp32"]
    assert "bf16 autocast" in rows
    assert any(name.startswith("torch.compile (") for name in rows)
    # 2. acting with 1 and 2 envs: ADRQN, DQN and the floor
    rows = table(out, "### 2. Acting steps/s")
    assert rows["1"].count("|") == 7 and rows["2"].count("|") == 7 and "does not" not in rows["1"]
    # 3. end-to-end training and the paper-scale estimate with its command
    assert "### 3. End-to-end training" in out and "steps/s while learning" in out
    assert "Paper-scale run:" in out and " hours" in out
    assert "python -m sb3_adrqn.zoo train --algo adrqn --env PongNoFrameskip-v4" in out
    # 4. memory (device memory is n/a on the CPU), 5. the blank-frame shortcut
    assert "host memory of the 400,000-transition replay" in out and "n/a" in out
    assert "### 5. Blank-frame shortcut" in out and "the shortcut called directly" in out
    assert doc.read_text() == before  # --no-write: the docs are left alone
