"""The paper's experiment protocol as functions behind the CLI: build the POMDP env for an id, train with periodic
evaluation and checkpoints (resumable), test a model (paper §4.3), sweep the observation probability (Figures
4–5), and compare runs (Figures 2–3, Tables 2–3)."""

import json
import re
import shutil
import time
import warnings
import zipfile
from pathlib import Path
from typing import Any, TypedDict, cast

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecEnv, VecTransposeImage

from sb3_adrqn.adrqn import ADRQN, DDRQN, DRQN
from sb3_adrqn.checks import (
    UsageError,
    check_env_id,
    check_hyperparams,
    check_model_file,
    check_positive_int,
    check_probability,
    check_resume_hyperparams,
)
from sb3_adrqn.common import buffer_file, env_state
from sb3_adrqn.common.atomic import write_text_atomic
from sb3_adrqn.envs import make_flicker_atari_env, make_flicker_env, pomdp_wrapper
from sb3_adrqn.registration import register_envs
from sb3_adrqn.wrappers import PREV_REWARD_KEY, BinaryToImage

ALGOS: dict[str, type[ADRQN]] = {"adrqn": ADRQN, "drqn": DRQN, "ddrqn": DDRQN}

#: Defaults for vector observations (the embedded flickering-CartPole job), chosen on a 2-core CPU: the class
#: defaults, spelled out (docs/adrqn.md, "Parameters").
VECTOR_DEFAULTS: dict[str, Any] = dict(
    learning_rate=1e-3,
    buffer_size=50_000,
    learning_starts=1_000,
    batch_size=32,
    train_freq=4,
    gradient_steps=1,
    target_update_interval=500,
    exploration_fraction=0.2,
    exploration_final_eps=0.02,
    policy_kwargs=dict(lstm_hidden_size=64, action_embedding_dim=16),
)
#: Defaults for MinAtar (10×10 frames): one 3×3 convolution, a 128-unit LSTM.
MINATAR_DEFAULTS: dict[str, Any] = dict(
    learning_rate=3e-4,
    buffer_size=100_000,
    learning_starts=5_000,
    batch_size=32,
    train_freq=4,
    gradient_steps=1,
    target_update_interval=1_000,
    exploration_fraction=0.2,
    exploration_final_eps=0.02,
    policy_kwargs=dict(
        features_extractor_kwargs=dict(conv_layers=[(16, 3, 1)]), lstm_hidden_size=128, action_embedding_dim=32
    ),
)
#: Defaults for Atari: the paper's network; SB3-DQN-Atari-like schedule (see paper_hyperparameters for the paper's).
ATARI_DEFAULTS: dict[str, Any] = dict(
    learning_rate=1e-4,
    buffer_size=400_000,
    learning_starts=50_000,
    batch_size=32,
    train_freq=4,
    gradient_steps=1,
    target_update_interval=10_000,
    exploration_fraction=0.1,
    exploration_final_eps=0.1,
    policy_kwargs=dict(lstm_hidden_size=512, action_embedding_dim=512),
)


def env_kind(env_id: str) -> str:
    """``"atari"``, ``"minatar"`` or ``"vector"``."""
    register_envs()
    if env_id.startswith("MinAtar/"):
        return "minatar"
    if "NoFrameskip" in env_id or env_id.startswith("ALE/"):
        return "atari"
    return "vector"


class _EnvKwargs(TypedDict):
    """The keywords of :func:`make_env` that ``train`` passes to every env it makes of a run."""

    n_envs: int
    flicker: float
    seed: int
    prev_action: bool
    prev_reward: bool


def make_env(
    env_id: str,
    n_envs: int = 1,
    flicker: float = 0.5,
    seed: int | None = None,
    prev_action: bool = True,
    training: bool = True,
    prev_reward: bool = False,
    **vec_env_kwargs: Any,
) -> VecEnv:
    """The flickering POMDP for ``env_id``: Atari through the paper's pipeline (rewards clipped only when
    ``training``), MinAtar through ``BinaryToImage``, anything else through the flicker wrapper alone.
    ``prev_reward`` adds the previous reward beside the previous action."""
    kind = env_kind(env_id)
    if kind == "atari":
        return make_flicker_atari_env(
            env_id,
            n_envs=n_envs,
            flicker_prob=flicker,
            seed=seed,
            prev_action=prev_action,
            clip_reward=training,
            prev_reward=prev_reward,
            **vec_env_kwargs,
        )
    if kind == "minatar":
        from stable_baselines3.common.env_util import make_vec_env

        inner = pomdp_wrapper(flicker, prev_action, prev_reward=prev_reward)
        return make_vec_env(
            env_id, n_envs=n_envs, seed=seed, wrapper_class=lambda e: inner(BinaryToImage(e)), **vec_env_kwargs
        )
    return make_flicker_env(
        env_id,
        n_envs=n_envs,
        flicker_prob=flicker,
        seed=seed,
        prev_action=prev_action,
        prev_reward=prev_reward,
        **vec_env_kwargs,
    )


def uses_prev_reward(model: ADRQN) -> bool:
    """Whether ``model`` was trained with the previous reward in its observations."""
    return isinstance(model.observation_space, spaces.Dict) and PREV_REWARD_KEY in model.observation_space.spaces


def default_hyperparams(env_id: str) -> tuple[str, dict[str, Any]]:
    """The policy alias and the hyperparameters ``train`` uses for ``env_id`` before any override."""
    kind = env_kind(env_id)
    if kind == "atari":
        return "CnnLstmPolicy", dict(ATARI_DEFAULTS)
    if kind == "minatar":
        return "CnnLstmPolicy", dict(MINATAR_DEFAULTS)
    return "MlpLstmPolicy", dict(VECTOR_DEFAULTS)


def run_name(algo: str, env_id: str, flicker: float, seed: int) -> str:
    return f"{algo}_{env_id.replace('/', '-')}_flicker{flicker:g}_seed{seed}"


def _check_model_zip(path: Path) -> None:
    """Raise when a model ``.zip`` is not complete: not a zip, a member failing its CRC, no ``data`` or policy."""
    with zipfile.ZipFile(path) as archive:
        damaged = archive.testzip()
        if damaged is not None:
            raise ValueError(f"its member {damaged} fails its CRC check")
        missing = [name for name in ("data", "policy.pth") if name not in archive.namelist()]
        if missing:
            raise ValueError(f"it has no {', '.join(missing)}")
        json.loads(archive.read("data"))


def latest_checkpoint(run_dir: Path) -> tuple[Path, Path | None] | None:
    """
    The newest ``checkpoints/model_<N>_steps.zip`` of a run that verifies, with its replay buffer: the zip must open
    (every member passing its CRC check) and its ``model_replay_buffer_<N>_steps.pkl`` must verify (checksum, see
    :func:`~sb3_adrqn.common.buffer_file.verify_file`). Damaged checkpoints, and those whose buffer is missing or
    damaged, are skipped with a warning naming each. When no checkpoint has a good buffer, the newest good zip is
    returned without one (``(zip, None)``), with a warning that the run continues without its replay buffer.

    :param run_dir: The run folder.
    :return: ``(model zip, replay buffer or None)``, or ``None`` when no checkpoint verifies.
    """
    found = []
    for path in (run_dir / "checkpoints").glob("model_*_steps.zip"):
        match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if match:
            found.append((int(match.group(1)), path))
    model_only = None
    for steps, path in sorted(found, reverse=True):
        try:
            _check_model_zip(path)
        except (OSError, ValueError, EOFError, KeyError, RuntimeError, NotImplementedError, zipfile.BadZipFile) as exc:
            warnings.warn(f"skipping the checkpoint {path}: it is damaged or incomplete ({exc})", stacklevel=2)
            continue
        buffer = run_dir / "checkpoints" / f"model_replay_buffer_{steps}_steps.pkl"
        if not buffer.exists():
            warnings.warn(
                f"skipping the checkpoint {path}: its replay buffer {buffer.name} is missing (the run stopped "
                "while saving it?)",
                stacklevel=2,
            )
        else:
            try:
                buffer_file.verify_file(buffer)
                return path, buffer
            except (OSError, ValueError) as exc:
                warnings.warn(f"skipping the checkpoint {path}: its replay buffer is damaged ({exc})", stacklevel=2)
        model_only = model_only or path
    if model_only is not None:
        warnings.warn(
            f"no checkpoint of {run_dir} has a replay buffer that verifies: continuing from {model_only} WITHOUT a "
            "replay buffer (learning waits until the new one holds learning_starts transitions again; the run will "
            "not match an uninterrupted one)",
            stacklevel=2,
        )
        return model_only, None
    return None


class SeededEvalCallback(EvalCallback):
    """
    SB3's ``EvalCallback`` with the eval env re-seeded before each evaluation: every evaluation plays the same
    episodes (less noise between the points of a curve), and a resumed run evaluates exactly like an uninterrupted one.

    :param eval_seed: Seed given to the eval env before each evaluation.
    :param args: The arguments of ``EvalCallback``.
    :param kwargs: The keyword arguments of ``EvalCallback``.
    """

    def __init__(self, eval_seed: int, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.eval_seed = eval_seed

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.eval_env.seed(self.eval_seed)
        return super()._on_step()


def _monitor_episode_counts(resume_state: dict[str, Any] | None) -> list[int] | None:
    """How many episodes each env's Monitor had finished in a checkpoint's env snapshot (``None`` without one)."""
    if not resume_state or "env" not in resume_state:
        return None
    if "monitor_episodes" in resume_state:  # counted when saved (the Monitors' episode lists are not saved)
        counts = resume_state["monitor_episodes"]
        return None if any(count is None for count in counts) else [int(count) for count in counts]
    counts = []  # checkpoints of sb3-adrqn 0.2 and before saved the lists
    for layers in resume_state["env"]["envs"]:
        monitor = [layer for layer in layers if layer["class"] == "Monitor" and "attributes" in layer]
        if len(monitor) != 1:
            return None
        counts.append(len(env_state.decode(monitor[0]["attributes"]["episode_returns"])))
    return counts


def _resume_monitor_logs(monitor_dir: Path, venv: VecEnv, episode_counts: list[int] | None, saved_at: float) -> None:
    """
    Prepare a resumed run's Monitor logs: drop the rows of episodes that ended after the checkpoint (the resumed run
    plays them again), and give each env's Monitor the ``t_start`` of its file, so that the appended rows keep one
    time axis. With the checkpoint's env snapshot the rows to keep are counted (``episode_counts``, one per env);
    otherwise they are those that ended by the checkpoint's wall-clock time ``saved_at``.
    """
    for rank in range(venv.num_envs):
        path = monitor_dir / f"{rank}.monitor.csv"
        lines = path.read_text().splitlines(keepends=True) if path.exists() else []
        if len(lines) < 2:  # no log of this env before the crash: its Monitor has just opened an empty file
            t_start = venv.env_method("get_wrapper_attr", "t_start", indices=[rank])[0]
            path.write_text("#" + json.dumps({"t_start": t_start, "env_id": None}) + "\nr,l,t\n")
            continue
        header, rows = lines[:2], lines[2:]
        t_start = float(json.loads(header[0][1:])["t_start"])
        if episode_counts is not None:
            if episode_counts[rank] > len(rows):
                warnings.warn(
                    f"{path} has {len(rows)} episodes, the checkpoint's env snapshot {episode_counts[rank]}: "
                    "the log was written by another run; it is kept as it is"
                )
            keep = rows[: episode_counts[rank]]
        else:
            column = header[1].strip().split(",").index("t")
            keep = [row for row in rows if t_start + float(row.split(",")[column]) <= saved_at]
        if len(keep) < len(rows):
            path.write_text("".join(header + keep))
        venv.env_method("set_wrapper_attr", "t_start", t_start, indices=[rank])


def _restore_evaluations(callback: EvalCallback, path: Path, num_timesteps: int) -> None:
    """Give a resumed run's ``EvalCallback`` the evaluations made up to the checkpoint, so none is lost."""
    if not path.exists():
        return
    data = np.load(path)
    keep = data["timesteps"] <= num_timesteps
    callback.evaluations_timesteps = [int(t) for t in data["timesteps"][keep]]
    callback.evaluations_results = [list(r) for r in data["results"][keep]]
    callback.evaluations_length = [list(n) for n in data["ep_lengths"][keep]]
    if "successes" in data:
        callback.evaluations_successes = [list(x) for x in data["successes"][keep]]
    if callback.evaluations_results:
        callback.best_mean_reward = float(max(np.mean(r) for r in callback.evaluations_results))
        callback.last_mean_reward = float(np.mean(callback.evaluations_results[-1]))


def check_algo(algo: str) -> type[ADRQN]:
    """The class of a variant name, or a :class:`UsageError` listing the names."""
    if algo not in ALGOS:
        raise UsageError(f"unknown algorithm {algo!r}: choose one of {', '.join(sorted(ALGOS))}")
    return ALGOS[algo]


def train(
    algo: str = "adrqn",
    env: str = "CartPole-v1",
    flicker: float = 0.5,
    timesteps: int = 50_000,
    seed: int = 0,
    n_envs: int = 1,
    eval_episodes: int = 20,
    output: str | Path = "runs",
    device: str = "auto",
    hyperparams: dict[str, Any] | None = None,
    progress_bar: bool = True,
    verbose: int = 0,
    eval_freq: int = 0,
    checkpoint_freq: int = 0,
    resume: bool = False,
    prev_reward: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """
    Train (TensorBoard logs, Monitor CSVs, optional periodic evaluation and checkpoints with the replay buffer),
    save ``model.zip``, then evaluate greedily on a separately seeded env.

    Every argument is checked, and the model is built, before the run folder is created or touched: a mistake raises
    a :class:`~sb3_adrqn.checks.UsageError` and leaves the disk as it was. A run folder that already holds a run is
    only continued (``resume``) or replaced (``overwrite``) when asked.

    :param eval_freq: Evaluate every ``eval_freq`` steps (``evaluations.npz``, ``best_model.zip``); 0 disables.
    :param checkpoint_freq: Save model and replay buffer every ``checkpoint_freq`` steps; 0 disables.
    :param resume: Continue from the newest checkpoint of the same run folder (model, replay buffer, step count,
        exploration schedule and target-update phase continue) until ``timesteps`` in all. ``hyperparams`` may then
        change only what a checkpoint does not fix (:data:`~sb3_adrqn.checks.RESUME_APPLICABLE`).
    :param prev_reward: Feed the previous reward beside the previous action (RLlib's ``lstm_use_prev_reward``).
    :param overwrite: Replace the run folder if it already holds a run.
    :return: The results written to ``results.json``.
    """
    algo_class = check_algo(algo)
    check_env_id(env)
    flicker = check_probability("flicker", flicker)
    timesteps = check_positive_int("timesteps", timesteps)
    seed = check_positive_int("seed", seed, minimum=0)
    n_envs = check_positive_int("n_envs", n_envs)
    eval_episodes = check_positive_int("eval_episodes", eval_episodes)
    eval_freq = check_positive_int("eval_freq", eval_freq, minimum=0)
    checkpoint_freq = check_positive_int("checkpoint_freq", checkpoint_freq, minimum=0)
    if resume and overwrite:
        raise UsageError("--resume continues a run and --overwrite replaces it: pass one of them")
    uses_action = algo_class.default_action_input != "none"
    if prev_reward and not uses_action:
        raise UsageError(f"prev_reward needs an action-using variant (adrqn or ddrqn), got {algo}")
    policy, kwargs = default_hyperparams(env)
    overrides = check_hyperparams(algo_class, dict(hyperparams or {}))
    run_dir = Path(output) / run_name(algo, env, flicker, seed)
    env_kwargs = _EnvKwargs(n_envs=n_envs, flicker=flicker, seed=seed, prev_action=uses_action, prev_reward=prev_reward)

    checkpoint = None
    if resume:
        checkpoint = latest_checkpoint(run_dir) if run_dir.is_dir() else None
        if checkpoint is None:
            where = (
                f"{run_dir} has no checkpoint (checkpoints/model_<N>_steps.zip)"
                if run_dir.is_dir()
                else f"there is no run folder {run_dir}"
            )
            raise UsageError(f"--resume: {where}; train without --resume (with --checkpoint-freq N to save checkpoints)")
        try:
            saved, _, _ = load_from_zip_file(checkpoint[0], load_data=True, device="cpu")
        except (ValueError, OSError, zipfile.BadZipFile, KeyError, EOFError, RuntimeError) as exc:
            raise UsageError(f"cannot read the checkpoint {checkpoint[0]}: {exc}") from exc
        custom_objects = check_resume_hyperparams(overrides, saved or {})
        # A resumed run appends to its Monitor logs instead of overwriting them.
        train_env = make_env(
            env, **env_kwargs, monitor_dir=str(run_dir / "monitor"), monitor_kwargs=dict(override_existing=False)
        )
        model = algo_class.load(
            checkpoint[0],
            env=train_env,
            device=device,
            tensorboard_log=str(run_dir / "tb"),
            custom_objects=custom_objects or None,
        )
        if checkpoint[1] is not None:
            model.load_replay_buffer(checkpoint[1])
        resume_state = model._resume_state
        saved_at = (resume_state or {}).get("saved_at", checkpoint[0].stat().st_mtime)  # older checkpoints: the mtime
        _resume_monitor_logs(run_dir / "monitor", train_env, _monitor_episode_counts(resume_state), saved_at)
    else:
        if run_dir.is_dir() and any(run_dir.iterdir()) and not overwrite:
            raise UsageError(
                f"{run_dir} already holds a run: pass --resume to continue it from its newest checkpoint, --overwrite "
                "to replace it, or another --output or --seed"
            )
        kwargs["policy_kwargs"] = {**kwargs.get("policy_kwargs", {}), **overrides.pop("policy_kwargs", {})}
        kwargs.update(overrides)
        # The model is built on an env that writes nothing, so that a bad value fails before the run folder is touched.
        probe_env = make_env(env, **env_kwargs)
        try:
            model = algo_class(policy, probe_env, seed=seed, device=device, verbose=verbose, **kwargs)
        except (TypeError, ValueError) as exc:
            probe_env.close()
            raise UsageError(f"{algo} cannot be built with these hyperparameters: {exc}") from exc
        if run_dir.exists():  # overwrite
            shutil.rmtree(run_dir)
        run_dir.mkdir(parents=True)
        train_env = make_env(env, **env_kwargs, monitor_dir=str(run_dir / "monitor"))
        model.set_env(train_env)
        probe_env.close()
        model.tensorboard_log = str(run_dir / "tb")
    callbacks: list[BaseCallback] = []
    if eval_freq > 0:
        eval_env = make_env(
            env,
            n_envs=1,
            flicker=flicker,
            seed=seed + 20_000,
            prev_action=uses_action,
            training=False,
            prev_reward=prev_reward,
        )
        if isinstance(model.get_env(), VecTransposeImage):  # as SB3 did for the training env
            eval_env = VecTransposeImage(eval_env)
        evaluation = SeededEvalCallback(
            seed + 20_000,
            eval_env,
            eval_freq=max(eval_freq // n_envs, 1),
            n_eval_episodes=eval_episodes,
            log_path=str(run_dir),
            best_model_save_path=str(run_dir),
            verbose=0,
        )
        if checkpoint is not None:
            _restore_evaluations(evaluation, run_dir / "evaluations.npz", model.num_timesteps)
        callbacks.append(evaluation)
    if checkpoint_freq > 0:
        callbacks.append(
            CheckpointCallback(
                max(checkpoint_freq // n_envs, 1), str(run_dir / "checkpoints"), name_prefix="model", save_replay_buffer=True
            )
        )
    for callback in callbacks:  # a resumed run evaluates and checkpoints at the same steps as an uninterrupted one
        callback.n_calls = model.num_timesteps // n_envs
    start = time.time()
    remaining = max(timesteps - model.num_timesteps, 0)
    model.learn(remaining, callback=callbacks or None, progress_bar=progress_bar, reset_num_timesteps=checkpoint is None)
    train_seconds = time.time() - start
    model_path = run_dir / "model.zip"
    model.save(model_path)

    test = evaluate(model_path, env=env, flicker=flicker, episodes=eval_episodes, seed=seed + 10_000, device=device)
    results = dict(
        algo=algo,
        env=env,
        flicker=flicker,
        timesteps=int(model.num_timesteps),
        seed=seed,
        eval_episodes=eval_episodes,
        mean_reward=test["mean_reward"],
        std_reward=test["std_reward"],
        train_seconds=round(train_seconds, 1),
        model_path=str(model_path),
        resumed_from=str(checkpoint[0]) if checkpoint else None,
    )
    write_text_atomic(run_dir / "results.json", json.dumps(results, indent=2))
    return results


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


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_generalize(rows: list[dict[str, Any]], path: Path, title: str, episodes: int) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    x = [r["observation_prob"] for r in rows]
    y = np.array([r["mean_reward"] for r in rows])
    s = np.array([r["std_reward"] for r in rows])
    ax.plot(x, y, marker="o", label="mean test score (greedy)")
    ax.fill_between(x, y - s, y + s, alpha=0.2, label=f"± std over {episodes} episode{'s' if episodes != 1 else ''}")
    ax.set_xlabel("observation probability (1 − flicker)")
    ax.set_ylabel("test score")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _evaluation_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(timesteps, mean greedy score) of a run's periodic evaluations, or ``None`` without them."""
    evaluations = run_dir / "evaluations.npz"
    if not evaluations.exists():
        return None
    data = np.load(evaluations)
    return data["timesteps"], data["results"].mean(axis=1)


def _training_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(timesteps, training-episode returns smoothed over 10 episodes) from a run's Monitor logs, or ``None``."""
    from stable_baselines3.common.monitor import LoadMonitorResultsError, load_results
    from stable_baselines3.common.results_plotter import ts2xy

    try:
        frame = load_results(str(run_dir / "monitor"))
    except (LoadMonitorResultsError, OSError, ValueError):
        return None
    if len(frame) == 0:
        return None
    x, y = ts2xy(frame, "timesteps")
    return x, _smooth(y)


def complete_runs(run_dirs: list[str | Path]) -> dict[Path, dict[str, Any]]:
    """
    The run folders of ``run_dirs`` that hold a finished run, each with its ``results.json``; each incomplete one is
    skipped with a warning naming it. A path that does not exist is a :class:`UsageError`.
    """
    complete: dict[Path, dict[str, Any]] = {}
    for run in map(Path, run_dirs):
        if not run.is_dir():
            raise UsageError(f"run folder {run} not found")
        try:
            meta = json.loads((run / "results.json").read_text())
            if not isinstance(meta, dict) or not {"env", "flicker", "algo", "mean_reward"} <= set(meta):
                raise ValueError("fields missing")
        except (OSError, ValueError) as exc:
            warnings.warn(f"skipping {run}: no complete results.json (an unfinished or failed run?): {exc}", stacklevel=2)
            continue
        complete[run] = meta
    if not complete:
        raise UsageError("no complete run folder to compare (each needs the results.json that train writes at its end)")
    return complete


def _band(ax: Any, curves: list[tuple[np.ndarray, np.ndarray]], label: str, points: int) -> None:
    """Mean ± std of curves on the steps that every curve covers (no line before the last first point)."""
    first, last = max(float(x[0]) for x, _ in curves), min(float(x[-1]) for x, _ in curves)
    if last < first:  # curves that do not overlap: nothing common to average
        return
    grid = np.linspace(first, last, points) if last > first else np.array([first])
    ys = np.array([np.interp(grid, x, y) for x, y in curves])
    n = len(curves)
    line = ax.plot(
        grid,
        ys.mean(axis=0),
        marker="o" if grid.size == 1 else None,
        label=f"{label}: mean ± std over {n} seeds" if n > 1 else f"{label}: 1 seed",
    )[0]
    if n > 1:
        ax.fill_between(
            grid, ys.mean(axis=0) - ys.std(axis=0), ys.mean(axis=0) + ys.std(axis=0), alpha=0.2, color=line.get_color()
        )


def compare(run_dirs: list[str | Path], output: str | Path = "compare", points: int = 50) -> str:
    """
    Paper Figures 2–3 and Tables 2–3: learning curves of several runs grouped by env, flicker and variant in
    ``compare.png`` — greedy periodic evaluations (when the runs have them) and ε-greedy training returns on separate
    panels, mean ± std over seeds — and a markdown table of the final test scores (mean ± std over seeds) in
    ``compare.md``. Incomplete run folders are skipped with a warning.

    :return: The markdown table.
    """
    plt = _pyplot()
    groups: dict[tuple[str, float, str], list[Path]] = {}
    metas = complete_runs(run_dirs)
    for run, meta in metas.items():
        groups.setdefault((meta["env"], meta["flicker"], meta["algo"]), []).append(run)
    settings = sorted({(env, flicker) for env, flicker, _ in groups})
    panels = (
        ("greedy evaluations", "mean greedy score", _evaluation_curve),
        ("training episodes (ε-greedy), smoothed over 10 episodes", "episode return", _training_curve),
    )
    fig, axes = plt.subplots(2, len(settings), figsize=(5.5 * len(settings), 7), squeeze=False)
    for column, (env, flicker) in enumerate(settings):
        members = sorted(
            (algo, runs) for (g_env, g_flicker, algo), runs in groups.items() if (g_env, g_flicker) == (env, flicker)
        )
        names = ", ".join(algo.upper() for algo, _ in members)
        for row, (panel, ylabel, read_curve) in enumerate(panels):
            ax = axes[row][column]
            drawn = False
            for algo, runs in members:
                curves = [curve for curve in map(read_curve, runs) if curve is not None and len(curve[0])]
                if curves:
                    _band(ax, curves, algo.upper(), points)
                    drawn = True
            ax.set_title(f"{names} on {env}, flicker {flicker:g}\n{panel}", fontsize=8)
            ax.set_xlabel("timesteps")
            ax.set_ylabel(ylabel)
            if drawn:
                ax.legend(fontsize=7)
            else:
                ax.text(
                    0.5,
                    0.5,
                    "no data (train with --eval-freq N)" if row == 0 else "no data",
                    ha="center",
                    va="center",
                    transform=ax.transAxes,
                    fontsize=8,
                )
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / "compare.png", dpi=100)
    plt.close(fig)

    algos = [a for a in ("drqn", "ddrqn", "adrqn") if any(g[2] == a for g in groups)]
    lines = [
        "| game | setting | " + " | ".join(f"{a.upper()} (±std)" for a in algos) + " |",
        "|---|---|" + "---|" * len(algos),
    ]
    for env, flicker in settings:
        cells = []
        for algo in algos:
            runs = groups.get((env, flicker, algo), [])
            scores = [metas[r]["mean_reward"] for r in runs]
            cells.append(f"{np.mean(scores):.1f} (±{np.std(scores):.1f}), n={len(scores)}" if scores else "—")
        setting = "full" if flicker == 0 else f"flicker {flicker:g}"
        lines.append(f"| {env} | {setting} | " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    (out / "compare.md").write_text(table)
    return table


def _smooth(y: np.ndarray, window: int = 10) -> np.ndarray:
    if len(y) < window:
        return np.asarray(y, dtype=float)
    kernel = np.ones(window) / window
    head = np.cumsum(y[: window - 1]) / np.arange(1, window)
    return np.concatenate([head, np.convolve(y, kernel, mode="valid")])
