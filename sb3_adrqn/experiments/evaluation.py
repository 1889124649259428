"""Testing a trained model (the paper's §4.3 protocol) and sweeping the observation probability (Figures 4–5)."""

import json
from pathlib import Path
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from sb3_adrqn.adrqn import ADRQN
from sb3_adrqn.checks import (
    UsageError,
    check_env_id,
    check_model_file,
    check_positive_int,
    check_probability,
)
from sb3_adrqn.envs import make_env
from sb3_adrqn.experiments.reports import _plot_generalize
from sb3_adrqn.wrappers import PREV_REWARD_KEY


def load_model(model_path: str | Path, device: str = "auto") -> ADRQN:
    """Load any of the three variants (the variant is stored in the policy keywords)."""
    path = check_model_file(model_path)
    try:
        return ADRQN.load(path, device=device)
    except ValueError as exc:
        raise UsageError(f"cannot load {path} as a model: {exc}") from exc


def run_metadata(model_path: str | Path) -> dict[str, Any]:
    """The ``results.json`` that ``train`` wrote beside a model (algorithm, env, training flicker), or ``{}``."""
    path = Path(model_path).parent / "results.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def uses_prev_reward(model: ADRQN) -> bool:
    """Whether ``model`` was trained with the previous reward in its observations."""
    return isinstance(model.observation_space, spaces.Dict) and PREV_REWARD_KEY in model.observation_space.spaces


def _check_model_env(model: ADRQN, venv: VecEnv, env: str, flicker: float, source: str) -> VecEnv:
    """``venv`` as the model sees it (image channels first), or a :class:`UsageError` if the spaces differ."""
    from stable_baselines3.common.utils import check_for_correct_spaces

    wrapped = model._wrap_env(venv, verbose=0)
    try:
        check_for_correct_spaces(wrapped, model.observation_space, model.action_space)
    except ValueError:
        venv.close()
        raise UsageError(
            f"{source} was trained on observations {model.observation_space} and actions {model.action_space}, but "
            f"{env} (flicker {flicker:g}) gives {wrapped.observation_space} and {wrapped.action_space}: pass the --env the "
            "model was trained on"
        ) from None
    return wrapped


def evaluate(
    model_path: str | Path | ADRQN,
    env: str = "CartPole-v1",
    flicker: float = 0.5,
    episodes: int = 50,
    epsilon: float = 0.0,
    seed: int = 0,
    device: str = "auto",
) -> dict[str, Any]:
    """
    The paper's test protocol: ``episodes`` episodes with ε-greedy actions (ε = 0 in the paper), unclipped game
    scores (Monitor), mean ± std. Reproducible for a fixed ``seed``.

    :return: ``{"mean_reward", "std_reward", "episode_rewards", "episode_lengths", ...}``
    """
    epsilon = check_probability("epsilon", epsilon)
    flicker = check_probability("flicker", flicker)
    episodes = check_positive_int("episodes", episodes)
    seed = check_positive_int("seed", seed, minimum=0)
    check_env_id(env)
    model = model_path if isinstance(model_path, ADRQN) else load_model(model_path, device)
    uses_action = model.policy.action_input != "none"
    venv = make_env(
        env, n_envs=1, flicker=flicker, seed=seed, prev_action=uses_action, training=False, prev_reward=uses_prev_reward(model)
    )
    venv = _check_model_env(model, venv, env, flicker, "the model" if isinstance(model_path, ADRQN) else str(model_path))
    np.random.seed(seed)
    saved_rate = model.exploration_rate
    model.exploration_rate = epsilon
    try:
        # return_episode_rewards=True: the per-episode lists (not the mean and std).
        rewards, lengths = cast(
            tuple[list[float], list[int]],
            evaluate_policy(model, venv, n_eval_episodes=episodes, deterministic=epsilon == 0.0, return_episode_rewards=True),
        )
    finally:
        model.exploration_rate = saved_rate
        venv.close()
    return dict(
        model=str(model_path) if not isinstance(model_path, ADRQN) else None,
        env=env,
        flicker=flicker,
        episodes=episodes,
        epsilon=epsilon,
        seed=seed,
        mean_reward=float(np.mean(rewards)),
        std_reward=float(np.std(rewards)),
        episode_rewards=[float(r) for r in rewards],
        episode_lengths=[int(n) for n in lengths],
    )


def parse_grid(spec: str) -> list[float]:
    """``"0:1:0.1"`` → ``[0.0, 0.1, ..., 1.0]`` (inclusive); ``"0.2,0.5"`` → ``[0.2, 0.5]``."""
    usage = f"observation probabilities must be start:stop:step or a comma list of numbers in [0, 1], got {spec!r}"
    try:
        if ":" in spec:
            start, stop, step = (float(x) for x in spec.split(":"))
            if not step > 0:
                raise UsageError(f"the grid step must be > 0, got {spec!r}")
            values = np.round(np.arange(start, stop + step / 2, step), 10)
        else:
            values = np.array([float(x) for x in spec.split(",")])
    except UsageError:
        raise
    except ValueError:
        raise UsageError(usage) from None
    if values.size == 0 or np.any(np.isnan(values)) or np.any(values < 0) or np.any(values > 1):
        raise UsageError(f"observation probabilities must lie in [0, 1], got {spec!r}")
    return [float(v) for v in values]


def generalize(
    model_path: str | Path,
    env: str = "CartPole-v1",
    probs: list[float] | str = "0:1:0.1",
    episodes: int = 10,
    seed: int = 0,
    output: str | Path | None = None,
    device: str = "auto",
) -> list[dict[str, Any]]:
    """
    Paper Figures 4–5: test one model at each *observation* probability ``p`` (frames shown with probability ``p``,
    i.e. ``flicker_prob = 1 - p``), writing ``generalize.csv`` and ``generalize.png`` into ``output``.
    """
    grid = parse_grid(probs) if isinstance(probs, str) else [check_probability("observation probability", p) for p in probs]
    episodes = check_positive_int("episodes", episodes)
    check_env_id(env)
    model = load_model(model_path, device)
    rows = []
    for p in grid:
        res = evaluate(model, env=env, flicker=round(1.0 - p, 10), episodes=episodes, seed=seed, device=device)
        rows.append(dict(observation_prob=p, mean_reward=res["mean_reward"], std_reward=res["std_reward"]))
    out = Path(output) if output is not None else Path(model_path).parent
    out.mkdir(parents=True, exist_ok=True)
    lines = ["observation_prob,mean_reward,std_reward"] + [
        f"{r['observation_prob']:g},{r['mean_reward']:.6g},{r['std_reward']:.6g}" for r in rows
    ]
    (out / "generalize.csv").write_text("\n".join(lines) + "\n")
    meta = run_metadata(model_path)
    algo = str(meta.get("algo") or type(model).__name__).upper()
    trained = f"trained at flicker {meta['flicker']:g}" if "flicker" in meta else "training flicker unknown"
    title = f"{algo} on {env} ({trained})\ntest score by observation probability"
    _plot_generalize(rows, out / "generalize.png", title, episodes)
    return rows
