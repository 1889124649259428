"""What each cue of the T-maze ends in, in the final evaluations of suite records: is a 1.0 memory or a coin?

``TMaze-v0`` is deterministic once its cue is drawn, and so is a greedy policy: every final-evaluation episode with
the same cue is the same episode. A final evaluation is therefore two outcomes, one per cue, each ``right`` (the
cued arm), ``wrong`` (the other arm) or ``timeout`` (no arm before the time limit), told apart by the episode's
return and length (an arm ends the episode with ``+1`` or ``wrong_reward`` after the step costs; a timeout has the
step costs alone, over the time limit). The script reads every finished run of the given records folders, groups
its final episodes by ``(return, length)`` and prints one row per algorithm with the counts of each pair of outcomes.

Among the runs that reach an arm from both cues, a policy whose arm does not depend on the cue in any learnt way
still takes a different arm for each cue about half the time (whatever the LSTM state carries of the first
observation): ``right + right``, ``right + wrong`` and ``wrong + wrong`` come in about 1 : 2 : 1 (the last row gives
that expectation). A learnt memory shows as ``right + right`` well above a quarter of those runs and ``wrong + wrong``
near none.

    python benchmarks/tmaze_outcomes.py benchmarks/results/suite-n3-2026-12-20 benchmarks/results/suite-tmaze-2026-12-15
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path
from typing import Any

import gymnasium as gym

from sb3_adrqn import suite

TASK = "TMaze-v0"
PAIRS = ("right + right", "right + wrong", "wrong + wrong", "right + timeout", "timeout + wrong", "timeout + timeout")


def episode_outcome(ret: float, length: int, max_steps: int) -> str:
    """``right``, ``wrong`` or ``timeout`` for a T-maze episode of return ``ret`` and ``length`` steps."""
    if length >= max_steps and ret > -1.0:  # the step costs alone (at most 0.84 with TMaze-v0's 0.01 per step)
        return "timeout"
    return "right" if ret > 0 else "wrong"


def run_outcomes(result: dict[str, Any], max_steps: int) -> str:
    """
    The pair of outcomes of one run's final evaluation (``"right + wrong"`` etc., in :data:`PAIRS` order), from the
    distinct ``(return, length)`` of its episodes: two for the two cues, one when both cues end alike.

    :raises ValueError: when the episodes fall into more than two groups (not a greedy policy on ``TMaze-v0``).
    """
    final = result["final"]
    groups = {(round(float(r), 6), int(n)) for r, n in zip(final["returns"], final["lengths"], strict=True)}
    if len(groups) > 2:
        raise ValueError(
            f"{result['algo']} seed {result['seed']}: {len(groups)} distinct (return, length) pairs in the final "
            "evaluation; a greedy policy on TMaze-v0 gives one per cue"
        )
    kinds = sorted(episode_outcome(r, n, max_steps) for r, n in groups)
    if len(kinds) == 1:
        kinds = kinds * 2
    return " + ".join(kinds)


def table(folders: list[Path]) -> str:
    """The markdown table of outcome pairs by algorithm over the T-maze runs of ``folders``."""
    max_steps = task_max_steps()
    counts: dict[str, Counter[str]] = {}
    for folder in folders:
        for result in suite.load_runs(folder):
            if result["task"] == TASK:
                counts.setdefault(result["algo"], Counter())[run_outcomes(result, max_steps)] += 1
    if not counts:
        raise SystemExit(f"no finished {TASK} runs under {', '.join(map(str, folders))}")
    total: Counter[str] = sum(counts.values(), Counter())
    lines = [
        "| algorithm | runs | " + " | ".join(PAIRS) + " |",
        "|---|---|" + "---|" * len(PAIRS),
    ]
    for algo in sorted(counts):
        c = counts[algo]
        lines.append(f"| `{algo}` | {sum(c.values())} | " + " | ".join(str(c[p]) for p in PAIRS) + " |")
    lines.append(f"| all | {sum(total.values())} | " + " | ".join(str(total[p]) for p in PAIRS) + " |")
    both = sum(total[p] for p in PAIRS[:3])
    expected = (both / 4, both / 2, both / 4)
    lines.append(
        f"| no memory: 1 : 2 : 1 of the {both} runs that reach an arm from both cues | {both} | "
        + " | ".join(f"{e:.2f}" for e in expected)
        + " | | | |"
    )
    return "\n".join(lines)


def task_max_steps() -> int:
    """The time limit of ``TMaze-v0`` as registered."""
    return int(gym.make(TASK).unwrapped.max_steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="suite records folders (runs under them)")
    args = parser.parse_args()
    print(table(args.folders))


if __name__ == "__main__":
    main()
