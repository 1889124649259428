"""Small environments for the tests: a memory task and a tiny image env."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class CueMemoryEnv(gym.Env):
    """
    "Repeat the first observation": a cue (-1 or +1) is shown on the first step, then ``delay`` blank steps, then a
    query step where the action must match the cue (action 1 for +1, action 0 for -1): reward +1 if right, -1 if
    wrong, 0 before. A memoryless agent scores 0 on average; an agent that remembers scores +1.
    """

    def __init__(self, delay: int = 3) -> None:
        self.delay = delay
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self._t = 0
        self._cue = 1.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        self._cue = float(self.np_random.choice([-1.0, 1.0]))
        return np.array([self._cue, 0.0], dtype=np.float32), {}

    def step(self, action):
        self._t += 1
        if self._t <= self.delay:
            return np.zeros(2, dtype=np.float32), 0.0, False, False, {}
        if self._t == self.delay + 1:
            return np.array([0.0, 1.0], dtype=np.float32), 0.0, False, False, {}
        correct = (int(action) == 1) == (self._cue > 0)
        return np.zeros(2, dtype=np.float32), 1.0 if correct else -1.0, True, False, {}


class TinyImageEnv(gym.Env):
    """Random 1×36×36 uint8 frames, 3 actions, reward 1 when the action equals the frame's brightness class."""

    def __init__(self, episode_length: int = 20, channel_last: bool = True) -> None:
        shape = (36, 36, 1) if channel_last else (1, 36, 36)
        self.observation_space = spaces.Box(0, 255, shape=shape, dtype=np.uint8)
        self.action_space = spaces.Discrete(3)
        self.episode_length = episode_length
        self._t = 0
        self._level = 0

    def _obs(self):
        self._level = int(self.np_random.integers(3))
        return np.full(self.observation_space.shape, 60 + 80 * self._level, dtype=np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        reward = float(int(action) == self._level)
        self._t += 1
        return self._obs(), reward, False, self._t >= self.episode_length, {}
