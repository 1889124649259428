"""Named tuples and aliases shared by the buffer, the policy and the algorithm."""

from typing import Any, NamedTuple, Optional

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import TensorDict

#: Hidden and cell state of the LSTM(s) as numpy arrays, each shaped ``(n_layers, n_envs, hidden)``,
#: the same convention as sb3-contrib's RecurrentPPO ``predict``.
RNNStates = tuple[np.ndarray, np.ndarray]

#: The same state as torch tensors.
TorchRNNStates = tuple[th.Tensor, th.Tensor]


class SequenceBatch(NamedTuple):
    """
    A batch of ``B`` training windows, each of one episode of one env: ``burn_in`` steps that only warm up the LSTM
    state, then ``L`` (``sequence_length``) trained steps and the next observation of the last one. The parts come
    apart: nothing downstream slices the window.

    :param burn_in_observations: The observations of the burn-in steps, ``[B, burn_in, ...]`` (a dict of such
        tensors for Dict spaces), the steps right before the first trained one; ``None`` without burn-in. The steps
        before the episode start (or the oldest stored step) are front padding, zeros.
    :param burn_in_lengths: With burn-in: how many of the burn-in steps of each window are real (the last ones; the
        rest is front padding), a CPU ``int64`` tensor ``[B]`` (packed sequences take their lengths on the CPU);
        ``None`` without burn-in.
    :param observations: The ``L`` trained steps' observations and the next observation of the last one,
        ``[B, L + 1, ...]`` (a dict of such tensors for Dict spaces). Position ``k + 1`` is the next observation of
        step ``k``; when step ``k`` ends the episode it is the terminal observation that the VecEnv auto-reset
        replaced. Padded positions are zeros.
    :param actions: Actions ``a_t`` taken at the trained steps, ``[B, L]`` (long, indices ``action - start``).
    :param rewards: Rewards ``r_t``, ``[B, L]``.
    :param dones: 1 where step ``t`` is terminal (not bootstrapped; time-limit truncations are 0), ``[B, L]``.
    :param mask: 1 for the real trained steps, 0 for the padding after the episode end or the write head, ``[B, L]``
        (a prefix of each window; the first step is always real).
    :param start_states: With ``stored_state``: the acting-time ``(h, c)`` at each window's first real step, burn-in
        included (the state the agent had before that observation), each ``(n_layers, B, state_size)``; ``None``:
        the zero state.
    :param weights: The importance-sampling weight of each window, ``[B]``: ones for uniform replay.
    :param indices: With prioritised replay: the flat ``t * n_envs + env`` index of each window's first trained step,
        ``[B]``, to give back to ``update_priorities``; ``None`` for uniform replay.
    :param episode_starts: The batch's windows from episode starts when they are longer than the others (the
        buffer's ``episode_start_length``): a batch of their own, ``[B_s, L_s, ...]``, without burn-in (they begin at
        the episode's first step); ``None`` when every window is in this batch. Its ``indices`` follow this batch's
        in :meth:`parts` order.
    :param step_weights: A factor on the loss weight of each trained step, ``[L]`` (the same for every window of the
        batch); ``None``: 1 (see :meth:`loss_weights`).
    """

    burn_in_observations: th.Tensor | TensorDict | None
    burn_in_lengths: th.Tensor | None
    observations: th.Tensor | TensorDict
    actions: th.Tensor
    rewards: th.Tensor
    dones: th.Tensor
    mask: th.Tensor
    start_states: TorchRNNStates | None
    weights: th.Tensor
    indices: np.ndarray | None
    # Optional[...]: NamedTuple evaluates its annotations, and the class is not defined yet here.
    episode_starts: Optional["SequenceBatch"] = None  # noqa: UP045
    step_weights: th.Tensor | None = None

    def parts(self) -> tuple["SequenceBatch", ...]:
        """The batches to unroll, each of one window length: this one, then :attr:`episode_starts` if it has them."""
        return (self,) if self.episode_starts is None else (self, self.episode_starts)

    def select(self, idx: th.Tensor) -> "SequenceBatch":
        """
        The windows ``idx`` of this batch (its own windows, not :attr:`episode_starts`, which the selection drops), each
        with all its parts: burn-in, trained steps, stored start state, weight and index.

        :param idx: Window positions, a ``long`` tensor ``[K]``.
        :return: A batch of ``K`` windows.
        """

        def take(x: th.Tensor | TensorDict | None) -> Any:
            if x is None:
                return None
            return {key: value[idx] for key, value in x.items()} if isinstance(x, dict) else x[idx]

        return self._replace(
            burn_in_observations=take(self.burn_in_observations),
            burn_in_lengths=None if self.burn_in_lengths is None else self.burn_in_lengths[idx.cpu()],
            observations=take(self.observations),
            actions=take(self.actions),
            rewards=take(self.rewards),
            dones=take(self.dones),
            mask=take(self.mask),
            start_states=None if self.start_states is None else (self.start_states[0][:, idx], self.start_states[1][:, idx]),
            weights=take(self.weights),
            indices=None if self.indices is None else self.indices[idx.cpu().numpy()],
            episode_starts=None,
        )

    def loss_weights(self) -> th.Tensor:
        """The weight of each trained step's TD loss, ``[B, L]``: its window's :attr:`weights` times the step's
        :attr:`step_weights` (the mask, applied apart, leaves out the padding)."""
        weights = self.weights[:, None].expand_as(self.mask)
        return weights if self.step_weights is None else weights * self.step_weights


#: The name of :class:`SequenceBatch` before it separated the burn-in part (kept for imports).
RecurrentSequenceReplayBufferSamples = SequenceBatch
