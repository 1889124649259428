"""What each cue of the T-maze ends in, in the final evaluations of suite records: is a 1.0 memory or a coin?

``TMaze-v0`` is deterministic once its cue is drawn, and so is a greedy policy: every final-evaluation episode with
the same cue is the same episode. A final evaluation is therefore two outcomes, one per cue, each ``right`` (the
cued arm), ``wrong`` (the other arm) or ``timeout`` (no arm before the time limit), told apart by the episode's
return and length (the cued arm's ``+1`` leaves a positive return whenever it is reached; a timeout has the step
costs alone, over the whole time limit; anything else ended at the other arm). The script reads every finished run
of the given records folders (a run of the same algorithm and seed in a later folder is skipped), groups its final
episodes by ``(return, length)`` and prints one row per algorithm with the counts of each pair of outcomes.

The arms are symmetric, so without a learnt memory ``right + right`` and ``wrong + wrong`` are equally likely: a
policy that takes one arm whatever the cue gives ``right + wrong`` every time, and one whose arm follows whatever
the LSTM state keeps of the first observation, without having learnt which arm that means, gives the two alike
(1 : 2 : 1 with ``right + wrong`` if each cue's arm is an independent coin; the last row gives those counts). A
learnt memory shows as ``right + right`` above ``wrong + wrong``, towards every run.

    python benchmarks/tmaze_outcomes.py benchmarks/results/suite-n3-2026-12-20 benchmarks/results/suite-tmaze-2026-12-15
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path
from typing import Any, cast

import gymnasium as gym

from sb3_adrqn import suite
from sb3_adrqn.envs import TMaze

TASK = "TMaze-v0"
PAIRS = ("right + right", "right + wrong", "wrong + wrong", "right + timeout", "timeout + wrong", "timeout + timeout")


def registered_maze() -> TMaze:
    """The ``TMaze-v0`` env as registered (its time limit and step cost)."""
    env = gym.make(TASK)
    maze = cast(TMaze, env.unwrapped)
    env.close()
    return maze


def episode_outcome(ret: float, length: int, maze: TMaze) -> str:
    """``right``, ``wrong`` or ``timeout`` for an episode of return ``ret`` and ``length`` steps in ``maze``."""
    if ret > 0:  # the cued arm's +1 outweighs the step costs of any walk within the time limit
        return "right"
    if length >= maze.max_steps and abs(ret + maze.step_penalty * maze.max_steps) < 1e-6:
        return "timeout"
    return "wrong"


def run_outcomes(result: dict[str, Any], maze: TMaze) -> str:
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
    kinds = sorted(episode_outcome(r, n, maze) for r, n in groups)
    if len(kinds) == 1:
        kinds = kinds * 2
    return " + ".join(kinds)


def table(folders: list[Path]) -> str:
    """The markdown table of outcome pairs by algorithm over the T-maze runs of ``folders``."""
    maze = registered_maze()
    counts: dict[str, Counter[str]] = {}
    seen: set[tuple[str, int]] = set()
    for folder in folders:
        for result in suite.load_runs(folder):
            key = (result["algo"], int(result["seed"]))
            if result["task"] == TASK and key not in seen:  # a run copied into two records folders counts once
                seen.add(key)
                counts.setdefault(result["algo"], Counter())[run_outcomes(result, maze)] += 1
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
        f"| an independent coin per cue, over the {both} runs that reach an arm from both cues | {both} | "
        + " | ".join(f"{e:.2f}" for e in expected)
        + " | | | |"
    )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="suite records folders (runs under them)")
    args = parser.parse_args()
    print(table(args.folders))


if __name__ == "__main__":
    main()
