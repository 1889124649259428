"""
Observation normalisation inside the policy: the running statistics of SB3's ``VecNormalize``, kept as torch buffers.

SB3 normalises observations in an env wrapper (``VecNormalize``), whose statistics live beside the model and must be
saved, loaded and frozen for evaluation apart from it. :class:`RunningObservationNormalizer` does the same
normalisation inside the policy: its statistics are buffers of the policy, so that ``save``/``load``, checkpoints,
exact resume and ``evaluate_policy`` on any env carry them with the weights. The algorithm updates them from the
observations it collects (never from ``predict``: evaluation leaves them as they are).
"""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from torch import nn


class RunningObservationNormalizer(nn.Module):
    """
    ``clip((x - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` with the running mean and variance of the
    observations seen so far: the statistics, update rule and defaults of SB3's ``RunningMeanStd`` and
    ``VecNormalize`` (an initial count of 1e-4, ``epsilon=1e-8``, ``clip_obs=10``), in float64 buffers.

    :param shape: Shape of one observation.
    :param clip_obs: Bound of the normalised values.
    :param epsilon: Added to the variance before its square root.
    """

    mean: th.Tensor
    var: th.Tensor
    count: th.Tensor

    def __init__(self, shape: tuple[int, ...], clip_obs: float = 10.0, epsilon: float = 1e-8) -> None:
        super().__init__()
        if not clip_obs > 0:
            raise ValueError(f"clip_obs must be > 0, got {clip_obs}")
        self.shape = tuple(int(n) for n in shape)
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.register_buffer("mean", th.zeros(self.shape, dtype=th.float64))
        self.register_buffer("var", th.ones(self.shape, dtype=th.float64))
        self.register_buffer("count", th.tensor(1e-4, dtype=th.float64))

    @th.no_grad()
    def update(self, observations: Any) -> None:
        """
        Fold a batch of observations into the statistics (Chan et al.'s parallel update, as ``RunningMeanStd``).

        :param observations: ``[N, *shape]`` (an array or a tensor; a single observation of ``shape`` counts as one).
        """
        batch = th.as_tensor(np.asarray(observations, dtype=np.float64), device=self.mean.device)
        batch = batch.reshape(-1, *self.shape)
        n = batch.shape[0]
        if n == 0:
            return
        batch_mean = batch.mean(dim=0)
        batch_var = batch.var(dim=0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """
        :param observations: ``[..., *shape]``, float.
        :return: The normalised observations, of the same shape and dtype.
        """
        mean, std = self.mean.to(observations.dtype), th.sqrt(self.var + self.epsilon).to(observations.dtype)
        return ((observations - mean) / std).clamp(-self.clip_obs, self.clip_obs)

    def extra_repr(self) -> str:
        return f"shape={self.shape}, clip_obs={self.clip_obs}, epsilon={self.epsilon}"


def check_normalizable(observation_space: spaces.Space) -> spaces.Box:
    """
    The space that :class:`RunningObservationNormalizer` normalises: the observation part of the input (the previous
    action and reward left out), which must be a Box of vectors (images are divided by 255 instead).

    :param observation_space: The observation part of the policy's space (``split_observation_space``'s first item).
    :raises ValueError: naming the space when it is not a non-image Box.
    """
    if not isinstance(observation_space, spaces.Box) or is_image_space(observation_space, check_channels=False):
        raise ValueError(
            "normalize_observations=True normalises a Box of vector observations (images are divided by 255, "
            f"normalize_images), got {observation_space}"
        )
    return observation_space
