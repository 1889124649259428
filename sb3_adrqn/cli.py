"""The ``sb3-adrqn`` command line (also ``python -m sb3_adrqn``).

``sb3-adrqn train`` with no arguments trains ADRQN on flickering CartPole (``flicker_prob=0.5``) on a CPU in a
few minutes, shows SB3's progress bar, prints the final evaluation and saves the ``.zip``. ``evaluate``,
``generalize`` and ``compare`` run the paper's test protocol, observation-probability sweep and comparisons.
"""

import argparse
import json
import os
import sys
import traceback
import warnings
from typing import Any, NoReturn

import torch as th

from sb3_adrqn import experiments
from sb3_adrqn.checks import UsageError
from sb3_adrqn.common.atomic import write_text_atomic

PROG = "sb3-adrqn"
#: Set to 1 (or pass ``--debug``) to see the traceback of an error instead of its one-line message.
DEBUG_ENV = "SB3_ADRQN_DEBUG"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``sb3-adrqn: error: ...``, exit status 2) instead of the usage block."""

    def error(self, message: str) -> NoReturn:
        command = self.prog.removeprefix(PROG).strip()
        hint = f"see '{PROG} {command} --help'" if command else f"see '{PROG} --help'"
        self.exit(2, f"{PROG}: error: {message} ({hint})\n")


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON ({exc}); write e.g. '{{\"learning_rate\": 3e-4}}'") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object such as '{{\"learning_rate\": 3e-4}}', got {text!r}")
    return value


def _num_threads(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if value == 0 or value < -1:
        raise argparse.ArgumentTypeError(f"must be a positive number of threads, or -1 for torch's default, got {value}")
    return value


def _add_num_threads(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--num-threads",
        type=_num_threads,
        default=-1,
        help="torch threads (torch.set_num_threads; default -1: torch's own, one per core). 1 keeps a run from "
        "slowing down when other processes share the cores",
    )


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="ADRQN / DRQN / DDRQN for Stable-Baselines3")
    parser.add_argument("--debug", action="store_true", help=f"show tracebacks (also: {DEBUG_ENV}=1)")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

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
    tr.add_argument("--overwrite", action="store_true", help="replace the run folder if it already holds a run")
    tr.add_argument("--prev-reward", action="store_true", help="feed the previous reward beside the previous action")
    tr.add_argument("--output", default="runs", help="folder for the run folders (model, logs, results)")
    tr.add_argument("--device", default="auto")
    _add_num_threads(tr)
    tr.add_argument(
        "--hyperparams",
        type=_json_object,
        default={},
        help="JSON overrides of the algorithm's keywords, e.g. '{\"learning_rate\": 3e-4}'",
    )
    tr.add_argument("--no-progress-bar", action="store_true")
    tr.add_argument("--verbose", type=int, default=0)

    ev = commands.add_parser("evaluate", help="test a model: mean ± std over episodes (paper §4.3)")
    ev.add_argument("model")
    ev.add_argument("--env", help="env id (default: the one in results.json beside the model, else CartPole-v1)")
    ev.add_argument("--flicker", type=float, help="flicker probability (default: the training one, else 0.5)")
    ev.add_argument("--episodes", type=int, default=50)
    ev.add_argument("--epsilon", type=float, default=0.0)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--csv", help="write the episode scores to this CSV file")
    ev.add_argument("--json", help="write the results to this JSON file")
    ev.add_argument("--device", default="auto")
    _add_num_threads(ev)

    ge = commands.add_parser("generalize", help="scores across observation probabilities (paper Figures 4-5)")
    ge.add_argument("model")
    ge.add_argument("--env", help="env id (default: the one in results.json beside the model, else CartPole-v1)")
    ge.add_argument("--probs", default="0:1:0.1", help="start:stop:step (inclusive) or a comma list")
    ge.add_argument("--episodes", type=int, default=10)
    ge.add_argument("--seed", type=int, default=0)
    ge.add_argument("--output", help="folder for generalize.csv / generalize.png (default: the model's folder)")
    ge.add_argument("--device", default="auto")
    _add_num_threads(ge)

    co = commands.add_parser("compare", help="learning curves and a results table of several runs")
    co.add_argument("runs", nargs="+", help="run folders written by train")
    co.add_argument("--output", default="compare")
    return parser


def _model_env(args: argparse.Namespace) -> None:
    """Fill in ``--env`` / ``--flicker`` from the ``results.json`` that train wrote beside the model."""
    meta = experiments.run_metadata(args.model)
    if args.env is None:
        args.env = meta.get("env", "CartPole-v1")
    if getattr(args, "flicker", 0.0) is None:
        args.flicker = meta.get("flicker", 0.5)


def _run(args: argparse.Namespace) -> None:
    if getattr(args, "num_threads", -1) > 0:
        th.set_num_threads(args.num_threads)
    if args.command == "train":
        results = experiments.train(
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
            eval_freq=args.eval_freq,
            checkpoint_freq=args.checkpoint_freq,
            resume=args.resume,
            prev_reward=args.prev_reward,
            overwrite=args.overwrite,
        )
        print(
            f"{results['algo'].upper()} on {results['env']} (flicker {results['flicker']:g}), "
            f"{results['timesteps']} steps in {results['train_seconds']:.0f} s: "
            f"final evaluation over {results['eval_episodes']} episodes: "
            f"{results['mean_reward']:.2f} ± {results['std_reward']:.2f}"
        )
        print(f"model saved to {results['model_path']}")
    elif args.command == "evaluate":
        _model_env(args)
        res = experiments.evaluate(
            args.model,
            env=args.env,
            flicker=args.flicker,
            episodes=args.episodes,
            epsilon=args.epsilon,
            seed=args.seed,
            device=args.device,
        )
        print(
            f"{args.model} on {args.env} (flicker {args.flicker:g}, ε={args.epsilon:g}): "
            f"{res['mean_reward']:.2f} ± {res['std_reward']:.2f} over {args.episodes} episodes"
        )
        if args.csv:
            lines = ["episode,reward,length"] + [
                f"{i},{r:.6g},{n}" for i, (r, n) in enumerate(zip(res["episode_rewards"], res["episode_lengths"], strict=True))
            ]
            write_text_atomic(args.csv, "\n".join(lines) + "\n")
        if args.json:
            write_text_atomic(args.json, json.dumps(res, indent=2))
    elif args.command == "generalize":
        _model_env(args)
        rows = experiments.generalize(
            args.model,
            env=args.env,
            probs=args.probs,
            episodes=args.episodes,
            seed=args.seed,
            output=args.output,
            device=args.device,
        )
        for row in rows:
            print(f"observation prob {row['observation_prob']:.2f}: {row['mean_reward']:.2f} ± {row['std_reward']:.2f}")
    elif args.command == "compare":
        print(experiments.compare(args.runs, output=args.output), end="")


def _format_warning(message: Warning | str, category: type[Warning], *args: Any, **kwargs: Any) -> str:
    return f"{PROG}: warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    """
    Run one command. A mistake in the input (a bad value, an unknown env id or hyperparameter, a missing or unreadable
    file, a run folder that would be damaged) prints ``sb3-adrqn: error: <what is wrong>`` and returns 2; ``--debug``
    or ``SB3_ADRQN_DEBUG=1`` shows the traceback instead.
    """
    args = _parser().parse_args(argv)
    debug = args.debug or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    if debug:
        _run(args)
        return 0
    previous = warnings.formatwarning
    warnings.formatwarning = _format_warning
    try:
        _run(args)
    except (UsageError, ValueError, FileNotFoundError, IsADirectoryError, PermissionError, ImportError) as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug rather than a mistake: still one line, with the way to the traceback
        print(
            f"{PROG}: error: unexpected {type(exc).__name__}: {_one_line(exc)} (run with --debug for the traceback; "
            "please report it)",
            file=sys.stderr,
        )
        traceback.clear_frames(exc.__traceback__)
        return 1
    finally:
        warnings.formatwarning = previous
    return 0


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
