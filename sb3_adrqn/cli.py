"""The ``sb3-adrqn`` command line (also ``python -m sb3_adrqn``).

``sb3-adrqn train`` with no arguments trains ADRQN on flickering CartPole (``flicker_prob=0.5``) on a CPU in a
few minutes, shows SB3's progress bar, prints the final evaluation and saves the ``.zip``. ``evaluate``,
``generalize`` and ``compare`` run the paper's test protocol, observation-probability sweep and comparisons.
"""

import argparse
import json
import sys
from pathlib import Path

from sb3_adrqn import experiments


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-adrqn", description="ADRQN / DRQN / DDRQN for Stable-Baselines3")
    commands = parser.add_subparsers(dest="command", required=True)

    tr = commands.add_parser("train", help="train an agent on a flickering POMDP and evaluate it")
    tr.add_argument("--algo", choices=sorted(experiments.ALGOS), default="adrqn", help="variant (default: adrqn)")
    tr.add_argument("--env", default="CartPole-v1", help="gymnasium id: vector, MinAtar/<Game>-v1 or an Atari NoFrameskip id")
    tr.add_argument("--flicker", type=float, default=0.5, help="probability of blanking each observation")
    tr.add_argument("--timesteps", type=int, default=50_000, help="training steps in all (default: 50000)")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--n-envs", type=int, default=1)
    tr.add_argument("--eval-episodes", type=int, default=20, help="episodes of the final (and periodic) evaluation")
    tr.add_argument("--eval-freq", type=int, default=0, help="evaluate every N steps (0: only at the end)")
    tr.add_argument("--checkpoint-freq", type=int, default=0, help="save model + replay buffer every N steps")
    tr.add_argument("--resume", action="store_true", help="continue from the newest checkpoint of the run folder")
    tr.add_argument("--prev-reward", action="store_true", help="feed the previous reward beside the previous action")
    tr.add_argument("--output", default="runs", help="folder for the run folders (model, logs, results)")
    tr.add_argument("--device", default="auto")
    tr.add_argument("--hyperparams", type=json.loads, default={}, help='JSON overrides, e.g. \'{"learning_rate": 3e-4}\'')
    tr.add_argument("--no-progress-bar", action="store_true")
    tr.add_argument("--verbose", type=int, default=0)

    ev = commands.add_parser("evaluate", help="test a model: mean ± std over episodes (paper §4.3)")
    ev.add_argument("model")
    ev.add_argument("--env", default="CartPole-v1")
    ev.add_argument("--flicker", type=float, default=0.5)
    ev.add_argument("--episodes", type=int, default=50)
    ev.add_argument("--epsilon", type=float, default=0.0)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--csv", help="write the episode scores to this CSV file")
    ev.add_argument("--json", help="write the results to this JSON file")
    ev.add_argument("--device", default="auto")

    ge = commands.add_parser("generalize", help="scores across observation probabilities (paper Figures 4-5)")
    ge.add_argument("model")
    ge.add_argument("--env", default="CartPole-v1")
    ge.add_argument("--probs", default="0:1:0.1", help="start:stop:step (inclusive) or a comma list")
    ge.add_argument("--episodes", type=int, default=10)
    ge.add_argument("--seed", type=int, default=0)
    ge.add_argument("--output", help="folder for generalize.csv / generalize.png (default: the model's folder)")
    ge.add_argument("--device", default="auto")

    co = commands.add_parser("compare", help="learning curves and a results table of several runs")
    co.add_argument("runs", nargs="+", help="run folders written by train")
    co.add_argument("--output", default="compare")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "train":
        results = experiments.train(
            algo=args.algo, env=args.env, flicker=args.flicker, timesteps=args.timesteps, seed=args.seed,
            n_envs=args.n_envs, eval_episodes=args.eval_episodes, output=args.output, device=args.device,
            hyperparams=args.hyperparams, progress_bar=not args.no_progress_bar, verbose=args.verbose,
            eval_freq=args.eval_freq, checkpoint_freq=args.checkpoint_freq, resume=args.resume, prev_reward=args.prev_reward,
        )
        print(
            f"{results['algo'].upper()} on {results['env']} (flicker {results['flicker']:g}), "
            f"{results['timesteps']} steps in {results['train_seconds']:.0f} s: "
            f"final evaluation over {results['eval_episodes']} episodes: "
            f"{results['mean_reward']:.2f} ± {results['std_reward']:.2f}"
        )
        print(f"model saved to {results['model_path']}")
    elif args.command == "evaluate":
        res = experiments.evaluate(args.model, env=args.env, flicker=args.flicker, episodes=args.episodes,
                                   epsilon=args.epsilon, seed=args.seed, device=args.device)
        print(f"{args.model} on {args.env} (flicker {args.flicker:g}, ε={args.epsilon:g}): "
              f"{res['mean_reward']:.2f} ± {res['std_reward']:.2f} over {args.episodes} episodes")
        if args.csv:
            lines = ["episode,reward,length"] + [
                f"{i},{r:.6g},{n}" for i, (r, n) in enumerate(zip(res["episode_rewards"], res["episode_lengths"], strict=True))
            ]
            Path(args.csv).write_text("\n".join(lines) + "\n")
        if args.json:
            Path(args.json).write_text(json.dumps(res, indent=2))
    elif args.command == "generalize":
        rows = experiments.generalize(args.model, env=args.env, probs=args.probs, episodes=args.episodes,
                                      seed=args.seed, output=args.output, device=args.device)
        for row in rows:
            print(f"observation prob {row['observation_prob']:.2f}: {row['mean_reward']:.2f} ± {row['std_reward']:.2f}")
    elif args.command == "compare":
        print(experiments.compare(args.runs, output=args.output), end="")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
