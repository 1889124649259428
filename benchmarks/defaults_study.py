"""One configuration × seeds on a small POMDP, with greedy evaluations during training; one JSON line per seed.

    python benchmarks/defaults_study.py --env FlickerCartPole-v1 --name lib --seeds 0 1 --timesteps 50000
    python benchmarks/defaults_study.py --env CartPoleNoVel-v1 --name lr3e-4 --kwargs '{"learning_rate": 3e-4}'
    python benchmarks/defaults_study.py --algo rppo --n-envs 8 --timesteps 20000 --eval-freq 0   # speed baseline
    python benchmarks/defaults_study.py --speed ...   # no evaluations, time split (acting / train / sampling)

``--kwargs`` (JSON) are passed to the class on top of its own defaults (``--base vector`` starts from
experiments.VECTOR_DEFAULTS, ``--base paper`` from paper_hyperparameters). Each evaluation plays ``--eval-episodes``
greedy episodes (``evaluate_policy``, ``deterministic=True``) on an eval env seeded ``1000 + seed`` before each
evaluation; the mean training loss, Q-values and ε since the previous evaluation are logged beside it. ``--drift``
adds the train/act mismatch check at the end: along one long greedy episode, the Q-values of the carried state
against those recomputed from a zero state over the last ``sequence_length`` steps. ``--windowed`` plays every
evaluation's episodes a second time acting the way the model is trained: each step's Q-values from a zero state over the
last ``sequence_length`` steps (``windowed`` beside ``mean``); if the carried state's drift were what limits the scores,
the windowed returns would be higher. A ``learning_rate`` of ``"lin_<x>"`` in ``--kwargs`` is a linear schedule from
``x`` to 0, as in the RL Zoo.
Results are appended to ``--results`` (default benchmarks/results/defaults_study.jsonl).
"""

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402

import sb3_adrqn  # noqa: E402,F401  (registers the ids)
from sb3_adrqn import ADRQN, paper_hyperparameters  # noqa: E402
from sb3_adrqn.experiments import VECTOR_DEFAULTS  # noqa: E402
from sb3_adrqn.suite import zoo_schedule  # noqa: E402
from sb3_adrqn.wrappers import PrevActionWrapper  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "defaults_study.jsonl"


class Timers:
    """Wall time of the acting step (policy predict), train() and buffer sampling, by wrapping the bound methods."""

    def __init__(self, model: ADRQN) -> None:
        self.t = dict(predict=0.0, train=0.0, sample=0.0, env_step=0.0)
        self.stats: list[tuple[float, float]] = []
        for name, obj, attr in (
            ("predict", model, "predict"),
            ("train", model, "train"),
            ("sample", model.replay_buffer, "sample"),
            ("env_step", model.env, "step"),
        ):
            setattr(obj, attr, self._wrap(name, getattr(obj, attr), model if name == "train" else None))

    def _wrap(self, name, fn, model):
        def wrapped(*args, **kwargs):
            start = time.perf_counter()
            out = fn(*args, **kwargs)
            self.t[name] += time.perf_counter() - start
            if model is not None and "train/loss" in model.logger.name_to_value:
                values = model.logger.name_to_value
                self.stats.append((float(values["train/loss"]), float(values["train/q_values"])))
            return out

        return wrapped


def windowed_returns(model: ADRQN, env_id: str, seed: int, episodes: int) -> list[float]:
    """Greedy episodes (env seeded ``seed + i``) acting on Q-values from a zero state over the last ``L`` steps."""
    import gymnasium as gym

    env = PrevActionWrapper(gym.make(env_id))
    q_net, length, returns = model.q_net, model.sequence_length, []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        history, done, total = [obs], False, 0.0
        while not done:
            window = history[-length:]
            batch = {k: th.as_tensor(np.stack([o[k] for o in window])[None]) for k in window[0]}
            with th.no_grad():
                action = int(q_net.q_values_sequence(batch)[0, -1].argmax())
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
            history.append(obs)
        returns.append(total)
    return returns


class EvalLog(BaseCallback):
    def __init__(
        self, eval_env, eval_seed: int, freq: int, episodes: int, timers: Timers | None, windowed_env: str | None = None
    ) -> None:
        super().__init__()
        self.eval_env, self.eval_seed, self.freq, self.episodes, self.timers = eval_env, eval_seed, freq, episodes, timers
        self.windowed_env = windowed_env
        self.evals: list[dict] = []
        self._seen = 0
        self.eval_wall = 0.0  # seconds spent evaluating (excluded from steps/s)

    def _on_step(self) -> bool:
        if self.freq > 0 and self.num_timesteps % self.freq == 0:
            start = time.perf_counter()
            self.eval_env.seed(self.eval_seed)
            mean, std = evaluate_policy(self.model, self.eval_env, n_eval_episodes=self.episodes, deterministic=True)
            row = dict(
                t=int(self.num_timesteps),
                mean=float(mean),
                std=float(std),
                eps=float(getattr(self.model, "exploration_rate", float("nan"))),
            )
            if self.windowed_env is not None:
                row["windowed"] = float(
                    np.mean(windowed_returns(self.model, self.windowed_env, self.eval_seed, self.episodes))
                )
            self.eval_wall += time.perf_counter() - start
            if self.timers is not None and len(self.timers.stats) > self._seen:
                chunk = np.array(self.timers.stats[self._seen :])
                row.update(loss=float(chunk[:, 0].mean()), q=float(chunk[:, 1].mean()))
                self._seen = len(self.timers.stats)
            self.evals.append(row)
        return True


def q_drift(model: ADRQN, env_id: str, seed: int, max_steps: int = 500) -> dict:
    """Q-values of the carried state along one greedy episode vs from a zero state over the last L steps."""
    env = make_vec_env(env_id, n_envs=1, seed=seed, wrapper_class=PrevActionWrapper)
    q_net, length = model.q_net, model.sequence_length
    obs = env.reset()
    state = model.q_net.initial_state(1)
    starts = th.ones(1)
    history, carried, actions = [], [], []
    with th.no_grad():
        for _ in range(max_steps):
            obs_t, _ = model.policy.obs_to_tensor(obs)
            q, state = q_net(obs_t, state, starts)
            history.append(obs_t)
            carried.append(q[0].numpy())
            action = np.array([int(q.argmax())])
            actions.append(int(action[0]))
            obs, _, done, _ = env.step(action)
            starts = th.zeros(1)
            if done[0]:
                break
        diffs, disagree = [], []
        for t in range(length - 1, len(history)):
            window = {k: th.cat([h[k] for h in history[t - length + 1 : t + 1]])[None] for k in history[0]}
            zero_q = q_net.q_values_sequence(window)[0, -1].numpy()
            diffs.append(np.abs(zero_q - carried[t]).mean())
            disagree.append(int(zero_q.argmax() != carried[t].argmax()))
    carried_arr = np.array(carried)
    return dict(
        episode_len=len(history),
        mean_abs_diff=float(np.mean(diffs)) if diffs else None,
        argmax_disagree=float(np.mean(disagree)) if disagree else None,
        carried_q_mean=float(carried_arr.max(1).mean()),
        carried_q_first=float(carried_arr[:length].max(1).mean()),
        carried_q_last=float(carried_arr[-length:].max(1).mean()),
    )


def run_adrqn(args, seed: int, kwargs: dict) -> dict:
    env = make_vec_env(args.env, n_envs=args.n_envs, seed=seed, wrapper_class=PrevActionWrapper)
    eval_env = make_vec_env(args.env, n_envs=1, seed=1000 + seed, wrapper_class=PrevActionWrapper)
    model = ADRQN("MlpLstmPolicy", env, seed=seed, device="cpu", **kwargs)
    timers = Timers(model)
    freq = 0 if args.speed else args.eval_freq
    callback = EvalLog(eval_env, 1000 + seed, freq, args.eval_episodes, timers, args.env if args.windowed else None)
    start = time.perf_counter()
    model.learn(args.timesteps, callback=callback)
    wall = time.perf_counter() - start
    # evaluate_policy goes through model.predict too: the acting timer includes the evaluations (use --speed).
    row = dict(
        evals=callback.evals,
        wall_s=wall,
        eval_s=callback.eval_wall,
        timers=timers.t,
        n_updates=model._n_updates,
        lstm=model.policy.lstm_hidden_size,
        embed=model.policy.action_embedding_dim,
        steps_per_s=args.timesteps / (wall - callback.eval_wall),
    )
    if args.drift:
        row["drift"] = q_drift(model, args.env, 2000 + seed)
    return row


def run_rppo(args, seed: int, kwargs: dict) -> dict:
    from sb3_contrib import RecurrentPPO

    env = make_vec_env(args.env, n_envs=args.n_envs, seed=seed)
    eval_env = make_vec_env(args.env, n_envs=1, seed=1000 + seed)
    model = RecurrentPPO("MlpLstmPolicy", env, seed=seed, device="cpu", **kwargs)
    callback = EvalLog(eval_env, 1000 + seed, 0 if args.speed else args.eval_freq, args.eval_episodes, None)
    start = time.perf_counter()
    model.learn(args.timesteps, callback=callback)
    wall = time.perf_counter() - start
    return dict(evals=callback.evals, wall_s=wall, steps_per_s=args.timesteps / (wall - callback.eval_wall))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="FlickerCartPole-v1")
    parser.add_argument("--algo", choices=("adrqn", "rppo"), default="adrqn")
    parser.add_argument("--name", default="run")
    parser.add_argument("--base", choices=("class", "vector", "paper"), default="class")
    parser.add_argument("--kwargs", default="{}", help="JSON keyword arguments on top of --base")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--eval-freq", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--speed", action="store_true", help="no evaluations")
    parser.add_argument("--drift", action="store_true")
    parser.add_argument("--windowed", action="store_true", help="each evaluation also acts from zero-state windows")
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args()
    th.set_num_threads(1)
    extra = json.loads(args.kwargs)
    base: dict = {}
    if args.base == "vector":
        base = json.loads(json.dumps(VECTOR_DEFAULTS))
    elif args.base == "paper":
        base = paper_hyperparameters(args.timesteps)
    kwargs = {**base, **extra}
    if isinstance(kwargs.get("learning_rate"), str):  # "lin_1e-3": the RL Zoo's linear schedule to 0
        kwargs["learning_rate"] = zoo_schedule(kwargs["learning_rate"])
    if "policy_kwargs" in base and "policy_kwargs" in extra:
        kwargs["policy_kwargs"] = {**base["policy_kwargs"], **extra["policy_kwargs"]}
    args.results.parent.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        row = (run_rppo if args.algo == "rppo" else run_adrqn)(args, seed, kwargs)
        evals = [e["mean"] for e in row["evals"]]
        row.update(
            name=args.name,
            env=args.env,
            algo=args.algo,
            base=args.base,
            kwargs=extra,
            seed=seed,
            timesteps=args.timesteps,
            n_envs=args.n_envs,
            final=evals[-1] if evals else None,
            best=max(evals) if evals else None,
        )
        with args.results.open("a") as f:
            f.write(json.dumps(row, default=str) + "\n")
        curve = " ".join(f"{e:.0f}" for e in evals)
        print(
            f"{args.name} {args.env} seed {seed}: {row['steps_per_s']:.0f} steps/s, wall {row['wall_s']:.0f}s, "
            f"evals [{curve}]"
            + (" windowed [" + " ".join(f"{e['windowed']:.0f}" for e in row["evals"]) + "]" if args.windowed else "")
            + (f" drift {row['drift']}" if "drift" in row else ""),
            flush=True,
        )


if __name__ == "__main__":
    main()
