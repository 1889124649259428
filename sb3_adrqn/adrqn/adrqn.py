"""ADRQN: Action-specific Deep Recurrent Q-Network (Zhu, Li, Poupart, Miao 2017), with DRQN and DDRQN."""

import inspect
import io
import json
import os
import pickle
import warnings
import zipfile
from collections.abc import Callable, Iterable, Iterator
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback, EventCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import json_to_data, open_path
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, Schedule, TrainFreq
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.patch_gym import _patch_env
from stable_baselines3.dqn import DQN
from torch.nn import functional as F

from sb3_adrqn.adrqn import resume
from sb3_adrqn.adrqn.policies import (
    CnnLstmPolicy,
    MlpLstmPolicy,
    MultiInputLstmPolicy,
    RecurrentDQNPolicy,
    RecurrentQNetwork,
    default_layer_norm,
    default_network_sizes,
    network_sizes_of_older_files,
)
from sb3_adrqn.checks import check_fraction, check_integer
from sb3_adrqn.common import buffer_file
from sb3_adrqn.common.atomic import atomic_write
from sb3_adrqn.common.buffers import (
    PrioritizedSequenceReplayBuffer,
    RecurrentSequenceReplayBuffer,
    check_auto_start,
    check_episode_start_draw,
    check_episode_start_fraction,
    check_episode_start_head_scale,
    check_episode_start_length,
    check_episode_start_weight,
    check_episode_start_weight_scale,
    upgrade_saved_attributes,
)
from sb3_adrqn.common.interrupts import deferred_sigint, handling_sigint
from sb3_adrqn.common.torch_layers import has_previous_action
from sb3_adrqn.common.type_aliases import RNNStates, SequenceBatch
from sb3_adrqn.common.wrappers import PREV_ACTION_KEY, PREV_REWARD_KEY, PrevActionWrapper, VecPrevAction, check_noop_action

SelfADRQN = TypeVar("SelfADRQN", bound="ADRQN")


def huber_loss(current_q: th.Tensor, target_q: th.Tensor) -> th.Tensor:
    """The per-step Huber (smooth L1) TD loss, SB3's DQN loss."""
    return F.smooth_l1_loss(current_q, target_q, reduction="none")


def squared_loss(current_q: th.Tensor, target_q: th.Tensor) -> th.Tensor:
    """The per-step squared TD error, the paper's loss."""
    return F.mse_loss(current_q, target_q, reduction="none")


#: The TD losses by the name ``loss`` takes, each per step (``[B, L]``: masked and weighted in ``train``).
TD_LOSSES: dict[str, Callable[[th.Tensor, th.Tensor], th.Tensor]] = {"huber": huber_loss, "mse": squared_loss}
LOSSES = tuple(TD_LOSSES)


def paper_hyperparameters(total_timesteps: int) -> dict[str, Any]:
    """
    The ADRQN paper's training settings (Section 4.1 and the original ``recurrent_solver.prototxt``), as keyword
    arguments for :class:`ADRQN`: 400k replay, ε from 1 to 0.1 over 1M steps, target network cloned every 10k
    steps, γ = 0.99, windows of 10 steps, learning once the replay memory is full, AdaDelta (lr 0.1, ρ 0.95),
    gradient clipping at 10, an update every step, a hard target copy, one-step targets from the max of the target
    net, and the paper's 512-unit LSTM and 512-unit action embedding. Every setting in which the class defaults differ
    (they serve small vector POMDPs) is set here.

    :param total_timesteps: The training budget, used to express "1M exploration steps" as SB3's
        ``exploration_fraction``.
    :return: Keyword arguments (merge your ``policy_kwargs`` into ``policy_kwargs`` of the result).
    """
    return dict(
        buffer_size=400_000,
        learning_starts=400_000,
        batch_size=32,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=10_000,
        exploration_initial_eps=1.0,
        exploration_final_eps=0.1,
        exploration_fraction=min(1.0, 1_000_000 / total_timesteps),
        learning_rate=0.1,
        max_grad_norm=10.0,
        sequence_length=10,
        loss="mse",
        tau=1.0,
        double_q=False,
        value_rescaling=False,
        n_steps=1,
        burn_in=0,
        stored_state=False,
        prioritized=False,
        average_tau=0.0,
        policy_kwargs=dict(
            optimizer_class=th.optim.Adadelta,
            optimizer_kwargs=dict(rho=0.95),
            lstm_hidden_size=512,
            action_embedding_dim=512,
            layer_norm=False,
        ),
    )


def _default_extractor_class(policy_class: type[BasePolicy]) -> type | None:
    """The ``features_extractor_class`` that ``policy_class`` uses when none is given (``None`` if it takes none)."""
    parameter = inspect.signature(policy_class).parameters.get("features_extractor_class")
    return None if parameter is None or parameter.default is inspect.Parameter.empty else parameter.default


#: Attributes whose class default changed after models were saved without them: loading a file that lacks one gives
#: it the value it behaved with (0.3.0 made ``average_tau=0.0005``, ``stored_state=True``, ``n_steps=3`` and
#: ``prioritized=True`` the defaults; a file without them keeps no average, zero-state windows, one-step targets and
#: uniform replay).
LEGACY_DEFAULTS: dict[str, Any] = {"average_tau": 0.0, "stored_state": False, "n_steps": 1, "prioritized": False}


class ADRQN(DQN):
    """
    Action-specific Deep Recurrent Q-Network (ADRQN).

    The previous action (one-hot, embedded by a dense layer) is concatenated with the observation features; an LSTM
    integrates the sequence of ``(a_{t-1}, o_t)`` pairs; a linear head gives the Q-values. Training uses "random
    updates": windows of ``sequence_length`` consecutive steps from one episode, unrolled from a zero hidden state
    (the paper's; by default from the acting-time state stored with the window's first step, R2D2's stored state),
    with a masked TD loss on every step. During collection the LSTM state is carried per env, advanced on every
    step (ε-random and warm-up steps included) and reset at each env's episode start.

    Paper: https://arxiv.org/abs/1704.07978. The defaults serve small vector POMDPs (flickering CartPole-sized tasks on
    a CPU: Adam 1e-3, a 50k buffer, learning after 1k steps, updates in phases of 128 gradient steps on 64 windows
    every 256 steps against a target copied once per phase, windows drawn by prioritised replay and started from the
    stored acting-time state, ε to
    0.02 over 20% of training, greedy actions from a Polyak average of the weights, a 64-unit LSTM and a 16-unit
    action embedding for vector observations, and for DDRQN layer normalisation before the Q head; see docs/adrqn.md,
    "Parameters"); the paper's own settings are :func:`paper_hyperparameters`.

    :param policy: The policy model to use (``MlpLstmPolicy``, ``CnnLstmPolicy``, ``MultiInputLstmPolicy``)
    :param env: The environment to learn from (if registered in Gym, can be str). Action-using variants need the
        previous action in the observation: wrap the env with :class:`~sb3_adrqn.wrappers.PrevActionWrapper`. An env
        given by its id is made here and wrapped so (``ADRQN("MlpLstmPolicy", "FlickerCartPole-v1")``); an env object
        without the previous action is refused with a ``ValueError`` that names the wrapper.
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: Size of the replay buffer, in transitions (400k in the paper, 50k by default); each env's share
        must hold a training window and its next observation: ``buffer_size // n_envs >= burn_in + sequence_length + 1``
    :param learning_starts: How many steps of the model to collect transitions for before learning starts
    :param batch_size: Number of windows per gradient update (64 by default; 32 in the paper)
    :param tau: The soft update coefficient ("Polyak update", between 0 and 1), default 1 for a hard update
    :param gamma: The discount factor
    :param train_freq: Update the model every ``train_freq`` steps (256 by default: updates come in phases, as in the
        RL Zoo's tuned DQN CartPole entries; 1 in the paper). Alternatively pass a tuple of frequency and unit like
        ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (``-1``: as many as env steps; 128 by
        default, half an update per env step)
    :param replay_buffer_class: Replay buffer class (a :class:`RecurrentSequenceReplayBuffer` subclass);
        ``None`` selects ``PrioritizedSequenceReplayBuffer`` (``RecurrentSequenceReplayBuffer`` with
        ``prioritized=False``). A uniform class needs ``prioritized=False``, a prioritised one ``prioritized=True``.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation, e.g.
        ``dict(episode_start_fraction=0.5)``: half of each batch from windows that begin at an episode's first step
        (:class:`~sb3_adrqn.common.buffers.RecurrentSequenceReplayBuffer`; with a ``sequence_length`` as long as the
        episodes, whole episodes, for cues older than any window from a random start); with prioritised replay,
        ``episode_start_weight="mean"`` weighs those windows as the batch's prioritised ones on average instead of 1
        and ``episode_start_weight_scale`` multiplies their weight, ``episode_start_head_scale`` only that of their
        first ``sequence_length`` steps when they are longer
        (:class:`~sb3_adrqn.common.buffers.PrioritizedSequenceReplayBuffer`). A buffer loaded with
        ``load_replay_buffer`` samples as the loading model's ``replay_buffer_kwargs`` say.
    :param optimize_memory_usage: Accepted for SB3 compatibility and a no-op: the replay buffer always stores each
        observation once (the memory of SB3's optimized buffer), so the model keeps ``optimize_memory_usage=False``.
    :param sequence_length: Number ``L`` of trained steps per window (10 in the paper); the buffer adds the
        ``burn_in`` steps before them and the next observation of the last one
    :param target_update_interval: Update the target network every ``target_update_interval`` environment steps
        (256 by default: once per phase of updates, before it; the paper copies it every 10k steps).
    :param exploration_fraction: Fraction of the entire training period over which the exploration rate is reduced
    :param exploration_initial_eps: Initial value of random action probability
    :param exploration_final_eps: Final value of random action probability
    :param max_grad_norm: The maximum value for the gradient clipping
    :param loss: TD loss, ``"huber"`` (SB3's DQN default) or ``"mse"`` (the paper's squared TD error)
    :param burn_in: R2D2's burn-in: the buffer samples windows of ``burn_in + sequence_length`` steps and the first
        ``burn_in`` only warm up the LSTM state (no gradient, no loss). The trained steps start anywhere, the first
        steps of an episode included: burn-in steps before the episode start are skipped (the state starts from zero
        there). 0 (default) is the paper's zero-state start.
    :param n_steps: n-step returns computed inside each window: ``Σ_k γ^k r_{t+k}`` over up to ``n_steps`` real steps
        of the window (fewer at its end), then ``γ^m`` times the target value unless the episode terminated. 3 by
        default: on top of the stored state it lifted flickering CartPole from 413.9 to 456.2 and CartPoleNoVel from
        441.6 to 495.7 over 5 seeds (docs/results.md, "3-step returns"). 1 is the paper's one-step target
        (:func:`paper_hyperparameters`).
    :param stored_state: R2D2's stored state: keep the acting-time LSTM state of every step in the buffer and start
        each training window from it instead of zeros (R2D2 adds a ``burn_in``). On by default: on flickering CartPole
        it lifted the final score from 188.2 to 413.9 over 5 seeds (CartPoleNoVel: 446.1 and 441.6), at no extra
        computation (docs/results.md, "Stored state"); costs ``2 × n_layers × hidden`` floats per transition (512
        bytes with the 64-unit vector LSTM). Off: the paper's zero-state windows (:func:`paper_hyperparameters`).
    :param double_q: Double Q-learning (van Hasselt et al. 2016): the online net chooses the next action and the target
        net values it. Off by default (the paper uses the max of the target net; on top of the 0.3.0 defaults it
        lifted flickering CartPole and lowered CartPoleNoVel, docs/results.md).
    :param value_rescaling: R2D2's invertible value rescaling ``h(x) = sign(x)(sqrt(|x| + 1) - 1) + 1e-3 x``: the network
        learns ``h(Q)`` and the targets are ``h(Σ γ^k r + γ^m h⁻¹(Q⁻))``, so that returns of a few hundred fit the
        output range of a small LSTM head. On by default (it measured best on the small POMDPs, docs/adrqn.md);
        ``paper_hyperparameters`` turns it off (the paper learns ``Q`` itself).
    :param prioritized: Prioritised sequence replay (R2D2): windows are sampled in proportion to
        ``priority^priority_alpha`` (a :class:`~sb3_adrqn.common.buffers.PrioritizedSequenceReplayBuffer`), the loss
        is weighted by importance-sampling weights and each sampled window's priority becomes
        ``η·max|δ| + (1−η)·mean|δ|`` of its TD errors after the update. On by default (on the small POMDPs it removed
        most of the late pole falls on flickering CartPole and steadied flickering Acrobot, docs/results.md); off:
        uniform windows, the paper's (``paper_hyperparameters``).
    :param priority_alpha: Priority exponent ``α`` of prioritised replay (0.6 as in PER; R2D2 uses 0.9).
    :param priority_beta: Initial importance-sampling exponent ``β``, annealed linearly to 1 over training.
    :param priority_eta: ``η`` of the window priority (0.9 as in R2D2).
    :param average_tau: Weight averaging for the greedy policy (Nikishin et al. 2018, "Improving Stability in Deep
        Reinforcement Learning with Weight Averaging"): the policy keeps a Polyak average of the online network,
        ``average ← (1 − τ) average + τ online`` after every env step once learning has started (a copy of it before),
        and greedy actions (``predict(deterministic=True)``, ``evaluate_policy``) come from the average. Exploration
        in training still acts with the online network, so the training run is the same with or without it.
        0.0005 by default (a window of about 2000 steps); 0: no average, greedy actions from the online network, as
        in SB3's ``DQN`` (and in :func:`paper_hyperparameters`).
    :param munchausen: Munchausen Q-learning (Vieillard, Pietquin, Geist 2020, "Munchausen Reinforcement Learning"):
        soft targets ``r_t + α τ clip(log π(a_t|h_t), -1, 0) + γ Σ_a π(a|h_{t+1}) (Q⁻(h_{t+1}, a) - τ log π(a|h_{t+1}))``
        with ``π = softmax(Q⁻ / τ)`` of the target net (values taken before the value rescaling). The log-policy bonus
        is an implicit KL penalty between successive policies, so the greedy policy changes slowly. Off by default.
        Not combinable with ``double_q``.
    :param munchausen_alpha: ``α``, the weight of the log-policy bonus (0.9 in the paper).
    :param entropy_tau: ``τ``, the entropy temperature of the soft targets (0.03 in the paper), in reward units.
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: The log location for tensorboard (if None, no logging)
    :param policy_kwargs: Additional arguments to be passed to the policy on creation (e.g. ``lstm_hidden_size``,
        ``action_embedding_dim``, ``action_input``, ``layer_norm``, ``normalize_observations``). Without ``layer_norm``
        the model sets it: on for DDRQN's network with vector observations, off otherwise
        (:func:`~sb3_adrqn.adrqn.policies.default_layer_norm`). With ``normalize_observations=True`` the model updates
        the policy's running observation statistics once per stored step
        (:class:`~sb3_adrqn.common.normalization.RunningObservationNormalizer`).
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run. ``"auto"`` uses the GPU if possible.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpLstmPolicy": MlpLstmPolicy,
        "CnnLstmPolicy": CnnLstmPolicy,
        "MultiInputLstmPolicy": MultiInputLstmPolicy,
    }
    # DQN declares a DQNPolicy and QNetworks; ADRQN's policies are RecurrentDQNPolicy (not a DQNPolicy subclass).
    policy: RecurrentDQNPolicy  # type: ignore[assignment]
    q_net: RecurrentQNetwork  # type: ignore[assignment]
    q_net_target: RecurrentQNetwork  # type: ignore[assignment]
    replay_buffer: RecurrentSequenceReplayBuffer
    #: The ``action_input`` of the policy this class trains (subclasses DRQN and DDRQN fix it).
    default_action_input: ClassVar[str] = "coupled"

    def __init__(
        self,
        policy: str | type[RecurrentDQNPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 50_000,
        learning_starts: int = 1_000,
        batch_size: int = 64,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 256,
        gradient_steps: int = 128,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        sequence_length: int = 10,
        target_update_interval: int = 256,
        exploration_fraction: float = 0.2,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.02,
        max_grad_norm: float = 10,
        loss: Literal["huber", "mse"] = "huber",
        double_q: bool = False,
        value_rescaling: bool = True,
        burn_in: int = 0,
        n_steps: int = 3,
        stored_state: bool = True,
        prioritized: bool = True,
        priority_alpha: float = 0.6,
        priority_beta: float = 0.4,
        priority_eta: float = 0.9,
        average_tau: float = 0.0005,
        munchausen: bool = False,
        munchausen_alpha: float = 0.9,
        entropy_tau: float = 0.03,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if env is not None:
            env = maybe_make_env(env, verbose)
            if not isinstance(env.action_space, spaces.Discrete):
                raise ValueError(f"{type(self).__name__} only supports Discrete action spaces, got {env.action_space}")
            wanted = (policy_kwargs or {}).get("action_input", self.default_action_input)
            lacks = wanted != "none" and not has_previous_action(env.observation_space)
            if lacks:
                # Add the previous action this variant feeds. A user's copy of the env (or a plain one made from the
                # same id) still works with predict and evaluate_policy: the state then carries the previous action.
                env = _add_previous_action(env, (policy_kwargs or {}).get("noop_action"))
        if loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
        buffer_size = check_integer("buffer_size", buffer_size, 1)
        learning_starts = check_integer("learning_starts", learning_starts, 0)
        batch_size = check_integer("batch_size", batch_size, 1)
        gradient_steps = check_integer("gradient_steps", gradient_steps)  # -1: as many as env steps (SB3)
        sequence_length = check_integer("sequence_length", sequence_length, 1)
        burn_in = check_integer("burn_in", burn_in, 0)
        n_steps = check_integer("n_steps", n_steps, 1)
        target_update_interval = check_integer("target_update_interval", target_update_interval, 1)
        gamma, tau = check_fraction("gamma", gamma), check_fraction("tau", tau)
        exploration_fraction = check_fraction("exploration_fraction", exploration_fraction)
        exploration_initial_eps = check_fraction("exploration_initial_eps", exploration_initial_eps)
        exploration_final_eps = check_fraction("exploration_final_eps", exploration_final_eps)
        average_tau = check_fraction("average_tau", average_tau)
        munchausen_alpha = check_fraction("munchausen_alpha", munchausen_alpha)
        if not (np.isfinite(entropy_tau) and entropy_tau > 0):
            raise ValueError(f"entropy_tau must be a finite number > 0, got {entropy_tau!r}")
        if munchausen and double_q:
            raise ValueError("munchausen=True and double_q=True do not combine: Munchausen targets are soft (no argmax)")
        if not callable(learning_rate):  # 0 is allowed: frozen weights (the loss is still computed and logged)
            if (
                isinstance(learning_rate, bool)
                or not isinstance(learning_rate, (int, float, np.integer, np.floating))
                or not (np.isfinite(learning_rate) and learning_rate >= 0)
            ):
                raise ValueError(f"learning_rate must be a finite number >= 0 or a schedule, got {learning_rate!r}")
            learning_rate = float(learning_rate)
        if not isinstance(optimize_memory_usage, (bool, np.bool_)):
            raise ValueError(f"optimize_memory_usage must be a bool, got {optimize_memory_usage!r}")
        if not priority_alpha >= 0:
            raise ValueError(f"priority_alpha must be >= 0, got {priority_alpha}")
        for name, value in (("priority_beta", priority_beta), ("priority_eta", priority_eta)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        policy_kwargs = dict(policy_kwargs or {})
        action_input = policy_kwargs.setdefault("action_input", self.default_action_input)
        if type(self) is not ADRQN and action_input != self.default_action_input:
            raise ValueError(
                f"{type(self).__name__} uses action_input={self.default_action_input!r}; got {action_input!r}. "
                "Use ADRQN with policy_kwargs=dict(action_input=...) to pick another variant."
            )
        super().__init__(
            policy,  # type: ignore[arg-type]  # DQN's policy argument is typed as a DQNPolicy
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            target_update_interval=target_update_interval,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if getattr(self, "observation_space", None) is not None:
            # Resolved here, into the policy_kwargs the model saves, not in the policy: a file saved before DDRQN's
            # layer-norm default has no such key and loads with the policy's own default (off), and one saved before
            # the sizes were written here gets the sizes of its time (_setup_model), as it was trained.
            extractor = self._features_extractor_class()
            if "layer_norm" not in self.policy_kwargs:
                self.policy_kwargs["layer_norm"] = default_layer_norm(self.observation_space, extractor, action_input)
            self._resolve_network_sizes(default_network_sizes(self.observation_space, extractor))
        self.sequence_length = int(sequence_length)
        self.loss = loss
        self.double_q = bool(double_q)
        self.value_rescaling = bool(value_rescaling)
        self.burn_in = int(burn_in)
        self.n_steps = int(n_steps)
        self.stored_state = bool(stored_state)
        self.prioritized = bool(prioritized)
        self.priority_alpha = float(priority_alpha)
        self.priority_beta = float(priority_beta)
        self.priority_eta = float(priority_eta)
        self.average_tau = float(average_tau)
        self.munchausen = bool(munchausen)
        self.munchausen_alpha = float(munchausen_alpha)
        self.entropy_tau = float(entropy_tau)
        self._acting_state_in: RNNStates | None = None
        self._last_lstm_states: RNNStates | None = None
        self._warned_small_buffer = False
        self._logged_waiting = False  # train() waits for a buffer that is still too small (logged once)
        #: Saved with the model: the running episodes, random generators and collection state (plain JSON data),
        #: so that ``learn(reset_num_timesteps=False)`` after ``load`` continues exactly where the save was made.
        self._resume_state: dict[str, Any] | None = None
        self._steps = resume.StepBookkeeping()  # the step in flight and the rollout a resume finishes (not saved)
        if _init_setup_model:
            self._setup_model()

    def _features_extractor_class(self) -> type | None:
        """The extractor class the policy gets: the one in ``policy_kwargs``, else the policy class's default."""
        return self.policy_kwargs.get("features_extractor_class", _default_extractor_class(self.policy_class))

    def _resolve_network_sizes(self, sizes: dict[str, int]) -> None:
        """Write ``sizes`` into ``policy_kwargs`` where they leave ``lstm_hidden_size``/``action_embedding_dim`` out."""
        self.policy_kwargs.update({key: value for key, value in sizes.items() if self.policy_kwargs.get(key) is None})

    def _setup_model(self) -> None:
        # A new model has its sizes from __init__; a file saved before they were written there gets the rule of its
        # time (flattened images had the image sizes then).
        self._resolve_network_sizes(network_sizes_of_older_files(self.observation_space, self._features_extractor_class()))
        if self.replay_buffer_class is None:
            self.replay_buffer_class = PrioritizedSequenceReplayBuffer if self.prioritized else RecurrentSequenceReplayBuffer
        if not issubclass(self.replay_buffer_class, RecurrentSequenceReplayBuffer):
            raise ValueError(
                f"{type(self).__name__} trains on sequences and needs a RecurrentSequenceReplayBuffer, "
                f"got {self.replay_buffer_class.__name__}"
            )
        if issubclass(self.replay_buffer_class, PrioritizedSequenceReplayBuffer) != self.prioritized:
            raise ValueError(
                f"replay_buffer_class={self.replay_buffer_class.__name__} contradicts prioritized={self.prioritized}: "
                "prioritised replay needs a PrioritizedSequenceReplayBuffer and prioritized=True together "
                + (
                    "(prioritised replay is on by default: give prioritized=False with a uniform buffer class)"
                    if self.prioritized
                    else "(pass prioritized=True, or leave replay_buffer_class out for uniform replay)"
                )
            )
        for key in ("episode_start_weight", "episode_start_weight_scale", "episode_start_head_scale"):
            if key in self.replay_buffer_kwargs and not self.prioritized:
                raise ValueError(
                    f"replay_buffer_kwargs[{key!r}] weighs the episode-start windows against prioritised ones: it "
                    "needs prioritized=True (with uniform replay every window weighs 1)"
                )
        if self.prioritized:
            if self.replay_buffer_kwargs.get("alpha", self.priority_alpha) != self.priority_alpha:
                raise ValueError("replay_buffer_kwargs['alpha'] contradicts priority_alpha")
            self.replay_buffer_kwargs = {**self.replay_buffer_kwargs, "alpha": self.priority_alpha}
        # The buffer owns the window (burn-in, trained steps, next observation): it gets the model's settings.
        kwargs = dict(self.replay_buffer_kwargs)
        if "store_lstm_states" in kwargs:  # saved by an earlier version, whose buffer's window counted the burn-in
            upgrade_saved_attributes(kwargs, self.burn_in)
        for name, value in (
            ("sequence_length", self.sequence_length),
            ("stored_state", self.stored_state),
            ("burn_in", self.burn_in),
        ):
            if kwargs.get(name, value) != value:
                raise ValueError(f"replay_buffer_kwargs[{name!r}]={kwargs[name]!r} contradicts {name}={value!r}")
            kwargs[name] = value
        self.replay_buffer_kwargs = kwargs
        # SB3's OffPolicyAlgorithm knows ``n_steps`` too (for its NStepReplayBuffer) and would warn that it is ignored
        # with our buffer: our n-step returns are computed inside the windows (n_step_targets). SB3 reads it in its
        # _setup_model only, so it sees 1 there; the attribute is ours again right after.
        n_steps, self.n_steps = self.n_steps, 1
        try:
            given = self.policy_kwargs.get("weight_average")
            if given is not None and bool(given) != (self.average_tau > 0):
                raise ValueError(
                    f"policy_kwargs['weight_average']={given!r} contradicts average_tau={self.average_tau}: the weight "
                    "average is kept and moved when average_tau > 0 (leave weight_average out of policy_kwargs)"
                )
            if self.average_tau > 0:  # the policy keeps the average (saved with it), as SB3 hands use_sde to SAC's
                self.policy_kwargs = {**self.policy_kwargs, "weight_average": True}
            noop, given = self._env_noop_action(), self.policy_kwargs.get("noop_action")
            if noop is not None and given is not None and int(given) != noop:
                raise ValueError(
                    f"policy_kwargs['noop_action']={given!r} contradicts the env, whose previous action at episode "
                    f"starts is {noop} (its PrevActionWrapper's noop_action): leave noop_action out of policy_kwargs"
                )
            if (
                noop is not None
                and given is None
                and noop != check_noop_action(None, cast(spaces.Discrete, self.action_space))
            ):
                # The env starts episodes with another previous action than the policy's default: predict on
                # observations without it must give the same (saved in policy_kwargs, so load keeps it).
                self.policy_kwargs = {**self.policy_kwargs, "noop_action": noop}
            super()._setup_model()
        finally:
            self.n_steps = n_steps
        # The parts of the update that the options pick, chosen once (train() reads like the paper's update).
        self._td_loss = TD_LOSSES[self.loss]
        self._next_value = double_q_value if self.double_q else max_value
        self._rescale, self._unrescale = (value_rescale, inverse_value_rescale) if self.value_rescaling else (_same, _same)
        self._window_priorities = partial(host_priorities, eta=self.priority_eta) if self.prioritized else _no_priorities

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """
        SB3's ``set_env``; an env without the previous action that this model is fed gets it (``PrevActionWrapper``
        or :class:`~sb3_adrqn.common.wrappers.VecPrevAction` around it, from the policy's ``noop_action``), as the
        constructor and ``load`` add it.
        """
        if has_previous_action(self.observation_space) and not has_previous_action(env.observation_space):
            env = _add_previous_action(env, self.policy.noop_action)
        super().set_env(env, force_reset)

    def _env_noop_action(self) -> int | None:
        """
        The previous action the env reports at episode starts: the ``noop_action`` of its :class:`VecPrevAction`, or
        of the ``PrevActionWrapper`` of its envs (``None`` without an env or either wrapper).

        :raises ValueError: if the envs' wrappers disagree.
        """
        venv = self.env
        while isinstance(venv, VecEnvWrapper):  # SB3's get_attr reads the envs only, never a VecEnv wrapper
            if isinstance(venv, VecPrevAction):
                return venv.noop_action
            venv = venv.venv
        if self.env is None or not all(self.env.env_is_wrapped(PrevActionWrapper)):
            return None
        values = {int(value) for value in self.env.get_attr("noop_action")}
        if len(values) > 1:
            raise ValueError(
                f"The envs' PrevActionWrappers start episodes with different previous actions ({sorted(values)}): "
                "give them one noop_action"
            )
        return values.pop()

    # -- acting --------------------------------------------------------------------------------------------------
    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, RNNStates]:
        """
        ε-greedy action and the next LSTM state. Unlike SB3's ``DQN.predict``, the state advances on random actions
        too (the network sees every ``(a_{t-1}, o_t)`` pair), and the ε coin is drawn per env.

        :param observation: The input observation (with or without the env dimension).
        :param state: ``(h, c)``, each shaped ``(n_layers, n_envs, hidden)``, or ``None`` for a zero state. For
            observations without the previous action that the model is fed (from an env without
            ``PrevActionWrapper``), the state is ``(h, c, previous actions)`` as the last call returned it.
        :param episode_start: ``[n_envs]``, True where an episode starts (the state is reset there).
        :param deterministic: Greedy actions (no exploration).
        :return: The actions and the next state (with the actions taken as its third element for observations
            without the previous action).
        """
        actions, state = self.policy.predict(observation, state, episode_start, deterministic)
        if not deterministic and self.exploration_rate > 0:
            flat = np.array(actions, copy=True).reshape(-1)
            explore = np.random.rand(flat.shape[0]) < self.exploration_rate
            space = self.action_space
            assert isinstance(space, spaces.Discrete)
            start = int(space.start)
            flat[explore] = np.random.randint(start, start + int(space.n), size=int(explore.sum()))
            actions = flat.reshape(np.shape(actions))
            if len(state) == 3:  # the previous action the state carries is the one taken
                state = cast(RNNStates, (state[0], state[1], flat.copy()))
        return actions, state

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        # The state advances on every step, warm-up steps included, so that it matches the stored history.
        # The next state is kept until the step is stored (with _last_obs): a step cut by an interrupt leaves it as it was.
        resume.begin_step(self)
        if self.stored_state and self._last_lstm_states is not None:
            keep = (1.0 - np.asarray(self._last_episode_starts, dtype=np.float32))[None, :, None]
            self._acting_state_in = (self._last_lstm_states[0] * keep, self._last_lstm_states[1] * keep)
        assert self._last_obs is not None, "self._last_obs was not set"  # as SB3's _sample_action asserts
        actions, next_states = self.predict(
            self._last_obs,
            state=self._last_lstm_states,
            episode_start=self._last_episode_starts,
            deterministic=False,
        )
        if self.num_timesteps < learning_starts:
            actions = np.array([self.action_space.sample() for _ in range(n_envs)])
        resume.action_chosen(self, next_states)
        return actions, actions

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if self.stored_state and self._acting_state_in is not None:
            self.replay_buffer.set_acting_states(self._acting_state_in)

        def rest_of_step() -> None:
            # The observation statistics (policy_kwargs normalize_observations) take each stored step once:
            # VecNormalize's update on the observations the env returns (after a reset where an episode ended).
            self.policy.update_observation_statistics(new_obs)
            super(ADRQN, self)._update_info_buffer(infos, dones)

        # SB3 stores, then sets _last_obs; with the episode starts, LSTM state, observation statistics and info buffer
        # as one section.
        resume.store_transition(
            self,
            lambda: super(ADRQN, self)._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos),
            rest_of_step,
            new_obs,
            dones,
        )

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        if not resume.info_buffer_deferred(self):  # in a step, _store_transition does it
            super()._update_info_buffer(infos, dones)

    def _on_step(self) -> None:
        with deferred_sigint():  # the target network is never left half-copied
            super()._on_step()
            if self.average_tau > 0:
                self._update_average()
            resume.on_step_done(self)

    def _update_average(self) -> None:
        """
        Queue this vector step's move of the greedy policy's weight average (``average_tau`` per env step, so
        ``1 - (1 - τ)^n_envs`` per call); until ``learning_starts``, a copy of the online network. The policy applies
        the queued moves at once before greedy actions and before :meth:`train` changes the online network.
        """
        keep = 0.0 if self.num_timesteps <= self.learning_starts else (1.0 - self.average_tau) ** self.n_envs
        self.policy.queue_average(keep)

    def _store_step_early(self) -> None:
        """Store the step in flight first when a callback saves in its middle (:func:`.resume.store_step_early`)."""
        resume.store_step_early(self)

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        self._add_previous_action_to_eval_envs(callback)
        wrapper = resume.TrackStepLocals(super()._init_callback(callback, progress_bar))
        wrapper.init_callback(self)
        return wrapper

    def _add_previous_action_to_eval_envs(self, callback: MaybeCallback) -> None:
        """
        Give the eval env of each ``EvalCallback`` in ``callback`` (nested ones included) the previous action, as the
        constructor gave it to this model's env (:class:`VecPrevAction` with the same no-op action), when the model
        added it there and the eval env lacks it. Evaluation then sees the training env's observations and layers, and
        SB3's check that both envs are of one type no longer warns about the wrapper ADRQN added itself. An eval env
        that cannot take the wrapper (a ``VecNormalize`` inside) is left as it is: ``predict`` carries the previous
        action in the state then.
        """
        if not isinstance(self.env, VecPrevAction):
            return
        for found in _callbacks(callback):
            if isinstance(found, EvalCallback) and not has_previous_action(found.eval_env.observation_space):
                try:
                    found.eval_env = VecPrevAction(found.eval_env, noop_action=self.env.noop_action)
                except ValueError:
                    continue

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        """
        SB3's ``collect_rollouts``; after a resume from a mid-rollout checkpoint, the first call finishes that rollout.
        A ``KeyboardInterrupt`` leaves the step in flight whole (:func:`.resume.recover_interrupted_step`).
        """

        def collect(frequency: TrainFreq) -> RolloutReturn:
            return super(ADRQN, self).collect_rollouts(
                env, callback, frequency, replay_buffer, action_noise, learning_starts, log_interval
            )

        return resume.collect_rollouts(self, collect, env, train_freq)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Any:
        resumed = resume.before_setup_learn(self, reset_num_timesteps)  # a loaded checkpoint's state, restored
        envs_reset = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        assert self.env is not None
        resume.after_setup_learn(self, resumed, reset_num_timesteps)
        if envs_reset:
            # The running episodes were cut by env.reset(): close them so no window joins them to the new ones.
            self.replay_buffer.truncate_last_trajectory()
        shape = (self.policy.n_lstm_layers, self.env.num_envs, self.policy.lstm_state_shape[1])
        if envs_reset or self._last_lstm_states is None or self._last_lstm_states[0].shape != shape:
            self._last_lstm_states = self.policy.initial_state(self.env.num_envs)
        return result

    def save(self, path: Any, exclude: Iterable[str] | None = None, include: Iterable[str] | None = None) -> None:
        """
        SB3's ``save``; the file also holds, as plain JSON data, what an exact resume needs: the envs' running
        episodes (when every layer of the env supports it, see :mod:`sb3_adrqn.common.env_state`), the global random
        generators, the last observation and LSTM state, and the bookkeeping of a step saved from a callback.

        A path is written atomically (:func:`~sb3_adrqn.common.atomic.atomic_write`): a crash or a full disk
        leaves the previous file as it was, never a partial one.
        """
        self._store_step_early()
        live = self._last_obs is not None
        if live:  # else keep a loaded, not yet used, resume state
            self._resume_state = resume.capture(self)
        try:
            target = _file_path(path, "zip")
            if target is None:  # a file object
                super().save(path, exclude, include)
            else:
                with atomic_write(target) as file:  # a binary file: an io.BufferedWriter
                    super().save(cast(io.BufferedIOBase, file), exclude, include)
        finally:
            if live:
                self._resume_state = None

    def save_replay_buffer(self, path: Any) -> None:
        """
        Save the replay buffer without pickle (:mod:`sb3_adrqn.common.buffer_file`: an ``.npz`` of its arrays, JSON
        metadata and a SHA-256 checksum), under the name given (SB3's ``CheckpointCallback`` passes a ``.pkl`` one;
        ``.pkl`` is added to a name without suffix, as SB3 does). The file is written atomically: a crash or a full
        disk leaves the previous file as it was. From a callback, the step in flight is stored first.

        :param path: The file (or a binary file object) to write.
        """
        self._store_step_early()
        assert self.replay_buffer is not None, "The replay buffer is not defined"
        target = _file_path(path, "pkl")
        if target is None:
            buffer_file.write_buffer(self.replay_buffer, path)
            return
        with atomic_write(target, "w+b") as file:
            buffer_file.write_buffer(self.replay_buffer, file)

    @classmethod
    def load(cls, path: Any, *args: Any, **kwargs: Any) -> Any:
        """
        SB3's ``load`` (same arguments), with a ``ValueError`` that names the file when it is truncated or corrupted.
        A ``.zip`` holds cloudpickled objects: loading one runs code from it, so only load files you trust. An ``env``
        without the previous action that the model was trained with gets it, as the constructor adds it.
        """
        for name, value in LEGACY_DEFAULTS.items():  # a file saved before the attribute existed: its old behaviour
            if name not in kwargs and name not in _saved_attribute_names(path):
                kwargs[name] = value
        custom_objects = args[2] if len(args) > 2 else kwargs.get("custom_objects")  # SB3: (env, device, custom_objects)
        if args and args[0] is not None:  # a plain env gets the previous action the model was trained with
            args = (_with_saved_previous_action(args[0], path, custom_objects), *args[1:])
        elif kwargs.get("env") is not None:
            kwargs["env"] = _with_saved_previous_action(kwargs["env"], path, custom_objects)
        try:
            return super().load(path, *args, **kwargs)
        except ValueError:
            raise
        except (AssertionError, KeyError, EOFError, RuntimeError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
            raise ValueError(f"{path} is not a complete {cls.__name__} model file (truncated or corrupted?): {exc!r}") from exc

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """
        Load a replay buffer saved with :meth:`save_replay_buffer`. Its checksum is verified and nothing in the file
        is run (``np.load(allow_pickle=False)``). A pickled buffer (the format of SB3 and of earlier versions) still
        loads, with a warning: unpickling runs code from the file, so only load pickles you trust.

        :param path: The file (or a binary file object) to read.
        :param truncate_last_traj: Accepted for SB3 compatibility: the running episodes are closed when ``learn()``
            resets the envs.
        :raises ValueError: naming the file, if it is damaged (a bit flip, truncated) or holds a buffer of another
            configuration (class, spaces, ``n_envs``, ``sequence_length``...); the current buffer is then kept.
        """
        file, name, opened = buffer_file.open_for_reading(path)
        try:
            head = file.read(4)
            file.seek(max(file.seek(0, 2) - 128, 0))
            if buffer_file.is_buffer_file(head, file.read()):
                meta, archive = buffer_file.read_meta(file, name)
                attributes = meta_attributes(meta)
                upgrade_saved_attributes(attributes, self.burn_in)  # a file of an earlier version: this one's names
                described = meta["buffer_class"], meta["observation_space"], meta["action_space"]
                self._check_replay_buffer(name, *described, attributes)
                buffer = buffer_file.restore_buffer(
                    self._replay_buffer_classes()[meta["buffer_class"]],
                    meta,
                    archive,
                    self.observation_space,
                    self.action_space,
                    self.device,
                    name,
                )
                upgrade_saved_attributes(vars(buffer), self.burn_in)
                self.replay_buffer = buffer
                self._sample_as_configured()
                return
            if not head.startswith(b"\x80"):
                raise ValueError(
                    f"{name} is neither a replay buffer file nor a pickle (empty, or not written by save_replay_buffer?)"
                )
            buffer_file.check_pickle(file, name)
            file.seek(0)
            warnings.warn(
                f"{name} is a pickled replay buffer: loading it runs code from the file, so only load it if you trust "
                "it (save_replay_buffer writes it again in the format without pickle)"
            )
            self._load_pickled_replay_buffer(file, name, truncate_last_traj)
        finally:
            if opened:
                file.close()

    def _replay_buffer_classes(self) -> dict[str, type[RecurrentSequenceReplayBuffer]]:
        classes = [RecurrentSequenceReplayBuffer, PrioritizedSequenceReplayBuffer]
        if isinstance(self.replay_buffer_class, type) and issubclass(self.replay_buffer_class, RecurrentSequenceReplayBuffer):
            classes.append(self.replay_buffer_class)
        return {buffer_file.class_name(cls): cls for cls in classes}

    def _buffer_layout(self) -> dict[str, Any]:
        """The settings a replay buffer must share with this model to be loaded into it, by attribute name."""
        return dict(
            n_envs=self.n_envs,
            sequence_length=self.sequence_length,
            stored_state=self.stored_state,
            burn_in=self.burn_in,
            prioritized=self.prioritized,
        )

    def _check_replay_buffer(
        self, name: str, class_name: str, observation_space: Any, action_space: Any, attributes: dict[str, Any]
    ) -> None:
        """Raise a ``ValueError`` naming the file when a saved buffer's configuration is not this model's."""
        classes = self._replay_buffer_classes()
        if class_name not in classes:
            raise ValueError(
                f"The replay buffer in {name} does not match this model: it is a {class_name}, not one of {', '.join(classes)}"
            )
        problems = []
        for what, mine, theirs in (
            ("observation_space", buffer_file.describe_space(self.observation_space), observation_space),
            ("action_space", buffer_file.describe_space(self.action_space), action_space),
        ):
            if mine != theirs:  # show this model's space, not its description
                shown = _space_text(theirs) if isinstance(theirs, dict) else theirs
                problems.append(f"{what} is {shown} in the file but {getattr(self, what)} in this model")
        layout = self._buffer_layout()
        saved = {key: attributes.get(key) for key in layout}
        saved["prioritized"] = issubclass(classes[class_name], PrioritizedSequenceReplayBuffer)
        problems += _layout_mismatches(layout, saved)
        if problems:
            raise ValueError(f"The replay buffer in {name} does not match this model: " + "; ".join(problems))

    def _load_pickled_replay_buffer(self, file: Any, name: str, truncate_last_traj: bool) -> None:
        current = self.replay_buffer
        try:
            super().load_replay_buffer(file, truncate_last_traj)
        except (
            AssertionError,
            EOFError,
            AttributeError,
            ImportError,
            IndexError,
            KeyError,
            TypeError,
            pickle.UnpicklingError,
        ) as exc:
            self.replay_buffer = current
            raise ValueError(f"{name} cannot be loaded as a replay buffer: {exc!r}") from exc
        loaded = self.replay_buffer
        problems = []
        if not isinstance(loaded, RecurrentSequenceReplayBuffer):
            problems.append(f"it is a {type(loaded).__name__}, not a RecurrentSequenceReplayBuffer")
        else:
            had_burn_in = "burn_in" in vars(loaded)
            upgrade_saved_attributes(vars(loaded), self.burn_in)  # pickled by an earlier version: this one's names
            if not had_burn_in and self.burn_in and isinstance(loaded, PrioritizedSequenceReplayBuffer):
                # Saved before buffers knew the burn-in (same data, sampled as now), its priorities belonged to the
                # old window starts, burn_in steps earlier: start them afresh.
                loaded.reset_priorities()
            for what, mine, theirs in (
                ("observation_space", self.observation_space, loaded.observation_space),
                ("action_space", self.action_space, loaded.action_space),
            ):
                if mine != theirs:
                    problems.append(f"{what} is {theirs} in the file but {mine} in this model")
            layout = self._buffer_layout()
            saved = {key: getattr(loaded, key) for key in layout if key != "prioritized"}
            saved["prioritized"] = isinstance(loaded, PrioritizedSequenceReplayBuffer)
            problems += _layout_mismatches(layout, saved)
        if problems:
            self.replay_buffer = current
            raise ValueError(f"The replay buffer in {name} does not match this model: " + "; ".join(problems))
        self._sample_as_configured()

    def _sample_as_configured(self) -> None:
        """A loaded buffer samples as this model's ``replay_buffer_kwargs`` say (how windows are drawn is not data)."""
        buffer = cast(RecurrentSequenceReplayBuffer, self.replay_buffer)
        buffer.episode_start_fraction = check_episode_start_fraction(
            self.replay_buffer_kwargs.get("episode_start_fraction", 0.0)
        )
        buffer.episode_start_length = check_episode_start_length(
            self.replay_buffer_kwargs.get("episode_start_length"),
            buffer.episode_start_fraction,
            buffer.buffer_size,
            buffer.n_envs,
        )
        buffer.episode_start_draw = check_episode_start_draw(
            self.replay_buffer_kwargs.get("episode_start_draw", "episode"), buffer.episode_start_fraction
        )
        buffer.auto_start_horizon, buffer.auto_start_scale = check_auto_start(
            self.replay_buffer_kwargs.get("auto_start_horizon"),
            self.replay_buffer_kwargs.get("auto_start_scale", 1.0),
            buffer.episode_start_fraction,
        )
        if isinstance(buffer, PrioritizedSequenceReplayBuffer):
            buffer.episode_start_weight = check_episode_start_weight(
                self.replay_buffer_kwargs.get("episode_start_weight", "one")
            )
            buffer.episode_start_weight_scale = check_episode_start_weight_scale(
                self.replay_buffer_kwargs.get("episode_start_weight_scale", 1.0), buffer.episode_start_fraction
            )
            buffer.episode_start_head_scale = check_episode_start_head_scale(
                self.replay_buffer_kwargs.get("episode_start_head_scale", 1.0),
                buffer.episode_start_fraction,
                buffer.sequence_length,
                buffer.start_window_length,
            )

    # -- learning ------------------------------------------------------------------------------------------------
    def train(self, gradient_steps: int, batch_size: int = 32) -> None:
        if not self._ready_to_train(batch_size):
            return
        self.policy.sync_average()  # the queued moves of the weight average, toward the weights they were queued for
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        sample_kwargs = self._sample_kwargs()
        trained = list(self.q_net.parameters())  # the parameters with gradients (not the target's or the average's)
        losses, q_means = [], []
        for _ in range(gradient_steps):
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env, **sample_kwargs)
            # One part per window length: the batch, and its longer episode-start windows if it has them apart.
            windows = batch.parts()
            parts = [self._part_terms(part) for part in windows]
            # Masked TD loss over the real steps, weighted per window (importance sampling; ones for uniform replay).
            n_valid = _total([part.mask.sum() for part in windows]).clamp(min=1.0)
            loss = _total([weighted for weighted, _, _ in parts]) / n_valid

            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(trained, self.max_grad_norm)
            priorities = [
                self._window_priorities(td_error, part.mask) for (_, td_error, _), part in zip(parts, windows, strict=True)
            ]
            with deferred_sigint():  # an update is applied whole (weights, priorities, count) or not at all
                self.policy.optimizer.step()
                if len(parts) == 1:  # a no-op for uniform replay
                    self.replay_buffer.update_priorities(batch.indices, priorities[0])
                else:
                    self.replay_buffer.update_priorities(*_joined_priorities(windows, priorities))
                self._n_updates += 1
            losses.append(loss.detach())
            q_means.append(_total([q_sum for _, _, q_sum in parts]) / n_valid)
        self._record_train_stats(losses, q_means)

    def _part_terms(self, batch: SequenceBatch) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        The loss terms of one batch of windows of one length: its weighted TD loss summed over the real steps (with
        gradient), its TD errors ``[B, L]`` and its sum of the taken actions' Q-values over the real steps (without).
        """
        # Unroll from the window's start state: the burn-in without gradient, then Q(h_t, ·) for the L trained
        # steps (and the next observations, from which double Q picks the next actions).
        online_q = self.q_net.q_values_batch(batch, include_next=self.double_q)
        with th.no_grad():
            target_q = self._td_target(batch, online_q)
        current_q = online_q[:, : batch.actions.shape[1]].gather(2, batch.actions.unsqueeze(-1)).squeeze(-1)
        weighted = (self._td_loss(current_q, target_q) * batch.mask * batch.loss_weights()).sum()
        detached = current_q.detach()
        return weighted, detached - target_q, (detached * batch.mask).sum()

    def _td_target(self, batch: SequenceBatch, online_q: th.Tensor) -> th.Tensor:
        """
        The TD targets ``[B, L]`` of a batch's trained steps (call without gradient): ``h(Σ_{k<m} γ^k r_{t+k} +
        γ^m (1 - terminal) h⁻¹(V_{t+m}))`` over ``m`` up to ``n_steps`` real steps (:func:`n_step_targets`), where
        ``V_{t+m}`` is the target net's value of the observation ``o_{t+m}`` (its max, or the value of the online net's
        choice with double Q) and ``h`` the value rescaling (the identity without it). With ``munchausen``, ``V`` is the
        soft value of the target net's softmax policy and each reward gets the clipped log-policy bonus of its action.

        :param batch: The sampled windows.
        :param online_q: The online net's Q-values of the batch (``[B, L + 1, n_actions]`` with double Q).
        """
        # Q(h_t, ·; θ⁻) for t = 0..L: the target net along the window and the next observation of its last step
        # (t ≥ 1 gives the next values; Munchausen also reads the trained steps t < L for its log-policy bonus).
        target_q = self.q_net_target.q_values_batch(batch)
        rewards = batch.rewards
        if self.munchausen:
            # Soft values and the log-policy bonus of the target net's softmax policy, on unrescaled values.
            values = self._unrescale(target_q)
            log_pi = F.log_softmax(values / self.entropy_tau, dim=2)
            next_q = (log_pi[:, 1:].exp() * (values[:, 1:] - self.entropy_tau * log_pi[:, 1:])).sum(dim=2)
            taken = log_pi[:, : batch.actions.shape[1]].gather(2, batch.actions.unsqueeze(-1)).squeeze(-1)
            rewards = rewards + self.munchausen_alpha * self.entropy_tau * taken.clamp(min=-1.0) * batch.mask
        else:
            next_q = self._unrescale(self._next_value(target_q[:, 1:], online_q))
        return self._rescale(n_step_targets(rewards, batch.dones, batch.mask, next_q, self.gamma, self.n_steps))

    def _ready_to_train(self, batch_size: int) -> bool:
        """Whether the buffer holds enough to learn from (logged once if not; a warning once if it is still small)."""
        stored = self.replay_buffer.size() * self.replay_buffer.n_envs
        # A model resumed without its replay buffer is past learning_starts with an empty one: wait until it holds as
        # many transitions as a fresh run would have (never the case otherwise: a run stores every step it counts).
        needed = max(1, min(self.learning_starts, self.replay_buffer.buffer_size * self.replay_buffer.n_envs))
        if stored < needed:
            if not self._logged_waiting:
                self.logger.info(
                    f"The replay buffer holds {stored} transitions (resumed without its replay buffer?): learning waits "
                    f"until it holds {needed} (learning_starts)"
                )
                self._logged_waiting = True
            return False
        if stored < batch_size and not self._warned_small_buffer:
            warnings.warn(
                f"Only {stored} transitions are stored for batches of {batch_size} windows: windows are sampled "
                "with replacement until the buffer fills up (raise learning_starts to avoid repeats)."
            )
            self._warned_small_buffer = True
        return True

    def _sample_kwargs(self) -> dict[str, float]:
        """The buffer's ``sample`` keywords: prioritised replay's ``β``, annealed linearly from ``priority_beta`` to 1."""
        if not self.prioritized:
            return {}
        beta = LinearSchedule(self.priority_beta, 1.0, 1.0)(self._current_progress_remaining)
        self.logger.record("train/priority_beta", beta)
        return {"beta": beta}

    def _record_train_stats(self, losses: list[th.Tensor], q_means: list[th.Tensor]) -> None:
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        buffer = cast(RecurrentSequenceReplayBuffer, self.replay_buffer)
        if buffer.episode_start_fraction == "auto":  # the share it chose for this phase's last batch
            self.logger.record("train/episode_start_fraction", buffer.current_start_fraction())
        if losses:
            # One host sync per call, not per gradient step.
            stats = th.stack([th.stack(losses).mean(), th.stack(q_means).mean()]).cpu().numpy()
            self.logger.record("train/loss", float(stats[0]))
            self.logger.record("train/q_values", float(stats[1]))

    def learn(
        self: SelfADRQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfADRQN:
        with handling_sigint():  # one SIGINT handler for the call: the deferred sections only count
            super().learn(
                total_timesteps=total_timesteps,
                callback=callback,
                log_interval=log_interval,
                tb_log_name=tb_log_name or type(self).__name__,
                reset_num_timesteps=reset_num_timesteps,
                progress_bar=progress_bar,
            )
        # The weight average up to date when learn returns, whatever is done with the networks next.
        self.policy.sync_average()
        return self

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_last_lstm_states",
            "_acting_state_in",
            "_warned_small_buffer",
            "_logged_waiting",
            "_steps",
            # The parts of the update chosen from the options (_setup_model picks them again at load).
            "_td_loss",
            "_next_value",
            "_rescale",
            "_unrescale",
            "_window_priorities",
        ]


def _saved_data(path: Any) -> dict[str, Any]:
    """
    The JSON ``data`` entry of a model ``.zip`` (each attribute as SB3 serialised it), read without loading anything,
    from the file SB3's ``load`` would open (:func:`~stable_baselines3.common.save_util.open_path`: the ``.zip`` suffix
    added if needed; a file object is read and put back where it was); empty if the file cannot be read that way
    (``load`` then reports it).
    """
    try:
        file = open_path(path, "r", suffix="zip")
    except (OSError, ValueError, TypeError):
        return {}
    position = file.tell()
    try:
        with zipfile.ZipFile(file) as archive:
            data = json.loads(archive.read("data"))
            return data if isinstance(data, dict) else {}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return {}
    finally:
        if file is path:
            file.seek(position)
        else:
            file.close()


def _saved_attribute_names(path: Any) -> set[str]:
    """The names of the attributes saved in a model ``.zip`` (:func:`_saved_data`)."""
    return set(_saved_data(path))


def _with_saved_previous_action(env: GymEnv, path: Any, custom_objects: dict[str, Any] | None = None) -> GymEnv:
    """
    ``env`` to load the model at ``path`` into: with the previous action added (``PrevActionWrapper`` around a
    ``gym.Env``, :class:`VecPrevAction` around a ``VecEnv``, starting episodes with the saved policy's ``noop_action``)
    when the model was trained with it and ``env`` lacks it, as the constructor adds it; else ``env`` itself.
    """
    if has_previous_action(env.observation_space):
        return env
    data = _saved_data(path)
    try:
        with warnings.catch_warnings():  # SB3's load warns once, for the whole file
            warnings.simplefilter("ignore")
            text = json.dumps({key: data[key] for key in ("observation_space", "policy_kwargs") if key in data})
            saved = json_to_data(text, custom_objects=custom_objects)
    except Exception:  # noqa: BLE001  (unreadable here: SB3's load reports the file as it does)
        return env
    space = saved.get("observation_space")
    if not isinstance(space, spaces.Dict) or PREV_ACTION_KEY not in space.spaces or PREV_REWARD_KEY in space.spaces:
        return env
    return _add_previous_action(env, (saved.get("policy_kwargs") or {}).get("noop_action"))


def _callbacks(callback: MaybeCallback) -> Iterator[BaseCallback]:
    """Every callback object in ``callback`` (SB3's ``MaybeCallback``): lists' and events' children too."""
    if isinstance(callback, list):
        for item in callback:
            yield from _callbacks(item)
        return
    if not isinstance(callback, BaseCallback):  # None, or a function SB3 converts
        return
    yield callback
    if isinstance(callback, CallbackList):
        yield from _callbacks(callback.callbacks)
    if isinstance(callback, EventCallback) and callback.callback is not None:
        yield from _callbacks(callback.callback)


def _add_previous_action(env: GymEnv, noop_action: int | None = None) -> GymEnv:
    """
    ``env`` with the previous action in its observations: :class:`VecPrevAction` around a ``VecEnv``,
    ``PrevActionWrapper`` around a ``gym.Env`` (patched to gymnasium's API first, as SB3 patches the envs it wraps).
    """
    if isinstance(env, VecEnv):
        return VecPrevAction(env, noop_action=noop_action)
    return PrevActionWrapper(_patch_env(env), noop_action=noop_action)


def meta_attributes(meta: dict[str, Any]) -> dict[str, Any]:
    """The plain (JSON) attributes of a replay buffer file's metadata, by name."""
    pairs = meta["attributes"]["dict"]
    return {name: value for name, value in pairs if not isinstance(value, dict)}


def _layout_mismatches(mine: dict[str, Any], saved: dict[str, Any]) -> list[str]:
    """``"<name> is <saved> in the file but <mine> in this model"`` for each setting of :meth:`ADRQN._buffer_layout`
    that differs."""
    return [
        f"{key} is {saved[key]} in the file but {value} in this model" for key, value in mine.items() if value != saved[key]
    ]


def _space_text(description: dict[str, Any]) -> str:
    """A short text for a space description of :func:`~sb3_adrqn.common.buffer_file.describe_space`."""
    if "spaces" in description:
        return "Dict(" + ", ".join(f"{k}: {_space_text(v)}" for k, v in description["spaces"].items()) + ")"
    details = {k: v for k, v in description.items() if k not in ("class", "bounds_sha256")}
    return f"{description['class']}({', '.join(f'{k}={v}' for k, v in details.items())})"


def _file_path(path: Any, suffix: str) -> Path | None:
    """
    The file SB3 would write for ``path`` (``suffix`` added when it has none, ``<path>_2`` when it is a folder), its
    folder created; ``None`` for a file object.
    """
    if not isinstance(path, (str, os.PathLike)):
        return None
    target = Path(path)
    if target.suffix == "":
        target = Path(f"{target}.{suffix}")
    if target.is_dir():
        warnings.warn(f"Path '{target}' is a folder. Will save instead to {target}_2")
        target = Path(f"{target}_2")
    target.parent.mkdir(parents=True, exist_ok=True)
    return target


def max_value(target_next: th.Tensor, online_q: th.Tensor) -> th.Tensor:
    """The value of the next observation, ``max_a Q(h_{t+1}, a; θ⁻)`` (the paper's), ``[B, L]``."""
    return target_next.max(dim=2).values


def double_q_value(target_next: th.Tensor, online_q: th.Tensor) -> th.Tensor:
    """
    Double Q-learning's value of the next observation, ``Q(h_{t+1}, argmax_a Q(h_{t+1}, a; θ); θ⁻)``, ``[B, L]``.

    :param target_next: The target net's Q-values of the next observations, ``[B, L, n_actions]``.
    :param online_q: The online net's Q-values over the window and its next observation, ``[B, L + 1, n_actions]``.
    """
    next_actions = online_q[:, 1:].detach().argmax(dim=2, keepdim=True)
    return th.gather(target_next, dim=2, index=next_actions).squeeze(-1)


def _total(terms: list[th.Tensor]) -> th.Tensor:
    """The sum of one or more scalar tensors (one term: itself, so that a batch of one part computes as before)."""
    return terms[0] if len(terms) == 1 else th.stack(terms).sum()


def _joined_priorities(parts: tuple[SequenceBatch, ...], priorities: list[Any]) -> tuple[np.ndarray | None, Any]:
    """The indices and priorities of a batch's parts, one after the other (``None``, ``None`` for uniform replay)."""
    if any(part.indices is None for part in parts) or any(p is None for p in priorities):
        return None, None
    return np.concatenate([cast(np.ndarray, part.indices) for part in parts]), np.concatenate(priorities)


def _same(x: th.Tensor) -> th.Tensor:
    """No value rescaling: the network learns ``Q`` itself."""
    return x


def host_priorities(td_errors: th.Tensor, mask: th.Tensor, eta: float) -> np.ndarray:
    """
    :func:`sequence_priorities` on the host, for the buffer's ``update_priorities``: the next sample depends on them,
    so one host copy per update is inherent to prioritised replay.
    """
    return sequence_priorities(td_errors, mask, eta).cpu().numpy()


def _no_priorities(td_errors: th.Tensor, mask: th.Tensor) -> None:
    """Uniform replay keeps no priorities (its buffer's ``update_priorities`` is a no-op)."""
    return None


def sequence_priorities(td_errors: th.Tensor, mask: th.Tensor, eta: float) -> th.Tensor:
    """
    R2D2's window priority ``η·max_t |δ_t| + (1−η)·mean_t |δ_t|`` over the real steps of each window.

    :param td_errors: TD errors ``[B, L]`` (their absolute values are used).
    :param mask: 1 on the real (trained) steps, ``[B, L]``.
    :param eta: Weight of the max.
    :return: Priorities ``[B]`` (0 for a window without real steps).
    """
    td_errors = td_errors.abs() * mask
    mean = td_errors.sum(dim=1) / mask.sum(dim=1).clamp(min=1.0)
    return eta * td_errors.max(dim=1).values + (1.0 - eta) * mean


def value_rescale(x: th.Tensor, eps: float = 1e-3) -> th.Tensor:
    """R2D2's value rescaling ``h(x) = sign(x)(sqrt(|x| + 1) - 1) + eps·x`` (Pohlen et al. 2018)."""
    return th.sign(x) * (th.sqrt(x.abs() + 1.0) - 1.0) + eps * x


def inverse_value_rescale(x: th.Tensor, eps: float = 1e-3) -> th.Tensor:
    """The inverse of :func:`value_rescale`: ``h⁻¹(h(x)) = x``."""
    root = (th.sqrt(1.0 + 4.0 * eps * (x.abs() + 1.0 + eps)) - 1.0) / (2.0 * eps)
    return th.sign(x) * (root**2 - 1.0)


def n_step_targets(
    rewards: th.Tensor, dones: th.Tensor, mask: th.Tensor, next_q: th.Tensor, gamma: float, n_steps: int
) -> th.Tensor:
    """
    n-step TD targets inside windows, all ``[B, L]``: for step ``t`` with ``m = min(n_steps, real steps left from t)``,
    ``y_t = Σ_{k<m} γ^k r_{t+k} + γ^m (1 - done_{t+m-1}) next_q_{t+m-1}``. A window is cut at its episode's end, so a
    terminal step can only be its last real step; with ``n_steps=1`` this is the one-step target.

    :param rewards: Rewards ``r_t`` (0 on padding).
    :param dones: 1 where step ``t`` is terminal (not bootstrapped).
    :param mask: 1 on the real steps (a prefix of each window).
    :param next_q: Target value of the next observation of step ``t``.
    :return: The targets (meaningless where ``mask`` is 0).
    """
    length = rewards.shape[1]
    returns = th.zeros_like(rewards)
    steps = th.zeros_like(rewards)
    for k in range(min(n_steps, length)):  # a few tensor ops per k, vectorised over the batch and the window
        real = F.pad(mask[:, k:], (0, k))
        returns = returns + (gamma**k) * real * F.pad(rewards[:, k:], (0, k))
        steps = steps + real
    last = (th.arange(length, device=rewards.device) + steps.long() - 1).clamp(0, length - 1)
    bootstrap = (1.0 - dones.gather(1, last)) * next_q.gather(1, last)
    return returns + th.pow(th.full_like(steps, gamma), steps) * bootstrap


class DRQN(ADRQN):
    """
    Deep Recurrent Q-Network (Hausknecht & Stone 2015): :class:`ADRQN` without the action input, the LSTM sees
    observations only (``action_input="none"``). Works with or without ``PrevActionWrapper``.
    """

    default_action_input = "none"


class DDRQN(ADRQN):
    """
    DDRQN (Foerster et al. 2016, single agent with replay, as adapted in the ADRQN paper): the action history and
    the observations go through decoupled recurrent streams, joined before the Q head (``action_input="decoupled"``).
    With vector observations its library default normalises the joined LSTM outputs before the Q head
    (``layer_norm=True`` unless ``policy_kwargs`` says otherwise): it measured better there on every task of the POMDP
    suite (docs/results.md).
    """

    default_action_input = "decoupled"
