"""
The paper's experiment protocol as functions behind the CLI, by job: the starting hyperparameters per kind of env
(:mod:`.defaults`), one resumable training run with periodic evaluation and checkpoints (:mod:`.runs`), testing a
model and sweeping the observation probability (:mod:`.evaluation`), and comparing runs (:mod:`.reports`). The env of
a run comes from :func:`sb3_adrqn.envs.make_env`, the algorithms from :data:`sb3_adrqn.adrqn.ALGOS`; both are
re-exported here, as is everything this module held before it was split.
"""

from sb3_adrqn.adrqn import ALGOS
from sb3_adrqn.envs import env_kind, make_env
from sb3_adrqn.experiments.defaults import ATARI_DEFAULTS, MINATAR_DEFAULTS, VECTOR_DEFAULTS, default_hyperparams
from sb3_adrqn.experiments.evaluation import evaluate, generalize, load_model, parse_grid, run_metadata, uses_prev_reward
from sb3_adrqn.experiments.reports import compare, complete_runs
from sb3_adrqn.experiments.runs import (
    SeededEvalCallback,
    check_algo,
    latest_checkpoint,
    run_name,
    train,
)

__all__ = [
    "ALGOS",
    "ATARI_DEFAULTS",
    "MINATAR_DEFAULTS",
    "VECTOR_DEFAULTS",
    "SeededEvalCallback",
    "check_algo",
    "compare",
    "complete_runs",
    "default_hyperparams",
    "env_kind",
    "evaluate",
    "generalize",
    "latest_checkpoint",
    "load_model",
    "make_env",
    "parse_grid",
    "run_metadata",
    "run_name",
    "train",
    "uses_prev_reward",
]
