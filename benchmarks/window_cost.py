"""What a longer training window costs per update: library-default ADRQN on flickering CartPole, side by side.

One model per ``--lengths`` value (``sequence_length``, the library defaults otherwise), each filled with
``--fill`` random steps; then ``--reps`` rounds in turn of ``--steps`` gradient steps each (``train()``: sampling,
both passes, loss, backward, optimizer), so that every length meets the same machine load. Prints the median time
per update, one torch thread:

    python benchmarks/window_cost.py --lengths 10 32
"""

import argparse
import time

import numpy as np
import torch as th

from sb3_adrqn import ADRQN


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lengths", type=int, nargs="+", default=[10, 32])
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--fill", type=int, default=4096, help="random steps stored before timing")
    parser.add_argument("--steps", type=int, default=20, help="gradient steps per round")
    parser.add_argument("--reps", type=int, default=6, help="rounds per length")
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
    print(f"| `sequence_length` | ms per update ({args.batch_size} windows, median of {args.reps} x {args.steps}) | ratio |")
    print("|---|---|---|")
    for length, measured in times.items():
        median = float(np.median(measured))
        print(f"| {length} | {1000 * median:.2f} | {median / reference:.2f}x |")


if __name__ == "__main__":
    main()
