"""SafeSAC's safety critic options: separate networks (today's), a head on the reward critics, a readout, smaller
networks."""

import contextlib

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

import sb3_safe.safe_sac.safe_sac as safe_sac_module
from sb3_safe import SafeSAC
from sb3_safe.common.envs import LineWalk, UnsafeBandit

TINY = dict(learning_starts=50, batch_size=32, seed=0)


def safe_sac(env: gym.Env, **policy_kwargs) -> SafeSAC:
    return SafeSAC("MlpPolicy", env, **TINY, policy_kwargs=dict(net_arch=[32, 32], **policy_kwargs))


def multiply_adds(critic: nn.Module) -> int:
    """The multiply-adds of one sample through every Linear of a critic: its forward pass's FLOPs / 2."""
    return sum(layer.in_features * layer.out_features for layer in critic.modules() if isinstance(layer, nn.Linear))


def parameters(critic: nn.Module) -> int:
    return sum(p.numel() for p in critic.parameters())


class MinitaurShaped(gym.Env):
    """The Minitaur's spaces (120 observations, 8 actions), nothing else: the critics' sizes are the robot's."""

    observation_space = spaces.Box(-10.0, 10.0, (120,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (8,), np.float32)


def test_separate_safety_critics_are_todays_networks_with_the_same_weights():
    # The default builds what SB3's critic with n_critics + n_safety_critics networks builds, weights and names:
    # models saved before the option load, and new runs start as before.
    sac = SAC("MlpPolicy", LineWalk(), **TINY, policy_kwargs=dict(net_arch=[32, 32], n_critics=3))
    safe = safe_sac(LineWalk())
    expected, got = sac.policy.state_dict(), safe.policy.state_dict()
    assert list(got) == list(expected)
    for name in expected:
        th.testing.assert_close(got[name], expected[name], rtol=0, atol=0)
    assert safe.policy.safety_critic_networks == safe.critic.q_networks[2:]


def test_a_safety_head_costs_what_sacs_critic_costs():
    # Deterministic counts on the Minitaur's shapes and 256-256 networks: one more output unit per net.
    env, arch = MinitaurShaped(), [256, 256]
    kwargs = dict(learning_starts=0, buffer_size=10, seed=0)
    sac = SAC("MlpPolicy", env, policy_kwargs=dict(net_arch=arch), **kwargs).critic
    head = SafeSAC("MlpPolicy", env, policy_kwargs=dict(net_arch=arch, safety_critic="head"), **kwargs).critic
    separate = SafeSAC("MlpPolicy", env, policy_kwargs=dict(net_arch=arch), **kwargs).critic
    assert parameters(head) == parameters(sac) + 256 + 1  # the S row of one output layer
    assert multiply_adds(head) == multiply_adds(sac) + 256
    assert multiply_adds(head) / multiply_adds(sac) < 1.005
    assert multiply_adds(separate) / multiply_adds(sac) == pytest.approx(1.5)  # today's: a third network
    assert len(list(head.parameters())) == len(list(sac.parameters()))  # as many tensors for Adam and Polyak
    small = SafeSAC("MlpPolicy", env, policy_kwargs=dict(net_arch=arch, safety_net_arch=[64, 64]), **kwargs).critic
    assert multiply_adds(small) == multiply_adds(sac) + 128 * 64 + 64 * 64 + 64
    assert multiply_adds(small) / multiply_adds(sac) < 1.07


def test_head_mode_gives_q_and_safety_from_the_same_hidden_layers():
    model = safe_sac(LineWalk(), safety_critic="head", n_safety_critics=2)
    critic = model.critic
    assert len(critic.q_networks) == 2 and all(net[-1].out_features == 2 for net in critic.q_networks)
    assert model.policy.safety_critic_networks == critic.q_networks  # both reward nets carry a head
    assert model.policy.safety_critic_target_networks == model.critic_target.q_networks
    obs, actions = th.tensor([[0.3, 0.5], [-0.2, 0.1]]), th.tensor([[0.5], [-1.0]])
    q_values, safety_values = critic.q_and_safety(obs, actions)
    assert len(q_values) == 2 and len(safety_values) == 2
    for net, q, s in zip(critic.q_networks, q_values, safety_values):
        both = net(th.cat([obs, actions], dim=1))
        th.testing.assert_close(q, both[:, :1])
        th.testing.assert_close(s, both[:, 1:])
    th.testing.assert_close(critic.q1_forward(obs, actions), q_values[0])
    th.testing.assert_close(th.cat(critic(obs, actions), dim=1), th.cat(q_values + safety_values, dim=1))
    one = safe_sac(LineWalk(), safety_critic="head")  # one safety head, on the first reward net only
    assert [net[-1].out_features for net in one.critic.q_networks] == [2, 1]


def test_a_readouts_loss_trains_its_own_row_and_leaves_the_shared_layers_to_q():
    obs, actions = th.tensor([[0.3, 0.5], [-0.2, 0.1]]), th.tensor([[0.5], [-1.0]])
    readout, head = (safe_sac(LineWalk(), safety_critic=mode).critic for mode in ("readout", "head"))
    for critic in (readout, head):
        q_values, safety_values = critic.q_and_safety(obs, actions, safety_trains_hidden=False)
        th.testing.assert_close(th.cat(q_values + safety_values, dim=1), th.cat(critic(obs, actions), dim=1))
        critic.zero_grad()
        safety_values[0].sum().backward()
    trained = {name for name, p in readout.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}
    assert trained == {"qf0.4.weight", "qf0.4.bias"}  # the output layer (its S row: Q's gets a zero gradient)
    assert th.count_nonzero(readout.q_networks[0][-1].weight.grad[0]) == 0
    shared = [p.grad for name, p in head.named_parameters() if name.startswith("qf0.0")]
    assert all(grad is not None and grad.abs().sum() > 0 for grad in shared)  # a head's S trains the hidden layers
    # Q's gradient is a head's: the same values and gradients with the readout's backward as with autograd's.
    grads = []
    for safety_trains_hidden in (False, True):
        readout.zero_grad()
        q_values, _ = readout.q_and_safety(obs, actions, safety_trains_hidden=safety_trains_hidden)
        sum(q.sum() for q in q_values).backward()
        grads.append([p.grad.clone() for p in readout.parameters()])
    for ours, autograds in zip(*grads):
        th.testing.assert_close(ours, autograds)
    # The actor's S still depends on the action through the shared layers.
    acting = actions.clone().requires_grad_(True)
    _, (safety,) = readout.q_and_safety(obs, acting)
    safety.sum().backward()
    assert acting.grad.abs().sum() > 0


def test_the_target_network_carries_the_head_through_the_polyak_update():
    model = safe_sac(LineWalk(), safety_critic="head")
    model.learn(TINY["learning_starts"])  # random steps only: nothing trained yet
    target_head = model.critic_target.q_networks[0][-1]
    before = target_head.weight.detach().clone()
    th.testing.assert_close(before, model.critic.q_networks[0][-1].weight)
    model.train(gradient_steps=1, batch_size=16)
    trained = model.critic.q_networks[0][-1].weight.detach()
    assert not th.equal(trained[1], before[1])  # the S row learnt
    th.testing.assert_close(target_head.weight, (1 - model.tau) * before + model.tau * trained)


def test_a_safety_head_learns_the_constraint_that_sac_breaks():
    # As test_safe_sac's: UnsafeBandit, reward a, safety 0.25 - a^2; unconstrained a -> 1, constrained a -> 0.5.
    safe = _constrained_bandit("head")
    a_safe = float(safe.predict(np.zeros(1, np.float32), deterministic=True)[0][0])
    assert 0.25 - a_safe**2 > -0.03  # the constraint holds (to sampling noise) ...
    assert a_safe > 0.3  # ... while it still earns reward
    # One-step episodes: the head's S(s, a) is the step's f_s itself.
    actions = th.tensor([[0.0], [0.5], [0.9]])
    _, (safety,) = safe.critic.q_and_safety(th.zeros(3, 1), actions)
    np.testing.assert_allclose(safety.detach().numpy()[:, 0], 0.25 - actions.numpy()[:, 0] ** 2, atol=0.05)


def test_a_readout_keeps_the_constraint_with_what_the_reward_critics_hidden_layers_hold():
    # A reward linear in a leaves the reward critic few features curved in a: the readout's S fits 0.25 - a^2 less
    # well than a head's, and keeps the constraint further inside (a 0.27 here, the head 0.41).
    safe = _constrained_bandit("readout")
    a_safe = float(safe.predict(np.zeros(1, np.float32), deterministic=True)[0][0])
    assert 0.25 - a_safe**2 > -0.03 and a_safe > 0.2
    _, (safety,) = safe.critic.q_and_safety(th.zeros(2, 1), th.tensor([[0.0], [0.9]]))
    assert safety[0, 0] > 0 > safety[1, 0]  # safe at rest, unsafe at 0.9


def _constrained_bandit(safety_critic: str) -> SafeSAC:
    kwargs = dict(learning_starts=100, batch_size=64, buffer_size=500, learning_rate=1e-3, seed=0)
    policy_kwargs = dict(net_arch=[32, 32], safety_critic=safety_critic)
    safe = SafeSAC("MlpPolicy", UnsafeBandit(), lambda_learning_rate=1e-2, policy_kwargs=policy_kwargs, **kwargs)
    safe.learn(1500)
    return safe


@pytest.mark.parametrize(
    "policy_kwargs", [dict(safety_critic="head"), dict(safety_critic="readout"), dict(safety_net_arch=[8])]
)
def test_save_load_round_trips_the_safety_critic_option(tmp_path, policy_kwargs):
    model = safe_sac(LineWalk(), **policy_kwargs)
    model.learn(120)
    model.save(tmp_path / "model.zip")
    loaded = SafeSAC.load(tmp_path / "model.zip", env=LineWalk())
    assert loaded.policy.safety_critic == model.policy.safety_critic
    assert loaded.policy.safety_net_arch == model.policy.safety_net_arch
    obs = th.tensor([[0.3, 0.5], [-0.2, 0.1]])
    np.testing.assert_array_equal(
        model.predict(obs.numpy(), deterministic=True)[0], loaded.predict(obs.numpy(), deterministic=True)[0]
    )
    actions = th.tensor([[0.4], [-0.7]])
    for ours, theirs in ((model.critic, loaded.critic), (model.critic_target, loaded.critic_target)):
        for a, b in zip(ours.q_and_safety(obs, actions), theirs.q_and_safety(obs, actions)):
            for value, loaded_value in zip(a, b):
                th.testing.assert_close(value, loaded_value, rtol=0, atol=0)
    loaded.learn(30, reset_num_timesteps=False)  # and it learns on
    assert loaded.num_timesteps == 150


@pytest.mark.parametrize(
    "policy_kwargs, named",
    [
        (dict(safety_critic="heads"), "'heads'"),
        (dict(safety_critic=None), "safety_critic"),
        (dict(safety_critic="head", n_safety_critics=3), "n_safety_critics=3"),
        (dict(safety_critic="head", safety_net_arch=[8]), "safety_net_arch"),
        (dict(safety_critic="readout", n_safety_critics=3), "n_safety_critics=3"),
        (dict(safety_net_arch=[0]), r"\[0\]"),
        (dict(safety_net_arch=8), "safety_net_arch"),
        (dict(n_safety_critics=True), "n_safety_critics"),
    ],
)
def test_bad_safety_critic_options_raise_value_error_naming_them(policy_kwargs, named):
    with pytest.raises(ValueError, match=named):
        safe_sac(LineWalk(), **policy_kwargs)


class LinearFeatures(BaseFeaturesExtractor):
    """A features extractor with weights of its own, which the actor and the critics may share."""

    def __init__(self, observation_space: spaces.Box, features_dim: int = 4) -> None:
        super().__init__(observation_space, features_dim)
        self.linear = nn.Linear(observation_space.shape[0], features_dim)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return th.relu(self.linear(observations))


@pytest.mark.parametrize(
    "policy_kwargs",
    [
        dict(safety_critic="separate"),
        dict(safety_critic="head"),
        dict(safety_critic="readout"),
        # An extractor with weights, shared: the actor's loss trains it as before (SB3's critic reads shared
        # features without a gradient, frozen or not).
        dict(features_extractor_class=LinearFeatures, share_features_extractor=True),
    ],
    ids=["separate", "head", "readout", "shared-extractor"],
)
def test_the_actors_step_through_frozen_critics_is_sacs_step(monkeypatch, policy_kwargs):
    # The actor's loss builds its graph with the critics' weights frozen, so the backward pass skips their
    # gradients: the same actor step to the last bit as with the gradients computed (and discarded, as SB3's SAC
    # does), and the critics learn again after it.
    freezes = []

    def counted(optimizer):
        freezes.append(optimizer)
        return frozen_block(optimizer)

    def trained() -> dict[str, th.Tensor]:
        model = safe_sac(LineWalk(), **policy_kwargs)
        model.learn(150)
        assert all(p.requires_grad for p in model.critic.parameters())
        return model.policy.state_dict()

    frozen_block = safe_sac_module._frozen
    monkeypatch.setattr(safe_sac_module, "_frozen", counted)
    frozen = trained()
    assert freezes, "the actor's step did not freeze the critics"
    monkeypatch.setattr(safe_sac_module, "_frozen", lambda optimizer: contextlib.nullcontext())
    unfrozen = trained()
    assert list(frozen) == list(unfrozen)
    for name in frozen:
        th.testing.assert_close(frozen[name], unfrozen[name], rtol=0, atol=0)


def test_a_graph_built_with_the_critics_frozen_holds_no_gradient_for_their_weights():
    model = safe_sac(LineWalk())
    obs, actions = th.tensor([[0.3, 0.5]]), th.tensor([[0.5]], requires_grad=True)
    with safe_sac_module._frozen(model.critic.optimizer):
        values = th.cat(model.critic(obs, actions), dim=1)
    values.sum().backward()
    assert all(p.grad is None for p in model.critic.parameters())
    assert actions.grad is not None and actions.grad.abs().sum() > 0
    assert all(p.requires_grad for p in model.critic.parameters())
