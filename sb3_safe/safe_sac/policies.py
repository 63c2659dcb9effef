"""SafeSAC's policy: SAC's actor and twin reward critics, with the safety critic(s) in the same critic module."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.sac.policies import CnnPolicy, MultiInputPolicy, SACPolicy
from torch import nn

#: How the safety critic is built (the policy's ``safety_critic``).
SAFETY_CRITICS = ("separate", "head", "readout")


class SafetyCritic(ContinuousCritic):
    """SAC's critic with the safety critic S in it: ``forward`` gives the reward critics' Q-values first, then the
    safety values, ``(Q_1, ..., Q_n, S_1, ..., S_k)``, each ``(batch, 1)``, whichever way S is built
    (:meth:`q_and_safety` splits them).

    - ``"separate"``: S is ``k`` more Q-networks, independent of the reward critics (``safety_net_arch``: their
      hidden layers, by default the reward critics'). They are built after the reward critics, in the same order and
      with the same module names (``qf<n>``, ...) as SB3's critic with ``n + k`` networks, so a model saved before
      this option loads, and a new one starts from the same weights.
    - ``"head"``: S is a second output of the first ``k`` reward Q-networks (``k <= n``): their last ``Linear``
      has two outputs, Q and S, on the same hidden layers, so the critic costs what SAC's costs (one more output
      unit per net). A 2-output layer, not a second ``Linear`` beside it: each net keeps SB3's tensors (one
      matrix multiply, and the same number of tensors for Adam's and the Polyak update's per-tensor loops), and as
      each output has its own row of weights, each head's weights get its own loss's gradient only (Adam is
      element-wise): only the shared hidden layers see both losses. The Q row starts from SB3's initialisation of
      the Q-network's output layer; the S row from PyTorch's default.
    - ``"readout"``: built as ``"head"``, but S's loss trains its own row of weights only: S reads the reward
      critics' hidden layers, which Q's loss alone shapes, as SAC's (:meth:`q_and_safety` with
      ``safety_trains_hidden=False``, in the critic's loss). The actor still follows S's gradient through those layers.

    :param n_critics: the reward critics (Q-networks)
    :param n_safety_critics: the safety critics
    :param safety_critic: ``"separate"``, ``"head"`` or ``"readout"`` (above)
    :param safety_net_arch: the separate safety networks' hidden layers (``None``: ``net_arch``); ``"separate"`` only
    """

    def __init__(
        self,
        observation_space,
        action_space,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        n_critics: int = 2,
        share_features_extractor: bool = True,
        n_safety_critics: int = 1,
        safety_critic: str = "separate",
        safety_net_arch: list[int] | None = None,
    ) -> None:
        _check_safety_options(n_critics, n_safety_critics, safety_critic, safety_net_arch)
        super().__init__(
            observation_space,
            action_space,
            net_arch,
            features_extractor,
            features_dim,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
        )
        self.n_reward_critics = n_critics
        self.n_safety_critics = n_safety_critics
        self.safety_critic = safety_critic
        if safety_critic == "separate":
            arch = net_arch if safety_net_arch is None else list(safety_net_arch)
            for idx in range(n_critics, n_critics + n_safety_critics):
                q_net = nn.Sequential(*create_mlp(features_dim + get_action_dim(action_space), 1, arch, activation_fn))
                self.add_module(f"qf{idx}", q_net)
                self.q_networks.append(q_net)
            self.n_critics = n_critics + n_safety_critics
        else:
            for q_net in self.q_networks[:n_safety_critics]:
                output = q_net[-1]
                both = nn.Linear(output.in_features, 2)
                with th.no_grad():
                    both.weight[:1].copy_(output.weight)
                    both.bias[:1].copy_(output.bias)
                q_net[-1] = both

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """``(Q_1, ..., Q_n, S_1, ..., S_k)``, each ``(batch, 1)``."""
        outputs = super().forward(obs, actions)
        if self.safety_critic == "separate":
            return outputs
        return tuple(out[:, :1] for out in outputs) + tuple(out[:, 1:] for out in outputs[: self.n_safety_critics])

    def q_and_safety(
        self, obs: th.Tensor, actions: th.Tensor, safety_trains_hidden: bool = True
    ) -> tuple[tuple[th.Tensor, ...], tuple[th.Tensor, ...]]:
        """The reward critics' Q-values and the safety critics' values, apart: ``((Q_1, ...), (S_1, ...))``.

        :param safety_trains_hidden: whether a gradient of S reaches the hidden layers a ``"readout"`` shares with Q
            (``False`` in the critic's loss; the values are the same either way)"""
        if self.safety_critic == "readout" and not safety_trains_hidden:
            values = self._values_with_readout_apart(obs, actions)
        else:
            values = self(obs, actions)
        return values[: self.n_reward_critics], values[self.n_reward_critics :]

    def _values_with_readout_apart(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """:meth:`forward`'s values, the heads' output layers passing only Q's gradient on to the hidden layers."""
        with th.set_grad_enabled(not self.share_features_extractor):  # as SB3's ContinuousCritic.forward
            features = self.extract_features(obs, self.features_extractor)
        qvalue_input = th.cat([features, actions], dim=1)
        outputs = []
        for q_net in self.q_networks:
            output = q_net[-1]
            if output.out_features == 2:  # a net that carries a safety head
                outputs.append(_ReadoutLinear.apply(q_net[:-1](qvalue_input), output.weight, output.bias))
            else:
                outputs.append(q_net(qvalue_input))
        return tuple(out[:, :1] for out in outputs) + tuple(out[:, 1:] for out in outputs[: self.n_safety_critics])

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The first reward critic's Q-value only (SB3's TD3 reads it), without its safety head's output."""
        return super().q1_forward(obs, actions)[:, :1]


class _ReadoutLinear(th.autograd.Function):
    """A Linear with outputs (Q, S) whose backward passes only Q's gradient to its input: S's gradient trains S's row
    of weights and stops there. One matrix multiply each way, as the head's own layer."""

    @staticmethod
    def forward(ctx, hidden: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        ctx.save_for_backward(hidden, weight)
        return nn.functional.linear(hidden, weight, bias)

    @staticmethod
    def backward(ctx, grad_output: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        hidden, weight = ctx.saved_tensors
        return grad_output[:, :1] @ weight[:1], grad_output.t() @ hidden, grad_output.sum(dim=0)


def _check_safety_options(
    n_critics: int, n_safety_critics: int, safety_critic: str, safety_net_arch: list[int] | None
) -> None:
    if not (isinstance(n_safety_critics, int) and not isinstance(n_safety_critics, bool) and n_safety_critics >= 1):
        raise ValueError(f"n_safety_critics must be a positive integer, got {n_safety_critics!r}")
    if not (isinstance(n_critics, int) and not isinstance(n_critics, bool) and n_critics >= 1):
        raise ValueError(f"n_critics must be a positive integer, got {n_critics!r}")
    if safety_critic not in SAFETY_CRITICS:
        raise ValueError(f"safety_critic must be one of {SAFETY_CRITICS}, got {safety_critic!r}")
    if safety_critic != "separate" and n_safety_critics > n_critics:
        raise ValueError(
            f"safety_critic={safety_critic!r} puts a safety head on reward critics: n_safety_critics must be at most "
            f"n_critics ({n_critics}), got n_safety_critics={n_safety_critics!r}"
        )
    if safety_net_arch is not None:
        if safety_critic != "separate":
            raise ValueError(
                f"safety_net_arch is the separate safety networks': use it with safety_critic='separate', "
                f"got safety_critic={safety_critic!r}"
            )
        if not (
            isinstance(safety_net_arch, (list, tuple))
            and all(isinstance(size, int) and not isinstance(size, bool) and size >= 1 for size in safety_net_arch)
        ):
            raise ValueError(f"safety_net_arch must be a list of positive layer sizes, got {safety_net_arch!r}")


#: The ``policy_kwargs`` key that :meth:`SafeSAC.save <sb3_safe.SafeSAC.save>` marks a saved model with (its class).
SAVED_BY = "sb3_safe_algorithm"


class _SafetyCriticMixin:
    """Builds the critic as a :class:`SafetyCritic`: the reward critics, and the safety critic in the same module.

    Keeping the safety critic S_psi inside SAC's critic batches it with the reward critics: one input
    concatenation, one forward call, one backward pass and one optimizer step serve both, and the critic
    target (with its Polyak update) carries S's target network too. With ``safety_critic="separate"`` the
    networks are independent, so one Adam over all of them updates each exactly as separate optimizers would;
    with ``"head"`` S shares the reward critics' hidden layers (:class:`SafetyCritic`).
    """

    critic: SafetyCritic
    critic_target: SafetyCritic

    def __init__(
        self,
        *args,
        n_critics: int = 2,
        n_safety_critics: int = 1,
        safety_critic: str = "separate",
        safety_net_arch: list[int] | None = None,
        sb3_safe_algorithm: str | None = None,
        **kwargs,
    ) -> None:
        if sb3_safe_algorithm is not None:  # a saved model's mark (SAVED_BY), read by a loader that is not its class
            raise TypeError(
                f"this model was saved by {sb3_safe_algorithm}: its safety critic and Lagrange multiplier are not stock "
                f"SB3's, which cannot restore them. Load it with {sb3_safe_algorithm}.load "
                f"(from sb3_safe import {sb3_safe_algorithm.rpartition('.')[2]})"
            )
        _check_safety_options(n_critics, n_safety_critics, safety_critic, safety_net_arch)
        # Set before SAC's constructor, which builds the critic (make_critic).
        self.n_reward_critics = n_critics
        self.n_safety_critics = n_safety_critics
        self.safety_critic = safety_critic
        self.safety_net_arch = None if safety_net_arch is None else list(safety_net_arch)
        super().__init__(*args, n_critics=n_critics, **kwargs)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> SafetyCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return SafetyCritic(
            **critic_kwargs,
            n_safety_critics=self.n_safety_critics,
            safety_critic=self.safety_critic,
            safety_net_arch=self.safety_net_arch,
        ).to(self.device)

    @property
    def safety_critic_networks(self) -> list[nn.Module]:
        """The Q-networks (inside ``critic``) that hold the safety critic: its own networks (``"separate"``), or the
        reward critics that carry a safety head (``"head"``, ``"readout"``; their hidden layers are the reward critics')."""
        return self._safety_networks(self.critic)

    @property
    def safety_critic_target_networks(self) -> list[nn.Module]:
        """The target networks (inside ``critic_target``) that hold the safety critic's target, as
        :attr:`safety_critic_networks`."""
        return self._safety_networks(self.critic_target)

    def _safety_networks(self, critic: SafetyCritic) -> list[nn.Module]:
        if self.safety_critic == "separate":
            return critic.q_networks[self.n_reward_critics :]
        return critic.q_networks[: self.n_safety_critics]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_critics=self.n_reward_critics,
            n_safety_critics=self.n_safety_critics,
            safety_critic=self.safety_critic,
            safety_net_arch=self.safety_net_arch,
        )
        return data


class SafeSACPolicy(_SafetyCriticMixin, SACPolicy):
    """SAC's MLP policy with a safety critic. Extra arguments:

    :param n_safety_critics: safety critics; with more than one, the actor uses their minimum (pessimistic)
    :param safety_critic: ``"separate"`` (the default): independent safety Q-networks; ``"head"``: a safety output on
        each of the first ``n_safety_critics`` reward Q-networks, sharing their hidden layers, at about SAC's cost;
        ``"readout"``: the same head, its loss training only its own weights (:class:`SafetyCritic`)
    :param safety_net_arch: the hidden layers of the separate safety networks (``None``: the critic's ``net_arch``)
    """


class SafeSACCnnPolicy(_SafetyCriticMixin, CnnPolicy):
    """SAC's CNN policy with a safety critic."""


class SafeSACMultiInputPolicy(_SafetyCriticMixin, MultiInputPolicy):
    """SAC's dict-observation policy with a safety critic."""


MlpPolicy = SafeSACPolicy
CnnPolicy = SafeSACCnnPolicy
MultiInputPolicy = SafeSACMultiInputPolicy
