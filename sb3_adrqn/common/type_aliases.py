"""Named tuples and aliases shared by the buffer, the policy and the algorithm."""

from typing import NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import TensorDict

#: Hidden and cell state of the LSTM(s) as numpy arrays, each shaped ``(n_layers, n_envs, hidden)``,
#: the same convention as sb3-contrib's RecurrentPPO ``predict``.
RNNStates = tuple[np.ndarray, np.ndarray]

#: The same state as torch tensors.
TorchRNNStates = tuple[th.Tensor, th.Tensor]


class RecurrentSequenceReplayBufferSamples(NamedTuple):
    """
    A batch of ``B`` windows of ``L`` consecutive transitions from one episode of one env.

    :param observations: ``L + 1`` observations per window, shaped ``[B, L + 1, ...]`` (a dict of such tensors for
        Dict spaces). Position ``k + 1`` is the next observation of step ``k``; when step ``k`` ends the episode it is
        the terminal observation that the VecEnv auto-reset replaced. Padded positions are zeros.
    :param actions: Actions ``a_t`` taken, ``[B, L]`` (long).
    :param rewards: Rewards ``r_t``, ``[B, L]``.
    :param dones: 1 where step ``t`` is terminal (not bootstrapped; time-limit truncations are 0), ``[B, L]``.
    :param mask: 1 for real steps of the window, 0 for padding after the episode end or the write head, ``[B, L]``;
        with burn-in also 0 for the burn-in steps before the episode start (front padding).
    :param lstm_states: With ``store_lstm_states``: the acting-time ``(h, c)`` at each window's first real step (the
        state the agent had before that observation), each ``(n_layers, B, hidden)``; else ``None``.
    :param weights: With prioritised replay: the importance-sampling weight of each window, ``[B]``; else ``None``.
    :param indices: With prioritised replay: the flat ``t * n_envs + env`` index of each window's start, ``[B]``, to
        give back to ``update_priorities``; else ``None``.
    :param burn_in_lengths: With burn-in: how many of the burn-in steps before each window's first trained step are
        real (the last ones; the rest is front padding), a CPU ``int64`` tensor ``[B]`` (packed sequences take their
        lengths on the CPU); else ``None``.
    """

    observations: th.Tensor | TensorDict
    actions: th.Tensor
    rewards: th.Tensor
    dones: th.Tensor
    mask: th.Tensor
    lstm_states: tuple[th.Tensor, th.Tensor] | None = None
    weights: th.Tensor | None = None
    indices: np.ndarray | None = None
    burn_in_lengths: th.Tensor | None = None
