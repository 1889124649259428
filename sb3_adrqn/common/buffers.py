"""Episode-aware replay that samples fixed-length windows of consecutive transitions ("random updates")."""

import warnings
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_adrqn.common.interrupts import deferred_sigint
from sb3_adrqn.common.sum_tree import SumTree
from sb3_adrqn.common.type_aliases import SequenceBatch

try:
    import psutil
except ImportError:  # pragma: no cover
    psutil = None

ObsArray = np.ndarray | dict[str, np.ndarray]


def _map(fn, obs: Any) -> Any:
    """Apply ``fn`` to an array or to every array of a dict of arrays."""
    if isinstance(obs, dict):
        return {key: fn(value, key) for key, value in obs.items()}
    return fn(obs, None)


class RecurrentSequenceReplayBuffer(ReplayBuffer):
    """
    Replay buffer for recurrent Q-learning: it stores transitions per env in SB3's ``(buffer_size // n_envs, n_envs,
    ...)`` layout and samples training windows of one episode of one env as a
    :class:`~sb3_adrqn.common.type_aliases.SequenceBatch`. The buffer owns the window's layout: ``burn_in`` steps
    that only warm up the LSTM state, then ``sequence_length`` trained steps and the next observation of the last one,
    each part a field of its own.

    Memory: each observation is stored once. The next observation of step ``t`` is the observation stored at
    ``t + 1``; the latest next observation of a running episode is written ahead into the slot at the write head,
    and the terminal observations that VecEnv auto-reset replaces by a reset observation are kept in a small side
    store. Per transition this costs about one observation (vs two for SB3's default ``ReplayBuffer``).

    Sampling (vectorised, with replacement): a first trained step ``(t, env)`` is drawn uniformly among the stored
    transitions; the trained steps are ``t .. t + L - 1``, cut (masked, zero padded) after the first episode end and
    at the write head, so a window never mixes two episodes or two envs and never reads data not yet written.
    Time-limit truncations (``info["TimeLimit.truncated"]``) end the window but are bootstrapped, not terminal.

    With ``burn_in = k > 0`` the window also covers the ``k`` steps before ``t``, ``t - k .. t - 1``: ``t`` is drawn
    as above (so the first steps of every episode are trained too), and the burn-in steps that lie before the
    episode's first step (or before the oldest stored one) are front padding. The real burn-in steps are the last
    ``burn_in_lengths`` of the ``k``.

    :param buffer_size: Max number of transitions (over all envs); each env's share must hold a window and its next
        observation: ``buffer_size // n_envs >= burn_in + sequence_length + 1``.
    :param observation_space: Observation space (``Box`` or ``Dict``, e.g. from ``PrevActionWrapper``).
    :param action_space: Action space (``Discrete``, any ``start``): actions are stored as indices
        ``action - start`` in ``[0, n)``, the Q head's outputs, and sampled as such.
    :param device: PyTorch device for the sampled tensors.
    :param n_envs: Number of parallel environments.
    :param optimize_memory_usage: Accepted for SB3 compatibility; observations are always stored once.
    :param handle_timeout_termination: Bootstrap through time-limit truncations (SB3's semantics).
    :param sequence_length: Number ``L`` of trained steps per window (the algorithm's ``sequence_length``).
    :param stored_state: Also store the acting-time LSTM state of every step (R2D2's "stored state"), given before
        each ``add`` with :meth:`set_acting_states`, and return it for each window's first real step.
    :param burn_in: Number of steps before the first trained step that only warm up the LSTM state (R2D2's burn-in);
        they may reach before the episode start, as front padding.
    :param episode_start_fraction: Fraction of each batch (rounded to whole windows) whose windows begin at the first
        step of a stored episode, drawn uniformly among the stored episode starts; the rest are drawn as above. 0 by
        default (every window uniform). With ``sequence_length`` as long as the episodes, those windows are whole
        episodes from the state the agent acts from (Hausknecht & Stone's "bootstrapped sequential updates"), the
        only windows that hold an early cue together with the late step that needs it. ``"auto"``: at each sample,
        the share of the stored steps that lie within the first ``sequence_length`` steps of their episode (the
        steps a window from the episode's start trains), at most :data:`AUTO_START_FRACTION_CAP`: large where
        episodes are short, small where they are long (:meth:`current_start_fraction`).
    :param episode_start_draw: How the episode starts of those windows are drawn: ``"episode"`` (the default),
        uniformly among the stored episode starts, so that each stored episode is as likely as any other; ``"step"``, in
        proportion to the stored length of the episode each begins (the episode of a uniformly drawn stored step), so
        that the start windows follow the steps the buffer holds: where the first episodes were short and the later
        ones long (a policy that learns to last), uniform starts come mostly from the oldest, shortest episodes.
    :param auto_start_horizon: With ``episode_start_fraction="auto"``, the number of most recent stored transitions
        (over all envs) whose share is taken, so that it follows the episodes the agent plays now rather than those of
        the whole buffer (``None``, the default: every stored step). Needs ``"auto"``.
    :param auto_start_scale: With ``episode_start_fraction="auto"``, the factor (> 0) on that share before the cap
        (1 by default). Needs ``"auto"``.
    :param episode_start_length: Trained steps of the windows from episode starts, when they should be longer than
        the others (``None``, the default: ``sequence_length``, one batch). With a length of its own a sample holds
        two batches, the other windows and the episode-start ones (:attr:`SequenceBatch.episode_starts
        <sb3_adrqn.common.type_aliases.SequenceBatch.episode_starts>`), each unrolled at its own length: a few long
        windows can hold an early cue and the late step that needs it while the rest of the batch stays short. The
        episode-start windows have no burn-in (they begin at the episode's first step). Needs
        ``episode_start_fraction`` other than 0.
    """

    observations: ObsArray  # type: ignore[assignment]  # SB3's ReplayBuffer declares an array; Dict spaces store a dict

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        sequence_length: int = 10,
        stored_state: bool = False,
        burn_in: int = 0,
        episode_start_fraction: float | str = 0.0,
        episode_start_length: int | None = None,
        episode_start_draw: str = "episode",
        auto_start_horizon: int | None = None,
        auto_start_scale: float = 1.0,
    ) -> None:
        # ReplayBuffer.__init__ would allocate a second copy of the observations (next_observations) and does
        # not support Dict spaces: set up the common fields from BaseBuffer and allocate our own storage.
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"RecurrentSequenceReplayBuffer needs a Discrete action space, got {action_space}")
        if isinstance(observation_space, spaces.Dict) and any(
            isinstance(sub, spaces.Dict) for sub in observation_space.spaces.values()
        ):
            raise ValueError(f"Nested Dict observation spaces are not supported: {observation_space}")
        sequence_length, burn_in = int(sequence_length), int(burn_in)
        if sequence_length < 1:
            raise ValueError(f"sequence_length must be >= 1, got {sequence_length}")
        if burn_in < 0:
            raise ValueError(f"burn_in must be >= 0, got {burn_in}")
        self.buffer_size = max(buffer_size // n_envs, 1)
        window = burn_in + sequence_length
        if window + 1 > self.buffer_size:
            raise ValueError(
                f"The training window is longer than the buffer can hold per env: burn_in + sequence_length = "
                f"{burn_in} + {sequence_length} = {window} steps plus the next observation need {window + 1} slots, "
                f"but buffer_size // n_envs = {buffer_size} // {n_envs} = {buffer_size // n_envs}; "
                f"use buffer_size >= {(window + 1) * n_envs}"
            )
        self.sequence_length = sequence_length
        self.burn_in = burn_in
        self.episode_start_fraction = check_episode_start_fraction(episode_start_fraction)
        self.episode_start_length = check_episode_start_length(
            episode_start_length, self.episode_start_fraction, self.buffer_size, n_envs
        )
        self.episode_start_draw = check_episode_start_draw(episode_start_draw, self.episode_start_fraction)
        self.auto_start_horizon, self.auto_start_scale = check_auto_start(
            auto_start_horizon, auto_start_scale, self.episode_start_fraction
        )
        self.optimize_memory_usage = optimize_memory_usage
        self.handle_timeout_termination = handle_timeout_termination

        size, n = self.buffer_size, self.n_envs
        self.observations = _map(lambda _, key: np.zeros((size, n, *self._shape(key)), self._space(key).dtype), self._keys())
        self.actions = np.zeros((size, n), dtype=np.int64)
        self.rewards = np.zeros((size, n), dtype=np.float32)
        # SB3 semantics: ``dones`` marks every episode end, ``timeouts`` those that were time-limit truncations.
        self.dones = np.zeros((size, n), dtype=np.float32)
        self.timeouts = np.zeros((size, n), dtype=np.float32)
        # Side store for terminal observations: slot index per (t, env), -1 when step t did not end an episode.
        self.terminal_slot = np.full((size, n), -1, dtype=np.int64)
        self.terminal_observations: ObsArray = _map(
            lambda _, key: np.zeros((0, *self._shape(key)), self._space(key).dtype), self._keys()
        )
        self._free_slots: list[int] = []
        self.stored_state = bool(stored_state)
        # Allocated at the first add, when the state shape is known: (size, n_envs, n_layers, hidden) each.
        self.hidden_states: np.ndarray | None = None
        self.cell_states: np.ndarray | None = None
        self._acting_states: tuple[np.ndarray, np.ndarray] | None = None

        if psutil is not None:
            per_step = sum(a.nbytes for a in self._obs_arrays(self.observations)) + 5 * self.rewards.nbytes
            if per_step > psutil.virtual_memory().available:
                warnings.warn(
                    "This system does not have apparently enough memory to store the complete replay buffer "
                    f"{per_step / 1e9:.2f}GB > {psutil.virtual_memory().available / 1e9:.2f}GB"
                )

    @property
    def window_length(self) -> int:
        """Steps per window: ``burn_in + sequence_length`` (the next observation of the last step comes on top)."""
        return self.burn_in + self.sequence_length

    @property
    def start_window_length(self) -> int:
        """Trained steps of the windows from episode starts: ``episode_start_length``, or ``sequence_length``."""
        return self.sequence_length if self.episode_start_length is None else self.episode_start_length

    @property
    def _starts_have_own_length(self) -> bool:
        """Whether the windows from episode starts are drawn with a length of their own (``episode_start_length`` set
        and other than ``sequence_length``)."""
        return self.start_window_length != self.sequence_length

    def _separate_starts(self, n_first: int, batch_size: int) -> bool:
        """Whether the ``n_first`` episode-start windows of a batch of ``batch_size`` are a batch of their own (they
        have a length of their own, and some other windows are drawn beside them)."""
        return 0 < n_first < batch_size and self._starts_have_own_length

    # -- helpers -------------------------------------------------------------------------------------------------
    def _keys(self) -> Any:
        """A template (``None`` or a dict of ``None``) with the structure of the observations."""
        if isinstance(self.observation_space, spaces.Dict):
            return {key: None for key in self.observation_space.spaces}
        return None

    def _space(self, key: str | None) -> spaces.Space:
        # A key is given only for a Dict observation space (see _keys).
        return self.observation_space if key is None else cast(spaces.Dict, self.observation_space).spaces[key]

    def _shape(self, key: str | None) -> tuple[int, ...]:
        # The spaces a buffer stores (Box, Discrete, MultiBinary...) all have a shape; only Graph-like spaces have None.
        return cast(tuple[int, ...], self._space(key).shape)

    @staticmethod
    def _obs_arrays(obs: Any) -> list[np.ndarray]:
        return list(obs.values()) if isinstance(obs, dict) else [obs]

    def _reshape_obs(self, obs: ObsArray) -> ObsArray:
        return _map(lambda _, key: np.asarray(_get(obs, key)).reshape((self.n_envs, *self._shape(key))), self._keys())

    def _alloc_terminal_slots(self, count: int) -> np.ndarray:
        """Take ``count`` free slots of the terminal-observation store, growing it (doubling) when needed."""
        if len(self._free_slots) < count:
            old = self._obs_arrays(self.terminal_observations)[0].shape[0]
            new = max(2 * old, old + count, 16)

            def grow(arr: np.ndarray, _key: str | None) -> np.ndarray:
                bigger = np.zeros((new, *arr.shape[1:]), dtype=arr.dtype)
                bigger[:old] = arr
                return bigger

            self.terminal_observations = _map(grow, self.terminal_observations)
            self._free_slots.extend(range(new - 1, old - 1, -1))
        slots = [self._free_slots.pop() for _ in range(count)]
        return np.asarray(slots, dtype=np.int64)

    @staticmethod
    def _check_finite(name: str, value: Any) -> None:
        for arr in RecurrentSequenceReplayBuffer._obs_arrays(value):
            if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
                raise ValueError(f"Non-finite {name} (NaN or inf) reached the replay buffer: {arr}")

    # -- writing -------------------------------------------------------------------------------------------------
    def set_acting_states(self, states: tuple[np.ndarray, np.ndarray]) -> None:
        """
        Give the LSTM state ``(h, c)``, each ``(n_layers, n_envs, hidden)``, with which the agent acted on the
        observations of the next :meth:`add` (after the reset at episode starts). Needed with ``stored_state``.
        """
        self._acting_states = (np.asarray(states[0], dtype=np.float32), np.asarray(states[1], dtype=np.float32))

    def add(
        self,
        obs: ObsArray,
        next_obs: ObsArray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """
        Store one step of every env. ``next_obs`` follows SB3's convention: for envs whose episode ended, it holds
        the terminal observation (``infos[i]["terminal_observation"]``), not the reset observation. ``action`` holds
        the env's actions (from ``action_space.start``).
        """
        action_index = self._action_indices(action)
        obs, next_obs = self._reshape_obs(obs), self._reshape_obs(next_obs)
        reward = np.asarray(reward, dtype=np.float32).reshape(self.n_envs)
        self._check_finite("observation", obs)
        self._check_finite("next observation", next_obs)
        self._check_finite("reward", reward)
        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        if self.stored_state and self._acting_states is None:
            raise ValueError("stored_state=True: call set_acting_states(...) before each add()")
        with deferred_sigint():  # a KeyboardInterrupt never leaves a half-written step
            self._write(obs, next_obs, action_index, reward, done, infos)
            self._acting_states = None

    def _action_indices(self, action: np.ndarray) -> np.ndarray:
        """The indices ``action - start`` of one step's actions, ``[n_envs]``, checked against the action space."""
        space = self.action_space
        assert isinstance(space, spaces.Discrete)
        index = np.asarray(action).reshape(self.n_envs).astype(np.int64) - int(space.start)
        if np.any(index < 0) or np.any(index >= int(space.n)):
            raise ValueError(f"Actions {np.asarray(action).reshape(-1)} are not all in the action space {space}")
        return index

    def extend(self, *args: Any, **kwargs: Any) -> None:
        """
        :meth:`add` several steps at once: each argument of :meth:`add` (``obs``, ``next_obs``, ``action``, ``reward``,
        ``done``, ``infos``) with a leading step dimension; Dict observations as dicts of such arrays.
        """
        names = ("obs", "next_obs", "action", "reward", "done", "infos")
        if len(args) > len(names):
            raise TypeError(f"extend() takes at most {len(names)} positional arguments, got {len(args)}")
        steps = {**dict(zip(names[: len(args)], args, strict=True)), **kwargs}
        missing = [name for name in names if name not in steps]
        if missing or len(steps) != len(names):
            raise TypeError(f"extend() needs the arguments {names}, got {sorted(steps)} (missing {missing})")
        n_steps = len(steps["reward"])

        def at(value: Any, i: int) -> Any:
            return {key: arr[i] for key, arr in value.items()} if isinstance(value, dict) else value[i]

        for i in range(n_steps):
            self.add(**{name: at(value, i) for name, value in steps.items()})

    def _write(
        self,
        obs: ObsArray,
        next_obs: ObsArray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        pos, nxt = self.pos, (self.pos + 1) % self.buffer_size

        # The transitions being overwritten give their terminal observations back.
        old_slots = self.terminal_slot[pos]
        self._free_slots.extend(old_slots[old_slots >= 0].tolist())
        self.terminal_slot[pos] = -1

        def write(arr: np.ndarray, key: str | None) -> None:
            arr[pos] = _get(obs, key)
            # Write the next observation ahead so that windows can reach the write head.
            arr[nxt, ~done] = _get(next_obs, key)[~done]

        _map(write, self.observations)
        self.actions[pos] = action
        self.rewards[pos] = reward
        self.dones[pos] = done
        if self.handle_timeout_termination:
            # bool(np.any(...)): some wrappers report the flag as a 0-d or one-element array.
            self.timeouts[pos] = [bool(np.any(info.get("TimeLimit.truncated", False))) for info in infos]

        ended = np.flatnonzero(done)
        if ended.size:
            slots = self._alloc_terminal_slots(ended.size)
            self.terminal_slot[pos, ended] = slots

            def store(arr: np.ndarray, key: str | None) -> None:
                arr[slots] = _get(next_obs, key)[ended]

            _map(store, self.terminal_observations)

        if self.stored_state:
            assert self._acting_states is not None
            h, c = (np.swapaxes(s, 0, 1) for s in self._acting_states)  # (n_envs, n_layers, hidden)
            if self.hidden_states is None:
                self.hidden_states = np.zeros((self.buffer_size, *h.shape), dtype=np.float32)
                self.cell_states = np.zeros((self.buffer_size, *c.shape), dtype=np.float32)
            assert self.cell_states is not None  # allocated with hidden_states
            self.hidden_states[pos] = h
            self.cell_states[pos] = c

        self.pos = nxt
        if self.pos == 0:
            self.full = True

    def truncate_last_trajectory(self) -> None:
        """
        End the running episode of every env at the last stored step (as a time-limit truncation, bootstrapped from
        its already stored next observation). Called when ``learn()`` resets the envs, so that no window joins the
        interrupted episode with the next one.
        """
        if self.size() == 0:
            return
        last = (self.pos - 1) % self.buffer_size
        open_envs = np.flatnonzero(self.dones[last] == 0)
        if open_envs.size == 0:
            return
        slots = self._alloc_terminal_slots(open_envs.size)

        def store(term: np.ndarray, key: str | None) -> None:
            term[slots] = _get(self.observations, key)[self.pos, open_envs]

        _map(store, self.terminal_observations)
        self.terminal_slot[last, open_envs] = slots
        self.dones[last, open_envs] = 1.0
        self.timeouts[last, open_envs] = 1.0

    # -- sampling ------------------------------------------------------------------------------------------------
    def sample(  # type: ignore[override]  # SB3's ReplayBuffer.sample returns ReplayBufferSamples
        self, batch_size: int, env: VecNormalize | None = None
    ) -> SequenceBatch:
        """
        Sample ``batch_size`` windows (with replacement), uniformly over their first trained step.

        :param batch_size: Number of windows ``B``.
        :param env: Associated VecNormalize env, to normalize observations and rewards.
        :return: The windows' burn-in part, trained steps and next observation, apart (weights of one, no indices).
        """
        if self.size() == 0:
            raise ValueError("Cannot sample from an empty replay buffer")
        if self.full:
            # Every slot but the write head, whose observation already holds the next observation of the last step.
            starts = (self.pos + 1 + np.random.randint(0, self.buffer_size - 1, size=batch_size)) % self.buffer_size
        else:
            starts = np.random.randint(0, self.pos, size=batch_size)
        env_indices = np.random.randint(0, self.n_envs, size=batch_size)
        firsts = self._draw_episode_starts(batch_size)
        starts[: firsts.size], env_indices[: firsts.size] = np.divmod(firsts, self.n_envs)
        return self._windows_of(starts, env_indices, firsts.size, env)

    def _windows_of(
        self, starts: np.ndarray, env_indices: np.ndarray, n_first: int, env: VecNormalize | None
    ) -> SequenceBatch:
        """The batch of the windows at ``starts`` whose first ``n_first`` are episode starts: one batch, or the others
        with the episode-start windows as a batch of their own (:meth:`_separate_starts`)."""
        if n_first == starts.size and self._starts_have_own_length:
            return self._get_windows(starts, env_indices, env, self.start_window_length, 0)
        if not self._separate_starts(n_first, starts.size):
            return self._get_windows(starts, env_indices, env)
        first = self._get_windows(starts[:n_first], env_indices[:n_first], env, self.start_window_length, 0)
        return self._get_windows(starts[n_first:], env_indices[n_first:], env)._replace(episode_starts=first)

    def _draw_episode_starts(self, batch_size: int) -> np.ndarray:
        """
        The flat indices ``t * n_envs + env`` of the batch's ``round(episode_start_fraction * batch_size)`` windows
        that begin at an episode start, drawn (with replacement) among the stored ones as ``episode_start_draw`` says:
        uniformly, or in proportion to their episodes' stored lengths (:meth:`episode_start_lengths`); none while no
        episode start is stored yet (one long running episode), so that every window is drawn as usual.
        """
        n_first = round(self.current_start_fraction() * batch_size)
        firsts = self.episode_start_indices() if n_first > 0 else np.zeros(0, dtype=np.int64)
        if firsts.size == 0:
            return firsts
        if self.episode_start_draw == "step":
            cumulative = np.cumsum(self.episode_start_lengths(firsts))
            drawn = np.searchsorted(cumulative, np.random.random(n_first) * cumulative[-1], side="right")
            return firsts[np.minimum(drawn, firsts.size - 1)]
        return firsts[np.random.randint(0, firsts.size, size=n_first)]

    def episode_start_lengths(self, firsts: np.ndarray) -> np.ndarray:
        """
        The stored length of the episode that begins at each of ``firsts`` (:meth:`episode_start_indices`): the steps
        from it up to the next stored episode start of its env, or for its env's running episode up to the write head.

        :param firsts: Flat indices ``t * n_envs + env`` of stored episode starts.
        :return: Their episodes' lengths, ``>= 1``.
        """
        times, envs = np.divmod(firsts, self.n_envs)
        oldest, n_stored = self._stored_span()
        place = (times - oldest) % self.buffer_size  # steps after the oldest stored one; the write head is n_stored
        order = np.lexsort((place, envs))
        ordered_place, ordered_env = place[order], envs[order]
        following = np.append(ordered_place[1:], n_stored)
        following[:-1][ordered_env[1:] != ordered_env[:-1]] = n_stored  # an env's last start: up to the write head
        lengths = np.empty_like(place)
        lengths[order] = following - ordered_place
        return lengths

    def _stored_span(self) -> tuple[int, int]:
        """The time index of the oldest stored step and the number of stored steps per env (the write head left out)."""
        if self.full:
            return (self.pos + 1) % self.buffer_size, self.buffer_size - 1
        return 0, self.pos

    def current_start_fraction(self) -> float:
        """
        The fraction of the next batch drawn from episode starts: ``episode_start_fraction``, or with ``"auto"`` the
        share of the stored steps (the last ``auto_start_horizon`` transitions, if set) that lie within the first
        :attr:`start_window_length` steps of their episode, times ``auto_start_scale``, at most
        :data:`AUTO_START_FRACTION_CAP` (0 while nothing is stored).
        """
        if self.episode_start_fraction != "auto":
            return float(self.episode_start_fraction)
        oldest, n_stored = self._stored_span()
        if n_stored == 0:
            return 0.0
        length = self.start_window_length
        counted = (
            n_stored if self.auto_start_horizon is None else min(max(self.auto_start_horizon // self.n_envs, 1), n_stored)
        )
        # The counted steps and the length before them (the first step read counts as an episode's first step): a
        # counted step lies within the first length steps of its episode exactly when an episode began among its last
        # length steps, all read, so looking no further back gives the share the whole buffer would.
        n_read = min(counted + length, n_stored)
        order = (oldest + n_stored - n_read + np.arange(n_read)) % self.buffer_size
        began = np.roll(self.dones, 1, axis=0)[order] > 0
        began[0] = True
        time = np.arange(n_read)[:, None]
        position = time - np.maximum.accumulate(np.where(began, time, 0), axis=0)  # steps since the episode began
        share = float(np.mean(position[n_read - counted :] < length))
        return min(self.auto_start_scale * share, AUTO_START_FRACTION_CAP)

    def episode_start_indices(self) -> np.ndarray:
        """
        Flat indices ``t * n_envs + env`` of the stored steps that are the first step of an episode: the step after
        an episode end, and the very first step written. Once the buffer has wrapped, the oldest stored step is left
        out (the step before it, which would say whether an episode began there, is overwritten).
        """
        began = np.roll(self.dones, 1, axis=0) > 0  # began[t]: step t - 1 ended an episode
        stored = np.ones(self.buffer_size, dtype=bool)
        if self.full:
            stored[[self.pos, (self.pos + 1) % self.buffer_size]] = False  # the write head and the oldest step
        else:
            stored[self.pos :] = False
            began[0] = True  # the first step written
        return np.flatnonzero(began & stored[:, None])

    def update_priorities(self, indices: np.ndarray | None, priorities: np.ndarray | None) -> None:
        """
        Uniform replay keeps no priorities: nothing to do. :class:`PrioritizedSequenceReplayBuffer` sets them, so the
        algorithm gives every batch's priorities back without asking which buffer it has.

        :param indices: The ``indices`` of a :class:`~sb3_adrqn.common.type_aliases.SequenceBatch` (``None`` here).
        :param priorities: The new priorities of its windows (``None``: none computed, for uniform replay).
        """

    def _window_mask(
        self, starts: np.ndarray, env_indices: np.ndarray, length: int, burn_in: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Time indices ``[B, burn_in + length]`` of the windows whose first trained step is ``starts``, the mask
        ``[B, burn_in]`` of their real burn-in steps (those of the same episode before the start: a suffix) and the mask
        ``[B, length]`` of their real trained steps (from the start up to the episode end or the write head: a prefix).
        """
        size = self.buffer_size
        offsets = np.arange(burn_in + length) - burn_in  # relative to the start
        time_idx = (starts[:, None] + offsets) % size
        env_col = env_indices[:, None]
        trained = offsets[burn_in:]
        written = (self.pos - starts) % size if self.full else self.pos - starts
        ends = self.dones[time_idx[:, burn_in:], env_col] > 0
        ended_before = (np.cumsum(ends, axis=1) - ends) > 0
        mask = (trained[None, :] < written[:, None]) & ~ended_before
        if burn_in == 0:
            return time_idx, np.zeros((starts.shape[0], 0), dtype=bool), mask
        # Burn-in step at distance m = 1..k before the start: stored (not older than the oldest stored step, which
        # is the one after the write head once the buffer is full) and no episode end at distances 1..m.
        stored = (starts - self.pos - 1) % size if self.full else starts
        distance = np.arange(burn_in, 0, -1)  # the burn-in positions, earliest first
        back = self.dones[time_idx[:, :burn_in], env_col] > 0  # an episode ended at this step
        ended_after = np.cumsum(back[:, ::-1], axis=1)[:, ::-1] > 0  # an episode end here or later, before the start
        burn_in_mask = (distance[None, :] <= stored[:, None]) & ~ended_after
        return time_idx, burn_in_mask, mask

    def _get_windows(
        self,
        starts: np.ndarray,
        env_indices: np.ndarray,
        env: VecNormalize | None = None,
        length: int | None = None,
        burn_in: int | None = None,
    ) -> SequenceBatch:
        """The windows whose first trained step is ``starts`` (of ``length`` trained steps after ``burn_in`` steps;
        ``None``: the buffer's ``sequence_length`` and ``burn_in``)."""
        length = self.sequence_length if length is None else length
        burn_in = self.burn_in if burn_in is None else burn_in
        batch_size = starts.shape[0]
        time_idx, burn_in_mask, mask = self._window_mask(starts, env_indices, length, burn_in)
        steps = time_idx[:, burn_in:]  # the trained steps
        env_col = env_indices[:, None]
        rows = np.arange(batch_size)
        burn_in_lengths = burn_in_mask.sum(axis=1)
        last = mask.sum(axis=1) - 1  # the last real trained step (the first one is always real)
        last_t = steps[rows, last]
        # Observations of the whole window in one gather: the real burn-in and trained steps and the next observation
        # of the last real one; the rest is zeros. The batch gets the burn-in part and the rest apart (views).
        obs_time_idx = (starts[:, None] + np.arange(burn_in + length + 1) - burn_in) % self.buffer_size
        obs_mask = np.concatenate([burn_in_mask, mask, np.zeros((batch_size, 1), dtype=bool)], axis=1)
        obs_mask[rows, burn_in + last + 1] = True
        term_rows = np.flatnonzero(self.dones[last_t, env_indices] > 0)
        term_slots = self.terminal_slot[last_t[term_rows], env_indices[term_rows]]

        def gather(arr: np.ndarray, key: str | None) -> np.ndarray:
            out = arr[obs_time_idx, env_col]
            out[~obs_mask] = 0
            out[term_rows, burn_in + last[term_rows] + 1] = _get(self.terminal_observations, key)[term_slots]
            return out

        def tensors(obs: ObsArray, start: int, stop: int | None) -> th.Tensor | dict[str, th.Tensor]:
            return _map(lambda arr, _: self.to_torch(arr[:, start:stop], copy=False), obs)

        window_observations = self._normalize_obs(_map(gather, self.observations), env)
        actions = np.where(mask, self.actions[steps, env_col], 0)
        rewards = np.where(mask, self._normalize_reward(self.rewards[steps, env_col], env), 0.0)
        dones = self.dones[steps, env_col]
        if self.handle_timeout_termination:
            dones = dones * (1.0 - self.timeouts[steps, env_col])
        dones = np.where(mask, dones, 0.0)
        start_states: tuple[th.Tensor, th.Tensor] | None = None
        if self.stored_state and self.hidden_states is not None:
            assert self.cell_states is not None  # allocated with hidden_states
            # At each window's first real step; (B, n_layers, hidden) -> (n_layers, B, hidden), the layout nn.LSTM takes
            first = (starts - burn_in_lengths) % self.buffer_size

            def stored(arr: np.ndarray) -> th.Tensor:
                return self.to_torch(np.ascontiguousarray(np.swapaxes(arr[first, env_indices], 0, 1)))

            start_states = (stored(self.hidden_states), stored(self.cell_states))
        return SequenceBatch(
            burn_in_observations=tensors(window_observations, 0, burn_in) if burn_in else None,
            burn_in_lengths=th.as_tensor(burn_in_lengths, dtype=th.int64) if burn_in else None,
            observations=tensors(window_observations, burn_in, None),
            actions=self.to_torch(actions, copy=False).long(),
            rewards=self.to_torch(rewards.astype(np.float32), copy=False),
            dones=self.to_torch(dones.astype(np.float32), copy=False),
            mask=self.to_torch(mask.astype(np.float32), copy=False),
            start_states=start_states,
            weights=th.ones(batch_size, device=self.device),
            indices=None,
        )


def upgrade_saved_attributes(attributes: dict[str, Any], burn_in: int) -> None:
    """
    Bring the attributes of a saved buffer (a buffer file's or a pickle's) to this version's layout, in place. Buffers
    saved by earlier versions (buffer files of format version 1, and their pickles) counted the burn-in in
    ``sequence_length`` (``burn_in + L``) and named the stored state ``store_lstm_states``; buffers pickled before
    buffers had a burn-in have none: they hold the same data and are sampled with the loading model's.

    :param attributes: The buffer's attributes by name (its ``vars``, or a buffer file's plain attributes).
    :param burn_in: The burn-in of the loading model, for a buffer saved without one.
    """
    if "stored_state" not in attributes:  # the layout of the buffer file format's version 1
        if "sequence_length" in attributes:
            attributes["sequence_length"] = int(attributes["sequence_length"]) - int(attributes.get("burn_in", burn_in))
        attributes["stored_state"] = bool(attributes.pop("store_lstm_states", False))
    attributes.setdefault("burn_in", burn_in)
    attributes.setdefault("episode_start_fraction", 0.0)  # buffers saved before it existed sampled uniformly
    attributes.setdefault("episode_start_length", None)  # and drew every window at sequence_length
    attributes.setdefault("episode_start_draw", "episode")  # and drew the start windows' episodes uniformly
    attributes.setdefault("auto_start_horizon", None)  # and took the "auto" share over the whole buffer, unscaled
    attributes.setdefault("auto_start_scale", 1.0)


#: The largest fraction of a batch that ``episode_start_fraction="auto"`` draws from episode starts (the T-maze
#: recipe's half).
AUTO_START_FRACTION_CAP = 0.5


def check_episode_start_fraction(value: Any) -> float | str:
    """
    ``value`` as a float in ``[0, 1]``, or ``"auto"``; else a ``ValueError`` that names the problem.

    :param value: A given ``episode_start_fraction``.
    :return: The float, or ``"auto"``.
    """
    if isinstance(value, str):
        if value != "auto":
            raise ValueError(f"episode_start_fraction must be a number in [0, 1] or 'auto', got {value!r}")
        return value
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"episode_start_fraction must be in [0, 1] (or 'auto'), got {value}")
    return float(value)


def check_episode_start_length(
    value: Any, episode_start_fraction: float | str, buffer_size: int, n_envs: int = 1
) -> int | None:
    """
    ``value`` as an int ``>= 1`` that the buffer can hold with its next observation, or ``None``; else a
    ``ValueError`` that names the problem (also for a length given without windows from episode starts).

    :param value: A given ``episode_start_length``.
    :param episode_start_fraction: The buffer's ``episode_start_fraction`` (checked).
    :param buffer_size: The buffer's slots per env (``buffer_size // n_envs``).
    :param n_envs: Number of envs (for the message).
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"episode_start_length must be an integer >= 1 or None, got {value!r}")
    if episode_start_fraction == 0:
        raise ValueError(
            f"episode_start_length={value} sets the length of the windows from episode starts, but "
            "episode_start_fraction is 0 (no window is drawn from an episode start): give episode_start_fraction too"
        )
    if value + 1 > buffer_size:
        raise ValueError(
            f"episode_start_length={value} steps plus the next observation need {value + 1} slots, but the buffer "
            f"holds {buffer_size} per env; use buffer_size >= {(value + 1) * n_envs}"
        )
    return int(value)


#: The values of ``episode_start_draw``.
EPISODE_START_DRAWS = ("episode", "step")


def check_episode_start_draw(value: Any, episode_start_fraction: float | str) -> str:
    """
    ``value`` if it is one of :data:`EPISODE_START_DRAWS`, else a ``ValueError`` that names them (also for ``"step"``
    given without windows from episode starts).

    :param value: A given ``episode_start_draw``.
    :param episode_start_fraction: The buffer's ``episode_start_fraction`` (checked).
    :return: ``value``.
    """
    if value not in EPISODE_START_DRAWS:
        raise ValueError(f"episode_start_draw must be one of {EPISODE_START_DRAWS}, got {value!r}")
    if value != "episode" and episode_start_fraction == 0:
        raise ValueError(
            f"episode_start_draw={value!r} says how the windows from episode starts are drawn, but "
            "episode_start_fraction is 0 (none is drawn): give episode_start_fraction too"
        )
    return str(value)


def _positive_number(name: str, value: Any) -> float:
    """``value`` as a float if it is a finite number ``> 0`` (not a bool), else a ``ValueError`` that names ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not 0 < value < np.inf:
        raise ValueError(f"{name} must be a number > 0, got {value!r}")
    return float(value)


def check_auto_start(horizon: Any, scale: Any, episode_start_fraction: float | str) -> tuple[int | None, float]:
    """
    ``auto_start_horizon`` as an int ``>= 1`` or ``None`` and ``auto_start_scale`` as a float ``> 0``; else a
    ``ValueError`` that names the problem (also for either given without ``episode_start_fraction="auto"``, which
    alone reads them).

    :param horizon: A given ``auto_start_horizon``.
    :param scale: A given ``auto_start_scale``.
    :param episode_start_fraction: The buffer's ``episode_start_fraction`` (checked).
    :return: The horizon and the scale.
    """
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1):
        raise ValueError(f"auto_start_horizon must be an integer >= 1 (transitions) or None, got {horizon!r}")
    scale = _positive_number("auto_start_scale", scale)
    given = [
        name
        for name, value, default in (("auto_start_horizon", horizon, None), ("auto_start_scale", scale, 1.0))
        if value != default
    ]
    if given and episode_start_fraction != "auto":
        raise ValueError(
            f"{' and '.join(given)} {'shape' if len(given) > 1 else 'shapes'} the share that "
            "episode_start_fraction='auto' chooses, but "
            f"episode_start_fraction is {episode_start_fraction!r}: give episode_start_fraction='auto' too"
        )
    return (None if horizon is None else int(horizon)), float(scale)


#: The values of :class:`PrioritizedSequenceReplayBuffer`'s ``episode_start_weight``.
EPISODE_START_WEIGHTS = ("one", "mean")


def check_episode_start_weight(value: Any) -> str:
    """
    ``value`` if it is one of :data:`EPISODE_START_WEIGHTS`, else a ``ValueError`` that names them.

    :param value: A given ``episode_start_weight``.
    :return: ``value``.
    """
    if value not in EPISODE_START_WEIGHTS:
        raise ValueError(f"episode_start_weight must be one of {EPISODE_START_WEIGHTS}, got {value!r}")
    return str(value)


def check_episode_start_weight_scale(value: Any, episode_start_fraction: float | str) -> float:
    """
    ``value`` as a float ``> 0``; else a ``ValueError`` that names the problem (also for a scale other than 1 given
    without windows from episode starts, which alone it weighs).

    :param value: A given ``episode_start_weight_scale``.
    :param episode_start_fraction: The buffer's ``episode_start_fraction`` (checked).
    :return: ``value`` as a float.
    """
    scale = _positive_number("episode_start_weight_scale", value)
    if scale != 1 and episode_start_fraction == 0:
        raise ValueError(
            f"episode_start_weight_scale={value!r} scales the weight of the windows from episode starts, but "
            "episode_start_fraction is 0 (none is drawn): give episode_start_fraction too"
        )
    return scale


def check_episode_start_head_scale(
    value: Any, episode_start_fraction: float | str, sequence_length: int, start_window_length: int
) -> float:
    """
    ``value`` as a float ``> 0``; else a ``ValueError`` that names the problem (also for a scale other than 1 given
    without episode-start windows longer than ``sequence_length``, whose first ``sequence_length`` steps alone it
    weighs).

    :param value: A given ``episode_start_head_scale``.
    :param episode_start_fraction: The buffer's ``episode_start_fraction`` (checked).
    :param sequence_length: The buffer's ``sequence_length``.
    :param start_window_length: The trained steps of its episode-start windows (``episode_start_length`` or
        ``sequence_length``, checked).
    :return: ``value`` as a float.
    """
    scale = _positive_number("episode_start_head_scale", value)
    if scale != 1 and start_window_length <= sequence_length:
        why = (
            "episode_start_fraction is 0 (none is drawn): give episode_start_fraction and an episode_start_length too"
            if episode_start_fraction == 0
            else f"they are {start_window_length} steps long: give an episode_start_length > {sequence_length}"
        )
        raise ValueError(
            f"episode_start_head_scale={value!r} weighs the first sequence_length={sequence_length} steps of the "
            f"longer windows from episode starts, but {why}"
        )
    return scale


def _get(obs: Any, key: str | None) -> Any:
    return obs if key is None else obs[key]


class PrioritizedSequenceReplayBuffer(RecurrentSequenceReplayBuffer):
    """
    Prioritised sequence replay (Schaul et al. 2016; R2D2, Kapturowski et al. 2019): windows are drawn with
    probability ``p_i^α / Σ_k p_k^α`` where ``p_i`` is the priority of the window that starts at transition ``i``,
    held in a :class:`~sb3_adrqn.common.sum_tree.SumTree` (vectorised, stratified sampling). New transitions get the
    largest priority seen so far, so each is replayed at least about once; the algorithm gives back
    ``η·max|δ| + (1−η)·mean|δ|`` of each sampled window with :meth:`update_priorities`. Samples carry
    importance-sampling weights ``(P_min / P_i)^β`` (normalised by the batch maximum) and the flat start indices.

    With ``episode_start_fraction = f > 0`` the first ``round(f·B)`` windows of each batch begin at a stored episode
    start, drawn uniformly among them as in :class:`RecurrentSequenceReplayBuffer`, and the rest by priority. The
    episode-start windows are a deliberate shift of the training distribution (uniform replay leaves it uncorrected
    too); their importance-sampling weight is set by ``episode_start_weight``: ``"one"`` (the default) gives them 1,
    the largest a prioritised window gets, so at β near 1 they carry more of the batch's weight than their share
    (docs/results.md measures 0.75 of it at half the batch); ``"mean"`` gives them the mean weight of the batch's
    prioritised windows, so that each part of the batch weighs in proportion to its share; with an
    ``episode_start_length`` of their own, scaled by ``sequence_length / episode_start_length``, so that a longer
    window weighs as one of the others in all (the loss sums over steps). ``episode_start_weight_scale`` multiplies
    their weight after that (a 32-step start window's gradient is about twice that of a 10-step window of the same
    weight, mostly from its first steps: docs/results.md), and ``episode_start_head_scale`` the weight of only their
    first ``sequence_length`` steps, the episode beginnings, when they are longer (the later steps, which only the
    longer windows train, keep it). Their priorities are given back like every other window's.

    Everything else (windows, masks, terminal observations, stored states) is as in
    :class:`RecurrentSequenceReplayBuffer`.

    :param alpha: Priority exponent ``α`` (0: uniform sampling; 0.6 in PER, 0.9 in R2D2).
    :param eps: Added to every priority, so that no stored window becomes impossible to sample.
    :param episode_start_weight: The importance-sampling weight of the episode-start windows: ``"one"`` or
        ``"mean"`` (the batch's mean prioritised weight), see above.
    :param episode_start_weight_scale: A factor ``> 0`` on the episode-start windows' weight (1: none; another value
        needs ``episode_start_fraction``).
    :param episode_start_head_scale: A factor ``> 0`` on the weight of the first ``sequence_length`` steps of the
        episode-start windows (1: none; another value needs an ``episode_start_length > sequence_length``).
    :param kwargs: The arguments of :class:`RecurrentSequenceReplayBuffer`.
    """

    def __init__(
        self,
        *args: Any,
        alpha: float = 0.6,
        eps: float = 1e-6,
        episode_start_weight: str = "one",
        episode_start_weight_scale: float = 1.0,
        episode_start_head_scale: float = 1.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        if not alpha >= 0:
            raise ValueError(f"alpha (the priority exponent) must be >= 0, got {alpha}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        self.alpha = float(alpha)
        self.eps = float(eps)
        self.episode_start_weight = check_episode_start_weight(episode_start_weight)
        self.episode_start_weight_scale = check_episode_start_weight_scale(
            episode_start_weight_scale, self.episode_start_fraction
        )
        self.episode_start_head_scale = check_episode_start_head_scale(
            episode_start_head_scale, self.episode_start_fraction, self.sequence_length, self.start_window_length
        )
        self.max_priority = 1.0
        self.priorities = SumTree(self.buffer_size * self.n_envs)

    def _write(self, *args: Any) -> None:
        pos = self.pos
        super()._write(*args)
        envs = np.arange(self.n_envs)
        # The new starts get the largest priority so far; the write head (not a valid start) gets none.
        self.priorities.update(
            np.concatenate([pos * self.n_envs + envs, self.pos * self.n_envs + envs]),
            np.repeat([self.max_priority**self.alpha, 0.0], self.n_envs),
        )

    def sample(  # type: ignore[override]  # SB3's ReplayBuffer.sample returns ReplayBufferSamples, takes no beta
        self, batch_size: int, env: VecNormalize | None = None, beta: float = 0.4
    ) -> SequenceBatch:
        """
        Sample ``batch_size`` windows in proportion to their priority.

        :param batch_size: Number of windows ``B``.
        :param env: Associated VecNormalize env, to normalize observations and rewards.
        :param beta: Importance-sampling exponent ``β`` (0: no correction, 1: full correction).
        :return: As :meth:`RecurrentSequenceReplayBuffer.sample`, with importance-sampling ``weights`` and the
            ``indices`` to give back to :meth:`update_priorities`.
        """
        if self.size() == 0:
            raise ValueError("Cannot sample from an empty replay buffer")
        firsts = self._draw_episode_starts(batch_size)
        weights = np.ones(batch_size)  # the episode-start windows' weight: uncorrected, as in uniform replay
        indices = np.concatenate([firsts, self.priorities.sample(batch_size - firsts.size)]).astype(np.int64)
        if firsts.size < batch_size:
            probs = self.priorities[indices[firsts.size :]]
            weights[firsts.size :] = (probs.min() / probs) ** beta  # (N P_i)^-β / max_j (N P_j)^-β over the batch
            if self.episode_start_weight == "mean":
                weights[: firsts.size] = weights[firsts.size :].mean()
                if self._separate_starts(firsts.size, batch_size):  # longer windows: each weighs as one of the others
                    weights[: firsts.size] *= self.sequence_length / self.start_window_length
        weights[: firsts.size] *= self.episode_start_weight_scale
        starts, env_indices = np.divmod(indices, self.n_envs)
        samples = self._windows_of(starts, env_indices, firsts.size, env)
        if samples.episode_starts is None:
            all_starts = firsts.size == batch_size and self._starts_have_own_length
            return samples._replace(
                weights=self.to_torch(weights.astype(np.float32)),
                indices=indices,
                step_weights=self._start_step_weights() if all_starts else None,
            )
        n_first = firsts.size
        first = samples.episode_starts._replace(
            weights=self.to_torch(weights[:n_first].astype(np.float32)),
            indices=indices[:n_first],
            step_weights=self._start_step_weights(),
        )
        return samples._replace(
            weights=self.to_torch(weights[n_first:].astype(np.float32)), indices=indices[n_first:], episode_starts=first
        )

    def _start_step_weights(self) -> th.Tensor | None:
        """The per-step factors ``[episode_start_length]`` of the longer episode-start windows: ``episode_start_head_scale``
        on their first ``sequence_length`` steps, 1 on the rest; ``None`` without a head scale."""
        if self.episode_start_head_scale == 1:
            return None
        factors = np.ones(self.start_window_length, dtype=np.float32)
        factors[: self.sequence_length] = self.episode_start_head_scale
        return self.to_torch(factors)

    def reset_priorities(self) -> None:
        """Give every stored start the largest priority so far (as new transitions get) and the rest none."""
        n_stored = self.buffer_size if self.full else self.pos
        leaves = np.zeros(self.buffer_size * self.n_envs)
        starts = (self.pos + 1 + np.arange(n_stored - 1)) % self.buffer_size if self.full else np.arange(n_stored)
        flat = (starts[:, None] * self.n_envs + np.arange(self.n_envs)).reshape(-1)
        leaves[flat] = self.max_priority**self.alpha
        self.priorities.update(np.arange(leaves.size), leaves)

    def update_priorities(self, indices: np.ndarray | None, priorities: np.ndarray | None) -> None:
        """
        Set the priorities of the windows sampled at ``indices`` (the ``indices`` of a sample).

        :param indices: Flat start indices ``t * n_envs + env``.
        :param priorities: New priorities ``p_i >= 0`` (before the exponent ``α``).
        """
        if indices is None or priorities is None:
            raise ValueError("update_priorities needs the indices of a prioritised sample and their priorities")
        priorities = np.asarray(priorities, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(priorities)):
            raise ValueError(f"Non-finite priorities (NaN or inf, a diverging TD error?): {priorities}")
        self.priorities.update(indices, (np.abs(priorities) + self.eps) ** self.alpha)
        self.max_priority = max(self.max_priority, float(np.abs(priorities).max(initial=0.0)) + self.eps)
