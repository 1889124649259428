"""sb3-adrqn: ADRQN, DRQN and DDRQN for Stable-Baselines3."""

from sb3_adrqn.adrqn import ADRQN, DDRQN, DRQN, paper_hyperparameters
from sb3_adrqn.common.buffers import RecurrentSequenceReplayBuffer
from sb3_adrqn.registration import register_envs
from sb3_adrqn.version import __version__

register_envs()

__all__ = ["ADRQN", "DDRQN", "DRQN", "RecurrentSequenceReplayBuffer", "paper_hyperparameters", "__version__"]
