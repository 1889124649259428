"""Probabilities of improvement between any two algorithms of a suite records folder, on a chosen set of tasks.

The suite's report gives P(X > Y) for its fixed ``IMPROVEMENT_PAIRS`` over the tasks both ran, and its aggregate
needs every algorithm on a task; this script asks for any pair on any tasks of the folder, the entries that run on
one task only (the T-maze ones) included (``suite.probability_of_improvement``: rliable, stratified bootstrap, 95%
intervals) and prints one markdown row per pair:

    python benchmarks/suite_pairs.py --output benchmarks/results/suite-ln-2026-12-15 \
        adrqn_ln:adrqn adrqn_ln:adrqn@CartPoleNoVel-v1,FlickerCartPole-v1

Runs are scored by their final evaluation, with ``--score early`` by the mean of their greedy curve evaluations in
the first 60% of the budget (how soon they learn), or with ``--score late`` by the mean of the final evaluation and
the curve evaluations in the last 20% (what they hold at the end, less the noise of one moment; ``suite.run_score``).
"""

import argparse
from pathlib import Path

from sb3_adrqn import suite


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, required=True, help="a suite records folder (runs under it)")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap replications")
    parser.add_argument(
        "--score",
        choices=suite.RUN_SCORES,
        default="final",
        help="what a run is scored by: its final evaluation (default), its early curve or its late one (suite.run_score)",
    )
    parser.add_argument("pairs", nargs="+", help="X:Y for P(X > Y), optionally @task1,task2 (default: every task of both)")
    args = parser.parse_args()
    runs = suite.load_runs(args.output)
    tasks = sorted({r["task"] for r in runs})
    randoms = {t: suite.random_score(t, cache=args.output / "random_scores.json") for t in tasks}
    print(f"| probability of improvement ({args.score} scores) | tasks | runs per task | P(X > Y) [95% CI] |")
    print("|---|---|---|---|")
    for pair in args.pairs:
        names, _, on = pair.partition("@")
        x, sep, y = names.partition(":")
        if not sep or x not in suite.ALGOS or y not in suite.ALGOS:
            parser.error(f"{pair!r}: expected X:Y with X and Y among {', '.join(suite.ALGOS)}")
        wanted = on.split(",") if on else tasks
        unknown = [t for t in wanted if t not in tasks]
        if unknown:
            parser.error(f"{pair!r}: no runs of {', '.join(unknown)} under {args.output} (it has {', '.join(tasks)})")
        mine = [r for r in runs if r["algo"] in (x, y) and r["task"] in wanted]
        p = suite.probability_of_improvement(mine, randoms, [(x, y)], reps=args.reps, score=args.score).get(f"{x}>{y}")
        if p is None:
            print(f"| {x} > {y} | {', '.join(wanted)} | 0 | no task with runs of both |")
            continue
        lo, hi = p["interval"]
        print(f"| {x} > {y} | {', '.join(p['tasks'])} | {p['runs']} | {p['point']:.2f} [{lo:.2f}, {hi:.2f}] |")


if __name__ == "__main__":
    main()
