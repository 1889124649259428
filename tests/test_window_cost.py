"""``benchmarks/window_cost.py`` runs and prints one row per window setting."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = str(ROOT / "benchmarks" / "window_cost.py")


def test_window_cost_prints_a_row_per_length():
    out = subprocess.run(
        [sys.executable, SCRIPT, "--lengths", "4", "8", "4+8@0.5", "--fill", "300"]
        + ["--steps", "1", "--reps", "1", "--batch-size", "4", "--no-write"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    rows = [line for line in out.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [row.split(" | ")[:2] for row in rows] == [["| 4", "—"], ["| 8", "—"], ["| 4", "0.5 of the windows, 8 steps long"]]
    assert rows[0].endswith("| 1.00x |")
    assert all(float(row.split(" | ")[2]) > 0 for row in rows)


def test_window_cost_names_a_mistyped_window():
    for bad, message in (("10+32", "need their share"), ("ten", "is not a window")):
        run = subprocess.run([sys.executable, SCRIPT, "--lengths", bad, "--no-write"], capture_output=True, text=True)
        assert run.returncode == 2 and message in run.stderr
