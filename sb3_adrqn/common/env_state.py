"""
Snapshots of a VecEnv's running episodes and of the global random generators as plain JSON data (no pickle), so
that a checkpoint can resume exactly where it was saved instead of restarting its episodes.

Supported: a ``DummyVecEnv`` (optionally under ``VecTransposeImage``) whose every env layer is either

- one of the layers known to keep all of their state in plain attributes (gymnasium's ``TimeLimit``,
  ``OrderEnforcing``, ``PassiveEnvChecker``, SB3's ``Monitor``, this package's wrappers, gymnasium's classic-control
  environments), whose plain attributes (numbers, strings, arrays, lists, dicts, NumPy generators) are saved; or
- any env or wrapper with ``get_state() -> dict`` (JSON-able) and ``set_state(dict)`` methods.

Anything else (ALE, MinAtar, subprocess VecEnvs, ``VecNormalize``, ``VecFrameStack``...) raises
:class:`EnvStateUnsupported` with the reason, and the caller falls back to resetting the envs.
"""

import random
from collections.abc import Collection, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecTransposeImage

from sb3_adrqn.common.wrappers import BinaryToImage, FlickerObservation, PrevActionWrapper, VecPrevAction

#: gymnasium's own ``TimeLimit``, also when rl_zoo3 has replaced ``gymnasium.wrappers.TimeLimit`` by its subclass.
TimeLimit: type = next(cls for cls in gym.wrappers.TimeLimit.__mro__ if cls.__name__ == "TimeLimit")
#: Layers saved under the name of the class whose state they share. rl_zoo3's ``PatchedTimeLimit`` (installed on
#: import) only changes what ``step`` reports at the time limit, so a checkpoint from a process that imported rl_zoo3
#: resumes in one that did not, and the other way round.
SAME_STATE_AS = {"PatchedTimeLimit": "TimeLimit"}

#: Layers whose whole state lives in plain attributes.
PLAIN_STATE_LAYERS: tuple[type, ...] = (
    TimeLimit,
    OrderEnforcing,
    PassiveEnvChecker,
    Monitor,
    FlickerObservation,
    PrevActionWrapper,
    BinaryToImage,
)
#: Modules whose environments keep their whole state in plain attributes.
PLAIN_STATE_MODULES = ("gymnasium.envs.classic_control.",)
#: VecEnv wrappers without state of their own.
STATELESS_VEC_WRAPPERS: tuple[type, ...] = (VecTransposeImage, VecPrevAction)
#: Attributes that are configuration or references, never episode state.
_SKIP = {"env", "spec", "_cached_spec", "_saved_kwargs", "metadata", "_metadata", "results_writer"}


class EnvStateUnsupported(Exception):
    """The env (or one of its layers) cannot be saved as plain data; the message says which and why."""


class _NotPlain(Exception):
    pass


def encode(value: Any) -> Any:
    """``value`` as JSON-able data (arrays, NumPy scalars and generators, tuples tagged), or :class:`_NotPlain`."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return {"__scalar__": value.item(), "dtype": str(value.dtype)}
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise _NotPlain(f"array of dtype {value.dtype}")
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype), "shape": list(value.shape)}
    if isinstance(value, np.random.Generator):
        return {"__generator__": encode(value.bit_generator.state)}
    if isinstance(value, np.random.RandomState):
        return {"__random_state__": encode(value.get_state(legacy=False))}
    if isinstance(value, (list, tuple)):
        return {"__tuple__" if isinstance(value, tuple) else "__list__": [encode(v) for v in value]}
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {"__dict__": {k: encode(v) for k, v in value.items()}}
    raise _NotPlain(type(value).__name__)


def decode(data: Any) -> Any:
    """The inverse of :func:`encode`."""
    if not isinstance(data, dict):
        return data
    if "__scalar__" in data:
        return np.dtype(data["dtype"]).type(data["__scalar__"])
    if "__ndarray__" in data:
        return np.array(data["__ndarray__"], dtype=data["dtype"]).reshape(data["shape"])
    if "__generator__" in data:
        state = decode(data["__generator__"])
        generator = np.random.Generator(getattr(np.random, state["bit_generator"])())
        generator.bit_generator.state = state
        return generator
    if "__random_state__" in data:
        rs = np.random.RandomState()
        rs.set_state(decode(data["__random_state__"]))
        return rs
    if "__tuple__" in data:
        return tuple(decode(v) for v in data["__tuple__"])
    if "__list__" in data:
        return [decode(v) for v in data["__list__"]]
    if "__dict__" in data:
        return {k: decode(v) for k, v in data["__dict__"].items()}
    raise ValueError(f"Not an encoded value: {data}")


def layers(env: gym.Env) -> list[Any]:
    """``env`` and the layers it wraps, outermost first."""
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def _layer_class(layer: Any) -> str:
    name = type(layer).__qualname__
    return SAME_STATE_AS.get(name, name)


def _layer_state(layer: Any, drop: Collection[str] = ()) -> dict[str, Any]:
    if callable(getattr(layer, "get_state", None)) and callable(getattr(layer, "set_state", None)):
        return {"get_state": encode(layer.get_state())}
    if not (isinstance(layer, PLAIN_STATE_LAYERS) or type(layer).__module__.startswith(PLAIN_STATE_MODULES)):
        raise EnvStateUnsupported(
            f"{type(layer).__module__}.{type(layer).__name__} has no get_state()/set_state() and is not known to keep "
            "its state in plain attributes"
        )
    attributes = {}
    for name, value in vars(layer).items():
        if name in _SKIP or name in drop or isinstance(value, (gym.Env, gym.Space)):
            continue
        try:
            attributes[name] = encode(value)
        except _NotPlain as exc:
            raise EnvStateUnsupported(
                f"attribute {name!r} of {type(layer).__name__} is not plain data ({exc}); give the layer "
                "get_state()/set_state()"
            ) from None
    return {"attributes": attributes}


def base_vec_env(venv: VecEnv) -> DummyVecEnv:
    """The ``DummyVecEnv`` under ``venv``'s stateless wrappers, else :class:`EnvStateUnsupported`."""
    while isinstance(venv, VecEnvWrapper):
        if not isinstance(venv, STATELESS_VEC_WRAPPERS):
            raise EnvStateUnsupported(f"{type(venv).__name__} keeps state that is not saved")
        venv = venv.venv
    if not isinstance(venv, DummyVecEnv):
        raise EnvStateUnsupported(f"{type(venv).__name__}: only DummyVecEnv envs can be read from this process")
    return venv


def get_vec_env_state(venv: VecEnv, drop: Mapping[type, Collection[str]] | None = None) -> dict[str, Any]:
    """
    The state of every env of ``venv`` (each layer of each wrapper stack), as JSON-able data.

    :param venv: The VecEnv.
    :param drop: Plain attributes not to save, by layer class (a layer of a subclass too): what an exact resume does
        not need, such as a ``Monitor``'s per-episode lists. :func:`set_vec_env_state` leaves them as they are.
    :raises EnvStateUnsupported: if a layer cannot be saved (the message names it).
    """
    base = base_vec_env(venv)
    envs = []
    for env in base.envs:
        entries = []
        for layer in layers(env):
            dropped = [name for cls, names in (drop or {}).items() if isinstance(layer, cls) for name in names]
            entries.append({"class": _layer_class(layer), **_layer_state(layer, dropped)})
        envs.append(entries)
    return {"n_envs": base.num_envs, "envs": envs}


def set_vec_env_state(venv: VecEnv, state: dict[str, Any]) -> None:
    """
    Put ``venv`` back into the state of :func:`get_vec_env_state`. Nothing is changed when the envs do not match.

    :raises EnvStateUnsupported: if ``venv`` cannot be restored or is not built like the saved one.
    """
    base = base_vec_env(venv)
    if base.num_envs != state["n_envs"]:
        raise EnvStateUnsupported(f"the state is for {state['n_envs']} envs, this VecEnv has {base.num_envs}")
    plan = []
    for env, saved in zip(base.envs, state["envs"], strict=True):
        stack = layers(env)
        classes = [_layer_class(layer) for layer in stack]
        if classes != [s["class"] for s in saved]:
            raise EnvStateUnsupported(f"the env is built of {classes}, the saved one of {[s['class'] for s in saved]}")
        for layer, layer_state in zip(stack, saved, strict=True):
            if "get_state" in layer_state:
                plan.append((layer.set_state, decode(layer_state["get_state"])))
            else:
                plan.append((layer.__dict__.update, {k: decode(v) for k, v in layer_state["attributes"].items()}))
    for apply, value in plan:  # everything decoded first: a bad state changes nothing
        apply(value)


def get_rng_states() -> dict[str, Any]:
    """The global generators SB3 seeds (Python's ``random``, NumPy's, torch's CPU one), as JSON-able data."""
    return {
        "random": encode(random.getstate()),
        "numpy": encode(np.random.get_state(legacy=False)),
        "torch": th.get_rng_state().tolist(),
    }


def set_rng_states(state: dict[str, Any]) -> None:
    """Restore the generators saved by :func:`get_rng_states`."""
    random.setstate(decode(state["random"]))
    np.random.set_state(decode(state["numpy"]))
    th.set_rng_state(th.tensor(state["torch"], dtype=th.uint8))
