"""The POMDP study (sb3_adrqn.suite): library-default ADRQN, DRQN, DDRQN vs RecurrentPPO (defaults and the RL Zoo's
tuned CartPoleNoVel entry) and SB3 DQN (with and without a 4-frame stack) on small POMDPs, each run a Ray task;
rliable aggregates; figures in docs/figures/ and a section of docs/results.md.

    python benchmarks/pomdp_suite.py                                     # everything, 5 seeds, local Ray, 2 workers
    python benchmarks/pomdp_suite.py --address auto --seeds 10           # on a running Ray cluster
    python benchmarks/pomdp_suite.py --tasks FlickerCartPole-v1 TMaze-v0 --budget-scale 0.02 --seeds 1   # smoke run
    python benchmarks/pomdp_suite.py --report-only                       # the report from the finished runs

Finished runs (their done.json, same settings) are skipped, so an interrupted study resumes where it stopped.
"""

import argparse
import shlex
import sys

from sb3_adrqn.suite import ALGOS, DOCS, TASKS, report, run_suite


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--output", default="runs/suite", help="root of the run folders (default: runs/suite)")
    parser.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray with --workers CPUs)")
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel on the local Ray (default: 2)")
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=list(TASKS),
        choices=list(TASKS),
        metavar="TASK",
        help="tasks (default: all): " + ", ".join(TASKS),
    )
    parser.add_argument(
        "--algos",
        nargs="+",
        default=list(ALGOS),
        choices=list(ALGOS),
        metavar="ALGO",
        help="algorithms (default: all): " + ", ".join(ALGOS),
    )
    parser.add_argument("--seeds", type=int, default=5, help="number of seeds, 0..N-1 from --first-seed (default: 5)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument(
        "--budget-scale",
        type=float,
        default=1.0,
        help="multiply every task's budget and evaluation interval (quick runs; default 1)",
    )
    parser.add_argument(
        "--eval-episodes", type=int, default=None, help="episodes of every evaluation, curve and final (default: each task's)"
    )
    parser.add_argument("--device", default="cpu", help="torch device of the models (default: cpu)")
    parser.add_argument("--save-models", action="store_true", help="also save each run's final model.zip")
    parser.add_argument("--report-only", action="store_true", help="only aggregate the finished runs")
    parser.add_argument("--docs", default=str(DOCS), help="folder of results.md and figures/ (default: the repo's docs/)")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap replications (default: 2000)")
    parser.add_argument("--no-write", action="store_true", help="print the report section, write no doc or figure")
    args = parser.parse_args(argv)
    command = "python benchmarks/pomdp_suite.py " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    if not args.report_only:
        result = run_suite(
            args.output,
            tasks=args.tasks,
            algos=args.algos,
            seeds=range(args.first_seed, args.first_seed + args.seeds),
            budget_scale=args.budget_scale,
            workers=args.workers,
            address=args.address,
            eval_episodes=args.eval_episodes,
            device=args.device,
            save_models=args.save_models,
            command=command.strip(),
        )
        print(f"ran {len(result.ran)}, skipped {len(result.skipped)} finished, failed {len(result.failed)}")
        for name, error in result.failed:
            print(f"FAILED {name}: {error}")
    section = report(
        args.output,
        docs=args.docs,
        command=command.strip(),
        reps=args.reps,
        write=not args.no_write,
        tasks=args.tasks,
        algos=args.algos,
    )
    print(section)


if __name__ == "__main__":
    main()
