from sb3_adrqn.adrqn.adrqn import ADRQN, DDRQN, DRQN, paper_hyperparameters
from sb3_adrqn.adrqn.policies import CnnLstmPolicy, MlpLstmPolicy, MultiInputLstmPolicy, RecurrentDQNPolicy

#: The algorithms by the names the CLI and the RL Zoo use.
ALGOS: dict[str, type[ADRQN]] = {"adrqn": ADRQN, "drqn": DRQN, "ddrqn": DDRQN}

__all__ = [
    "ADRQN",
    "ALGOS",
    "DDRQN",
    "DRQN",
    "CnnLstmPolicy",
    "MlpLstmPolicy",
    "MultiInputLstmPolicy",
    "RecurrentDQNPolicy",
    "paper_hyperparameters",
]
