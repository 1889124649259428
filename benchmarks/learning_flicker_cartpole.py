"""Learning benchmark on flickering CartPole: DRQN vs DDRQN vs ADRQN, with SB3 DQN and sb3-contrib RecurrentPPO
side by side, same budget, same machine, several seeds. Prints a markdown table and writes it to docs/results.md.

    python benchmarks/learning_flicker_cartpole.py --timesteps 50000 --seeds 0 1 2 --flicker 0.5
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from _report import write_section  # benchmarks/ is on sys.path when run as a script

from sb3_adrqn.suite import ZOO_DQN_ENTRY, Job, run_jobs, zoo_hyperparams

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results.md"
SECTION = "flicker-cartpole"


def run_one(job):
    import torch as th

    th.set_num_threads(1)
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import DQN
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_adrqn.envs import make_flicker_env
    from sb3_adrqn.experiments import train

    algo, seed, timesteps, flicker, episodes, out = job
    start = time.time()
    if algo in ("adrqn", "ddrqn", "drqn"):
        res = train(
            algo=algo,
            timesteps=timesteps,
            seed=seed,
            flicker=flicker,
            eval_episodes=episodes,
            output=out,
            progress_bar=False,
            device="cpu",
        )
        return algo, seed, res["mean_reward"], res["std_reward"], time.time() - start
    env = make_flicker_env("CartPole-v1", flicker_prob=flicker, seed=seed, prev_action=False)
    eval_env = make_flicker_env("CartPole-v1", flicker_prob=flicker, seed=seed + 10_000, prev_action=False)
    if algo == "dqn":  # the RL Zoo's tuned CartPole-v1 DQN entry, read from rl_zoo3's dqn.yml
        zoo, _, _ = zoo_hyperparams(ZOO_DQN_ENTRY)
        model = DQN(zoo.pop("policy"), env, **zoo, seed=seed, device="cpu")
    else:  # RecurrentPPO, sb3-contrib defaults with a 64-unit LSTM
        model = RecurrentPPO(
            "MlpLstmPolicy",
            env,
            n_steps=256,
            batch_size=64,
            learning_rate=1e-3,
            policy_kwargs=dict(lstm_hidden_size=64),
            seed=seed,
            device="cpu",
        )
    model.learn(timesteps)
    rewards, _ = evaluate_policy(model, eval_env, n_eval_episodes=episodes, return_episode_rewards=True)
    return algo, seed, float(np.mean(rewards)), float(np.std(rewards)), time.time() - start


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--flicker", type=float, default=0.5)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--algos", nargs="+", default=["drqn", "ddrqn", "adrqn", "dqn", "recurrentppo"])
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel on the local Ray")
    parser.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray with --workers CPUs)")
    parser.add_argument("--output", default="/tmp/sb3_adrqn_bench_runs")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    jobs = [(a, s, args.timesteps, args.flicker, args.episodes, args.output) for a in args.algos for s in args.seeds]
    rows = run_jobs(
        [Job(run_one, {"job": job}, name=f"{job[0]}/seed{job[1]}") for job in jobs], workers=args.workers, address=args.address
    ).results
    lines = [
        f"| algorithm | per-seed test score (mean of {args.episodes} greedy episodes) | mean ± std over seeds | wall s / run |",
        "|---|---|---|---|",
    ]
    for algo in args.algos:
        mine = [r for r in rows if r[0] == algo]
        means = np.array([r[2] for r in mine])
        per_seed = ", ".join(f"{m:.1f}" for m in means)
        lines.append(f"| {algo} | {per_seed} | {means.mean():.1f} ± {means.std():.1f} | {np.mean([r[4] for r in mine]):.0f} |")
    table = "\n".join(lines)
    cmd = "python benchmarks/learning_flicker_cartpole.py " + " ".join(
        [
            f"--timesteps {args.timesteps}",
            "--seeds " + " ".join(map(str, args.seeds)),
            f"--flicker {args.flicker}",
            f"--episodes {args.episodes}",
        ]
    )
    section = (
        f"<!-- {SECTION} -->\n## Flickering CartPole (p = {args.flicker})\n\n"
        f"{args.timesteps} training steps per run, seeds {args.seeds}, evaluation on a separately seeded flickering env.\n"
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch on CPU, "
        f"{args.workers} runs in parallel, one torch thread each. Date: {time.strftime('%Y-%m-%d')}.\n\n"
        f"Command:\n\n```bash\n{cmd}\n```\n\n{table}\n\n"
        "ADRQN/DDRQN/DRQN use the `sb3-adrqn train` defaults (`sb3_adrqn.experiments.VECTOR_DEFAULTS`); DQN uses the RL Zoo's "
        "CartPole-v1 hyperparameters on the flickering env without memory; RecurrentPPO uses a 64-unit LSTM.\n"
        f"<!-- /{SECTION} -->\n"
    )
    print(table)
    print(json.dumps(rows))
    if not args.no_write:
        write_section(RESULTS, SECTION, section, "Results")


if __name__ == "__main__":
    main()
