"""Recurrent Q-networks for ADRQN (coupled action-observation LSTM), DDRQN (decoupled streams) and DRQN."""

from collections.abc import Iterator, Mapping
from typing import Any, Literal, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.preprocessing import is_image_space, maybe_transpose, preprocess_obs
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import is_vectorized_observation
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from sb3_adrqn.adrqn.acting_cache import (
    InputProjectionCache,
    input_projection,
    layer_weights,
    lstm_weight,
    step_from_projection,
    upper_layers_step,
)
from sb3_adrqn.common.normalization import RunningObservationNormalizer, check_normalizable
from sb3_adrqn.common.torch_layers import ActionObservationExtractor, PaperCNN, has_previous_action, split_observation_space
from sb3_adrqn.common.type_aliases import RNNStates, SequenceBatch, TorchRNNStates
from sb3_adrqn.common.wrappers import OBS_KEY, PREV_ACTION_KEY, PREV_REWARD_KEY, check_noop_action

ActionInput = Literal["coupled", "decoupled", "none"]
#: Inside the network, the recurrent streams stay apart: one ``(h, c)`` per LSTM (one, or DDRQN's two), and the
#: input features of each.
StreamStates = tuple[TorchRNNStates, ...]
StreamFeatures = tuple[th.Tensor, ...]
ACTION_INPUTS: tuple[str, ...] = ("coupled", "decoupled", "none")

#: Network sizes that ``lstm_hidden_size=None`` / ``action_embedding_dim=None`` resolve to: the paper's 512/512 for
#: convolutional networks on images (they balance the 3136 convolutional features), small ones for vector
#: observations and flattened images, where the paper's sizes train at a tenth of the speed and no better
#: (docs/adrqn.md, "Parameters").
IMAGE_SIZES = dict(lstm_hidden_size=512, action_embedding_dim=512)
VECTOR_SIZES = dict(lstm_hidden_size=64, action_embedding_dim=16)


def has_image_observations(observation_space: spaces.Space) -> bool:
    """Whether the observation part of ``observation_space`` (the previous action left out) is or holds an image."""
    obs_space, _ = split_observation_space(observation_space)
    parts = obs_space.spaces.values() if isinstance(obs_space, spaces.Dict) else [obs_space]
    return any(is_image_space(part, check_channels=False) for part in parts)


def uses_image_network(
    observation_space: spaces.Space, features_extractor_class: type[BaseFeaturesExtractor] | None = None
) -> bool:
    """
    Whether a network for ``observation_space`` gets the image defaults: its extractor is convolutional
    (:class:`PaperCNN`, ``CnnLstmPolicy``), or the observations hold an image that the extractor does not flatten
    (``MultiInputLstmPolicy``'s ``CombinedExtractor`` convolves it; an unknown extractor is taken to). Images that
    ``MlpLstmPolicy``'s ``FlattenExtractor`` flattens (MinAtar's 10×10 frames) get the vector defaults.
    """
    if features_extractor_class is not None and issubclass(features_extractor_class, FlattenExtractor):
        return False
    return _sees_images(observation_space, features_extractor_class)


def default_network_sizes(
    observation_space: spaces.Space, features_extractor_class: type[BaseFeaturesExtractor] | None = None
) -> dict[str, int]:
    """
    The ``lstm_hidden_size`` and ``action_embedding_dim`` that ``None`` stands for: :data:`IMAGE_SIZES` for an image
    network (:func:`uses_image_network`), else :data:`VECTOR_SIZES`.
    """
    return dict(IMAGE_SIZES if uses_image_network(observation_space, features_extractor_class) else VECTOR_SIZES)


def network_sizes_of_older_files(
    observation_space: spaces.Space, features_extractor_class: type[BaseFeaturesExtractor] | None = None
) -> dict[str, int]:
    """
    What ``None`` resolved to for the files saved before the model wrote its sizes into ``policy_kwargs``: the image
    sizes for any image observation, flattened or not (and for a :class:`PaperCNN`), else the vector sizes.
    """
    return dict(IMAGE_SIZES if _sees_images(observation_space, features_extractor_class) else VECTOR_SIZES)


def _sees_images(observation_space: spaces.Space, features_extractor_class: type[BaseFeaturesExtractor] | None = None) -> bool:
    """Whether the observations hold an image (flattened or not) or the extractor is a :class:`PaperCNN`."""
    return has_image_observations(observation_space) or (
        features_extractor_class is not None and issubclass(features_extractor_class, PaperCNN)
    )


def default_layer_norm(
    observation_space: spaces.Space,
    features_extractor_class: type[BaseFeaturesExtractor] | None = None,
    action_input: ActionInput = "coupled",
) -> bool:
    """
    The ``layer_norm`` that :class:`~sb3_adrqn.ADRQN` gives a policy when ``policy_kwargs`` leaves it out: on for
    DDRQN's network (``action_input="decoupled"``) with vector observations, where the POMDP suite measured it better
    on all three tasks (P(with > without) = 0.81 [0.64, 0.96]); off for ADRQN's network (0.52 [0.37, 0.66] over the
    three tasks) and DRQN's (0.18 [0.00, 0.40] on the CartPole tasks), and for image observations, flattened or not
    (unmeasured there). docs/results.md, "Layer normalisation as a default?".
    """
    return action_input == "decoupled" and not _sees_images(observation_space, features_extractor_class)


class RecurrentQNetwork(BaseModel):
    """
    Recurrent action-value network: ``(a_{t-1}, o_t)`` features → LSTM → Q head.

    * ``action_input="coupled"`` (ADRQN): ``[conv(o_t) | embed(a_{t-1})]`` goes through one LSTM.
    * ``action_input="decoupled"`` (DDRQN): ``conv(o_t)`` and ``embed(a_{t-1})`` go through two LSTMs whose outputs are
      concatenated before the head. The two streams stay apart inside the network (features, states, burn-in); the
      state it takes and returns (acting, stored states) is the two LSTM states side by side along the hidden
      dimension, ``(n_layers, n_envs, lstm_hidden_size + action_lstm_hidden_size)``.
    * ``action_input="none"`` (DRQN): only ``conv(o_t)`` goes through the LSTM.

    :param observation_space: Observation space.
    :param action_space: Discrete action space.
    :param features_extractor: An :class:`~sb3_adrqn.common.torch_layers.ActionObservationExtractor`.
    :param lstm_hidden_size: Units of the (observation) LSTM.
    :param n_lstm_layers: Stacked LSTM layers.
    :param action_input: Which model: ``"coupled"`` (ADRQN), ``"decoupled"`` (DDRQN) or ``"none"`` (DRQN).
    :param action_lstm_hidden_size: Units of the action LSTM of the decoupled variant.
    :param net_arch: Hidden layers of the Q head after the LSTM (``[]``: a single linear layer, the paper's).
    :param activation_fn: Activation of the Q head's hidden layers.
    :param normalize_images: Whether to divide images by 255.
    :param dueling: Dueling head (Wang et al. 2016): ``Q = V + A - mean_a A``, each stream with ``net_arch``.
    :param lstm_kwargs: Extra keyword arguments for the ``nn.LSTM`` layers (e.g. ``dropout``, ``bias``), as in
        sb3-contrib's ``RecurrentPPO``; see :func:`check_lstm_kwargs`.
    :param layer_norm: Normalise the LSTM output (``nn.LayerNorm``, with its affine weights) before the Q head, the
        layer normalisation that stabilises TD learning in Gallici et al. (2024, *Simplifying Deep Temporal
        Difference Learning*); part of :attr:`q_net` (the head), so the acting cache and the states are unchanged.
    :param chrono_init: Chrono initialisation of the LSTM gate biases (:func:`chrono_init_`) for memories of up to
        this many steps; ``None``: PyTorch's initialisation.
    """

    action_space: spaces.Discrete
    features_extractor: ActionObservationExtractor
    #: Acting steps reuse the first LSTM layer's input projections of inputs that recur exactly (blank frames per
    #: previous action; DDRQN's action stream), on the CPU without gradient: see :mod:`~sb3_adrqn.adrqn.acting_cache`.
    #: Set to ``False`` (on the class or a network) to compute every step in full.
    use_acting_cache: bool = True
    #: The cache is used only when the first LSTM layers' input weights number at least this many (2^21; the
    #: paper's 3648 x 2048 do): below it a lookup costs more than the product it saves (measured on the CPU,
    #: docs/benchmarks.md, "Fixed per-call costs of the vector defaults"). The plain step computes the same values
    #: (bit for bit with one env).
    acting_cache_min_weights: int = 2**21

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: ActionObservationExtractor,
        lstm_hidden_size: int = 512,
        n_lstm_layers: int = 1,
        action_input: ActionInput = "coupled",
        action_lstm_hidden_size: int | None = None,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        dueling: bool = False,
        lstm_kwargs: dict[str, Any] | None = None,
        layer_norm: bool = False,
        chrono_init: int | None = None,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.chrono_init = check_chrono_init(chrono_init)
        self.dueling = dueling
        self.layer_norm = bool(layer_norm)
        self.lstm_hidden_size = lstm_hidden_size = int(lstm_hidden_size)
        self.n_lstm_layers = n_lstm_layers = int(n_lstm_layers)
        self.lstm_kwargs = check_lstm_kwargs(lstm_kwargs)
        self.action_input = action_input
        self.net_arch = [] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.action_lstm_hidden_size = 0
        # nn.LSTM wants Python ints (SB3's flattened sizes of MultiDiscrete spaces are numpy integers).
        obs_dim, act_dim = int(features_extractor.obs_features_dim), int(features_extractor.action_features_dim)
        lstm_kwargs = dict(num_layers=n_lstm_layers, batch_first=True, **self.lstm_kwargs)
        if action_input == "decoupled":
            self.action_lstm_hidden_size = int(action_lstm_hidden_size or lstm_hidden_size)
            self.lstm = nn.LSTM(obs_dim, lstm_hidden_size, **lstm_kwargs)
            self.action_lstm: nn.LSTM | None = nn.LSTM(act_dim, self.action_lstm_hidden_size, **lstm_kwargs)
        else:
            self.lstm = nn.LSTM(obs_dim + act_dim, lstm_hidden_size, **lstm_kwargs)
            self.action_lstm = None
        if self.chrono_init is not None:
            for lstm in self._lstms():
                chrono_init_(lstm, self.chrono_init)
        self.state_size = self.lstm_hidden_size + self.action_lstm_hidden_size
        n_actions = int(action_space.n)
        head: nn.Module = (
            DuelingHead(self.state_size, n_actions, self.net_arch, activation_fn)
            if dueling
            else nn.Sequential(*create_mlp(self.state_size, n_actions, self.net_arch, activation_fn))
        )
        self.q_net: nn.Module = nn.Sequential(nn.LayerNorm(self.state_size), head) if self.layer_norm else head
        #: The acting step's cached input projections (:attr:`use_acting_cache`).
        self.acting_cache = InputProjectionCache(self._projection_parameters)

    def _projection_parameters(self) -> Iterator[nn.Parameter]:
        """The parameters the cached input projections depend on: the extractor and each LSTM's first input layer."""
        yield from self.features_extractor.parameters()
        for lstm in self._lstms():
            yield cast(nn.Parameter, lstm.weight_ih_l0)  # the stubs type LSTM weights as Tensor | Module
            if lstm.bias:
                yield cast(nn.Parameter, lstm.bias_ih_l0)

    @property
    def lstm_state_shape(self) -> tuple[int, int]:
        """``(n_layers, state_size)``: the state of one env without the env dimension."""
        return self.n_lstm_layers, self.state_size

    def initial_state(self, n_envs: int) -> TorchRNNStates:
        """
        The zero state, hidden and cell, each ``(n_layers, n_envs, state_size)``: the paper's start of every window
        and of every episode. The one place where a zero state is made (acting's, the policy's and burn-in's).
        """
        zeros = th.zeros(self.n_lstm_layers, n_envs, self.state_size, device=self.device)
        return zeros, zeros.clone()

    def _lstms(self) -> tuple[nn.LSTM, ...]:
        """The recurrent streams: one LSTM, or the observation and the action LSTMs of the decoupled variant."""
        return (self.lstm,) if self.action_lstm is None else (self.lstm, self.action_lstm)

    def _split_state(self, state: TorchRNNStates | None) -> StreamStates | None:
        """
        The state of each stream, from the public state (the streams' states side by side along the last dimension,
        as ``predict`` returns them and the buffer stores them); ``None`` stays ``None`` (the zero state).
        """
        if state is None or self.action_lstm is None:
            return None if state is None else (state,)
        h = self.lstm_hidden_size
        return (
            (state[0][..., :h].contiguous(), state[1][..., :h].contiguous()),
            (state[0][..., h:].contiguous(), state[1][..., h:].contiguous()),
        )

    @staticmethod
    def _join_state(states: StreamStates) -> TorchRNNStates:
        """The public state of the streams' states (the inverse of :meth:`_split_state`)."""
        if len(states) == 1:
            return states[0]
        return th.cat([h for h, _ in states], dim=-1), th.cat([c for _, c in states], dim=-1)

    def _recurrent(
        self, features: StreamFeatures, states: StreamStates | None, lengths: th.Tensor | None = None
    ) -> tuple[th.Tensor | None, StreamStates]:
        """
        Run each stream's LSTM over its features ``[B, T, F_i]`` from its state (zeros when ``states`` is ``None``).
        With ``lengths`` (CPU, ``[B]``, each >= 1) only the first ``lengths[b]`` steps of window ``b`` count: the final
        states are those after its last counted step, and no output sequence is returned.

        :return: The streams' outputs side by side ``[B, T, state_size]`` (the Q head's input), and their final states.
        """
        outputs, finals = [], []
        for i, (lstm, inputs) in enumerate(zip(self._lstms(), features, strict=True)):
            output, final = _run_lstm(lstm, inputs, None if states is None else states[i], lengths)
            outputs.append(output)
            finals.append(final)
        if any(output is None for output in outputs):
            return None, tuple(finals)
        latent = outputs[0] if len(outputs) == 1 else th.cat(cast(list[th.Tensor], outputs), dim=-1)
        return latent, tuple(finals)

    def _stream_features(self, obs: PyTorchObs) -> StreamFeatures:
        """
        The inputs of the streams for a batch of observations ``[N, ...]``: ``[obs | action]`` features for the one
        LSTM of ADRQN (observation features only for DRQN), the two parts apart for DDRQN's two LSTMs.
        """
        return self._preprocessed_features(self._preprocess(obs))

    def _preprocess(self, obs: PyTorchObs) -> PyTorchObs:
        """
        SB3's ``preprocess_obs`` for this network (what ``extract_features`` does before the extractor), then the
        policy's observation normaliser, if it has one, on the observation part (:attr:`observation_normalizer`).
        """
        preprocessed = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        normalizer = self.observation_normalizer
        if normalizer is None:
            return preprocessed
        if isinstance(preprocessed, dict):
            return {**preprocessed, OBS_KEY: normalizer(preprocessed[OBS_KEY])}
        return normalizer(preprocessed)

    @property
    def observation_normalizer(self) -> RunningObservationNormalizer | None:
        """
        The policy's observation normaliser, shared by its online, target and average networks (one set of statistics,
        as ``VecNormalize`` gives every network the same normalised inputs); ``None``: raw observations. Held outside
        this module's children (:meth:`share_observation_normalizer`), so that it is saved once, with the policy. A
        ``copy.deepcopy`` of a network alone gets a copy of the statistics as they are, which the algorithm does not
        update: share the policy's again to follow them. With it, the acting cache finds no blank rows (a blank
        observation normalises to ``-mean / std``, not zeros), so every acting step is computed in full.
        """
        return self.__dict__.get("_observation_normalizer")

    def share_observation_normalizer(self, normalizer: RunningObservationNormalizer | None) -> None:
        """Normalise the observation part of this network's inputs with ``normalizer`` (the policy's; ``None``: none)."""
        self.__dict__["_observation_normalizer"] = normalizer

    def _preprocessed_features(self, preprocessed: PyTorchObs) -> StreamFeatures:
        """:meth:`_stream_features` of observations already preprocessed."""
        if self.action_lstm is None:
            return (self.features_extractor(preprocessed),)
        obs_features, action_features = self.features_extractor.streams(preprocessed)
        assert action_features is not None  # the decoupled variant embeds the previous action (checked at construction)
        return obs_features, action_features

    def forward(
        self, obs: PyTorchObs, lstm_states: TorchRNNStates, episode_starts: th.Tensor
    ) -> tuple[th.Tensor, TorchRNNStates]:
        """
        One step for a batch of envs (acting): the state is zeroed where ``episode_starts`` is 1, then advanced.

        :param obs: Observations ``[n_envs, ...]``.
        :param lstm_states: ``(h, c)``, each ``(n_layers, n_envs, state_size)``.
        :param episode_starts: ``[n_envs]``, 1 where the observation is the first of an episode.
        :return: Q-values ``[n_envs, n_actions]`` and the new state.
        """
        keep = (1.0 - episode_starts.float()).view(1, -1, 1)
        states = self._split_state((lstm_states[0] * keep, lstm_states[1] * keep))
        assert states is not None
        preprocessed = self._preprocess(obs)  # once per step, for the cached and the plain step alike
        step = self._cached_step(obs, preprocessed, states) if self._acting_cache_applies() else None
        if step is None:
            features = tuple(part.unsqueeze(1) for part in self._preprocessed_features(preprocessed))
            latent, new_states = self._recurrent(features, states)
            assert latent is not None
            latent = latent.squeeze(1)
        else:
            latent, new_states = step
        return self.q_net(latent), self._join_state(new_states)

    def _acting_cache_applies(self) -> bool:
        """
        Whether this acting step may reuse cached input projections (:mod:`~sb3_adrqn.adrqn.acting_cache`): switched
        on, no gradient wanted, on the CPU (finding the blank rows on a GPU would cost a host sync), no previous reward
        in the input (it varies continuously), every LSTM one that :func:`_lstm_step` steps exactly, and input
        projections large enough to be worth caching (:attr:`acting_cache_min_weights`).
        """
        return (
            self.use_acting_cache
            and sum(lstm_weight(lstm, "weight_ih_l0").numel() for lstm in self._lstms()) >= self.acting_cache_min_weights
            and not th.is_grad_enabled()
            and self.lstm.weight_ih_l0.device.type == "cpu"
            and not self.features_extractor.has_prev_reward
            and all(_steps_as_cells(lstm) for lstm in self._lstms())
        )

    def _cached_step(
        self, obs: PyTorchObs, preprocessed: PyTorchObs, states: StreamStates
    ) -> tuple[th.Tensor, StreamStates] | None:
        """
        The acting step with the first LSTM layer's input projections of recurring inputs looked up: blank
        observations (per previous action) and, in DDRQN, the action stream's input. ``None`` when no input of this
        step recurs (the plain step is then as fast).

        :param obs: The raw observations (the previous action's index keys the cached rows).
        :param preprocessed: The same, preprocessed (:meth:`_preprocess`).
        """
        extractor = self.features_extractor
        blank = extractor.blank_rows(preprocessed)
        decoupled = self.action_lstm is not None
        n_envs, n_blank = blank.shape[0], int(blank.sum())
        if n_blank == 0 and not decoupled:
            return None
        cache = self.acting_cache
        cache.refresh()
        # The previous action of each row, the key of its cached rows (-1 where the input does not depend on it).
        if extractor.action_embedding is None:
            actions = th.full((n_envs,), -1, dtype=th.long)
        else:
            actions = cast(dict[str, th.Tensor], obs)[PREV_ACTION_KEY].reshape(n_envs).long()
        lstms = self._lstms()

        def blank_projection(i: int) -> th.Tensor:  # the observation stream's projection of the i-th blank row
            return input_projection(lstms[0], self._preprocessed_features(_row(preprocessed, int(blank_index[i])))[0])

        # The observation stream: blank rows looked up, the others projected as one batch.
        blank_index = blank.nonzero().flatten()
        obs_keys = th.full_like(actions, -1) if decoupled else actions
        cached = cache.rows(0, obs_keys[blank_index], blank_projection) if n_blank else None
        if cached is not None and n_blank == n_envs:
            projection = cached
        else:
            projection = input_projection(lstms[0], self._preprocessed_features(_select_rows(preprocessed, ~blank))[0])
            if cached is not None:
                full = projection.new_empty(n_envs, projection.shape[1])
                full[~blank], full[blank_index] = projection, cached
                projection = full
        projections = [projection]
        if decoupled:  # DDRQN's action stream: its input is the previous action alone, at every step
            action_lstm = lstms[1]

            def action_projection(i: int) -> th.Tensor:
                return input_projection(action_lstm, cast(th.Tensor, extractor.action_features(_row(preprocessed, i))))

            projections.append(cache.rows(1, actions, action_projection))
        outputs, finals = [], []
        for lstm, stream_projection, state in zip(lstms, projections, states, strict=True):
            output, final = step_from_projection(lstm, stream_projection, state)
            outputs.append(output)
            finals.append(final)
        latent = outputs[0] if len(outputs) == 1 else th.cat(outputs, dim=-1)
        return latent, tuple(finals)

    def q_values_sequence(
        self,
        obs: PyTorchObs,
        lstm_states: TorchRNNStates | None = None,
        burn_in_observations: PyTorchObs | None = None,
        burn_in_lengths: th.Tensor | None = None,
    ) -> th.Tensor:
        """
        Q-values for whole sequences (training), one ``nn.LSTM`` call per stream over all steps: the burn-in steps
        first warm up the state, without gradient, then every step of ``obs`` gets its Q-values.

        :param obs: Observations ``[B, T, ...]`` (a dict of such tensors for Dict spaces).
        :param lstm_states: Initial state, each ``(n_layers, B, state_size)``; zeros when ``None`` (the paper's random
            updates). With front-padded burn-in, the state before each window's first real step.
        :param burn_in_observations: Observations ``[B, K, ...]`` of the steps before ``obs``, which only warm up the
            state and get no Q-values; ``None``: no burn-in.
        :param burn_in_lengths: How many of the burn-in steps of each window are real, ``[B]`` on the CPU: the last
            ones; the front padding is skipped, so the LSTM starts from ``lstm_states`` at the first real step (a
            window whose episode starts at its first trained step starts there). ``None``: all are real.
        :return: Q-values ``[B, T, n_actions]``.
        """
        states = self._split_state(lstm_states)
        if burn_in_observations is not None and _time_steps(burn_in_observations) > 0:
            with th.no_grad():
                states = self._burn_in(burn_in_observations, states, burn_in_lengths)
        latent, _ = self._recurrent(self._sequence_features(obs), states)
        assert latent is not None
        return self.q_net(latent)

    def q_values_batch(self, batch: SequenceBatch, include_next: bool = True) -> th.Tensor:
        """
        Q-values of a sampled batch's trained steps: from its start state (zeros without a stored state), over its
        burn-in without gradient, then along its trained steps.

        :param batch: A batch of the replay buffer.
        :param include_next: Also the Q-values of the next observation of each trained step: ``Q(h_{t+1}, ·)`` at
            position ``t + 1`` (what the targets need). ``False``: the ``L`` trained steps only (the LSTM is causal:
            the same values, one step less to compute).
        :return: Q-values ``[B, L + 1, n_actions]``, or ``[B, L, n_actions]`` without ``include_next``.
        """
        obs = batch.observations if include_next else slice_time(batch.observations, 0, -1)
        return self.q_values_sequence(obs, batch.start_states, batch.burn_in_observations, batch.burn_in_lengths)

    def _burn_in(self, obs: PyTorchObs, states: StreamStates | None, lengths: th.Tensor | None) -> StreamStates:
        """The streams' states after the real burn-in steps of each window (the last ``lengths[b]`` of ``obs[b]``)."""
        features = self._sequence_features(obs)
        batch, steps = features[0].shape[:2]
        if lengths is None or bool((lengths == steps).all()):
            return self._recurrent(features, states)[1]
        if states is None:
            states = self._split_state(self.initial_state(batch))
            assert states is not None
        # Packed sequences want the real steps first: rotate each window left by its padding.
        device = features[0].device
        padding = (steps - lengths).to(device)
        order = (th.arange(steps, device=device)[None, :] + padding[:, None]) % steps
        features = tuple(part.gather(1, order[..., None].expand(-1, -1, part.shape[-1])) for part in features)
        _, finals = self._recurrent(features, states, lengths.clamp(min=1))
        started = (lengths > 0).to(device).view(1, -1, 1)  # no real burn-in step: keep the given state
        return tuple(
            (th.where(started, new[0], old[0]), th.where(started, new[1], old[1]))
            for new, old in zip(finals, states, strict=True)
        )

    def _sequence_features(self, obs: PyTorchObs) -> StreamFeatures:
        """The streams' features ``[B, T, F_i]`` of ``[B, T, ...]`` observations, one extractor pass over ``B × T``."""
        first = obs[next(iter(obs))] if isinstance(obs, dict) else obs
        batch, steps = first.shape[:2]
        if isinstance(obs, dict):
            flat: PyTorchObs = {k: v.reshape(batch * steps, *v.shape[2:]) for k, v in obs.items()}
        else:
            flat = obs.reshape(batch * steps, *obs.shape[2:])
        return tuple(part.reshape(batch, steps, -1) for part in self._stream_features(flat))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                features_extractor=self.features_extractor,
                lstm_hidden_size=self.lstm_hidden_size,
                n_lstm_layers=self.n_lstm_layers,
                action_input=self.action_input,
                action_lstm_hidden_size=self.action_lstm_hidden_size or None,
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                dueling=self.dueling,
                lstm_kwargs=self.lstm_kwargs,
                layer_norm=self.layer_norm,
                chrono_init=self.chrono_init,
            )
        )
        return data


#: ``nn.LSTM`` arguments that the networks set themselves, or that would change the shape of the state
#: (``proj_size``, ``bidirectional``) that acting, the replay buffer and the Q head rely on.
RESERVED_LSTM_KWARGS = ("input_size", "hidden_size", "num_layers", "batch_first", "proj_size", "bidirectional")


def check_lstm_kwargs(lstm_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """
    A copy of ``lstm_kwargs`` (``{}`` for ``None``), the extra keyword arguments of the ``nn.LSTM`` layers.

    :raises ValueError: for a reserved key (:data:`RESERVED_LSTM_KWARGS`: use ``lstm_hidden_size`` and
        ``n_lstm_layers`` for the sizes) or a ``dropout`` outside ``[0, 1)``.
    """
    lstm_kwargs = dict(lstm_kwargs or {})
    reserved = sorted(set(lstm_kwargs) & set(RESERVED_LSTM_KWARGS))
    if reserved:
        raise ValueError(
            f"lstm_kwargs cannot set {reserved}: the LSTM sizes come from lstm_hidden_size and n_lstm_layers, and "
            "projections or bidirectional LSTMs are not supported"
        )
    dropout = lstm_kwargs.get("dropout", 0.0)
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"lstm_kwargs['dropout'] must be in [0, 1), got {dropout}")
    return lstm_kwargs


def check_chrono_init(chrono_init: int | None) -> int | None:
    """
    ``chrono_init`` as an ``int``, or ``None``.

    :raises ValueError: unless it is ``None`` or an integer of at least 3 (the biases are drawn from ``log U(1, T - 1)``).
    """
    if chrono_init is None:
        return None
    if isinstance(chrono_init, bool) or not isinstance(chrono_init, (int, np.integer)) or chrono_init < 3:
        raise ValueError(f"chrono_init must be None or an integer >= 3 (the longest memory in steps), got {chrono_init!r}")
    return int(chrono_init)


def chrono_init_(lstm: nn.LSTM, max_steps: int) -> None:
    """
    Chrono initialisation (Tallec & Ollivier 2018, *Can Recurrent Neural Networks Warp Time?*), in place: each layer's
    forget-gate bias ``b_f ~ log U(1, max_steps - 1)`` and input-gate bias ``b_i = -b_f`` (in ``bias_ih``; the
    ``bias_hh`` parts zero), so that at initialisation the cells keep what they hold over time scales spread from two
    steps to ``max_steps`` (PyTorch's initialisation, biases near 0, halves a cell every step or so: a gradient from a
    reward 20 steps after a cue is about ``2^-20`` of its size). Draws from torch's global generator (so the draws
    after it, the Q head's initialisation among them, differ from a network without it).

    :param lstm: An ``nn.LSTM`` with biases.
    :param max_steps: The longest time scale, in steps (an integer of at least 3).
    """
    max_steps = cast(int, check_chrono_init(max_steps))
    if not lstm.bias:
        raise ValueError("chrono_init needs LSTM biases (lstm_kwargs bias=False has none)")
    hidden = lstm.hidden_size
    with th.no_grad():
        for layer in range(lstm.num_layers):
            bias_ih, bias_hh = getattr(lstm, f"bias_ih_l{layer}"), getattr(lstm, f"bias_hh_l{layer}")
            forget = th.empty(hidden, dtype=bias_ih.dtype, device=bias_ih.device).uniform_(1.0, max_steps - 1.0).log_()
            # Gates in PyTorch's order i, f, g, o, each a quarter of the bias.
            bias_ih[:hidden], bias_ih[hidden : 2 * hidden] = -forget, forget
            bias_hh[: 2 * hidden] = 0.0


class DuelingHead(nn.Module):
    """
    Dueling Q head: a value stream and an advantage stream on the LSTM output, ``Q = V + A - mean_a A``.

    :param in_dim: Size of the LSTM output.
    :param n_actions: Number of actions.
    :param net_arch: Hidden layers of each stream.
    :param activation_fn: Activation of the hidden layers.
    """

    def __init__(self, in_dim: int, n_actions: int, net_arch: list[int], activation_fn: type[nn.Module]) -> None:
        super().__init__()
        self.value = nn.Sequential(*create_mlp(in_dim, 1, net_arch, activation_fn))
        self.advantage = nn.Sequential(*create_mlp(in_dim, n_actions, net_arch, activation_fn))

    def forward(self, latent: th.Tensor) -> th.Tensor:
        advantage = self.advantage(latent)
        return self.value(latent) + advantage - advantage.mean(dim=-1, keepdim=True)


def slice_time(obs: PyTorchObs, start: int, stop: int | None) -> PyTorchObs:
    """``obs[:, start:stop]`` for a tensor or a dict of tensors."""
    if isinstance(obs, dict):
        return {key: value[:, start:stop] for key, value in obs.items()}
    return obs[:, start:stop]


def _row(obs: PyTorchObs, i: int) -> PyTorchObs:
    """Row ``i`` of ``[N, ...]`` observations, kept as a batch of one."""
    return {k: v[i : i + 1] for k, v in obs.items()} if isinstance(obs, dict) else obs[i : i + 1]


def _select_rows(obs: PyTorchObs, rows: th.Tensor) -> PyTorchObs:
    """The rows of ``[N, ...]`` observations where the bool mask ``rows`` is set."""
    return {k: v[rows] for k, v in obs.items()} if isinstance(obs, dict) else obs[rows]


def _time_steps(obs: PyTorchObs) -> int:
    """The length ``T`` of ``[B, T, ...]`` observations (a tensor or a dict of tensors)."""
    first = obs[next(iter(obs))] if isinstance(obs, dict) else obs
    return int(first.shape[1])


def _run_lstm(
    lstm: nn.LSTM, features: th.Tensor, state: TorchRNNStates | None, lengths: th.Tensor | None = None
) -> tuple[th.Tensor | None, TorchRNNStates]:
    """``lstm`` over ``features`` ``[B, T, F]``; with ``lengths``, as a packed sequence (final state only)."""
    if lengths is not None:
        packed = pack_padded_sequence(features, lengths, batch_first=True, enforce_sorted=False)
        _, (h, c) = lstm(packed, state)
        return None, (h, c)
    if features.shape[1] == 1 and state is not None and _steps_as_cells(lstm):
        return _lstm_step(lstm, features[:, 0], state)
    out, (h, c) = lstm(features, state)
    return out, (h, c)


def _steps_as_cells(lstm: nn.LSTM) -> bool:
    """Whether :func:`_lstm_step` computes exactly what ``lstm`` does for one step (no projection, no direction
    reversal, no dropout between layers in training)."""
    return lstm.proj_size == 0 and not lstm.bidirectional and (lstm.dropout == 0 or not lstm.training)


def _lstm_step(lstm: nn.LSTM, features: th.Tensor, state: TorchRNNStates) -> tuple[th.Tensor, TorchRNNStates]:
    """
    One time step of ``lstm`` (``features`` ``[B, F]``, ``state`` each ``(n_layers, B, H)``) with ``th.lstm_cell``
    per layer: the same two matrix products and gate arithmetic as PyTorch's native LSTM kernel (bit for bit, tested),
    without the per-call work of ``nn.LSTM`` (weight checks, sequence layout, oneDNN's weight re-layout on CPU). This
    is the acting step; no process-wide setting is touched for it (docs/benchmarks.md, "LSTM kernels").
    """
    h, c = state
    first = th.lstm_cell(features, (h[0], c[0]), *layer_weights(lstm, 0))
    output, new_state = upper_layers_step(lstm, first, state)
    return output.unsqueeze(1), new_state


#: torch optimizers whose multi-tensor (``foreach``) step gives bit for bit the per-tensor loop's weights (tested), and
#: is faster on the CPU, where PyTorch leaves it off by default (about 0.1 ms of the vector network's 6 ms update).
FOREACH_OPTIMIZERS: tuple[type[th.optim.Optimizer], ...] = (
    th.optim.Adam,
    th.optim.AdamW,
    th.optim.RMSprop,
    th.optim.SGD,
    th.optim.Adadelta,
    th.optim.Adagrad,
    th.optim.Adamax,
)


def optimizer_keywords(optimizer_class: type[th.optim.Optimizer], optimizer_kwargs: dict[str, Any]) -> dict[str, Any]:
    """
    The keywords the optimizer is built with: ``optimizer_kwargs``, plus ``foreach=True`` for the optimizers of
    :data:`FOREACH_OPTIMIZERS` unless the user chose ``foreach`` or ``fused``. The saved ``optimizer_kwargs`` stay
    the user's.
    """
    if optimizer_class in FOREACH_OPTIMIZERS and "foreach" not in optimizer_kwargs and "fused" not in optimizer_kwargs:
        return {**optimizer_kwargs, "foreach": True}
    return dict(optimizer_kwargs)


class RecurrentDQNPolicy(BasePolicy):
    """
    Policy for ADRQN/DRQN/DDRQN: an online :class:`RecurrentQNetwork` and its target network.

    :param observation_space: Observation space. Action-using variants need the ``"prev_action"`` key that
        :class:`~sb3_adrqn.wrappers.PrevActionWrapper` adds.
    :param action_space: Discrete action space.
    :param lr_schedule: Learning rate schedule.
    :param net_arch: Hidden layers of the Q head after the LSTM (default ``[]``: one linear layer, as in the paper).
    :param activation_fn: Activation function of the head and of the action embedding.
    :param features_extractor_class: Extractor for the observation part of the input (the previous action is
        embedded separately).
    :param features_extractor_kwargs: Keyword arguments for ``features_extractor_class``.
    :param normalize_images: Whether to divide images by 255.
    :param optimizer_class: Optimizer, ``th.optim.Adam`` by default.
    :param optimizer_kwargs: Extra optimizer keyword arguments (not the learning rate).
    :param lstm_hidden_size: LSTM units (512 in the paper). ``None`` (default): 512 for a convolutional network on
        images, 64 for vector observations and flattened images (:func:`default_network_sizes`); the resolved number
        is what the model saves.
    :param n_lstm_layers: Stacked LSTM layers.
    :param action_embedding_dim: Units of the dense embedding of the one-hot previous action (512 in the paper).
        ``None`` (default): 512 for a convolutional network on images, 16 for vector observations and flattened
        images.
    :param action_input: ``"coupled"`` (ADRQN, default), ``"decoupled"`` (DDRQN) or ``"none"`` (DRQN).
    :param action_lstm_hidden_size: Units of the action LSTM of the decoupled variant (default: ``lstm_hidden_size``).
    :param dueling: Dueling Q head (value and advantage streams after the LSTM); off by default (the paper's head).
    :param lstm_kwargs: Extra keyword arguments for the ``nn.LSTM`` layers, e.g. ``dict(dropout=0.1)`` between stacked
        layers (as sb3-contrib's ``RecurrentPPO`` takes them).
    :param layer_norm: Layer normalisation of the LSTM output before the Q head (:class:`RecurrentQNetwork`). Off here
        (the policy's default, which files saved before DDRQN's default load with); :class:`~sb3_adrqn.DDRQN` turns it
        on for vector observations when ``policy_kwargs`` leaves it out (:func:`default_layer_norm`).
    :param weight_average: Also keep :attr:`q_net_average`, a weight average of the online network that greedy
        (``deterministic=True``) actions come from; set by ADRQN's ``average_tau`` (which moves it).
    :param chrono_init: Chrono initialisation of the LSTM gate biases for memories of up to this many steps
        (:func:`chrono_init_`, Tallec & Ollivier 2018); ``None`` (default): PyTorch's initialisation.
    :param normalize_observations: Normalise the observation part of the input (a Box of vectors) by the running mean
        and standard deviation of the observations collected, as SB3's ``VecNormalize`` does in an env wrapper
        (:class:`~sb3_adrqn.common.normalization.RunningObservationNormalizer`, :attr:`observation_normalizer`; the
        algorithm updates it, ``predict`` does not). Off here (the policy's default, which files saved before the
        option load with).
    :param noop_action: The previous action at episode starts, as the env's ``PrevActionWrapper`` reports it
        (``noop_action``), for :meth:`predict` on observations without the previous action; ``None``: the wrapper's
        default (0, or the action space's ``start`` if 0 is not an action). The algorithm reads it from the env.
    """

    q_net: RecurrentQNetwork
    q_net_target: RecurrentQNetwork
    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        lstm_hidden_size: int | None = None,
        n_lstm_layers: int = 1,
        action_embedding_dim: int | None = None,
        action_input: ActionInput = "coupled",
        action_lstm_hidden_size: int | None = None,
        dueling: bool = False,
        lstm_kwargs: dict[str, Any] | None = None,
        layer_norm: bool = False,
        weight_average: bool = False,
        chrono_init: int | None = None,
        normalize_observations: bool = False,
        noop_action: int | None = None,
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"RecurrentDQNPolicy needs a Discrete action space, got {action_space}")
        noop_action = check_noop_action(noop_action, action_space)  # None: PrevActionWrapper's default
        if action_input not in ACTION_INPUTS:
            raise ValueError(f"action_input must be one of {ACTION_INPUTS}, got {action_input!r}")
        if lstm_hidden_size is None or action_embedding_dim is None:
            sizes = default_network_sizes(observation_space, features_extractor_class)
            lstm_hidden_size = sizes["lstm_hidden_size"] if lstm_hidden_size is None else lstm_hidden_size
            action_embedding_dim = sizes["action_embedding_dim"] if action_embedding_dim is None else action_embedding_dim
        if int(action_embedding_dim) < 1:
            raise ValueError(f"action_embedding_dim must be >= 1, got {action_embedding_dim}")
        for name, value in (("lstm_hidden_size", lstm_hidden_size), ("n_lstm_layers", n_lstm_layers)):
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        self.net_arch = [] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.lstm_hidden_size = lstm_hidden_size
        self.n_lstm_layers = n_lstm_layers
        self.action_embedding_dim = action_embedding_dim
        self.action_input = action_input
        self.action_lstm_hidden_size = action_lstm_hidden_size
        self.dueling = dueling
        self.lstm_kwargs = check_lstm_kwargs(lstm_kwargs)
        self.layer_norm = bool(layer_norm)
        self.weight_average = bool(weight_average)
        self.chrono_init = check_chrono_init(chrono_init)
        self.normalize_observations = bool(normalize_observations)
        #: The previous action at episode starts (``PrevActionWrapper``'s ``noop_action``) that :meth:`predict` gives
        #: the network for observations without the previous action.
        self.noop_action = noop_action
        # Whether the observations carry the previous action (read once: predict asks on every step).
        self._fed_previous_action = has_previous_action(observation_space)
        #: With ``normalize_observations``: the running statistics that every network of this policy normalises the
        #: observation part of its inputs by (saved with the weights: buffers of the policy).
        self.observation_normalizer: RunningObservationNormalizer | None = None
        if self.normalize_observations:
            obs_space = check_normalizable(split_observation_space(observation_space)[0])
            self.observation_normalizer = RunningObservationNormalizer(obs_space.shape)
        #: The keyword arguments of every :class:`RecurrentQNetwork` this policy builds (as SB3's ``DQNPolicy.net_args``;
        #: the features extractor is made per network).
        self.net_args: dict[str, Any] = dict(
            lstm_hidden_size=self.lstm_hidden_size,
            n_lstm_layers=self.n_lstm_layers,
            action_input=self.action_input,
            action_lstm_hidden_size=self.action_lstm_hidden_size,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            normalize_images=self.normalize_images,
            dueling=self.dueling,
            lstm_kwargs=self.lstm_kwargs,
            layer_norm=self.layer_norm,
            chrono_init=self.chrono_init,
        )
        self._build(lr_schedule)

    def _make_features_extractor(self) -> ActionObservationExtractor:
        return ActionObservationExtractor(
            self.observation_space,
            obs_extractor_class=self.features_extractor_class,
            obs_extractor_kwargs=self.features_extractor_kwargs,
            action_embedding_dim=self.action_embedding_dim,
            use_prev_action=self.action_input != "none",
            activation_fn=self.activation_fn,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        self.q_net = self.make_q_net()
        self.q_net_target = self.make_q_net()
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.set_training_mode(False)
        #: With ``weight_average``: a Polyak average of ``q_net`` that ADRQN moves by ``average_tau`` per env step and
        #: that greedy actions come from. The moves are queued (:meth:`queue_average`) and applied at once
        #: (:meth:`sync_average`) before the average is read and before the online network changes.
        self.q_net_average: RecurrentQNetwork | None = None
        if self.weight_average:
            # Built without drawing from torch's generator (its weights are the online network's anyway), so that
            # the rest of a seeded run is the same with or without the average.
            with th.random.fork_rng(devices=[]):
                self.q_net_average = self.make_q_net()
            self.q_net_average.load_state_dict(self.q_net.state_dict())
            self.q_net_average.set_training_mode(False)
            #: The fraction of its distance to ``q_net`` that the average keeps once the queued moves are applied:
            #: 1 when it is up to date, 0 when it is due to become a copy. A buffer, so that a checkpoint holds the
            #: queued moves with the weights they apply to (a resumed run applies them as the uninterrupted one does).
            self.average_keep: th.Tensor
            self.register_buffer("average_keep", th.ones((), dtype=th.float64))
        # SB3's BasePolicy types optimizer_class as type[Optimizer], whose __init__ takes no lr (SB3 ignores it too).
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.q_net.parameters(), lr=lr_schedule(1), **optimizer_keywords(self.optimizer_class, self.optimizer_kwargs)
        )

    def queue_average(self, keep: float) -> None:
        """
        Queue one move of the weight average toward the online network: ``average ← online + keep (average − online)``
        (``keep = 1 − τ``; 0 copies). Queued moves compose while the online network stays the same, which it does
        between two updates, so they are applied together by :meth:`sync_average` (a pass over the weights per
        rollout, not per env step).

        :param keep: The fraction of its distance to the online network that the average keeps, in [0, 1].
        """
        self.average_keep.mul_(keep)

    def sync_average(self) -> None:
        """Apply the queued moves of the weight average (a no-op without an average or with none queued)."""
        if self.q_net_average is None:
            return
        keep = self.average_keep.item()  # read once (a device sync on a GPU)
        if keep == 1.0:
            return
        with th.no_grad():  # in place under no_grad: the version counters move, so acting caches see the writes
            for average, online in zip(self.q_net_average.parameters(), self.q_net.parameters(), strict=True):
                if keep == 0.0:
                    average.copy_(online)
                else:
                    average.lerp_(online, 1.0 - keep)
        self.average_keep.fill_(1.0)

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False) -> Any:
        """
        ``nn.Module.load_state_dict``; a state with an average but no ``average_keep`` (written before the moves were
        queued, when the average was always up to date) loads as up to date.
        """
        if self.q_net_average is not None and "average_keep" not in state_dict:
            state_dict = {**state_dict, "average_keep": th.ones_like(self.average_keep)}
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def make_q_net(self) -> RecurrentQNetwork:
        """A new network with its own features extractor (and the policy's observation normaliser, if any)."""
        q_net = RecurrentQNetwork(
            self.observation_space,
            self.action_space,
            features_extractor=self._make_features_extractor(),
            **self.net_args,
        ).to(self.device)
        q_net.share_observation_normalizer(self.observation_normalizer)
        return q_net

    def update_observation_statistics(self, observations: np.ndarray | dict[str, np.ndarray]) -> None:
        """
        Fold collected observations into the running statistics of :attr:`observation_normalizer` (a no-op without
        one): the observation part only, not the previous action. The algorithm calls it once per stored step.

        :param observations: A batch of observations ``[n_envs, ...]`` as the env gives them.
        """
        if self.observation_normalizer is None:
            return
        part = observations[OBS_KEY] if isinstance(observations, dict) else observations
        self.observation_normalizer.update(part)

    @property
    def lstm_state_shape(self) -> tuple[int, int]:
        """``(n_layers, state_size)`` of one env's hidden (and cell) state."""
        return self.q_net.lstm_state_shape

    def initial_state(self, n_envs: int) -> RNNStates:
        """
        The zero state of ``n_envs`` envs as ``predict`` takes and returns states: ``(h, c)``, each a float32 array
        ``(n_layers, n_envs, state_size)`` (:meth:`RecurrentQNetwork.initial_state` on the host).
        """
        h, c = self.q_net.initial_state(n_envs)
        return h.cpu().numpy(), c.cpu().numpy()

    def forward(
        self, obs: PyTorchObs, lstm_states: TorchRNNStates, episode_starts: th.Tensor, deterministic: bool = True
    ) -> tuple[th.Tensor, TorchRNNStates]:
        """
        Greedy actions for one step of a batch of envs, from the online network.

        :param obs: Observations ``[n_envs, ...]``.
        :param lstm_states: ``(h, c)``, each ``(n_layers, n_envs, state_size)``.
        :param episode_starts: ``[n_envs]``, 1 where the observation is the first of an episode.
        :param deterministic: The policy is greedy either way (ε-exploration is the algorithm's); ``True`` acts with
            the weight average when the policy keeps one (``weight_average``), ``False`` with the online network.
        :return: The actions ``[n_envs]`` and the new state.
        """
        return self._predict(obs, lstm_states, episode_starts, deterministic)

    def _predict(  # type: ignore[override]  # BasePolicy._predict takes no LSTM state and returns the actions only
        self, observation: PyTorchObs, lstm_states: TorchRNNStates, episode_starts: th.Tensor, deterministic: bool = True
    ) -> tuple[th.Tensor, TorchRNNStates]:
        # Greedy actions come from the weight average when there is one; exploration acts with the online network.
        net = self.q_net
        if deterministic and self.q_net_average is not None:
            self.sync_average()
            net = self.q_net_average
        q_values, states = net(observation, lstm_states, episode_starts)
        # The Q head has one output per action index; the env's actions start at ``action_space.start``.
        actions = q_values.argmax(dim=1).reshape(-1)
        start = int(self.action_space.start)
        return (actions + start if start else actions), states

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, RNNStates]:
        """
        Greedy action and next LSTM state, with sb3-contrib's recurrent signature.

        :param observation: Observation(s), with or without the env dimension.
        :param state: ``(h, c)``, each ``(n_layers, n_envs, state_size)``; zeros when ``None``. Observations
            without the previous action that this policy is fed (:meth:`lacks_previous_action`: from an env without
            ``PrevActionWrapper``) take it from the state instead, ``(h, c, previous actions)`` as the last call
            returned it, and :attr:`noop_action` where an episode starts or when ``state`` is ``None``.
        :param episode_start: ``[n_envs]``, True where the observation starts an episode (state reset).
        :param deterministic: The policy is greedy either way (exploration lives in ``ADRQN.predict``); ``True`` acts
            with the weight average when the policy keeps one (``weight_average``). Keep it the same within an
            episode: each network has its own state.
        :return: Actions (in the action space: from its ``start``) and the next state: ``(h, c)``, and the actions as
            its third element for observations without the previous action.
        :raises ValueError: for a ``(obs, info)`` tuple from a Gymnasium ``reset()`` (SB3's check), an observation
            that contains NaN, or one without the previous action when the state cannot give it (a state ``(h, c)``
            in the middle of an episode, or a policy that is fed the previous reward too).
        """
        check_observation(observation)
        self.set_training_mode(False)
        carried = self.lacks_previous_action(observation)
        if carried:
            observation = self._with_previous_action(observation, state, episode_start)
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        first = obs_tensor[next(iter(obs_tensor))] if isinstance(obs_tensor, dict) else obs_tensor
        n_envs = first.shape[0]
        if state is None:
            state = self.initial_state(n_envs)
        expected = (self.n_lstm_layers, n_envs, self.lstm_state_shape[1])
        if len(state) not in (2, 3) or tuple(np.shape(state[0])) != expected or tuple(np.shape(state[1])) != expected:
            raise ValueError(
                f"state must be a tuple (h, c) of arrays shaped {expected} (n_layers, n_envs, hidden), or (h, c, "
                f"previous actions) as predict returns it for observations without the previous action, "
                f"got {[np.shape(s) for s in state]}"
            )
        if episode_start is None:
            episode_start = np.zeros(n_envs, dtype=bool)
        with th.no_grad():
            states = (
                th.as_tensor(np.asarray(state[0]), dtype=th.float32, device=self.device),
                th.as_tensor(np.asarray(state[1]), dtype=th.float32, device=self.device),
            )
            starts = th.as_tensor(np.asarray(episode_start).reshape(n_envs), dtype=th.float32, device=self.device)
            actions, states = self._predict(obs_tensor, states, starts, deterministic)
        actions_np = actions.cpu().numpy()
        next_state: tuple[np.ndarray, ...] = (states[0].cpu().numpy(), states[1].cpu().numpy())
        if carried:  # the action taken is the next step's previous action
            next_state = (*next_state, actions_np.copy())
        if not vectorized_env:
            actions_np = actions_np.squeeze(axis=0)
        return actions_np, cast(RNNStates, next_state)

    def lacks_previous_action(self, observation: np.ndarray | dict[str, np.ndarray]) -> bool:
        """
        Whether ``observation`` is a plain one, without the previous action that this policy's observation space
        carries (``PrevActionWrapper``'s ``"prev_action"`` key): ``predict`` then takes the previous action from the
        state it is given and returns it in the next state.

        :param observation: An observation as ``predict`` takes it.
        """
        if not self._fed_previous_action:
            return False
        return not isinstance(observation, Mapping) or PREV_ACTION_KEY not in observation

    def _with_previous_action(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None,
        episode_start: np.ndarray | None,
    ) -> dict[str, np.ndarray]:
        """
        A plain observation completed with the previous action, as ``PrevActionWrapper`` would have given it: the
        third element of ``state`` (the actions the last ``predict`` returned), and :attr:`noop_action` where an episode
        starts or without a state.
        """
        assert isinstance(self.observation_space, spaces.Dict)
        if PREV_REWARD_KEY in self.observation_space.spaces:
            raise ValueError(
                f"This policy is fed the previous reward ({PREV_REWARD_KEY!r}), which predict cannot know: give it "
                f"observations with {PREV_ACTION_KEY!r} and {PREV_REWARD_KEY!r}, from an env wrapped with "
                "PrevActionWrapper(env, prev_reward=True)"
            )
        obs_space = split_observation_space(self.observation_space)[0]
        if isinstance(obs_space, spaces.Dict) != isinstance(observation, Mapping):
            raise ValueError(
                f"The observation does not match the policy's observation space {self.observation_space}: expected "
                + ("a dict of " + ", ".join(map(repr, obs_space.spaces)) if isinstance(obs_space, spaces.Dict) else "an array")
                + f" (with or without {PREV_ACTION_KEY!r}), got {type(observation).__name__}"
            )
        part = observation if isinstance(observation, Mapping) else np.asarray(observation)
        vectorized, n_envs = False, 1
        items = part.items() if isinstance(part, Mapping) else [(None, part)]
        for key, value in items:  # as SB3's obs_to_tensor reads them (channel-last images transposed first)
            if key is not None and key not in cast(spaces.Dict, obs_space).spaces:
                raise ValueError(
                    f"The observation does not match the policy's observation space {self.observation_space}: it has "
                    f"a key {key!r} that the space has not"
                )
            key_space = obs_space if key is None else cast(spaces.Dict, obs_space).spaces[key]
            array = maybe_transpose(np.asarray(value), key_space) if is_image_space(key_space) else np.asarray(value)
            if is_vectorized_observation(array, key_space):
                vectorized, n_envs = True, array.shape[0]
        space = cast(spaces.Discrete, self.action_space)
        start, n_actions = int(space.start), int(space.n)
        previous = np.full(n_envs, self.noop_action, dtype=np.int64)
        if state is not None and len(state) == 3:
            given = np.asarray(state[2])
            if given.size != n_envs or not np.issubdtype(given.dtype, np.integer):
                raise ValueError(
                    f"state[2] must hold the previous action of each of the {n_envs} env(s) (the actions the last predict "
                    f"returned), got {given!r}"
                )
            previous = given.reshape(n_envs).astype(np.int64)
        elif state is not None and (episode_start is None or not np.all(episode_start)):
            raise ValueError(
                f"These observations have no {PREV_ACTION_KEY!r}, and state has no previous action: pass the state "
                "that predict returned for the last step, (h, c, previous actions), or observations from an env "
                "wrapped with PrevActionWrapper"
            )
        if episode_start is not None:
            previous = np.where(np.asarray(episode_start, dtype=bool).reshape(n_envs), self.noop_action, previous)
        if not ((start <= previous) & (previous < start + n_actions)).all():
            raise ValueError(f"The previous actions {previous} are not actions of {space}")
        index = previous - start  # the key holds the index in [0, n), as PrevActionWrapper writes it
        prev = index if vectorized else index[0]
        if isinstance(part, Mapping):
            return {**part, PREV_ACTION_KEY: prev}
        return {OBS_KEY: part, PREV_ACTION_KEY: prev}

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                **self.net_args,
                lr_schedule=self._dummy_schedule,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                action_embedding_dim=self.action_embedding_dim,
                weight_average=self.weight_average,
                normalize_observations=self.normalize_observations,
                noop_action=self.noop_action,
            )
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the online network in training or evaluation mode. ``nn.Module.train`` walks every submodule, and SB3 calls
        this at every rollout and every ``predict``: the walk is skipped when the policy and its online network are
        already in that mode (``train``/``eval`` on them set every submodule).
        """
        if self.training != mode or self.q_net.training != mode:
            self.q_net.set_training_mode(mode)
        self.training = mode

    @property
    def device(self) -> th.device:
        """
        The device of the online network's LSTM. SB3's ``BaseModel.device`` walks the module tree to its first
        parameter, and ``predict`` asks for the device at every step; the policy lives on one device.
        """
        q_net = cast("RecurrentQNetwork | None", self._modules.get("q_net"))
        if q_net is None:  # while the networks are being built
            return super().device
        # nn.LSTM registers its weights as parameters, which torch's stubs type as Tensor | Module.
        return cast(th.Tensor, q_net.lstm.weight_ih_l0).device


def check_observation(observation: Any) -> None:
    """
    The checks of ``predict`` on its observation: SB3's ``BasePolicy.predict`` message for a Gymnasium
    ``(obs, info)`` tuple, and a ``ValueError`` for NaN entries (which would give action 0 and a NaN state).
    Only floating-point arrays are scanned, one ``np.isnan`` per array.

    :param observation: An observation as ``predict`` takes it (an array, or a dict of arrays).
    :raises ValueError: on a tuple or a NaN.
    """
    # Tuple obs are not supported by SB3 (the same check and message as BasePolicy.predict)
    if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
        raise ValueError(
            "You have passed a tuple to the predict() function instead of a Numpy array or a Dict. "
            "You are probably mixing Gym API with SB3 VecEnv API: `obs, info = env.reset()` (Gym) "
            "vs `obs = vec_env.reset()` (SB3 VecEnv). "
            "See related issue https://github.com/DLR-RM/stable-baselines3/issues/1694 "
            "and documentation for more information: https://stable-baselines3.readthedocs.io/en/master/guide/vec_envs.html#vecenv-api-vs-gym-api"
        )
    items = observation.items() if isinstance(observation, dict) else [(None, observation)]
    for key, value in items:
        array = np.asarray(value)
        if np.issubdtype(array.dtype, np.floating) and np.isnan(array).any():
            where = "" if key is None else f" (key {key!r})"
            raise ValueError(
                f"observation contains NaN{where}: {array}. The network would turn it into NaN Q-values and state; "
                "check the env (or its normalization)"
            )


MlpLstmPolicy = RecurrentDQNPolicy


class CnnLstmPolicy(RecurrentDQNPolicy):
    """
    :class:`RecurrentDQNPolicy` for image observations: the paper's CNN (:class:`~sb3_adrqn.common.torch_layers.PaperCNN`,
    3136 features for 84×84 frames) as the observation extractor.
    """

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = PaperCNN, **kwargs: Any) -> None:
        # Through kwargs: mypy cannot tell that *args stops before features_extractor_class.
        kwargs["features_extractor_class"] = features_extractor_class
        super().__init__(*args, **kwargs)


class MultiInputLstmPolicy(RecurrentDQNPolicy):
    """
    :class:`RecurrentDQNPolicy` with SB3's ``CombinedExtractor`` (the extractor of ``MultiInputPolicy``) for the
    observation part: Dict observations with several keys besides ``"prev_action"``, and also a single observation
    (``PrevActionWrapper`` on a ``Box`` env), which the extractor gets as ``Dict({"obs": space})``. Images need at
    least 36×36 pixels there (SB3's ``NatureCNN``); for smaller ones pass ``features_extractor_class=PaperCNN`` with
    small ``conv_layers``.
    """

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor, **kwargs: Any
    ) -> None:
        # Through kwargs: mypy cannot tell that *args stops before features_extractor_class.
        kwargs["features_extractor_class"] = features_extractor_class
        super().__init__(*args, **kwargs)
