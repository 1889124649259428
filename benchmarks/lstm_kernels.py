"""oneDNN's LSTM against PyTorch's native CPU kernel, for the network sizes of sb3-adrqn, on one torch thread.

    python benchmarks/lstm_kernels.py [--repeats 3]

``nn.LSTM`` on CPU runs oneDNN's RNN unless ``torch.backends.mkldnn.enabled`` is False, a process-wide switch that the
library does not touch (docs/benchmarks.md, "LSTM kernels"). This measures what that switch would change: a training
window (B = 32, L + 1 = 11 steps, forward and backward) and one acting step through ``nn.LSTM`` (B = 1, T = 1; the
policy's acting step goes through ``torch.lstm_cell`` instead, which neither kernel choice affects). Each cell is the
median of ``--repeats`` timings, interleaved so that both kernels see the same machine load.
"""

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch as th  # noqa: E402

SIZES = {"vector default (4 + 16 -> 64)": (20, 64), "paper (3136 + 512 -> 512)": (3648, 512)}
SHAPES = {"training window (32 x 11, fwd + bwd)": (32, 11, True), "one step (1 x 1, fwd)": (1, 1, False)}


def time_lstm(inputs: int, hidden: int, batch: int, steps: int, backward: bool, onednn: bool, calls: int) -> float:
    """Milliseconds per call of ``nn.LSTM`` (after 3 warm-up calls) with oneDNN on or off."""
    lstm = th.nn.LSTM(inputs, hidden, batch_first=True)
    x = th.randn(batch, steps, inputs)
    previous, th.backends.mkldnn.enabled = th.backends.mkldnn.enabled, onednn  # this script's process only
    try:
        for i in range(3 + calls):
            if i == 3:
                start = time.perf_counter()
            out, _ = lstm(x)
            if backward:
                out.sum().backward()
        return (time.perf_counter() - start) / calls * 1e3
    finally:
        th.backends.mkldnn.enabled = previous


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    th.set_num_threads(1)
    print("| network | call | oneDNN (ms) | native (ms) | native / oneDNN |")
    print("| --- | --- | ---: | ---: | ---: |")
    for size, (inputs, hidden) in SIZES.items():
        calls = 20 if hidden > 100 else 200
        for shape, (batch, steps, backward) in SHAPES.items():
            onednn, native = [], []
            for _ in range(args.repeats):
                onednn.append(time_lstm(inputs, hidden, batch, steps, backward, True, calls))
                native.append(time_lstm(inputs, hidden, batch, steps, backward, False, calls))
            a, b = statistics.median(onednn), statistics.median(native)
            print(f"| {size} | {shape} | {a:.2f} | {b:.2f} | {b / a:.2f} |", flush=True)


if __name__ == "__main__":
    main()
