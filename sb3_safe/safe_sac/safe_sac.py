"""SafeSAC: Soft Actor-Critic with a safety critic and a learned Lagrange multiplier (Ha et al., CoRL 2020, Algorithm 1)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_safe.common.async_learning import AsyncLearningMixin, AsyncOptions
from sb3_safe.common.buffers import SafetyReplayBuffer, signal_keys
from sb3_safe.safe_sac.policies import SAVED_BY, CnnPolicy, MlpPolicy, MultiInputPolicy, SafeSACPolicy

SelfSafeSAC = TypeVar("SelfSafeSAC", bound="SafeSAC")

#: What lambda's gradient step reads as the safety of the current policy (``lambda_estimate``).
LAMBDA_ESTIMATES = ("recent", "critic", "replay")
#: What the safety critic counts after a terminal transition, a fall (``terminal_safety``).
TERMINAL_SAFETIES = ("zero", "absorbing")


@contextlib.contextmanager
def _frozen(optimizer: th.optim.Optimizer) -> Iterator[None]:
    """The parameters that ``optimizer`` steps, not requiring gradients inside the block: a graph built in it records
    no gradient for them, and still passes gradients through them to its inputs."""
    parameters = [param for group in optimizer.param_groups for param in group["params"] if param.requires_grad]
    for param in parameters:
        param.requires_grad_(False)
    try:
        yield
    finally:
        for param in parameters:
            param.requires_grad_(True)


class SafeSAC(AsyncLearningMixin, SAC):
    """
    Safety-constrained Soft Actor-Critic, from *Learning to Walk in the Real World with Minimal Human
    Effort* (Ha, Xu, Tan, Levine, Tan; CoRL 2020), section "RL with Safety Constraints".

    It solves ``max E[sum r]`` subject to ``E[f_s] >= 0`` through the Lagrangian
    ``E[sum r + lambda f_s]`` with dual gradient descent: a safety critic ``S_psi`` learns the
    discounted sum of ``f_s`` (read from ``info[safety_key]`` every step), the actor minimises
    ``alpha log pi - Q - lambda S``, and ``lambda >= 0`` minimises ``J(lambda) = E[lambda f_s]`` over
    replay batches, so it rises while the constraint is violated and falls while it holds; each step is
    projected back onto ``lambda >= 0``, so lambda can reach 0 and rises again at once when needed. SAC's
    automatic entropy coefficient ``alpha`` is unchanged. The safety critic lives in SAC's critic module
    (see :class:`~sb3_safe.safe_sac.policies.SafeSACPolicy`), so it shares its forward and backward passes: as
    networks of its own (``policy_kwargs=dict(safety_critic="separate")``, the default), or as a second output of
    the reward critics' networks (``"head"``), which costs about what SAC's critic costs, or as such an output whose
    loss trains only its own weights (``"readout"``: the reward critics' hidden layers learn as SAC's).

    The paper's constraint is over the *current* policy's state distribution, ``E_{rho_pi}[f_s] >= 0``. Which
    estimate of that expectation lambda's step ``lambda <- max(0, lambda - lambda_learning_rate * estimate)``
    reads is ``lambda_estimate``:

    - ``"recent"``: the mean ``f_s`` of the last ``safety_window`` transitions this learner stored (its random
      steps before ``learning_starts`` among them), the current policy's own, recent experience (as OmniSafe's
      Lagrangian SAC reads recent episodes' costs); one value for all the gradient steps of a ``train`` call;
    - ``"critic"`` (the default): the safety critic's mean value ``S(s, pi(s))`` over the replay batch, on ``f_s``'s
      per-step scale: the discounted mean ``f_s`` that the current policy is expected to collect from the replay
      states on. The scale is ``1 - gamma_s (1 - p)``, ``p`` the share of the learner's last ``safety_window``
      steps that ended their episode (``1 - gamma_s`` for a robot that rarely falls, 1 for one-step episodes). It
      is not the episode mean: a truncation bootstraps, so a state near an episode's end counts as if the policy
      went on from it (on ``LedgeWalk``, a hold beyond the ledge weighs as a hold for ever), and a fall ends the
      sum (``f_s`` counts as 0 after it). It is stricter than the episode mean where the policy's later states are
      its unsafe ones;
    - ``"replay"``: the mean ``f_s`` of the replay batch, the paper's literal ``J(lambda) = E_{s~D}[lambda f_s]``.
      Uniform over everything the robot ever did, it stays positive after a safe start while the current policy
      turns unsafe, and lambda then falls exactly when it should rise (``bench.constraint_ledge`` shows it).

    Which constraint is ``violation_tolerance``. ``None`` is the paper's expectation, ``E[f_s] >= 0``: each estimate
    above is a mean. A walking robot can meet it with a wide margin while it still tilts past the limits now and then
    (the README's Benchmarks measure it on the Minitaur), so lambda falls to 0 and stays there through those
    violations and the falls that come with them. A number ``delta`` in
    ``[0, 1)`` is the chance constraint ``P(f_s < 0) <= delta`` (the paper's constraint holds at every step, "for all
    t"; ``delta = 0`` asks that every step be safe): the estimate is the ``delta``-quantile of the same samples (the
    window's ``f_s``, the batch's critic values or ``f_s``), which is negative exactly while a share ``delta`` or more
    of them violate, and keeps ``f_s``'s units, so ``lambda_learning_rate`` means the same.

    What the safety critic counts after a fall is ``terminal_safety``. ``"zero"`` ends the sum there, as SAC's
    reward critic ends its return: ``f_s`` counts as 0 after a fall. A fall then weighs as its own few tilted
    steps, and only a policy that falls within every few steps makes ``E[f_s]`` negative: one that falls often still
    meets the constraint. ``"absorbing"`` counts the fall's own ``f_s`` at every step after it: the fallen robot stays
    tilted until someone stands it up, and the paper's constraint holds "for all t", so at each of those steps too
    (equation 2). The safety target of a terminal transition is then ``f_s / (1 - gamma_s)``; a truncation
    bootstraps in both. It changes only what the safety critic learns, and so the actor's ``-lambda S`` and the
    ``"critic"`` estimate; ``"recent"`` and ``"replay"`` read the stored ``f_s`` as they are.

    Paper: https://arxiv.org/abs/2002.08550

    :param policy: the policy model (``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``)
    :param env: the environment; its ``info`` must carry the safety signal every step
    :param safety_key: ``info`` key of the safety signal ``f_s`` (positive means safe; ``None``: ``"safety"``)
    :param cost_key: instead of ``safety_key``, the ``info`` key of a cost in the Safety-Gymnasium / OmniSafe
        convention (positive means unsafe, e.g. ``"cost"``): ``f_s = -cost``, so the constraint ``E[f_s] >= 0`` asks
        for no cost, and ``violation_tolerance=delta`` for a cost in at most a share ``delta`` of the steps
    :param lambda_init: initial Lagrange multiplier (>= 0)
    :param learn_lambda: learn lambda by dual gradient descent; ``False`` holds it at ``lambda_init``, which with
        ``lambda_init=0`` is plain SAC
    :param lambda_learning_rate: the step size of lambda's projected gradient step, per gradient step: lambda moves
        by ``lambda_learning_rate * |estimate|``. At the default 0.005 a sustained violation of -0.05 (in ``f_s``'s
        units) raises lambda by 1 in 4000 gradient steps (2000 control steps at 2 gradient steps each); at the 3e-4
        of the first releases it took 67k
    :param lambda_estimate: what lambda's step reads as the current policy's safety: ``"recent"``, ``"critic"`` or
        ``"replay"`` (above)
    :param violation_tolerance: ``None`` for the expectation constraint ``E[f_s] >= 0``, else the share ``delta`` of
        violating samples the chance constraint ``P(f_s < 0) <= delta`` tolerates (above)
    :param safety_window: the transitions of ``"recent"`` (and of the logged recent safety and violation rate)
    :param safety_gamma: discount of the safety critic (``None``: SAC's ``gamma``)
    :param terminal_safety: what the safety critic counts after a terminal transition (a fall): ``"zero"`` or
        ``"absorbing"`` (above)
    :param learning: ``"lockstep"`` (the default: SB3's loop, ``gradient_steps`` gradient steps after every control
        step, reproducible) or ``"async"``: a learner process takes the gradient steps while this one acts with the
        latest published actor weights (:mod:`sb3_safe.common.async_learning`; resumable, not reproducible)
    :param async_options: the settings of ``"async"`` (:class:`~sb3_safe.common.async_learning.AsyncOptions` or a
        dict of its fields: ``publish_every``, ``max_updates_per_step``, ``min_updates_per_step``, ...)
    :param kwargs: every other argument of SB3's :class:`~stable_baselines3.SAC` (``learning_rate``,
        ``buffer_size``, ``batch_size``, ``gamma``, ``gradient_steps``, ``ent_coef``, ``policy_kwargs``, ...).
        ``policy_kwargs=dict(n_safety_critics=2)`` gives twin safety critics with a pessimistic minimum;
        ``policy_kwargs=dict(safety_critic="head")`` puts the safety critic on the reward critics' hidden layers
        (``"readout"``: without training them), and
        ``safety_net_arch`` sizes separate safety networks apart from the reward critics (:class:`SafeSACPolicy`).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: SafeSACPolicy
    # What an asynchronous learner reads of what the actor writes (the recent window of lambda's estimates).
    _async_shared_arrays: ClassVar[tuple[str, ...]] = ("_recent_safeties", "_recent_terminals")
    _async_shared_counters: ClassVar[tuple[str, ...]] = ("_recent_count",)

    def __init__(
        self,
        policy: str | type[SafeSACPolicy],
        env: GymEnv | str,
        safety_key: str | None = None,
        lambda_init: float = 1.0,
        learn_lambda: bool = True,
        lambda_learning_rate: float = 0.005,
        lambda_estimate: str = "critic",
        violation_tolerance: float | None = None,
        safety_window: int = 1000,
        safety_gamma: float | None = None,
        terminal_safety: str = "zero",
        learning: str = "lockstep",
        async_options: AsyncOptions | dict[str, Any] | None = None,
        cost_key: str | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        safety_key, cost_key = signal_keys(safety_key, cost_key)
        if not (np.isfinite(lambda_init) and lambda_init >= 0):
            raise ValueError(f"lambda_init must be a non-negative number, got {lambda_init!r}")
        if not (np.isfinite(lambda_learning_rate) and lambda_learning_rate > 0):
            raise ValueError(f"lambda_learning_rate must be positive, got {lambda_learning_rate!r}")
        if lambda_estimate not in LAMBDA_ESTIMATES:
            raise ValueError(f"lambda_estimate must be one of {LAMBDA_ESTIMATES}, got {lambda_estimate!r}")
        if violation_tolerance is not None and not (
            isinstance(violation_tolerance, (int, float, np.number))
            and not isinstance(violation_tolerance, bool)
            and 0 <= violation_tolerance < 1
        ):
            raise ValueError(f"violation_tolerance must be None or a share in [0, 1), got {violation_tolerance!r}")
        if isinstance(safety_window, bool) or not isinstance(safety_window, (int, np.integer)) or safety_window < 1:
            raise ValueError(f"safety_window must be a positive integer, got {safety_window!r}")
        if safety_gamma is not None and not 0 <= safety_gamma <= 1:
            raise ValueError(f"safety_gamma must be in [0, 1], got {safety_gamma!r}")
        if terminal_safety not in TERMINAL_SAFETIES:
            raise ValueError(f"terminal_safety must be one of {TERMINAL_SAFETIES}, got {terminal_safety!r}")
        if kwargs.get("n_steps", 1) != 1:
            raise ValueError(f"SafeSAC supports 1-step returns only, got n_steps={kwargs['n_steps']!r}")
        if kwargs.get("replay_buffer_class") not in (None, SafetyReplayBuffer):
            raise ValueError(f"SafeSAC needs a SafetyReplayBuffer, got replay_buffer_class={kwargs['replay_buffer_class']!r}")
        kwargs["replay_buffer_class"] = SafetyReplayBuffer
        kwargs["replay_buffer_kwargs"] = {
            **(kwargs.get("replay_buffer_kwargs") or {}),
            "safety_key": safety_key,
            "cost_key": cost_key,
        }
        super().__init__(policy, env, learning=learning, async_options=async_options, _init_setup_model=False, **kwargs)
        self.safety_key, self.cost_key = safety_key, cost_key
        self.lambda_init = float(lambda_init)
        self.learn_lambda = bool(learn_lambda)
        self.lambda_learning_rate = float(lambda_learning_rate)
        self.lambda_estimate = lambda_estimate
        self.violation_tolerance = None if violation_tolerance is None else float(violation_tolerance)
        self.safety_window = int(safety_window)
        self.safety_gamma = safety_gamma
        self.terminal_safety = terminal_safety
        discount = self.gamma if safety_gamma is None else safety_gamma
        if discount >= 1 and (lambda_estimate == "critic" or terminal_safety == "absorbing"):
            raise ValueError(
                f"lambda_estimate={lambda_estimate!r} with terminal_safety={terminal_safety!r} scales the safety "
                "value by (1 - safety discount), which is 0 at a discount of 1: use a discount below 1, got "
                f"safety_gamma={safety_gamma!r}, gamma={self.gamma!r}"
            )
        # The f_s of the learner's last safety_window control steps (a ring; saved with the model, so a resumed
        # run's lambda reads the same window) and how many were ever stored.
        self._recent_safeties = np.zeros(self.safety_window, dtype=np.float32)
        self._recent_terminals = np.zeros(self.safety_window, dtype=bool)  # and whether each ended its episode (a fall)
        self._recent_count = 0
        self.lambda_tensor: th.Tensor | None = None
        self.lambda_optimizer: th.optim.Optimizer | None = None
        self._violations = [0, 0]  # [steps with f_s < 0, steps] since the last log dump
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        # The mark save() leaves in the saved policy_kwargs is for a stock loader's policy, not SafeSAC's (load).
        self.policy_kwargs = {key: value for key, value in self.policy_kwargs.items() if key != SAVED_BY}
        super()._setup_model()
        # lambda itself, not its log as SAC's alpha: a log would let lambda decay towards 0 without end while the
        # constraint holds, and then take as long to climb back when it breaks.
        self.lambda_tensor = th.full((1,), self.lambda_init, device=self.device).requires_grad_(self.learn_lambda)
        if self.learn_lambda:
            self.lambda_optimizer = th.optim.SGD([self.lambda_tensor], lr=self.lambda_learning_rate)

    def save(self, path, exclude=None, include=None) -> None:
        """SB3's ``save``, with the saved ``policy_kwargs`` marked as this class's: stock SB3 (``SAC.load``), which
        cannot restore the safety critic and lambda, fails at once with a message naming ``sb3_safe`` (its policy
        reads the mark) instead of deep in ``set_parameters``; :meth:`load` takes the mark out again."""
        self.policy_kwargs[SAVED_BY] = f"sb3_safe.{type(self).__name__}"
        try:
            super().save(path, exclude=exclude, include=include)
        finally:
            self.policy_kwargs.pop(SAVED_BY, None)

    @property
    def lagrange_multiplier(self) -> float:
        """The current lambda."""
        return float(self.lambda_tensor.item())

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if self.learner is not None:
            return  # asynchronous learning: the learner process takes the gradient steps, not the actor
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)  # lambda keeps its own fixed learning rate

        ent_coef_losses, ent_coefs, actor_losses, critic_losses = [], [], [], []
        safety_losses, safety_values, lambda_losses, lambdas, estimates = [], [], [], [], []

        for gradient_step in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            if self.use_sde:
                self.actor.reset_noise()
            actions_pi, log_prob = self.actor.action_log_prob(replay_data.observations)
            log_prob = log_prob.reshape(-1, 1)

            # Entropy coefficient alpha: exactly SAC's update.
            ent_coef_loss = None
            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                ent_coef_losses.append(ent_coef_loss.item())
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef.item())
            if ent_coef_loss is not None and self.ent_coef_optimizer is not None:
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()

            target_q, target_s = self.td_targets(replay_data, ent_coef)
            current_q, current_s = self.critic.q_and_safety(
                replay_data.observations, replay_data.actions, safety_trains_hidden=False
            )
            critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
            safety_loss = 0.5 * sum(F.mse_loss(s, target_s) for s in current_s)
            critic_losses.append(critic_loss.item())
            safety_losses.append(safety_loss.item())
            # One sum, unweighted, in every safety_critic mode of the policy. Separate networks: each network's
            # gradient is its own loss's, as with separate optimizers. Safety heads on the reward critics
            # (safety_critic="head"): each head's weights still get only their own loss's gradient; the shared hidden
            # layers get the sum, where Q and S weigh by the size of their TD errors. No weight between them: Adam
            # scales each parameter's step by its gradient's running size, so only that ratio matters, and a fixed
            # weight would have to follow the reward's and f_s's scales (the env's reward_scale, the discounts). A
            # "readout" keeps S's gradient out of the shared layers altogether: they learn as SAC's.
            self.critic.optimizer.zero_grad()
            (critic_loss + safety_loss).backward()
            self.critic.optimizer.step()

            # Actor: the paper's policy objective, alpha log pi - Q - lambda S. Its gradient needs the critics'
            # gradient with respect to the actions only: their weights are frozen while the graph is built, so the
            # backward pass skips their gradients, which SB3's SAC computes here and the critic's next zero_grad
            # discards (a third of the critics' share of this backward pass; the actor's gradient is the same).
            with _frozen(self.critic.optimizer):
                q_pi, s_pi = self.critic.q_and_safety(replay_data.observations, actions_pi)
            min_q_pi, _ = th.min(th.cat(q_pi, dim=1), dim=1, keepdim=True)
            safety_pi, _ = th.min(th.cat(s_pi, dim=1), dim=1, keepdim=True)
            lagrange = self.lambda_tensor.detach()
            actor_loss = (ent_coef * log_prob - min_q_pi - lagrange * safety_pi).mean()
            actor_losses.append(actor_loss.item())
            safety_values.append(safety_pi.mean().item())
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            # lambda: dual gradient descent on J(lambda) = lambda E_{rho_pi}[f_s], whose gradient, the estimate of the
            # current policy's E[f_s], is negative (lambda rises) while the constraint is violated; then projected
            # onto lambda >= 0.
            estimate = self._safety_estimate(replay_data.safeties, safety_pi)
            if estimate is not None:
                estimates.append(estimate)
                if self.learn_lambda:
                    # J's gradient is the estimate itself: set, not back-propagated (autograd's pass through a
                    # one-parameter graph cost more than the rest of lambda's step).
                    lambda_losses.append(self.lagrange_multiplier * estimate)
                    self.lambda_tensor.grad = th.full_like(self.lambda_tensor, estimate)
                    self.lambda_optimizer.step()
                    with th.no_grad():
                        self.lambda_tensor.clamp_(min=0.0)
            lambdas.append(self.lagrange_multiplier)

            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        self.logger.record("train/safety_critic_loss", np.mean(safety_losses))
        self.logger.record("train/safety_value", np.mean(safety_values))
        self.logger.record("train/lambda", np.mean(lambdas))
        if ent_coef_losses:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))
        if lambda_losses:
            self.logger.record("train/lambda_loss", np.mean(lambda_losses))
        if estimates:
            self.logger.record("train/lambda_estimate", np.mean(estimates))

    def _safety_estimate(self, batch_safeties: th.Tensor, safety_pi: th.Tensor) -> float | None:
        """The current policy's safety as ``lambda_estimate`` and ``violation_tolerance`` read it: the samples' mean
        or their ``violation_tolerance``-quantile (``None``: no recent step yet)."""
        if self.lambda_estimate == "recent":
            if self._recent_count == 0:
                return None
            samples = self._recent_window()
        elif self.lambda_estimate == "critic":
            samples = (self._per_step_scale() * safety_pi.detach()).cpu().numpy()
        else:
            samples = batch_safeties.cpu().numpy()
        if self.violation_tolerance is None:
            return float(np.mean(samples))
        # The lower delta-quantile: below 0 exactly while a share delta or more of the samples is (numpy's "lower"
        # method takes a sample, not a value interpolated towards a safe neighbour).
        return float(np.quantile(samples, self.violation_tolerance, method="lower"))

    def _per_step_scale(self) -> float:
        """What turns a discounted sum of ``f_s`` into its per-step mean: ``1 - gamma_s (1 - p)``, ``p`` the share of
        recent steps that ended their episode. A sum ``sum_t gamma_s^t f_s`` that ends at a termination of constant
        probability ``p`` per step weighs ``1 / (1 - gamma_s (1 - p))`` steps: ``1 / (1 - gamma_s)`` where episodes
        (almost) never terminate, as a walking robot's falls, and 1 where every step ends one, as a bandit's."""
        safety_gamma = self.gamma if self.safety_gamma is None else self.safety_gamma
        terminals = self._recent_terminals[: min(self._recent_count, self._recent_terminals.size)]
        # An absorbing fall does not end the sum: every sum weighs 1 / (1 - gamma_s) steps.
        ending = float(terminals.mean()) if terminals.size and self.terminal_safety == "zero" else 0.0
        return 1.0 - safety_gamma * (1.0 - ending)

    @property
    def recent_safety(self) -> float | None:
        """The mean ``f_s`` of the last ``safety_window`` control steps (fewer at the start; ``None``: none yet)."""
        if self._recent_count == 0:
            return None
        return float(self._recent_window().mean())

    @property
    def recent_violation_rate(self) -> float | None:
        """The share of the last ``safety_window`` control steps with ``f_s < 0`` (``None``: none yet)."""
        if self._recent_count == 0:
            return None
        return float(np.mean(self._recent_window() < 0))

    def _recent_window(self) -> np.ndarray:
        # The ring's own length, not safety_window: a model loaded with another safety_window keeps its saved ring.
        return self._recent_safeties[: min(self._recent_count, self._recent_safeties.size)]

    @th.no_grad()
    def td_targets(self, replay_data, ent_coef: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """SAC's soft Q target and the safety critic's target for a replay batch.

        Both bootstrap from the target networks at ``a' ~ pi(s')``: ``r + gamma (min Q' - alpha log pi(a'|s'))`` and
        ``f_s + gamma_s S'(s', a')``. A terminal transition (a fall) is not bootstrapped; a truncation is, as the
        buffer's ``dones`` exclude timeouts. The safety target of a terminal transition is ``f_s``
        (``terminal_safety="zero"``) or ``f_s / (1 - gamma_s)``, its ``f_s`` at every step after it
        (``"absorbing"``).
        """
        safety_gamma = self.gamma if self.safety_gamma is None else self.safety_gamma
        next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
        next_qs, next_ss = self.critic_target.q_and_safety(replay_data.next_observations, next_actions)
        next_q, _ = th.min(th.cat(next_qs, dim=1), dim=1, keepdim=True)
        next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
        next_s, _ = th.min(th.cat(next_ss, dim=1), dim=1, keepdim=True)
        not_terminal = 1 - replay_data.dones
        after_a_fall = 0.0
        if self.terminal_safety == "absorbing":  # the fallen state's f_s for ever: sum_{k>=1} gamma_s^k f_s
            after_a_fall = replay_data.dones * safety_gamma / (1 - safety_gamma) * replay_data.safeties
        return (
            replay_data.rewards + not_terminal * self.gamma * next_q,
            replay_data.safeties + not_terminal * safety_gamma * next_s + after_a_fall,
        )

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        last = (replay_buffer.pos - 1) % replay_buffer.buffer_size
        latest = replay_buffer.safeties[last]
        terminal = replay_buffer.dones[last] * (
            1 - getattr(replay_buffer, "timeouts", np.zeros_like(replay_buffer.dones))[last]
        )
        self._violations[0] += int(np.sum(latest < 0))
        self._violations[1] += latest.size
        for safety, ended in zip(np.ravel(latest), np.ravel(terminal)):
            self._recent_safeties[self._recent_count % self._recent_safeties.size] = safety
            self._recent_terminals[self._recent_count % self._recent_terminals.size] = ended > 0
            self._recent_count += 1

    def dump_logs(self) -> None:
        violating, steps = self._violations
        if steps:
            self.logger.record("rollout/safety_violation_rate", violating / steps)
        if self._recent_count:
            self.logger.record("rollout/recent_safety", self.recent_safety)
            self.logger.record("rollout/recent_violation_rate", self.recent_violation_rate)
        self._violations = [0, 0]
        super().dump_logs()

    def learn(
        self: SelfSafeSAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "SafeSAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfSafeSAC:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # The safety critic and its target are in the policy's state dict (inside critic / critic_target), and
        # their optimizer state in critic.optimizer's.
        state_dicts, variables = super()._get_torch_save_params()
        if self.learn_lambda:
            state_dicts = [*state_dicts, "lambda_optimizer"]
        return state_dicts, [*variables, "lambda_tensor"]
