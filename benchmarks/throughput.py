"""Throughput and memory of ADRQN against SB3 DQN and against the network's own cost, side by side in one run.

    python benchmarks/throughput.py            # full run (about 10 minutes on 2 CPU cores)
    python benchmarks/throughput.py --quick    # smoke run with tiny sizes

Measures (see docs/benchmarks.md for the table this writes):
1. update overhead: time of a full ``train()`` step (sampling, target, loss, backward, optimizer) over the bare network
   work on the same batch already in memory; the same for SB3 DQN;
2. collection speed on PongNoFrameskip-v4 (acting loop only: policy forward with state, ε-greedy, buffer add) for
   ADRQN and SB3 DQN (CnnPolicy, 4 stacked frames), the raw preprocessed env with random actions as the floor, and
   end-to-end training steps/s at train_freq 4 with the multiply-add ratio of the two networks beside it;
3. replay memory per stored transition for 84×84 frames, and the resident memory of a full buffer;
4. the time to sample one batch from the full buffer;
5. scaling of 1 and 4 with the sequence length and batch size, and of 2 with n_envs.
"""

import argparse
import gc
import os
import platform
import time
from pathlib import Path

import numpy as np
import psutil
import torch as th
from _report import write_section  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import make_atari_env
from stable_baselines3.common.vec_env import VecFrameStack
from torch.nn import functional as F

from sb3_adrqn import ADRQN
from sb3_adrqn.common.buffers import PrioritizedSequenceReplayBuffer, RecurrentSequenceReplayBuffer
from sb3_adrqn.envs import make_flicker_atari_env, register_atari

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
SECTION = "throughput"
FRAME = spaces.Box(0, 255, shape=(1, 84, 84), dtype=np.uint8)
N_ACTIONS = 6


def frames_space():
    return spaces.Dict({"obs": FRAME, "prev_action": spaces.Discrete(N_ACTIONS)})


def fill_recurrent(buffer: RecurrentSequenceReplayBuffer, n_steps: int, rng: np.random.Generator, episode_len=500):
    """Write ``n_steps`` steps of random frames (episodes of ``episode_len``) through the public ``add``."""
    n = buffer.n_envs
    frame = rng.integers(0, 256, size=(n, 1, 84, 84), dtype=np.uint8)
    for t in range(n_steps):
        done = np.full(n, (t + 1) % episode_len == 0)
        action = rng.integers(0, N_ACTIONS, size=n)
        obs = {"obs": frame, "prev_action": action}
        buffer.add(obs, obs, action, np.zeros(n, dtype=np.float32), done, [{} for _ in range(n)])


def timeit(fn, repeats):
    """Median seconds per call over ``repeats`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def time_pair(full, bare, repeats):
    """Median seconds of two functions timed in alternation, so that machine noise hits both alike."""
    full()
    bare()
    full_times, bare_times = [], []
    for _ in range(repeats):
        for fn, times in ((full, full_times), (bare, bare_times)):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
    return float(np.median(full_times)), float(np.median(bare_times))


def adrqn_model(env, seq_len=10, batch=32, buffer_size=20_000, **kwargs):
    # No weight average and uniform windows unless asked (0.3.0's class defaults keep an average and prioritise the
    # windows): these measurements compare acting and updates with SB3's DQN, which keeps none and samples uniformly,
    # as they did before 0.3.0; the prioritised update is measured on its own row.
    kwargs.setdefault("average_tau", 0.0)
    kwargs.setdefault("prioritized", False)
    return ADRQN(
        "CnnLstmPolicy",
        env,
        sequence_length=seq_len,
        batch_size=batch,
        buffer_size=buffer_size,
        device="cpu",
        seed=0,
        **kwargs,
    )


def adrqn_update_overhead(env, seq_len, batch, repeats, rng, **model_kwargs):
    model = adrqn_model(env, seq_len, batch, **model_kwargs)
    model.set_logger(__import__("stable_baselines3.common.logger", fromlist=["configure"]).configure(None, []))
    fill_recurrent(model.replay_buffer, 2_000, rng)
    data = model.replay_buffer.sample(batch)
    q_net, q_target, opt = model.q_net, model.q_net_target, model.policy.optimizer

    def bare():  # the same network work on a batch already in memory
        with th.no_grad():
            next_q = q_target.q_values_batch(data)[:, 1:].max(dim=2).values
            target = data.rewards + (1 - data.dones) * 0.99 * next_q
        q = q_net.q_values_batch(data, include_next=False).gather(2, data.actions.unsqueeze(-1)).squeeze(-1)
        loss = (F.smooth_l1_loss(q, target, reduction="none") * data.mask).sum() / data.mask.sum()
        opt.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(model.policy.parameters(), 10)
        opt.step()

    full, net = time_pair(lambda: model.train(gradient_steps=1, batch_size=batch), bare, repeats)
    sample = timeit(lambda: model.replay_buffer.sample(batch), max(repeats * 5, 20))
    return full, net, sample, model


def dqn_update_overhead(repeats, rng, batch=32):
    space = spaces.Box(0, 255, shape=(4, 84, 84), dtype=np.uint8)
    model = DQN(
        "CnnPolicy",
        _StackedPongShape(),
        buffer_size=5_000,
        batch_size=batch,
        device="cpu",
        seed=0,
        optimize_memory_usage=False,
    )
    model.set_logger(__import__("stable_baselines3.common.logger", fromlist=["configure"]).configure(None, []))
    buf: ReplayBuffer = model.replay_buffer
    for _ in range(1_000):
        frame = rng.integers(0, 256, size=(1, *space.shape), dtype=np.uint8)
        buf.add(frame, frame, rng.integers(0, N_ACTIONS, size=(1, 1)), np.zeros(1), np.zeros(1), [{}])
    data = buf.sample(batch)
    q_net, q_target, opt = model.q_net, model.q_net_target, model.policy.optimizer

    def bare():
        with th.no_grad():
            next_q = q_target(data.next_observations).max(dim=1).values.reshape(-1, 1)
            target = data.rewards + (1 - data.dones) * 0.99 * next_q
        q = th.gather(q_net(data.observations), dim=1, index=data.actions.long())
        loss = F.smooth_l1_loss(q, target)
        opt.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(model.policy.parameters(), 10)
        opt.step()

    full, net = time_pair(lambda: model.train(gradient_steps=1, batch_size=batch), bare, repeats)
    return full, net, model


class _StackedPongShape:
    """A stand-in env with Pong's DQN spaces (4 stacked 84×84 frames), for buffer and update timing only."""

    def __new__(cls):
        import gymnasium as gym

        class Env(gym.Env):
            observation_space = spaces.Box(0, 255, shape=(84, 84, 4), dtype=np.uint8)
            action_space = spaces.Discrete(N_ACTIONS)

            def reset(self, *, seed=None, options=None):
                return self.observation_space.sample(), {}

            def step(self, action):
                return self.observation_space.sample(), 0.0, False, False, {}

        return Env()


def conv_out(size, kernel, stride):
    return (size - kernel) // stride + 1


def macs_nature_trunk(channels):
    size, total, c_in = 84, 0, channels
    for c_out, k, s in ((32, 8, 4), (64, 4, 2), (64, 3, 1)):
        size = conv_out(size, k, s)
        total += size * size * c_out * c_in * k * k
        c_in = c_out
    return total  # 3136 features out


def update_macs(seq_len, batch):
    """Multiply-adds of one update: forward (×1 for the no-grad target, ×3 for the online forward + backward)."""
    adrqn_frame = macs_nature_trunk(1) + N_ACTIONS * 512 + 4 * (3136 + 512 + 512) * 512 + 512 * N_ACTIONS
    dqn_frame = macs_nature_trunk(4) + 3136 * 512 + 512 * N_ACTIONS
    adrqn = batch * (seq_len + 1) * adrqn_frame + 3 * batch * seq_len * adrqn_frame
    dqn = batch * dqn_frame + 3 * batch * dqn_frame
    return adrqn, dqn


def collection_speed(n_steps, n_envs, rounds=5):
    """
    Acting-loop steps/s: policy forward with state, ε-greedy, buffer add, no gradient update. ADRQN, DQN and the
    random-action floor take turns in ``rounds`` chunks of ``n_steps / rounds`` steps (the models continue where they
    were), and each reports its median chunk, so that a slow spell of the machine hits all three alike.
    """
    adrqn_env = make_flicker_atari_env("PongNoFrameskip-v4", n_envs=n_envs, seed=0)
    adrqn = adrqn_model(adrqn_env, buffer_size=max(20_000, 2 * n_steps), learning_starts=0, gradient_steps=0, train_freq=1)
    dqn_env = VecFrameStack(make_atari_env("PongNoFrameskip-v4", n_envs=n_envs, seed=0), n_stack=4)
    dqn = DQN(
        "CnnPolicy",
        dqn_env,
        buffer_size=max(20_000, 2 * n_steps),
        learning_starts=0,
        gradient_steps=0,
        train_freq=1,
        device="cpu",
        seed=0,
    )
    floor_env = make_flicker_atari_env("PongNoFrameskip-v4", n_envs=n_envs, seed=0)
    floor_env.reset()
    rng = np.random.default_rng(0)
    chunk = max(n_envs, n_steps // rounds)

    def floor(steps):
        for _ in range(steps // n_envs):
            floor_env.step(rng.integers(0, N_ACTIONS, size=n_envs))

    for model in (adrqn, dqn):  # first calls (env reset, allocations) outside the timing
        model.learn(2 * n_envs)
    runs = {
        "adrqn": lambda: adrqn.learn(chunk, reset_num_timesteps=False),
        "dqn": lambda: dqn.learn(chunk, reset_num_timesteps=False),
        "floor": lambda: floor(chunk),
    }
    results = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            results[name].append((chunk // n_envs) * n_envs / (time.perf_counter() - start))
    gc.collect()
    return {name: float(np.median(values)) for name, values in results.items()}


def acting_network_cost(repeats=200):
    """
    Mean ms of the network part of one acting step (``policy.predict`` for one env), ADRQN and DQN in turns, over the
    observations of a random-action episode segment: with flicker, about half of ADRQN's frames are blank and skip
    the convolutions, so the cost is bimodal and the mean (without the slowest 5% of calls) is the per-step cost.
    """
    rng = np.random.default_rng(1)

    def observations(env):
        obs, seen = env.reset(), []
        for _ in range(repeats):
            seen.append(obs)
            obs = env.step(rng.integers(0, N_ACTIONS, size=1))[0]
        return seen

    env = make_flicker_atari_env("PongNoFrameskip-v4", n_envs=1, seed=0)
    model = adrqn_model(env)
    adrqn_obs = observations(env)
    dqn_env = VecFrameStack(make_atari_env("PongNoFrameskip-v4", n_envs=1, seed=0), n_stack=4)
    dqn = DQN("CnnPolicy", dqn_env, buffer_size=1_000, device="cpu", seed=0)
    dqn_obs = observations(dqn_env)
    state, start = None, np.zeros(1, dtype=bool)
    times: dict[str, list[float]] = {"adrqn": [], "dqn": []}
    for _ in range(2):  # the first pass warms up
        for adrqn_o, dqn_o in zip(adrqn_obs, dqn_obs, strict=True):
            begin = time.perf_counter()
            _, state = model.policy.predict(adrqn_o, state=state, episode_start=start)
            middle = time.perf_counter()
            dqn.policy.predict(dqn_o)
            times["adrqn"].append(middle - begin)
            times["dqn"].append(time.perf_counter() - middle)
    trimmed = {name: np.sort(values[repeats:])[: int(0.95 * repeats)] for name, values in times.items()}
    return float(trimmed["adrqn"].mean()) * 1e3, float(trimmed["dqn"].mean()) * 1e3


def training_speed(n_steps):
    env = make_flicker_atari_env("PongNoFrameskip-v4", n_envs=1, seed=0)
    model = adrqn_model(env, learning_starts=100, train_freq=4, gradient_steps=1)  # one update per 4 steps, as DQN's
    model.learn(100)
    start = time.perf_counter()
    model.learn(n_steps, reset_num_timesteps=False)
    adrqn = n_steps / (time.perf_counter() - start)
    env = VecFrameStack(make_atari_env("PongNoFrameskip-v4", n_envs=1, seed=0), n_stack=4)
    dqn_model = DQN("CnnPolicy", env, buffer_size=20_000, learning_starts=100, train_freq=4, device="cpu", seed=0)
    dqn_model.learn(100)
    start = time.perf_counter()
    dqn_model.learn(n_steps, reset_num_timesteps=False)
    return adrqn, n_steps / (time.perf_counter() - start)


def replay_memory(capacity, rng, buffer_class=RecurrentSequenceReplayBuffer):
    gc.collect()
    process = psutil.Process(os.getpid())
    before = process.memory_info().rss
    buffer = buffer_class(capacity, frames_space(), spaces.Discrete(N_ACTIONS), "cpu", 1)
    start = time.perf_counter()
    fill_recurrent(buffer, capacity + 10, rng)  # wraps around: every slot written
    fill_seconds = time.perf_counter() - start
    rss = process.memory_info().rss - before
    arrays = [
        *buffer.observations.values(),
        buffer.actions,
        buffer.rewards,
        buffer.dones,
        buffer.timeouts,
        buffer.terminal_slot,
        *buffer.terminal_observations.values(),
    ]
    if isinstance(buffer, PrioritizedSequenceReplayBuffer):
        arrays.append(buffer.priorities._tree)
    per_transition = sum(a.nbytes for a in arrays) / capacity
    frame_part = buffer.observations["obs"].nbytes / capacity
    return buffer, per_transition, frame_part, rss, fill_seconds


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="tiny sizes, to check the script runs")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument(
        "--native-lstm",
        action="store_true",
        help="torch.backends.mkldnn.enabled = False for this process (PyTorch's native LSTM kernel; see lstm_kernels.py)",
    )
    args = parser.parse_args()
    th.set_num_threads(os.cpu_count() or 1)
    if args.native_lstm:
        th.backends.mkldnn.enabled = False
    register_atari()
    rng = np.random.default_rng(0)
    quick = args.quick
    repeats = 2 if quick else 9
    capacity = 20_000 if quick else 400_000
    env = make_flicker_atari_env("PongNoFrameskip-v4", n_envs=1, seed=0)
    out = []
    device = "cpu"
    header = (
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"{psutil.virtual_memory().total / 2**30:.0f} GiB, torch {th.__version__} on {device}, "
        f"{th.get_num_threads()} threads. Date: {time.strftime('%Y-%m-%d')}."
    )

    # 1. Update overhead
    full, net, sample, _ = adrqn_update_overhead(env, 10, 32, repeats, rng)
    p_full, p_net, _, _ = adrqn_update_overhead(env, 10, 32, repeats, rng, prioritized=True)
    dqn_full, dqn_net, _ = dqn_update_overhead(repeats, rng)
    adrqn_macs, dqn_macs = update_macs(10, 32)
    out += [
        "### 1. Update overhead (B=32, L=10, 84×84 frames)",
        "",
        "| | full update (ms, median) | bare network work (ms, median) | ratio | multiply-adds per update |",
        "|---|---|---|---|---|",
        f"| ADRQN `CnnLstmPolicy` | {full * 1e3:.1f} | {net * 1e3:.1f} | {full / net:.3f} | {adrqn_macs / 1e9:.2f} G |",
        f"| ADRQN `CnnLstmPolicy`, `prioritized=True` | {p_full * 1e3:.1f} | {p_net * 1e3:.1f} | {p_full / p_net:.3f} | {adrqn_macs / 1e9:.2f} G |",
        f"| SB3 DQN `CnnPolicy` (4 frames) | {dqn_full * 1e3:.1f} | {dqn_net * 1e3:.1f} | {dqn_full / dqn_net:.3f} | {dqn_macs / 1e9:.2f} G |",
        "",
        f"Target: ADRQN ratio ≤ 1.15. ADRQN/DQN time per update: {full / dqn_full:.1f}×; "
        f"multiply-add ratio (inherent cost): {adrqn_macs / dqn_macs:.1f}×.",
        "",
    ]

    # 2. Collection speed
    n_collect = 300 if quick else 4_000
    speeds = collection_speed(n_collect, 1)
    train_steps = 40 if quick else 400
    adrqn_train, dqn_train = training_speed(train_steps)
    adrqn_net, dqn_net_ms = acting_network_cost(20 if quick else 200)
    floor_ms = 1e3 / speeds["floor"]

    def rest(sps, net_ms):
        return 1e3 / sps - net_ms - floor_ms

    out += [
        "### 2. Collection speed on PongNoFrameskip-v4 (1 env)",
        "",
        "| | acting loop steps/s | vs DQN | ms per step | of which network forward | of which env | the rest (ours / SB3's loop) |",
        "|---|---|---|---|---|---|---|",
        f"| ADRQN (policy + LSTM state, ε-greedy, buffer add; flickering Pong, p = 0.5) | {speeds['adrqn']:.0f} | {speeds['adrqn'] / speeds['dqn']:.2f}× "
        f"| {1e3 / speeds['adrqn']:.2f} | {adrqn_net:.2f} | {floor_ms:.2f} | {rest(speeds['adrqn'], adrqn_net):.2f} |",
        f"| SB3 DQN `CnnPolicy`, 4 stacked frames | {speeds['dqn']:.0f} | 1.00× | {1e3 / speeds['dqn']:.2f} | {dqn_net_ms:.2f} "
        f"| {floor_ms:.2f} | {rest(speeds['dqn'], dqn_net_ms):.2f} |",
        f"| floor: preprocessed env, random actions | {speeds['floor']:.0f} | {speeds['floor'] / speeds['dqn']:.2f}× | {floor_ms:.2f} | – | {floor_ms:.2f} | – |",
        "",
        f"Target: ADRQN ≥ 0.8× DQN. End-to-end training at train_freq 4: ADRQN {adrqn_train:.1f} steps/s, "
        f"DQN {dqn_train:.1f} steps/s ({adrqn_train / dqn_train:.2f}×); the networks' multiply-add ratio per update "
        f"is {adrqn_macs / dqn_macs:.1f}×, so a ratio near 1/{adrqn_macs / dqn_macs:.0f} is the model's inherent cost.",
        "",
    ]

    # 3–4. Replay memory and sampling
    buffer, per_transition, frame_part, rss, fill_s = replay_memory(capacity, rng)
    sample_full = timeit(lambda: buffer.sample(32), 50)
    out += [
        f"### 3–4. Replay memory and sampling ({capacity:,} transitions, one env)",
        "",
        "| | value |",
        "|---|---|",
        f"| bytes per transition (all arrays) | {per_transition:,.0f} |",
        f"| of which the frame | {frame_part:,.0f} (one uint8 frame: 7,056) |",
        f"| ratio to one frame | {per_transition / 7056:.4f} |",
        f"| resident memory of the full buffer | {rss / 2**30:.2f} GiB ({rss / capacity:,.0f} B per transition) |",
        f"| time to fill it through `add` | {fill_s:.1f} s |",
        f"| sample 32 windows of 10 | {sample_full * 1e3:.2f} ms = {sample_full / full * 100:.1f}% of one update |",
        "",
        "Targets: ≤ 1.1× one frame plus the small per-transition fields; sampling ≤ 10% of one update.",
        "",
    ]
    buffer = None  # release the 2.6 GiB before the next buffer
    gc.collect()

    # 4b. The same with prioritised windows (sum-tree sampling, then the priority update of the sampled windows)
    buffer, p_per_transition, _, p_rss, p_fill_s = replay_memory(capacity, rng, PrioritizedSequenceReplayBuffer)
    p_sample = timeit(lambda: buffer.sample(32, beta=0.5), 50)
    indices = buffer.sample(32).indices
    p_update = timeit(lambda: buffer.update_priorities(indices, rng.random(32)), 50)
    out += [
        f"### 4b. Prioritised replay (`prioritized=True`, {capacity:,} transitions)",
        "",
        "| | value |",
        "|---|---|",
        f"| bytes per transition (all arrays, sum-tree included) | {p_per_transition:,.0f} ({p_per_transition / 7056:.4f}× one frame) |",
        f"| resident memory of the full buffer | {p_rss / 2**30:.2f} GiB |",
        f"| time to fill it through `add` | {p_fill_s:.1f} s |",
        f"| sample 32 windows of 10 by priority | {p_sample * 1e3:.2f} ms = {p_sample / p_full * 100:.1f}% of one prioritised update |",
        f"| update the 32 priorities | {p_update * 1e3:.2f} ms = {p_update / p_full * 100:.2f}% of one prioritised update |",
        f"| sampling + priority update vs uniform sampling | {(p_sample + p_update) / sample_full:.1f}× |",
        "",
        "Target (sampling ≤ 10% of one update) with the sum-tree on.",
        "",
    ]
    buffer = None
    gc.collect()

    # 5. Scaling
    out += [
        "### 5. Scaling",
        "",
        "| L | B | full update (ms) | bare network (ms) | ratio | sampling (ms) | multiply-adds |",
        "|---|---|---|---|---|---|---|",
    ]
    grid = [(5, 32), (10, 32), (20, 32), (40, 32), (10, 16), (10, 64)] if not quick else [(5, 8), (10, 8)]
    for seq_len, batch in grid:
        f_, n_, s_, _ = adrqn_update_overhead(env, seq_len, batch, max(2, repeats - 4), rng)
        macs, _ = update_macs(seq_len, batch)
        out.append(
            f"| {seq_len} | {batch} | {f_ * 1e3:.0f} | {n_ * 1e3:.0f} | {f_ / n_:.3f} | {s_ * 1e3:.2f} | {macs / 1e9:.1f} G |"
        )
    out += ["", "| n_envs | ADRQN acting steps/s | DQN acting steps/s | ratio | floor |", "|---|---|---|---|---|"]
    for n_envs in [1, 4, 8] if not quick else [1, 2]:
        sp = collection_speed(n_collect, n_envs)
        out.append(f"| {n_envs} | {sp['adrqn']:.0f} | {sp['dqn']:.0f} | {sp['adrqn'] / sp['dqn']:.2f}× | {sp['floor']:.0f} |")

    cmd = "python benchmarks/throughput.py" + (" --quick" if quick else "") + (" --native-lstm" if args.native_lstm else "")
    section = (
        f"<!-- {SECTION} -->\n## Throughput and memory (CPU)\n\n{header}\n\nCommand:\n\n```bash\n{cmd}\n```\n\n"
        + "\n".join(out)
        + f"\n<!-- /{SECTION} -->\n"
    )
    print(section)
    if not args.no_write:
        write_section(DOC, SECTION, section, "Benchmarks")


if __name__ == "__main__":
    main()
