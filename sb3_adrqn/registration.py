"""Gymnasium ids for the POMDPs, registered when ``sb3_adrqn`` is imported, so that users and the RL Zoo can
``gym.make`` them: ``FlickerCartPole-v1`` (CartPole-v1 with each observation blanked with probability
``flicker_prob``, 0.5 by default), ``FlickerAcrobot-v1``, and MinAtar's ids when ``minatar`` is installed (pixel
POMDPs small enough for a CPU; add ``BinaryToImage`` for the CNN policies). The previous action is the agent's
input, not part of the POMDP: add it with ``PrevActionWrapper`` (the Zoo YAMLs do it through ``env_wrapper``)."""

from typing import Any

import gymnasium as gym

from sb3_adrqn.wrappers import FlickerObservation

FLICKER_IDS = {"FlickerCartPole-v1": "CartPole-v1", "FlickerAcrobot-v1": "Acrobot-v1"}


def make_flicker(base_id: str, flicker_prob: float = 0.5, **kwargs: Any) -> gym.Env:
    """``gym.make(base_id, **kwargs)`` inside :class:`~sb3_adrqn.wrappers.FlickerObservation`."""
    return FlickerObservation(gym.make(base_id, **kwargs), flicker_prob=flicker_prob)


def register_envs() -> None:
    """Register the ids above (skipping those already registered), and MinAtar's own ``MinAtar/<Game>-v1`` ids when
    the ``minatar`` package is installed."""
    for env_id, base_id in FLICKER_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=make_flicker, kwargs=dict(base_id=base_id, flicker_prob=0.5))
    if "MinAtar/Breakout-v1" not in gym.registry:
        try:
            from minatar.gym import register_envs as register_minatar
        except ImportError:
            return
        register_minatar()
