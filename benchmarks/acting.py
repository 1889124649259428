"""The CPU acting loop on flickering Pong against SB3 DQN, by torch thread count, with its spread over repeated runs.

    python benchmarks/acting.py                 # 1 and 2 threads, 1 and 8 envs, cache on and off, 3 runs each
    python benchmarks/acting.py --quick         # a smoke run with tiny sizes (not written)

Each run is one call of ``throughput.collection_speed``: ADRQN (policy with LSTM state, ε-greedy, buffer add, no
update; flickering Pong, p = 0.5), SB3 DQN (``CnnPolicy``, 4 stacked frames) and the random-action env floor take
turns in five chunks, each reporting its median chunk. ``--runs`` such runs per setting give the median and the
range of the ADRQN/DQN ratio. "cache off" sets ``RecurrentQNetwork.use_acting_cache = False``: every acting step then
computes the LSTM input projection in full (sb3_adrqn/adrqn/acting_cache.py).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch as th
from _report import write_section  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from throughput import collection_speed

from sb3_adrqn.adrqn.policies import RecurrentQNetwork
from sb3_adrqn.envs import register_atari

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
SECTION = "acting"


def measure(threads: list[int], n_envs: list[int], runs: int, steps: int) -> list[dict[str, object]]:
    """One row per (threads, n_envs, cache): the steps/s of each run and their ratios."""
    rows = []
    for n_threads in threads:
        th.set_num_threads(n_threads)
        for envs in n_envs:
            for cache in (False, True):
                RecurrentQNetwork.use_acting_cache = cache
                speeds = [collection_speed(steps, envs) for _ in range(runs)]
                rows.append(
                    dict(
                        threads=n_threads,
                        n_envs=envs,
                        cache=cache,
                        adrqn=[s["adrqn"] for s in speeds],
                        dqn=[s["dqn"] for s in speeds],
                        floor=[s["floor"] for s in speeds],
                    )
                )
                print(rows[-1], flush=True)
    RecurrentQNetwork.use_acting_cache = True
    return rows


def table(rows: list[dict[str, object]]) -> list[str]:
    lines = [
        "| torch threads | n_envs | acting cache | ADRQN steps/s | DQN steps/s | ADRQN / DQN: median [min – max] | floor steps/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        adrqn, dqn = np.asarray(row["adrqn"]), np.asarray(row["dqn"])
        ratios = adrqn / dqn
        lines.append(
            f"| {row['threads']} | {row['n_envs']} | {'on' if row['cache'] else 'off'} | {np.median(adrqn):.0f} "
            f"| {np.median(dqn):.0f} | {np.median(ratios):.2f}× [{ratios.min():.2f} – {ratios.max():.2f}] "
            f"| {np.median(np.asarray(row['floor'])):.0f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--runs", type=int, default=3, help="runs per setting (the spread is over these)")
    parser.add_argument("--steps", type=int, default=4_000, help="acting steps per loop and run")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, one thread, not written")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    register_atari()
    if args.quick:
        args.threads, args.n_envs, args.runs, args.steps = [1], [1], 1, 100
    start = time.time()
    rows = measure(args.threads, args.n_envs, args.runs, args.steps)
    cmd = "python benchmarks/acting.py" + (" --quick" if args.quick else "")
    if not args.quick and (args.threads, args.n_envs, args.runs, args.steps) != ([1, 2], [1, 8], 3, 4_000):
        cmd += (
            f" --threads {' '.join(map(str, args.threads))} --n-envs {' '.join(map(str, args.n_envs))}"
            f" --runs {args.runs} --steps {args.steps}"
        )
    section = "\n".join(
        [
            f"<!-- {SECTION} -->",
            "## CPU acting loop by thread count (flickering Pong, p = 0.5)",
            "",
            f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}. "
            f"Date: {time.strftime('%Y-%m-%d')}. {args.runs} runs per row of {args.steps} acting steps per loop "
            f"({(time.time() - start) / 60:.0f} min in all). Command:",
            "",
            "```bash",
            cmd,
            "```",
            "",
            *table(rows),
            "",
            "Each run interleaves the three loops in five chunks and takes each loop's median chunk; the range is over "
            "the runs. ADRQN acts on single frames with its LSTM state, DQN on 4 stacked frames; the floor is the "
            "preprocessed env with random actions. Acting cache: the LSTM input projection of blank frames, per previous "
            "action, computed once per weight version (exact: bit for bit the uncached step with one env).",
            f"<!-- /{SECTION} -->",
            "",
        ]
    )
    print(section)
    if not (args.no_write or args.quick):
        write_section(DOC, SECTION, section, "Benchmarks")


if __name__ == "__main__":
    main()
