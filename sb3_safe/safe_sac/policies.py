"""SafeSAC's policy: SAC's actor and twin reward critics, with the safety critic(s) in the same critic module."""

from __future__ import annotations

from typing import Any

from stable_baselines3.sac.policies import CnnPolicy, MultiInputPolicy, SACPolicy
from torch import nn


class _SafetyCriticMixin:
    """Builds the critic with ``n_critics + n_safety_critics`` Q-networks: reward critics first, safety critics last.

    Keeping the safety critic S_psi inside SAC's critic batches it with the reward critics: one input
    concatenation, one forward call, one backward pass and one optimizer step serve both, and the critic
    target (with its Polyak update) carries S's target network too. The networks are independent, so one
    Adam over all of them updates each exactly as separate optimizers would.
    """

    def __init__(self, *args, n_critics: int = 2, n_safety_critics: int = 1, **kwargs) -> None:
        if not (isinstance(n_safety_critics, int) and n_safety_critics >= 1):
            raise ValueError(f"n_safety_critics must be a positive integer, got {n_safety_critics!r}")
        if not (isinstance(n_critics, int) and n_critics >= 1):
            raise ValueError(f"n_critics must be a positive integer, got {n_critics!r}")
        self.n_reward_critics = n_critics
        self.n_safety_critics = n_safety_critics
        super().__init__(*args, n_critics=n_critics + n_safety_critics, **kwargs)

    @property
    def safety_critic_networks(self) -> list[nn.Module]:
        """The safety critic's Q-networks (inside ``critic``)."""
        return self.critic.q_networks[self.n_reward_critics :]

    @property
    def safety_critic_target_networks(self) -> list[nn.Module]:
        """The safety critic's target networks (inside ``critic_target``)."""
        return self.critic_target.q_networks[self.n_reward_critics :]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(n_critics=self.n_reward_critics, n_safety_critics=self.n_safety_critics)
        return data


class SafeSACPolicy(_SafetyCriticMixin, SACPolicy):
    """SAC's MLP policy with a safety critic. Extra argument:

    :param n_safety_critics: safety Q-networks; with more than one, the actor uses their minimum (pessimistic)
    """


class SafeSACCnnPolicy(_SafetyCriticMixin, CnnPolicy):
    """SAC's CNN policy with a safety critic."""


class SafeSACMultiInputPolicy(_SafetyCriticMixin, MultiInputPolicy):
    """SAC's dict-observation policy with a safety critic."""


MlpPolicy = SafeSACPolicy
CnnPolicy = SafeSACCnnPolicy
MultiInputPolicy = SafeSACMultiInputPolicy
