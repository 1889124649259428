"""
Exact resume and interruption safety of ADRQN's data collection: the one module that relies on Stable-Baselines3's
(and gymnasium's) internals.

Interface, used by :class:`~sb3_adrqn.adrqn.adrqn.ADRQN`:

- :func:`capture` / :func:`restore`: the JSON resume state saved in the ``.zip`` (running episodes, random
  generators, last observation and LSTM state, the step a callback saved in the middle of);
- :class:`StepBookkeeping` (``model._steps``): where the step in flight stands; with :class:`TrackStepLocals` (the
  callback wrapper that exposes the step's locals), :func:`store_step_early`, :func:`store_transition`,
  :func:`recover_interrupted_step` and :func:`collect_rollouts`;
- :func:`before_setup_learn` / :func:`after_setup_learn`: the resume inside ``learn(reset_num_timesteps=False)``.

SB3 internals used, all in this module (each checked by ``tests/test_sb3_internals.py``; checked against
stable-baselines3 2.7.0 and 2.9.2, ``.ci/sb3_versions.sh``; 2.3 to 2.6 lack ``LinearSchedule``):

- ``OffPolicyAlgorithm.collect_rollouts``: the order of one step (``_sample_action``, ``env.step``,
  ``num_timesteps += n_envs``, ``callback.on_step()``, ``_update_info_buffer``, ``_store_transition``,
  ``_update_current_progress_remaining``, ``_on_step``, ``_episode_num += 1`` per ended episode), to store a step a
  callback saves in the middle of, and to finish or undo a step a ``KeyboardInterrupt`` cut;
- its local variables :data:`ROLLOUT_LOCALS`, read from ``callback.locals`` (``BaseCallback.update_locals`` /
  ``update_child_locals``): the step in flight and where its rollout stands;
- ``OffPolicyAlgorithm._store_transition`` sets ``_last_obs`` (and ``_last_original_obs``) after
  ``replay_buffer.add``; ``BaseAlgorithm._last_obs``, ``_last_episode_starts``, ``_last_original_obs``,
  ``_vec_normalize_env``: the collection state;
- ``BaseAlgorithm._episode_num``, ``_total_timesteps``, ``_update_current_progress_remaining(num_timesteps,
  total_timesteps)``: the rest of a step;
- ``DQN._on_step()`` (increments ``_n_calls``, updates the target network on its phase, sets ``exploration_rate``)
  and ``_n_calls``: replayed for a step saved in the middle of; ``_n_calls`` is recomputed from ``num_timesteps``;
- ``DummyVecEnv._seeds`` and ``DummyVecEnv._options``: the seeds and options of the envs' next reset;
- ``Monitor.episode_returns``, ``episode_lengths``, ``episode_times``: not saved (only their count), see
  :data:`MONITOR_EPISODE_LISTS`;
- gymnasium's ``Discrete._np_random``: the action space's generator (``action_space.sample()`` during warm-up);
  its ``np_random`` property would seed a new one when it is ``None``.
"""

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import RolloutReturn, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.vec_env import VecEnv

from sb3_adrqn.common import env_state
from sb3_adrqn.common.interrupts import deferred_sigint
from sb3_adrqn.common.type_aliases import RNNStates

if TYPE_CHECKING:
    from sb3_adrqn.adrqn.adrqn import ADRQN

#: The local variables of ``OffPolicyAlgorithm.collect_rollouts`` read while its callbacks run.
ROLLOUT_LOCALS = (
    "replay_buffer",
    "buffer_actions",
    "new_obs",
    "rewards",
    "dones",
    "infos",
    "num_collected_steps",
    "num_collected_episodes",
)
#: A ``Monitor``'s per-episode lists. A checkpoint saves only their length (``monitor_episodes``): an exact resume needs
#: the running episode (``rewards``, ``needs_reset``, ``total_steps``, ``t_start``...), not the finished ones, whose
#: rows are in the Monitor's CSV file. After a resume they hold the episodes finished since (as for a fresh Monitor).
MONITOR_EPISODE_LISTS = ("episode_returns", "episode_lengths", "episode_times")

#: Set on a resumed Monitor: how many episodes it had finished before the resume (saved with its plain attributes).
EPISODES_BEFORE_RESUME = "sb3_adrqn_episodes_before_resume"

# The phases of one step of collect_rollouts (StepBookkeeping.phase).
SAMPLING = "sampling"  # in _sample_action: nothing changed yet
STEPPING = "stepping"  # the action is chosen: env.step (the envs may have moved, their result is not known)
STEPPED = "stepped"  # env.step returned and num_timesteps counts the step; the callbacks run, then the store
STORED = "stored"  # the transition and the new collection state are stored
FINISHED = "finished"  # _on_step done; only the episode count is left


@dataclass
class StepBookkeeping:
    """Where the step in flight and the rollout stand (never saved: :func:`capture` records what a checkpoint needs)."""

    phase: str | None = None  # None: between steps
    locals: dict[str, Any] | None = None  # collect_rollouts' locals, from the callbacks until the step is stored
    in_callback: bool = False  # the callbacks of the step are running
    rollout_counts: tuple[int, int, int] | None = None  # (num_collected_steps, num_collected_episodes, episodes ended)
    timesteps_before: int = 0  # num_timesteps before the step
    episodes_after: int = 0  # _episode_num once the step is done
    next_lstm_states: RNNStates | None = None  # the state after the step's observation, set with the step's store
    rollout_resume: dict[str, Any] | None = None  # the interrupted rollout of a checkpoint, finished by collect_rollouts
    rollout_offset: tuple[int, int] = (0, 0)  # (steps, episodes) of the current rollout collected before a resume

    def end_step(self) -> None:
        self.phase, self.locals, self.in_callback, self.next_lstm_states = None, None, False, None
        self.rollout_counts = None


class TrackStepLocals(BaseCallback):
    """
    Wraps the callbacks of ``learn`` and keeps collect_rollouts' locals on the model from the step's callbacks until
    the step is stored, so that a save from a callback can store the step in flight first (:func:`store_step_early`)
    and record where the rollout stands, and so that a step a ``KeyboardInterrupt`` cut can be finished.
    """

    model: "ADRQN"

    def __init__(self, callback: BaseCallback) -> None:
        super().__init__()
        self.callback = callback

    def _on_training_start(self) -> None:
        self.callback.on_training_start(self.locals, self.globals)

    def _on_rollout_start(self) -> None:
        self.callback.on_rollout_start()

    def _on_step(self) -> bool:
        steps = self.model._steps
        if steps.phase == STEPPING:
            steps.phase = STEPPED
            steps.locals = {name: self.locals[name] for name in ROLLOUT_LOCALS}
            ended = int(np.sum(self.locals["dones"]))
            steps.episodes_after = self.model._episode_num + ended
            steps.rollout_counts = (int(self.locals["num_collected_steps"]), int(self.locals["num_collected_episodes"]), ended)
        steps.in_callback = True
        try:
            return self.callback.on_step()
        finally:
            steps.in_callback = False

    def _on_rollout_end(self) -> None:
        self.callback.on_rollout_end()

    def _on_training_end(self) -> None:
        self.callback.on_training_end()

    def update_child_locals(self, locals_: dict[str, Any]) -> None:
        self.callback.update_locals(locals_)


def begin_step(model: "ADRQN") -> None:
    """Called as a step starts (``_sample_action``)."""
    steps = model._steps
    steps.end_step()
    steps.phase, steps.timesteps_before = SAMPLING, int(model.num_timesteps)


def action_chosen(model: "ADRQN", next_lstm_states: RNNStates) -> None:
    """Called once the step's action is chosen: ``env.step`` comes next."""
    model._steps.next_lstm_states = next_lstm_states
    model._steps.phase = STEPPING


def store_transition(
    model: "ADRQN", store: Callable[[], None], update_info: Callable[[], None], new_obs: Any, dones: np.ndarray
) -> None:
    """
    Store the step: the transition (``store``, SB3's ``_store_transition``: the replay buffer, then ``_last_obs``),
    the collection state (``_last_episode_starts``, ``_last_lstm_states``) and the rest of the step once it is stored
    (``update_info``: the info buffer and the policy's observation statistics), as one section that Ctrl-C cannot cut;
    an exception raised from inside ``store`` leaves the step stored with its collection state, or not stored at all.
    """
    steps = model._steps
    if steps.phase in (STORED, FINISHED):  # stored by a save from a callback of this step
        return
    buffer = model.replay_buffer
    with deferred_sigint():
        before = (buffer.pos, buffer.full)
        try:
            store()
        except BaseException:
            if (buffer.pos, buffer.full) == before:  # nothing stored: the step is as before the call
                raise
            model._last_obs = new_obs  # stored: finish what SB3 does after replay_buffer.add
            if model._vec_normalize_env is not None:
                model._last_original_obs = model._vec_normalize_env.get_original_obs()
            _stored(model, dones)
            update_info()
            raise
        _stored(model, dones)
        update_info()


def _stored(model: "ADRQN", dones: np.ndarray) -> None:
    steps = model._steps
    model._last_episode_starts = np.asarray(dones, dtype=bool)  # the next action starts afresh where an episode ended
    if steps.next_lstm_states is not None:
        model._last_lstm_states, steps.next_lstm_states = steps.next_lstm_states, None
    if steps.phase is not None:
        steps.phase = STORED
        steps.locals = None


def store_step_early(model: "ADRQN") -> None:
    """
    When a callback saves the model or the replay buffer in the middle of a step (SB3 runs the callbacks before it
    stores the step), store that step first, so that the checkpoint holds it: its transition in the buffer and its
    next observation as ``_last_obs``. SB3's own calls for that step then do nothing.
    """
    steps = model._steps
    if steps.phase != STEPPED or steps.locals is None:
        return
    step = steps.locals
    model._store_transition(
        step["replay_buffer"], step["buffer_actions"], step["new_obs"], step["rewards"], step["dones"], step["infos"]
    )


def info_buffer_deferred(model: "ADRQN") -> bool:
    """Whether ``_update_info_buffer`` is left to the step's store (or was done by it)."""
    return model._steps.phase in (STEPPED, STORED)


def on_step_done(model: "ADRQN") -> None:
    if model._steps.phase == STORED:
        model._steps.phase = FINISHED


def recover_interrupted_step(model: "ADRQN") -> None:
    """
    After a ``KeyboardInterrupt`` out of collect_rollouts: leave the model as after a whole step or as before it.
    Cut before ``env.step`` returned, the step is undone (``num_timesteps``); as the envs may have moved, ``_last_obs``
    is dropped, so that the next ``learn`` resets them and closes their running episodes in the replay buffer. Cut
    after, the step is finished as collect_rollouts would have (store, progress, ``_on_step``, episode count).
    """
    steps = model._steps
    phase = steps.phase
    try:
        with deferred_sigint():
            if phase == STEPPING:
                model.num_timesteps = steps.timesteps_before
                model._last_obs = None
            elif phase in (STEPPED, STORED, FINISHED):
                if phase == STEPPED:
                    store_step_early(model)
                if phase in (STEPPED, STORED):
                    model._update_current_progress_remaining(model.num_timesteps, model._total_timesteps)
                    model._on_step()
                model._episode_num = steps.episodes_after
    finally:
        steps.end_step()


def collect_rollouts(
    model: "ADRQN", collect: Callable[[TrainFreq], RolloutReturn], env: VecEnv, train_freq: TrainFreq
) -> RolloutReturn:
    """
    SB3's ``collect_rollouts`` (``collect``, given the train frequency), made safe against ``KeyboardInterrupt``; after
    a resume from a mid-rollout checkpoint, the first call finishes that rollout.
    """
    steps = model._steps
    pending, steps.rollout_resume = steps.rollout_resume, None
    try:
        rollout = _collect_rollouts(steps, pending, collect, env, train_freq)
    except KeyboardInterrupt:
        recover_interrupted_step(model)
        raise
    if steps.phase == STEPPED:  # a callback stopped the training before SB3 stored the step: finish it
        recover_interrupted_step(model)
    steps.end_step()
    return rollout


def _collect_rollouts(
    steps: StepBookkeeping,
    pending: dict[str, Any] | None,
    collect: Callable[[TrainFreq], RolloutReturn],
    env: VecEnv,
    train_freq: TrainFreq,
) -> RolloutReturn:
    if pending is None:
        return collect(train_freq)
    steps_before = pending["collected_steps"]
    episodes_before = pending["collected_episodes"] + pending["episodes_ended"]
    done_before = steps_before if train_freq.unit == TrainFrequencyUnit.STEP else episodes_before
    remaining = train_freq.frequency - done_before
    if remaining <= 0:  # the checkpoint was taken on the last step of a rollout: train next
        return RolloutReturn(steps_before * env.num_envs, episodes_before, continue_training=True)
    steps.rollout_offset = (steps_before, episodes_before)  # a checkpoint inside counts the whole rollout
    try:
        rollout = collect(TrainFreq(remaining, train_freq.unit))
    finally:
        steps.rollout_offset = (0, 0)
    return RolloutReturn(
        rollout.episode_timesteps + steps_before * env.num_envs,
        rollout.n_episodes + episodes_before,
        rollout.continue_training,
    )


# -- checkpoints --------------------------------------------------------------------------------------------------
def _finished_episodes(monitor: Monitor) -> int:
    return int(getattr(monitor, EPISODES_BEFORE_RESUME, 0)) + len(monitor.episode_returns)


def _monitor_episode_counts(venv: VecEnv) -> list[int | None]:
    counts: list[int | None] = []
    for env in env_state.base_vec_env(venv).envs:
        monitors = [layer for layer in env_state.layers(env) if isinstance(layer, Monitor)]
        counts.append(_finished_episodes(monitors[0]) if len(monitors) == 1 else None)
    return counts


def capture(model: "ADRQN") -> dict[str, Any] | None:
    """
    The JSON resume state of a model that is collecting (``_last_obs`` set): the step count, the step in flight when
    saved from a callback (``pending_step``), the wall-clock time (``saved_at``) and, when the env supports it, the
    envs' running episodes (``env``), the Monitors' finished episode counts (``monitor_episodes``), the random
    generators and the collection state; ``unsupported`` says why not. ``None`` without an env.
    """
    if model.env is None:
        return None
    steps = model._steps
    pending = None
    if steps.in_callback and steps.rollout_counts is not None:  # saved by a callback: SB3 finishes the step after it
        collected_steps, collected_episodes, episodes_ended = steps.rollout_counts
        offset_steps, offset_episodes = steps.rollout_offset
        pending = dict(
            collected_steps=collected_steps + offset_steps,
            collected_episodes=collected_episodes + offset_episodes,
            episodes_ended=episodes_ended,
        )
    # saved_at: the wall-clock time of the snapshot, for logs that must be cut where it was taken.
    state: dict[str, Any] = dict(num_timesteps=int(model.num_timesteps), pending_step=pending, saved_at=time.time())
    try:
        envs = env_state.get_vec_env_state(model.env, drop={Monitor: MONITOR_EPISODE_LISTS})
        base = env_state.base_vec_env(model.env)
        envs.update(seeds=env_state.encode(base._seeds), options=env_state.encode(base._options))
    except env_state.EnvStateUnsupported as exc:
        return {**state, "unsupported": str(exc)}
    space_rng = model.action_space._np_random
    state.update(
        env=envs,
        monitor_episodes=_monitor_episode_counts(model.env),
        rng=env_state.get_rng_states(),
        action_space_rng=None if space_rng is None else env_state.encode(space_rng),
        last_obs=env_state.encode(model._last_obs),
        last_episode_starts=env_state.encode(model._last_episode_starts),
        lstm_states=env_state.encode(model._last_lstm_states),
    )
    try:  # SB3 would cloudpickle anything that is not JSON: make sure nothing is
        json.dumps(state)
    except (TypeError, ValueError) as exc:
        return {
            "num_timesteps": state["num_timesteps"],
            "pending_step": pending,
            "saved_at": state["saved_at"],
            "unsupported": repr(exc),
        }
    return state


def restore(model: "ADRQN", state: dict[str, Any]) -> bool:
    """
    Put the envs, generators and collection state back as :func:`capture` saved them (this replaces the global random
    generators' state, as the uninterrupted run had it); warn, change nothing and return ``False`` when impossible.
    """
    reason = state.get("unsupported")
    if reason is None and state.get("num_timesteps") != model.num_timesteps:
        reason = f"it was saved at step {state.get('num_timesteps')}, the model is at step {model.num_timesteps}"
    if reason is None:
        try:
            assert model.env is not None
            env_state.set_vec_env_state(model.env, state["env"])
        except env_state.EnvStateUnsupported as exc:
            reason = str(exc)
    if reason is not None:
        warnings.warn(
            f"The saved env state cannot be restored ({reason}): the envs are reset, so the resumed run restarts "
            "its episodes and will not match an uninterrupted run exactly."
        )
        return False
    assert model.env is not None
    base = env_state.base_vec_env(model.env)
    if "seeds" in state["env"]:
        base._seeds = env_state.decode(state["env"]["seeds"])
        base._options = env_state.decode(state["env"]["options"])
    if "monitor_episodes" in state:  # the finished episodes were not saved: the lists start afresh
        for env in base.envs:
            for layer in env_state.layers(env):
                if isinstance(layer, Monitor):
                    for name in MONITOR_EPISODE_LISTS:
                        setattr(layer, name, [])
    for env, count in zip(base.envs, state.get("monitor_episodes", []), strict=False):
        monitors = [layer for layer in env_state.layers(env) if isinstance(layer, Monitor)]
        if count is not None and len(monitors) == 1:
            setattr(monitors[0], EPISODES_BEFORE_RESUME, int(count))
    env_state.set_rng_states(state["rng"])
    if state["action_space_rng"] is not None:
        model.action_space._np_random = env_state.decode(state["action_space_rng"])
    model._last_obs = env_state.decode(state["last_obs"])
    model._last_episode_starts = env_state.decode(state["last_episode_starts"])
    model._last_lstm_states = env_state.decode(state["lstm_states"])
    return True


def before_setup_learn(model: "ADRQN", reset_num_timesteps: bool) -> dict[str, Any] | None:
    """
    At the start of ``learn``: with ``reset_num_timesteps=False`` right after a load, restore the saved resume state
    (or warn and let SB3 reset the envs). Returns that state, for :func:`after_setup_learn`.
    """
    steps = model._steps
    steps.end_step()
    steps.rollout_resume, steps.rollout_offset = None, (0, 0)
    resumed = None
    if not reset_num_timesteps and model._last_obs is None and model._resume_state is not None:
        resumed = model._resume_state
        restore(model, resumed)
    model._resume_state = None
    return resumed


def after_setup_learn(model: "ADRQN", resumed: dict[str, Any] | None, reset_num_timesteps: bool) -> None:
    """After SB3's ``_setup_learn``: the step counters of a continued run, and the rest of a step saved mid-way."""
    assert model.env is not None
    if not reset_num_timesteps:
        # The target-update phase follows from the step count (``_n_calls`` is not always current in a checkpoint).
        model._n_calls = model.num_timesteps // model.env.num_envs
    pending = resumed.get("pending_step") if resumed and resumed.get("num_timesteps") == model.num_timesteps else None
    if pending is not None:
        # The checkpoint was saved by a callback in the middle of a step: finish that step as SB3 would have
        # (episode count, progress, target update, exploration rate), then its rollout (collect_rollouts).
        # This holds even when the envs could not be restored (they were reset instead).
        model._episode_num += pending["episodes_ended"]
        model._update_current_progress_remaining(model.num_timesteps, model._total_timesteps)
        model._n_calls -= 1
        model._on_step()
        model._steps.rollout_resume = pending
