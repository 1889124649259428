"""Soak run: a replay buffer that wraps around many times on flickering CartPole with n_envs=4, checking every
sampled window and recording resident memory once per buffer cycle. Writes its table to docs/benchmarks.md.

    python benchmarks/soak.py --cycles 20 --buffer-size 2000
    python benchmarks/soak.py --cycles 20 --buffer-size 2000 --prioritized   # sum-tree: also checks its sums

With ``--prioritized`` the check also compares the sum-tree's root with the sum of its leaves (no drift over the
cycles) and checks that the write head has no priority (it can never be sampled).
"""

import argparse
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import psutil
from _report import write_section  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_adrqn import ADRQN
from sb3_adrqn.common.buffers import PrioritizedSequenceReplayBuffer
from sb3_adrqn.wrappers import FlickerObservation, PrevActionWrapper

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
SECTION = "soak"


class EpisodeTag(gym.Wrapper):
    """Append (env rank, episode counter, step) to the observation, outside the flicker (never blanked)."""

    def __init__(self, env: gym.Env, rank: int) -> None:
        super().__init__(env)
        inner = env.observation_space
        low = np.concatenate([inner.low, [0, 0, 0]]).astype(np.float32)
        high = np.concatenate([inner.high, [np.inf, np.inf, np.inf]]).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.rank, self.episode, self.t = rank, -1, 0

    def _tag(self, obs):
        return np.concatenate([obs, [self.rank, self.episode, self.t]]).astype(np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.episode += 1
        self.t = 0
        return self._tag(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        return self._tag(obs), reward, terminated, truncated, info


def check_windows(buffer, n_samples=256):
    """Count windows that mix envs or episodes, skip steps, or carry a wrong next observation."""
    data = buffer.sample(n_samples)
    obs = data.observations["obs"].numpy()[..., -3:]
    mask = data.mask.numpy().astype(bool)
    bad = 0
    for b in range(n_samples):
        n = int(mask[b].sum())
        rank, episode, start = obs[b, 0]
        expected = np.stack([np.full(n + 1, rank), np.full(n + 1, episode), start + np.arange(n + 1)], axis=1)
        bad += int(not np.array_equal(obs[b, : n + 1], expected))
    return bad


class Soak(BaseCallback):
    def __init__(self, every):
        super().__init__()
        self.every, self.rows, self.bad, self.checked = every, [], 0, 0
        self.max_drift, self.head_with_priority = 0.0, 0

    def _on_step(self):
        if self.n_calls % self.every == 0:
            buffer = self.model.replay_buffer
            self.bad += check_windows(buffer)
            if isinstance(buffer, PrioritizedSequenceReplayBuffer):
                tree = buffer.priorities
                leaves = tree[np.arange(tree.capacity)]
                self.max_drift = max(self.max_drift, abs(tree.total - leaves.sum()) / leaves.sum())
                self.head_with_priority += int((tree[buffer.pos * buffer.n_envs + np.arange(buffer.n_envs)] > 0).sum())
            self.checked += 256
            self.rows.append((self.model.num_timesteps, psutil.Process(os.getpid()).memory_info().rss / 2**20))
        return True


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--cycles", type=int, default=20)
    parser.add_argument("--buffer-size", type=int, default=2000)
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--prioritized", action="store_true", help="prioritised replay (sum-tree)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    section_id = SECTION + ("-prioritized" if args.prioritized else "")

    def make(rank):
        return lambda: PrevActionWrapper(EpisodeTag(FlickerObservation(Monitor(gym.make("CartPole-v1")), 0.5), rank))

    env = DummyVecEnv([make(rank) for rank in range(args.n_envs)])
    env.seed(0)
    model = ADRQN(
        "MlpLstmPolicy",
        env,
        buffer_size=args.buffer_size,
        learning_starts=500,
        train_freq=8,
        gradient_steps=1,
        batch_size=32,
        target_update_interval=500,
        policy_kwargs=dict(lstm_hidden_size=32, action_embedding_dim=8),
        seed=0,
        prioritized=args.prioritized,
    )
    total = args.cycles * args.buffer_size + args.buffer_size
    soak = Soak(every=max(args.buffer_size // args.n_envs, 1))  # one check per buffer cycle
    start = time.time()
    model.learn(total, callback=soak)
    seconds = time.time() - start
    cycles = model.num_timesteps / args.buffer_size
    rss = [r for _, r in soak.rows]
    lines = ["| timesteps | buffer cycles | resident memory (MiB) |", "|---|---|---|"]
    shown = soak.rows[:: max(len(soak.rows) // 10, 1)]
    if shown[-1] != soak.rows[-1]:
        shown.append(soak.rows[-1])
    for steps, mem in shown:
        lines.append(f"| {steps} | {steps / args.buffer_size:.1f} | {mem:.1f} |")
    summary = (
        f"{model.num_timesteps} steps ({cycles:.1f} buffer cycles) in {seconds:.0f} s; {soak.checked} sampled windows "
        f"checked, {soak.bad} invalid; resident memory from the first to the last check: {rss[0]:.1f} → "
        f"{rss[-1]:.1f} MiB (max {max(rss):.1f})."
    )
    if args.prioritized:
        summary += (
            f" Sum-tree: largest relative gap between the root and the sum of the leaves {soak.max_drift:.1e}; "
            f"write-head slots with a priority: {soak.head_with_priority}."
        )
    cmd = f"python benchmarks/soak.py --cycles {args.cycles} --buffer-size {args.buffer_size} --n-envs {args.n_envs}"
    cmd += " --prioritized" if args.prioritized else ""
    title = ", prioritized=True" if args.prioritized else ""
    section = (
        f"<!-- {section_id} -->\n## Soak: replay wrap-around (flickering CartPole, n_envs={args.n_envs}{title})\n\n"
        f"Command:\n\n```bash\n{cmd}\n```\n\n{summary}\n\n" + "\n".join(lines) + f"\n<!-- /{section_id} -->\n"
    )
    print(section)
    if not args.no_write:
        write_section(DOC, section_id, section, "Benchmarks")
    if soak.bad or soak.head_with_priority or soak.max_drift > 1e-9:
        raise SystemExit(
            f"{soak.bad} invalid windows, {soak.head_with_priority} write-head slots with a priority, "
            f"sum-tree drift {soak.max_drift:.1e}"
        )


if __name__ == "__main__":
    main()
