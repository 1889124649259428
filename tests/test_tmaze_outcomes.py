"""``benchmarks/tmaze_outcomes.py``: the per-cue outcomes of T-maze final evaluations."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from benchmark_scripts import load_benchmark


@pytest.fixture(scope="module")
def outcomes():
    return load_benchmark("tmaze_outcomes")


def write_run(folder: Path, algo: str, seed: int, episodes: list[tuple[float, int]], done: bool = True) -> None:
    run = folder / "TMaze-v0" / algo / f"seed{seed}"
    run.mkdir(parents=True)
    result = {
        "task": "TMaze-v0",
        "algo": algo,
        "seed": seed,
        "final": {"returns": [r for r, _ in episodes], "lengths": [n for _, n in episodes]},
    }
    (run / "result.json").write_text(json.dumps(result))
    if done:
        (run / "done.json").write_text("{}")


RIGHT, WRONG, TIMEOUT = (0.8, 21), (-1.2, 21), (-0.84, 84)  # the optimal walk to either arm, and the time limit
LATE_RIGHT, LATE_WRONG = (0.17, 84), (-1.83, 84)  # an arm on the last step before the time limit


def test_outcomes_of_each_cue_are_counted_per_algorithm(outcomes, tmp_path):
    maze = outcomes.registered_maze()
    assert (maze.max_steps, maze.step_penalty) == (84, 0.01)
    assert [outcomes.episode_outcome(r, n, maze) for r, n in (RIGHT, WRONG, TIMEOUT, LATE_RIGHT, LATE_WRONG)] == [
        "right",
        "wrong",
        "timeout",
        "right",
        "wrong",
    ]
    write_run(tmp_path, "a", 0, [RIGHT, (0.7, 31)] * 3)  # both cues right, on different walks
    write_run(tmp_path, "a", 1, [RIGHT, WRONG, WRONG])
    write_run(tmp_path, "a", 2, [TIMEOUT] * 4)  # both cues wait
    write_run(tmp_path, "b", 0, [WRONG, TIMEOUT])
    write_run(tmp_path, "b", 1, [RIGHT] * 2, done=False)  # unfinished: not read
    write_run(tmp_path / "copy", "a", 0, [TIMEOUT] * 2)  # the same run in a second folder: counted once
    text = outcomes.table([tmp_path, tmp_path / "copy"])
    rows = {line.split(" | ")[0].strip("| `"): line for line in text.splitlines()[2:]}
    assert rows["a"] == "| `a` | 3 | 1 | 1 | 0 | 0 | 0 | 1 |"
    assert rows["b"] == "| `b` | 1 | 0 | 0 | 0 | 0 | 1 | 0 |"
    assert rows["all"] == "| all | 4 | 1 | 1 | 0 | 0 | 1 | 1 |"
    assert "over the 2 runs that reach an arm from both cues | 2 | 0.50 | 1.00 | 0.50 |" in text


def test_a_run_that_is_not_one_outcome_per_cue_is_an_error(outcomes, tmp_path):
    write_run(tmp_path, "a", 0, [RIGHT, WRONG, TIMEOUT])
    with pytest.raises(ValueError, match="3 distinct"):
        outcomes.table([tmp_path])
    with pytest.raises(SystemExit, match="no finished TMaze-v0 runs"):
        outcomes.table([tmp_path / "empty"])
