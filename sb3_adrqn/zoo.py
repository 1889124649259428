"""RL Zoo integration: register ADRQN, DRQN and DDRQN (and an Optuna sampler) into ``rl_zoo3`` and hand over to it.

    python -m sb3_adrqn.zoo train --algo adrqn --env CartPoleNoVel-v1     # the shipped rl_zoo_configs/adrqn.yml
    python -m sb3_adrqn.zoo train --algo adrqn --env CartPoleNoVel-v1 -conf my.yml   # your own config instead
    python -m sb3_adrqn.zoo enjoy --algo adrqn --env CartPoleNoVel-v1 -f logs/ --no-render
    python -m sb3_adrqn.zoo train --algo adrqn --env CartPoleNoVel-v1 \\
        --optimize --n-trials 20 --storage sqlite:///adrqn.db --study-name adrqn-cartpole

Every argument after the command is the Zoo's own (``rl_zoo3.train`` / ``rl_zoo3.enjoy``).
"""

import sys
from pathlib import Path
from typing import Any

import gymnasium as gym

from sb3_adrqn.adrqn import ALGOS
from sb3_adrqn.registration import make_cartpole_no_velocity, register_envs

#: Ids that ``rl_zoo3.import_envs`` registers unconditionally and ``sb3_adrqn`` too (with the same semantics).
ZOO_REGISTERED_IDS = ("CartPoleNoVel-v1",)


def sample_adrqn_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """
    Optuna sampler for ADRQN/DRQN/DDRQN: learning rate, buffer size, sequence length, LSTM size, exploration,
    target update interval and train frequency (plus batch size and γ), with one gradient step per ``train_freq`` steps
    (a config's own ``gradient_steps``, e.g. the phase schedule of the ``CartPoleNoVel-v1`` entry, would otherwise
    multiply the sampled frequency).

    :return: Keyword arguments for the algorithm.
    """
    gamma = 1 - trial.suggest_float("one_minus_gamma", 0.0001, 0.05, log=True)
    learning_rate = trial.suggest_float("learning_rate", 1e-5, 3e-3, log=True)
    buffer_size = trial.suggest_categorical("buffer_size", [10_000, 50_000, 100_000, 400_000])
    sequence_length = trial.suggest_categorical("sequence_length", [4, 8, 10, 16, 32])
    lstm_hidden_size = trial.suggest_categorical("lstm_hidden_size", [32, 64, 128, 256, 512])
    batch_size = trial.suggest_categorical("batch_size", [16, 32, 64])
    train_freq = trial.suggest_int("train_freq", 1, 8)
    target_update_interval = trial.suggest_int("target_update_interval", 100, 20_000, log=True)
    exploration_fraction = trial.suggest_float("exploration_fraction", 0.05, 0.5)
    exploration_final_eps = trial.suggest_float("exploration_final_eps", 0.0, 0.1)
    trial.set_user_attr("gamma", gamma)
    return dict(
        gamma=gamma,
        learning_rate=learning_rate,
        buffer_size=buffer_size,
        sequence_length=sequence_length,
        batch_size=batch_size,
        train_freq=train_freq,
        gradient_steps=1,  # one update per train_freq steps: the sampled train_freq sets the replay ratio alone
        target_update_interval=target_update_interval,
        exploration_fraction=exploration_fraction,
        exploration_final_eps=exploration_final_eps,
        policy_kwargs=dict(lstm_hidden_size=lstm_hidden_size, action_embedding_dim=min(lstm_hidden_size, 512)),
    )


def import_zoo_envs() -> None:
    """
    Import ``rl_zoo3.import_envs`` (which ``rl_zoo3.train`` and ``rl_zoo3.enjoy`` import) without gymnasium's
    "Overriding environment CartPoleNoVel-v1 already in registry" warning: the Zoo registers ``CartPoleNoVel-v1``
    unconditionally, after ``import sb3_adrqn`` registered it. Ours is dropped first when it is still ours; the Zoo's
    has the same semantics (CartPole-v1 with ``MaskVelocityWrapper``, the 500-step limit of CartPole-v1).
    """
    if "rl_zoo3.import_envs" in sys.modules:
        return
    for env_id in ZOO_REGISTERED_IDS:
        spec = gym.registry.get(env_id)
        if spec is not None and spec.entry_point is make_cartpole_no_velocity:
            del gym.registry[env_id]
    import rl_zoo3.import_envs  # noqa: F401

    register_envs()  # puts back whatever the Zoo did not register


def register_with_zoo() -> None:
    """Add the algorithms and their hyperparameter sampler to the Zoo's tables (idempotent)."""
    try:
        from rl_zoo3 import hyperparams_opt, utils
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("The RL Zoo integration needs rl_zoo3: pip install 'sb3-adrqn[zoo]'") from exc
    import_zoo_envs()
    utils.ALGOS.update(ALGOS)
    for name in ALGOS:
        hyperparams_opt.HYPERPARAMS_SAMPLER[name] = sample_adrqn_params


USAGE = "usage: python -m sb3_adrqn.zoo {train,enjoy} [rl_zoo3 arguments...]"


def config_dir() -> Path:
    """
    The folder of the shipped RL Zoo configs (``adrqn.yml``, ``drqn.yml``, ``ddrqn.yml``): ``sb3_adrqn/rl_zoo_configs``
    in an installed package, the repository's top-level ``rl_zoo_configs/`` (where they are edited) in a checkout.
    """
    here = Path(__file__).resolve().parent
    for folder in (here / "rl_zoo_configs", here.parent / "rl_zoo_configs"):
        if (folder / "adrqn.yml").is_file():
            return folder
    raise FileNotFoundError("the RL Zoo configs of sb3_adrqn are missing from this installation (rl_zoo_configs/*.yml)")


def default_config_args(args: list[str]) -> list[str]:
    """``train`` arguments with ``-conf <shipped config of --algo>`` added when neither ``-conf`` nor ``--conf-file``
    is given and ``--algo`` is one of this package's (an explicit ``-conf`` always wins)."""
    if any(a in ("-conf", "--conf-file") or a.startswith("--conf-file=") for a in args):
        return args
    algo = None
    for i, arg in enumerate(args):
        if arg == "--algo" and i + 1 < len(args):
            algo = args[i + 1]
        elif arg.startswith("--algo="):
            algo = arg.split("=", 1)[1]
    if algo not in ALGOS:
        return args
    return [*args, "-conf", str(config_dir() / f"{algo}.yml")]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("train", "enjoy"):
        print(USAGE, file=sys.stderr)
        return 2
    register_with_zoo()
    command, rest = argv[0], argv[1:]
    if command == "train":
        rest = default_config_args(rest)
    original = sys.argv
    sys.argv = [f"{original[0]} {command}", *rest]  # rl_zoo3 parses sys.argv
    try:
        if command == "train":
            from rl_zoo3.train import train

            train()
        else:
            from rl_zoo3.enjoy import enjoy

            enjoy()
    finally:
        sys.argv = original
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
