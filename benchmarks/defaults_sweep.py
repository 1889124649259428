"""Candidate class defaults × tasks × seeds for library-default ADRQN, on the shared Ray runner; one JSON line per run.

    python benchmarks/defaults_sweep.py --configs base zoo fqi-mid --seeds 0 1            # CartPoleNoVel + Flicker
    python benchmarks/defaults_sweep.py --report-only                                      # the table again

Each run trains ``ADRQN("MlpLstmPolicy", env, seed=seed, **{**DEFAULTS_0_2, **CONFIGS[name]})`` (the class defaults
of 0.2.0, which the sweep was made to replace, plus the candidate's changes; ``defaults-0.3`` spells out 0.3.0's; the
previous action through ``PrevActionWrapper``) for ``--timesteps`` steps, and every ``--eval-freq`` steps
plays ``--eval-episodes`` greedy episodes (``deterministic=True``, the LSTM state carried and reset per episode), the
``i``-th on a fresh env reset with seed ``10_000 + seed + i``. The table shows per candidate and task the mean over
seeds of the final evaluation, of the last three, of the best, and the wall time. Finished runs are skipped on a rerun
(``--output`` holds their done files); the rows are appended to ``--results``.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_adrqn.suite import DEFAULTS_0_2, ZOO_DQN_ENTRY, Job, algo_settings, run_jobs, zoo_hyperparams, zoo_schedule

RESULTS = Path(__file__).resolve().parent / "results" / "defaults_sweep.jsonl"
ENVS = ("CartPoleNoVel-v1", "FlickerCartPole-v1")
#: The candidates: keyword arguments on top of the 0.2.0 class defaults (``DEFAULTS_0_2``). ``"lin_<x>"`` learning rates decay linearly to 0.
#: The "fqi" schedules train in phases (``gradient_steps`` updates every ``train_freq`` steps) against a target copied
#: once per phase, like the RL Zoo's tuned DQN/QR-DQN CartPole entries ("zoo" is their schedule).
CONFIGS: dict[str, dict[str, Any]] = {
    "base": {},
    # The class defaults of 0.3.0, chosen from this sweep and the suite: updates in phases and the weight average.
    "defaults-0.3": {
        "batch_size": 64,
        "train_freq": 256,
        "gradient_steps": 128,
        "target_update_interval": 256,
        "average_tau": 0.0005,
    },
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
#: Diagnoses rather than candidates: other set-ups under the same evaluation, to find out why the defaults swing. Keys
#: starting with "_" belong to the run, not to ADRQN: ``"_algo": "dqn"`` trains SB3 ``DQN("MlpPolicy")`` instead (no
#: previous action); ``"_blank_flag"`` appends a 0/1 "this observation is blank" feature to the observation (is a
#: blank frame, all zeros, confused with states near the upright equilibrium?); ``"_vecnormalize"`` normalises the
#: observations with ``VecNormalize`` (running mean and std, as the RL Zoo's tuned RecurrentPPO entry for
#: CartPoleNoVel does; the evaluations use the training statistics). Run them on ``CartPole-v1`` too (``--envs``) to
#: see the fully observed task. ``"_averages"``: also evaluate Polyak averages of the online weights (weight
#: averaging, Nikishin et al. 2018), ``average ← (1 - τ) average + τ online`` after every env step once learning
#: starts, one per τ, beside the online network in the same run. ``"_zoo_entry"``: start from that RL Zoo entry
#: (``dqn-zoo``: the Zoo's tuned CartPole-v1 DQN, read from rl_zoo3's ``dqn.yml``); the other keys override it.
CONFIGS.update(
    {
        "blank-flag": {"_blank_flag": True},
        "blank-flag-zoo": {**CONFIGS["zoo"], "_blank_flag": True},
        "vecnormalize": {"_vecnormalize": True},
        "averages": {"_averages": [0.002, 0.0005]},
        "zoo-averages": {**CONFIGS["zoo"], "_averages": [0.002, 0.0005]},
        "mdqn": {"munchausen": True, "_averages": [0.0005]},
        "n5": {"n_steps": 5},
        "lstm128": {"policy_kwargs": {"lstm_hidden_size": 128}},
        "lr3e-4": {"learning_rate": 3e-4},
        "mdqn-zoo": {**CONFIGS["zoo"], "munchausen": True, "_averages": [0.0005]},
        # On top of the 0.3.0 defaults, for flickering CartPole's cart-off-the-track failure (a skill whose cost comes
        # 100-300 steps later): a longer horizon, double Q against the overestimation, a decaying learning rate, and
        # 20-step windows that bridge more blanks.
        "0.3-g995": {**CONFIGS["defaults-0.3"], "gamma": 0.995},
        "0.3-dq": {**CONFIGS["defaults-0.3"], "double_q": True},
        "0.3-lin": {**CONFIGS["defaults-0.3"], "learning_rate": "lin_1e-3"},
        "0.3-seq20": {**CONFIGS["defaults-0.3"], "sequence_length": 20},
        # Double Q with what might give back CartPoleNoVel's speed of learning: 3-step returns, 20-step windows.
        "0.3-dq-n3": {**CONFIGS["defaults-0.3"], "double_q": True, "n_steps": 3},
        "0.3-dq-seq20": {**CONFIGS["defaults-0.3"], "double_q": True, "sequence_length": 20},
        # Double Q raises the best evaluations but the greedy policy still swings: longer weight-average windows
        # (the library's 0.0005 is the run's own curve), evaluated beside it in the same run.
        "0.3-dq-averages": {**CONFIGS["defaults-0.3"], "double_q": True, "_averages": [0.002, 0.0002, 0.0001]},
        # The peaks are reached but not held, with greedy values past their bound (1 / (1 - γ) = 100): layer
        # normalisation of the LSTM output before the head (Gallici et al. 2024: it keeps TD learning stable), alone
        # and with double Q; and a slower target (copied every 4 phases instead of every phase).
        "0.3-ln": {**CONFIGS["defaults-0.3"], "policy_kwargs": {"layer_norm": True}},
        "0.3-dq-ln": {**CONFIGS["defaults-0.3"], "double_q": True, "policy_kwargs": {"layer_norm": True}},
        "0.3-t1024": {**CONFIGS["defaults-0.3"], "target_update_interval": 1024},
        # The best evaluations are high and the final ones a lottery: what is missing is holding a good policy. A
        # larger share of recent data (a 10k buffer instead of one that keeps every step of a 50k run), more varied
        # data (ε to 0.05), fewer and larger batches for the same windows per phase, lr 5e-4, and R2D2's stored state
        # with a 10-step burn-in (the acting state, which has the cart's drift, starts each window).
        "0.3-buf10k": {**CONFIGS["defaults-0.3"], "buffer_size": 10_000},
        "0.3-eps05": {**CONFIGS["defaults-0.3"], "exploration_final_eps": 0.05},
        "0.3-gs64-b128": {**CONFIGS["defaults-0.3"], "gradient_steps": 64, "batch_size": 128},
        "0.3-lr5e-4": {**CONFIGS["defaults-0.3"], "learning_rate": 5e-4},
        "0.3-ss-bi10": {**CONFIGS["defaults-0.3"], "stored_state": True, "burn_in": 10},
        # Stored state with a burn-in held flickering CartPole (2 seeds) at 1.3-1.7x the time: is the burn-in needed?
        "0.3-ss": {**CONFIGS["defaults-0.3"], "stored_state": True},
        "0.3-ss-bi5": {**CONFIGS["defaults-0.3"], "stored_state": True, "burn_in": 5},
        # On the stored-state default (0.3-ss), for CartPoleNoVel's slower climb to 500: 3-step returns.
        "0.3-ss-n3": {**CONFIGS["defaults-0.3"], "stored_state": True, "n_steps": 3},
        # ... or is it the burn-in alone (every trained step has 10 steps of context, from a zero state)?
        "0.3-bi10": {**CONFIGS["defaults-0.3"], "burn_in": 10},
        # Value rescaling was chosen under the 0.2.0 schedule, whose values never reached their bound; under the phase
        # schedule they do, and h compresses them there (h'(Q) ≈ 1 / (2√Q): the 13 return units between a pole that
        # falls in 200 steps and one that never falls shrink to about 0.7), where the cart-centring gaps lie.
        "0.3-noresc": {**CONFIGS["defaults-0.3"], "value_rescaling": False},
        "0.3-noresc-mse": {**CONFIGS["defaults-0.3"], "value_rescaling": False, "loss": "mse"},
        # Today's class defaults (every setting that 0.2.0's differ in, as the suite reads them from ADRQN's signature):
        # on the fully observed CartPole-v1 beside CartPoleNoVel-v1, how much of CartPoleNoVel's slow climb to 500 is
        # the memory's.
        "today": {name: algo_settings("adrqn")["defaults"][name] for name in DEFAULTS_0_2},
        "dqn-zoo": {"_algo": "dqn", "_zoo_entry": list(ZOO_DQN_ENTRY)},
        "dqn-zoo-64": {"_algo": "dqn", "_zoo_entry": list(ZOO_DQN_ENTRY), "policy_kwargs": {"net_arch": [64]}},
        # A hand-made memory for flickering CartPole: a blank frame is replaced by the last frame seen (a memoryless
        # DQN on top of it; the ceiling of "hold the last observation", without learning any memory).
        "dqn-zoo-64-hold": {
            "_algo": "dqn",
            "_zoo_entry": list(ZOO_DQN_ENTRY),
            "policy_kwargs": {"net_arch": [64]},
            "_hold_last": True,
        },
    }
)
# On today's defaults, for CartPoleNoVel's late first 500 (the hidden velocities are differences of positions a few
# hundredths apart, on raw inputs): the observations normalised by their running mean and std, as the RL Zoo's tuned
# RecurrentPPO entry for CartPoleNoVel does; and a wider LSTM.
CONFIGS.update(
    {
        "today-vecnormalize": {**CONFIGS["today"], "_vecnormalize": True},
        "today-lstm128": {**CONFIGS["today"], "policy_kwargs": {"lstm_hidden_size": 128}},
        # The greedy policy is a weight average over about 1/τ = 2000 steps, so it lags the online network: evaluated
        # beside it in the same run, faster averages (τ = 0.002, 0.001) and the online network itself (τ = 1).
        "today-averages": {**CONFIGS["today"], "_averages": [1.0, 0.002, 0.001]},
        # Value rescaling compresses the values near 100 where the cart-centring gaps lie (see "0.3-noresc").
        "today-noresc": {**CONFIGS["today"], "value_rescaling": False},
        # Each target copy is one step of value iteration: after k copies of the 3-step target the values see about
        # 3k steps ahead, so with one copy per 256-step phase a 200-step horizon (where the cart drifts off the
        # track) needs some 17k env steps. Phases of 64 steps with a quarter of the updates each (the same replay
        # ratio) copy the target four times as often.
        "today-phase64": {**CONFIGS["today"], "train_freq": 64, "gradient_steps": 32, "target_update_interval": 64},
    }
)


def make_run_env(env_id: str, spec: dict[str, Any]) -> Any:
    """One env as a run of ``spec`` sees it: the blank flag if asked, the previous action unless SB3 DQN runs."""
    import sb3_adrqn  # noqa: F401  (registers the ids)
    from sb3_adrqn.wrappers import PrevActionWrapper

    env = gym.make(env_id)
    if spec.get("_blank_flag"):
        env = BlankFlag(env)
    if spec.get("_hold_last"):
        env = HoldLastFrame(env)
    return env if spec.get("_algo") == "dqn" else PrevActionWrapper(env)


class BlankFlag(gym.ObservationWrapper):
    """``"_blank_flag"``: the observation with a last feature, 1.0 where every value of it is zero (a blank frame)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        low, high = env.observation_space.low, env.observation_space.high
        self.observation_space = spaces.Box(np.append(low, 0).astype(np.float32), np.append(high, 1).astype(np.float32))

    def observation(self, obs: np.ndarray) -> np.ndarray:
        return np.append(obs, float(not np.any(obs))).astype(np.float32)


class HoldLastFrame(gym.ObservationWrapper):
    """``"_hold_last"``: a blank observation (all zeros) is replaced by the last one that was not (zeros before any)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._last = np.zeros(env.observation_space.shape, dtype=np.float32)

    def reset(self, **kwargs: Any) -> Any:
        self._last = np.zeros_like(self._last)
        return super().reset(**kwargs)

    def observation(self, obs: np.ndarray) -> np.ndarray:
        if np.any(obs):
            self._last = np.asarray(obs, dtype=np.float32)
        return self._last.copy()


def greedy_returns(
    model: Any,
    env_id: str,
    seed: int,
    episodes: int,
    spec: Any = None,
    normalize: Any = None,
    record: list[Any] | None = None,
    ends: list[str] | None = None,
) -> list[float]:
    """
    ``episodes`` greedy episodes, the ``i``-th on a fresh reset with seed ``seed + i``, the LSTM state carried (a run
    of ``spec``'s env; ``normalize``: a ``VecNormalize`` whose statistics normalise the observations). ``record``: a
    list that gets the (normalised) observations of the first episode, one per step. ``ends``: a list that gets how
    each episode ended (:func:`episode_end`).
    """
    env = make_run_env(env_id, spec or {})
    recurrent = (spec or {}).get("_algo") != "dqn"
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        state, start, done, total = None, np.ones(1, dtype=bool), False, 0.0
        while not done:
            batch = {k: np.asarray(v)[None] for k, v in obs.items()} if isinstance(obs, dict) else np.asarray(obs)[None]
            if normalize is not None:
                batch = normalize.normalize_obs(batch)
            if record is not None and episode == 0:
                record.append(batch)
            if recurrent:
                action, state = model.predict(batch, state, start, deterministic=True)
            else:
                action, _ = model.predict(batch, deterministic=True)
            start = np.zeros(1, dtype=bool)
            obs, reward, terminated, truncated, _ = env.step(int(action[0]))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        if ends is not None:
            ends.append(episode_end(env, truncated))
    return returns


def episode_end(env: gym.Env, truncated: bool) -> str:
    """
    How an episode ended: ``"limit"`` (time limit), and on CartPole's tasks ``"position"`` (the cart left the track,
    ``|x| > 2.4``) or ``"angle"`` (the pole fell); ``"terminal"`` otherwise.
    """
    if truncated:
        return "limit"
    core = env.unwrapped
    if hasattr(core, "x_threshold") and getattr(core, "state", None) is not None:
        return "position" if abs(float(core.state[0])) > core.x_threshold else "angle"
    return "terminal"


def probe_q_values(model: Any, probe: list[Any]) -> np.ndarray:
    """
    The online network's Q-values ``[T, n_actions]`` (unrescaled: in return units) along a recorded episode, from a
    zero state at its first step and carried along it, as acting carries it (one sequence pass, no gradient).
    """
    import torch as th

    first = probe[0]
    if isinstance(first, dict):
        obs: Any = {k: th.as_tensor(np.concatenate([p[k] for p in probe]), dtype=th.float32)[None] for k in first}
    else:
        obs = th.as_tensor(np.concatenate(probe), dtype=th.float32)[None]
    with th.no_grad():
        q = model._unrescale(model.q_net.q_values_sequence(obs))
    return q[0].cpu().numpy()


def policy_change(model: Any, probe: list[Any], before: np.ndarray) -> dict[str, float]:
    """
    How much the greedy policy moved since ``before`` (the Q-values of ``probe`` at the previous evaluation):
    ``churn``, the fraction of the probe's steps whose greedy action changed, and ``gap``, the median action gap
    ``max_a Q - second best`` now, in return units, beside ``q``, the median greedy value.
    """
    now = probe_q_values(model, probe)
    top2 = np.sort(now, axis=1)[:, -2:]
    return dict(
        churn=float(np.mean(now.argmax(axis=1) != before.argmax(axis=1))),
        gap=float(np.median(top2[:, 1] - top2[:, 0])),
        q=float(np.median(top2[:, 1])),
    )


def run_one(env_id: str, seed: int, name: str, kwargs: dict[str, Any], timesteps: int, eval_freq: int, episodes: int):
    """One run: train with the candidate's settings, greedy evaluations along the way; returns the row."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.utils import polyak_update
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_adrqn import ADRQN

    recurrent = kwargs.get("_algo") != "dqn"  # ADRQN (the candidates) or SB3's DQN (the references)
    settings = {k: v for k, v in kwargs.items() if not k.startswith("_")}
    if recurrent:  # candidates on top of the 0.2.0 class defaults (the sweep's baseline)
        settings = {**DEFAULTS_0_2, **settings}
    if "_zoo_entry" in kwargs:  # an RL Zoo entry, read from rl_zoo3's files; the candidate's own keys win
        zoo, _, _ = zoo_hyperparams(tuple(kwargs["_zoo_entry"]))
        zoo.pop("policy")
        settings = {**zoo, **settings}
    if isinstance(settings.get("learning_rate"), str):
        settings["learning_rate"] = zoo_schedule(settings["learning_rate"])
    env: Any = make_vec_env(lambda: make_run_env(env_id, kwargs), n_envs=1, seed=seed)
    normalize = None
    if kwargs.get("_vecnormalize"):
        keys = ["obs"] if recurrent else None
        env = normalize = VecNormalize(env, norm_obs_keys=keys, norm_reward=False)
    if not recurrent:
        model: Any = DQN("MlpPolicy", env, seed=seed, device="cpu", **settings)
    else:
        model = ADRQN("MlpLstmPolicy", env, seed=seed, device="cpu", **settings)
    curve: list[float] = []
    eval_seconds = [0.0]
    probe: list[Any] = []  # the last evaluation's first episode and the Q-values it had then
    changes: list[dict[str, float]] = []
    ends: list[dict[str, int]] = []  # per evaluation: how many of its episodes ended how
    # "_averages": Polyak averages of the online network's weights, one per rate, evaluated beside it (they do not
    # act in training, and their evaluations draw no training randomness: the run itself is unchanged).
    averages = {float(tau): copy.deepcopy(model.q_net) for tau in kwargs.get("_averages", ())}
    for net in averages.values():
        net.use_acting_cache = False  # polyak_update writes through .data, which version counters do not see
        if recurrent:  # the copies follow the policy's observation statistics (a deep copy would freeze its own)
            net.share_observation_normalizer(model.policy.observation_normalizer)
    average_curves: dict[str, list[float]] = {str(tau): [] for tau in averages}

    def averaged_return(net: Any) -> float:
        # Greedy actions come from the network that predict(deterministic=True) uses: the library's own average when
        # the run keeps one (average_tau > 0; its queued moves applied first, so that predict leaves ``net`` alone).
        attribute = "q_net_average" if getattr(model.policy, "q_net_average", None) is not None else "q_net"
        if attribute == "q_net_average":
            model.policy.sync_average()
        greedy = getattr(model.policy, attribute)
        setattr(model.policy, attribute, net)
        try:
            return float(np.mean(greedy_returns(model, env_id, 10_000 + seed, episodes, kwargs, normalize)))
        finally:
            setattr(model.policy, attribute, greedy)

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            for tau, net in averages.items():
                if self.num_timesteps > model.learning_starts:
                    polyak_update(model.q_net.parameters(), net.parameters(), tau)
                else:
                    net.load_state_dict(model.q_net.state_dict())
            if self.num_timesteps % eval_freq == 0:
                start = time.perf_counter()
                for tau, net in averages.items():
                    net.set_training_mode(False)
                    average_curves[str(tau)].append(averaged_return(net))
                record: list[Any] = []
                run_ends: list[str] = []
                returns = greedy_returns(self.model, env_id, 10_000 + seed, episodes, kwargs, normalize, record, run_ends)
                curve.append(float(np.mean(returns)))
                ends.append({end: run_ends.count(end) for end in sorted(set(run_ends))})
                if recurrent:
                    # The greedy policy's movement since the last evaluation, on the states the last one visited.
                    if probe:
                        changes.append(policy_change(model, probe[0], probe[1]))
                    probe[:] = [record, probe_q_values(model, record)]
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
        **({"average_curves": average_curves} if averages else {}),
        **({"policy_changes": changes} if changes else {}),
        episode_ends=ends,
        eval_freq=eval_freq,
    )


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: per candidate and task, means over seeds."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[(row["name"], row["env"])].append(row)
        for tau, averaged in row.get("average_curves", {}).items():  # a Polyak average's evaluations: a row of its own
            curve = {"curve": averaged, "final": averaged[-1], "best": max(averaged), "last3": float(np.mean(averaged[-3:]))}
            groups[(f"{row['name']}, Polyak average τ = {tau}", row["env"])].append({**row, **curve})
    lines = [
        "| candidate | task | seeds | final | last 3 evals | best | largest fall | first eval at 500: by 30k, median | wall s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (name, env), group in sorted(groups.items()):

        def mean(key: str, group: list[dict[str, Any]] = group) -> float:
            return float(np.mean([r[key] for r in group]))

        lines.append(
            f"| {name} | {env} | {len(group)} | {mean('final'):.0f} | {mean('last3'):.0f} | {mean('best'):.0f} | "
            f"{np.mean([largest_fall(r['curve']) for r in group]):.0f} | {first_at_max(group)} | {mean('wall'):.0f} |"
        )
    return "\n".join(lines)


def diagnosis_table(rows: list[dict[str, Any]]) -> str:
    """
    Markdown, for the rows that recorded them: along each candidate's learning curve (summed or averaged over seeds),
    how the greedy evaluation episodes ended (cart off the track / pole fallen / time limit), and along the previous
    evaluation's first episode the median greedy Q (return units), the median action gap and the policy churn.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        if row.get("episode_ends") and row.get("policy_changes"):
            groups[(row["name"], row["env"])].append(row)
    if not groups:
        return ""
    lines = []
    for (name, env), group in sorted(groups.items()):
        n_evals = min(len(r["curve"]) for r in group)
        freq = group[0].get("eval_freq")
        head = [f"eval {i + 1}" if freq is None else f"{(i + 1) * freq / 1000:g}k" for i in range(n_evals)]
        lines += [f"{name}, {env}, {len(group)} seed(s):", "", "| | " + " | ".join(head) + " |", "|---" * (n_evals + 1) + "|"]

        def cell(i: int, key: str, group: list[dict[str, Any]] = group) -> int:
            return sum(r["episode_ends"][i].get(key, 0) for r in group)

        lines.append(
            "| mean return | " + " | ".join(f"{np.mean([r['curve'][i] for r in group]):.0f}" for i in range(n_evals)) + " |"
        )
        for key, label in (("position", "cart off the track"), ("angle", "pole fallen"), ("limit", "time limit (500)")):
            lines.append(f"| ends: {label} | " + " | ".join(str(cell(i, key)) for i in range(n_evals)) + " |")
        for key, label, fmt in (
            ("q", "median greedy Q", "{:.0f}"),
            ("gap", "median action gap", "{:.2f}"),
            ("churn", "churn", "{:.2f}"),
        ):
            # policy_changes[i - 1] compares evaluation i with evaluation i - 1 (none for the first).
            values = ["—"] + [fmt.format(np.mean([r["policy_changes"][i - 1][key] for r in group])) for i in range(1, n_evals)]
            lines.append(f"| {label} | " + " | ".join(values) + " |")
        lines.append("")
    return "\n".join(lines)


def first_at_max(group: list[dict[str, Any]], by: int = 30_000, top: float = 500.0) -> str:
    """How many seeds' curves first reach ``top`` by ``by`` steps, and the median step of the first (``—``: never)."""
    firsts = []
    for row in group:
        freq = row.get("eval_freq") or 5_000  # rows written before eval_freq was recorded used the default
        firsts.append(next(((i + 1) * freq for i, score in enumerate(row["curve"]) if score >= top), None))
    reached = sorted(step for step in firsts if step is not None)
    # The median over all seeds, a seed that never reaches it counting as later than any that does.
    order = reached + [None] * (len(firsts) - len(reached))
    median = order[(len(order) - 1) // 2] if order else None
    median_text = "—" if median is None else f"{median / 1000:g}k"
    return f"{sum(step <= by for step in reached)}/{len(firsts)}, {median_text}"


def largest_fall(curve: list[float]) -> float:
    """The largest fall of a learning curve: an evaluation minus the lowest one after it, at most (0 if it never falls)."""
    values = np.asarray(curve, dtype=float)
    return float(np.max(np.maximum.accumulate(values) - values)) if values.size else 0.0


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
    print()
    print(diagnosis_table(rows))


if __name__ == "__main__":
    main()
