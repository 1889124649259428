"""One training run: its folder, periodic evaluation and checkpoints, exact resume (Monitor logs and evaluations
continued), and loading its model back."""

import json
import re
import shutil
import time
import warnings
import zipfile
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecEnv, VecTransposeImage

from sb3_adrqn.adrqn import ADRQN, ALGOS
from sb3_adrqn.checks import (
    UsageError,
    check_env_id,
    check_hyperparams,
    check_positive_int,
    check_probability,
    check_resume_hyperparams,
)
from sb3_adrqn.common import buffer_file, env_state
from sb3_adrqn.common.atomic import write_text_atomic
from sb3_adrqn.envs import make_env
from sb3_adrqn.experiments.defaults import default_hyperparams
from sb3_adrqn.experiments.evaluation import evaluate


class _EnvKwargs(TypedDict):
    """The keywords of :func:`make_env` that ``train`` passes to every env it makes of a run."""

    n_envs: int
    flicker: float
    seed: int
    prev_action: bool
    prev_reward: bool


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
        torch_threads=th.get_num_threads(),
        model_path=str(model_path),
        resumed_from=str(checkpoint[0]) if checkpoint else None,
    )
    write_text_atomic(run_dir / "results.json", json.dumps(results, indent=2))
    return results
