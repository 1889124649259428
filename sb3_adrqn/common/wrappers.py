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
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecNormalize
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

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


def check_noop_action(noop_action: int | None, action_space: spaces.Discrete) -> int:
    """
    The action reported as "previous" at episode starts: ``noop_action`` if it is an action of ``action_space``, and
    for ``None`` 0 (Atari's NOOP), or the space's ``start`` if 0 is not one of its actions.

    :raises ValueError: if ``noop_action`` is not an action of ``action_space``.
    """
    start, n_actions = int(action_space.start), int(action_space.n)
    if noop_action is None:
        return 0 if start <= 0 < start + n_actions else start
    if not start <= int(noop_action) < start + n_actions:
        raise ValueError(f"noop_action={noop_action} is not an action of {action_space}")
    return int(noop_action)


def with_previous_action_space(
    observation_space: spaces.Space, action_space: spaces.Discrete, prev_reward: bool = False
) -> spaces.Dict:
    """
    The observation space with the previous action (and reward) beside the observation, as
    :class:`PrevActionWrapper` and :class:`VecPrevAction` make it: ``Dict({"obs": <space>, "prev_action":
    Discrete(n)})``, or an original ``Dict`` with the extra key.

    :param observation_space: The env's observation space.
    :param action_space: The env's ``Discrete`` action space (the key holds the action's index in ``[0, n)``).
    :param prev_reward: Add ``"prev_reward"`` too (``Box(-inf, inf, (1,))``).
    :raises ValueError: if a ``Dict`` space has one of the keys already.
    """
    extra: dict[str, spaces.Space] = {PREV_ACTION_KEY: spaces.Discrete(int(action_space.n))}
    if prev_reward:
        extra[PREV_REWARD_KEY] = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
    if not isinstance(observation_space, spaces.Dict):
        return spaces.Dict({OBS_KEY: observation_space, **extra})
    for key in extra:
        if key in observation_space.spaces:
            raise ValueError(f"The observation space already has a '{key}' key: {observation_space}")
    return spaces.Dict({**observation_space.spaces, **extra})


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

    def __init__(self, env: gym.Env, noop_action: int | None = None, prev_reward: bool = False) -> None:
        super().__init__(env)
        if not isinstance(env.action_space, spaces.Discrete):
            raise ValueError(f"PrevActionWrapper requires a Discrete action space, got {env.action_space}")
        self.noop_action = check_noop_action(noop_action, env.action_space)
        self.prev_reward = prev_reward
        # The key stores the action index in [0, n) so that SB3 one-hot encodes it.
        self._start = int(env.action_space.start)
        self._nested = not isinstance(env.observation_space, spaces.Dict)
        self.observation_space = with_previous_action_space(env.observation_space, env.action_space, prev_reward)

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


class VecPrevAction(VecEnvWrapper):
    """
    :class:`PrevActionWrapper` for a ``VecEnv`` that was built without it: each observation gets the action each env
    took before it (``noop_action`` where an episode starts, auto-reset included; the terminal observation in
    ``infos`` keeps the last action). It keeps no state between steps. ADRQN puts it around a ``VecEnv`` it is given
    whose observations lack the previous action.

    :param venv: A ``VecEnv`` with a ``Discrete`` action space, without ``VecNormalize`` inside (SB3 stores
        ``VecNormalize``'s original observations, which would lack the previous action: put
        :class:`PrevActionWrapper` in each env instead, e.g. ``VecNormalize(make_vec_env(..., wrapper_class=
        PrevActionWrapper), norm_obs_keys=["obs"])``).
    :param noop_action: Action reported as "previous" at the start of an episode (``None``: 0, or the action space's
        ``start`` if 0 is not an action).
    """

    def __init__(self, venv: VecEnv, noop_action: int | None = None) -> None:
        if not isinstance(venv.action_space, spaces.Discrete):
            raise ValueError(f"VecPrevAction requires a Discrete action space, got {venv.action_space}")
        inner: VecEnv = venv
        while isinstance(inner, VecEnvWrapper):
            if isinstance(inner, VecNormalize):
                raise ValueError(
                    "The VecEnv has a VecNormalize inside, whose original observations (what SB3 stores) would lack the "
                    "previous action: wrap each env with PrevActionWrapper instead and normalise the observation key "
                    "only, e.g. VecNormalize(make_vec_env(env_id, wrapper_class=PrevActionWrapper), norm_obs_keys=['obs'])"
                )
            inner = inner.venv
        self.noop_action = check_noop_action(noop_action, venv.action_space)
        self._start = int(venv.action_space.start)
        self._nested = not isinstance(venv.observation_space, spaces.Dict)
        super().__init__(venv, observation_space=with_previous_action_space(venv.observation_space, venv.action_space))
        self._actions = np.full(self.num_envs, self.noop_action, dtype=np.int64)

    def _observation(self, obs: Any, previous: np.ndarray) -> dict[str, Any]:
        extra = {PREV_ACTION_KEY: np.asarray(previous, dtype=np.int64) - self._start}
        return {OBS_KEY: obs, **extra} if self._nested else {**obs, **extra}

    def reset(self) -> dict[str, Any]:
        """Reset every env; the previous action is ``noop_action``."""
        return self._observation(self.venv.reset(), np.full(self.num_envs, self.noop_action))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs).astype(np.int64)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):  # the auto-reset envs: the terminal observation keeps the last action
            if "terminal_observation" in infos[i]:
                terminal = infos[i]["terminal_observation"]
                infos[i]["terminal_observation"] = self._observation(terminal, self._actions[i])
        previous = np.where(dones, self.noop_action, self._actions)
        return self._observation(obs, previous), rewards, dones, infos


__all__ = [
    "OBS_KEY",
    "PREV_ACTION_KEY",
    "PREV_REWARD_KEY",
    "BinaryToImage",
    "FlickerObservation",
    "PrevActionWrapper",
    "VecPrevAction",
    "check_flicker_prob",
    "check_probability",
    "with_previous_action_space",
]
