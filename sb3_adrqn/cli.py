"""The ``sb3-adrqn`` command line (also ``python -m sb3_adrqn``).

``sb3-adrqn train`` with no arguments trains ADRQN on flickering CartPole (``flicker_prob=0.5``) on a CPU in a
few minutes, shows SB3's progress bar, prints the final evaluation and saves the ``.zip``.
"""

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_adrqn.adrqn import ADRQN, DDRQN, DRQN
from sb3_adrqn.envs import make_flicker_env

ALGOS: dict[str, type[ADRQN]] = {"adrqn": ADRQN, "drqn": DRQN, "ddrqn": DDRQN}

#: Hyperparameters of the embedded default (flickering CartPole), tuned on a 2-core CPU: about 240 ± 80 after
#: 40k steps at flicker 0.5 (see docs/results.md for measured numbers).
VECTOR_DEFAULTS: dict[str, Any] = dict(
    learning_rate=1e-3,
    buffer_size=50_000,
    learning_starts=1_000,
    batch_size=32,
    train_freq=4,
    target_update_interval=500,
    exploration_fraction=0.2,
    exploration_final_eps=0.02,
    policy_kwargs=dict(lstm_hidden_size=64, action_embedding_dim=16),
)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-adrqn", description="ADRQN / DRQN / DDRQN for Stable-Baselines3")
    commands = parser.add_subparsers(dest="command", required=True)
    train = commands.add_parser("train", help="train an agent on a flickering POMDP and evaluate it")
    train.add_argument("--algo", choices=sorted(ALGOS), default="adrqn", help="variant (default: adrqn)")
    train.add_argument("--env", default="CartPole-v1", help="gymnasium id with a Box observation space")
    train.add_argument("--flicker", type=float, default=0.5, help="probability of blanking each observation")
    train.add_argument("--timesteps", type=int, default=50_000, help="training steps (default: 50000)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--n-envs", type=int, default=1)
    train.add_argument("--eval-episodes", type=int, default=20)
    train.add_argument("--output", default="runs", help="folder for the model, logs and results")
    train.add_argument("--device", default="auto")
    train.add_argument("--hyperparams", type=json.loads, default={}, help='JSON overrides, e.g. \'{"learning_rate": 3e-4}\'')
    train.add_argument("--no-progress-bar", action="store_true")
    train.add_argument("--verbose", type=int, default=0)
    return parser


def train(
    algo: str = "adrqn",
    env: str = "CartPole-v1",
    flicker: float = 0.5,
    timesteps: int = 50_000,
    seed: int = 0,
    n_envs: int = 1,
    eval_episodes: int = 20,
    output: str | Path = "runs",
    device: str = "auto",
    hyperparams: dict[str, Any] | None = None,
    progress_bar: bool = True,
    verbose: int = 0,
) -> dict[str, Any]:
    """
    Train, evaluate (greedy, on a separately seeded env) and save; return the results that were printed.

    :return: ``{"algo", "env", "flicker", "timesteps", "seed", "mean_reward", "std_reward", "model_path", ...}``
    """
    algo_class = ALGOS[algo]
    uses_action = algo_class.default_action_input != "none"
    run_dir = Path(output) / f"{algo}_{env.replace('/', '-')}_flicker{flicker:g}_seed{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    train_env = make_flicker_env(env, n_envs=n_envs, flicker_prob=flicker, seed=seed, prev_action=uses_action,
                                 monitor_dir=str(run_dir / "monitor"))
    kwargs = {**VECTOR_DEFAULTS, **(hyperparams or {})}
    kwargs["policy_kwargs"] = {**VECTOR_DEFAULTS["policy_kwargs"], **kwargs.get("policy_kwargs", {})}
    model = algo_class("MlpLstmPolicy", train_env, seed=seed, device=device, verbose=verbose,
                       tensorboard_log=str(run_dir / "tb"), **kwargs)
    start = time.time()
    model.learn(timesteps, progress_bar=progress_bar)
    train_seconds = time.time() - start
    model_path = run_dir / "model.zip"
    model.save(model_path)

    eval_env = make_flicker_env(env, n_envs=1, flicker_prob=flicker, seed=seed + 10_000, prev_action=uses_action)
    rewards, _ = evaluate_policy(model, eval_env, n_eval_episodes=eval_episodes, deterministic=True,
                                 return_episode_rewards=True)
    results = dict(
        algo=algo,
        env=env,
        flicker=flicker,
        timesteps=int(model.num_timesteps),
        seed=seed,
        eval_episodes=eval_episodes,
        mean_reward=float(np.mean(rewards)),
        std_reward=float(np.std(rewards)),
        train_seconds=round(train_seconds, 1),
        model_path=str(model_path),
    )
    (run_dir / "results.json").write_text(json.dumps(results, indent=2))
    return results


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "train":
        results = train(
            algo=args.algo,
            env=args.env,
            flicker=args.flicker,
            timesteps=args.timesteps,
            seed=args.seed,
            n_envs=args.n_envs,
            eval_episodes=args.eval_episodes,
            output=args.output,
            device=args.device,
            hyperparams=args.hyperparams,
            progress_bar=not args.no_progress_bar,
            verbose=args.verbose,
        )
        print(
            f"{results['algo'].upper()} on {results['env']} (flicker {results['flicker']:g}), "
            f"{results['timesteps']} steps in {results['train_seconds']:.0f} s: "
            f"final evaluation over {results['eval_episodes']} episodes: "
            f"{results['mean_reward']:.2f} ± {results['std_reward']:.2f}"
        )
        print(f"model saved to {results['model_path']}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
