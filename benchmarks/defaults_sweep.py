"""Candidate class defaults × tasks × seeds for library-default ADRQN, on the shared Ray runner; one JSON line per run.

    python benchmarks/defaults_sweep.py --configs base zoo fqi-mid --seeds 0 1            # CartPoleNoVel + Flicker
    python benchmarks/defaults_sweep.py --report-only                                      # the table again

Each run trains ``ADRQN("MlpLstmPolicy", env, seed=seed, **CONFIGS[name])`` (the class defaults plus the candidate's
changes; the previous action through ``PrevActionWrapper``) for ``--timesteps`` steps, and every ``--eval-freq`` steps
plays ``--eval-episodes`` greedy episodes (``deterministic=True``, the LSTM state carried and reset per episode), the
``i``-th on a fresh env reset with seed ``10_000 + seed + i``. The table shows per candidate and task the mean over
seeds of the final evaluation, of the last three, of the best, and the wall time. Finished runs are skipped on a rerun
(``--output`` holds their done files); the rows are appended to ``--results``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from sb3_adrqn.suite import Job, run_jobs, zoo_schedule

RESULTS = Path(__file__).resolve().parent / "results" / "defaults_sweep.jsonl"
ENVS = ("CartPoleNoVel-v1", "FlickerCartPole-v1")
#: The candidates: keyword arguments on top of the class defaults. ``"lin_<x>"`` learning rates decay linearly to 0.
#: The "fqi" schedules train in phases (``gradient_steps`` updates every ``train_freq`` steps) against a target copied
#: once per phase, like the RL Zoo's tuned DQN/QR-DQN CartPole entries ("zoo" is their schedule).
CONFIGS: dict[str, dict[str, Any]] = {
    "base": {},
    "g98": {"gamma": 0.98},
    "lindecay": {"learning_rate": "lin_1e-3"},
    "dueling": {"policy_kwargs": {"dueling": True}},
    "zoo": {"train_freq": 256, "gradient_steps": 128, "target_update_interval": 10, "batch_size": 64},
    "zoo-lin": {
        "train_freq": 256,
        "gradient_steps": 128,
        "target_update_interval": 10,
        "batch_size": 64,
        "learning_rate": "lin_1e-3",
    },
    "fqi-cheap": {"train_freq": 64, "gradient_steps": 16, "target_update_interval": 10},
    "fqi-mid": {"train_freq": 128, "gradient_steps": 64, "target_update_interval": 10},
    "fqi-mid-t128": {"train_freq": 128, "gradient_steps": 64, "target_update_interval": 128},
    "fqi-mid-lin": {"train_freq": 128, "gradient_steps": 64, "target_update_interval": 128, "learning_rate": "lin_1e-3"},
    "tf16": {"train_freq": 16},
    "tf16-t2000": {"train_freq": 16, "target_update_interval": 2000},
    "dq": {"double_q": True},
    "tau": {"tau": 0.005, "target_update_interval": 1},
    "noresc": {"value_rescaling": False},
    "b128": {"batch_size": 128},
    # Network sizes: a hidden layer in the Q head, a wider LSTM, RecurrentPPO's LSTM size.
    "head64": {"policy_kwargs": {"net_arch": [64]}},
    "wide128": {"policy_kwargs": {"lstm_hidden_size": 128, "net_arch": [128]}},
    "lstm256": {"policy_kwargs": {"lstm_hidden_size": 256, "net_arch": [64]}},
    "zoo-head64": {
        "train_freq": 256,
        "gradient_steps": 128,
        "target_update_interval": 10,
        "batch_size": 64,
        "policy_kwargs": {"net_arch": [64]},
    },
}


def greedy_returns(model: Any, env_id: str, seed: int, episodes: int) -> list[float]:
    """``episodes`` greedy episodes, the ``i``-th on a fresh reset with seed ``seed + i``, the LSTM state carried."""
    import gymnasium as gym

    from sb3_adrqn.wrappers import PrevActionWrapper

    env = PrevActionWrapper(gym.make(env_id))
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        state, start, done, total = None, np.ones(1, dtype=bool), False, 0.0
        while not done:
            action, state = model.predict({k: np.asarray(v)[None] for k, v in obs.items()}, state, start, deterministic=True)
            start = np.zeros(1, dtype=bool)
            obs, reward, terminated, truncated, _ = env.step(int(action[0]))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


def run_one(env_id: str, seed: int, name: str, kwargs: dict[str, Any], timesteps: int, eval_freq: int, episodes: int):
    """One run: train with the candidate's settings, greedy evaluations along the way; returns the row."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_adrqn  # noqa: F401  (registers the ids)
    from sb3_adrqn import ADRQN
    from sb3_adrqn.wrappers import PrevActionWrapper

    settings = dict(kwargs)
    if isinstance(settings.get("learning_rate"), str):
        settings["learning_rate"] = zoo_schedule(settings["learning_rate"])
    env = make_vec_env(env_id, n_envs=1, seed=seed, wrapper_class=PrevActionWrapper)
    model = ADRQN("MlpLstmPolicy", env, seed=seed, device="cpu", **settings)
    curve: list[float] = []
    eval_seconds = [0.0]

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % eval_freq == 0:
                start = time.perf_counter()
                curve.append(float(np.mean(greedy_returns(self.model, env_id, 10_000 + seed, episodes))))
                eval_seconds[0] += time.perf_counter() - start
            return True

    start = time.perf_counter()
    model.learn(timesteps, callback=Curve())
    wall = time.perf_counter() - start
    return dict(
        env=env_id,
        seed=seed,
        name=name,
        kwargs=kwargs,
        curve=curve,
        wall=wall,
        eval_s=eval_seconds[0],
        steps_per_s=timesteps / (wall - eval_seconds[0]),
        final=curve[-1],
        best=max(curve),
        last3=float(np.mean(curve[-3:])),
    )


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: per candidate and task, means over seeds."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[(row["name"], row["env"])].append(row)
    lines = ["| candidate | task | seeds | final | last 3 evals | best | wall s |", "|---|---|---|---|---|---|---|"]
    for (name, env), group in sorted(groups.items()):

        def mean(key: str, group: list[dict[str, Any]] = group) -> float:
            return float(np.mean([r[key] for r in group]))

        lines.append(
            f"| {name} | {env} | {len(group)} | {mean('final'):.0f} | {mean('last3'):.0f} | {mean('best'):.0f} | "
            f"{mean('wall'):.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--configs", nargs="+", default=["base"], choices=sorted(CONFIGS))
    parser.add_argument("--envs", nargs="+", default=list(ENVS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--eval-freq", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--output", type=Path, default=Path("runs/defaults_sweep"), help="done files (resume)")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray)")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    if not args.report_only:
        jobs = []
        for name in args.configs:
            for env_id in args.envs:
                for seed in args.seeds:
                    config = dict(
                        name=name,
                        kwargs=CONFIGS[name],
                        env=env_id,
                        seed=seed,
                        timesteps=args.timesteps,
                        eval_freq=args.eval_freq,
                        episodes=args.eval_episodes,
                    )
                    jobs.append(
                        Job(
                            run_one,
                            dict(
                                env_id=env_id,
                                seed=seed,
                                name=name,
                                kwargs=CONFIGS[name],
                                timesteps=args.timesteps,
                                eval_freq=args.eval_freq,
                                episodes=args.eval_episodes,
                            ),
                            done_file=args.output / name / env_id / f"seed{seed}.json",
                            config=config,
                            name=f"{name}/{env_id}/seed{seed}",
                        )
                    )
        report = run_jobs(jobs, workers=args.workers, address=args.address)
        args.results.parent.mkdir(parents=True, exist_ok=True)
        with args.results.open("a") as f:
            for job, row in zip(jobs, report.results, strict=True):
                if row is not None and job.name in report.ran:
                    f.write(json.dumps(row) + "\n")
    rows = [json.loads(line) for line in args.results.read_text().splitlines() if line.strip()]
    print(table(rows))


if __name__ == "__main__":
    main()
