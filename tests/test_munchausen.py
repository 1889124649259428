"""Munchausen targets (``munchausen=True``): the formula by hand, the DQN limit, bad settings, save/load."""

from __future__ import annotations

import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_adrqn import ADRQN
from sb3_adrqn.wrappers import PrevActionWrapper

SMALL = dict(lstm_hidden_size=16, action_embedding_dim=4)


def trained_model(**kwargs) -> ADRQN:
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0, wrapper_class=PrevActionWrapper)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, learning_starts=50, buffer_size=1_000, seed=0, **kwargs)
    model.learn(300)
    return model


@pytest.mark.parametrize("value_rescaling", [False, True])
def test_munchausen_target_by_hand(value_rescaling):
    model = trained_model(  # the one-step formula by hand (the n-step sums are n_step_targets', tested on their own)
        munchausen=True, value_rescaling=value_rescaling, entropy_tau=0.5, munchausen_alpha=0.9, n_steps=1
    )
    batch = model.replay_buffer.sample(8)
    with th.no_grad():
        target = model._td_target(batch, model.q_net.q_values_batch(batch))
        q = model._unrescale(model.q_net_target.q_values_batch(batch))  # [B, L + 1, A]
    tau, alpha, gamma, length = 0.5, 0.9, model.gamma, model.sequence_length
    log_pi = q / tau - th.logsumexp(q / tau, dim=2, keepdim=True)
    soft_next = (log_pi.exp() * (q - tau * log_pi)).sum(dim=2)[:, 1:]
    log_pi_taken = log_pi[:, :length].gather(2, batch.actions.unsqueeze(-1)).squeeze(-1)
    bonus = alpha * tau * th.clamp(log_pi_taken, min=-1.0)
    expected = model._rescale(batch.rewards + bonus + gamma * (1 - batch.dones) * soft_next)
    mask = batch.mask > 0
    th.testing.assert_close(target[mask], expected[mask], rtol=1e-5, atol=1e-5)
    # The bonus is a penalty (log π ≤ 0), clipped at α τ · (−1).
    assert (bonus[mask] <= 0).all() and (bonus[mask] >= -alpha * tau - 1e-6).all()


def test_munchausen_without_bonus_at_low_temperature_is_the_dqn_target():
    """α = 0 and τ → 0: the soft value is the max, so the target is the paper's ``r + γ max_a Q⁻``."""
    model = trained_model(munchausen=True, munchausen_alpha=0.0, entropy_tau=1e-4, value_rescaling=False)
    batch = model.replay_buffer.sample(8)
    with th.no_grad():
        soft = model._td_target(batch, model.q_net.q_values_batch(batch))
        model.munchausen = False
        hard = model._td_target(batch, model.q_net.q_values_batch(batch))
    mask = batch.mask > 0
    th.testing.assert_close(soft[mask], hard[mask], rtol=1e-3, atol=1e-3)


def test_munchausen_trains_and_is_saved(tmp_path):
    model = trained_model(munchausen=True, entropy_tau=0.05)
    assert model._n_updates > 0
    model.save(tmp_path / "m.zip")
    loaded = ADRQN.load(tmp_path / "m.zip")
    assert (loaded.munchausen, loaded.entropy_tau, loaded.munchausen_alpha) == (True, 0.05, 0.9)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(munchausen=True, double_q=True), "double_q"),
        (dict(entropy_tau=0.0), "entropy_tau"),
        (dict(entropy_tau=float("nan")), "entropy_tau"),
        (dict(munchausen_alpha=1.5), "munchausen_alpha"),
    ],
)
def test_munchausen_bad_settings(kwargs, match):
    env = make_vec_env("CartPole-v1", n_envs=1, seed=0, wrapper_class=PrevActionWrapper)
    with pytest.raises(ValueError, match=match):
        ADRQN("MlpLstmPolicy", env, **kwargs)
