"""Gymnasium wrappers that turn an MDP into the POMDP inputs ADRQN expects.

* :class:`FlickerObservation` blanks the whole observation with a fixed probability (flickering Atari,
  Hausknecht & Stone 2015).
* :class:`PrevActionWrapper` adds the previous action to the observation, so that the agent sees the
  ``(a_{t-1}, o_t)`` pairs of the ADRQN paper. It goes *outside* the flicker wrapper: actions are never obscured.
"""

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.type_aliases import GymResetReturn

PREV_ACTION_KEY = "prev_action"
PREV_REWARD_KEY = "prev_reward"
OBS_KEY = "obs"

# Salt mixed into the flicker seed so that the blanking stream is independent of the wrapped env's own RNG
# (which gymnasium seeds with the very same integer).
_FLICKER_SEED_SALT = 0xF11C4E


def check_probability(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise ``ValueError`` naming ``name`` if it is not a probability (NaN included)."""
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}") from exc
    if math.isnan(number) or not 0.0 <= number <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return number


def check_flicker_prob(flicker_prob: Any) -> float:
    """Return ``flicker_prob`` as a float, or raise ``ValueError`` if it is not a probability (NaN included)."""
    return check_probability("flicker_prob", flicker_prob)


class FlickerObservation(gym.Wrapper):
    """
    Replace the whole observation by zeros ("black screen") with probability ``flicker_prob``, independently at
    every step and on reset.

    The draws come from the wrapper's own generator, seeded from ``reset(seed=...)``, so that a seeded run is
    reproducible while the wrapped env's random stream is left untouched. ``info["obscured"]`` tells whether the
    returned frame was blanked.

    :param env: Environment with a ``Box`` observation space that contains zero (e.g. Atari frames, CartPole).
    :param flicker_prob: Probability of blanking each observation, in ``[0, 1]``.
    """

    def __init__(self, env: gym.Env, flicker_prob: float = 0.5) -> None:
        super().__init__(env)
        flicker_prob = check_flicker_prob(flicker_prob)
        space = env.observation_space
        if not isinstance(space, spaces.Box):
            raise ValueError(
                f"FlickerObservation can only blank a Box observation space, got {space}. "
                "Apply it to the image/vector observation before wrappers that build Dict spaces."
            )
        if np.any(space.low > 0) or np.any(space.high < 0):
            raise ValueError(
                f"FlickerObservation blanks with zeros, but zero lies outside the observation space bounds {space}"
            )
        self.flicker_prob = flicker_prob
        self.flicker_rng = np.random.default_rng()
        self._blank = np.zeros(space.shape, dtype=space.dtype)

    def _flicker(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        obscured = bool(self.flicker_rng.random() < self.flicker_prob)
        info["obscured"] = obscured
        return self._blank.copy() if obscured else obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> GymResetReturn:
        """Reset the env (a ``seed`` also reseeds the flicker generator); the first observation may be blanked."""
        if seed is not None:
            self.flicker_rng = np.random.default_rng(np.random.SeedSequence([seed, _FLICKER_SEED_SALT]))
        obs, info = self.env.reset(seed=seed, options=options)
        return self._flicker(obs, info), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and blank the observation with probability ``flicker_prob`` (``info["obscured"]``)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._flicker(obs, info), reward, terminated, truncated, info


class BinaryToImage(gym.ObservationWrapper):
    """
    Turn a boolean (or 0/1) grid observation such as MinAtar's ``Box(0, 1, (10, 10, C), bool)`` into a uint8 image in
    ``{0, 255}``, so that SB3 treats it as an image (channel transposition, ÷255 on the device) and the CNN policies
    apply.

    :param env: Environment with a 3-D ``Box`` observation space bounded by [0, 1].
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 3 or np.any(space.low < 0) or np.any(space.high > 1):
            raise ValueError(f"BinaryToImage needs a 3-D Box observation space bounded by [0, 1], got {space}")
        self.observation_space = spaces.Box(0, 255, shape=space.shape, dtype=np.uint8)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """The grid as uint8: 255 where it is nonzero, 0 elsewhere."""
        return (np.asarray(observation) > 0).astype(np.uint8) * np.uint8(255)


class PrevActionWrapper(gym.Wrapper):
    """
    Add the previous action to the observation (the ``a_{t-1}`` of ADRQN's ``(a_{t-1}, o_t)`` pairs).

    The observation becomes ``Dict({"obs": <original space>, "prev_action": Discrete(n)})``; an original ``Dict``
    space gets the extra ``"prev_action"`` key instead of being nested. After ``reset()`` the previous action is
    ``noop_action``, so that under VecEnv auto-reset the first observation of every episode carries the no-op.

    :param env: Environment with a ``Discrete`` action space.
    :param noop_action: Action reported as "previous" at the start of an episode (Atari's NOOP is 0).
    :param prev_reward: Also add the previous reward (``"prev_reward"``, ``Box(-inf, inf, (1,))``, 0 after reset),
        which the policies feed to the action embedding beside the previous action.
    """

    def __init__(self, env: gym.Env, noop_action: int = 0, prev_reward: bool = False) -> None:
        super().__init__(env)
        if not isinstance(env.action_space, spaces.Discrete):
            raise ValueError(f"PrevActionWrapper requires a Discrete action space, got {env.action_space}")
        n_actions = int(env.action_space.n)
        start = int(env.action_space.start)
        if not start <= int(noop_action) < start + n_actions:
            raise ValueError(f"noop_action={noop_action} is not an action of {env.action_space}")
        self.noop_action = int(noop_action)
        self.prev_reward = prev_reward
        # The key stores the action index in [0, n) so that SB3 one-hot encodes it.
        self._start = start
        action_space = spaces.Discrete(n_actions)
        extra: dict[str, spaces.Space] = {PREV_ACTION_KEY: action_space}
        inner = env.observation_space
        if isinstance(inner, spaces.Dict):
            if PREV_ACTION_KEY in inner.spaces:
                raise ValueError(f"The observation space already has a '{PREV_ACTION_KEY}' key: {inner}")
            if prev_reward and PREV_REWARD_KEY in inner.spaces:
                raise ValueError(f"The observation space already has a '{PREV_REWARD_KEY}' key: {inner}")
            self._nested = False
            base = dict(inner.spaces)
        else:
            self._nested = True
            base = {OBS_KEY: inner}
        if prev_reward:
            extra[PREV_REWARD_KEY] = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Dict({**base, **extra})

    def _observation(self, obs: Any, action: int, reward: SupportsFloat = 0.0) -> dict[str, Any]:
        extra: dict[str, Any] = {PREV_ACTION_KEY: np.int64(int(action) - self._start)}
        if self.prev_reward:
            extra[PREV_REWARD_KEY] = np.array([reward], dtype=np.float32)
        if self._nested:
            return {OBS_KEY: obs, **extra}
        return {**obs, **extra}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> GymResetReturn:
        """Reset the env; the previous action is ``noop_action`` (and the previous reward 0)."""
        obs, info = self.env.reset(seed=seed, options=options)
        return self._observation(obs, self.noop_action), info

    def step(self, action: Any) -> tuple[dict[str, Any], SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env; the observation carries ``action`` (and this step's reward) as the previous one."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(obs, int(np.asarray(action).item()), reward), reward, terminated, truncated, info


__all__ = [
    "OBS_KEY",
    "PREV_ACTION_KEY",
    "PREV_REWARD_KEY",
    "BinaryToImage",
    "FlickerObservation",
    "PrevActionWrapper",
    "check_flicker_prob",
    "check_probability",
]
