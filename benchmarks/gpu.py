"""The paper-size ADRQN on one GPU, against SB3 DQN and against the network's own cost, side by side in one run.

    python benchmarks/gpu.py                                  # full run on the GPU (under 8 minutes), writes docs/benchmarks.md
    python benchmarks/gpu.py --device cpu --quick --no-write  # the same code paths with tiny sizes (the test runs this)

Measures (all in this run, on the chosen device; see the ``gpu`` section of docs/benchmarks.md):
1. update time (median) of the paper-size ADRQN ``train()`` step (B=32 windows of L=10, 84×84 frames, PaperCNN 3136 +
   512-unit action embedding, LSTM 512, linear head, AdaDelta) and of SB3 DQN ``CnnPolicy`` (4 stacked frames, batch
   32), in fp32, under bf16 autocast (the script wraps the train step in ``torch.autocast``; the library is unchanged)
   and with ``torch.compile`` of the Q-network modules; each against the bare network work on a batch already on the
   device (forward, backward, optimizer step) and against DQN;
2. acting steps/s on flickering Pong with 1, 8 and 32 envs (``SubprocVecEnv``): ADRQN, SB3 DQN and the env floor
   (random actions);
3. end-to-end training steps/s at the Zoo's ``atari`` settings (rl_zoo_configs/adrqn.yml, with a small
   ``learning_starts``) for a fixed wall budget, with the first episode returns, and the hours of a paper-scale run;
4. memory: the 400k replay's host memory (from a filled smaller buffer) and the device memory of one update;
5. whether the blank-frame shortcut of ``PaperCNN`` (CPU-only in the library) pays on this device.
"""

import argparse
import contextlib
import gc
import logging
import multiprocessing
import multiprocessing.forkserver
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch as th
import yaml
from _report import write_section  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_atari_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import SubprocVecEnv, VecFrameStack
from throughput import N_ACTIONS, _StackedPongShape, fill_recurrent, replay_memory, update_macs
from torch.nn import functional as F

from sb3_adrqn import ADRQN, paper_hyperparameters
from sb3_adrqn.common.torch_layers import PaperCNN
from sb3_adrqn.envs import make_flicker_atari_env, register_atari

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "benchmarks.md"
ZOO_CONFIG = ROOT / "rl_zoo_configs" / "adrqn.yml"
SECTION = "gpu"
ENV_ID = "PongNoFrameskip-v4"
PAPER_STEPS = 10_000_000
PAPER_REPLAY = 400_000
FRAME = spaces.Box(0, 255, shape=(1, 84, 84), dtype=np.uint8)
# SubprocVecEnv's workers (forkserver) run this module's top level again: the ALE ids must be registered there too,
# since make_flicker_atari_env registers them in the calling process only.
register_atari()


def sync(device: th.device) -> None:
    if device.type == "cuda":
        th.cuda.synchronize(device)


def medians(fns: dict[str, Callable[[], object]], repeats: int, device: th.device, warmup: bool = True) -> dict[str, float]:
    """Median seconds per call of each function, timed in alternation (after one warm-up call each unless the caller
    made it), synchronised."""
    for fn in fns.values() if warmup else ():
        fn()
    sync(device)
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            sync(device)
            start = time.perf_counter()
            fn()
            sync(device)
            times[name].append(time.perf_counter() - start)
    return {name: float(np.median(values)) for name, values in times.items()}


def first_call(fn: Callable[[], object], device: th.device) -> float:
    """Seconds of one call (compilation, cuDNN plans, optimizer state)."""
    sync(device)
    start = time.perf_counter()
    fn()
    sync(device)
    return time.perf_counter() - start


def reason(exc: BaseException) -> str:
    """One line for a table cell."""
    text = str(exc).strip().splitlines()
    line = f"{type(exc).__name__}: {text[0] if text else ''}".replace("|", "/")
    return line if len(line) <= 160 else line[:157] + "..."


def autocast(mode: str, device: th.device) -> contextlib.AbstractContextManager:
    if mode == "bf16":
        return th.autocast(device_type=device.type, dtype=th.bfloat16)
    return contextlib.nullcontext()


# --- 1. Update time ---------------------------------------------------------------------------------------------------


def adrqn_update_model(device: th.device, seq_len: int, batch: int, fill: int, rng: np.random.Generator) -> ADRQN:
    """The paper-size ADRQN with the paper's update settings, a replay of random frames, no env steps needed."""
    env = make_flicker_atari_env(ENV_ID, n_envs=1, seed=0)
    settings = paper_hyperparameters(PAPER_STEPS)
    settings.update(buffer_size=max(2 * fill, 1_000), learning_starts=0, sequence_length=seq_len, batch_size=batch)
    model = ADRQN("CnnLstmPolicy", env, device=device, seed=0, **settings)
    model.set_logger(configure(None, []))
    fill_recurrent(model.replay_buffer, fill, rng)
    return model


def adrqn_steps(model: ADRQN, batch: int) -> tuple[Callable[[], None], Callable[[], None]]:
    """``train()`` and the bare network work of one update (the same loss, on one batch already on the device)."""
    data = model.replay_buffer.sample(batch)
    seq_len = model.sequence_length
    current_obs = {k: v[:, :seq_len] for k, v in data.observations.items()}
    q_net, q_target, opt = model.q_net, model.q_net_target, model.policy.optimizer

    def bare() -> None:
        with th.no_grad():
            next_q = q_target.q_values_sequence(data.observations)[:, 1:].max(dim=2).values
            target = data.rewards + (1 - data.dones) * model.gamma * next_q
        q = q_net.q_values_sequence(current_obs).gather(2, data.actions.unsqueeze(-1)).squeeze(-1)
        loss = (F.mse_loss(q, target, reduction="none") * data.mask).sum() / data.mask.sum()
        opt.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(model.policy.parameters(), model.max_grad_norm)
        opt.step()

    return lambda: model.train(gradient_steps=1, batch_size=batch), bare


def dqn_update_model(device: th.device, batch: int, fill: int, rng: np.random.Generator) -> DQN:
    model = DQN(
        "CnnPolicy",
        _StackedPongShape(),
        buffer_size=max(2 * fill, 1_000),
        batch_size=batch,
        device=device,
        seed=0,
        optimize_memory_usage=False,
    )
    model.set_logger(configure(None, []))
    buf: ReplayBuffer = model.replay_buffer
    for _ in range(fill):
        frame = rng.integers(0, 256, size=(1, 4, 84, 84), dtype=np.uint8)
        buf.add(frame, frame, rng.integers(0, N_ACTIONS, size=(1, 1)), np.zeros(1), np.zeros(1), [{}])
    return model


def dqn_steps(model: DQN, batch: int) -> tuple[Callable[[], None], Callable[[], None]]:
    data = model.replay_buffer.sample(batch)
    q_net, q_target, opt = model.q_net, model.q_net_target, model.policy.optimizer

    def bare() -> None:
        with th.no_grad():
            next_q = q_target(data.next_observations).max(dim=1).values.reshape(-1, 1)
            target = data.rewards + (1 - data.dones) * model.gamma * next_q
        q = th.gather(q_net(data.observations), dim=1, index=data.actions.long())
        loss = F.smooth_l1_loss(q, target)
        opt.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(model.policy.parameters(), model.max_grad_norm)
        opt.step()

    return lambda: model.train(gradient_steps=1, batch_size=batch), bare


def compile_adrqn(model: ADRQN, backend: str) -> None:
    """``torch.compile`` (in place) of each Q-network's features extractor (PaperCNN + action embedding) and Q head;
    the LSTM stays a cuDNN/oneDNN call (dynamo does not trace ``nn.LSTM``)."""
    for net in (model.q_net, model.q_net_target):
        net.features_extractor.compile(backend=backend)
        net.q_net.compile(backend=backend)


def compile_dqn(model: DQN, backend: str) -> None:
    """``torch.compile`` (in place) of SB3's whole ``QNetwork`` (preprocessing, NatureCNN, head), online and target."""
    model.q_net.compile(backend=backend)
    model.q_net_target.compile(backend=backend)


def update_memory(train: Callable[[], None], device: th.device) -> tuple[float, float] | None:
    """(MiB allocated between updates: weights, gradients, optimizer state; MiB more at the peak of one update)."""
    if device.type != "cuda":
        return None
    sync(device)
    gc.collect()
    resting = th.cuda.memory_allocated(device)
    th.cuda.reset_peak_memory_stats(device)
    train()
    sync(device)
    return resting / 2**20, (th.cuda.max_memory_allocated(device) - resting) / 2**20


def update_times(device, seq_len, batch, repeats, compile_backend, rng, fill):
    """Rows of section 1 and the device memory of section 4: {mode: {model: result or failure string}}."""
    adrqn = adrqn_update_model(device, seq_len, batch, fill, rng)
    dqn = dqn_update_model(device, batch, fill, rng)
    steps = {"ADRQN": adrqn_steps(adrqn, batch), "DQN": dqn_steps(dqn, batch)}
    results: dict[str, dict[str, object]] = {}
    memory: dict[str, dict[str, tuple[float, float] | None | str]] = {}
    for mode in ("fp32", "bf16", "compile"):
        results[mode], memory[mode] = {}, {}
        for name, (full, bare) in steps.items():
            ctx = (lambda m=mode: autocast(m, device)) if mode == "bf16" else contextlib.nullcontext

            def run_full(full=full, ctx=ctx):
                with ctx():
                    full()

            def run_bare(bare=bare, ctx=ctx):
                with ctx():
                    bare()

            try:
                if mode == "compile":
                    (compile_adrqn if name == "ADRQN" else compile_dqn)(adrqn if name == "ADRQN" else dqn, compile_backend)
                setup = first_call(run_full, device) + first_call(run_bare, device)
                timed = medians({"full": run_full, "bare": run_bare}, repeats, device, warmup=False)
                results[mode][name] = (timed["full"], timed["bare"], setup)
                memory[mode][name] = update_memory(run_full, device)
            except Exception as exc:  # any failure is reported in the row, and the run goes on
                verb = "does not compile" if mode == "compile" else "does not run"
                results[mode][name] = memory[mode][name] = f"{verb}: {reason(exc)}"
    del adrqn, dqn, steps
    th._dynamo.reset()
    gc.collect()
    if device.type == "cuda":
        th.cuda.empty_cache()
    return results, memory


# --- 2. Acting --------------------------------------------------------------------------------------------------------


def acting_speed(device: th.device, n_envs: int, steps_per_round: int, rounds: int) -> dict[str, float]:
    """
    Acting-loop steps/s (policy forward with state, ε = 0.1, buffer add; no update) of ADRQN and SB3 DQN, and the
    random-action floor, on ``n_envs`` flickering Pong envs in ``SubprocVecEnv`` workers. The three take turns in
    ``rounds`` chunks, each reports its median chunk.
    """
    vec = dict(vec_env_cls=SubprocVecEnv)
    eps = dict(exploration_initial_eps=0.1, exploration_final_eps=0.1, learning_starts=0, gradient_steps=0, train_freq=1)
    buffer_size = max(2_000, 24 * n_envs, 2 * steps_per_round)
    adrqn_env = make_flicker_atari_env(ENV_ID, n_envs=n_envs, seed=0, **vec)
    adrqn = ADRQN(  # no weight average, uniform windows: as DQN (0.3.0's class defaults move an average every step)
        "CnnLstmPolicy",
        adrqn_env,
        buffer_size=buffer_size,
        sequence_length=10,
        average_tau=0.0,
        prioritized=False,
        device=device,
        seed=0,
        **eps,
    )
    dqn_env = VecFrameStack(make_atari_env(ENV_ID, n_envs=n_envs, seed=0, **vec), n_stack=4)
    dqn = DQN("CnnPolicy", dqn_env, buffer_size=buffer_size, device=device, seed=0, **eps)
    floor_env = make_flicker_atari_env(ENV_ID, n_envs=n_envs, seed=0, **vec)
    floor_env.reset()
    rng = np.random.default_rng(0)
    chunk = max(1, steps_per_round // n_envs) * n_envs

    def floor() -> int:
        for _ in range(chunk // n_envs):
            floor_env.step(rng.integers(0, N_ACTIONS, size=n_envs))
        return chunk

    def learn(model) -> Callable[[], int]:
        def run() -> int:
            before = model.num_timesteps
            model.learn(chunk, reset_num_timesteps=False)
            return model.num_timesteps - before

        return run

    for model in (adrqn, dqn):  # env reset, allocations, first kernels outside the timing
        model.learn(2 * n_envs)
    runs = {"ADRQN": learn(adrqn), "DQN": learn(dqn), "floor": floor}
    speeds: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            sync(device)
            start = time.perf_counter()
            done = run()
            sync(device)
            speeds[name].append(done / (time.perf_counter() - start))
    for env in (adrqn_env, dqn_env, floor_env):
        env.close()
    del adrqn, dqn
    gc.collect()
    return {name: float(np.median(values)) for name, values in speeds.items()}


# --- 3. End-to-end training -------------------------------------------------------------------------------------------


def zoo_atari_settings() -> tuple[str, int, dict]:
    """The ``atari`` entry of rl_zoo_configs/adrqn.yml as ADRQN keyword arguments (policy, n_timesteps, kwargs)."""
    entry = dict(yaml.safe_load(ZOO_CONFIG.read_text())["atari"])
    entry.pop("env_wrapper")  # AtariWrapper(terminal_on_life_loss=False), flicker 0.5, previous action: the env below
    policy, n_timesteps = entry.pop("policy"), int(entry.pop("n_timesteps"))
    if isinstance(entry.get("policy_kwargs"), str):
        entry["policy_kwargs"] = eval(entry["policy_kwargs"], {"th": th, "dict": dict})  # as the Zoo reads it
    return policy, n_timesteps, entry


class WallBudget(BaseCallback):
    """Stop ``learn`` after ``seconds``; note when ``learning_starts`` is reached and when each episode ends."""

    def __init__(self, seconds: float, learning_starts: int):
        super().__init__()
        self.seconds, self.learning_starts = seconds, learning_starts
        self.start = self.learn_start = self.end = 0.0
        self.learn_start_step = -1
        self.episode_ends: list[tuple[int, float]] = []

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        now = time.perf_counter()
        if self.learn_start_step < 0 and self.num_timesteps >= self.learning_starts:
            self.learn_start, self.learn_start_step = now, self.num_timesteps
        for info in self.locals.get("infos", []):
            if "episode" in info:
                self.episode_ends.append((self.num_timesteps, float(info["episode"]["r"])))
        self.end = now
        return now - self.start < self.seconds


def end_to_end(device: th.device, seconds: float, learning_starts: int, buffer_size: int | None):
    policy, n_timesteps, settings = zoo_atari_settings()
    zoo_learning_starts = settings["learning_starts"]
    settings["learning_starts"] = learning_starts
    if buffer_size is not None:
        settings["buffer_size"] = buffer_size
    env = make_flicker_atari_env(ENV_ID, n_envs=1, seed=0)  # the Zoo's default: one env, DummyVecEnv
    model = ADRQN(policy, env, device=device, seed=0, **settings)
    budget = WallBudget(seconds, learning_starts)
    model.learn(n_timesteps, callback=budget)  # the Zoo's total (ε schedule, progress), stopped by the wall budget
    sync(device)
    end = time.perf_counter()
    steps = model.num_timesteps
    warmup_sps = budget.learn_start_step / (budget.learn_start - budget.start) if budget.learn_start_step > 0 else None
    learn_sps = None
    if budget.learn_start_step >= 0 and steps > budget.learn_start_step:
        learn_sps = (steps - budget.learn_start_step) / (end - budget.learn_start)
    out = dict(
        settings=settings,
        n_timesteps=n_timesteps,
        zoo_learning_starts=zoo_learning_starts,
        seconds=end - budget.start,
        steps=steps,
        updates=model._n_updates,
        warmup_sps=warmup_sps,
        learn_sps=learn_sps,
        episodes=budget.episode_ends,
        eps=model.exploration_rate,
    )
    env.close()
    del model
    gc.collect()
    if device.type == "cuda":
        th.cuda.empty_cache()
    return out


# --- 5. Blank-frame shortcut ------------------------------------------------------------------------------------------


def shortcut_features(cnn: PaperCNN, observations: th.Tensor) -> th.Tensor:
    """The CPU branch of ``PaperCNN._conv_features`` (blank frames through ``blank_features``), on any device: the
    count of kept frames is the host sync that keeps the library from taking it on CUDA."""
    n_frames = observations.shape[0]
    kept = observations.reshape(n_frames, -1).any(dim=1)
    n_kept = int(kept.sum())
    if n_kept == n_frames:
        return cnn.cnn(observations)
    if n_kept == 0:
        return cnn.blank_features().expand(n_frames, -1)
    rows = th.argsort(kept.logical_not().to(th.int8), stable=True)
    features = th.cat([cnn.cnn(observations[rows[:n_kept]]), cnn.blank_features().expand(n_frames - n_kept, -1)])
    return features[th.argsort(rows)]


def blank_frames(device: th.device, n_frames: int, repeats: int, rng: np.random.Generator):
    cnn = PaperCNN(FRAME).to(device)
    frames = rng.integers(0, 256, size=(n_frames, *FRAME.shape), dtype=np.uint8)
    frames[rng.permutation(n_frames)[: n_frames // 2]] = 0
    obs = th.as_tensor(frames, device=device).float() / 255.0  # as preprocess_obs gives them

    def step(features_of: Callable[[th.Tensor], th.Tensor]) -> Callable[[], None]:
        def run() -> None:
            cnn.zero_grad(set_to_none=True)
            features_of(obs).sum().backward()

        return run

    with th.no_grad():
        diff = float((shortcut_features(cnn, obs) - cnn.cnn(obs)).abs().max())
    timed = medians(
        {"convs": step(cnn.cnn), "library": step(cnn), "shortcut": step(lambda o: shortcut_features(cnn, o))}, repeats, device
    )
    return timed, diff


# --- Report -----------------------------------------------------------------------------------------------------------


def ms(x: float) -> str:
    return f"{x * 1e3:.2f}"


def device_header(device: th.device) -> str:
    if device.type == "cuda":
        name = th.cuda.get_device_name(device)
        props = th.cuda.get_device_properties(device)
        extra = f"{props.total_memory / 2**30:.0f} GiB"
    else:
        name = f"CPU ({platform.processor() or platform.machine()}, no CUDA device used)"
        extra = f"torch threads: {th.get_num_threads()}"
    cudnn = th.backends.cudnn.version() if th.backends.cudnn.is_available() else None
    return (
        f"Device: **{name}** ({extra}), {os.cpu_count()} CPU cores. torch {th.__version__}, CUDA {th.version.cuda or 'none'}, "
        f"cuDNN {cudnn or 'none'}; fp32 matmuls with TF32 {'on' if th.backends.cuda.matmul.allow_tf32 else 'off'}, "
        f"cuDNN convolutions with TF32 {'on' if th.backends.cudnn.allow_tf32 else 'off'} (PyTorch's defaults). "
        f"Date: {time.strftime('%Y-%m-%d')}."
    )


def update_table(results, seq_len, batch, repeats, compile_backend) -> list[str]:
    adrqn_macs, dqn_macs = update_macs(seq_len, batch)
    labels = {
        "fp32": "fp32",
        "bf16": "bf16 autocast",
        "compile": f"torch.compile ({compile_backend})",
    }
    out = [
        f"### 1. Update time (B={batch}, L={seq_len}, 84×84 frames; median of {repeats})",
        "",
        "| mode | ADRQN `train()` (ms) | ADRQN bare network (ms) | ADRQN train/bare | DQN `train()` (ms) | DQN bare network (ms) "
        "| DQN train/bare | ADRQN/DQN | ADRQN speed vs fp32 | ADRQN GFLOP/s | first calls ADRQN / DQN (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    base = results["fp32"].get("ADRQN")
    for mode, label in labels.items():
        row = results[mode]
        a, d = row.get("ADRQN"), row.get("DQN")
        cells = [label]
        for r in (a, d):
            cells += [ms(r[0]), ms(r[1]), f"{r[0] / r[1]:.3f}"] if isinstance(r, tuple) else [str(r), "–", "–"]
        both = isinstance(a, tuple) and isinstance(d, tuple)
        cells.append(f"{a[0] / d[0]:.1f}×" if both else "–")
        cells.append(f"{base[0] / a[0]:.2f}×" if isinstance(a, tuple) and isinstance(base, tuple) else "–")
        cells.append(f"{2 * adrqn_macs / a[0] / 1e9:.0f}" if isinstance(a, tuple) else "–")
        cells.append(" / ".join(f"{r[2]:.1f}" if isinstance(r, tuple) else "–" for r in (a, d)))
        out.append("| " + " | ".join(cells) + " |")
    out += [
        "",
        f"Bare network: the same forward (online over L, target over L + 1 without gradient), loss, backward, gradient "
        f"clipping and optimizer step on one batch already on the device; train/bare is the library's overhead "
        f"(sampling, transfer, bookkeeping). ADRQN: paper settings (AdaDelta, squared TD error); DQN: SB3's defaults "
        f"(Adam, Huber). Multiply-adds per update: ADRQN {adrqn_macs / 1e9:.2f} G, DQN {dqn_macs / 1e9:.2f} G "
        f"({adrqn_macs / dqn_macs:.1f}×). bf16: `torch.autocast(device_type, dtype=torch.bfloat16)` around the whole "
        f"train step (weights and optimizer stay fp32). torch.compile: ADRQN's features extractors and Q heads (the LSTM "
        f"stays one cuDNN/oneDNN call), DQN's whole `QNetwork`, online and target; the first-call column holds the "
        f"compilation.",
        "",
    ]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", choices=["auto", "cuda", "cpu"], default="auto")
    parser.add_argument("--quick", action="store_true", help="tiny sizes and budgets (implies --no-write unless --write)")
    parser.add_argument("--no-write", action="store_true", help="print the section only")
    parser.add_argument("--write", action="store_true", help="write docs/benchmarks.md even with --quick")
    parser.add_argument("--train-seconds", type=float, default=None, help="end-to-end wall budget (180; 10 with --quick)")
    parser.add_argument(
        "--compile-backend",
        default=None,
        help="torch.compile backend (inductor; 'eager' with --quick: dynamo capture only, no code generation)",
    )
    args = parser.parse_args()
    if args.device == "cuda" and not th.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available")
    device = th.device("cuda" if args.device == "cuda" or (args.device == "auto" and th.cuda.is_available()) else "cpu")
    quick = args.quick
    write = args.write or not (args.no_write or quick)
    compile_backend = args.compile_backend or ("eager" if quick else "inductor")
    train_seconds = args.train_seconds if args.train_seconds is not None else (10.0 if quick else 180.0)
    # --quick is a test: one torch thread, as the test suite uses, keeps it fast on a loaded machine.
    th.set_num_threads(1 if quick else os.cpu_count() or 1)
    with contextlib.suppress(Exception):  # dynamo's graph-break warnings would bury the table
        th._logging.set_logs(dynamo=logging.ERROR)
    # Forked from a server that has these imported: a worker starts in a fraction of a second instead of seconds.
    # The server starts now and imports them while section 1 runs.
    multiprocessing.set_forkserver_preload(["torch", "stable_baselines3", "sb3_adrqn.envs", "ale_py"])
    if "forkserver" in multiprocessing.get_all_start_methods():  # SubprocVecEnv's default where it exists
        multiprocessing.forkserver.ensure_running()
    rng = np.random.default_rng(0)
    started = time.perf_counter()

    seq_len, batch = (4, 4) if quick else (10, 32)
    repeats = 2 if quick else 15
    fill = 300 if quick else 3_000
    env_counts = [1, 2] if quick else [1, 8, 32]
    steps_per_env_count = {1: 20, 2: 40} if quick else {1: 400, 8: 1_600, 32: 3_200}
    rounds = 2 if quick else 5
    replay_capacity = 2_000 if quick else 20_000
    e2e_learning_starts, e2e_buffer = (100, 2_000) if quick else (5_000, None)

    print(f"[gpu.py] device {device}; 1. update time", file=sys.stderr, flush=True)
    results, memory = update_times(device, seq_len, batch, repeats, compile_backend, rng, fill)
    out = update_table(results, seq_len, batch, repeats, compile_backend)

    print("[gpu.py] 2. acting", file=sys.stderr, flush=True)
    out += [
        "### 2. Acting steps/s on flickering Pong (`SubprocVecEnv`, ε = 0.1, no updates)",
        "",
        "| n_envs | ADRQN steps/s | DQN steps/s (4 stacked frames) | ADRQN/DQN | floor: env, random actions | ADRQN/floor |",
        "|---|---|---|---|---|---|",
    ]
    for n_envs in env_counts:
        sp = acting_speed(device, n_envs, steps_per_env_count[n_envs], rounds)
        out.append(
            f"| {n_envs} | {sp['ADRQN']:.0f} | {sp['DQN']:.0f} | {sp['ADRQN'] / sp['DQN']:.2f}× | {sp['floor']:.0f} "
            f"| {sp['ADRQN'] / sp['floor']:.2f}× |"
        )
    out += [
        "",
        f"Median of {rounds} alternating chunks of about {', '.join(str(steps_per_env_count[n]) for n in env_counts)} "
        "steps; the acting loop is SB3's `collect_rollouts` (policy forward with the LSTM state, ε-greedy, replay add).",
        "",
    ]

    print(f"[gpu.py] 3. end-to-end training for {train_seconds:.0f} s", file=sys.stderr, flush=True)
    e2e = end_to_end(device, train_seconds, e2e_learning_starts, e2e_buffer)
    s = e2e["settings"]
    out += [
        f"### 3. End-to-end training on flickering Pong ({train_seconds:.0f} s wall budget, {e2e['seconds']:.1f} s run; one env)",
        "",
        f"Settings: rl_zoo_configs/adrqn.yml's `atari` entry (buffer {s['buffer_size']:,}, batch {s['batch_size']}, "
        f"L = {s['sequence_length']}, train_freq {s['train_freq']}, target every {s['target_update_interval']:,} steps, "
        f"ε schedule of a {e2e['n_timesteps']:,}-step run, AdaDelta lr {s['learning_rate']}) with learning_starts "
        f"{s['learning_starts']:,} instead of {e2e['zoo_learning_starts']:,}.",
        "",
        "| | value |",
        "|---|---|",
        f"| env steps in the budget | {e2e['steps']:,} ({e2e['updates']:,} updates) |",
    ]
    warm, learn_sps = e2e["warmup_sps"], e2e["learn_sps"]
    out.append(f"| steps/s before learning_starts (acting, replay add) | {f'{warm:.1f}' if warm else 'not measured'} |")
    out.append(
        f"| steps/s while learning (one update per step) | {f'{learn_sps:.1f}' if learn_sps else 'learning did not start'} |"
    )
    out.append(f"| ε at the end | {e2e['eps']:.3f} |")
    out += ["", "First points of the learning curve (Monitor, unclipped game score):", ""]
    if e2e["episodes"]:
        out += ["| episode | ends at step | return |", "|---|---|---|"]
        out += [f"| {i + 1} | {step:,} | {ret:.0f} |" for i, (step, ret) in enumerate(e2e["episodes"][:10])]
    else:
        out.append("No episode ended within the budget.")
    command = f"python -m sb3_adrqn.zoo train --algo adrqn --env {ENV_ID} -conf rl_zoo_configs/adrqn.yml --device {device.type} --seed 0 --eval-freq -1"
    if learn_sps:
        zoo_starts = e2e["zoo_learning_starts"]
        hours = ((zoo_starts / warm if warm else zoo_starts / learn_sps) + (PAPER_STEPS - zoo_starts) / learn_sps) / 3600
        upper = PAPER_STEPS / learn_sps / 3600
        estimate = (
            f"Paper-scale run: {PAPER_STEPS:,} steps, {zoo_starts:,} of them before learning at "
            f"{f'{warm:.0f}' if warm else f'{learn_sps:.1f}'} steps/s and the rest at {learn_sps:.1f} steps/s: "
            f"**{hours:.1f} hours** on this device ({PAPER_STEPS:,} / {learn_sps:.1f} / 3600 = {upper:.1f} h if every "
            f"step learned), without evaluations:"
        )
    else:
        estimate = "Paper-scale run: hours not estimated (learning did not start within the budget); the command:"
    out += ["", estimate, "", "```bash", command, "```", ""]

    print("[gpu.py] 4. memory, 5. blank frames", file=sys.stderr, flush=True)
    buffer, per_transition, frame_part, _, _ = replay_memory(replay_capacity, rng)
    del buffer
    gc.collect()
    out += [
        "### 4. Memory",
        "",
        "| | value |",
        "|---|---|",
        f"| replay bytes per transition (all arrays of a filled {replay_capacity:,}-transition buffer) | {per_transition:,.0f} "
        f"(frame {frame_part:,.0f}) |",
        f"| host memory of the {PAPER_REPLAY:,}-transition replay (× {PAPER_REPLAY:,}) | {per_transition * PAPER_REPLAY / 2**30:.2f} GiB |",
    ]
    for mode, label in (("fp32", "fp32"), ("bf16", "bf16 autocast")):
        for name in ("ADRQN", "DQN"):
            m = memory[mode].get(name)
            if isinstance(m, tuple):
                value = f"{m[0]:.0f} MiB between updates, {m[1]:.0f} MiB more at the peak of one update"
            elif isinstance(m, str):
                value = m
            else:
                value = "n/a (not a CUDA device)"
            out.append(f"| device memory, {name} {label} (`torch.cuda.max_memory_allocated` around `train()`) | {value} |")
    out.append("")

    n_frames = batch * (seq_len + 1)
    timed, diff = blank_frames(device, n_frames, max(repeats, 3), rng)
    on_cpu = device.type == "cpu"
    gain = timed["convs"] / timed["shortcut"]
    out += [
        f"### 5. Blank-frame shortcut on {device.type.upper()} ({n_frames} frames = B × (L + 1), half of them blank; "
        "`PaperCNN` forward + backward)",
        "",
        "| path | ms (median) | vs all frames through the convolutions |",
        "|---|---|---|",
        f"| all frames through the convolutions (`PaperCNN.cnn`) | {ms(timed['convs'])} | 1.00× |",
        f"| `PaperCNN.forward`, the library's path ({'the shortcut' if on_cpu else 'the convolutions: the shortcut is CPU-only'}) "
        f"| {ms(timed['library'])} | {timed['convs'] / timed['library']:.2f}× |",
        f"| the shortcut called directly (`blank_features` for blank frames, with the host sync of counting them) "
        f"| {ms(timed['shortcut'])} | {gain:.2f}× |",
        "",
        f"Largest feature difference shortcut vs convolutions: {diff:.1e}. The shortcut "
        f"{'pays' if gain > 1.05 else 'does not pay'} on this device ({gain:.2f}×).",
        "",
        f"Run time of the measurements (sections 1–5): {time.perf_counter() - started:.0f} s.",
    ]

    cmd = shlex.join(["python", "benchmarks/gpu.py", *sys.argv[1:]])
    section = (
        f"<!-- {SECTION} -->\n## GPU: precision, compilation, acting and training speed\n\n{device_header(device)}\n\n"
        f"Command:\n\n```bash\n{cmd}\n```\n\n" + "\n".join(out) + f"\n<!-- /{SECTION} -->\n"
    )
    print(section)
    if write:
        write_section(DOC, SECTION, section, "Benchmarks")


if __name__ == "__main__":
    main()
