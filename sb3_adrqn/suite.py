"""
The POMDP study: does library-default ADRQN learn small POMDPs better and faster than sb3-contrib's RecurrentPPO?

Every algorithm runs with its library's defaults (nothing tuned; the RL Zoo's tuned RecurrentPPO entry for
``CartPoleNoVel-v1`` is the one exception, ``rppo_zoo``), on the same env-step budget per task, several seeds. Each
``(task, algorithm, seed)`` is one Ray task (one CPU, one torch thread) that writes its run folder
``<output>/<task>/<algo>/seed<k>/``: the learning curve of greedy evaluations on a separately seeded eval env
(``curve.csv``), the final evaluation, wall time, steps/s and versions (``result.json``), and last ``done.json``
(written atomically), so that a rerun skips finished runs and an interrupted study resumes (a run folder without
``done.json`` is redone from scratch, and so is one whose ``done.json`` was made with other settings: another budget
or evaluation, another library default or entry keyword, :func:`algo_settings`). The report normalises the final
scores per task (0 = random policy, 1 = the task's reference maximum) and aggregates them with rliable (IQM with
95% stratified-bootstrap intervals, performance profiles, probability of improvement), with per-task tables,
learning-curve figures and a section of ``docs/results.md``.

    python benchmarks/pomdp_suite.py --output runs/suite                  # the full study (hours)
    python benchmarks/pomdp_suite.py --output runs/suite --report-only    # tables, figures and docs again

:func:`run_jobs` is the runner shared with the benchmark scripts: a list of :class:`Job` (a function and its keyword
arguments, optionally a done file) run on Ray, skipping the jobs whose done file says they finished.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import importlib.util
import inspect
import json
import math
import os
import platform
import shutil
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from sb3_adrqn.common.atomic import write_text_atomic

ROOT = Path(__file__).resolve().parent.parent
#: Where the report goes by default: ``docs/results.md`` and ``docs/figures/`` of this repository.
DOCS = ROOT / "docs"
SECTION = "suite"
#: Eval envs are seeded ``EVAL_SEED + seed`` (every curve point plays the same episodes) and the final evaluation
#: ``FINAL_SEED + seed``; the training env gets ``seed`` (``seed + rank`` for vector envs).
EVAL_SEED = 10_000
FINAL_SEED = 20_000
RANDOM_SEED = 30_000


# ----------------------------------------------------------------------------------------------------------------------
# Running jobs on Ray


@dataclass
class Job:
    """
    One unit of work for :func:`run_jobs`.

    :param fn: A module-level function (Ray pickles it; a function of a script's ``__main__`` goes by value).
    :param kwargs: Its keyword arguments.
    :param done_file: Where the finished job's record goes (``{"config": ..., "result": ...}``, written atomically
        after ``fn`` returns; ``fn``'s result must be JSON-able). A job whose done file exists with the same ``config``
        is skipped and its stored result returned. ``None``: always run.
    :param config: What must match for the done file to count (e.g. budget and seed).
    :param name: Shown in the progress lines.
    """

    fn: Callable[..., Any]
    kwargs: dict[str, Any] = field(default_factory=dict)
    done_file: str | Path | None = None
    config: Any = None
    name: str = ""


@dataclass
class JobsReport:
    """What :func:`run_jobs` did: the results in job order (``None`` for failed jobs), which ran, which were skipped,
    and the failures as ``(name, error message)``."""

    results: list[Any]
    ran: list[str]
    skipped: list[str]
    failed: list[tuple[str, str]]


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` (its folder made if needed) with the package's atomic write (never
    half-written; :func:`~sb3_adrqn.common.atomic.write_text_atomic`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(data, indent=1, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def read_done(done_file: str | Path | None, config: Any = None) -> dict[str, Any] | None:
    """The record of a finished job: the done file's content if it exists, parses, and was made with ``config``."""
    if done_file is None or not Path(done_file).exists():
        return None
    try:
        record = json.loads(Path(done_file).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if json.loads(json.dumps(config, default=_json_default)) != record.get("config"):
        return None
    return record


def _execute(fn: Callable[..., Any], kwargs: dict[str, Any], done_file: str | None, config: Any) -> Any:
    """The body of every Ray task: one torch thread, the job, then its done file."""
    import torch as th

    th.set_num_threads(1)
    start = time.time()
    result = fn(**kwargs)
    if done_file is not None:
        write_json_atomic(
            done_file,
            {
                "config": config,
                "result": result,
                "seconds": time.time() - start,
                "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
            },
        )
    return result


@contextlib.contextmanager
def ray_session(address: str | None = None, workers: int = 2) -> Iterator[None]:
    """
    Ray for the duration of the block: the cluster at ``address``, or a local Ray with ``workers`` CPUs (so
    ``workers`` one-CPU tasks at a time). A Ray already initialised is used as it is and left running.

    :param address: A Ray cluster address (``ray://host:10001``, ``host:6379`` or ``"auto"``); ``None`` for local.
    :param workers: Number of CPUs of the local Ray.
    """
    import ray

    if ray.is_initialized():
        yield
        return
    if address:
        ray.init(address=address)
    else:
        # Local workers import this package from where the driver did (an editable install may point elsewhere).
        pythonpath = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
        ray.init(num_cpus=workers, include_dashboard=False, runtime_env={"env_vars": {"PYTHONPATH": pythonpath}})
    try:
        yield
    finally:
        ray.shutdown()


def run_jobs(
    jobs: Sequence[Job],
    workers: int = 2,
    address: str | None = None,
    raise_errors: bool = True,
    log: Callable[[str], None] | None = print,
) -> JobsReport:
    """
    Run ``jobs`` as Ray tasks of one CPU each (``torch.set_num_threads(1)`` inside), skipping those whose done file
    says they finished, and collect their results in job order.

    :param jobs: The jobs.
    :param workers: CPUs of the local Ray (ignored with ``address`` or when Ray is already initialised).
    :param address: Ray cluster address; ``None`` starts a local Ray for the call (unless one is running).
    :param raise_errors: Raise a ``RuntimeError`` naming the failed jobs after all have ended; otherwise report them.
    :param log: Progress lines (``None``: quiet).
    :return: The :class:`JobsReport`.
    """
    log = log or (lambda _: None)
    results: list[Any] = [None] * len(jobs)
    names = [job.name or f"{getattr(job.fn, '__name__', 'job')}#{i}" for i, job in enumerate(jobs)]
    report = JobsReport(results, [], [], [])
    todo = []
    for i, job in enumerate(jobs):
        record = read_done(job.done_file, job.config)
        if record is not None:
            results[i] = record["result"]
            report.skipped.append(names[i])
        else:
            todo.append(i)
    if report.skipped:
        log(f"{len(report.skipped)} finished job(s) skipped, {len(todo)} to run")
    if not todo:
        return report
    import ray

    with ray_session(address, workers):
        remote = ray.remote(num_cpus=1)(_execute)
        pending = {}
        for i in todo:
            job = jobs[i]
            done = None if job.done_file is None else str(job.done_file)
            pending[remote.remote(job.fn, job.kwargs, done, job.config)] = i
        start = time.time()
        while pending:
            (ready,), _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(ready)
            try:
                results[i] = ray.get(ready)
                report.ran.append(names[i])
                status = "done"
            except Exception as exc:  # noqa: BLE001 - one failed run must not lose the others
                report.failed.append((names[i], f"{type(exc).__name__}: {exc}"))
                status = f"FAILED ({type(exc).__name__})"
            finished = len(report.ran) + len(report.failed)
            log(f"[{finished}/{len(todo)}] {names[i]} {status} ({time.time() - start:.0f} s)")
    if report.failed and raise_errors:
        raise RuntimeError(f"{len(report.failed)} job(s) failed: " + "; ".join(f"{n}: {e}" for n, e in report.failed))
    return report


# ----------------------------------------------------------------------------------------------------------------------
# Tasks and algorithms


@dataclass(frozen=True)
class Task:
    """
    One POMDP of the study.

    :param env_id: The gymnasium id (registered by ``sb3_adrqn``).
    :param budget: Training env steps, the same for every algorithm.
    :param eval_freq: Env steps between the greedy evaluations of the learning curve.
    :param eval_episodes: Episodes of each curve evaluation.
    :param final_episodes: Episodes of the final evaluation.
    :param max_score: The score normalised to 1 (scores above it normalise above 1; nothing is clipped).
    :param max_source: Where ``max_score`` comes from.
    :param random_score: The score normalised to 0; ``None``: measured with a uniformly random policy
        (:func:`random_score`, cached).
    :param metric: ``"return"`` (mean episode return) or ``"success"`` (rate of ``info["is_success"]``).
    :param image: Image observations (MinAtar's 10×10 frames).
    """

    env_id: str
    budget: int
    eval_freq: int
    eval_episodes: int
    final_episodes: int
    max_score: float
    max_source: str
    random_score: float | None = None
    metric: str = "return"
    image: bool = False

    @property
    def dirname(self) -> str:
        return self.env_id.replace("/", "-")


#: The study's tasks, cheapest first. Random scores are measured (:func:`random_score`: 100 seeded episodes of a
#: uniformly random policy, cached in ``<output>/random_scores.json``); on 2026-12-14 they were 23.54 for both
#: CartPoles, -498.63 for FlickerAcrobot and 0.44 for FlickerMinAtar/Breakout. Max scores:
#:
#: - CartPole: 500 is the return of an episode that reaches CartPole-v1's 500-step limit (a perfect balance).
#: - FlickerAcrobot: -60. Acrobot-v1 gives -1 per step until the swing-up (500-step limit, so a random policy scores
#:   about -500). Gymnasium's "solved" threshold is -100; well-tuned agents on the *fully observed* Acrobot average
#:   roughly -60 to -80 (the swing-up itself takes about 60 steps at best from the resting start), so -60 is a fair
#:   cap for "as good as the fully observed state of the art" and a flickered agent scoring 1.0 has lost nothing to
#:   the flicker.
#: - TMaze: success rate 1.0 (the memory policy); 0.5 is chance level, what a memoryless policy that walks to the
#:   junction gets. A greedy policy that never reaches an arm (it times out) scores 0, i.e. -1 normalised.
#: - FlickerMinAtar/Breakout: 15.0, about the return the MinAtar paper's DQN (Young & Tian 2019, arXiv:1903.03176,
#:   learning-curve figure, 5M frames, full observation) reaches on Breakout, read off the plot: a reference level,
#:   not an upper bound (Breakout has none); at the 500k-step budget a normalised score near 0.3-0.5 is already good.
TASKS: dict[str, Task] = {
    task.env_id: task
    for task in (
        Task("FlickerCartPole-v1", 50_000, 5_000, 10, 50, 500.0, "CartPole-v1's 500-step limit"),
        Task("CartPoleNoVel-v1", 50_000, 5_000, 10, 50, 500.0, "CartPole-v1's 500-step limit"),
        Task(
            "FlickerAcrobot-v1",
            50_000,
            5_000,
            10,
            50,
            -60.0,
            "about the best fully observed Acrobot-v1 returns (gymnasium's solved threshold is -100)",
        ),
        Task("TMaze-v0", 50_000, 5_000, 50, 100, 1.0, "the memory policy's success rate", random_score=0.5, metric="success"),
        Task(
            "FlickerMinAtar/Breakout-v1",
            500_000,
            25_000,
            10,
            50,
            15.0,
            "about the MinAtar paper's DQN on Breakout after 5M frames (Young & Tian 2019, read off its plot)",
            image=True,
        ),
    )
}


#: The class defaults of 0.2.0 where 0.3.0 changed them (the suite's ``*_0.2`` rows keep measuring them).
DEFAULTS_0_2: dict[str, Any] = dict(
    batch_size=32,
    train_freq=4,
    gradient_steps=1,
    target_update_interval=500,
    average_tau=0.0,
    stored_state=False,
    n_steps=1,
    prioritized=False,
)
#: Windows unrolled from a zero state, the paper's and the class default until stored state replaced it: the entries
#: measured before keep it, so that their records stay what they rerun.
ZERO_STATE: dict[str, Any] = dict(stored_state=False)
#: One-step targets, the class default until 3-step returns replaced it: every sb3_adrqn entry measured before keeps
#: them (:func:`_one_step`), so that its records stay what it reruns.
ONE_STEP: dict[str, Any] = dict(n_steps=1)
#: Uniform windows, the class default until prioritised sequence replay replaced it: every sb3_adrqn entry measured
#: before keeps them (:func:`_uniform`), so that its records stay what it reruns.
UNIFORM: dict[str, Any] = dict(prioritized=False)
#: The entries that measure today's class defaults (3-step returns, prioritised replay): :func:`_one_step` and
#: :func:`_uniform` leave them as they are.
CURRENT_DEFAULTS = ("adrqn", "drqn", "ddrqn")


@dataclass(frozen=True)
class Algo:
    """
    One contender.

    :param name: Its key (``--algos``).
    :param description: What it is, for the report.
    :param n_envs: Parallel training envs.
    :param prev_action: Feed the previous action (``PrevActionWrapper``, as ADRQN and DDRQN need).
    :param frame_stack: ``VecFrameStack(n_stack)`` on the training and eval envs.
    :param tasks: The tasks it runs on (``None``: all).
    :param kwargs: Keyword arguments beyond the library defaults (an ablation of one setting); a ``learning_rate``
        string is an RL Zoo schedule (``"lin_1e-3"``: :func:`zoo_schedule`).
    :param model_class: The sb3_adrqn class it trains (``"ADRQN"``, ``"DRQN"``, ``"DDRQN"``); ``None`` for the
        other libraries' algorithms.
    """

    name: str
    description: str
    n_envs: int = 1
    prev_action: bool = False
    frame_stack: int | None = None
    tasks: tuple[str, ...] | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)
    model_class: str | None = None

    def runs_on(self, task: str) -> bool:
        return self.tasks is None or task in self.tasks

    def variant(self, name: str, description: str, **kwargs: Any) -> Algo:
        """The same contender named ``name``, with ``kwargs`` on top of its own keyword arguments."""
        return replace(self, name=name, description=description, kwargs={**self.kwargs, **kwargs})

    def with_zero_state(self) -> Algo:
        """
        The same contender, same name, with training windows unrolled from a zero state (``stored_state=False``):
        the entries measured before the stored state became the class default keep measuring what they did.
        """
        return self.variant(self.name, f"{self.description}; windows from a zero state (`stored_state=False`)", **ZERO_STATE)

    def with_layer_norm(self, on: bool = True) -> Algo:
        """
        The same contender with layer normalisation of the LSTM output before the Q head given explicitly: on
        (``<name>_ln``) or off (``<name>_noln``).
        """
        words = f"plus {LAYER_NORM_TEXT}" if on else f"without {LAYER_NORM_TEXT}"
        return self.variant(
            f"{self.name}_{'ln' if on else 'noln'}",
            self.description.replace("library defaults", f"library defaults {words}", 1),
            policy_kwargs={**self.kwargs.get("policy_kwargs", {}), "layer_norm": on},
        )


LAYER_NORM_TEXT = "layer normalisation of the LSTM output before the Q head (`policy_kwargs=dict(layer_norm=True)`)"


#: The RL Zoo entry that ``rppo_zoo`` reads from rl_zoo3's shipped ``hyperparams/ppo_lstm.yml``.
ZOO_ENTRY = ("ppo_lstm.yml", "CartPoleNoVel-v1")
#: The RL Zoo's tuned DQN entry for CartPole-v1 (``hyperparams/dqn.yml``), the reference of the CartPole benchmarks.
ZOO_DQN_ENTRY = ("dqn.yml", "CartPole-v1")

#: The three sb3_adrqn classes with their library defaults (each also runs with layer normalisation, ``<name>_ln``).
ADRQN_DEFAULTS = Algo(
    "adrqn",
    "sb3_adrqn `ADRQN`, library defaults, previous action through `PrevActionWrapper`",
    prev_action=True,
    model_class="ADRQN",
)
DRQN_DEFAULTS = Algo("drqn", "sb3_adrqn `DRQN`, library defaults (observations only)", model_class="DRQN")
DDRQN_DEFAULTS = Algo(
    "ddrqn",
    "sb3_adrqn `DDRQN`, library defaults (layer normalisation before the Q head included since 0.3.0), previous "
    "action through `PrevActionWrapper`",
    prev_action=True,
    model_class="DDRQN",
)

#: Library-default ADRQN on the T-maze only: the base of the entries that vary its long-memory settings.
ADRQN_TMAZE = replace(ADRQN_DEFAULTS, tasks=("TMaze-v0",))
#: The long-memory ablations of ADRQN on the T-maze: training windows of 32 steps (longer than its 20-step corridor)
#: and whole-episode windows; the entries below vary one of them.
ADRQN_WINDOW32 = ADRQN_TMAZE.variant(
    "adrqn_window32",
    "sb3_adrqn `ADRQN`, library defaults but training windows of 32 steps (`sequence_length=32`), longer "
    "than the T-maze's 20-step corridor, from a zero state (`stored_state=False`)",
    sequence_length=32,
    **ZERO_STATE,
)
ADRQN_EPISODES = ADRQN_TMAZE.variant(
    "adrqn_episodes",
    "sb3_adrqn `ADRQN`, library defaults but whole-episode windows: `sequence_length=84` (the T-maze's time "
    "limit) with half of each batch from episode starts (`replay_buffer_kwargs=dict(episode_start_fraction="
    "0.5)`), so that a window holds the cue and the junction however long the agent takes to get there, from a "
    "zero state (`stored_state=False`)",
    sequence_length=84,
    replay_buffer_kwargs={"episode_start_fraction": 0.5},
    **ZERO_STATE,
)


def _as_measured(algo: Algo, setting: dict[str, Any], words: str) -> Algo:
    """
    ``algo`` with ``setting``, a class default of its time that has moved on since (``ONE_STEP``, ``UNIFORM``), when it
    is an sb3_adrqn entry measured before the move: all but ``CURRENT_DEFAULTS`` and those that choose the setting
    themselves. ``words`` say it in the description.
    """
    (name,) = setting
    if algo.model_class is None or algo.name in CURRENT_DEFAULTS or name in algo.kwargs:
        return algo
    return replace(algo, description=f"{algo.description}; {words}", kwargs={**algo.kwargs, **setting})


def _uniform(algo: Algo) -> Algo:
    """
    ``algo`` with uniform windows (``UNIFORM``) when it is an sb3_adrqn entry measured before prioritised replay became
    the class default (:func:`_as_measured`; the entries defined since, :data:`SINCE_PRIORITIZED`, do not pass
    through it).
    """
    return _as_measured(algo, UNIFORM, "uniform windows (`prioritized=False`)")


def _one_step(algo: Algo) -> Algo:
    """
    ``algo`` with one-step targets (``ONE_STEP``) when it is an sb3_adrqn entry measured before 3-step returns became
    the class default (:func:`_as_measured`).
    """
    return _as_measured(algo, ONE_STEP, "one-step targets (`n_steps=1`)")


#: Entries defined since 3-step returns became the class default and before prioritised replay did: they measure on
#: top of those defaults (not through :func:`_one_step`, through :func:`_uniform`). New entries go into
#: :data:`SINCE_PRIORITIZED`.
SINCE_THREE_STEP: tuple[Algo, ...] = (
    ADRQN_DEFAULTS.variant(
        "adrqn_munchausen",
        "sb3_adrqn `ADRQN`, library defaults plus Munchausen targets (`munchausen=True`: the scaled log-policy "
        "bonus, which widens action gaps, such as the T-maze corridor's, where forward gains only the step penalty "
        "(0.01) over a no-op, a gap that the Q-values' noise swamps)",
        munchausen=True,
    ),
    ADRQN_TMAZE.variant(
        "adrqn_seq32",
        "sb3_adrqn `ADRQN`, library defaults (3-step returns, stored state) but training windows of 32 steps "
        "(`sequence_length=32`), longer than the T-maze's 20-step corridor: a window that starts at an episode's first "
        "step holds the cue and the junction, with gradients between them (`adrqn_window32` measured this with "
        "one-step targets and zero-state windows)",
        sequence_length=32,
    ),
    ADRQN_TMAZE.variant(
        "adrqn_chrono",
        "sb3_adrqn `ADRQN`, library defaults plus chrono initialisation of the LSTM gate biases for memories of up to "
        "100 steps (`policy_kwargs=dict(chrono_init=100)`, Tallec & Ollivier 2018): forget-gate biases log U(1, 99), "
        "input-gate biases their negatives, so that at initialisation the cells keep the cue over the corridor "
        "instead of halving it every step",
        policy_kwargs={"chrono_init": 100},
    ),
    ADRQN_TMAZE.variant(
        "adrqn_no_rescaling",
        "sb3_adrqn `ADRQN`, library defaults but without value rescaling (`value_rescaling=False`): R2D2's h "
        "compresses values near 1 by about 3x, and with them the T-maze's action gaps of about 0.02",
        value_rescaling=False,
    ),
    ADRQN_TMAZE.variant(
        "adrqn_episodes_munchausen",
        "sb3_adrqn `ADRQN`, library defaults (3-step returns, stored state) with whole-episode windows "
        "(`sequence_length=84`, the T-maze's time limit, half of each batch from episode starts: "
        "`replay_buffer_kwargs=dict(episode_start_fraction=0.5)`) and Munchausen targets (`munchausen=True`): a window "
        "from an episode's start holds the cue and the junction however long the walk, and the wider action gaps keep "
        "the walk going",
        sequence_length=84,
        replay_buffer_kwargs={"episode_start_fraction": 0.5},
        munchausen=True,
    ),
    ADRQN_TMAZE.variant(
        "adrqn_starts32_munchausen",
        "sb3_adrqn `ADRQN`, library defaults (3-step returns, stored state) with training windows of 32 steps "
        "(`sequence_length=32`), half of each batch from episode starts (`replay_buffer_kwargs=dict("
        "episode_start_fraction=0.5)`) and Munchausen targets (`munchausen=True`): `adrqn_episodes_munchausen` with "
        "windows of 32 steps instead of 84 (about half the update cost)",
        sequence_length=32,
        replay_buffer_kwargs={"episode_start_fraction": 0.5},
        munchausen=True,
    ),
    ADRQN_TMAZE.variant(
        "adrqn_seq32_starts",
        "`adrqn_starts32_munchausen` without Munchausen targets: library defaults (3-step returns, stored state) with "
        "32-step windows, half of each batch from episode starts",
        sequence_length=32,
        replay_buffer_kwargs={"episode_start_fraction": 0.5},
    ),
    ADRQN_TMAZE.variant(
        "adrqn_seq32_munchausen",
        "`adrqn_starts32_munchausen` without the episode-start windows: library defaults (3-step returns, stored "
        "state) with 32-step windows drawn uniformly and Munchausen targets",
        sequence_length=32,
        munchausen=True,
    ),
    ADRQN_TMAZE.variant(
        "adrqn_starts_munchausen",
        "`adrqn_starts32_munchausen` with the defaults' 10-step windows: library defaults (3-step returns, stored "
        "state), half of each batch from episode starts and Munchausen targets",
        replay_buffer_kwargs={"episode_start_fraction": 0.5},
        munchausen=True,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_b128",
        "sb3_adrqn `ADRQN`, library defaults but 64 updates on batches of 128 windows per phase (`batch_size=128, "
        "gradient_steps=64`: the same windows per env step as the defaults' 128 updates of 64, in half the updates), "
        "previous action through `PrevActionWrapper`",
        batch_size=128,
        gradient_steps=64,
    ),
    DRQN_DEFAULTS.variant(
        "drqn_b128",
        "sb3_adrqn `DRQN`, library defaults but 64 updates on batches of 128 windows per phase (as `adrqn_b128`)",
        batch_size=128,
        gradient_steps=64,
    ),
    DDRQN_DEFAULTS.variant(
        "ddrqn_b128",
        "sb3_adrqn `DDRQN`, library defaults but 64 updates on batches of 128 windows per phase (as `adrqn_b128`), "
        "previous action through `PrevActionWrapper`",
        batch_size=128,
        gradient_steps=64,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_lstm128",
        "sb3_adrqn `ADRQN`, library defaults but a 128-unit LSTM (`policy_kwargs=dict(lstm_hidden_size=128)`), for a "
        "more precise dead reckoning across blank frames",
        policy_kwargs={"lstm_hidden_size": 128},
    ),
    replace(DRQN_DEFAULTS, tasks=("TMaze-v0",)).variant(
        "drqn_seq32_starts",
        "sb3_adrqn `DRQN`, library defaults (3-step returns, stored state) with `adrqn_seq32_starts`'s two T-maze "
        "settings: 32-step windows, half of each batch from episode starts (observations only: no previous action)",
        sequence_length=32,
        replay_buffer_kwargs={"episode_start_fraction": 0.5},
    ),
    ADRQN_TMAZE.variant(
        "adrqn_seq32_starts_per",
        "`adrqn_seq32_starts` with prioritised sequence replay (`prioritized=True`): 32-step windows, half of each "
        "batch from episode starts (weight 1), the other half drawn by priority",
        sequence_length=32,
        replay_buffer_kwargs={"episode_start_fraction": 0.5},
        prioritized=True,
    ),
)
#: The T-maze's two window settings (32-step windows, half of each batch from episode starts) with half the updates per
#: 256-step phase, which keeps a phase's cost near the defaults', on every task: the base of the entries that vary it.
ADRQN_SEQ32_STARTS_G64 = ADRQN_DEFAULTS.variant(
    "adrqn_seq32_starts_g64",
    "sb3_adrqn `ADRQN`, library defaults (prioritised windows) with the T-maze's two window settings on every "
    "task (`sequence_length=32`, half of each batch from episode starts: `replay_buffer_kwargs=dict("
    "episode_start_fraction=0.5)`) and half the updates (`gradient_steps=64` per 256-step phase), so that a phase "
    "costs about what the defaults' 128 updates of 10-step windows do; previous action through `PrevActionWrapper`",
    sequence_length=32,
    replay_buffer_kwargs={"episode_start_fraction": 0.5},
    gradient_steps=64,
)
#: Episode-start windows of 32 steps whose share follows the episodes the agent plays now (the newest 5k steps, halved):
#: the base of the entries that vary how their episodes are drawn.
ADRQN_LONG_RECENT_AUTO_MEAN = ADRQN_DEFAULTS.variant(
    "adrqn_long_recent_auto_mean",
    "`adrqn_long_starts25_mean` (32-step windows from episode starts, taken from the defaults' 64 and weighed "
    "as one of the 10-step windows) with the share chosen by the episodes the agent plays now (`replay_buffer_kwargs="
    'dict(episode_start_fraction="auto", auto_start_horizon=5000, auto_start_scale=0.5, episode_start_length=32, '
    'episode_start_weight="mean")`: half the share of the newest 5k stored steps within the first 32 of their '
    "episode, at most half the batch), so that short episodes (the T-maze's) get about a quarter and CartPole's "
    "long ones about a tenth; previous action through `PrevActionWrapper`",
    replay_buffer_kwargs={
        "episode_start_fraction": "auto",
        "auto_start_horizon": 5000,
        "auto_start_scale": 0.5,
        "episode_start_length": 32,
        "episode_start_weight": "mean",
    },
)
#: Entries defined since prioritised replay became the class default: they measure on top of today's defaults, as they
#: are (not through :func:`_uniform`). The ``*_uniform`` entries run the defaults before (uniform windows); the runs
#: of ``adrqn_per``, ``drqn_per`` and ``ddrqn_per``, which measured today's defaults before they were, are the records
#: of ``adrqn``, ``drqn`` and ``ddrqn`` (renamed, ``"renamed_from"`` kept).
SINCE_PRIORITIZED: tuple[Algo, ...] = (
    ADRQN_DEFAULTS.variant(
        "adrqn_uniform",
        "sb3_adrqn `ADRQN`, library defaults but uniform windows (`prioritized=False`: the class default until "
        "prioritised replay), previous action through `PrevActionWrapper`",
        **UNIFORM,
    ),
    DRQN_DEFAULTS.variant(
        "drqn_uniform",
        "sb3_adrqn `DRQN`, library defaults but uniform windows (`prioritized=False`, as `adrqn_uniform`)",
        **UNIFORM,
    ),
    DDRQN_DEFAULTS.variant(
        "ddrqn_uniform",
        "sb3_adrqn `DDRQN`, library defaults but uniform windows (`prioritized=False`, as `adrqn_uniform`), previous "
        "action through `PrevActionWrapper`",
        **UNIFORM,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_lr2e3",
        "sb3_adrqn `ADRQN`, library defaults but twice the learning rate (`learning_rate=2e-3`, about the RL Zoo's "
        "tuned DQN on CartPole-v1), previous action through `PrevActionWrapper`",
        learning_rate=2e-3,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_explore10",
        "sb3_adrqn `ADRQN`, library defaults but ε annealed over the first 10% of the budget "
        "(`exploration_fraction=0.1`, half the defaults' 0.2), previous action through `PrevActionWrapper`",
        exploration_fraction=0.1,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_layer_norm",
        "sb3_adrqn `ADRQN`, library defaults plus layer normalisation of the LSTM output before the Q head "
        "(`policy_kwargs=dict(layer_norm=True)`; `adrqn_ln` measures it on the defaults of 2026-12-15), previous "
        "action through `PrevActionWrapper`",
        policy_kwargs={"layer_norm": True},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_normalize",
        "sb3_adrqn `ADRQN`, library defaults plus observations normalised by their running mean and std inside the "
        "policy (`policy_kwargs=dict(normalize_observations=True)`, VecNormalize's statistics), previous action "
        "through `PrevActionWrapper`",
        policy_kwargs={"normalize_observations": True},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_raw_values",
        "sb3_adrqn `ADRQN`, library defaults but without value rescaling (`value_rescaling=False`): near CartPole's "
        "values of about 100, R2D2's h shrinks the 13-unit return gap of a cart that leaves the track 200 steps "
        "later to about 0.7; `adrqn_no_rescaling` measures the same on the T-maze",
        value_rescaling=False,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_updates256",
        "sb3_adrqn `ADRQN`, library defaults but twice the updates per 256-step phase (`gradient_steps=256`: a replay "
        "ratio of 640 trained steps per env step instead of 320), previous action through `PrevActionWrapper`",
        gradient_steps=256,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_lstm128_per",
        "sb3_adrqn `ADRQN`, library defaults (prioritised windows) but a 128-unit LSTM "
        "(`policy_kwargs=dict(lstm_hidden_size=128)`; `adrqn_lstm128` measures it with uniform windows), previous "
        "action through `PrevActionWrapper`",
        policy_kwargs={"lstm_hidden_size": 128},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_head64",
        "sb3_adrqn `ADRQN`, library defaults plus a 64-unit hidden layer in the Q head after the LSTM "
        "(`policy_kwargs=dict(net_arch=[64])`): capacity between memory and values instead of a wider memory, previous "
        "action through `PrevActionWrapper`",
        policy_kwargs={"net_arch": [64]},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_phase64",
        "sb3_adrqn `ADRQN`, library defaults but phases of 64 env steps (`train_freq=64, gradient_steps=32, "
        "target_update_interval=64`): the same updates per env step, the target copied four times as often, so that "
        "the values reach their fixed point in a quarter of the env steps; previous action through `PrevActionWrapper`",
        train_freq=64,
        gradient_steps=32,
        target_update_interval=64,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_phase128",
        "sb3_adrqn `ADRQN`, library defaults but phases of 128 env steps (`train_freq=128, gradient_steps=64, "
        "target_update_interval=128`): the same updates per env step, the target copied twice as often; previous "
        "action through `PrevActionWrapper`",
        train_freq=128,
        gradient_steps=64,
        target_update_interval=128,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_phase32",
        "sb3_adrqn `ADRQN`, library defaults but phases of 32 env steps (`train_freq=32, gradient_steps=16, "
        "target_update_interval=32`): the same updates per env step, the target copied eight times as often; "
        "previous action through `PrevActionWrapper`",
        train_freq=32,
        gradient_steps=16,
        target_update_interval=32,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_phase64_b128",
        "sb3_adrqn `ADRQN`, library defaults but phases of 64 env steps with batches of 128 windows "
        "(`train_freq=64, gradient_steps=32, target_update_interval=64, batch_size=128`): `adrqn_phase64`'s copy rate "
        "with twice the windows fitted per copy, for flickering CartPole's steadiness; previous action through "
        "`PrevActionWrapper`",
        train_freq=64,
        gradient_steps=32,
        target_update_interval=64,
        batch_size=128,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_phase64_b128_lin",
        "sb3_adrqn `ADRQN`, `adrqn_phase64_b128` (`train_freq=64, gradient_steps=32, target_update_interval=64, "
        'batch_size=128`) with a learning rate decaying linearly from 1e-3 to 0 over the run (`learning_rate="lin_1e-3"`, '
        "the RL Zoo's schedule string: SB3's `LinearSchedule(1e-3, 0.0, 1.0)`), so that the fast start settles late; "
        "previous action through `PrevActionWrapper`",
        train_freq=64,
        gradient_steps=32,
        target_update_interval=64,
        batch_size=128,
        learning_rate="lin_1e-3",
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_munchausen_per",
        "sb3_adrqn `ADRQN`, library defaults (prioritised windows, phases of 256) plus Munchausen targets "
        "(`munchausen=True`): `adrqn_munchausen`, which ran on the uniform windows of the defaults before, on today's; "
        "previous action through `PrevActionWrapper`",
        munchausen=True,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_phase64_munchausen",
        "sb3_adrqn `ADRQN`, `adrqn_phase64` (`train_freq=64, gradient_steps=32, target_update_interval=64`) with "
        "Munchausen targets (`munchausen=True`), whose soft, entropy-regularised targets held CartPoleNoVel at 500 on "
        "every seed on the uniform-window defaults (`adrqn_munchausen`); previous action through `PrevActionWrapper`",
        train_freq=64,
        gradient_steps=32,
        target_update_interval=64,
        munchausen=True,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_phase64_b128_munchausen",
        "sb3_adrqn `ADRQN`, `adrqn_phase64_b128` (`train_freq=64, gradient_steps=32, target_update_interval=64, "
        "batch_size=128`) with Munchausen targets (`munchausen=True`), for the fast start of the one and the steadiness "
        "of the other; previous action through `PrevActionWrapper`",
        train_freq=64,
        gradient_steps=32,
        target_update_interval=64,
        batch_size=128,
        munchausen=True,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_n5",
        "sb3_adrqn `ADRQN`, library defaults but 5-step returns (`n_steps=5`, R2D2's): each target copy carries the "
        "values 5 steps back instead of 3, as more copies would (`adrqn_phase64`) but at the defaults' copy rate; "
        "previous action through `PrevActionWrapper`",
        n_steps=5,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_alpha03",
        "sb3_adrqn `ADRQN`, library defaults but a flatter priority exponent (`priority_alpha=0.3`, half the "
        "defaults' 0.6): between the prioritised windows of the defaults (the sooner start) and the uniform ones "
        "(`adrqn_uniform`, whose final evaluations held at 500 more often); previous action through "
        "`PrevActionWrapper`",
        priority_alpha=0.3,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_munchausen_tau01",
        "sb3_adrqn `ADRQN`, `adrqn_munchausen_per` (library defaults plus `munchausen=True`) with a softer policy "
        "(`entropy_tau=0.1`, 3.3 times the default 0.03): the log-policy bonus that widens the action gaps grows "
        "with the temperature, against greedy gaps of about 0.7 return units near the track's ends; previous action "
        "through `PrevActionWrapper`",
        munchausen=True,
        entropy_tau=0.1,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_eps05",
        "sb3_adrqn `ADRQN`, library defaults but more exploration once annealed (`exploration_final_eps=0.05`, "
        "2.5 times the defaults' 0.02): the greedy policy's failures persist over thousands of steps, and the other "
        "push where its cart runs off the track is tried only on the ε steps; previous action through "
        "`PrevActionWrapper`",
        exploration_final_eps=0.05,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_eps10",
        "sb3_adrqn `ADRQN`, library defaults but `exploration_final_eps=0.1` (five times the defaults' 0.02; "
        "`adrqn_eps05`'s reason), previous action through `PrevActionWrapper`",
        exploration_final_eps=0.1,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_phase64_b128_uniform",
        "sb3_adrqn `ADRQN`, `adrqn_phase64_b128` (`train_freq=64, gradient_steps=32, target_update_interval=64, "
        "batch_size=128`: the sooner first 500 on CartPoleNoVel) with uniform windows (`prioritized=False`, as "
        "`adrqn_uniform`, whose final evaluations held at 500 on four of five seeds); previous action through "
        "`PrevActionWrapper`",
        train_freq=64,
        gradient_steps=32,
        target_update_interval=64,
        batch_size=128,
        **UNIFORM,
    ),
    ADRQN_SEQ32_STARTS_G64,
    ADRQN_DEFAULTS.variant(
        "adrqn_seq32_g64",
        "`adrqn_seq32_starts_g64` without the episode-start windows: library defaults (prioritised windows) with "
        "32-step windows and `gradient_steps=64`, previous action through `PrevActionWrapper`",
        sequence_length=32,
        gradient_steps=64,
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_g64",
        "sb3_adrqn `ADRQN`, library defaults but half the updates per 256-step phase (`gradient_steps=64`: a replay "
        "ratio of 160 trained steps per env step instead of 320; `adrqn_updates256` doubles it), previous action "
        "through `PrevActionWrapper`",
        gradient_steps=64,
    ),
    ADRQN_SEQ32_STARTS_G64.variant(
        "adrqn_seq32_starts25_g64",
        "`adrqn_seq32_starts_g64` with a quarter of each batch from episode starts instead of half "
        "(`replay_buffer_kwargs=dict(episode_start_fraction=0.25)`), previous action through `PrevActionWrapper`",
        replay_buffer_kwargs={"episode_start_fraction": 0.25},
    ),
    ADRQN_SEQ32_STARTS_G64.variant(
        "adrqn_seq32_starts25_g64_mean",
        "`adrqn_seq32_starts25_g64` with the episode-start windows weighed as the batch's prioritised windows on "
        "average instead of 1 (`replay_buffer_kwargs=dict(episode_start_fraction=0.25, episode_start_weight="
        '"mean")`), so that a quarter of the batch is a quarter of its weight; previous action through '
        "`PrevActionWrapper`",
        replay_buffer_kwargs={"episode_start_fraction": 0.25, "episode_start_weight": "mean"},
    ),
    ADRQN_SEQ32_STARTS_G64.variant(
        "adrqn_seq32_starts_g64_mean",
        "`adrqn_seq32_starts_g64` with the episode-start windows weighed as the batch's prioritised windows on "
        "average instead of 1 (`replay_buffer_kwargs=dict(episode_start_fraction=0.5, episode_start_weight="
        '"mean")`), so that half the batch is half its weight; previous action through `PrevActionWrapper`',
        replay_buffer_kwargs={"episode_start_fraction": 0.5, "episode_start_weight": "mean"},
    ),
    ADRQN_SEQ32_STARTS_G64.variant(
        "adrqn_seq32_auto_g64",
        "`adrqn_seq32_starts_g64` with the episode-start share chosen by episode length "
        '(`replay_buffer_kwargs=dict(episode_start_fraction="auto")`: the share of stored steps within the first '
        "32 steps of their episode, at most half), previous action through `PrevActionWrapper`",
        replay_buffer_kwargs={"episode_start_fraction": "auto"},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_long_starts12",
        "sb3_adrqn `ADRQN`, library defaults (10-step prioritised windows, 128 updates per phase) with an eighth of "
        "each batch from episode starts as 32-step windows of their own (`replay_buffer_kwargs=dict("
        "episode_start_fraction=0.125, episode_start_length=32)`: 56 windows of 10 steps and 8 of 32), previous "
        "action through `PrevActionWrapper`",
        replay_buffer_kwargs={"episode_start_fraction": 0.125, "episode_start_length": 32},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_long_starts25",
        "`adrqn_long_starts12` with a quarter of each batch from episode starts (`replay_buffer_kwargs=dict("
        "episode_start_fraction=0.25, episode_start_length=32)`: 48 windows of 10 steps and 16 of 32), previous "
        "action through `PrevActionWrapper`",
        replay_buffer_kwargs={"episode_start_fraction": 0.25, "episode_start_length": 32},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_long_starts25_mean",
        "`adrqn_long_starts25` with each episode-start window weighed as one of the 10-step windows "
        '(`episode_start_weight="mean"`: the batch\'s mean prioritised weight, scaled by 10 / 32), so that a quarter of '
        "the windows is about a quarter of the batch's weight; previous action through `PrevActionWrapper`",
        replay_buffer_kwargs={"episode_start_fraction": 0.25, "episode_start_length": 32, "episode_start_weight": "mean"},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_long_starts12_mean",
        "`adrqn_long_starts12` (an eighth of each batch from episode starts, 32 steps) with each episode-start window "
        'weighed as one of the 10-step windows (`episode_start_weight="mean"`), previous action through '
        "`PrevActionWrapper`",
        replay_buffer_kwargs={"episode_start_fraction": 0.125, "episode_start_length": 32, "episode_start_weight": "mean"},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_long_starts_b80_mean",
        "`adrqn_long_starts25_mean` with the episode-start windows added to the defaults' batch instead of taken from "
        "it (`batch_size=80, replay_buffer_kwargs=dict(episode_start_fraction=0.2, episode_start_length=32, "
        'episode_start_weight="mean")`: the defaults\' 64 prioritised windows of 10 steps and 16 of 32 from episode '
        "starts), previous action through `PrevActionWrapper`",
        batch_size=80,
        replay_buffer_kwargs={"episode_start_fraction": 0.2, "episode_start_length": 32, "episode_start_weight": "mean"},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_starts_b80_mean",
        "`adrqn_long_starts_b80_mean` with episode-start windows of the defaults' 10 steps (`batch_size=80, "
        'replay_buffer_kwargs=dict(episode_start_fraction=0.2, episode_start_weight="mean")`: 64 prioritised windows '
        "and 16 from episode starts, all of 10 steps): whether what the longer start windows cost is their length or "
        "their place at the episode starts; previous action through `PrevActionWrapper`",
        batch_size=80,
        replay_buffer_kwargs={"episode_start_fraction": 0.2, "episode_start_weight": "mean"},
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_seq32_g64_munchausen",
        "`adrqn_seq32_g64` (library defaults with 32-step prioritised windows at half the updates, "
        "`gradient_steps=64`: a phase costs about what the defaults' does) plus Munchausen targets "
        "(`munchausen=True`): no windows from episode starts, whose place costs flickering CartPole, as uniform "
        "32-step windows with Munchausen targets (`adrqn_seq32_munchausen`) learnt the T-maze; previous action "
        "through `PrevActionWrapper`",
        sequence_length=32,
        gradient_steps=64,
        munchausen=True,
    ),
    ADRQN_LONG_RECENT_AUTO_MEAN,
    ADRQN_LONG_RECENT_AUTO_MEAN.variant(
        "adrqn_long_recent_auto_step_mean",
        "`adrqn_long_recent_auto_mean` with the start windows' episodes drawn in proportion to their stored length "
        '(`episode_start_draw="step"`: the episode of a uniformly drawn stored step) instead of uniformly among the '
        "stored episode starts, most of which on flickering CartPole begin the short episodes of early training; "
        "previous action through `PrevActionWrapper`",
        replay_buffer_kwargs={**ADRQN_LONG_RECENT_AUTO_MEAN.kwargs["replay_buffer_kwargs"], "episode_start_draw": "step"},
    ),
    ADRQN_LONG_RECENT_AUTO_MEAN.variant(
        "adrqn_long_recent_auto_half_mean",
        "`adrqn_long_recent_auto_mean` with the start windows' weight scaled by 0.45 (`episode_start_weight_scale="
        "0.45`), so that the gradient of a 32-step start window is about that of one 10-step window (it was 2.1-2.4 "
        "times that of as many of the batch's other windows on flickering CartPole at 15k and 30k steps); previous "
        "action through `PrevActionWrapper`",
        replay_buffer_kwargs={
            **ADRQN_LONG_RECENT_AUTO_MEAN.kwargs["replay_buffer_kwargs"],
            "episode_start_weight_scale": 0.45,
        },
    ),
    ADRQN_LONG_RECENT_AUTO_MEAN.variant(
        "adrqn_long_recent_auto_head_mean",
        "`adrqn_long_recent_auto_mean` with the first 10 steps of each 32-step start window weighed by 0.3 "
        "(`episode_start_head_scale=0.3`) and its steps 10-31 as before: on flickering CartPole the start windows' "
        "first 10 steps pulled 3.4-4.2 times as hard as three other windows of the same weight, their later steps "
        "1.1-1.6 times, and the T-maze's junction lies 20 or more steps after its cue; previous action through "
        "`PrevActionWrapper`",
        replay_buffer_kwargs={
            **ADRQN_LONG_RECENT_AUTO_MEAN.kwargs["replay_buffer_kwargs"],
            "episode_start_head_scale": 0.3,
        },
    ),
    ADRQN_LONG_RECENT_AUTO_MEAN.variant(
        "adrqn_long_recent_auto_tail_mean",
        "`adrqn_long_recent_auto_mean` with the steps 10-31 of each 32-step start window weighed by 0.45 and its "
        "first 10 steps as before (`episode_start_weight_scale=0.45, episode_start_head_scale=1 / 0.45`): the other "
        "half of a two-by-two with `adrqn_long_recent_auto_half_mean` (both parts 0.45) and "
        "`adrqn_long_recent_auto_head_mean` (the first 10 steps 0.3); previous action through `PrevActionWrapper`",
        replay_buffer_kwargs={
            **ADRQN_LONG_RECENT_AUTO_MEAN.kwargs["replay_buffer_kwargs"],
            "episode_start_weight_scale": 0.45,
            "episode_start_head_scale": 1 / 0.45,
        },
    ),
    ADRQN_DEFAULTS.variant(
        "adrqn_long_starts5_mean",
        "`adrqn_long_starts25_mean` with a twentieth of each batch from episode starts throughout (`replay_buffer_kwargs="
        'dict(episode_start_fraction=0.05, episode_start_length=32, episode_start_weight="mean")`: 61 windows of 10 '
        "steps and 3 of 32), about the share `adrqn_long_recent_auto_mean` chose on flickering CartPole after 10k "
        "steps, without its larger share early on; previous action through `PrevActionWrapper`",
        replay_buffer_kwargs={"episode_start_fraction": 0.05, "episode_start_length": 32, "episode_start_weight": "mean"},
    ),
)
ALGOS: dict[str, Algo] = {
    algo.name: _uniform(_one_step(algo))
    for algo in (
        ADRQN_DEFAULTS,
        ADRQN_DEFAULTS.variant(
            "adrqn_zero_state",
            "sb3_adrqn `ADRQN`, library defaults but training windows from a zero state (`stored_state=False`: the "
            "paper's, and the class default until the stored state), previous action through `PrevActionWrapper`",
            **ZERO_STATE,
        ),
        Algo(
            "adrqn_0.2",
            "sb3_adrqn `ADRQN` with the class defaults of 0.2.0 (an update of 32 windows every 4 steps, the target "
            "copied every 500, no weight averaging), previous action through `PrevActionWrapper`",
            prev_action=True,
            model_class="ADRQN",
            kwargs=dict(DEFAULTS_0_2),
        ),
        Algo(
            "adrqn_0.2_avg",
            "`adrqn_0.2` plus weight averaging for the greedy policy (`average_tau=0.0005`: the same training run, "
            "evaluated with a Polyak average of the online weights)",
            prev_action=True,
            model_class="ADRQN",
            kwargs={**DEFAULTS_0_2, "average_tau": 0.0005},
        ),
        Algo(
            "adrqn_dq",
            "sb3_adrqn `ADRQN`, library defaults plus double Q-learning (`double_q=True`), previous action through "
            "`PrevActionWrapper`",
            prev_action=True,
            model_class="ADRQN",
            kwargs={"double_q": True},
        ).with_zero_state(),
        ADRQN_DEFAULTS.with_layer_norm().with_zero_state(),
        ADRQN_DEFAULTS.variant(
            "adrqn_stored_state",
            "sb3_adrqn `ADRQN`, library defaults plus R2D2's stored state with a burn-in (`stored_state=True, "
            "burn_in=10`: each training window starts from the acting-time LSTM state of the step 10 steps before it, "
            "warmed up over those 10 steps), previous action through `PrevActionWrapper`",
            stored_state=True,
            burn_in=10,
        ),
        ADRQN_DEFAULTS.variant(
            "adrqn_stored_state_no_burn_in",
            "sb3_adrqn `ADRQN`, library defaults plus R2D2's stored state without a burn-in (`stored_state=True`: each "
            "training window starts from the acting-time LSTM state of its first step; no extra computation), "
            "previous action through `PrevActionWrapper`",
            stored_state=True,
        ),
        ADRQN_DEFAULTS.variant(
            "adrqn_n1",
            "sb3_adrqn `ADRQN`, library defaults but one-step targets (`n_steps=1`: the class default until 3-step "
            "returns; stored state), previous action through `PrevActionWrapper`",
            n_steps=1,
        ),
        ADRQN_DEFAULTS.variant(
            "adrqn_stored_state_ln",
            f"sb3_adrqn `ADRQN`, library defaults (stored state) plus {LAYER_NORM_TEXT}, previous action through "
            "`PrevActionWrapper`",
            policy_kwargs={"layer_norm": True},
        ),
        ADRQN_WINDOW32,
        ADRQN_WINDOW32.variant(
            "adrqn_window32_noavg",
            "`adrqn_window32` with the greedy policy on the online weights (`average_tau=0`: no weight average)",
            average_tau=0.0,
        ),
        ADRQN_WINDOW32.variant(
            "adrqn_window32_per",
            "`adrqn_window32` with prioritised sequence replay (`prioritized=True`: windows drawn by their TD errors, "
            "R2D2's mixture)",
            prioritized=True,
        ),
        ADRQN_WINDOW32.variant(
            "adrqn_starts32",
            "`adrqn_window32` with half of each batch from windows that begin at an episode's first step "
            "(`replay_buffer_kwargs=dict(episode_start_fraction=0.5)`: whole T-maze episodes, cue and junction "
            "together)",
            replay_buffer_kwargs={"episode_start_fraction": 0.5},
        ),
        ADRQN_EPISODES,
        ADRQN_EPISODES.variant(
            "adrqn_episodes_dq",
            "`adrqn_episodes` with double Q-learning (`double_q=True`): against the overestimated value of waiting, "
            "a self-loop that bootstraps from its own max",
            double_q=True,
        ),
        ADRQN_EPISODES.variant(
            "adrqn_episodes_explore",
            "`adrqn_episodes` exploring longer and more: ε from 1 to 0.1 over half the budget (`exploration_fraction="
            "0.5, exploration_final_eps=0.1`; the defaults: to 0.02 over a fifth), so the junction and both arms keep "
            "being tried while the memory forms",
            exploration_fraction=0.5,
            exploration_final_eps=0.1,
        ),
        DRQN_DEFAULTS,
        DRQN_DEFAULTS.variant(
            "drqn_zero_state",
            "sb3_adrqn `DRQN`, library defaults but training windows from a zero state (`stored_state=False`, as "
            "`adrqn_zero_state`)",
            **ZERO_STATE,
        ),
        DRQN_DEFAULTS.variant(
            "drqn_stored_state_no_burn_in",
            "sb3_adrqn `DRQN`, library defaults plus R2D2's stored state without a burn-in (`stored_state=True`, as "
            "`adrqn_stored_state_no_burn_in`)",
            stored_state=True,
        ),
        DRQN_DEFAULTS.variant(
            "drqn_stored_state",
            "sb3_adrqn `DRQN`, library defaults plus R2D2's stored state with a burn-in (`stored_state=True, "
            "burn_in=10`, as `adrqn_stored_state`)",
            stored_state=True,
            burn_in=10,
        ),
        DRQN_DEFAULTS.variant(
            "drqn_n1",
            "sb3_adrqn `DRQN`, library defaults but one-step targets (`n_steps=1`, as `adrqn_n1`)",
            n_steps=1,
        ),
        DRQN_DEFAULTS.with_layer_norm().with_zero_state(),
        Algo(
            "drqn_0.2",
            "sb3_adrqn `DRQN` with the class defaults of 0.2.0 (observations only)",
            model_class="DRQN",
            kwargs=dict(DEFAULTS_0_2),
        ),
        DDRQN_DEFAULTS,
        DDRQN_DEFAULTS.variant(
            "ddrqn_n1",
            "sb3_adrqn `DDRQN`, library defaults but one-step targets (`n_steps=1`, as `adrqn_n1`), previous action "
            "through `PrevActionWrapper`",
            n_steps=1,
        ),
        replace(
            DDRQN_DEFAULTS.with_layer_norm(),
            description="sb3_adrqn `DDRQN` with layer normalisation given explicitly (`policy_kwargs=dict(layer_norm="
            "True)`): the same computation as `ddrqn`, whose default has it since 0.3.0; the name of the runs made "
            "before, previous action through `PrevActionWrapper`",
        ).with_zero_state(),
        replace(
            DDRQN_DEFAULTS.with_layer_norm(False),
            description="sb3_adrqn `DDRQN`, library defaults without layer normalisation (`policy_kwargs=dict("
            "layer_norm=False)`: DDRQN's network until 0.3.0 made it the default), previous action through "
            "`PrevActionWrapper`",
        ).with_zero_state(),
        Algo("rppo", "sb3-contrib `RecurrentPPO`, library defaults, 8 envs", n_envs=8),
        Algo(
            "rppo_zoo",
            "sb3-contrib `RecurrentPPO` with the RL Zoo's tuned `CartPoleNoVel-v1` entry (ppo_lstm.yml: "
            "its n_envs and VecNormalize included)",
            n_envs=8,
            tasks=("CartPoleNoVel-v1",),
        ),
        Algo("dqn", "SB3 `DQN`, library defaults, no frame stack (memoryless)"),
        Algo("dqn_stack4", "SB3 `DQN`, library defaults, `VecFrameStack(n_stack=4)`", frame_stack=4),
    )
} | {algo.name: _uniform(algo) for algo in SINCE_THREE_STEP}
ALGOS.update((algo.name, algo) for algo in SINCE_PRIORITIZED)  # as they are: measured on today's defaults
#: Pairs ``(X, Y)`` whose probability of improvement P(X > Y) the report gives.
IMPROVEMENT_PAIRS = (
    ("adrqn", "drqn"),
    ("adrqn", "ddrqn"),
    ("adrqn", "rppo"),
    ("adrqn", "rppo_zoo"),
    ("adrqn", "adrqn_0.2"),
    ("adrqn_dq", "adrqn"),
    ("adrqn", "adrqn_uniform"),
    ("drqn", "drqn_uniform"),
    ("ddrqn", "ddrqn_uniform"),
    ("adrqn", "adrqn_n1"),
    ("drqn", "drqn_n1"),
    ("ddrqn", "ddrqn_n1"),
    ("adrqn_munchausen", "adrqn_uniform"),
    ("adrqn_seq32", "adrqn_uniform"),
    ("adrqn_ln", "adrqn"),
    ("drqn_ln", "drqn"),
    ("ddrqn", "ddrqn_noln"),
    ("ddrqn_ln", "ddrqn_noln"),
    ("adrqn_ln", "drqn_ln"),
    ("adrqn_0.2", "drqn_0.2"),
    ("adrqn_0.2_avg", "adrqn_0.2"),
    ("adrqn_window32", "adrqn"),
    ("adrqn_window32_noavg", "adrqn_window32"),
    ("adrqn_window32_per", "adrqn_window32"),
    ("adrqn_starts32", "adrqn_window32"),
    ("adrqn_episodes", "adrqn_window32"),
    ("adrqn_episodes", "adrqn"),
    ("adrqn_episodes_dq", "adrqn_episodes"),
    ("adrqn_episodes_explore", "adrqn_episodes"),
    ("adrqn", "dqn_stack4"),
)


def zoo_schedule(value: str) -> Any:
    """
    The RL Zoo's schedule strings: ``"lin_<x>"`` is a linear schedule from ``x`` (at the start) to 0.

    :param value: The string, e.g. ``"lin_1e-3"``.
    :return: A schedule of the progress remaining (SB3's ``LinearSchedule``).
    """
    from stable_baselines3.common.utils import LinearSchedule

    schedule, _, start = value.partition("_")
    if schedule != "lin":
        raise ValueError(f"Unknown schedule {value!r}")
    return LinearSchedule(float(start), 0.0, 1.0)


def zoo_hyperparams(entry: tuple[str, str] = ZOO_ENTRY) -> tuple[dict[str, Any], int, dict[str, Any] | None]:
    """
    An RL Zoo entry read from the ``hyperparams/`` YAML files that rl_zoo3 ships, converted as the Zoo's
    ``ExperimentManager`` does: ``lin_<x>`` strings become linear schedules from ``x`` to 0, ``policy_kwargs``
    strings are evaluated (with ``nn`` = ``torch.nn``), ``normalize`` becomes ``VecNormalize`` keyword arguments with
    the entry's ``gamma``; ``n_timesteps`` is dropped (the suite sets the budget). rl_zoo3 itself is not imported.

    :param entry: ``(file name, env id)``.
    :return: ``(model keyword arguments incl. "policy", n_envs, VecNormalize kwargs or None)``.
    """
    import torch as th
    import yaml

    spec = importlib.util.find_spec("rl_zoo3")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(
            f"the RL Zoo entry {entry} is read from rl_zoo3's hyperparameter files: pip install 'sb3-adrqn[zoo]'"
        )
    path = Path(next(iter(spec.submodule_search_locations))) / "hyperparams" / entry[0]
    hyperparams = dict(yaml.safe_load(path.read_text())[entry[1]])
    for unsupported in ("frame_stack", "env_wrapper", "vec_env_wrapper", "callback", "env_kwargs"):
        if unsupported in hyperparams:
            raise ValueError(f"{path} [{entry[1]}] uses {unsupported}, which the suite does not apply")
    hyperparams.pop("n_timesteps", None)
    n_envs = int(hyperparams.pop("n_envs", 1))
    normalize = hyperparams.pop("normalize", False)
    normalize_kwargs: dict[str, Any] | None = None
    if normalize:
        normalize_kwargs = dict(normalize) if isinstance(normalize, dict) else {}
        if isinstance(normalize, str):
            normalize_kwargs = eval(normalize)  # the Zoo's own convention, e.g. "dict(norm_obs=False)"
        if "gamma" in hyperparams:
            normalize_kwargs["gamma"] = hyperparams["gamma"]
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if isinstance(hyperparams.get(key), str):
            hyperparams[key] = zoo_schedule(hyperparams[key])
    if isinstance(hyperparams.get("policy_kwargs"), str):
        hyperparams["policy_kwargs"] = eval(hyperparams["policy_kwargs"], {"nn": th.nn, "th": th, "dict": dict})
    return hyperparams, n_envs, normalize_kwargs


def build(algo: str, task: str, seed: int, device: str = "cpu") -> tuple[Any, Any, dict[str, Any]]:
    """
    The model of ``algo`` on ``task`` with its library defaults, and a separately seeded one-env eval env.

    Policies: ``MlpLstmPolicy`` for the recurrent algorithms, ``MlpPolicy`` for DQN, on every task. On MinAtar's
    10×10 frames the default convolutional trunks (the Nature CNN of SB3/sb3-contrib, the ADRQN paper's CNN) do not
    fit (their 8×8 stride-4 kernels need about 36×36 pixels), so every algorithm flattens the frames instead of any
    of them getting a hand-picked CNN.

    :param algo: A key of :data:`ALGOS`.
    :param task: A key of :data:`TASKS`.
    :param seed: Seed of the model and of the training envs (``seed + rank``); the eval env gets ``EVAL_SEED + seed``.
    :param device: Torch device (``"cpu"``: these networks are small, and one-step acting is faster on a CPU).
    :return: ``(model, eval_env, settings)``, ``settings`` saying what was passed beyond the env and the seed.
    """
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

    from sb3_adrqn.wrappers import PrevActionWrapper

    spec, env_id = ALGOS[algo], TASKS[task].env_id
    kwargs: dict[str, Any] = dict(spec.kwargs)
    n_envs, normalize_kwargs = spec.n_envs, None
    if algo == "rppo_zoo":
        kwargs, n_envs, normalize_kwargs = zoo_hyperparams()
    wrapper = PrevActionWrapper if spec.prev_action else None
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed, wrapper_class=wrapper)
    eval_env = make_vec_env(env_id, n_envs=1, seed=EVAL_SEED + seed, wrapper_class=wrapper)
    if spec.frame_stack:
        env, eval_env = VecFrameStack(env, spec.frame_stack), VecFrameStack(eval_env, spec.frame_stack)
    if normalize_kwargs is not None:
        env = VecNormalize(env, **normalize_kwargs)
        eval_env = VecNormalize(eval_env, **{**normalize_kwargs, "training": False, "norm_reward": False})
    model: BaseAlgorithm
    cls = algo_class(algo)
    if spec.model_class is not None:
        if isinstance(kwargs.get("learning_rate"), str):  # an RL Zoo schedule string, "lin_<x>"
            kwargs["learning_rate"] = zoo_schedule(kwargs["learning_rate"])
        model = cls("MlpLstmPolicy", env, seed=seed, device=device, **kwargs)
    elif algo in ("rppo", "rppo_zoo"):
        policy = kwargs.pop("policy", "MlpLstmPolicy")
        model = cls(policy, env, seed=seed, device=device, **kwargs)
        if kwargs:
            kwargs["policy"] = policy  # the Zoo entry's, for the record
    else:
        model = cls("MlpPolicy", env, seed=seed, device=device)
    settings = {
        "n_envs": n_envs,
        "prev_action": spec.prev_action,
        "frame_stack": spec.frame_stack,
        "vec_normalize": normalize_kwargs,
        "hyperparameters": {k: repr(v) for k, v in kwargs.items()},
    }
    return model, eval_env, settings


# ----------------------------------------------------------------------------------------------------------------------
# Evaluation and one run


def greedy_evaluation(model: Any, eval_env: Any, episodes: int, seed: int) -> dict[str, Any]:
    """
    ``episodes`` greedy episodes (``deterministic=True``) through SB3's ``evaluate_policy`` (which carries the
    recurrent state and ``episode_start``), the eval env seeded with ``seed`` first; Monitor returns (unnormalised).

    :return: ``mean_return``, ``std_return``, ``success_rate`` (``None`` when the env reports no ``is_success``),
        and the per-episode ``returns`` and ``lengths``.
    """
    from stable_baselines3.common.evaluation import evaluate_policy

    successes: list[bool] = []

    def collect(local_vars: dict[str, Any], _: dict[str, Any]) -> None:
        if local_vars["done"] and local_vars["info"].get("is_success") is not None:
            successes.append(bool(local_vars["info"]["is_success"]))

    eval_env.seed(seed)
    # return_episode_rewards=True: the per-episode lists (not the mean and std).
    returns, lengths = cast(
        tuple[list[float], list[int]],
        evaluate_policy(
            model, eval_env, n_eval_episodes=episodes, deterministic=True, return_episode_rewards=True, callback=collect
        ),
    )
    return {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "success_rate": float(np.mean(successes)) if successes else None,
        "returns": [float(r) for r in returns],
        "lengths": [int(n) for n in lengths],
    }


def task_score(task: Task, evaluation: dict[str, Any]) -> float:
    """The task's score of an evaluation: its success rate or its mean return."""
    return float(evaluation["success_rate"] if task.metric == "success" else evaluation["mean_return"])


def _make_eval_callback(eval_env: Any, task: Task, eval_freq: int, episodes: int, seed: int, curve_path: Path) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import sync_envs_normalization

    class CurveCallback(BaseCallback):
        """Greedy evaluations whenever the step count passes a multiple of ``eval_freq`` (whatever ``n_envs``),
        appended to ``curve.csv``; their time is kept apart from the training time."""

        def __init__(self) -> None:
            super().__init__()
            self.next_eval = eval_freq
            self.evaluations: list[dict[str, Any]] = []
            self.eval_seconds = 0.0
            with open(curve_path, "w", newline="") as f:
                csv.writer(f).writerow(["timesteps", "score", "mean_return", "std_return", "success_rate"])

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.evaluate()
                while self.next_eval <= self.num_timesteps:
                    self.next_eval += eval_freq
            return True

        def evaluate(self) -> dict[str, Any]:
            start = time.perf_counter()
            if self.model.get_vec_normalize_env() is not None:
                sync_envs_normalization(self.training_env, eval_env)
            result = greedy_evaluation(self.model, eval_env, episodes, seed)
            point = {
                "timesteps": int(self.num_timesteps),
                "score": task_score(task, result),
                **{k: result[k] for k in ("mean_return", "std_return", "success_rate")},
            }
            self.evaluations.append(point)
            with open(curve_path, "a", newline="") as f:
                csv.writer(f).writerow(
                    [
                        point[k] if point[k] is not None else ""
                        for k in ("timesteps", "score", "mean_return", "std_return", "success_rate")
                    ]
                )
            self.eval_seconds += time.perf_counter() - start
            return point

    return CurveCallback()


def effective_hyperparameters(model: Any) -> dict[str, Any]:
    """
    What a run trained with, defaults included: every constructor argument of the algorithm that the model keeps as
    an attribute, and the policy's constructor parameters (the resolved network sizes among them), as JSON values
    (classes and other objects by name).
    """
    import inspect

    def plain(value: Any) -> Any:
        if value is None or isinstance(value, (bool, int, float, str)):
            return value
        if isinstance(value, (np.integer, np.floating, np.bool_)):
            return value.item()
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, type):
            return f"{value.__module__}.{value.__qualname__}"
        return repr(value)

    skip = {"policy", "env", "tensorboard_log", "verbose", "device", "_init_setup_model", "policy_kwargs"}
    algorithm = {
        name: plain(getattr(model, name))
        for name in inspect.signature(type(model).__init__).parameters
        if name not in skip and name != "self" and hasattr(model, name)
    }
    policy_skip = {"observation_space", "action_space", "lr_schedule", "features_extractor"}
    policy = {k: plain(v) for k, v in model.policy._get_constructor_parameters().items() if k not in policy_skip}
    return {"algorithm": algorithm, "policy": policy}


def versions() -> dict[str, str]:
    """Versions of Python and the libraries that shape the results."""
    import importlib.metadata as md

    from sb3_adrqn.version import __version__

    out = {"python": platform.python_version()}
    for name in ("numpy", "torch", "gymnasium", "stable_baselines3", "sb3_contrib", "minatar", "ray"):
        try:
            out[name] = md.version(name.replace("_", "-"))
        except md.PackageNotFoundError:
            continue
    # The code that ran, not the metadata of an install: an editable install keeps the version it was installed at.
    out["sb3_adrqn"] = __version__
    return out


def machine() -> dict[str, Any]:
    """
    The machine a run or report was made on (no host name). A seeded run repeats bit for bit on one machine, not on
    another CPU: the CPU model and the vector instructions torch's kernels use (``cpu_capability``) say which runs can.
    """
    import torch as th

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_capability": th.backends.cpu.get_cpu_capability(),
        "cpu_count": os.cpu_count(),
        "torch_threads": th.get_num_threads(),
    }


def _cpu_text(mach: dict[str, Any]) -> str:
    """`` (model, kernels)`` of a recorded :func:`machine`, or nothing where it predates them."""
    known = [mach[key] for key in ("cpu_model", "cpu_capability") if mach.get(key)]
    return f" ({', '.join(known)})" if known else ""


def cpu_model(cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """The CPU's model name (Linux's ``/proc/cpuinfo``), else ``platform.processor()`` or ``"unknown"``."""
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_dir(output: str | Path, task: str, algo: str, seed: int) -> Path:
    return Path(output) / TASKS[task].dirname / algo / f"seed{seed}"


def run_one(
    task: str,
    algo: str,
    seed: int,
    output: str,
    budget: int,
    eval_freq: int,
    eval_episodes: int,
    final_episodes: int,
    device: str = "cpu",
    save_model: bool = False,
) -> dict[str, Any]:
    """
    Train ``algo`` on ``task`` for ``budget`` env steps with greedy evaluations every ``eval_freq`` steps, then a
    final evaluation; write ``curve.csv`` and ``result.json`` (and ``model.zip`` with ``save_model``: about 34 MB
    for the library-default ADRQN) into a fresh run folder (whatever was there is removed first: a run without
    ``done.json`` is redone from scratch). :func:`run_jobs` writes ``done.json``.

    :return: A summary (final score, best curve score, timings) that goes into ``done.json``.
    """
    spec = TASKS[task]
    folder = run_dir(output, task, algo, seed)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    start = time.perf_counter()
    model, eval_env, settings = build(algo, task, seed, device=device)
    callback = _make_eval_callback(eval_env, spec, eval_freq, eval_episodes, EVAL_SEED + seed, folder / "curve.csv")
    learn_start = time.perf_counter()
    model.learn(budget, callback=callback)
    learn_seconds = time.perf_counter() - learn_start
    if model.get_vec_normalize_env() is not None:
        from stable_baselines3.common.vec_env import sync_envs_normalization

        sync_envs_normalization(model.get_env(), eval_env)
    final_start = time.perf_counter()
    final = greedy_evaluation(model, eval_env, final_episodes, FINAL_SEED + seed)
    final_seconds = time.perf_counter() - final_start
    if save_model:
        try:
            model.save(folder / "model.zip")
            if model.get_vec_normalize_env() is not None:
                model.get_vec_normalize_env().save(str(folder / "vecnormalize.pkl"))
        except Exception as exc:  # noqa: BLE001 - the scores matter more than the saved model
            warnings.warn(f"{folder}: the model was not saved ({type(exc).__name__}: {exc})")
    train_seconds = learn_seconds - callback.eval_seconds
    curve = callback.evaluations
    result = {
        "task": task,
        "algo": algo,
        "seed": seed,
        "budget": budget,
        "num_timesteps": int(model.num_timesteps),
        "eval_freq": eval_freq,
        "eval_episodes": eval_episodes,
        "final_episodes": final_episodes,
        "metric": spec.metric,
        "final_score": task_score(spec, final),
        "final": final,
        "best_score": max((p["score"] for p in curve), default=task_score(spec, final)),
        "curve": curve,
        "train_seconds": train_seconds,
        "eval_seconds": callback.eval_seconds + final_seconds,
        "wall_seconds": time.perf_counter() - start,
        "steps_per_second": model.num_timesteps / train_seconds if train_seconds > 0 else math.nan,
        "settings": settings,
        "hyperparameters": effective_hyperparameters(model),
        "device": device,
        "versions": versions(),
        "machine": machine(),
    }
    write_json_atomic(folder / "result.json", result)
    return {k: result[k] for k in ("final_score", "best_score", "num_timesteps", "steps_per_second", "wall_seconds")}


# ----------------------------------------------------------------------------------------------------------------------
# The study


def algo_class(algo: str) -> type:
    """The class that :func:`build` trains for ``algo``."""
    if ALGOS[algo].model_class is not None:
        import sb3_adrqn

        return cast(type, getattr(sb3_adrqn, cast(str, ALGOS[algo].model_class)))
    if algo in ("rppo", "rppo_zoo"):
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO
    from stable_baselines3 import DQN

    return DQN


@functools.cache
def _algo_settings_json(algo: str) -> str:
    spec, cls = ALGOS[algo], algo_class(algo)
    defaults = {
        name: parameter.default
        for name, parameter in inspect.signature(cls).parameters.items()
        if parameter.default is not inspect.Parameter.empty
    }
    settings: dict[str, Any] = {
        "class": f"{cls.__module__}.{cls.__qualname__}",
        "defaults": defaults,
        "kwargs": spec.kwargs,
        "n_envs": spec.n_envs,
        "prev_action": spec.prev_action,
        "frame_stack": spec.frame_stack,
    }
    if spec.model_class is not None:
        # What the class's policy_kwargs resolve to on vector observations (set in ADRQN.__init__ and the policy,
        # not in the signature), so that a change of them also redoes the runs.
        from gymnasium import spaces

        from sb3_adrqn.adrqn.adrqn import ADRQN
        from sb3_adrqn.adrqn.policies import VECTOR_SIZES, default_layer_norm

        action_input = cast(type[ADRQN], cls).default_action_input
        settings["vector_policy_defaults"] = {
            **VECTOR_SIZES,
            "layer_norm": default_layer_norm(spaces.Box(-1.0, 1.0, (1,)), None, action_input),  # type: ignore[arg-type]
        }
    if algo == "rppo_zoo":
        try:
            kwargs, n_envs, normalize = zoo_hyperparams()
            settings["zoo_entry"] = {"entry": list(ZOO_ENTRY), "kwargs": kwargs, "n_envs": n_envs, "normalize": normalize}
        except ImportError:  # the run itself needs rl_zoo3 and says so
            settings["zoo_entry"] = {"entry": list(ZOO_ENTRY)}
    return json.dumps(settings, sort_keys=True, default=repr)


def algo_settings(algo: str) -> dict[str, Any]:
    """
    What a run of ``algo`` trains with beyond its task and seed: the class, the defaults of its signature, the
    entry's own keyword arguments and env settings (and the RL Zoo entry it reads). Part of each run's config, so
    that a rerun after a library default or an entry changed trains again instead of taking the finished run made
    with other settings for this one.
    """
    return cast(dict[str, Any], json.loads(_algo_settings_json(algo)))


def run_config(
    task: str, algo: str, seed: int, budget_scale: float = 1.0, eval_episodes: int | None = None, device: str = "cpu"
) -> dict[str, Any]:
    """
    The settings of one run (its ``done.json`` must have been written with the same, or the run is redone): the
    task's budget and evaluations, and the algorithm's settings (:func:`algo_settings`).
    """
    spec = TASKS[task]
    return {
        "task": task,
        "algo": algo,
        "seed": seed,
        "device": device,
        "budget": max(1, round(spec.budget * budget_scale)),
        "eval_freq": max(1, round(spec.eval_freq * budget_scale)),
        "eval_episodes": eval_episodes or spec.eval_episodes,
        "final_episodes": eval_episodes or spec.final_episodes,
        "settings": algo_settings(algo),
    }


def suite_jobs(
    output: str | Path,
    tasks: Sequence[str],
    algos: Sequence[str],
    seeds: Sequence[int],
    budget_scale: float = 1.0,
    eval_episodes: int | None = None,
    device: str = "cpu",
    save_models: bool = False,
) -> list[Job]:
    """One :class:`Job` per ``(task, algo, seed)`` that the algorithm runs on, the longest budgets first."""
    jobs = []
    for task in tasks:
        for algo in algos:
            if not ALGOS[algo].runs_on(task):
                continue
            for seed in seeds:
                config = run_config(task, algo, seed, budget_scale, eval_episodes, device)
                run_kwargs = {k: v for k, v in config.items() if k != "settings"}  # build() applies the settings
                kwargs = dict(run_kwargs, output=str(output), save_model=save_models)
                jobs.append(
                    Job(run_one, kwargs, run_dir(output, task, algo, seed) / "done.json", config, f"{task}/{algo}/seed{seed}")
                )
    return sorted(jobs, key=lambda job: -job.config["budget"])  # stable: the given order within a budget


def run_suite(
    output: str | Path = "runs/suite",
    tasks: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
    seeds: Sequence[int] = range(5),
    budget_scale: float = 1.0,
    workers: int = 2,
    address: str | None = None,
    eval_episodes: int | None = None,
    device: str = "cpu",
    save_models: bool = False,
    command: str | None = None,
    log: Callable[[str], None] | None = print,
) -> JobsReport:
    """
    Run the study (finished runs are skipped) and record the invocation in ``<output>/suite.json``: when it starts
    (``finished_at`` ``None``, so that an interrupted invocation still names the command of the runs it finished) and
    again, completed with what ran, when it ends.

    :param output: Root of the run folders.
    :param tasks: Keys of :data:`TASKS` (default: all).
    :param algos: Keys of :data:`ALGOS` (default: all); an algorithm runs only on its tasks (``rppo_zoo``).
    :param seeds: The seeds.
    :param budget_scale: Multiplies every task's budget and evaluation interval (quick runs).
    :param workers: Local Ray CPUs (parallel runs).
    :param address: Ray cluster address instead of a local Ray.
    :param eval_episodes: Episodes of every evaluation, curve and final (default: each task's).
    :param device: Torch device of the models.
    :param save_models: Also save each run's final model (``model.zip``).
    :param command: The command line, for the report.
    :param log: Progress lines.
    """
    tasks, algos, seeds = list(tasks or TASKS), list(algos or ALGOS), list(seeds)
    unknown = [t for t in tasks if t not in TASKS] + [a for a in algos if a not in ALGOS]
    if unknown:
        raise ValueError(f"Unknown tasks or algorithms: {unknown}")
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    manifest: dict[str, Any] = {
        "command": command,
        "tasks": tasks,
        "algos": algos,
        "seeds": seeds,
        "budget_scale": budget_scale,
        "eval_episodes": eval_episodes,
        "workers": workers,
        "address": address,
        "device": device,
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "finished_at": None,
        "id": f"{os.getpid()}-{time.time_ns()}",
        "machine": machine(),
        "versions": versions(),
    }
    write_json_atomic(output / "suite.json", {"invocations": [*read_manifest(output), manifest]})
    jobs = suite_jobs(output, tasks, algos, seeds, budget_scale, eval_episodes, device, save_models)
    report = run_jobs(jobs, workers=workers, address=address, raise_errors=False, log=log)
    manifest.update(
        finished_at=time.strftime("%Y-%m-%dT%H:%M:%S"), ran=len(report.ran), skipped=len(report.skipped), failed=report.failed
    )
    # Read again: another invocation on the same output may have been recorded meanwhile.
    others = [inv for inv in read_manifest(output) if inv.get("id") != manifest["id"]]
    write_json_atomic(output / "suite.json", {"invocations": [*others, manifest]})
    return report


def read_manifest(output: str | Path) -> list[dict[str, Any]]:
    """The invocations of :func:`run_suite` recorded in ``<output>/suite.json``, oldest first."""
    path = Path(output) / "suite.json"
    return json.loads(path.read_text()).get("invocations", []) if path.exists() else []


def current_settings(invocations: list[dict[str, Any]]) -> dict[str, Any] | None:
    """
    What the latest invocation asked for, with the tasks, algorithms and seeds of every invocation made with the same
    budget scale, episodes and device (several invocations can fill one study).
    """
    if not invocations:
        return None
    last, same = invocations[-1], _with_latest_settings(invocations)
    return {
        **last,
        "tasks": [t for t in TASKS if any(t in inv["tasks"] for inv in same)],
        "algos": [a for a in ALGOS if any(a in inv["algos"] for inv in same)],
        "seeds": sorted({s for inv in same for s in inv["seeds"]}),
    }


def _with_latest_settings(invocations: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The invocations made with the budget scale, episodes and device of the latest one (which fill one study)."""

    def settings(inv: dict[str, Any]) -> tuple[Any, ...]:
        return inv["budget_scale"], inv["eval_episodes"], inv["device"]

    return [inv for inv in invocations if settings(inv) == settings(invocations[-1])] if invocations else []


def asked_runs(invocations: list[dict[str, Any]]) -> set[tuple[str, str, int]]:
    """
    The ``(task, algorithm, seed)`` runs that the invocations made with the latest settings (as :func:`current_settings`
    groups them) asked for: in a folder that holds several studies, the seeds of one pair are those its own invocations
    named, not every seed of the folder.

    :param invocations: The invocations of ``suite.json`` (:func:`read_manifest`).
    """
    return {
        (task, algo, int(seed))
        for inv in _with_latest_settings(invocations)
        for task in inv["tasks"]
        for algo in inv["algos"]
        for seed in inv["seeds"]
    }


def commands_for(invocations: list[dict[str, Any]], runs: list[dict[str, Any]]) -> list[str]:
    """
    The commands, oldest first and each once, of the invocations made with the latest settings (as
    :func:`current_settings` groups them) that asked for one of the ``(task, algorithm)`` pairs of ``runs``: a report
    of some of the runs under an output folder names what made those, not every study the folder holds.

    :param invocations: The invocations of ``suite.json`` (:func:`read_manifest`).
    :param runs: The runs the report covers (:func:`load_runs`, narrowed).
    """
    made = {(r["task"], r["algo"]) for r in runs}
    return list(
        dict.fromkeys(
            inv["command"]
            for inv in _with_latest_settings(invocations)
            if inv.get("command") and any((task, algo) in made for task in inv["tasks"] for algo in inv["algos"])
        )
    )


# ----------------------------------------------------------------------------------------------------------------------
# Aggregation


def load_runs(output: str | Path) -> list[dict[str, Any]]:
    """The ``result.json`` of every finished run under ``output`` (those with a ``done.json``)."""
    runs = []
    for done in sorted(Path(output).glob("*/*/seed*/done.json")):
        path = done.parent / "result.json"
        if path.exists():
            runs.append(json.loads(path.read_text()))
    return runs


def random_score(task: str, cache: str | Path | None = None, episodes: int = 100, seed: int = RANDOM_SEED) -> float:
    """
    The task's normalisation 0: its fixed ``random_score``, or the mean score of a uniformly random policy over
    ``episodes`` episodes (seeded), cached in the JSON file ``cache``.
    """
    spec = TASKS[task]
    if spec.random_score is not None:
        return spec.random_score
    key = f"{task}|episodes={episodes}|seed={seed}"
    cached = json.loads(Path(cache).read_text()) if cache and Path(cache).exists() else {}
    if key in cached:
        return float(cached[key])
    import gymnasium as gym

    import sb3_adrqn  # noqa: F401  (registers the ids)

    env = gym.make(spec.env_id)
    env.action_space.seed(seed)
    scores = []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        info: dict[str, Any]
        total, done, info = 0.0, False, {}
        while not done:
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            total += float(reward)
            done = terminated or truncated
        scores.append(float(info.get("is_success", False)) if spec.metric == "success" else total)
    value = float(np.mean(scores))
    if cache:
        cached[key] = value
        write_json_atomic(cache, cached)
    return value


def normalise(score: float | np.ndarray, random: float, maximum: float) -> float | np.ndarray:
    """``(score - random) / (maximum - random)``: 0 at the random policy, 1 at the reference maximum."""
    return (np.asarray(score, dtype=float) - random) / (maximum - random)


def import_rliable() -> tuple[Any, Any, Any]:
    """``rliable``'s ``library``, ``metrics`` and ``plot_utils`` (the ``suite`` extra installs rliable)."""
    try:
        from rliable import library, metrics, plot_utils
    except ImportError as exc:
        raise ImportError("the POMDP suite's statistics need rliable: pip install 'sb3-adrqn[suite]'") from exc
    return library, metrics, plot_utils


@dataclass
class Aggregate:
    """The rliable aggregates over the tasks that every compared algorithm ran on."""

    algos: list[str]
    tasks: list[str]
    seeds: dict[str, list[int]]
    scores: dict[str, np.ndarray]  # algo -> (runs, tasks) normalised final scores
    point: dict[str, np.ndarray]  # algo -> [IQM, median, mean, optimality gap]
    interval: dict[str, np.ndarray]  # algo -> (2, 4) 95% CIs
    improvement: dict[str, dict[str, Any]]  # "X>Y" -> point, interval, tasks, runs
    missing: list[str]
    excluded_tasks: list[str]
    tau: np.ndarray | None = None
    profiles: dict[str, np.ndarray] | None = None
    profile_cis: dict[str, np.ndarray] | None = None

    METRICS = ("IQM", "Median", "Mean", "Optimality gap")


#: What :func:`probability_of_improvement` scores a run by (:func:`run_score`).
RUN_SCORES = ("final", "early", "late")
#: ``"early"`` scores the greedy curve evaluations in this first share of a run's budget: 30k of CartPole's 50k steps,
#: the mark of the issue's "first evaluation at 500 by 30k".
EARLY_FRACTION = 0.6
#: ``"late"`` scores the final evaluation with the greedy curve evaluations in this last share of the budget: 40k, 45k
#: and 50k of CartPole's 50k steps, so that a run that peaks or dips at its very end is not scored by that moment alone.
LATE_FRACTION = 0.2


def run_score(run: dict[str, Any], score: str = "final") -> float:
    """
    One run's score, in the task's units.

    :param run: A result of :func:`load_runs`.
    :param score: ``"final"``: the final evaluation (the suite's score); ``"early"``: the mean of the greedy curve
        evaluations in the first :data:`EARLY_FRACTION` of the budget, which tells how soon a run learns (an area
        under the start of its learning curve); ``"late"``: the mean of the final evaluation and the curve
        evaluations in the last :data:`LATE_FRACTION` of the budget, each one value, which tells what a run holds at
        the end with less of the noise of one moment (flickering CartPole's curves swing by hundreds between
        neighbouring evaluations).
    :return: The score.
    """
    if score == "final":
        return float(run["final_score"])
    if score == "late":
        start = (1.0 - LATE_FRACTION) * run["budget"]
        return float(np.mean([run["final_score"], *(p["score"] for p in run["curve"] if p["timesteps"] >= start)]))
    if score == "early":
        points = [p["score"] for p in run["curve"] if p["timesteps"] <= EARLY_FRACTION * run["budget"]]
        if not points:
            raise ValueError(
                f"{run['task']}/{run['algo']}/seed{run['seed']} has no curve evaluation in the first "
                f"{EARLY_FRACTION:.0%} of its budget ({run['budget']} steps): no early score"
            )
        return float(np.mean(points))
    raise ValueError(f"score must be one of {RUN_SCORES}, got {score!r}")


def _normalised_table(
    runs: list[dict[str, Any]], randoms: dict[str, float], score: str = "final"
) -> dict[tuple[str, str], dict[int, float]]:
    table: dict[tuple[str, str], dict[int, float]] = {}
    for run in runs:
        spec = TASKS[run["task"]]
        table.setdefault((run["task"], run["algo"]), {})[run["seed"]] = float(
            normalise(run_score(run, score), randoms[run["task"]], spec.max_score)
        )
    return table


def _score_matrices(
    table: dict[tuple[str, str], dict[int, float]], algos: Sequence[str], tasks: Sequence[str]
) -> tuple[dict[str, np.ndarray], dict[str, list[int]], list[str]]:
    """(runs, tasks) matrices over the seeds common to ``algos`` on each task, as many runs on every task."""
    common = {task: sorted(set.intersection(*(set(table.get((task, a), {})) for a in algos))) for task in tasks}
    n_runs = min(len(seeds) for seeds in common.values())
    dropped = [
        f"{task}: seeds {seeds[n_runs:]} not aggregated (other tasks have {n_runs} common seeds)"
        for task, seeds in common.items()
        if len(seeds) > n_runs
    ]
    seeds = {task: common[task][:n_runs] for task in tasks}
    scores = {a: np.array([[table[(task, a)][seeds[task][k]] for task in tasks] for k in range(n_runs)]) for a in algos}
    return scores, seeds, dropped


def _bootstrap(
    rly: Any, score_dict: dict[str, Any], func: Callable[..., np.ndarray], reps: int, seed: int
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """
    ``rliable.library.get_interval_estimates`` for each key of ``score_dict`` apart, each from the same ``seed``: an
    algorithm's (or a pair's) interval depends on its own scores only, not on which others the report holds, and the
    same runs give the same intervals in every report. rliable's ``StratifiedBootstrap`` draws its resamples from
    NumPy's global generator whatever ``random_state`` it is given, so that generator is seeded before each key.
    """
    points: dict[str, np.ndarray] = {}
    intervals: dict[str, np.ndarray] = {}
    for key, value in score_dict.items():
        np.random.seed(seed)
        point, interval = rly.get_interval_estimates({key: value}, func, reps=reps, random_state=np.random.RandomState(seed))
        points[key], intervals[key] = point[key], interval[key]
    return points, intervals


def aggregate(
    runs: list[dict[str, Any]],
    randoms: dict[str, float],
    expected: dict[str, Any] | None = None,
    reps: int = 2000,
    seed: int = 0,
    pairs: Sequence[tuple[str, str]] = IMPROVEMENT_PAIRS,
) -> Aggregate | None:
    """
    Normalised final scores and their rliable aggregates. The compared algorithms are those present that run on
    every task (not ``rppo_zoo``); the aggregate covers the tasks on which all of them have runs, over the seeds they
    have in common (the same number of runs on every task, as the stratified bootstrap needs).

    :param runs: Results of :func:`load_runs`.
    :param randoms: Normalisation 0 per task.
    :param expected: ``tasks``, ``algos`` and ``seeds`` that were asked for (to say what is missing); with ``asked``
        (:func:`asked_runs`), only its ``(task, algorithm, seed)`` triples among them (the seeds asked for each pair,
        not every seed of any invocation).
    :param reps: Bootstrap replications.
    :param seed: Seed of the bootstrap.
    :param pairs: The ``(X, Y)`` pairs whose probability of improvement P(X > Y) to give, each over the tasks where
        both have runs (:data:`IMPROVEMENT_PAIRS` by default).
    :return: ``None`` when no task has runs of every compared algorithm.
    """
    with _rliable_quiet():
        return _aggregate(runs, randoms, expected, reps, seed, pairs)


@contextlib.contextmanager
def _rliable_quiet() -> Iterator[None]:
    """Hide the one warning every rliable bootstrap gives: it hands arch a RandomState, which arch >= 7 deprecates."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
        yield


def probability_of_improvement(
    runs: list[dict[str, Any]],
    randoms: dict[str, float],
    pairs: Sequence[tuple[str, str]],
    reps: int = 2000,
    seed: int = 0,
    score: str = "final",
) -> dict[str, dict[str, Any]]:
    """
    P(X > Y) of the normalised scores for each pair, over the tasks where both have runs (the seeds they share),
    whatever else the runs hold: unlike :func:`aggregate`, a pair of algorithms that run on one task only (the
    T-maze entries) gets its probability too.

    :param runs: Results of :func:`load_runs`.
    :param randoms: Normalisation 0 per task.
    :param pairs: The ``(X, Y)`` pairs.
    :param reps: Bootstrap replications.
    :param seed: Seed of the bootstrap.
    :param score: What a run is scored by (:func:`run_score`): ``"final"`` or ``"early"``.
    :return: ``"X>Y"`` → ``point``, 95% ``interval``, ``tasks``, ``runs`` per task; a pair with no task in common is left
        out.
    """
    if score not in RUN_SCORES:
        raise ValueError(f"score must be one of {RUN_SCORES}, got {score!r}")
    with _rliable_quiet():
        return _improvement(_normalised_table(runs, randoms, score), pairs, reps, seed)


def _have_common_seeds(table: dict[tuple[str, str], dict[int, float]], task: str, names: Sequence[str]) -> bool:
    """Whether every algorithm of ``names`` has a run of ``task`` with one seed in common."""
    return bool(set.intersection(*(set(table.get((task, a), {})) for a in names)))


def _improvement(
    table: dict[tuple[str, str], dict[int, float]], pairs: Sequence[tuple[str, str]], reps: int, seed: int
) -> dict[str, dict[str, Any]]:
    rly, metrics, _ = import_rliable()
    improvement = {}
    for x, y in pairs:
        pair_tasks = [t for t in TASKS if _have_common_seeds(table, t, (x, y))]
        if not pair_tasks:
            continue
        pair_scores, pair_seeds, _ = _score_matrices(table, [x, y], pair_tasks)
        p, ci = _bootstrap(rly, {f"{x}>{y}": (pair_scores[x], pair_scores[y])}, metrics.probability_of_improvement, reps, seed)
        improvement[f"{x}>{y}"] = {
            "point": float(np.asarray(p[f"{x}>{y}"]).reshape(-1)[0]),
            "interval": np.asarray(ci[f"{x}>{y}"]).reshape(-1).tolist(),
            "tasks": pair_tasks,
            "runs": len(next(iter(pair_seeds.values()))),
        }
    return improvement


def _aggregate(
    runs: list[dict[str, Any]],
    randoms: dict[str, float],
    expected: dict[str, Any] | None,
    reps: int,
    seed: int,
    pairs: Sequence[tuple[str, str]],
) -> Aggregate | None:
    rly, metrics, _ = import_rliable()
    table = _normalised_table(runs, randoms)
    present_tasks = [t for t in TASKS if any(task == t for task, _ in table)]
    algos = [a for a in ALGOS if ALGOS[a].tasks is None and any(algo == a for _, algo in table)]
    missing = []
    if expected:
        asked = expected.get("asked")
        for task in expected["tasks"]:
            for algo in expected["algos"]:
                if not ALGOS[algo].runs_on(task):
                    continue
                seeds = expected["seeds"] if asked is None else sorted(s for t, a, s in asked if (t, a) == (task, algo))
                lost = [s for s in seeds if s not in table.get((task, algo), {})]
                if lost:
                    missing.append(f"{task} / {algo}: seeds {lost}")
    if not algos:
        return None

    tasks = [t for t in present_tasks if _have_common_seeds(table, t, algos)]
    excluded = [t for t in present_tasks if t not in tasks]
    if not tasks:
        return None
    scores, seeds, dropped = _score_matrices(table, algos, tasks)
    missing += dropped

    def aggregates(x: np.ndarray) -> np.ndarray:
        return np.array(
            [
                metrics.aggregate_iqm(x),
                metrics.aggregate_median(x),
                metrics.aggregate_mean(x),
                metrics.aggregate_optimality_gap(x),
            ]
        )

    point, interval = _bootstrap(rly, scores, aggregates, reps, seed)
    improvement = _improvement(table, pairs, reps, seed)
    all_scores = np.concatenate([s.reshape(-1) for s in scores.values()])
    low, high = min(0.0, float(np.clip(all_scores.min(), -1.0, 0.0))), max(1.0, float(np.clip(all_scores.max(), 1.0, 2.0)))
    tau = np.linspace(low, high, 81)
    np.random.seed(seed)  # create_performance_profile has no random_state of its own
    profiles, profile_cis = rly.create_performance_profile(scores, tau, reps=reps)
    return Aggregate(algos, tasks, seeds, scores, point, interval, improvement, missing, excluded, tau, profiles, profile_cis)


# ----------------------------------------------------------------------------------------------------------------------
# Report


def _first_at_max(run: dict[str, Any]) -> int | None:
    """The step of the run's first greedy curve evaluation that reached the task's max score."""
    target = TASKS[run["task"]].max_score
    return next((p["timesteps"] for p in run["curve"] if p["score"] >= target), None)


def _stable(run: dict[str, Any], randoms: dict[str, float]) -> bool:
    """Final evaluation at least 0.9 × the best curve evaluation, in normalised scores (a run never above random
    counts as stable)."""
    spec = TASKS[run["task"]]
    final, best = (float(normalise(run[k], randoms[run["task"]], spec.max_score)) for k in ("final_score", "best_score"))
    return best <= 0 or final >= 0.9 * best


def _fmt(x: float, digits: int = 2) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def score_digits(task: str) -> int:
    """Decimals a table gives the task's scores: 2 for success rates and small returns, 1 for returns of 50 or more."""
    spec = TASKS[task]
    return 2 if spec.metric == "success" or abs(spec.max_score) < 50 else 1


def task_table(task: str, runs: list[dict[str, Any]], randoms: dict[str, float]) -> str:
    """The per-task markdown table: final scores, normalised, stability, first eval at max, speed."""
    spec = TASKS[task]
    digits = score_digits(task)
    unit = "success rate" if spec.metric == "success" else "return"
    lines = [
        f"| algorithm | runs | final {unit}: mean ± std | min – max | normalised | best eval (mean) "
        f"| stable (final ≥ 0.9 × best) | first eval at max: median step (seeds) | steps/s | wall min |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for algo in ALGOS:
        mine = sorted((r for r in runs if r["task"] == task and r["algo"] == algo), key=lambda r: r["seed"])
        if not mine:
            continue
        final = np.array([r["final_score"] for r in mine])
        best = np.array([r["best_score"] for r in mine])
        at_max = [s for s in (_first_at_max(r) for r in mine) if s is not None]
        first = f"{int(np.median(at_max))} ({len(at_max)}/{len(mine)})" if at_max else f"— (0/{len(mine)})"
        norm = float(np.mean(normalise(final, randoms[task], spec.max_score)))
        stable = sum(_stable(r, randoms) for r in mine)
        lines.append(
            f"| {algo} | {len(mine)} | {final.mean():.{digits}f} ± {final.std():.{digits}f} "
            f"| {final.min():.{digits}f} – {final.max():.{digits}f} | {norm:.2f} | {best.mean():.{digits}f} "
            f"| {stable}/{len(mine)} | {first} | {np.mean([r['steps_per_second'] for r in mine]):.0f} "
            f"| {np.mean([r['wall_seconds'] for r in mine]) / 60:.1f} |"
        )
    return "\n".join(lines)


#: A matplotlib line style: a name, or ``(offset, (on, off, ...))`` dashes.
LineStyle = str | tuple[int, tuple[int, ...]]
#: The colour groups of :func:`algo_color`, in order, with their sizes and the line style of :func:`algo_linestyle`.
PALETTE_GROUPS: tuple[tuple[str, int, LineStyle], ...] = (
    ("tab20, strong", 10, "-"),
    ("tab20b", 20, "--"),
    ("tab20c", 15, "-."),  # its three darker shades: the palest of blue, purple and grey come within 0.07
    ("tab20, light", 9, ":"),  # not its light cyan, within 0.075 of its light blue
    ("Dark2", 8, (0, (3, 1, 1, 1, 1, 1))),  # dash-dot-dot
    ("Set1", 9, (0, (5, 1))),  # densely dashed
    ("Set2", 8, (0, (1, 3))),  # loosely dotted
    ("Accent", 7, (0, (3, 1, 1, 1))),  # densely dash-dotted; not its grey, Dark2's last
    ("Pastel1", 9, (0, (1, 1))),  # densely dotted
)


def _palette_slot(algo: str) -> tuple[int, int]:
    """``algo``'s colour group (an index of :data:`PALETTE_GROUPS`) and its place in it, from its place in :data:`ALGOS`."""
    index = list(ALGOS).index(algo) % sum(size for _, size, _ in PALETTE_GROUPS)
    for group, (_, size, _) in enumerate(PALETTE_GROUPS):
        if index < size:
            return group, index
        index -= size
    raise AssertionError("unreachable: the index is taken modulo the palette's size")


def algo_color(algo: str) -> tuple[float, float, float, float]:
    """
    The colour of ``algo`` in every figure: its place in :data:`ALGOS` picks one of matplotlib's ten strong ``tab20``
    colours, then of ``tab20b`` and of ``tab20c``'s three darker shades, then of nine of ``tab20``'s ten light shades
    (not its light cyan), then of ``Dark2``, ``Set1``, ``Set2``, ``Accent`` and ``Pastel1`` (:data:`PALETTE_GROUPS`), so
    that up to 95 algorithms never share a colour (``tab10`` has ten: the later algorithms used to share its last one).
    Colours of different groups can come close (``tab20c``'s first blue is nearly ``tab20``'s); :func:`algo_linestyle`
    tells them apart.
    """
    import matplotlib.pyplot as plt

    group, place = _palette_slot(algo)
    if group in (0, 3):  # tab20 alternates strong and light shades
        colour = plt.cm.tab20(2 * place + (group == 3))
    elif group == 4:
        colour = plt.cm.Dark2(place)
    elif group == 5:
        colour = plt.cm.Set1(place)
    elif group == 6:
        colour = plt.cm.Set2(place)
    elif group == 7:
        colour = plt.cm.Accent(place)
    elif group == 8:
        colour = plt.cm.Pastel1(place)
    else:  # five hues of four shades each: neighbours in ALGOS step through the hues first
        colour = (plt.cm.tab20b if group == 1 else plt.cm.tab20c)(4 * (place % 5) + place // 5)
    red, green, blue, alpha = colour
    return red, green, blue, alpha


def algo_linestyle(algo: str) -> LineStyle:
    """
    The line style of ``algo``'s learning curves, one per colour group of :func:`algo_color` (:data:`PALETTE_GROUPS`):
    solid, dashed, dash-dot, dotted, dash-dot-dot, densely dashed, loosely dotted, densely dash-dotted, densely dotted,
    so that two curves whose colours come close still look apart.
    """
    return PALETTE_GROUPS[_palette_slot(algo)[0]][2]


def plot_curves(task: str, runs: list[dict[str, Any]], randoms: dict[str, float], path: Path) -> bool:
    """Learning curves of ``task``: mean ± std over seeds of the greedy evaluations, per algorithm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = TASKS[task]
    fig, ax = plt.subplots(figsize=(7, 4.2))
    drawn = False
    for algo in ALGOS:
        curves = [r["curve"] for r in runs if r["task"] == task and r["algo"] == algo and r["curve"]]
        if not curves:
            continue
        length = min(len(c) for c in curves)
        steps = np.mean([[p["timesteps"] for p in c[:length]] for c in curves], axis=0)
        values = np.array([[p["score"] for p in c[:length]] for c in curves])
        mean, std = values.mean(axis=0), values.std(axis=0)
        color = algo_color(algo)
        seeds = f"{len(curves)} seed" + ("s" if len(curves) != 1 else "")
        ax.plot(steps, mean, color=color, ls=algo_linestyle(algo), label=f"{algo} (mean ± std over {seeds})")
        ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.15)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    ax.axhline(randoms[task], color="grey", ls=":", lw=1, label="random policy" if spec.metric == "return" else "chance")
    ax.axhline(spec.max_score, color="grey", ls="--", lw=1, label="max (normalisation 1)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("greedy success rate" if spec.metric == "success" else "greedy return")
    ax.set_title(f"{task}: greedy evaluations ({spec.eval_episodes} episodes each)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_aggregates(agg: Aggregate, figures: Path) -> list[Path]:
    """The IQM / median / mean / optimality-gap interval plot and the performance profile (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, _, plot_utils = import_rliable()
    figures.mkdir(parents=True, exist_ok=True)
    colors = {algo: algo_color(algo) for algo in agg.algos}
    # Each algorithm's line style as in its learning curves: two colours that come close (adrqn's and dqn's blues)
    # still look apart in the profile and its legend.
    styles = {algo: algo_linestyle(algo) for algo in agg.algos}
    fig, _ = plot_utils.plot_interval_estimates(
        agg.point,
        agg.interval,
        metric_names=list(Aggregate.METRICS),
        algorithms=agg.algos,
        colors=colors,
        xlabel="Normalised score",
        subfigure_width=3.6,
        row_height=0.5,
    )
    fig.suptitle(
        f"Final normalised scores over {', '.join(agg.tasks)}: point and 95% stratified-bootstrap CI", fontsize=8, y=1.02
    )
    iqm_path = figures / "suite_iqm.png"
    fig.savefig(iqm_path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    plot_utils.plot_performance_profiles(
        agg.profiles,
        agg.tau,
        performance_profile_cis=agg.profile_cis,
        colors=colors,
        linestyles=styles,
        xlabel=r"Normalised score $(\tau)$",
        ax=ax,
    )
    handles = [plt.Line2D([0], [0], color=colors[a], ls=styles[a]) for a in agg.algos]
    ax.legend(handles, agg.algos, fontsize=8, loc="upper right")
    ax.set_title("Performance profile (95% CIs)", fontsize=9)
    fig.tight_layout()
    profile_path = figures / "suite_profile.png"
    fig.savefig(profile_path, dpi=110)
    plt.close(fig)
    return [iqm_path, profile_path]


def report(
    output: str | Path = "runs/suite",
    docs: str | Path = DOCS,
    command: str | None = None,
    reps: int = 2000,
    write: bool = True,
    log: Callable[[str], None] | None = print,
    tasks: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
) -> str:
    """
    Aggregate the finished runs under ``output`` into tables and figures: ``<docs>/figures/suite_*.png`` and the
    section between ``<!-- suite -->`` and ``<!-- /suite -->`` of ``<docs>/results.md``.

    :param output: Root of the run folders (its ``suite.json`` names the command that made them).
    :param docs: Folder of ``results.md`` and ``figures/``.
    :param command: The command that makes this report.
    :param reps: Bootstrap replications.
    :param write: Write the figures and the section (else only return the section).
    :param log: Where progress lines go (``None``: nowhere).
    :param tasks: Report only these tasks (keys of :data:`TASKS`; ``None``: every task with finished runs).
    :param algos: Report only these algorithms (keys of :data:`ALGOS`; ``None``: every one with finished runs).
    :return: The markdown section.
    :raises ValueError: for a task or algorithm name the suite does not know.
    """
    for kind, names, known in (("task", tasks, TASKS), ("algorithm", algos, ALGOS)):
        unknown = sorted(set(names or ()) - set(known))
        if unknown:
            raise ValueError(f"Unknown {kind}(s) {unknown}: choose from {', '.join(known)}")
    from sb3_adrqn.report import write_section

    output, docs = Path(output), Path(docs)
    invocations = read_manifest(output)
    manifest = current_settings(invocations) or {}
    runs, stale = load_runs(output), []
    if manifest:  # only the runs made with the latest settings (a smoke run's leftovers are not mixed in)
        wanted = {
            (r["task"], r["algo"], r["seed"]): run_config(
                r["task"], r["algo"], r["seed"], manifest["budget_scale"], manifest["eval_episodes"], manifest["device"]
            )
            for r in runs
        }
        keys = ("budget", "eval_freq", "eval_episodes", "final_episodes")
        stale = [r for r in runs if any(r[k] != wanted[(r["task"], r["algo"], r["seed"])][k] for k in keys)]
        runs = [r for r in runs if r not in stale]
    runs = [r for r in runs if (tasks is None or r["task"] in tasks) and (algos is None or r["algo"] in algos)]
    expected = {k: manifest[k] for k in ("tasks", "algos", "seeds")} if manifest else None
    if expected is not None:  # what was asked for, within what this report covers
        expected["tasks"] = [t for t in expected["tasks"] if tasks is None or t in tasks]
        expected["algos"] = [a for a in expected["algos"] if algos is None or a in algos]
        expected["asked"] = asked_runs(invocations)
    tasks = [t for t in TASKS if any(r["task"] == t for r in runs)]
    reported = {r["algo"] for r in runs}
    randoms = {t: random_score(t, cache=output / "random_scores.json") for t in tasks}
    agg = aggregate(runs, randoms, expected, reps=reps) if runs else None
    figures = docs / "figures"
    lines = [f"<!-- {SECTION} -->", "## POMDP suite: library-default ADRQN vs RecurrentPPO, DRQN, DDRQN, DQN", ""]
    if invocations:  # the invocations that asked for these runs; none where the runs were copied in without theirs
        made_by = commands_for(invocations, runs) or ["(not recorded: no invocation in suite.json asked for these runs)"]
    else:
        made_by = ["(unknown: no suite.json)"]
    mach = manifest.get("machine") or machine()
    lines += ["Runs made by:", "", "```bash", *made_by, "```", ""]
    if command and command not in made_by:
        lines += ["Report made by:", "", "```bash", command, "```", ""]
    if stale:
        lines += [
            f"{len(stale)} finished run(s) under `{output}` made with other settings (budget scale or episodes) are left out.",
            "",
        ]
    speed_note = (
        ""
        if not manifest.get("workers") and not manifest.get("address")
        else f"{manifest.get('workers')} runs in parallel, "
        if not manifest.get("address")
        else f"on the Ray cluster at `{manifest['address']}`, "
    )
    date = manifest.get("finished_at") or manifest.get("started_at") or "?"
    lines += [
        f"Machine: {mach.get('processor')}{_cpu_text(mach)}, {mach.get('cpu_count')} CPU cores, {speed_note}one Ray "
        "task (1 CPU) and "
        f"one torch thread per run, device `{manifest.get('device', 'cpu')}`. Date: {date}. "
        f"Versions: {', '.join(f'{k} {v}' for k, v in (manifest.get('versions') or versions()).items())}.",
        "",
        "Every algorithm with its library defaults (nothing tuned; `rppo_zoo` is the RL Zoo's tuned entry for "
        "CartPoleNoVel-v1), the same env-step budget per task. Policies: `MlpLstmPolicy` / `MlpPolicy`; on MinAtar "
        "frames too, since no library's default CNN fits 10×10 frames. Scores: greedy (`deterministic=True`) "
        "evaluations on a separately seeded env, the learning curve every `eval_freq` steps and a final evaluation "
        "with more episodes. Normalised score: 0 = uniformly random policy (measured, 100 episodes; chance level 0.5 "
        "for the T-maze), 1 = the reference max below.",
        "",
        "| algorithm | what |",
        "|---|---|",
        *[f"| {a.name} | {a.description} |" for a in ALGOS.values() if a.name in reported],
        "",
        "| task | budget (steps) | eval every | eval / final episodes | score | random (0) | max (1) | max from |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task in tasks:
        spec = TASKS[task]
        done = [r for r in runs if r["task"] == task]
        budget, freq = done[0]["budget"], done[0]["eval_freq"]
        lines.append(
            f"| {task} | {budget} | {freq} | {done[0]['eval_episodes']} / {done[0]['final_episodes']} "
            f"| {spec.metric} | {randoms[task]:.2f} | {spec.max_score:g} | {spec.max_source} |"
        )
    lines.append("")
    if agg is not None:
        plot_paths = plot_aggregates(agg, figures) if write else []
        n_runs = agg.scores[agg.algos[0]].shape[0]
        lines += [
            f"### Aggregate over {', '.join(agg.tasks)} ({n_runs} run(s) per task and algorithm, {reps} "
            "stratified-bootstrap replications, 95% intervals)",
            "",
            "| algorithm | IQM | median | mean | optimality gap |",
            "|---|---|---|---|---|",
        ]
        for algo in agg.algos:
            cells = [
                f"{agg.point[algo][m]:.2f} [{agg.interval[algo][0, m]:.2f}, {agg.interval[algo][1, m]:.2f}]" for m in range(4)
            ]
            lines.append(f"| {algo} | " + " | ".join(cells) + " |")
        lines += ["", "| probability of improvement | P(X > Y) [95% CI] | tasks | runs per task |", "|---|---|---|---|"]
        for pair, value in agg.improvement.items():
            lo, hi = value["interval"]
            lines.append(
                f"| {pair.replace('>', ' > ')} | {value['point']:.2f} [{lo:.2f}, {hi:.2f}] "
                f"| {', '.join(value['tasks'])} | {value['runs']} |"
            )
        if not agg.improvement:
            pairs = ", ".join(f"{x} / {y}" for x, y in IMPROVEMENT_PAIRS)
            lines.append(f"| (no pair of {pairs} has common runs) | | | |")
        lines.append("")
        if agg.excluded_tasks:
            lines += [f"Not in the aggregate (some compared algorithm has no run there): {', '.join(agg.excluded_tasks)}.", ""]
        for path in plot_paths:
            lines += [f"![{path.stem}](figures/{path.name})", ""]
    else:
        lines += ["No task has finished runs of every compared algorithm yet: no aggregate.", ""]
    missing = agg.missing if agg is not None else []
    lines += ["Missing runs: " + ("; ".join(missing) if missing else "none") + ".", ""]
    for task in tasks:
        spec = TASKS[task]
        lines += [f"### {task}", "", task_table(task, runs, randoms), ""]
        curve_path = figures / f"suite_curves_{spec.dirname}.png"
        if write and plot_curves(task, runs, randoms, curve_path):
            lines += [f"![{task} curves](figures/{curve_path.name})", ""]
    lines += [
        "Stable: the final evaluation scores at least 0.9 × the run's best curve evaluation (normalised; a run "
        "never above random counts as stable). First eval at max: the first curve point whose greedy mean "
        "reached the max score (500 on CartPole: every evaluation episode balanced to the limit).",
        f"<!-- /{SECTION} -->",
        "",
    ]
    section = "\n".join(lines)
    if write:
        docs.mkdir(parents=True, exist_ok=True)
        write_section(docs / "results.md", SECTION, section, "Results")
        if log:
            log(f"wrote {docs / 'results.md'} (section '{SECTION}') and figures under {figures}")
    return section


__all__ = [
    "ALGOS",
    "TASKS",
    "Aggregate",
    "Algo",
    "Job",
    "JobsReport",
    "Task",
    "aggregate",
    "build",
    "greedy_evaluation",
    "load_runs",
    "normalise",
    "random_score",
    "ray_session",
    "report",
    "run_jobs",
    "run_one",
    "run_suite",
    "write_json_atomic",
]
