"""``benchmarks/acting_overhead.py`` runs, prints its three tables, and says which acting path the class picks."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_acting_overhead_prints_its_tables():
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "acting_overhead.py"), "--sizes", "16:4", "512:4096"]
        + ["--calls", "2", "--reps", "1", "--threads", "1", "--no-write"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    cache = [line for line in out.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [row.split(" | ")[:3] for row in cache] == [["| 16", "4", "1,280"], ["| 512", "4096", "8,421,376"]]
    assert [row.split(" | ")[-1] for row in cache] == ["plain |", "cache |"]  # the class's threshold, 2^21 weights
    assert "| plain Python |" in out and "| vectorised |" in out
    assert "| Adam step, foreach (the default) |" in out


def test_acting_overhead_refuses_a_bad_size():
    run = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "acting_overhead.py"), "--sizes", "64x4", "--no-write"],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and "HIDDEN:OBS_DIM" in run.stderr
