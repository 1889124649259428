"""``benchmarks/speed_table.py``: the side-by-side speed table from ``defaults_study.py --speed`` rows."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from benchmark_scripts import load_benchmark


@pytest.fixture(scope="module")
def speed_table():
    return load_benchmark("speed_table")  # it imports its sibling _report, as when run


ADRQN_ROW = {
    "name": "fast",
    "algo": "adrqn",
    "kwargs": {"stored_state": False},
    "n_envs": 1,
    "timesteps": 20000,
    "steps_per_s": 200.0,
    "n_updates": 10000,
    "timers": {"train": 80.0, "sample": 5.0, "predict": 12.0, "env_step": 2.0},
}
RPPO_ROW = {"name": "ref", "algo": "rppo", "kwargs": {}, "n_envs": 8, "timesteps": 20000, "steps_per_s": 100.0}


def write_rows(path: Path, rows: list[dict]) -> Path:
    path.write_text("".join(json.dumps(row) + "\n" for row in rows))
    return path


def test_the_table_gives_ratios_and_the_time_split_and_goes_into_its_section(speed_table, tmp_path):
    stale = {**ADRQN_ROW, "steps_per_s": 1.0}  # an older row of the same name: the last one counts
    results = write_rows(tmp_path / "speed.jsonl", [stale, RPPO_ROW, ADRQN_ROW])
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept\n")
    speed_table.main(["fast", "--reference", "ref", "--results", str(results), "--doc", str(doc)])
    text = doc.read_text()
    assert text.startswith("# Benchmarks\n\nkept\n")
    fast = next(line for line in text.splitlines() if line.startswith("| `fast`"))
    cells = [cell.strip() for cell in fast.strip("|").split("|")]
    # steps/s, ratio, updates, ms per update, of which sampling, acting and env ms per step
    assert cells[3:] == ["200", "2.00×", "10000", "8.0", "0.50", "0.60", "0.10"]
    assert "stored_state=False" in cells[1]
    ref = next(line for line in text.splitlines() if line.startswith("| `ref`"))
    assert "1.00×" in ref and "– | – | – | – | –" in ref  # RecurrentPPO has no time split
    assert "python benchmarks/speed_table.py fast --reference ref" in text
    # a second run replaces the section instead of appending another
    speed_table.main(["fast", "--reference", "ref", "--results", str(results), "--doc", str(doc)])
    assert doc.read_text() == text


def test_a_name_without_a_row_is_an_error_that_lists_the_names(speed_table, tmp_path):
    results = write_rows(tmp_path / "speed.jsonl", [RPPO_ROW])
    with pytest.raises(ValueError, match=r"no row named \['fsat'\].*\['ref'\]"):
        speed_table.main(["fsat", "--reference", "ref", "--results", str(results), "--no-write"])
