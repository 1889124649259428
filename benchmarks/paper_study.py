"""The paper's study on a CPU-sized POMDP: DRQN vs DDRQN vs ADRQN, several seeds, periodic evaluation (curves,
paper Figs. 2–3), a final test table (Tables 2–3 layout) and a generalisation sweep over the observation
probability (Figs. 4–5). Writes CSV/PNG files under docs/figures/ and a section of docs/results.md.

    python benchmarks/paper_study.py --env MinAtar/Breakout-v1 --timesteps 100000 --seeds 0 1 2 --eval-freq 10000
    python benchmarks/paper_study.py --env CartPole-v1 --timesteps 50000 --seeds 0 1 2 --eval-freq 5000
"""

import argparse
import os
import shutil
import time
from pathlib import Path

from _report import write_section  # benchmarks/ is on sys.path when run as a script

from sb3_adrqn.suite import Job, ray_session, run_jobs

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results.md"
FIGURES = ROOT / "docs" / "figures"


def run_one(job):
    import torch as th

    th.set_num_threads(1)
    from sb3_adrqn.experiments import train

    algo, env, seed, timesteps, flicker, eval_freq, episodes, out = job
    return train(
        algo=algo,
        env=env,
        flicker=flicker,
        timesteps=timesteps,
        seed=seed,
        eval_freq=eval_freq,
        eval_episodes=episodes,
        output=out,
        progress_bar=False,
        device="cpu",
    )


def sweep_one(job):
    import torch as th

    th.set_num_threads(1)
    from sb3_adrqn.experiments import generalize

    model_path, env, probs, episodes, out = job
    return generalize(model_path, env=env, probs=probs, episodes=episodes, seed=123, output=out, device="cpu")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="MinAtar/Breakout-v1")
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--algos", nargs="+", default=["drqn", "ddrqn", "adrqn"])
    parser.add_argument("--flicker", type=float, default=0.5)
    parser.add_argument("--eval-freq", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, default=20, help="episodes of each evaluation and of the final test")
    parser.add_argument("--sweep-episodes", type=int, default=10)
    parser.add_argument("--probs", default="0:1:0.1")
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel on the local Ray")
    parser.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray with --workers CPUs)")
    parser.add_argument("--output", default="/tmp/sb3_adrqn_study")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    from sb3_adrqn.experiments import compare, run_name

    start = time.time()
    jobs = [
        (a, args.env, s, args.timesteps, args.flicker, args.eval_freq, args.episodes, args.output)
        for a in args.algos
        for s in args.seeds
    ]
    with ray_session(args.address, args.workers):  # one Ray for both rounds
        results = run_jobs([Job(run_one, {"job": job}, name=f"{job[0]}/seed{job[2]}") for job in jobs]).results
        tag = args.env.replace("/", "-")
        sweep_jobs = [
            (
                str(Path(args.output) / run_name(a, args.env, args.flicker, args.seeds[0]) / "model.zip"),
                args.env,
                args.probs,
                args.sweep_episodes,
                str(Path(args.output) / f"sweep_{a}_{tag}"),
            )
            for a in args.algos
        ]
        sweeps = run_jobs([Job(sweep_one, {"job": job}, name=f"sweep/{Path(job[4]).name}") for job in sweep_jobs]).results
    runs = [Path(args.output) / run_name(a, args.env, args.flicker, s) for a in args.algos for s in args.seeds]
    table = compare(runs, output=Path(args.output) / f"compare_{tag}")
    minutes = (time.time() - start) / 60

    figures = Path(args.output) if args.no_write else FIGURES
    figures.mkdir(parents=True, exist_ok=True)
    shutil.copy(Path(args.output) / f"compare_{tag}" / "compare.png", figures / f"curves_{tag}.png")
    sweep_lines = [
        "| observation prob | " + " | ".join(a.upper() for a in args.algos) + " |",
        "|---|" + "---|" * len(args.algos),
    ]
    for i, row in enumerate(sweeps[0]):
        cells = [f"{sweeps[k][i]['mean_reward']:.2f} ± {sweeps[k][i]['std_reward']:.2f}" for k in range(len(args.algos))]
        sweep_lines.append(f"| {row['observation_prob']:.1f} | " + " | ".join(cells) + " |")
    with open(figures / f"generalize_{tag}.csv", "w") as f:
        f.write("observation_prob," + ",".join(f"{a}_mean,{a}_std" for a in args.algos) + "\n")
        for i, row in enumerate(sweeps[0]):
            f.write(
                f"{row['observation_prob']:g},"
                + ",".join(
                    f"{sweeps[k][i]['mean_reward']:.6g},{sweeps[k][i]['std_reward']:.6g}" for k in range(len(args.algos))
                )
                + "\n"
            )
    per_seed = ["| algorithm | per-seed test score | train minutes / run |", "|---|---|---|"]
    for a in args.algos:
        mine = [r for r in results if r["algo"] == a]
        per_seed.append(
            f"| {a.upper()} | "
            + ", ".join(f"{r['mean_reward']:.2f}" for r in mine)
            + f" | {sum(r['train_seconds'] for r in mine) / len(mine) / 60:.1f} |"
        )
    cmd = (
        f"python benchmarks/paper_study.py --env {args.env} --timesteps {args.timesteps} --seeds "
        + " ".join(map(str, args.seeds))
        + f" --flicker {args.flicker} --eval-freq {args.eval_freq} --episodes {args.episodes}"
    )
    section_id = f"study-{tag}"
    section = (
        f"<!-- {section_id} -->\n## {args.env}, flicker {args.flicker:g}: DRQN vs DDRQN vs ADRQN\n\n"
        f"{args.timesteps} steps per run, seeds {args.seeds}, `sb3-adrqn train` defaults for this env "
        f"(`sb3_adrqn.experiments.default_hyperparams`), evaluation every {args.eval_freq} steps and a final test of "
        f"{args.episodes} greedy episodes on separately seeded envs. {args.workers} runs in parallel on "
        f"{os.cpu_count()} CPU cores, one torch thread each; {minutes:.0f} minutes in all. Date: {time.strftime('%Y-%m-%d')}.\n\n"
        f"Command:\n\n```bash\n{cmd}\n```\n\nFinal test (mean ± std over seeds of each seed's mean score):\n\n{table}\n"
        + "\n".join(per_seed)
        + f"\n\nLearning curves (mean over seeds, band = min–max): `docs/figures/curves_{tag}.png`\n\n"
        f"![curves](figures/curves_{tag}.png)\n\n"
        f"Generalisation (seed-{args.seeds[0]} models trained at flicker {args.flicker:g}, tested at each observation "
        f"probability, {args.sweep_episodes} episodes; `docs/figures/generalize_{tag}.csv`):\n\n"
        + "\n".join(sweep_lines)
        + f"\n<!-- /{section_id} -->\n"
    )
    print(section)
    if not args.no_write:
        write_section(RESULTS, section_id, section, "Results")


if __name__ == "__main__":
    main()
