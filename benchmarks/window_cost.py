"""What a longer training window costs per update: library-default ADRQN on flickering CartPole, side by side.

One model per ``--lengths`` value (``sequence_length``, the library defaults otherwise), each filled with
``--fill`` random steps; then ``--reps`` rounds in turn of ``--steps`` gradient steps each (``train()``: sampling,
both passes, loss, backward, optimizer), so that every length meets the same machine load. Prints the median time
per update, one torch thread, and writes the table into docs/benchmarks.md (``--no-write``: print only):

    python benchmarks/window_cost.py --lengths 10 32 84
"""

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from _report import write_section  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from sb3_adrqn import ADRQN

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
SECTION = "window-cost"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lengths", type=int, nargs="+", default=[10, 32])
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--fill", type=int, default=4096, help="random steps stored before timing")
    parser.add_argument("--steps", type=int, default=20, help="gradient steps per round")
    parser.add_argument("--reps", type=int, default=6, help="rounds per length")
    parser.add_argument("--no-write", action="store_true", help="print the table without writing docs/benchmarks.md")
    args = parser.parse_args()
    th.set_num_threads(1)
    models = {}
    for length in dict.fromkeys(args.lengths):  # each length once, in the order given
        model = ADRQN("MlpLstmPolicy", "FlickerCartPole-v1", sequence_length=length, learning_starts=args.fill, seed=0)
        model.learn(args.fill)  # fills the buffer (random actions up to learning_starts)
        models[length] = model
    before = {length: model._n_updates for length, model in models.items()}
    times: dict[int, list[float]] = {length: [] for length in models}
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
        f"| `sequence_length` | ms per update ({args.batch_size} windows, median of {args.reps} x {args.steps}) | ratio |",
        "|---|---|---|",
    ]
    for length, measured in times.items():
        median = float(np.median(measured))
        rows.append(f"| {length} | {1000 * median:.2f} | {median / reference:.2f}x |")
    print("\n".join(rows))
    if not args.no_write:
        command = "python benchmarks/window_cost.py " + " ".join(sys.argv[1:])
        section = "\n".join(
            [
                f"<!-- {SECTION} -->",
                "## What a longer training window costs per update (CPU, side by side)",
                "",
                f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}, "
                f"one thread. Date: {time.strftime('%Y-%m-%d')}. Library-default ADRQN on flickering CartPole but for "
                "`sequence_length`; each length's rounds of `train()` in turn in one process, so that all meet the same "
                "load. Command:",
                "",
                "```bash",
                command.rstrip(),
                "```",
                "",
                *rows,
                "",
                "What the window buys (memories of up to about `sequence_length + n_steps` steps learnt quickly): "
                'docs/results.md, "The T-maze solved".',
                f"<!-- /{SECTION} -->",
                "",
            ]
        )
        write_section(DOC, SECTION, section, "Benchmarks")


if __name__ == "__main__":
    main()
