from sb3_adrqn.adrqn.adrqn import ADRQN, DDRQN, DRQN, paper_hyperparameters
from sb3_adrqn.adrqn.policies import CnnLstmPolicy, MlpLstmPolicy, MultiInputLstmPolicy, RecurrentDQNPolicy

__all__ = [
    "ADRQN",
    "DDRQN",
    "DRQN",
    "CnnLstmPolicy",
    "MlpLstmPolicy",
    "MultiInputLstmPolicy",
    "RecurrentDQNPolicy",
    "paper_hyperparameters",
]
