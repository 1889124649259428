"""``benchmarks/window_cost.py`` runs and prints one row per window length."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_window_cost_prints_a_row_per_length():
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "window_cost.py"), "--lengths", "4", "8", "--fill", "300"]
        + ["--steps", "1", "--reps", "1", "--batch-size", "4", "--no-write"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    rows = [line for line in out.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [row.split(" | ")[0] for row in rows] == ["| 4", "| 8"]
    assert rows[0].endswith("| 1.00x |")
    assert float(rows[1].split(" | ")[1]) > 0
