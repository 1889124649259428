"""average_tau: greedy actions from a Polyak average of the online weights, the training run unchanged."""

import numpy as np
import pytest
import torch as th
from old_layout import without_saved_attribute
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_adrqn import ADRQN
from sb3_adrqn.wrappers import PrevActionWrapper


def make_env(n_envs: int = 1):
    return make_vec_env("FlickerCartPole-v1", n_envs=n_envs, seed=0, wrapper_class=PrevActionWrapper)


def model(n_envs: int = 1, **kwargs) -> ADRQN:
    """An update every 4 steps (short learn() calls stop where asked) and no average unless given."""
    settings = dict(learning_starts=100, train_freq=4, gradient_steps=1, batch_size=32, average_tau=0.0)
    return ADRQN("MlpLstmPolicy", make_env(n_envs), seed=0, **{**settings, **kwargs})


def weights(net) -> list[th.Tensor]:
    return [p.detach().clone() for p in net.parameters()]


def test_training_run_is_the_same_with_or_without_the_average():
    plain = model()  # each model seeds the global generators when it is built: build each just before its run
    plain.learn(600)
    averaged = model(average_tau=0.01)
    averaged.learn(600)
    assert all(th.equal(a, b) for a, b in zip(weights(plain.q_net), weights(averaged.q_net), strict=True))
    assert plain.policy.q_net_average is None
    assert not all(
        th.equal(a, b) for a, b in zip(weights(averaged.q_net), weights(averaged.policy.q_net_average), strict=True)
    )


@pytest.mark.parametrize("n_envs", [1, 2])
def test_the_average_copies_before_learning_and_moves_by_tau_after(n_envs):
    agent = model(n_envs, average_tau=0.1)
    agent.learn(40 * n_envs)  # before learning_starts: a copy of the online network
    assert all(th.equal(a, b) for a, b in zip(weights(agent.q_net), weights(agent.policy.q_net_average), strict=True))
    with th.no_grad():
        for p in agent.q_net.parameters():
            p.add_(1.0)
    before, online = weights(agent.policy.q_net_average), weights(agent.q_net)
    agent.num_timesteps = agent.learning_starts + 1
    agent._update_average()
    assert all(th.equal(a, b) for a, b in zip(before, weights(agent.policy.q_net_average), strict=True))  # queued
    agent.policy.sync_average()
    tau = 1 - (1 - 0.1) ** n_envs  # one update per vector step of n_envs env steps
    for old, new, target in zip(before, weights(agent.policy.q_net_average), online, strict=True):
        assert th.allclose(new, old + tau * (target - old), atol=1e-6)


def test_queued_moves_apply_as_one_move_per_step_would():
    """k queued moves toward an unchanged online network land where k moves made one by one do."""
    agent = model(average_tau=0.01)
    agent.learn(200)
    with th.no_grad():
        for p in agent.q_net.parameters():
            p.add_(0.5)
    average, online = weights(agent.policy.q_net_average), weights(agent.q_net)
    for _ in range(37):
        average = [a + 0.01 * (o - a) for a, o in zip(average, online, strict=True)]
        agent._update_average()
    agent.policy.sync_average()
    for expected, new in zip(average, weights(agent.policy.q_net_average), strict=True):
        assert th.allclose(new, expected, atol=1e-5)
    assert agent.policy.average_keep.item() == 1.0


def test_the_average_is_written_once_per_rollout_not_per_step():
    """Acting does not touch the average's weights; a greedy action or an update applies the queued moves first."""
    agent = model(average_tau=0.01, train_freq=64, gradient_steps=1)
    agent.learn(300)
    versions = [p._version for p in agent.policy.q_net_average.parameters()]
    online = weights(agent.q_net)
    for _ in range(10):
        agent.num_timesteps += 1
        agent._update_average()
    assert [p._version for p in agent.policy.q_net_average.parameters()] == versions
    before = weights(agent.policy.q_net_average)
    agent.predict(agent.env.reset(), deterministic=True)  # greedy: the queued moves come first
    keep = 0.99**10
    for old, new, target in zip(before, weights(agent.policy.q_net_average), online, strict=True):
        assert th.allclose(new, target + keep * (old - target), atol=1e-6)
    agent._update_average()
    before = weights(agent.policy.q_net_average)
    agent.train(gradient_steps=1, batch_size=32)  # an update: the queued move toward the weights before it
    for old, new, target in zip(before, weights(agent.policy.q_net_average), online, strict=True):
        assert th.allclose(new, target + 0.99 * (old - target), atol=1e-6)
    assert not all(th.equal(a, b) for a, b in zip(online, weights(agent.q_net), strict=True))  # it did update


def test_a_save_with_queued_moves_loads_them(tmp_path):
    """Saved mid-rollout (moves queued): the file holds the queue, and the loaded model acts as the saved one."""
    agent = model(average_tau=0.01, train_freq=64, gradient_steps=1)
    agent.learn(300)
    for _ in range(20):
        agent.num_timesteps += 1
        agent._update_average()
    assert agent.policy.average_keep.item() < 1.0
    agent.save(tmp_path / "model.zip")
    agent.policy.save(tmp_path / "policy.pth")
    loaded = ADRQN.load(tmp_path / "model.zip")
    policy_only = type(agent.policy).load(tmp_path / "policy.pth")
    assert loaded.policy.average_keep.item() == agent.policy.average_keep.item()
    obs = agent.env.reset()
    expected, _ = agent.predict(obs, deterministic=True)
    for other in (loaded, policy_only):
        actions, _ = other.predict(obs, deterministic=True)
        np.testing.assert_array_equal(actions, expected)
    for a, b in zip(weights(agent.policy.q_net_average), weights(loaded.policy.q_net_average), strict=True):
        assert th.equal(a, b)


def test_a_state_without_the_queue_loads_as_up_to_date():
    agent = model(average_tau=0.01)
    state = {k: v for k, v in agent.policy.state_dict().items() if k != "average_keep"}
    agent.policy.average_keep.fill_(0.5)
    agent.policy.load_state_dict(state)  # strict, as SB3's set_parameters loads
    assert agent.policy.average_keep.item() == 1.0


def test_greedy_actions_come_from_the_average_and_exploration_from_the_online_network():
    agent = model(average_tau=0.01)
    agent.learn(400)
    with th.no_grad():  # make the two networks disagree: the average's head prefers action 1 everywhere
        head = [m for m in agent.policy.q_net_average.q_net.modules() if isinstance(m, th.nn.Linear)][-1]  # the output
        head.weight.zero_()
        head.bias.copy_(th.tensor([0.0, 1.0]))
    obs = agent.env.reset()
    actions, _ = agent.predict(obs, deterministic=True)
    assert actions.tolist() == [1]
    agent.exploration_rate = 0.0
    online_actions, _ = agent.predict(obs, deterministic=False)
    q_values, _ = agent.q_net(agent.policy.obs_to_tensor(obs)[0], agent.q_net.initial_state(1), th.ones(1))
    assert online_actions.tolist() == q_values.argmax(dim=1).tolist()
    mean, _ = evaluate_policy(agent, agent.env, n_eval_episodes=2)  # evaluate_policy plays the average's actions
    assert mean > 0


def test_save_load_keeps_the_average(tmp_path):
    agent = model(average_tau=0.01)
    agent.learn(400)
    agent.save(tmp_path / "model.zip")
    loaded = ADRQN.load(tmp_path / "model.zip")
    assert loaded.average_tau == 0.01 and loaded.policy.weight_average
    assert all(
        th.equal(a, b) for a, b in zip(weights(agent.policy.q_net_average), weights(loaded.policy.q_net_average), strict=True)
    )
    obs, state = agent.env.reset(), None
    for _ in range(30):
        a, state_a = agent.predict(obs, state=state, deterministic=True)
        b, state_b = loaded.predict(obs, state=state, deterministic=True)
        assert np.array_equal(a, b) and np.array_equal(state_a[0], state_b[0])
        state = state_a
        obs = agent.env.step(a)[0]


def test_bad_average_settings_are_named():
    with pytest.raises(ValueError, match="average_tau"):
        model(average_tau=1.5)
    with pytest.raises(ValueError, match="weight_average"):
        model(policy_kwargs=dict(weight_average=True))
    with pytest.raises(ValueError, match="weight_average"):  # the class default keeps an average
        ADRQN("MlpLstmPolicy", make_env(), policy_kwargs=dict(weight_average=False))


def test_the_class_default_averages():
    agent = ADRQN("MlpLstmPolicy", make_env(), seed=0)
    assert agent.average_tau == 0.0005 and agent.policy.q_net_average is not None


def test_files_saved_before_average_tau_existed_load_without_an_average(tmp_path):
    import io

    agent = model()  # average_tau=0.0: what a file of 0.2.0 held, without the attribute itself
    agent.learn(200)
    agent.save(tmp_path / "new.zip")
    without_saved_attribute(tmp_path / "new.zip", "average_tau", tmp_path / "old.zip")
    obs = agent.env.reset()
    expected, _ = agent.predict(obs, deterministic=True)
    for source in (tmp_path / "old.zip", str(tmp_path / "old"), io.BytesIO((tmp_path / "old.zip").read_bytes())):
        loaded = ADRQN.load(source, env=make_env())  # not the class default's 0.0005, which this file cannot hold
        assert loaded.average_tau == 0.0 and loaded.policy.q_net_average is None
        actions, _ = loaded.predict(obs, deterministic=True)
        np.testing.assert_array_equal(actions, expected)
    assert ADRQN.load(tmp_path / "new.zip").average_tau == 0.0  # a file that has the attribute keeps its own
