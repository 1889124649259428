"""Feature extractors: the paper's convolutional trunk and the (previous action, observation) pair encoder."""

from typing import Any, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from torch import nn

from sb3_adrqn.common.wrappers import OBS_KEY, PREV_ACTION_KEY, PREV_REWARD_KEY

#: The convolutions of the ADRQN/DRQN/Nature-DQN network: (out_channels, kernel_size, stride).
PAPER_CONV_LAYERS: tuple[tuple[int, int, int], ...] = ((32, 8, 4), (64, 4, 2), (64, 3, 1))


class PaperCNN(BaseFeaturesExtractor):
    """
    The convolutional part of the ADRQN network (paper Fig. 1): 32×8×8/4, 64×4×4/2, 64×3×3/1, each followed by
    ReLU, flattened (3136 features for an 84×84 frame). Unlike SB3's ``NatureCNN`` there is no dense layer after the
    convolutions by default: the LSTM consumes the flattened maps directly (``features_dim`` adds one).

    Blank frames (all zeros: a flickered-out frame, or the padding of a replay window) skip the convolutions on the
    CPU. The convolutions have no padding, so a constant input gives a constant map at every layer: the features of a
    blank frame are ``relu(b_1)`` pushed through each kernel's spatial sum, the same values (up to float rounding)
    with the same gradients, at the cost of three tiny products. With flicker 0.5 that is half the CNN work of
    acting and training (docs/benchmarks.md). On CUDA every frame goes through the convolutions, which are cheap
    there, since picking out the blank frames would cost a host sync.

    :param observation_space: Image observation space (channel-first after SB3's ``VecTransposeImage``).
    :param conv_layers: ``(out_channels, kernel_size, stride)`` per layer; pass smaller kernels for small frames
        such as MinAtar's 10×10.
    :param normalized_image: Whether the image is already normalized (skips the uint8 image check).
    :param features_dim: Units of a dense layer (with ReLU) after the convolutions, as in SB3's ``NatureCNN``;
        ``None`` (default, the paper's) feeds the flattened feature maps to the LSTM directly.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        conv_layers: list[tuple[int, int, int]] | tuple[tuple[int, int, int], ...] = PAPER_CONV_LAYERS,
        normalized_image: bool = False,
        features_dim: int | None = None,
    ) -> None:
        if features_dim is not None and (
            isinstance(features_dim, bool) or int(features_dim) != features_dim or features_dim < 1
        ):
            raise ValueError(f"features_dim must be None or an integer >= 1, got {features_dim!r}")
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
            raise ValueError(f"PaperCNN needs a 3-D image observation space (C, H, W), got {observation_space}")
        if not normalized_image and not is_image_space(observation_space, check_channels=False):
            raise ValueError(
                f"PaperCNN expects a uint8 image space with values in [0, 255], got {observation_space}. "
                "Use MlpLstmPolicy for vector observations or pass normalized_image=True."
            )
        layers: list[nn.Module] = []
        in_channels = observation_space.shape[0]
        for out_channels, kernel_size, stride in conv_layers:
            layers += [nn.Conv2d(in_channels, out_channels, kernel_size=kernel_size, stride=stride), nn.ReLU()]
            in_channels = out_channels
        layers.append(nn.Flatten())
        cnn = nn.Sequential(*layers)
        with th.no_grad():
            try:
                n_flatten = cnn(th.zeros(1, *observation_space.shape)).shape[1]
            except RuntimeError as exc:
                raise ValueError(
                    f"The convolutions {list(conv_layers)} do not fit frames of shape {observation_space.shape}; "
                    "pass smaller kernels with features_extractor_kwargs=dict(conv_layers=[...])"
                ) from exc
        super().__init__(observation_space, int(n_flatten) if features_dim is None else int(features_dim))
        self.cnn = cnn
        #: The dense layer after the convolutions (``features_dim``), or ``None`` (the paper's network).
        self.linear = None if features_dim is None else nn.Sequential(nn.Linear(int(n_flatten), int(features_dim)), nn.ReLU())
        self._convs = [layer for layer in cnn if isinstance(layer, nn.Conv2d)]
        # Positions of the last feature map (0 without convolutions: no blank-frame shortcut then).
        self._out_positions = int(n_flatten) // self._convs[-1].out_channels if self._convs else 0

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """
        :param observations: Frames ``[batch, C, H, W]``.
        :return: Features ``[batch, features_dim]``.
        """
        features = self._conv_features(observations)
        return features if self.linear is None else self.linear(features)

    def _conv_features(self, observations: th.Tensor) -> th.Tensor:
        """The flattened feature maps of the convolutions (blank frames through :meth:`blank_features`)."""
        n_frames = observations.shape[0]
        # The shortcut gives no gradient with respect to the frames themselves: saliency-style uses take the convolutions.
        if observations.device.type != "cpu" or n_frames == 0 or not self._convs or observations.requires_grad:
            return self.cnn(observations)
        if n_frames == 1:  # acting with one env
            return self.cnn(observations) if bool(th.count_nonzero(observations)) else self.blank_features()
        kept = observations.reshape(n_frames, -1).any(dim=1)
        n_kept = int(kept.sum())
        if n_kept == n_frames:
            return self.cnn(observations)
        if n_kept == 0:
            return self.blank_features().expand(n_frames, -1)
        rows = th.argsort(kept.logical_not().to(th.int8), stable=True)  # the non-blank frames first, in their order
        features = th.cat([self.cnn(observations[rows[:n_kept]]), self.blank_features().expand(n_frames - n_kept, -1)])
        return features[th.argsort(rows)]

    def blank_features(self) -> th.Tensor:
        """The flattened feature maps ``[1, n_flatten]`` of an all-zero frame, from the weights (differentiable)."""
        first = self._convs[0]
        value = th.relu(first.bias) if first.bias is not None else first.weight.new_zeros(first.out_channels)
        # The first kernel meets only zeros: a zero gradient (as the convolution gives it), not a missing one, so that
        # the optimizer still steps it (Adam's moments) when a whole batch is blank.
        value = value + 0.0 * first.weight.sum()
        for conv in self._convs[1:]:  # a constant map stays constant: each kernel acts through its spatial sum
            value = th.relu(conv.weight.sum(dim=(2, 3)) @ value + (conv.bias if conv.bias is not None else 0.0))
        return value.repeat_interleave(self._out_positions).unsqueeze(0)  # flattened (channel, height, width)


def split_observation_space(observation_space: spaces.Space) -> tuple[spaces.Space, spaces.Discrete | None]:
    """
    Split an observation space into its observation part and its previous-action part.

    ``Dict({"obs": X, "prev_action": Discrete(n)})`` (what :class:`~sb3_adrqn.wrappers.PrevActionWrapper` makes)
    gives ``(X, Discrete(n))``; a Dict with other keys gives ``(Dict(other keys), Discrete(n))``; a space without the
    ``"prev_action"`` key gives ``(space, None)``. An optional ``"prev_reward"`` key (``PrevActionWrapper(...,
    prev_reward=True)``) belongs to the action side and is left out of the observation part.
    """
    if isinstance(observation_space, spaces.Dict) and PREV_ACTION_KEY in observation_space.spaces:
        prev_space = observation_space.spaces[PREV_ACTION_KEY]
        if not isinstance(prev_space, spaces.Discrete):
            raise ValueError(f"'{PREV_ACTION_KEY}' must be a Discrete space, got {prev_space}")
        rest = {k: v for k, v in observation_space.spaces.items() if k not in (PREV_ACTION_KEY, PREV_REWARD_KEY)}
        if not rest:
            raise ValueError(f"The observation space {observation_space} has no observation besides the previous action")
        if list(rest) == [OBS_KEY]:
            return rest[OBS_KEY], prev_space
        return spaces.Dict(rest), prev_space
    return observation_space, None


def has_previous_action(observation_space: spaces.Space) -> bool:
    """
    Whether ``observation_space`` carries the previous action: the ``"prev_action"`` key that
    :func:`split_observation_space` splits off.
    """
    return split_observation_space(observation_space)[1] is not None


def _needs_dict(extractor_class: type[BaseFeaturesExtractor]) -> bool:
    """Whether ``extractor_class`` is known to take Dict spaces only (SB3's ``CombinedExtractor`` and its subclasses)."""
    return issubclass(extractor_class, CombinedExtractor)


def _takes_single_space(extractor_class: type[BaseFeaturesExtractor]) -> bool:
    """Whether ``extractor_class`` is known to take one non-Dict space (flattening or convolutional extractors)."""
    return issubclass(extractor_class, (FlattenExtractor, NatureCNN, PaperCNN))


def _too_small_for_nature_cnn(space: spaces.Space) -> bool:
    """Whether ``space`` (or a key of it) is an image smaller than the 36×36 that NatureCNN's kernels need."""
    subspaces = space.spaces.values() if isinstance(space, spaces.Dict) else [space]
    # is_image_space holds for Box spaces only: the isinstance check adds nothing but the narrowing.
    return any(
        isinstance(sub, spaces.Box) and is_image_space(sub, check_channels=False) and min(sub.shape[1:]) < 36
        for sub in subspaces
    )


class ActionObservationExtractor(BaseFeaturesExtractor):
    """
    Encode an ``(a_{t-1}, o_t)`` pair: observation features from ``obs_extractor_class``, concatenated with the
    one-hot previous action embedded by a dense layer (512 units in the paper, to balance the 3136 conv features).
    When the observation also has a ``"prev_reward"`` key, the previous reward joins the one-hot action at the input
    of that dense layer (RLlib's ``lstm_use_prev_reward``).

    The observation part (see :func:`split_observation_space`) is handed to ``obs_extractor_class`` in the form it
    takes: a Dict extractor (``CombinedExtractor``, ``MultiInputLstmPolicy``'s default) given a single space gets the
    Dict view ``Dict({"obs": space})``; a single-space extractor (``FlattenExtractor``, ``NatureCNN``, ``PaperCNN``)
    given a Dict with one key gets that key's space. Another extractor class gets the observation part as it is, or
    the Dict view when it fails on a single space with an ``AttributeError`` (it reads ``observation_space.spaces``).

    The output is ``[obs_features | action_features]`` (``obs_features_dim`` and ``action_features_dim`` give the
    split); :meth:`streams` gives the two parts apart, for the separate LSTMs of the decoupled (DDRQN) variant.

    :param observation_space: The policy's observation space (see :func:`split_observation_space`).
    :param obs_extractor_class: Extractor for the observation part (``PaperCNN``, ``FlattenExtractor``,
        ``CombinedExtractor``...).
    :param obs_extractor_kwargs: Keyword arguments for ``obs_extractor_class``.
    :param action_embedding_dim: Units of the previous-action embedding.
    :param use_prev_action: ``False`` for DRQN: the previous action (if present) is ignored.
    :param activation_fn: Activation after the action embedding.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        obs_extractor_class: type[BaseFeaturesExtractor],
        obs_extractor_kwargs: dict[str, Any] | None = None,
        action_embedding_dim: int = 512,
        use_prev_action: bool = True,
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> None:
        obs_space, prev_space = split_observation_space(observation_space)
        if use_prev_action and prev_space is None:
            raise ValueError(
                "This variant feeds the previous action to the network, but the observation space has no "
                f"'{PREV_ACTION_KEY}' key: {observation_space}. Wrap the env with sb3_adrqn.wrappers.PrevActionWrapper "
                "(outside FlickerObservation), or use action_input='none' (DRQN)."
            )
        # Where the observation part sits in the policy's observations: the whole input (no previous action), one
        # key (PrevActionWrapper's "obs"), or several keys (a Dict env with the previous action added).
        if prev_space is None:
            source: str | list[str] | None = None
        elif isinstance(obs_space, spaces.Dict):
            source = list(obs_space.spaces)
        else:
            source = OBS_KEY
        obs_extractor, self._obs_source, self._obs_wrap = self._build_obs_extractor(
            obs_space, source, obs_extractor_class, dict(obs_extractor_kwargs or {})
        )
        obs_features_dim = int(obs_extractor.features_dim)  # SB3 gives numpy integers for MultiDiscrete spaces
        action_features_dim = int(action_embedding_dim) if use_prev_action else 0
        super().__init__(observation_space, obs_features_dim + action_features_dim)
        self.obs_extractor = obs_extractor
        self.obs_features_dim = obs_features_dim
        self.action_features_dim = action_features_dim
        self._has_prev_reward = isinstance(observation_space, spaces.Dict) and PREV_REWARD_KEY in observation_space.spaces
        embedding_in = (int(prev_space.n) if prev_space is not None else 0) + int(self._has_prev_reward)
        self.action_embedding = (
            nn.Sequential(nn.Linear(embedding_in, action_features_dim), activation_fn())
            if use_prev_action and prev_space is not None
            else None
        )

    @staticmethod
    def _build_obs_extractor(
        obs_space: spaces.Space,
        source: str | list[str] | None,
        extractor_class: type[BaseFeaturesExtractor],
        kwargs: dict[str, Any],
    ) -> tuple[BaseFeaturesExtractor, str | list[str] | None, str | None]:
        """
        The observation extractor, where its input comes from (``source``: the whole observation, a key or a list of
        keys) and the key under which a single tensor is wrapped into a dict for it (``None``: no wrapping).
        """
        wrap: str | None = None
        if isinstance(obs_space, spaces.Dict):
            if len(obs_space.spaces) == 1 and _takes_single_space(extractor_class):
                ((source, obs_space),) = obs_space.spaces.items()
            elif _takes_single_space(extractor_class):
                raise ValueError(
                    f"{extractor_class.__name__} takes a single observation, but the observation part {obs_space} "
                    "has several keys: use MultiInputLstmPolicy (SB3's CombinedExtractor encodes each key), as with "
                    "SB3's MultiInputPolicy"
                )
        elif _needs_dict(extractor_class):
            obs_space, wrap = spaces.Dict({OBS_KEY: obs_space}), OBS_KEY

        def build(space: spaces.Space) -> BaseFeaturesExtractor:
            try:
                return extractor_class(space, **kwargs)
            except RuntimeError as exc:  # a shape mismatch found by the extractor's trial forward pass
                hint = ""
                if issubclass(extractor_class, (CombinedExtractor, NatureCNN)) and _too_small_for_nature_cnn(space):
                    hint = (
                        " NatureCNN (SB3's CombinedExtractor uses it for every image key) needs images of at least "
                        "36x36; for smaller ones (e.g. MiniGrid's 7x7) use features_extractor_class=PaperCNN with "
                        "small kernels, e.g. features_extractor_kwargs=dict(conv_layers=[(16, 2, 1), (32, 2, 1)]), "
                        "or flatten the image (gymnasium's FlattenObservation)."
                    )
                raise ValueError(
                    f"{extractor_class.__name__} cannot encode the observation space {space}: {exc}.{hint}"
                ) from exc

        if isinstance(obs_space, spaces.Dict) or wrap is not None or _takes_single_space(extractor_class):
            return build(obs_space), source, wrap
        try:
            return build(obs_space), source, None
        except AttributeError as exc:  # an unknown extractor that reads observation_space.spaces: the Dict view
            try:
                return build(spaces.Dict({OBS_KEY: obs_space})), source, OBS_KEY
            except Exception:
                raise exc from None

    def forward(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        """
        :param observations: The preprocessed observations (the previous action one-hot).
        :return: ``[obs_features | action_features]``, ``[batch, features_dim]``.
        """
        obs_features, action_features = self.streams(observations)
        return obs_features if action_features is None else th.cat([obs_features, action_features], dim=1)

    def streams(self, observations: th.Tensor | dict[str, th.Tensor]) -> tuple[th.Tensor, th.Tensor | None]:
        """
        The two parts of :meth:`forward`'s output, apart: the observation features ``[N, obs_features_dim]`` and the
        previous-action features ``[N, action_features_dim]`` (``None`` without the action input). The decoupled
        (DDRQN) network feeds them to its two LSTMs.

        :param observations: Preprocessed observations (SB3's ``preprocess_obs``), as :meth:`forward` takes them.
        """
        obs_features = self.obs_extractor(self._extractor_input(self.observation_part(observations)))
        return obs_features, self.action_features(observations)

    @property
    def has_prev_reward(self) -> bool:
        """Whether the action embedding also takes the previous reward (``"prev_reward"`` key)."""
        return self._has_prev_reward

    def observation_part(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor | dict[str, th.Tensor]:
        """The observation part of (preprocessed) observations: the previous action and reward left out."""
        source = self._obs_source
        # Keys are only read from a Dict observation space (the previous action's, or a Dict env's).
        keyed = cast(dict[str, th.Tensor], observations)
        if source is None:
            return observations
        if isinstance(source, str):
            return keyed[source]
        return {key: keyed[key] for key in source}

    def _extractor_input(self, obs: th.Tensor | dict[str, th.Tensor]) -> th.Tensor | dict[str, th.Tensor]:
        """The observation part as the observation extractor takes it (a single tensor wrapped for a Dict extractor)."""
        return {self._obs_wrap: cast(th.Tensor, obs)} if self._obs_wrap is not None else obs

    def blank_rows(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        """
        Which of the ``N`` (preprocessed) observations are blank: every value of their observation part is zero, as
        a flickering env's blanked frames are (:class:`~sb3_adrqn.wrappers.FlickerObservation`).

        :return: A bool tensor ``[N]``.
        """
        part = self.observation_part(observations)
        parts = list(part.values()) if isinstance(part, dict) else [part]
        n = parts[0].shape[0]
        blank = th.ones(n, dtype=th.bool, device=parts[0].device)
        for tensor in parts:
            blank &= ~tensor.reshape(n, -1).any(dim=1)
        return blank

    def action_features(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor | None:
        """
        The embedded previous action ``[N, action_features_dim]`` (with the previous reward where the observations
        carry it) of preprocessed observations; ``None`` without the action input (DRQN).
        """
        if self.action_embedding is None:
            return None
        keyed = cast(dict[str, th.Tensor], observations)
        prev_action = keyed[PREV_ACTION_KEY]  # one-hot from SB3's preprocess_obs
        action_input = prev_action.reshape(prev_action.shape[0], -1)
        if self._has_prev_reward:
            prev_reward = keyed[PREV_REWARD_KEY]
            action_input = th.cat([action_input, prev_reward.reshape(prev_reward.shape[0], -1).float()], dim=1)
        return self.action_embedding(action_input)
