"""Fixed per-call costs of the vector defaults on the CPU, each exact saver against the path it replaces, side by side.

Three tables, every pair measured in turn in one process (``--reps`` rounds of ``--calls`` calls each, the median
round reported), with the library defaults' torch threads (``--threads``, default 2 as on this project's machine):

* the acting step (``RecurrentQNetwork.forward``, one env, no gradient) with and without the acting cache, on a blank
  and a non-blank observation, for networks of several first-layer input sizes (``--sizes HIDDEN:OBS_DIM ...``): the
  cache pays only for large input projections, which is what ``RecurrentQNetwork.acting_cache_min_weights`` encodes;
* one acting step's sum-tree write (two leaves) through the plain-Python path and the vectorised one;
* the optimizer step (Adam with ``foreach`` on and off) and the gradient clipping (over the online network's
  parameters or over all of the policy's) on the vector default's gradients.

Prints the tables and writes them into docs/benchmarks.md (``--no-write``: print only):

    python benchmarks/acting_overhead.py
"""

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from _report import write_section  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from sb3_adrqn import ADRQN
from sb3_adrqn.adrqn.policies import RecurrentQNetwork
from sb3_adrqn.common import sum_tree
from sb3_adrqn.wrappers import OBS_KEY, PREV_ACTION_KEY

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
SECTION = "acting-overhead"


class Resized(gym.ObservationWrapper):
    """CartPole with its observation repeated up to ``dim`` values: a vector env with a wider input."""

    def __init__(self, env: gym.Env, dim: int) -> None:
        super().__init__(env)
        self.dim = dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.resize(observation, self.dim).astype(np.float32)


def per_call_us(calls: dict[str, Callable[[], object]], n_calls: int, reps: int) -> dict[str, float]:
    """Median over ``reps`` rounds (each callable in turn per round) of the time per call, in µs."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    for fn in calls.values():
        fn()  # warm up (the cache's first rows, lazy initialisation)
    for _ in range(reps):
        for name, fn in calls.items():
            start = time.perf_counter()
            for _ in range(n_calls):
                fn()
            times[name].append((time.perf_counter() - start) / n_calls * 1e6)
    return {name: float(np.median(measured)) for name, measured in times.items()}


def cache_row(hidden: int, dim: int, n_calls: int, reps: int) -> str:
    """One network's acting step with the cache and without, on a blank and a non-blank observation."""
    model = ADRQN("MlpLstmPolicy", Resized(gym.make("CartPole-v1"), dim), policy_kwargs=dict(lstm_hidden_size=hidden), seed=0)
    q_net = model.policy.q_net
    q_net.set_training_mode(False)
    blank = {OBS_KEY: th.zeros(1, dim), PREV_ACTION_KEY: th.zeros(1, dtype=th.long)}
    seen = {OBS_KEY: th.ones(1, dim), PREV_ACTION_KEY: th.zeros(1, dtype=th.long)}
    state, starts = q_net.initial_state(1), th.zeros(1)
    q_net.acting_cache_min_weights = 0  # on or off by use_acting_cache alone

    def step(obs: dict[str, th.Tensor], cache: bool) -> Callable[[], object]:
        def call() -> object:
            q_net.use_acting_cache = cache
            with th.no_grad():
                return q_net(obs, state, starts)

        return call

    us = per_call_us(
        {
            "on blank": step(blank, True),
            "on seen": step(seen, True),
            "off blank": step(blank, False),
            "off seen": step(seen, False),
        },
        n_calls,
        reps,
    )
    del q_net.use_acting_cache, q_net.acting_cache_min_weights  # back to the class's settings
    weights = q_net.lstm.weight_ih_l0.numel()
    on, off = (us["on blank"] + us["on seen"]) / 2, (us["off blank"] + us["off seen"]) / 2
    uses = "cache" if weights >= RecurrentQNetwork.acting_cache_min_weights else "plain"
    return (
        f"| {hidden} | {dim} | {weights:,} | {us['on blank']:.0f} / {us['on seen']:.0f} | "
        f"{us['off blank']:.0f} / {us['off seen']:.0f} | {on:.0f} / {off:.0f} | {'cache' if on < off else 'plain'} | {uses} |"
    )


def cache_rows(sizes: list[tuple[int, int]], n_calls: int, reps: int) -> list[str]:
    header = [
        "| LSTM units | observation values | first-layer input weights | cache on: blank / non-blank (µs) "
        "| cache off: blank / non-blank (µs) | flicker 0.5 mean on / off | faster | the class uses |",
        "|---|---|---|---|---|---|---|---|",
    ]
    return header + [cache_row(hidden, dim, n_calls, reps) for hidden, dim in sizes]


def tree_rows(n_calls: int, reps: int) -> list[str]:
    indices, values = np.array([1234, 1235]), np.array([0.7, 0.0])
    trees = {name: sum_tree.SumTree(50_000) for name in ("plain Python", "vectorised")}
    default = sum_tree._SCALAR_UPDATE_MAX

    def write(name: str, scalar_max: int) -> Callable[[], object]:
        def call() -> object:
            sum_tree._SCALAR_UPDATE_MAX = scalar_max
            return trees[name].update(indices, values)

        return call

    try:
        us = per_call_us({"plain Python": write("plain Python", default), "vectorised": write("vectorised", 0)}, n_calls, reps)
    finally:
        sum_tree._SCALAR_UPDATE_MAX = default
    assert np.array_equal(trees["plain Python"]._tree, trees["vectorised"]._tree)
    return [
        "| sum-tree write of one acting step (2 leaves, 50,000 leaves) | µs per write |",
        "|---|---|",
        *(f"| {name} | {value:.1f} |" for name, value in us.items()),
    ]


def update_rows(n_calls: int, reps: int) -> list[str]:
    model = ADRQN("MlpLstmPolicy", "FlickerCartPole-v1", seed=0)
    policy, online = model.policy, list(model.q_net.parameters())
    for parameter in online:
        parameter.grad = th.randn_like(parameter) * 1e-3
    optimizer = policy.optimizer

    def adam(foreach: bool | None) -> Callable[[], object]:
        def call() -> object:
            for group in optimizer.param_groups:
                group["foreach"] = foreach
            return optimizer.step()

        return call

    us = per_call_us(
        {
            "Adam step, foreach (the default)": adam(True),
            "Adam step, per-tensor loop (torch's CPU default)": adam(None),
            "clip_grad_norm_ over the online network's parameters": lambda: th.nn.utils.clip_grad_norm_(online, 1e9),
            "clip_grad_norm_ over the policy's (target and average included)": lambda: th.nn.utils.clip_grad_norm_(
                policy.parameters(), 1e9
            ),
        },
        n_calls,
        reps,
    )
    return ["| per update, vector default | µs |", "|---|---|", *(f"| {name} | {value:.0f} |" for name, value in us.items())]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--sizes", nargs="+", default=["64:4", "64:4096", "512:512", "256:2048", "512:1024", "512:4096"], help="HIDDEN:OBS_DIM"
    )
    parser.add_argument("--calls", type=int, default=500, help="calls per round")
    parser.add_argument("--reps", type=int, default=5, help="rounds")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--no-write", action="store_true", help="print the tables without writing docs/benchmarks.md")
    args = parser.parse_args()
    sizes = []
    for text in args.sizes:
        hidden, _, dim = text.partition(":")
        if not (hidden.isdigit() and dim.isdigit() and int(hidden) > 0 and int(dim) > 0):
            parser.error(f"--sizes takes HIDDEN:OBS_DIM with positive integers, got {text!r}")
        sizes.append((int(hidden), int(dim)))
    th.set_num_threads(args.threads)
    tables = [
        cache_rows(sizes, args.calls, args.reps),
        tree_rows(args.calls, args.reps),
        update_rows(args.calls, args.reps),
    ]
    text = "\n\n".join("\n".join(rows) for rows in tables)
    print(text)
    if not args.no_write:
        command = "python benchmarks/acting_overhead.py " + " ".join(sys.argv[1:])
        section = "\n".join(
            [
                f"<!-- {SECTION} -->",
                "## Fixed per-call costs of the vector defaults (CPU, side by side)",
                "",
                f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}, "
                f"{args.threads} threads. Date: {time.strftime('%Y-%m-%d')}. Median of {args.reps} rounds of "
                f"{args.calls} calls, the paths of each table in turn. Command:",
                "",
                "```bash",
                command.rstrip(),
                "```",
                "",
                text,
                f"<!-- /{SECTION} -->",
                "",
            ]
        )
        write_section(DOC, SECTION, section, "Benchmarks")


if __name__ == "__main__":
    main()
