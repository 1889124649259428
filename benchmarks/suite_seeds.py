"""Seed by seed: one markdown row per (task, algorithm) of a suite records folder, the rows of docs/results.md's tables.

    python benchmarks/suite_seeds.py --output benchmarks/results/suite-n3-2026-12-20 \
        --tasks CartPoleNoVel-v1 FlickerCartPole-v1 --algos adrqn adrqn_phase64

Each row: the final scores (mean ± std, min – max), the step of each seed's first greedy curve evaluation at the
task's maximum ("never" if none), how many seeds got there by ``--by`` steps, how many are stable (final ≥ 0.9 × best,
normalised: the suite's report), the mean greedy curve score at the ``--at`` steps, the share of the final
evaluation's episodes that reach the maximum, seed by seed (a return task's: how often the final policy fails, which
a mean of 10 curve episodes hides), and the range of steps/s. Seeds in ascending order (``--seeds`` to pick some); a
seed without a finished run is left out and the counts say of how many.
"""

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from sb3_adrqn import suite


def curve_score(run: dict[str, Any], step: int) -> float | None:
    """The run's greedy curve score at ``step`` (``None`` if it has no evaluation there)."""
    return next((float(p["score"]) for p in run["curve"] if p["timesteps"] == step), None)


def episodes_at_max(run: dict[str, Any]) -> float | None:
    """The share of the final evaluation's episodes whose return reaches the task's maximum (``None`` for a success
    task, whose final score is that share already)."""
    spec = suite.TASKS[run["task"]]
    if spec.metric != "return":
        return None
    returns = run["final"]["returns"]
    return float(np.mean([r >= spec.max_score for r in returns]))


def row(task: str, algo: str, runs: list[dict[str, Any]], randoms: dict[str, float], by: int, at: list[int]) -> str:
    """The markdown row of ``runs`` (one per seed) of ``algo`` on ``task``."""
    digits = suite.score_digits(task)
    runs = sorted(runs, key=lambda r: r["seed"])
    n = len(runs)
    finals = np.array([r["final_score"] for r in runs])
    firsts = [suite._first_at_max(r) for r in runs]
    reached = sum(1 for f in firsts if f is not None and f <= by)
    stable = sum(suite._stable(r, randoms) for r in runs)
    means = []
    for step in at:
        scores = [curve_score(r, step) for r in runs]
        known = [s for s in scores if s is not None]
        means.append("—" if len(known) < n else f"{np.mean(known):.{0 if digits == 1 else 2}f}")
    shares = [episodes_at_max(r) for r in runs]
    share_text = "—" if any(s is None for s in shares) else ", ".join(f"{s:.2f}" for s in shares if s is not None)
    speeds = [r["steps_per_second"] for r in runs]
    first_text = ", ".join("never" if f is None else f"{f // 1000}k" if f % 1000 == 0 else str(f) for f in firsts)
    return (
        f"| `{task}`, `{algo}` | {finals.mean():.{digits}f} ± {finals.std():.{digits}f} "
        f"({finals.min():.{digits}f} – {finals.max():.{digits}f}) | {first_text} | {reached}/{n} | {stable}/{n} "
        f"| {' / '.join(means)} | {share_text} | {min(speeds):.0f}–{max(speeds):.0f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, required=True, help="a suite records folder (runs under it)")
    parser.add_argument("--tasks", nargs="+", required=True, help="tasks, one block of rows each")
    parser.add_argument("--algos", nargs="+", required=True, help="algorithms, one row each per task")
    parser.add_argument("--seeds", type=int, nargs="+", help="only these seeds (default: every finished one)")
    parser.add_argument("--by", type=int, default=30_000, help="the step for the 'reached the maximum by' count")
    parser.add_argument(
        "--at", type=int, nargs="+", default=[10_000, 20_000, 25_000, 30_000], help="steps of the mean curve scores"
    )
    args = parser.parse_args()
    for name in args.tasks:
        if name not in suite.TASKS:
            parser.error(f"unknown task {name!r}; expected one of {', '.join(suite.TASKS)}")
    for name in args.algos:
        if name not in suite.ALGOS:
            parser.error(f"unknown algorithm {name!r}; expected one of {', '.join(suite.ALGOS)}")
    runs = suite.load_runs(args.output)
    cache = args.output / "random_scores.json"  # read where the suite left it; never written: records stay as they are
    randoms = {t: suite.random_score(t, cache=cache if cache.exists() else None) for t in args.tasks}
    steps = " / ".join(f"{s // 1000}k" if s % 1000 == 0 else str(s) for s in args.at)
    print(
        f"| seeds | final | first eval at max | by {args.by // 1000}k | stable | mean greedy score at {steps} "
        "| final episodes at max | steps/s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for task in args.tasks:
        for algo in args.algos:
            mine = [
                r for r in runs if r["task"] == task and r["algo"] == algo and (args.seeds is None or r["seed"] in args.seeds)
            ]
            if not mine:
                parser.error(f"no finished runs of {algo} on {task} under {args.output}")
            print(row(task, algo, mine, randoms, args.by, args.at))


if __name__ == "__main__":
    main()
