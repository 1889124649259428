"""What a longer training window costs per update: library-default ADRQN on flickering CartPole, side by side.

One model per ``--lengths`` value (``sequence_length``, the library defaults otherwise), each filled with
``--fill`` random steps; then ``--reps`` rounds in turn of ``--steps`` gradient steps each (``train()``: sampling,
both passes, loss, backward, optimizer), so that every length meets the same machine load. Prints the median time
per update, one torch thread, and writes the table into docs/benchmarks.md (``--no-write``: print only):

    python benchmarks/window_cost.py --lengths 10 32 84

A length may also name windows from episode starts: ``32@0.25`` (a quarter of each batch from episode starts, at the
same length: ``replay_buffer_kwargs=dict(episode_start_fraction=0.25)``), ``10+32@0.125`` (an eighth from episode
starts as 32-step windows of their own: ``episode_start_length=32``):

    python benchmarks/window_cost.py --lengths 10 10+32@0.125 10+32@0.25 32@0.25
"""

import argparse
import os
import platform
import re
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from _report import write_section  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from sb3_adrqn import ADRQN

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
SECTION = "window-cost"
SPEC = re.compile(r"^(\d+)(?:\+(\d+))?(?:@([0-9.]+))?$")


def model_kwargs(spec: str) -> dict:
    """The keywords of ``spec`` (``L``, ``L@f`` or ``L+Ls@f``, see the module's docstring) on top of the defaults."""
    match = SPEC.match(spec)
    if match is None:
        raise argparse.ArgumentTypeError(f"{spec!r} is not a window: L, L@FRACTION or L+START_LENGTH@FRACTION")
    length, start_length, fraction = match.groups()
    if start_length is not None and fraction is None:
        raise argparse.ArgumentTypeError(f"{spec!r}: windows from episode starts need their share, e.g. {spec}@0.25")
    kwargs: dict = dict(sequence_length=int(length))
    if fraction is not None:
        buffer = dict(episode_start_fraction=float(fraction))
        if start_length is not None:
            buffer["episode_start_length"] = int(start_length)
        kwargs["replay_buffer_kwargs"] = buffer
    return kwargs


def spec(text: str) -> str:
    model_kwargs(text)  # checked here, so that a mistyped window stops the script before any model is built
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lengths", type=spec, nargs="+", default=["10", "32"], help="L, L@FRACTION or L+START@FRACTION")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--fill", type=int, default=4096, help="random steps stored before timing")
    parser.add_argument("--steps", type=int, default=20, help="gradient steps per round")
    parser.add_argument("--reps", type=int, default=6, help="rounds per length")
    parser.add_argument("--no-write", action="store_true", help="print the table without writing docs/benchmarks.md")
    parser.add_argument("--note", default="", help="a sentence on the conditions (e.g. other load), under the table")
    args = parser.parse_args()
    th.set_num_threads(1)
    models = {}
    for length in dict.fromkeys(args.lengths):  # each length once, in the order given
        model = ADRQN("MlpLstmPolicy", "FlickerCartPole-v1", learning_starts=args.fill, seed=0, **model_kwargs(length))
        model.learn(args.fill)  # fills the buffer (random actions up to learning_starts)
        models[length] = model
    before = {length: model._n_updates for length, model in models.items()}
    times: dict[str, list[float]] = {length: [] for length in models}
    for _ in range(args.reps):
        for length, model in models.items():
            start = time.perf_counter()
            model.train(gradient_steps=args.steps, batch_size=args.batch_size)
            times[length].append((time.perf_counter() - start) / args.steps)
    for length, model in models.items():
        ran = model._n_updates - before[length]
        if ran != args.reps * args.steps:  # train() returns at once while the buffer holds too little
            parser.error(f"sequence_length={length}: {ran} updates ran, not {args.reps * args.steps} (raise --fill)")
    reference = float(np.median(times[args.lengths[0]]))
    rows = [
        f"| `sequence_length` | from episode starts | ms per update ({args.batch_size} windows, median of {args.reps} x "
        f"{args.steps}) | ratio |",
        "|---|---|---|---|",
    ]
    for length, measured in times.items():
        median = float(np.median(measured))
        buffer = model_kwargs(length).get("replay_buffer_kwargs", {})
        starts = "—"
        if buffer:
            starts = f"{buffer['episode_start_fraction']:g} of the windows"
            starts += f", {buffer['episode_start_length']} steps long" if "episode_start_length" in buffer else ""
        rows.append(
            f"| {model_kwargs(length)['sequence_length']} | {starts} | {1000 * median:.2f} | {median / reference:.2f}x |"
        )
    print("\n".join(rows))
    if not args.no_write:
        command = "python benchmarks/window_cost.py " + shlex.join(sys.argv[1:])
        section = "\n".join(
            [
                f"<!-- {SECTION} -->",
                "## What a longer training window costs per update (CPU, side by side)",
                "",
                f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}, "
                f"one thread. Date: {time.strftime('%Y-%m-%d')}. Library-default ADRQN on flickering CartPole but for "
                "`sequence_length` and the windows from episode starts (`replay_buffer_kwargs`: `episode_start_fraction`, "
                "`episode_start_length`); each setting's rounds of `train()` in turn in one process, so that all meet "
                "the same load. Command:",
                "",
                "```bash",
                command.rstrip(),
                "```",
                "",
                *rows,
                "",
                *([args.note, ""] if args.note else []),
                "What the window buys (memories of up to about `sequence_length + n_steps` steps learnt quickly): "
                'docs/results.md, "The T-maze solved".',
                f"<!-- /{SECTION} -->",
                "",
            ]
        )
        write_section(DOC, SECTION, section, "Benchmarks")


if __name__ == "__main__":
    main()
