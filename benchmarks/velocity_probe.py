"""What the greedy LSTM knows of CartPoleNoVel's hidden velocities, and how its episodes end, as training goes on.

Trains library-default ``ADRQN("MlpLstmPolicy", "CartPoleNoVel-v1", seed=s)`` with ``learn(--budget)`` (the suite's
budget and schedule), one Ray task per seed (``suite.run_jobs``: local by default, ``--address`` for a cluster; a
rerun skips finished seeds). At each of ``--steps`` it plays ``--episodes`` greedy episodes (``predict(...,
deterministic=True)``, the state carried along each episode, the ``i``-th reset seeded ``--episode-seed + i``) and
records, for every step, the greedy network's LSTM state ``(h, c)`` after the observation and the true state
underneath it (CartPole's ``x, ẋ, θ, θ̇``; the agent sees ``x`` and ``θ`` only). A linear probe (ridge regression,
fitted on the even episodes, scored on the odd ones) reads the cart velocity ``ẋ`` and the pole's angular velocity
``θ̇`` from ``(h, c)``: its R² per stretch of the episode (steps 1–50, 51–200, 201–500) says how well the memory has
inferred the velocities, and whether that estimate degrades late in 500-step episodes (the states the training
windows see least). A probe on the last two observations and the push between them ``(x_t, θ_t, x_{t−1}, θ_{t−1}, a_{t−1})`` is the
reference: CartPole's Euler steps (``x_t = x_{t−1} + τ ẋ_{t−1}``, ``ẋ_t = ẋ_{t−1} + τ ẍ_{t−1}``) make the velocities
all but a linear function of them, so it shows what a perfect two-step memory would read. Each episode's end is recorded too: the pole
fallen, the cart off the track, or the 500-step limit. And the greedy action gap, ``|Q(left) − Q(right)|`` of the
network that acts (in return units), by the cart's distance from the centre: how strongly the values prefer one push
where the cart nears the track's edge.

    python benchmarks/velocity_probe.py --output runs/probe --seeds 0 1 2 3 4 --steps 10000 20000 30000 50000

Prints one table row per checkpoint step (means over seeds, ranges in brackets) and writes each seed's numbers to
``<output>/seed<s>.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from defaults_sweep import episode_end  # a sibling script, as when run: how a CartPole episode ended

from sb3_adrqn import suite

ENV_ID = "CartPoleNoVel-v1"
STRETCHES = ((1, 50), (51, 200), (201, 500))
ENDS = ("angle", "position", "limit")
#: Bins of the cart's distance from the track's centre, ``|x|`` (the track ends at 2.4), for the greedy action gap.
POSITION_BINS = ((0.0, 0.8), (0.8, 1.6), (1.6, 2.4))


def greedy_step(model: Any, batch: Any, state: Any, start: np.ndarray) -> tuple[np.ndarray, int, tuple[np.ndarray, ...]]:
    """
    One step of ``predict(batch, state, start, deterministic=True)`` in one pass of the greedy network (the weight
    average when the policy keeps one): the Q-values ``[n_actions]`` it picks its action by, in return units
    (unrescaled), the action (their argmax, as ``predict`` takes it) and the next state ``(h, c)``.
    """
    import torch as th

    from sb3_adrqn.adrqn.adrqn import inverse_value_rescale

    policy = model.policy
    obs, _ = policy.obs_to_tensor(batch)
    with th.no_grad():
        if state is None:
            states = policy.q_net.initial_state(1)
        else:
            states = tuple(th.as_tensor(np.asarray(s), dtype=th.float32) for s in state[:2])
        policy.sync_average()
        net = policy.q_net_average if policy.q_net_average is not None else policy.q_net
        q, (h, c) = net(obs, states, th.as_tensor(start, dtype=th.float32))
        action = int(q[0].argmax()) + int(policy.action_space.start)
        if model.value_rescaling:
            q = inverse_value_rescale(q)
    return q[0].numpy().astype(np.float64), action, (h.numpy(), c.numpy())


def play(model: Any, episodes: int, seed: int) -> dict[str, Any]:
    """
    ``episodes`` greedy episodes of ``model`` on ``CartPoleNoVel-v1`` (with ``PrevActionWrapper`` when the model takes
    the previous action), seeded ``seed + i``: per step the LSTM state ``[h ‖ c]`` after the observation, the two
    latest observations and the push between them ``[x_t, θ_t, x_t − x_{t−1}, θ_t − θ_{t−1}, ±1]`` (differences and push 0 at
    the first step), the true state, the greedy Q-values the action was picked by (:func:`greedy_step`) and the
    step's index in the episode (from 1); per episode its length and how it ended.
    """
    import gymnasium as gym

    from sb3_adrqn.wrappers import PrevActionWrapper

    uses_action = model.policy.action_input != "none"
    memory, last_two, true, index, episode, lengths, ends, q_values = [], [], [], [], [], [], [], []
    for i in range(episodes):
        env: gym.Env = gym.make(ENV_ID)
        if uses_action:
            env = PrevActionWrapper(env)
        obs, _ = env.reset(seed=seed + i)
        core = env.unwrapped
        state, start, previous, push, t = None, np.ones((1,), dtype=bool), None, 0.0, 0
        while True:
            seen = np.asarray(obs["obs"] if isinstance(obs, dict) else obs, dtype=np.float64)[[0, 2]]  # x, θ
            batch = {key: value[None] for key, value in obs.items()} if isinstance(obs, dict) else obs[None]
            q, action, state = greedy_step(model, batch, state, start)
            q_values.append(q)
            start[:] = False
            t += 1
            memory.append(np.concatenate([np.ravel(state[0]), np.ravel(state[1])]))
            last_two.append(np.concatenate([seen, seen - (seen if previous is None else previous), [push]]))
            true.append(np.asarray(core.state, dtype=np.float64))
            index.append(t)
            episode.append(i)
            previous, push = seen, 2.0 * action - 1.0  # the push: -1 left, +1 right
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                ends.append(episode_end(env, truncated=truncated))
                lengths.append(t)
                break
        env.close()
    return {
        "memory": np.asarray(memory),
        "last_two": np.asarray(last_two),
        "true": np.asarray(true),
        "index": np.asarray(index),
        "episode": np.asarray(episode),
        "q_values": np.asarray(q_values),
        "lengths": lengths,
        "ends": ends,
    }


def probe_r2(features: np.ndarray, target: np.ndarray, train: np.ndarray, index: np.ndarray, ridge: float = 1e-4) -> list:
    """
    R² of a ridge-regression probe ``target ≈ [z(features), 1] w`` fitted on the ``train`` rows and scored on the
    others, per stretch of :data:`STRETCHES` (``None`` where a stretch has fewer than 20 held-out steps); ``z``
    standardises each feature by the ``train`` rows' mean and standard deviation, so that the ridge penalty weighs
    them alike (a position difference of a few millimetres counts as much as an LSTM unit).
    """
    mean, std = features[train].mean(axis=0), features[train].std(axis=0)
    z = (features - mean) / np.where(std > 0, std, 1.0)
    x = np.hstack([z, np.ones((len(z), 1))])
    a = x[train].T @ x[train] + ridge * len(x[train]) * np.eye(x.shape[1])
    w = np.linalg.solve(a, x[train].T @ target[train])
    prediction = x @ w
    scores = []
    for low, high in STRETCHES:
        held = ~train & (index >= low) & (index <= high)
        if held.sum() < 20:
            scores.append(None)
            continue
        residual = np.sum((target[held] - prediction[held]) ** 2)
        total = np.sum((target[held] - target[held].mean()) ** 2)
        scores.append(float(1.0 - residual / total) if total > 0 else None)
    return scores


def summarise(played: dict[str, Any]) -> dict[str, Any]:
    """The probes' R² per stretch for ``ẋ`` and ``θ̇`` from the memory and from the last two observations, the
    episodes' ends and returns."""
    train = played["episode"] % 2 == 0
    out: dict[str, Any] = {
        "mean_return": float(np.mean(played["lengths"])),
        "at_limit": float(np.mean([n >= 500 for n in played["lengths"]])),
        "ends": {name: played["ends"].count(name) for name in ENDS},
        "end_steps": {
            name: [n for n, e in zip(played["lengths"], played["ends"], strict=True) if e == name] for name in ENDS[:2]
        },
    }
    gap = np.abs(played["q_values"][:, 0] - played["q_values"][:, 1])
    distance = np.abs(played["true"][:, 0])
    out["action_gap_by_position"] = [
        float(np.median(gap[(distance >= low) & (distance < high)])) if np.any((distance >= low) & (distance < high)) else None
        for low, high in POSITION_BINS
    ]
    out["greedy_q_median"] = float(np.median(played["q_values"].max(axis=1)))
    if train.all() or not train.any():
        return out
    for name, column in (("cart_velocity", 1), ("pole_velocity", 3)):
        target = played["true"][:, column]
        out[f"{name}_memory_r2"] = probe_r2(played["memory"], target, train, played["index"])
        out[f"{name}_last_two_r2"] = probe_r2(played["last_two"], target, train, played["index"])
    return out


def run_seed(seed: int, budget: int, steps: list[int], episodes: int, episode_seed: int) -> dict[str, Any]:
    """Train the library defaults on CartPoleNoVel for ``budget`` steps, probing at each of ``steps``."""
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_adrqn import ADRQN

    results: dict[str, Any] = {}

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps in steps:
                results[str(self.num_timesteps)] = summarise(play(self.model, episodes, episode_seed))
            return True

    model = ADRQN("MlpLstmPolicy", ENV_ID, seed=seed, device="cpu")
    model.learn(budget, callback=Probe())
    return {"seed": seed, "budget": budget, "steps": steps, "episodes": episodes, "probes": results}


def fmt(values: list[float | None], digits: int = 2) -> str:
    """Mean and range of ``values`` (``—`` if none)."""
    known = [v for v in values if v is not None]
    if not known:
        return "—"
    return f"{np.mean(known):.{digits}f} [{min(known):.{digits}f}, {max(known):.{digits}f}]"


def table(records: list[dict[str, Any]], steps: list[int]) -> str:
    """One row per checkpoint step: returns, how the episodes ended, the probes' R² per stretch (means over seeds)."""
    lines = [
        "| step | mean return | episodes at 500 | ended: pole / cart / limit | R² of ẋ from memory, steps 1–50 / 51–200 / "
        "201–500 | R² of θ̇ from memory, same | R² of ẋ from the last two observations and the push, same "
        "| median greedy action gap, \\|x\\| < 0.8 / 0.8–1.6 / ≥ 1.6 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for step in steps:
        probes = [r["probes"][str(step)] for r in records if str(step) in r["probes"]]
        if not probes:
            continue
        ends = " / ".join(str(sum(p["ends"][name] for p in probes)) for name in ENDS)
        cells = []
        for key in ("cart_velocity_memory_r2", "pole_velocity_memory_r2", "cart_velocity_last_two_r2"):
            cells.append(" / ".join(fmt([p[key][k] for p in probes if key in p]) for k in range(len(STRETCHES))))
        gaps = [p.get("action_gap_by_position", [None] * len(POSITION_BINS)) for p in probes]
        cells.append(" / ".join(fmt([g[k] for g in gaps]) for k in range(len(POSITION_BINS))))
        lines.append(
            f"| {step / 1000:g}k | {fmt([p['mean_return'] for p in probes], 1)} | {fmt([p['at_limit'] for p in probes])} "
            f"| {ends} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", type=Path, required=True, help="folder of the per-seed records")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--budget", type=int, default=50_000, help="learn()'s total_timesteps (the suite's)")
    parser.add_argument("--steps", type=int, nargs="+", default=[10_000, 20_000, 30_000, 50_000], help="probe steps")
    parser.add_argument("--episodes", type=int, default=20, help="greedy episodes per probe (half fit, half score)")
    parser.add_argument("--episode-seed", type=int, default=suite.EVAL_SEED, help="the first episode's reset seed")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--address", help="Ray cluster address (default: a local Ray)")
    args = parser.parse_args()
    if any(step <= 0 or step > args.budget for step in args.steps):
        parser.error(f"--steps must lie in 1..--budget ({args.budget}), got {args.steps}")
    if args.episodes < 2:
        parser.error("--episodes must be at least 2: the probe fits on half of them and scores on the other half")
    jobs = []
    for seed in args.seeds:
        kwargs = dict(
            seed=seed, budget=args.budget, steps=sorted(args.steps), episodes=args.episodes, episode_seed=args.episode_seed
        )
        jobs.append(suite.Job(run_seed, kwargs, args.output / f"seed{seed}.json", kwargs, f"seed{seed}"))
    report = suite.run_jobs(jobs, workers=args.workers, address=args.address)
    print(table([r for r in report.results if r is not None], sorted(args.steps)))


if __name__ == "__main__":
    main()
