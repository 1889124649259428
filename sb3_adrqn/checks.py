"""Checks of user input made before anything is created or written: env ids, counts, and ``--hyperparams`` names and
types against the algorithm's (and its policy's) signature. Each failure is a :class:`UsageError` whose message says
what is wrong and what to do; the CLI prints it as one line."""

import difflib
import inspect
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Union

import gymnasium as gym
import numpy as np

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm


class UsageError(ValueError):
    """A mistake in what the user asked for (a bad value, a missing file, a run folder that would be damaged)."""


#: Algorithm keywords that the CLI sets itself, with the flag that sets them.
FLAG_MANAGED = {"seed": "--seed", "device": "--device", "verbose": "--verbose", "tensorboard_log": "the run folder (tb/)"}
#: Keywords of the algorithm that are not hyperparameters.
NOT_HYPERPARAMETERS = ("self", "policy", "env", "_init_setup_model")


def check_integer(name: str, value: Any, minimum: int | None = None) -> int:
    """
    ``value`` as an ``int``: Python and numpy integers, and floats with an integral value (``1e5`` from a YAML file);
    anything else, or a value below ``minimum``, is a ``ValueError`` that names the parameter.
    """
    bound = "" if minimum is None else f" >= {minimum}"
    integral = isinstance(value, (int, np.integer)) or (
        isinstance(value, (float, np.floating)) and bool(np.isfinite(value)) and float(value).is_integer()
    )
    if isinstance(value, (bool, np.bool_)) or not integral:
        raise ValueError(f"{name} must be an integer{bound}, got {value!r}")
    if minimum is not None and int(value) < minimum:
        raise ValueError(f"{name} must be an integer{bound}, got {value!r}")
    return int(value)


def check_fraction(name: str, value: Any) -> float:
    """``value`` as a ``float`` in ``[0, 1]`` (NaN and infinities rejected), else a ``ValueError`` naming ``name``."""
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not number or not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


def check_positive_int(name: str, value: Any, minimum: int = 1) -> int:
    """:func:`check_integer` with a lower bound, as a :class:`UsageError` (a CLI value)."""
    try:
        return check_integer(name, value, minimum)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def check_probability(name: str, value: Any) -> float:
    """:func:`~sb3_adrqn.wrappers.check_probability`, as a :class:`UsageError` (a CLI value)."""
    from sb3_adrqn.wrappers import check_probability as check

    try:
        return check(name, value)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def check_env_id(env_id: str) -> None:
    """Raise a :class:`UsageError` (with close matches) if ``env_id`` is not a registered gymnasium id."""
    from sb3_adrqn.registration import register_envs

    register_envs()
    if "NoFrameskip" in env_id or env_id.startswith("ALE/"):
        try:
            import ale_py
        except ImportError:
            raise UsageError(f"{env_id} is an Atari game: install ale-py (pip install 'sb3-adrqn[atari]')") from None
        gym.register_envs(ale_py)
    if env_id.startswith(("MinAtar/", "FlickerMinAtar/")) and env_id not in gym.registry:
        raise UsageError(f"{env_id} needs MinAtar: pip install 'sb3-adrqn[minatar]'")
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise UsageError(f"unknown env id {env_id!r}{hint}")


def _json_type_matches(value: Any, annotation: Any) -> bool:
    """Whether a JSON value fits a parameter annotation (classes and callables never do)."""
    if annotation is inspect.Parameter.empty or annotation is Any:
        return True
    origin = typing.get_origin(annotation)
    if origin in (Union, types.UnionType):
        return any(_json_type_matches(value, arg) for arg in typing.get_args(annotation))
    if origin is Literal:
        return value in typing.get_args(annotation)
    if annotation is None or annotation is type(None):
        return value is None
    if origin is type or annotation is type:
        return False
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if annotation is str:
        return isinstance(value, str)
    if origin in (dict,) or annotation is dict:
        return isinstance(value, dict)
    if origin in (list, tuple) or annotation in (list, tuple):
        return isinstance(value, list | tuple)
    if origin is Callable or annotation is Callable or origin is getattr(typing, "Callable", None):
        return False
    if isinstance(annotation, type):
        return isinstance(value, annotation)
    return True  # an annotation this check does not know: leave it to the constructor


def _describe(annotation: Any) -> str:
    text = str(annotation).replace("typing.", "")
    return text.replace("<class '", "").replace("'>", "")


def _check_keys(given: dict[str, Any], signature: inspect.Signature, where: str, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Check names and JSON types of ``given`` against ``signature``; tuples for tuple-typed keywords."""
    params = {name: p for name, p in signature.parameters.items() if name not in skip and p.kind is not p.VAR_KEYWORD}
    checked = {}
    for key, value in given.items():
        if key not in params:
            close = difflib.get_close_matches(key, list(params), n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise UsageError(f"unknown {where} {key!r}{hint}")
        annotation = params[key].annotation
        if not _json_type_matches(value, annotation):
            if typing.get_origin(annotation) is type or "type[" in str(annotation) or "Callable" in str(annotation):
                raise UsageError(
                    f"{where} {key!r} takes a Python class or function ({_describe(annotation)}), which JSON cannot "
                    "give: set it from Python or in an RL Zoo YAML"
                )
            raise UsageError(f"{where} {key!r} must be {_describe(annotation)}, got {value!r}")
        if isinstance(value, list) and "tuple" in str(annotation) and "list" not in str(annotation):
            value = tuple(value)
        checked[key] = value
    return checked


def check_hyperparams(algo_class: "type[BaseAlgorithm]", hyperparams: Any) -> dict[str, Any]:
    """
    Check ``--hyperparams`` against the algorithm's keywords (names and JSON types) and ``policy_kwargs`` against the
    policy's. Keywords that a CLI flag sets (``seed``, ``device``...) are refused with the flag to use.

    :return: The hyperparameters, with JSON lists turned into tuples where a keyword takes a tuple.
    """
    if not isinstance(hyperparams, dict):
        raise UsageError(f"--hyperparams must be a JSON object such as '{{\"learning_rate\": 3e-4}}', got {hyperparams!r}")
    for key, flag in FLAG_MANAGED.items():
        if key in hyperparams:
            raise UsageError(f"{key!r} is set by {flag}, not by --hyperparams")
    checked = _check_keys(hyperparams, inspect.signature(algo_class.__init__), "hyperparameter", NOT_HYPERPARAMETERS)
    if "policy_kwargs" in checked:
        from sb3_adrqn.adrqn.policies import RecurrentDQNPolicy

        # The three policy aliases take RecurrentDQNPolicy's keywords (they only change the default extractor).
        signature = inspect.signature(RecurrentDQNPolicy.__init__)
        checked["policy_kwargs"] = _check_keys(
            checked["policy_kwargs"],
            signature,
            "policy_kwargs key",
            ("self", "observation_space", "action_space", "lr_schedule"),
        )
    return checked


#: Hyperparameters that a resumed run can change: SB3's ``load(custom_objects=...)`` replaces them before the model is
#: set up, and nothing saved (weights, replay buffer, spaces) depends on them.
RESUME_APPLICABLE = (
    "learning_rate",
    "exploration_fraction",
    "exploration_initial_eps",
    "exploration_final_eps",
    "target_update_interval",
    "gamma",
    "batch_size",
    "gradient_steps",
    "train_freq",
    "max_grad_norm",
    "tau",
    "learning_starts",
    "loss",
    "double_q",
    "n_steps",
    "priority_beta",
    "priority_eta",
    "stats_window_size",
)


def check_resume_hyperparams(hyperparams: dict[str, Any], saved: dict[str, Any]) -> dict[str, Any]:
    """
    The ``custom_objects`` for resuming with ``hyperparams``: those that a resumed run can change, or a
    :class:`UsageError` listing the keys that the checkpoint fixes (network, replay buffer, window layout) and that
    ``hyperparams`` would change. Repeating the checkpoint's own value is fine.

    :param saved: The checkpoint's saved attributes (``load_from_zip_file``'s data).
    """
    changed = []
    for key, value in hyperparams.items():
        if key in RESUME_APPLICABLE:
            continue
        if key == "policy_kwargs":
            saved_kwargs = saved.get("policy_kwargs") or {}
            changed += [f"policy_kwargs.{k}" for k, v in value.items() if k not in saved_kwargs or saved_kwargs[k] != v]
        elif key not in saved or saved[key] != value:
            changed.append(key)
    if changed:
        raise UsageError(
            f"--resume cannot change {', '.join(sorted(changed))}: the checkpoint's network and replay buffer were built "
            f"with other values (a resumed run can change {', '.join(RESUME_APPLICABLE)}); start a new run with "
            "--overwrite instead"
        )
    return {key: value for key, value in hyperparams.items() if key in RESUME_APPLICABLE}


def check_model_file(path: str | Path) -> Path:
    """The path of an existing model file (SB3 also accepts the name without ``.zip``), or a :class:`UsageError`."""
    path = Path(path)
    if path.is_file():
        return path
    with_suffix = Path(f"{path}.zip")
    if path.suffix != ".zip" and with_suffix.is_file():
        return with_suffix
    raise UsageError(f"model file {path} not found")
