"""How a flickering-CartPole model's greedy episodes fail: the pole or the cart, and after how many blank frames.

Plays ``--episodes`` greedy episodes of ``CartPole-v1`` with each observation blanked with probability ``--flicker``
(``FlickerObservation``; the previous action through ``PrevActionWrapper`` when the model takes it), the ``i``-th
reset with seed ``--seed + i``, the LSTM state carried through each episode. For each model it prints how the
episodes ended (the pole fallen, the cart off the track, or the 500-step limit) and the pole-fall hazard: of the
steps whose previous ``--window`` observations held ``k`` blank ones, the fraction after which the pole fell. A policy
whose memory dead-reckons the pole through blank frames has a hazard that does not grow with ``k``; one that needs
to see the pole has a hazard that climbs with ``k``.

    sb3-adrqn train --output runs                           # the README's main job
    python benchmarks/flicker_failures.py runs/adrqn_CartPole-v1_flicker0.5_seed0/model.zip --episodes 100
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from defaults_sweep import episode_end  # a sibling script, as when run: how a CartPole episode ended

from sb3_adrqn.adrqn import ADRQN
from sb3_adrqn.experiments.evaluation import load_model
from sb3_adrqn.wrappers import FlickerObservation, PrevActionWrapper

ENDS = ("angle", "position", "limit")


def play(model: ADRQN, episodes: int, flicker: float, seed: int, window: int) -> dict[str, Any]:
    """
    The greedy episodes of ``model``: how each ended, and per count ``k`` of blank frames among the previous
    ``window`` observations the number of steps and of pole falls right after them.
    """
    uses_action = model.policy.action_input != "none"
    ends: Counter[str] = Counter()
    steps, falls = np.zeros(window + 1, dtype=np.int64), np.zeros(window + 1, dtype=np.int64)
    returns = []
    for i in range(episodes):
        env: gym.Env = FlickerObservation(gym.make("CartPole-v1"), flicker_prob=flicker)
        if uses_action:
            env = PrevActionWrapper(env)
        obs, info = env.reset(seed=seed + i)
        state, start = None, np.ones((1,), dtype=bool)
        blanks = [bool(info["obscured"])]  # whether each observation so far was blank
        length = 0
        while True:
            batch = {key: value[None] for key, value in obs.items()} if isinstance(obs, dict) else obs[None]
            action, state = model.predict(batch, state=state, episode_start=start, deterministic=True)
            start[:] = False
            seen = blanks[-window:]  # the observations the action was chosen after (the latest one included)
            obs, _, terminated, truncated, info = env.step(int(action[0]))
            length += 1
            if len(seen) == window:
                blank = sum(seen)
                steps[blank] += 1
                falls[blank] += terminated and episode_end(env, truncated=False) == "angle"
            blanks.append(bool(info["obscured"]))
            if terminated or truncated:
                # A pole that falls on the time limit's last step counts as fallen (the sweep's "limit" is truncation).
                ends[episode_end(env, truncated=not terminated)] += 1
                returns.append(length)
                break
        env.close()
    return dict(ends=ends, steps=steps, falls=falls, returns=returns)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", type=Path, help="model .zip files trained on flickering CartPole-v1")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--flicker", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=50_000, help="the first episode's reset seed")
    parser.add_argument("--window", type=int, default=10, help="the observations counted before each step")
    args = parser.parse_args()
    th.set_num_threads(1)
    rows = []
    for path in args.models:
        result = play(load_model(path, device="cpu"), args.episodes, args.flicker, args.seed, args.window)
        rows.append((path, result))
        ends = ", ".join(f"{name} {result['ends'][name]}" for name in ENDS)
        print(f"{path}: mean return {np.mean(result['returns']):.1f} over {args.episodes} episodes; ended: {ends}")
    print()
    counts = range(args.window // 2, args.window + 1)
    print(
        f"| pole falls per 1000 steps, by blank frames among the previous {args.window} | "
        + " | ".join(f"≤ {k}" if k == counts[0] else str(k) for k in counts)
        + " |"
    )
    print("|---|" + "---|" * len(counts))
    for path, result in rows:
        cells = []
        for k in counts:
            picked = slice(0, k + 1) if k == counts[0] else slice(k, k + 1)
            n, falls = result["steps"][picked].sum(), result["falls"][picked].sum()
            cells.append(f"{1000 * falls / n:.1f} ({falls}/{n})" if n else "—")
        print(f"| {path} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
