"""How much the greedy pushes of CartPoleNoVel move from one update phase to the next, against their action gaps.

Trains library-default ``ADRQN("MlpLstmPolicy", "CartPoleNoVel-v1", seed=s)`` with ``learn(--budget)`` (the suite's
budget and schedule; stopped at ``--stop``), one Ray task per seed (``suite.run_jobs``: local by default, ``--address``
for a cluster; a rerun skips finished seeds). At the end of every update phase from ``--start`` to ``--stop`` (every
256 steps, the defaults' ``train_freq``) it keeps a copy of the greedy network (the weight average that ``predict(...,
deterministic=True)`` acts with, its queued moves applied to the copy) and of the online network; nothing of the
training run is touched, so the run is the one a user gets. ``--hyperparams`` trains other settings instead (JSON
keywords on top of the defaults); the networks are still kept every 256 steps, so that schedules with shorter phases
(a ``train_freq`` that divides 256) compare with the defaults per 256 steps.

After training, the greedy network of the ``--reference`` phase plays ``--episodes`` greedy episodes (the ``i``-th
reset seeded ``--episode-seed + i``); every kept network then reads those same histories (the same observations and
previous actions, from a zero state at each episode's start: teacher-forced), so that each phase's Q-values are
compared on the same states. Per bin of the cart's distance from the centre ``|x|``: the median action gap
``|Q(left) − Q(right)|`` (return units), the median change of the signed gap from one phase to the next, and the
share of (state, phase) pairs whose greedy push flips from one phase to the next. Besides, each phase's greedy network
plays ``--play-episodes`` episodes of its own (the same reset seeds): how often a phase's policy reaches the 500-step
limit in all of them, and how often that changes from one phase to the next.

    python benchmarks/greedy_flips.py --output runs/flips --seeds 0 1 2 3 4 --start 15000 --stop 30000
    python benchmarks/greedy_flips.py --output runs/flips-fast --hyperparams '{"train_freq": 64, "gradient_steps": 32}'

Prints one table row per network (greedy average, online) with the means over seeds and their ranges, and writes each
seed's numbers to ``<output>/seed<s>.json``.
"""

from __future__ import annotations

import argparse
import copy
import inspect
import json
from pathlib import Path
from typing import Any

import numpy as np
from defaults_sweep import episode_end  # a sibling script, as when run: how a CartPole episode ended
from velocity_probe import POSITION_BINS, fmt  # the same bins of |x| as the probe's action gap

from sb3_adrqn import ADRQN, suite

ENV_ID = "CartPoleNoVel-v1"
NETS = ("greedy", "online")
#: How often the networks are kept: the defaults' phase length, ``train_freq`` (256 steps).
EVERY = int(inspect.signature(ADRQN).parameters["train_freq"].default)


def greedy_copy(policy: Any) -> Any:
    """
    A copy of the network that ``policy.predict(..., deterministic=True)`` acts with: the weight average with its
    queued moves applied (the policy's own :meth:`sync_average`, run on a copy of the policy, so that ``policy`` is
    left as it was), else the online network.
    """
    shadow = copy.deepcopy(policy)
    shadow.sync_average()
    return shadow.q_net_average if shadow.q_net_average is not None else shadow.q_net


def play(policy: Any, net: Any, episodes: int, seed: int, value_rescaling: bool) -> dict[str, Any]:
    """
    ``episodes`` greedy episodes of ``net`` (one of ``policy``'s networks, or a copy) on ``CartPoleNoVel-v1`` (with
    ``PrevActionWrapper`` when the policy takes the previous action), the ``i``-th reset seeded ``seed + i``: per
    episode the observations it saw (stacked per key), the cart positions, its Q-values (return units), its length and
    how it ended.
    """
    import gymnasium as gym
    import torch as th

    from sb3_adrqn.adrqn.adrqn import inverse_value_rescale
    from sb3_adrqn.wrappers import PrevActionWrapper

    played: dict[str, list[Any]] = {"observations": [], "positions": [], "q_values": [], "lengths": [], "ends": []}
    for i in range(episodes):
        env: gym.Env = gym.make(ENV_ID)
        if policy.action_input != "none":
            env = PrevActionWrapper(env)
        obs, _ = env.reset(seed=seed + i)
        states = net.initial_state(1)
        seen, positions, q_values = [], [], []
        start = th.ones(1)
        while True:
            seen.append(obs)
            positions.append(float(env.unwrapped.state[0]))
            batch = {key: value[None] for key, value in obs.items()} if isinstance(obs, dict) else obs[None]
            with th.no_grad():
                q, states = net(policy.obs_to_tensor(batch)[0], states, start)
            start = th.zeros(1)
            q = inverse_value_rescale(q) if value_rescaling else q
            q_values.append(q[0].numpy().astype(np.float64))
            obs, _, terminated, truncated, _ = env.step(int(q[0].argmax()))
            if terminated or truncated:
                played["ends"].append(episode_end(env, truncated=truncated))
                break
        env.close()
        if isinstance(seen[0], dict):
            played["observations"].append({key: np.stack([o[key] for o in seen]) for key in seen[0]})
        else:
            played["observations"].append(np.stack(seen))
        played["positions"].append(np.asarray(positions))
        played["q_values"].append(np.asarray(q_values))
        played["lengths"].append(len(seen))
    return played


def history_batch(policy: Any, observations: list[Any]) -> tuple[Any, list[int]]:
    """
    Recorded episodes as one batch of ``policy``'s observation tensors ``[n_episodes, T, ...]`` (shorter episodes
    padded at the end with their last observation) and the episodes' lengths: built once, read by every kept network.
    """
    lengths = [len(o[next(iter(o))]) if isinstance(o, dict) else len(o) for o in observations]
    longest = max(lengths)

    def padded(arr: np.ndarray) -> np.ndarray:
        return np.concatenate([arr, np.repeat(arr[-1:], longest - len(arr), axis=0)])

    if isinstance(observations[0], dict):
        batch: Any = {key: np.stack([padded(o[key]) for o in observations]) for key in observations[0]}
        flat = {key: value.reshape(-1, *value.shape[2:]) for key, value in batch.items()}
        tensors = policy.obs_to_tensor(flat)[0]
        return {key: value.reshape(len(lengths), longest, *value.shape[1:]) for key, value in tensors.items()}, lengths
    stacked = np.stack([padded(o) for o in observations])
    tensors = policy.obs_to_tensor(stacked.reshape(-1, *stacked.shape[2:]))[0]
    return tensors.reshape(len(lengths), longest, *tensors.shape[1:]), lengths


def teacher_forced_q(net: Any, batch: Any, lengths: list[int], value_rescaling: bool) -> np.ndarray:
    """
    ``net``'s Q-values (return units) along the recorded episodes of :func:`history_batch`, from a zero state at each
    one's start, in one ``nn.LSTM`` pass over all of them (the LSTM is causal, so the padding changes no real step):
    the real steps' ``[n_steps, n_actions]``, the episodes one after another.
    """
    import torch as th

    from sb3_adrqn.adrqn.adrqn import inverse_value_rescale

    with th.no_grad():
        q = net.q_values_sequence(batch)
        q = inverse_value_rescale(q) if value_rescaling else q
    q_np = q.numpy().astype(np.float64)
    return np.concatenate([q_np[i, :n] for i, n in enumerate(lengths)])


def phase_changes(q: np.ndarray, positions: np.ndarray) -> list[dict[str, float | None]]:
    """
    Per bin of :data:`POSITION_BINS` (``|x|``), from the Q-values ``[n_phases, n_states, 2]`` of consecutive phases on
    the same states: the median action gap ``|Q(left) − Q(right)|``, the median change of the signed gap from a phase
    to the next, and the share of (state, pair of phases) whose greedy push differs between the two.
    """
    gap = q[:, :, 0] - q[:, :, 1]  # [phases, states], signed
    distance = np.abs(positions)
    rows: list[dict[str, float | None]] = []
    for low, high in POSITION_BINS:
        where = (distance >= low) & (distance < high)
        if not where.any() or len(q) < 2:
            rows.append({"states": int(where.sum()), "gap": None, "change": None, "flips": None})
            continue
        g = gap[:, where]
        rows.append(
            {
                "states": int(where.sum()),
                "gap": float(np.median(np.abs(g))),
                "change": float(np.median(np.abs(np.diff(g, axis=0)))),
                "flips": float(np.mean(np.sign(g[1:]) != np.sign(g[:-1]))),
            }
        )
    return rows


def run_seed(
    seed: int,
    budget: int,
    start: int,
    stop: int,
    reference: int,
    episodes: int,
    play_episodes: int,
    episode_seed: int,
    hyperparams: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """
    Train the library defaults (with ``hyperparams`` on top) on CartPoleNoVel, keep the networks at the end of every
    :data:`EVERY` steps from ``start`` to ``stop`` (phase ends: the defaults' phase length, a multiple of any
    ``train_freq`` that divides it), compare them.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    kept: dict[int, dict[str, Any]] = {}

    class Keep(BaseCallback):
        def _on_step(self) -> bool:
            # Called after each env step and before the phase's update, which follows the phase's last step: the
            # networks kept at step k * EVERY are those after the update of the phase before.
            step = self.num_timesteps
            if start <= step <= stop and step % EVERY == 0:
                policy = self.model.policy
                kept[step] = {"greedy": greedy_copy(policy), "online": copy.deepcopy(policy.q_net)}
            return step < stop

    model = ADRQN("MlpLstmPolicy", ENV_ID, seed=seed, device="cpu", **(hyperparams or {}))
    if EVERY % model.train_freq.frequency:
        raise ValueError(f"train_freq={model.train_freq.frequency} does not divide {EVERY}: the kept steps are no phase ends")
    model.learn(budget, callback=Keep())
    steps = sorted(kept)
    if reference not in kept:
        raise ValueError(f"--reference {reference} is not a kept phase end (every {EVERY} steps)")
    policy, rescaled = model.policy, model.value_rescaling
    histories = play(policy, kept[reference]["greedy"], episodes, episode_seed, rescaled)
    positions = np.concatenate(histories["positions"])
    record: dict[str, Any] = {
        "seed": seed,
        "steps": steps,
        "reference": reference,
        "reference_lengths": histories["lengths"],
        "reference_ends": histories["ends"],
        "bins": [list(b) for b in POSITION_BINS],
    }
    batch, lengths = history_batch(policy, histories["observations"])
    for name in NETS:
        q = np.stack([teacher_forced_q(kept[s][name], batch, lengths, rescaled) for s in steps])
        record[name] = phase_changes(q, positions)
    own = [play(policy, kept[s]["greedy"], play_episodes, episode_seed, rescaled) for s in steps]
    record["own_lengths"] = [p["lengths"] for p in own]
    record["own_ends"] = [p["ends"] for p in own]
    return record


def own_play_summary(record: dict[str, Any]) -> tuple[float, int]:
    """The share of phases whose greedy policy reached the limit in all its own episodes, and how often that changed
    from one phase to the next."""
    solved = np.array([all(n >= 500 for n in lengths) for lengths in record["own_lengths"]])
    return float(solved.mean()), int(np.sum(solved[1:] != solved[:-1]))


def table(records: list[dict[str, Any]]) -> str:
    """One row per network: per bin of ``|x|`` the median gap, the median change per phase and the flip share."""
    bins = " / ".join(f"{low:g}–{high:g}" for low, high in POSITION_BINS)
    lines = [
        f"| network | states per seed, \\|x\\| {bins} | median action gap | median change of the gap per phase "
        "| greedy push flipped per phase |",
        "|---|---|---|---|---|",
    ]
    for name in NETS:
        cells = [" / ".join(fmt([r[name][k]["states"] for r in records], 0) for k in range(len(POSITION_BINS)))]
        for key, digits in (("gap", 2), ("change", 2), ("flips", 3)):
            cells.append(" / ".join(fmt([r[name][k][key] for r in records], digits) for k in range(len(POSITION_BINS))))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    shares = [own_play_summary(r) for r in records]
    lines += [
        "",
        "| seed | phases kept | reference episodes: lengths | phases whose greedy policy reached 500 in all its own "
        "episodes | changes of that between consecutive phases |",
        "|---|---|---|---|---|",
    ]
    for record, (share, changes) in zip(records, shares, strict=True):
        lines.append(
            f"| {record['seed']} | {len(record['steps'])} | {fmt(record['reference_lengths'], 0)} | {share:.2f} | {changes} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", type=Path, required=True, help="folder of the per-seed records")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--budget", type=int, default=50_000, help="learn()'s total_timesteps (the suite's schedule)")
    parser.add_argument("--start", type=int, default=15_000, help="first step whose phase networks are kept")
    parser.add_argument("--stop", type=int, default=30_000, help="last step kept; training stops there")
    parser.add_argument(
        "--reference", type=int, help="the phase end whose greedy episodes all phases read (default: the middle)"
    )
    parser.add_argument("--episodes", type=int, default=10, help="greedy episodes of the reference phase")
    parser.add_argument("--play-episodes", type=int, default=2, help="greedy episodes each phase plays itself")
    parser.add_argument("--episode-seed", type=int, default=suite.EVAL_SEED, help="the first episode's reset seed")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--address", help="Ray cluster address (default: a local Ray)")
    parser.add_argument(
        "--hyperparams",
        type=json.loads,
        help="JSON of ADRQN keywords on top of the defaults, e.g. a faster schedule (its train_freq must divide "
        f"{EVERY}); default: the library defaults",
    )
    args = parser.parse_args()
    if args.hyperparams is not None and not isinstance(args.hyperparams, dict):
        parser.error(f"--hyperparams must be a JSON object, got {args.hyperparams!r}")
    if not 0 < args.start < args.stop <= args.budget:
        parser.error(f"need 0 < --start < --stop <= --budget, got {args.start}, {args.stop}, {args.budget}")
    if args.stop - args.start < EVERY:
        parser.error(f"--start to --stop must hold two phase ends (every {EVERY} steps)")
    if args.reference is None:
        middle = (args.start + args.stop) // 2
        args.reference = max(EVERY * ((middle + EVERY - 1) // EVERY), EVERY)
    if not (args.start <= args.reference <= args.stop and args.reference % EVERY == 0):
        parser.error(f"--reference must be a multiple of {EVERY} in --start..--stop, got {args.reference}")
    if args.episodes < 1 or args.play_episodes < 1:
        parser.error("--episodes and --play-episodes must be at least 1")
    jobs = []
    for seed in args.seeds:
        kwargs: dict[str, Any] = dict(
            seed=seed,
            budget=args.budget,
            start=args.start,
            stop=args.stop,
            reference=args.reference,
            episodes=args.episodes,
            play_episodes=args.play_episodes,
            episode_seed=args.episode_seed,
        )
        if args.hyperparams:  # only then: the done files of the defaults' runs keep their config
            kwargs["hyperparams"] = args.hyperparams
        jobs.append(suite.Job(run_seed, kwargs, args.output / f"seed{seed}.json", kwargs, f"seed{seed}"))
    report = suite.run_jobs(jobs, workers=args.workers, address=args.address)
    print(table([r for r in report.results if r is not None]))


if __name__ == "__main__":
    main()
