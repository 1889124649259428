"""Factories for the POMDP environments: any gymnasium id through flicker and previous-action wrappers."""

from collections.abc import Callable
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_adrqn.wrappers import FlickerObservation, PrevActionWrapper, check_flicker_prob


def pomdp_wrapper(flicker_prob: float = 0.5, prev_action: bool = True, noop_action: int = 0) -> Callable[[gym.Env], gym.Env]:
    """
    A ``wrapper_class`` for :func:`~stable_baselines3.common.env_util.make_vec_env`: flicker inside,
    previous action outside (actions are never obscured).

    :param flicker_prob: Probability of blanking each observation (0 disables the flicker wrapper).
    :param prev_action: Whether to add the previous action to the observation (needed by ADRQN and DDRQN).
    :param noop_action: The previous action reported at episode start.
    """
    flicker_prob = check_flicker_prob(flicker_prob)  # fail here, not inside a worker process

    def wrap(env: gym.Env) -> gym.Env:
        if flicker_prob:
            env = FlickerObservation(env, flicker_prob)
        if prev_action:
            env = PrevActionWrapper(env, noop_action=noop_action)
        return env

    return wrap


def make_flicker_env(
    env_id: str = "CartPole-v1",
    n_envs: int = 1,
    flicker_prob: float = 0.5,
    seed: int | None = None,
    prev_action: bool = True,
    env_kwargs: dict[str, Any] | None = None,
    **vec_env_kwargs: Any,
) -> VecEnv:
    """
    A VecEnv of ``env_id`` with flickering observations and (by default) the previous action in the observation,
    each env in SB3's ``Monitor``.

    :param env_id: A gymnasium id with a Box observation space and a Discrete action space.
    :param n_envs: Number of parallel envs.
    :param flicker_prob: Probability of blanking each observation.
    :param seed: Seed of the first env (the others get ``seed + rank``).
    :param prev_action: Add the previous action (``PrevActionWrapper``); DRQN does not need it.
    :param env_kwargs: Keyword arguments for ``gym.make``.
    :param vec_env_kwargs: Further arguments of ``make_vec_env`` (``vec_env_cls``, ``monitor_dir``...).
    """
    return make_vec_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        env_kwargs=env_kwargs,
        wrapper_class=pomdp_wrapper(flicker_prob, prev_action),
        **vec_env_kwargs,
    )
