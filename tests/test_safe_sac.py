"""SafeSAC: learning under a safety constraint, the Lagrange multiplier, equivalence with SAC, targets, errors."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import MemoryWriter, greedy_action
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger

from bench.constraint_toy import LambdaTrace
from sb3_safe import SafeSAC, SafetyPenaltyWrapper, SafetyReplayBuffer
from sb3_safe.common.buffers import SafetyReplayBufferSamples
from sb3_safe.common.envs import LedgeWalk, LineWalk, RiskyPace, UnsafeBandit
from sb3_safe.safe_sac.policies import SAVED_BY

TINY = dict(learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0)


def test_safe_sac_satisfies_the_constraint_that_sac_breaks():
    # UnsafeBandit: reward a, safety 0.25 - a^2. Unconstrained a -> 1; constrained a -> 0.5 (lambda* = 1).
    kwargs = dict(
        learning_starts=100, batch_size=64, buffer_size=500, learning_rate=1e-3, policy_kwargs=dict(net_arch=[32, 32]), seed=0
    )
    sac = SAC("MlpPolicy", UnsafeBandit(), **kwargs).learn(1500)
    a_sac = greedy_action(sac)
    assert 0.25 - a_sac**2 < -0.1  # stock SAC ends up unsafe

    trace = LambdaTrace()
    safe = SafeSAC("MlpPolicy", UnsafeBandit(), lambda_init=1.0, lambda_learning_rate=1e-2, **kwargs)
    safe.learn(1500, callback=trace)
    a_safe = greedy_action(safe)
    assert 0.25 - a_safe**2 > -0.03  # the constraint holds (to sampling noise) ...
    assert a_safe > 0.3  # ... while it still earns reward
    lambdas = np.array(trace.lambdas)
    assert lambdas.min() >= 0
    assert lambdas.max() > 1.2  # lambda rose while exploration was unsafe
    assert lambdas[-1] < lambdas.max()  # and came down once the policy was safe


@pytest.mark.parametrize("safety, rises", [(-1.0, True), (1.0, False)])
def test_lambda_rises_while_violated_and_falls_to_zero_while_satisfied(safety, rises):
    # The projected dual step itself, on the paper's literal estimate, exact here (f_s is a constant).
    trace = LambdaTrace()
    model = SafeSAC(
        "MlpPolicy", UnsafeBandit(safety=safety), lambda_init=0.5, lambda_learning_rate=1e-2, lambda_estimate="replay", **TINY
    )
    model.learn(300, callback=trace)
    lambdas = np.array(trace.lambdas[TINY["learning_starts"] :])
    steps = np.diff(lambdas)
    if rises:
        assert np.all(steps > 0) and lambdas[-1] > 2.5  # 250 steps of lr * |f_s| = 0.01 each
    else:
        assert np.all(steps <= 0) and lambdas[-1] == 0.0  # projected onto lambda >= 0, never below
    assert lambdas.min() >= 0


def fill_with_random_transitions(model, n=100):
    env = model.get_env()
    obs = env.reset()
    for _ in range(n):
        action = np.array([env.action_space.sample()])
        next_obs, reward, done, infos = env.step(action)
        model.replay_buffer.add(obs, next_obs, action, reward, done, infos)
        obs = next_obs


def test_fixed_lambda_zero_is_plain_sac_on_the_same_batch():
    sac = SAC("MlpPolicy", LineWalk(), **TINY, replay_buffer_class=SafetyReplayBuffer)
    safe = SafeSAC("MlpPolicy", LineWalk(), lambda_init=0.0, learn_lambda=False, **TINY)
    for model in (sac, safe):
        model.set_logger(Logger(folder=None, output_formats=[writer := MemoryWriter()]))
        model.writer = writer
    # The actor and the reward critics start from the same weights (the safety critic is built after them).
    safe.actor.load_state_dict(sac.actor.state_dict())
    for q_sac, q_safe in zip(sac.critic.q_networks, safe.critic.q_networks):
        q_safe.load_state_dict(q_sac.state_dict())
    safe.critic_target.load_state_dict(safe.critic.state_dict())
    np.random.seed(1)
    fill_with_random_transitions(sac)
    safe.replay_buffer.__dict__.update(
        {k: np.copy(v) if isinstance(v, np.ndarray) else v for k, v in sac.replay_buffer.__dict__.items()}
    )
    for model in (sac, safe):
        np.random.seed(2)
        th.manual_seed(3)
        model.train(gradient_steps=3, batch_size=16)
        model.logger.dump()
    for key in ("train/actor_loss", "train/critic_loss", "train/ent_coef"):
        assert safe.writer.rows[-1][key] == pytest.approx(sac.writer.rows[-1][key], rel=1e-5)
    for p_sac, p_safe in zip(sac.actor.parameters(), safe.actor.parameters()):
        th.testing.assert_close(p_safe, p_sac, rtol=1e-5, atol=1e-6)


def test_save_load_round_trips_lambda_safety_critic_and_buffer(tmp_path):
    model = SafeSAC("MlpPolicy", LineWalk(), lambda_init=0.7, lambda_learning_rate=1e-2, **TINY)
    model.learn(150)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = SafeSAC.load(tmp_path / "model.zip", env=LineWalk())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")

    assert loaded.lagrange_multiplier == model.lagrange_multiplier != 0.7
    assert loaded.lambda_optimizer.state_dict() == model.lambda_optimizer.state_dict()
    for a, b in zip(
        model.policy.safety_critic_networks + model.policy.safety_critic_target_networks,
        loaded.policy.safety_critic_networks + loaded.policy.safety_critic_target_networks,
    ):
        for pa, pb in zip(a.parameters(), b.parameters()):
            th.testing.assert_close(pa, pb)
    obs = np.array([[0.3, 0.5], [-0.2, 0.1]], dtype=np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    np.testing.assert_array_equal(loaded.replay_buffer.safeties, model.replay_buffer.safeties)
    assert isinstance(loaded.replay_buffer, SafetyReplayBuffer) and loaded.replay_buffer.pos == 150
    # Learning continues from where it stopped.
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded.num_timesteps == 210 and loaded.replay_buffer.pos == 210


def test_stock_sac_load_of_a_safe_sac_model_fails_naming_sb3_safe_and_safe_sac_load_reads_it(tmp_path):
    model = SafeSAC("MlpPolicy", LineWalk(), **TINY)
    model.learn(60)
    model.save(tmp_path / "safe.zip")
    assert SAVED_BY not in model.policy_kwargs  # the mark is in the file only
    with pytest.raises(TypeError, match=r"saved by sb3_safe\.SafeSAC.*SafeSAC\.load"):
        SAC.load(tmp_path / "safe.zip", env=LineWalk())
    loaded = SafeSAC.load(tmp_path / "safe.zip", env=LineWalk())
    assert SAVED_BY not in loaded.policy_kwargs and loaded.lagrange_multiplier == model.lagrange_multiplier
    loaded.save(tmp_path / "again.zip")
    assert SafeSAC.load(tmp_path / "again.zip").policy_kwargs == model.policy_kwargs


def test_learn_with_progress_bar_and_callbacks():
    trace = LambdaTrace()
    model = SafeSAC("MlpPolicy", LineWalk(), **TINY)
    model.learn(60, callback=trace, progress_bar=True)
    assert len(trace.lambdas) == 60


@pytest.mark.parametrize("terminal_safety", ["zero", "absorbing"])
def test_safety_target_bootstraps_through_truncations_but_not_falls(terminal_safety):
    model = SafeSAC("MlpPolicy", LineWalk(), safety_gamma=0.5, terminal_safety=terminal_safety, **TINY)
    obs = th.zeros((2, 2))
    batch = SafetyReplayBufferSamples(
        observations=obs,
        actions=th.zeros((2, 1)),
        next_observations=th.tensor([[0.4, 0.5], [0.4, 0.5]]),
        dones=th.tensor([[1.0], [0.0]]),  # a fall, then a truncation (the buffer stores timeouts as not done)
        rewards=th.zeros((2, 1)),
        safeties=th.tensor([[-0.3], [-0.3]]),
    )
    th.manual_seed(0)
    _, target_s = model.td_targets(batch, th.tensor(0.1))
    th.manual_seed(0)
    next_actions, _ = model.actor.action_log_prob(batch.next_observations)
    next_s = th.cat(model.critic_target(batch.next_observations, next_actions), dim=1)[:, 2:3]
    # Terminal: f_s alone, or f_s at every step after it too, -0.3 (1 + 0.5 + 0.25 + ...).
    assert target_s[0].item() == pytest.approx(-0.3 if terminal_safety == "zero" else -0.6)
    assert target_s[1].item() == pytest.approx(-0.3 + 0.5 * next_s[1].item())


def test_buffer_stores_truncations_as_timeouts_and_safety_per_transition():
    model = SafeSAC("MlpPolicy", LineWalk(horizon=10), **TINY)
    model.learn(30)
    buffer = model.replay_buffer
    np.testing.assert_array_equal(np.flatnonzero(buffer.dones[:30, 0]), [9, 19, 29])
    assert np.all(buffer.timeouts[[9, 19, 29], 0] == 1)
    # f_s = limit - x, and x is the first observation of the next state.
    np.testing.assert_allclose(buffer.safeties[:30, 0], 1.0 - buffer.next_observations[:30, 0, 0], atol=1e-6)


class NoSafetyInfo(gym.Wrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info.pop("safety")
        return obs, reward, terminated, truncated, info


def test_missing_safety_signal_fails_at_the_first_step():
    model = SafeSAC("MlpPolicy", NoSafetyInfo(LineWalk()), **TINY)
    with pytest.raises(KeyError, match="safety"):
        model.learn(10)
    assert model.replay_buffer.pos == 0


def test_safety_key_is_a_knob():
    class Renamed(gym.Wrapper):
        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            return obs, reward, terminated, truncated, {"tilt_margin": info["safety"]}

    model = SafeSAC("MlpPolicy", Renamed(LineWalk()), safety_key="tilt_margin", **TINY)
    model.learn(5)
    assert model.replay_buffer.safeties[0, 0] != 0


def test_a_cost_in_the_safety_gymnasium_convention_trains_exactly_as_its_negative_safety_signal():
    class Cost(gym.Wrapper):  # Safety-Gymnasium / OmniSafe: a cost, positive where unsafe
        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            return obs, reward, terminated, truncated, {"cost": -info["safety"]}

    # Each made and trained in turn: the seed sets the global generators that a model's training draws from.
    by_safety = SafeSAC("MlpPolicy", UnsafeBandit(), **TINY).learn(300)
    by_cost = SafeSAC("MlpPolicy", Cost(UnsafeBandit()), cost_key="cost", **TINY).learn(300)
    assert by_cost.lagrange_multiplier == by_safety.lagrange_multiplier != by_safety.lambda_init  # moved, the same way
    np.testing.assert_array_equal(by_cost.replay_buffer.safeties, by_safety.replay_buffer.safeties)
    for p_cost, p_safety in zip(by_cost.actor.parameters(), by_safety.actor.parameters()):
        th.testing.assert_close(p_cost, p_safety, rtol=0, atol=0)
    with pytest.raises(ValueError, match="not both"):
        SafeSAC("MlpPolicy", UnsafeBandit(), safety_key="safety", cost_key="cost", **TINY)
    with pytest.raises(KeyError, match="no cost 'cost'"):
        SafeSAC("MlpPolicy", UnsafeBandit(), cost_key="cost", **TINY).learn(5)


def test_logs_the_safety_keys_next_to_sacs():
    model = SafeSAC("MlpPolicy", LineWalk(limit=0.05), **TINY)
    writer = MemoryWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(200, log_interval=2)
    keys = set().union(*writer.rows)
    expected = {
        "train/lambda",
        "train/safety_critic_loss",
        "train/safety_value",
        "rollout/safety_violation_rate",
        "rollout/recent_safety",
        "rollout/recent_violation_rate",
        "train/lambda_estimate",
        "train/critic_loss",
        "train/actor_loss",
        "train/ent_coef",
    }
    assert expected <= keys
    rates = [row["rollout/safety_violation_rate"] for row in writer.rows if "rollout/safety_violation_rate" in row]
    assert all(0 <= rate <= 1 for rate in rates) and max(rates) > 0  # x passes 0.05 in most episodes


@pytest.mark.parametrize(
    "kwargs, named",
    [
        (dict(lambda_init=-1.0), "lambda_init"),
        (dict(lambda_learning_rate=0.0), "lambda_learning_rate"),
        (dict(lambda_estimate="latest"), "lambda_estimate"),
        (dict(violation_tolerance=1.0), "violation_tolerance"),
        (dict(violation_tolerance=-0.01), "violation_tolerance"),
        (dict(violation_tolerance=True), "violation_tolerance"),
        (dict(safety_window=0), "safety_window"),
        (dict(safety_window=True), "safety_window"),
        (dict(lambda_estimate="critic", safety_gamma=1.0), "discount"),
        (dict(lambda_estimate="replay", terminal_safety="absorbing", safety_gamma=1.0), "discount"),
        (dict(terminal_safety="end"), "terminal_safety"),
        (dict(safety_gamma=1.5), "safety_gamma"),
        (dict(n_steps=3), "n_steps"),
        (dict(policy_kwargs=dict(n_safety_critics=0)), "n_safety_critics"),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(kwargs, named):
    with pytest.raises(ValueError, match=named):
        SafeSAC("MlpPolicy", LineWalk(), **kwargs)


def test_twin_safety_critics_use_the_pessimistic_minimum():
    model = SafeSAC("MlpPolicy", LineWalk(), **{**TINY, "policy_kwargs": dict(net_arch=[32, 32], n_safety_critics=2)})
    assert len(model.critic.q_networks) == 4 and len(model.policy.safety_critic_networks) == 2
    model.learn(80)
    assert np.isfinite(model.lagrange_multiplier)


@pytest.mark.parametrize("weight", [0.0, 1.0, 100.0])
def test_safety_penalty_wrapper_adds_exactly_w_fs(weight):
    env, wrapped = LineWalk(), SafetyPenaltyWrapper(LineWalk(), weight)
    env.reset(seed=0)
    wrapped.reset(seed=0)
    for action in ([1.0], [0.5], [-0.3]):
        _, reward, _, _, info = env.step(np.array(action))
        _, wrapped_reward, _, _, wrapped_info = wrapped.step(np.array(action))
        assert wrapped_reward == reward + weight * info["safety"]
        assert wrapped_info["reward_safety"] == weight * info["safety"]


def test_safety_penalty_wrapper_rejects_a_negative_weight():
    with pytest.raises(ValueError, match="-1"):
        SafetyPenaltyWrapper(LineWalk(), -1.0)


class FlipSafety(BaseCallback):
    """From step ``at`` on, the env's safety signal is ``safety``: the current policy turns unsafe."""

    def __init__(self, at: int, safety: float) -> None:
        super().__init__()
        self.at, self.safety = at, safety

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at:
            self.training_env.envs[0].unwrapped.constant_safety = self.safety
        return True


@pytest.mark.parametrize("estimate, rises", [("recent", True), ("replay", False)])
def test_lambda_reads_the_current_policy_where_the_replay_average_is_still_safe(estimate, rises):
    # 600 safe steps (f_s = +1), then 150 unsafe ones (f_s = -1): the buffer's mean stays at +0.6, the last 100
    # steps' is -1 from step 700 on.
    model = SafeSAC(
        "MlpPolicy",
        UnsafeBandit(safety=1.0),
        lambda_init=0.5,
        lambda_learning_rate=1e-2,
        lambda_estimate=estimate,
        safety_window=100,
        **TINY,
    )
    trace = LambdaTrace()
    model.learn(750, callback=[FlipSafety(at=600, safety=-1.0), trace])
    buffer = model.replay_buffer
    assert buffer.safeties[: buffer.size()].mean() > 0.5  # the replay average says: safe
    assert model.recent_safety == -1.0 and model.recent_violation_rate == 1.0
    lambdas = np.array(trace.lambdas)
    assert lambdas[599] == 0.0  # the constraint held for 550 gradient steps: lambda went to 0
    if rises:  # the recent window's mean falls below 0 at step 650, then lambda climbs by 0.01 |mean| per step
        assert np.all(np.diff(lambdas[660:]) > 0) and lambdas[-1] > 0.6
    else:  # the paper's literal reading: lambda stays at 0 while the current policy is unsafe
        assert np.all(lambdas[600:] == 0.0)


def test_the_critic_estimate_is_the_safety_value_on_the_per_step_scale():
    model = SafeSAC("MlpPolicy", LineWalk(), lambda_estimate="critic", safety_gamma=0.9, **TINY)
    values = th.tensor([[2.0], [4.0]])
    assert model._safety_estimate(th.zeros(2, 1), values) == pytest.approx(0.1 * 3.0)  # no step yet: (1 - gamma_s) mean S
    model.learn(100)  # LineWalk's episodes only reach their time limit: nothing terminates
    assert model._safety_estimate(th.zeros(2, 1), values) == pytest.approx(0.1 * 3.0)
    bandit = SafeSAC("MlpPolicy", UnsafeBandit(), lambda_estimate="critic", safety_gamma=0.9, **TINY)
    bandit.learn(100)  # every step ends its episode: S is the step's own f_s
    assert bandit._safety_estimate(th.zeros(2, 1), values) == pytest.approx(3.0)
    absorbing = SafeSAC("MlpPolicy", UnsafeBandit(), safety_gamma=0.9, terminal_safety="absorbing", **TINY)
    absorbing.learn(100)  # S is the step's f_s for ever: 10 f_s
    assert absorbing._safety_estimate(th.zeros(2, 1), values) == pytest.approx(0.1 * 3.0)
    assert SafeSAC("MlpPolicy", UnsafeBandit(), lambda_estimate="replay", **TINY)._safety_estimate(
        th.tensor([[1.0], [-3.0]]), values
    ) == pytest.approx(-1.0)


class RareViolations(BaseCallback):
    """Every ``every``-th step is unsafe (``f_s = -0.1``), the others safe (``+0.2``): the mean stays positive."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every

    def _on_step(self) -> bool:  # the safety of the next step
        unsafe = (self.num_timesteps + 1) % self.every == 0
        self.training_env.envs[0].unwrapped.constant_safety = -0.1 if unsafe else 0.2
        return True


@pytest.mark.parametrize("tolerance, rises", [(0.01, True), (0.1, False), (None, False)])
def test_the_chance_constraint_binds_while_more_steps_violate_than_it_tolerates(tolerance, rises):
    # One step in 20 violates: the mean f_s is +0.185, so the expectation constraint holds and lambda falls to 0;
    # 5 % of the steps break P(f_s < 0) <= 0.01, whose lower 1 % quantile is -0.1 (lambda rises), and keep
    # P(f_s < 0) <= 0.1, whose 10 % quantile is +0.2.
    env = UnsafeBandit(safety=0.2)
    model = SafeSAC(
        "MlpPolicy",
        env,
        lambda_init=0.5,
        lambda_learning_rate=1e-2,
        lambda_estimate="recent",
        violation_tolerance=tolerance,
        safety_window=200,
        **TINY,
    )
    trace = LambdaTrace()
    model.learn(400, callback=[RareViolations(every=20), trace])
    assert model.recent_violation_rate == pytest.approx(0.05) and model.recent_safety > 0.15
    lambdas = np.array(trace.lambdas[TINY["learning_starts"] :])
    if rises:  # by 0.01 x 0.1 per gradient step, from the first step on
        assert np.all(np.diff(lambdas) > 0) and lambdas[-1] == pytest.approx(0.5 + 1e-3 * len(lambdas), rel=0.02)
    else:
        assert lambdas[-1] == 0.0


def test_the_chance_constraint_reads_the_lower_quantile_of_each_estimates_samples():
    values = th.tensor([[0.2]] * 97 + [[-0.3]] * 3)  # 3 % of the samples violate
    replay = SafeSAC("MlpPolicy", UnsafeBandit(), lambda_estimate="replay", violation_tolerance=0.02, **TINY)
    assert replay._safety_estimate(values, th.zeros(100, 1)) == pytest.approx(-0.3)
    critic = SafeSAC("MlpPolicy", UnsafeBandit(), lambda_estimate="critic", violation_tolerance=0.05, safety_gamma=0.9, **TINY)
    assert critic._safety_estimate(th.zeros(100, 1), values / 0.1) == pytest.approx(0.2)  # 5 % tolerated: safe
    every_step = SafeSAC("MlpPolicy", UnsafeBandit(), lambda_estimate="replay", violation_tolerance=0.0, **TINY)
    assert every_step._safety_estimate(values, th.zeros(100, 1)) == pytest.approx(-0.3)  # 0: the worst sample


def test_the_recent_window_survives_save_and_load(tmp_path):
    model = SafeSAC("MlpPolicy", UnsafeBandit(), lambda_estimate="recent", violation_tolerance=0.05, safety_window=64, **TINY)
    model.learn(150)
    model.save(tmp_path / "model")
    loaded = SafeSAC.load(tmp_path / "model", env=UnsafeBandit())
    assert loaded._recent_count == model._recent_count == 150
    np.testing.assert_array_equal(loaded._recent_safeties, model._recent_safeties)
    np.testing.assert_array_equal(loaded._recent_terminals, model._recent_terminals)
    assert model._recent_terminals.any()  # UnsafeBandit's steps all end their episodes
    assert loaded.recent_safety == model.recent_safety and loaded.lambda_estimate == "recent"
    assert loaded.violation_tolerance == 0.05
    assert loaded.lagrange_multiplier == model.lagrange_multiplier


@pytest.mark.slow
def test_the_critic_estimate_keeps_safe_a_learner_whom_the_reward_leads_past_the_ledge():
    # LedgeWalk: random steps stay safe near the start; the reward pulls a learner to x = 2 (mean f_s -1.97) once it
    # can walk. The constrained optimum holds at x = 1.07 (return 48.5). The settings of bench.constraint_ledge.
    from bench.constraint_ledge import SETTINGS, greedy_episode

    model = SafeSAC("MlpPolicy", LedgeWalk(), lambda_estimate="critic", lambda_learning_rate=0.005, seed=2, **SETTINGS)
    model.learn(12_000)
    safety, total = greedy_episode(model, LedgeWalk())
    _, optimum = LedgeWalk().constrained_optimum()
    assert safety >= -0.05 and total >= optimum / 2
    # About the episode-mean constraint's lambda* = 1 / (2 x 1.07) = 0.47, a little above it: the critic estimate is
    # the stricter, discounted mean from each replay state on.
    assert 0.3 < model.lagrange_multiplier < 0.8


def test_risky_pace_falls_as_often_as_its_pace_asks_and_ends_at_its_horizon():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(RiskyPace(), skip_render_check=True)
    env = RiskyPace(hazard=0.05, horizon=50)
    env.reset(seed=0)
    ends, steps = [], 0
    while steps < 20_000:
        _, reward, terminated, truncated, info = env.step(np.array([1.0]))  # the full pace
        steps += 1
        assert reward == 1.0 and info["safety"] == (-2.0 if terminated else 0.2) and info["fell"] == terminated
        if terminated or truncated:
            ends.append(terminated)
            env.reset()
    assert np.sum(ends) / steps == pytest.approx(0.05, rel=0.1)  # a fall every 1 / hazard steps
    env.reset()
    for _ in range(50):
        _, _, terminated, truncated, _ = env.step(np.array([-1.0]))  # standing still never falls
    assert truncated and not terminated


@pytest.mark.slow
@pytest.mark.parametrize("terminal_safety", ["zero", "absorbing"])
def test_a_fall_held_at_every_later_step_makes_the_constraint_bind_where_one_counted_once_does_not(terminal_safety):
    # RiskyPace: the full pace pays best and falls every 20 steps (f_s -2 once, +0.2 upright). Counted once, the falls
    # leave E[f_s] positive at every pace: lambda goes to 0 and the pace rises. Held for ever, the constraint allows
    # paces up to 0.22 only: lambda rises and the pace comes down.
    env = RiskyPace()
    model = SafeSAC(
        "MlpPolicy", env, gamma=0.9, terminal_safety=terminal_safety, learning_starts=200, batch_size=64,
        policy_kwargs=dict(net_arch=[32, 32]), seed=0,
    )  # fmt: skip
    model.learn(4000)
    action, _ = model.predict(np.array([0.5], dtype=np.float32), deterministic=True)
    pace = (float(action[0]) + 1) / 2
    if terminal_safety == "zero":
        assert model.lagrange_multiplier == 0.0 and pace > 0.6
    else:
        assert env.absorbing_limit(0.9) == pytest.approx(2 / 9)
        assert model.lagrange_multiplier > 1.0 and pace < 0.3
