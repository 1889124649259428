"""Factories for the POMDP environments: any gymnasium id through flicker and previous-action wrappers, and the
flickering-Atari pipeline of the paper (SB3's Atari preprocessing, one frame, flicker, previous action); the
constructors behind the registered ids (:mod:`sb3_adrqn.registration` registers them); and :class:`TMaze`, a
long-memory cue-recall task (``TMaze-v0``)."""

import functools
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.atari_wrappers import AtariWrapper
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_adrqn.wrappers import BinaryToImage, FlickerObservation, PrevActionWrapper, check_flicker_prob

#: CartPole's velocity entries (cart velocity, pole angular velocity), masked by ``CartPoleNoVel-v1``.
CARTPOLE_VELOCITY_INDICES = (1, 3)


def make_flicker(base_id: str, flicker_prob: float = 0.5, **kwargs: Any) -> gym.Env:
    """``gym.make(base_id, **kwargs)`` inside :class:`~sb3_adrqn.wrappers.FlickerObservation`."""
    return FlickerObservation(gym.make(base_id, **kwargs), flicker_prob=flicker_prob)


def make_cartpole_no_velocity(**kwargs: Any) -> gym.Env:
    """CartPole-v1 with the velocity entries zeroed (the RL Zoo's ``CartPoleNoVel-v1`` semantics)."""
    env = gym.make("CartPole-v1", **kwargs)
    try:  # the Zoo's own wrapper when it is installed
        from rl_zoo3.wrappers import MaskVelocityWrapper

        return MaskVelocityWrapper(env)
    except ImportError:
        shape = env.observation_space.shape
        assert shape is not None  # CartPole's Box
        mask = np.ones(shape, dtype=np.float32)
        mask[list(CARTPOLE_VELOCITY_INDICES)] = 0.0
        return gym.wrappers.TransformObservation(env, lambda obs: obs * mask, env.observation_space)


def make_flicker_minatar(game: str, flicker_prob: float = 0.5, **kwargs: Any) -> gym.Env:
    """MinAtar ``game`` (minimal action set) as a uint8 image, each frame blanked with probability ``flicker_prob``."""
    return FlickerObservation(BinaryToImage(gym.make(f"MinAtar/{game}-v1", **kwargs)), flicker_prob=flicker_prob)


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
        env = AtariWrapper(
            env, noop_max=noop_max, frame_skip=frame_skip, terminal_on_life_loss=terminal_on_life_loss, clip_reward=clip_reward
        )
        return pomdp(env)

    # A function rather than the id: SubprocVecEnv's workers (forkserver/spawn) start without the ALE registered.
    game = functools.partial(make_atari_game, env_id)
    return make_vec_env(game, n_envs=n_envs, seed=seed, env_kwargs=make_kwargs, wrapper_class=wrap, **vec_env_kwargs)


def make_atari_game(env_id: str, **kwargs: Any) -> gym.Env:
    """
    ``gym.make(env_id, **kwargs)`` with the ALE registered first (in whichever process it runs) and SB3's
    ``make_vec_env`` default ``render_mode="rgb_array"``.
    """
    register_atari()
    return gym.make(env_id, **{"render_mode": "rgb_array", **kwargs})


class TMaze(gym.Env):
    """
    T-maze cue recall (after Bakker, *Reinforcement Learning with Long Short-Term Memory*, 2002): a long-memory
    POMDP that no fixed window of recent observations solves.

    The first observation shows the cue, which arm of the T is rewarded (``[1, 0, 0]``: up, ``[0, 1, 0]``: down).
    Then the agent walks a corridor of ``corridor_length`` steps whose observations are all ``[0, 0, 0]``, whatever the
    cue; at the junction the observation is ``[0, 0, 1]`` (the junction flag), again the same for both cues. There it
    picks an arm: ``+1`` for the cued arm, ``wrong_reward`` for the other, and the episode ends. Every other step costs
    ``step_penalty``, and an episode that has not reached an arm after ``max_steps`` steps is truncated as a failure,
    so dawdling does not pay.

    Actions: ``0`` forward (a no-op at the junction), ``1`` up, ``2`` down (no-ops in the corridor). The optimal
    memory policy walks forward ``corridor_length`` times and takes the cued arm: success 1, return
    ``1 - corridor_length * step_penalty``. A memoryless policy sees the same observation at the junction for both
    cues, so it succeeds with probability 1/2 (chance level). The cue is ``corridor_length`` steps old at the
    decision: with the default 20 it lies outside any 10-step window that starts from a zero state.

    ``info["is_success"]`` is set at the end of every episode (terminated or truncated), where SB3's ``Monitor``,
    ``EvalCallback`` and ``evaluate_policy`` callbacks pick it up. The cue comes from ``self.np_random``: seeding
    ``reset(seed=...)`` makes episodes deterministic. ``get_state()`` / ``set_state()`` give the running episode as a
    JSON-able dict (exact resume, :mod:`sb3_adrqn.common.env_state`).

    :param corridor_length: Steps from the start to the junction (at least 1).
    :param step_penalty: Cost of every step that does not end in an arm (``>= 0``).
    :param wrong_reward: Reward of the wrong arm (-1 by default; 0 makes all returns non-negative).
    :param max_steps: Time limit in steps (truncation, a failure); default ``4 * (corridor_length + 1)``.
    :param render_mode: ``None`` or ``"rgb_array"`` (a 3 × (corridor_length + 1) picture of the maze).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 4}
    FORWARD, UP, DOWN = 0, 1, 2

    def __init__(
        self,
        corridor_length: int = 20,
        step_penalty: float = 0.01,
        wrong_reward: float = -1.0,
        max_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if int(corridor_length) < 1:
            raise ValueError(f"corridor_length must be >= 1, got {corridor_length}")
        if not step_penalty >= 0:
            raise ValueError(f"step_penalty must be >= 0, got {step_penalty}")
        self.corridor_length = int(corridor_length)
        self.step_penalty = float(step_penalty)
        self.wrong_reward = float(wrong_reward)
        self.max_steps = 4 * (self.corridor_length + 1) if max_steps is None else int(max_steps)
        if self.max_steps < self.corridor_length + 1:
            raise ValueError(f"max_steps={self.max_steps} is too short to reach an arm ({self.corridor_length + 1} steps)")
        self.observation_space = spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Discrete(3)
        self.position = 0
        self.cue = 0  # 0: up is rewarded, 1: down
        self.steps = 0

    def _observation(self) -> np.ndarray:
        obs = np.zeros(3, dtype=np.float32)
        if self.steps == 0:
            obs[self.cue] = 1.0
        elif self.position == self.corridor_length:
            obs[2] = 1.0
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """
        Start an episode at the corridor's start with a new cue (drawn from ``self.np_random``).

        :param seed: Seed for ``self.np_random`` (``None`` keeps the current generator).
        :param options: Unused.
        :return: The first observation, which shows the cue, and an empty info dict.
        """
        super().reset(seed=seed)
        self.cue = int(self.np_random.integers(2))
        self.position = 0
        self.steps = 0
        return self._observation(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """
        Move forward, or pick an arm at the junction.

        :param action: ``0`` forward, ``1`` up, ``2`` down.
        :return: ``(observation, reward, terminated, truncated, info)``; ``info["is_success"]`` at the end of an
            episode.
        """
        action = int(np.asarray(action).item())
        if not self.action_space.contains(action):
            raise ValueError(f"Invalid action {action} for {self.action_space}")
        self.steps += 1
        info: dict[str, Any] = {}
        if self.position == self.corridor_length and action in (self.UP, self.DOWN):
            success = (action == self.UP) == (self.cue == 0)
            info["is_success"] = success
            return self._observation(), 1.0 if success else self.wrong_reward, True, False, info
        if action == self.FORWARD and self.position < self.corridor_length:
            self.position += 1
        truncated = self.steps >= self.max_steps
        if truncated:
            info["is_success"] = False
        return self._observation(), -self.step_penalty, False, truncated, info

    def render(self) -> np.ndarray | None:
        """An RGB picture: corridor grey, the agent white, the cued arm green (shown at the first step only)."""
        if self.render_mode != "rgb_array":
            return None
        image = np.zeros((3, self.corridor_length + 1, 3), dtype=np.uint8)
        image[1, :] = 96
        image[[0, 2], self.corridor_length] = 96
        if self.steps == 0:
            image[2 * self.cue, self.corridor_length] = (0, 200, 0)
        image[1, self.position] = 255
        return image

    def get_state(self) -> dict[str, Any]:
        """The running episode (position, cue, step count, random generator) as JSON-able data."""
        return {
            "position": self.position,
            "cue": self.cue,
            "steps": self.steps,
            "np_random": self.np_random.bit_generator.state,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state of :meth:`get_state`."""
        rng_state = state["np_random"]
        generator = np.random.Generator(getattr(np.random, rng_state["bit_generator"])())
        generator.bit_generator.state = rng_state
        self._np_random = generator
        self.position, self.cue, self.steps = int(state["position"]), int(state["cue"]), int(state["steps"])


def env_kind(env_id: str) -> str:
    """``"atari"``, ``"minatar"`` or ``"vector"``."""
    from sb3_adrqn.registration import register_envs

    register_envs()
    if env_id.startswith("MinAtar/"):
        return "minatar"
    if "NoFrameskip" in env_id or env_id.startswith("ALE/"):
        return "atari"
    return "vector"


def make_env(
    env_id: str,
    n_envs: int = 1,
    flicker: float = 0.5,
    seed: int | None = None,
    prev_action: bool = True,
    training: bool = True,
    prev_reward: bool = False,
    **vec_env_kwargs: Any,
) -> VecEnv:
    """The flickering POMDP for ``env_id``: Atari through the paper's pipeline (rewards clipped only when
    ``training``), MinAtar through ``BinaryToImage``, anything else through the flicker wrapper alone.
    ``prev_reward`` adds the previous reward beside the previous action."""
    kind = env_kind(env_id)
    if kind == "atari":
        return make_flicker_atari_env(
            env_id,
            n_envs=n_envs,
            flicker_prob=flicker,
            seed=seed,
            prev_action=prev_action,
            clip_reward=training,
            prev_reward=prev_reward,
            **vec_env_kwargs,
        )
    if kind == "minatar":
        inner = pomdp_wrapper(flicker, prev_action, prev_reward=prev_reward)
        return make_vec_env(
            env_id, n_envs=n_envs, seed=seed, wrapper_class=lambda e: inner(BinaryToImage(e)), **vec_env_kwargs
        )
    return make_flicker_env(
        env_id,
        n_envs=n_envs,
        flicker_prob=flicker,
        seed=seed,
        prev_action=prev_action,
        prev_reward=prev_reward,
        **vec_env_kwargs,
    )
