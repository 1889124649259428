"""Gymnasium ids for the POMDPs, registered when ``sb3_adrqn`` is imported, so that users and the RL Zoo can
``gym.make`` them: ``FlickerCartPole-v1`` (CartPole-v1 with each observation blanked with probability
``flicker_prob``, 0.5 by default), ``FlickerAcrobot-v1``, ``CartPoleNoVel-v1`` (velocities masked, as in the RL Zoo)
and, when ``minatar`` is installed, MinAtar's ids and ``FlickerMinAtar/<Game>-v1`` (uint8 frames with flicker:
pixel POMDPs small enough for a CPU), and ``TMaze-v0`` (:class:`sb3_adrqn.envs.TMaze`, cue recall over a
20-step corridor; ``gym.make("TMaze-v0", corridor_length=...)``). The previous action is the agent's
input, not part of the POMDP: add it with ``PrevActionWrapper`` (the Zoo YAMLs do it through ``env_wrapper``)."""

import importlib.util
from collections.abc import Callable
from typing import cast

import gymnasium as gym
from gymnasium.envs.registration import EnvCreator

# The envs' constructors live with the other env construction (sb3_adrqn.envs); this module only registers the ids.
from sb3_adrqn.envs import CARTPOLE_VELOCITY_INDICES, make_cartpole_no_velocity, make_flicker, make_flicker_minatar

__all__ = [
    "CARTPOLE_VELOCITY_INDICES",
    "FLICKER_IDS",
    "MINATAR_GAMES",
    "make_cartpole_no_velocity",
    "make_flicker",
    "make_flicker_minatar",
    "register_envs",
]

FLICKER_IDS = {"FlickerCartPole-v1": "CartPole-v1", "FlickerAcrobot-v1": "Acrobot-v1"}
MINATAR_GAMES = ("Asterix", "Breakout", "Freeway", "Seaquest", "SpaceInvaders")


def _entry_point(make: Callable[..., gym.Env]) -> EnvCreator:
    """``make`` itself, typed as gymnasium's ``EnvCreator`` (``(**kwargs) -> Env``): gymnasium calls an entry point
    with the spec's keywords only, and the ``kwargs`` registered with ``make`` supply its required arguments."""
    return cast(EnvCreator, make)


def register_envs() -> None:
    """Register the ids above (skipping those already registered), and MinAtar's own ``MinAtar/<Game>-v1`` ids when
    the ``minatar`` package is installed."""
    for env_id, base_id in FLICKER_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=_entry_point(make_flicker), kwargs=dict(base_id=base_id, flicker_prob=0.5))
    if "CartPoleNoVel-v1" not in gym.registry:  # rl_zoo3 registers the same semantics under the same id
        gym.register("CartPoleNoVel-v1", entry_point=make_cartpole_no_velocity, max_episode_steps=None)
    if "TMaze-v0" not in gym.registry:  # its own time limit (max_steps), so that a time-out reports is_success
        gym.register("TMaze-v0", entry_point="sb3_adrqn.envs:TMaze", kwargs=dict(corridor_length=20))
    if importlib.util.find_spec("minatar") is None:
        return
    for game in MINATAR_GAMES:
        # The ids minatar.gym.register_envs() would register, without importing minatar (and its plotting stack)
        # at every ``import sb3_adrqn``: the entry point is only imported by gym.make.
        minatar_name = "space_invaders" if game == "SpaceInvaders" else game.lower()
        for version, minimal in (("v0", False), ("v1", True)):
            if f"MinAtar/{game}-{version}" not in gym.registry:
                gym.register(
                    f"MinAtar/{game}-{version}",
                    entry_point="minatar.gym:BaseEnv",
                    kwargs=dict(game=minatar_name, use_minimal_action_set=minimal),
                )
    for game in MINATAR_GAMES:
        if f"FlickerMinAtar/{game}-v1" not in gym.registry:
            gym.register(
                f"FlickerMinAtar/{game}-v1",
                entry_point=_entry_point(make_flicker_minatar),
                kwargs=dict(game=game, flicker_prob=0.5),
            )
