"""The leg model and the Butterworth action filter."""

import numpy as np
import pytest

from minitaur_env.actions import STANDING_EXTENSION, ButterworthFilter, LegModel


def test_filter_gain_is_minus_3_db_at_the_cutoff():
    rate, cutoff = 50.0, 5.0
    filt = ButterworthFilter(cutoff, rate, num_channels=1)
    filt.reset(np.zeros(1))
    t = np.arange(500) / rate
    x = np.sin(2 * np.pi * cutoff * t)
    y = np.array([filt(np.array([v]))[0] for v in x])
    # RMS over whole periods once the transient has died out: sampling at 10 points a period misses the peaks.
    gain_db = 20 * np.log10(np.sqrt(np.mean(y[250:] ** 2) / np.mean(x[250:] ** 2)))
    assert gain_db == pytest.approx(-3.0, abs=0.2)


def test_filter_passes_a_constant_unchanged_from_its_reset_state():
    filt = ButterworthFilter()
    value = np.linspace(0.8, 2.3, 8)
    filt.reset(value)
    for _ in range(20):
        np.testing.assert_allclose(filt(value), value, rtol=0, atol=1e-12)


def test_filter_attenuates_high_frequencies():
    filt = ButterworthFilter(num_channels=1)
    filt.reset(np.zeros(1))
    y = [filt(np.array([(-1.0) ** k]))[0] for k in range(200)]  # 25 Hz, the Nyquist rate
    assert np.abs(y[100:]).max() < 0.05


def test_zero_action_is_the_standing_pose_and_the_map_inverts():
    model = LegModel()
    np.testing.assert_allclose(model.motor_targets(np.zeros(8)), STANDING_EXTENSION)
    action = np.random.default_rng(0).uniform(-1, 1, 8)
    np.testing.assert_allclose(model.action(model.motor_targets(action)), action)
    low, high = model.motor_range
    extremes = [model.motor_targets(np.sign(np.random.default_rng(s).uniform(-1, 1, 8))) for s in range(50)]
    assert np.all(np.array(extremes) >= low - 1e-12) and np.all(np.array(extremes) <= high + 1e-12)


@pytest.mark.parametrize("kwargs", [dict(cutoff_hz=0.0), dict(cutoff_hz=30.0), dict(order=0), dict(sample_rate_hz=-1.0)])
def test_filter_rejects_bad_design(kwargs):
    with pytest.raises(ValueError):
        ButterworthFilter(**kwargs)
