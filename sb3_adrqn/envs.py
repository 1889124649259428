"""Factories for the POMDP environments: any gymnasium id through flicker and previous-action wrappers, and the
flickering-Atari pipeline of the paper (SB3's Atari preprocessing, one frame, flicker, previous action)."""

from collections.abc import Callable
from typing import Any

import gymnasium as gym
from stable_baselines3.common.atari_wrappers import AtariWrapper
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_adrqn.wrappers import FlickerObservation, PrevActionWrapper, check_flicker_prob


def register_atari() -> None:
    """Register the ALE environments with gymnasium (ale-py >= 0.9 ships the ROMs), with a clear error if missing."""
    try:
        import ale_py
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("Atari environments need ale-py: pip install 'sb3-adrqn[atari]'") from exc
    gym.register_envs(ale_py)


def pomdp_wrapper(
    flicker_prob: float = 0.5, prev_action: bool = True, noop_action: int = 0, prev_reward: bool = False
) -> Callable[[gym.Env], gym.Env]:
    """
    A ``wrapper_class`` for :func:`~stable_baselines3.common.env_util.make_vec_env`: flicker inside,
    previous action outside (actions are never obscured).

    :param flicker_prob: Probability of blanking each observation (0 disables the flicker wrapper).
    :param prev_action: Whether to add the previous action to the observation (needed by ADRQN and DDRQN).
    :param noop_action: The previous action reported at episode start.
    :param prev_reward: Also add the previous reward (``PrevActionWrapper(prev_reward=True)``); needs ``prev_action``.
    """
    flicker_prob = check_flicker_prob(flicker_prob)  # fail here, not inside a worker process
    if prev_reward and not prev_action:
        raise ValueError("prev_reward=True needs prev_action=True (both come from PrevActionWrapper)")

    def wrap(env: gym.Env) -> gym.Env:
        if flicker_prob:
            env = FlickerObservation(env, flicker_prob)
        if prev_action:
            env = PrevActionWrapper(env, noop_action=noop_action, prev_reward=prev_reward)
        return env

    return wrap


def make_flicker_env(
    env_id: str = "CartPole-v1",
    n_envs: int = 1,
    flicker_prob: float = 0.5,
    seed: int | None = None,
    prev_action: bool = True,
    env_kwargs: dict[str, Any] | None = None,
    prev_reward: bool = False,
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
    :param prev_reward: Also add the previous reward (needs ``prev_action``).
    :param vec_env_kwargs: Further arguments of ``make_vec_env`` (``vec_env_cls``, ``monitor_dir``...).
    """
    return make_vec_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        env_kwargs=env_kwargs,
        wrapper_class=pomdp_wrapper(flicker_prob, prev_action, prev_reward=prev_reward),
        **vec_env_kwargs,
    )


def make_flicker_atari_env(
    env_id: str = "PongNoFrameskip-v4",
    n_envs: int = 1,
    flicker_prob: float = 0.5,
    seed: int | None = None,
    prev_action: bool = True,
    full_action_space: bool = False,
    terminal_on_life_loss: bool = False,
    clip_reward: bool = True,
    noop_max: int = 30,
    frame_skip: int = 4,
    repeat_action_probability: float = 0.0,
    env_kwargs: dict[str, Any] | None = None,
    prev_reward: bool = False,
    **vec_env_kwargs: Any,
) -> VecEnv:
    """
    The paper's flickering Atari: a ``NoFrameskip`` ALE game through SB3's ``AtariWrapper`` (no-op reset, frame skip
    4 with max-pooling, 84×84 grey, reward sign-clipping for training), **one frame** per step (no frame stack),
    flicker on the preprocessed screen, then the previous action. ``Monitor`` sits under the preprocessing, so the
    logged episode returns are the unclipped game scores.

    ALE choices, all exposed: the minimal action set (``full_action_space=False``; the paper's Fig. 1 draws 18
    actions, pass ``True`` for them), no episodic life (``terminal_on_life_loss=False``: the LSTM state lives over the
    whole game, as in the paper's per-episode replay), no sticky actions (``repeat_action_probability=0``, the
    ``v4`` semantics of the paper's era).

    :param env_id: A ``NoFrameskip`` ALE id.
    :param n_envs: Number of parallel envs.
    :param flicker_prob: Probability of blanking each preprocessed frame (0.5 in the paper).
    :param seed: Seed of the first env.
    :param prev_action: Add the previous action (``False`` for DRQN).
    :param full_action_space: Use the 18-action set.
    :param terminal_on_life_loss: End training episodes at a life loss (SB3's default for DQN).
    :param clip_reward: Sign-clip rewards (training); use ``False`` to evaluate on game scores.
    :param noop_max: Maximum number of no-ops at reset.
    :param frame_skip: Frames per action.
    :param repeat_action_probability: ALE sticky actions.
    :param env_kwargs: Further keyword arguments for ``gym.make``.
    :param prev_reward: Also add the previous (clipped, when ``clip_reward``) reward (needs ``prev_action``).
    :param vec_env_kwargs: Further arguments of ``make_vec_env`` (``vec_env_cls``, ``monitor_dir``...).
    """
    register_atari()
    pomdp = pomdp_wrapper(flicker_prob, prev_action, prev_reward=prev_reward)  # validates flicker_prob here, not in a worker
    make_kwargs = dict(full_action_space=full_action_space, repeat_action_probability=repeat_action_probability)
    make_kwargs.update(env_kwargs or {})

    def wrap(env: gym.Env) -> gym.Env:
        env = AtariWrapper(env, noop_max=noop_max, frame_skip=frame_skip, terminal_on_life_loss=terminal_on_life_loss,
                           clip_reward=clip_reward)
        return pomdp(env)

    return make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=make_kwargs, wrapper_class=wrap, **vec_env_kwargs)
