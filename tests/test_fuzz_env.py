"""Property-based tests of the env's input checks (hypothesis): whatever an action or a knob is, the env either works
with it or raises ValueError naming it, having moved nothing.

Derandomized and without an example database, so every run draws the same examples: the suite must not be flaky.
"""

import inspect
import math
import multiprocessing

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import minitaur_env  # noqa: F401  (registers the env)
from minitaur_env.backends.hardware import HardwareBackend
from minitaur_env.tasks import TASKS
from minitaur_env.terrain import TERRAINS
from minitaur_env.workspace import WORKSPACE_PRESETS

FUZZ = settings(derandomize=True, database=None, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --- Actions -------------------------------------------------------------------------------------------------------

_ACTION_SHAPES = st.one_of(st.just((8,)), hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=9))
_ANY_DTYPE = st.one_of(
    hnp.scalar_dtypes(),  # bool, integers, floats, complex, datetime64, timedelta64
    hnp.unicode_string_dtypes(max_len=3),
    hnp.byte_string_dtypes(max_len=3),
)
_FINITE_FLOATS_8 = hnp.floating_dtypes().flatmap(
    lambda dtype: hnp.arrays(dtype, (8,), elements=hnp.from_dtype(dtype, allow_nan=False, allow_infinity=False))
)
_ANYTHING = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(), st.complex_numbers(), st.text(max_size=3), st.just(object())
)
ACTIONS = st.one_of(
    hnp.arrays(_ANY_DTYPE, _ACTION_SHAPES),  # any dtype and shape, NaN, inf and huge values among the floats
    hnp.arrays(hnp.integer_dtypes() | hnp.unsigned_integer_dtypes(), (8,)),  # valid: integers, often far beyond 1
    _FINITE_FLOATS_8,  # valid: finite floats of every width, often huge
    hnp.arrays(np.dtype(object), (8,), elements=_ANYTHING),
    st.lists(st.floats(), min_size=8, max_size=8),  # plain lists of floats, NaN and inf included
    st.lists(_ANYTHING, min_size=7, max_size=9),  # mixed lists: strings, None, complex numbers among numbers
    st.lists(st.lists(st.floats(), max_size=4), min_size=2, max_size=3),  # ragged nestings
    _ANYTHING,
    st.dictionaries(st.text(max_size=2), st.floats(), max_size=3),
)


def steps_by_the_rule(action) -> bool:
    """The rule under test, stated on its own: 8 finite real numbers of an integer or floating dtype step."""
    try:
        array = np.asarray(action)
    except ValueError:  # a ragged nesting
        return False
    if array.dtype.kind not in "iuf" or array.shape != (8,):
        return False
    with np.errstate(over="ignore"):
        return bool(np.all(np.isfinite(array.astype(np.float64))))


@pytest.fixture(scope="module")
def env():
    env = gym.make("MinitaurReal-v0").unwrapped  # the env itself: no wrapper checks or converts anything
    env.reset(seed=0)
    env.step(np.zeros(8, dtype=np.float32))
    yield env
    env.close()


@settings(FUZZ, max_examples=200)
@given(action=ACTIONS)
def test_any_action_steps_finite_and_clipped_or_is_refused_with_nothing_sent(env, action):
    backend = env.backend
    held, time = backend.motor_targets, backend.read_state().time
    if not steps_by_the_rule(action):
        with pytest.raises(ValueError, match="(?s)^action .*nothing was sent to the motors$"):
            env.step(action)
        np.testing.assert_array_equal(backend.motor_targets, held)
        assert backend.read_state().time == time
        return
    obs, reward, terminated, truncated, info = env.step(action)
    assert np.all(np.isfinite(obs)) and math.isfinite(reward) and env.observation_space.contains(obs)
    clipped = np.clip(np.asarray(action).astype(np.float64), -1.0, 1.0).astype(np.float32)
    np.testing.assert_array_equal(obs[12:20], clipped)  # the observed previous action is the clipped one
    targets = backend.motor_targets
    assert np.all(targets >= backend.motor_limits.low) and np.all(targets <= backend.motor_limits.high)
    assert backend.read_state().time > time
    if terminated or truncated:
        env.reset()


# --- Knobs ---------------------------------------------------------------------------------------------------------

NAN_OR_INF = st.sampled_from([math.nan, math.inf, -math.inf])
NOT_A_NUMBER = st.one_of(
    st.none(),
    st.booleans(),  # True is the integer 1 in Python: refused where a number belongs
    st.text(max_size=4),
    st.complex_numbers(allow_nan=False),  # refused even with a zero imaginary part
    st.lists(st.floats(0.1, 1.0), min_size=1, max_size=2),
    st.just(object()),
)


def numbers_outside(low=None, high=None, low_open=False, high_open=False):
    """Finite floats outside [low, high] (with the open ends' bounds themselves), numpy floats among them."""
    parts = []
    if low is not None:  # the filters keep -0.0, which hypothesis draws below 0.0, out of a "< 0" draw
        below = st.floats(max_value=low, allow_nan=False, allow_infinity=False)
        parts.append(below.filter(lambda value: value <= low if low_open else value < low))
    if high is not None:
        above = st.floats(min_value=high, allow_nan=False, allow_infinity=False)
        parts.append(above.filter(lambda value: value >= high if high_open else value > high))
    finite = st.one_of(*parts)
    return st.one_of(finite, finite.map(np.float64), NAN_OR_INF, NOT_A_NUMBER)


NOT_A_COUNT = st.one_of(
    st.integers(max_value=0),
    st.integers(-(2**63), 0).map(np.int64),
    st.floats(allow_nan=True),  # 2.0 is not a count
    NOT_A_NUMBER,
)
NOT_A_PAIR = st.one_of(
    st.none(),
    st.floats(),
    st.text(max_size=4),
    st.lists(st.floats(-3, 3), max_size=4).filter(lambda value: len(value) != 2),
    st.tuples(st.floats(-3, 3), NAN_OR_INF),
    st.tuples(NAN_OR_INF, st.floats(-3, 3)),
    st.tuples(st.booleans(), st.floats(-3, 3)),
    st.tuples(st.text(max_size=2), st.floats(-3, 3)),
    st.dictionaries(st.integers(), st.floats(), min_size=2, max_size=2),  # not ordered numbers
)
NOT_A_NAME = st.one_of(st.none(), st.integers(), st.floats(), st.text(max_size=6), st.lists(st.text(max_size=6), max_size=2))

BAD_KNOBS = {
    "backend": NOT_A_NAME.filter(lambda value: value not in ("sim", "hardware")),
    "terrain": NOT_A_NAME.filter(lambda value: not (isinstance(value, str) and value in TERRAINS)),
    "workspace": st.one_of(
        NOT_A_PAIR,
        st.text(max_size=6).filter(lambda value: value not in WORKSPACE_PRESETS),
        st.tuples(st.floats(max_value=0, allow_nan=False), st.floats(0.5, 5)),
        st.tuples(st.floats(0.5, 5), st.floats(max_value=0, allow_nan=False)),
    ),
    "workspace_center": NOT_A_PAIR,
    "boundary_margin": numbers_outside(low=0.0, high=1.0, high_open=True),  # half the large workspace's width
    "boundary_grace_s": numbers_outside(low=0.0, high=5.0, high_open=True),
    "boundary_turnaround_s": numbers_outside(low=0.0, high=5.0, high_open=True),
    "edge_walk_in_m": numbers_outside(low=0.0),
    "boundary_stopping_s": numbers_outside(low=0.0),
    "turn_stopping_s": numbers_outside(low=0.0),
    "episode_duration_s": numbers_outside(low=0.02),
    "task": st.one_of(
        st.text(max_size=8).filter(lambda value: value not in TASKS),
        st.lists(st.floats(-1, 1), max_size=5).filter(lambda value: len(value) != 3),
        st.tuples(st.floats(-1, 1), st.floats(-1, 1), NAN_OR_INF),
        st.lists(st.booleans(), min_size=3, max_size=3),
        st.lists(st.complex_numbers(allow_nan=False), min_size=3, max_size=3),
        st.lists(st.text(max_size=2), min_size=3, max_size=3),
        st.sampled_from([(0, 0, 0), [0.0, -0.0, 0.0]]),
        st.none(),
        st.floats(),
        st.just(object()),
    ),
    "tasks": st.one_of(
        st.booleans(),
        st.floats(),
        st.integers().filter(lambda value: value not in (2, 4)),
        st.text(max_size=8),
        st.lists(st.sampled_from([*TASKS, "up", 1, None]), max_size=4).filter(
            lambda value: sorted(map(str, value)) not in (sorted(["forward", "backward"]), sorted(TASKS))
        ),
        st.just(object()),
    ),
    "reward_scale": numbers_outside(low=0.0, low_open=True),
    "smoothness_weight": numbers_outside(low=0.0),
    "drift_weight": numbers_outside(low=0.0),
    "history_length": NOT_A_COUNT,
    "swing_range": numbers_outside(low=0.0, high=0.75, low_open=True),
    "extension_range": numbers_outside(low=0.0, high=0.75, low_open=True),
    "filter_cutoff_hz": numbers_outside(low=0.0, high=25.0, low_open=True, high_open=True),  # Nyquist of 50 Hz
    "fall_tilt": numbers_outside(low=np.pi / 6, high=np.pi, low_open=True, high_open=True),
    "fall_height": numbers_outside(low=0.0, low_open=True),
    "kp": numbers_outside(low=0.0, high=5.0, low_open=True),
    "kd": numbers_outside(low=0.0, high=0.5),
    "substeps": NOT_A_COUNT,
    "max_stand_up_attempts": NOT_A_COUNT,
    "manual_reset_time_s": numbers_outside(low=0.0),
    "render_width": NOT_A_COUNT,
    "render_height": NOT_A_COUNT,
}
# Where the part a knob configures checks its range, the message names the part's own argument.
ALSO_NAMED = {"boundary_margin": "boundary margin", "filter_cutoff_hz": "cutoff_hz"}


def assert_names(message: str, name: str, value) -> None:
    assert name in message or ALSO_NAMED.get(name, name) in message, message
    shown = repr(value)
    if len(shown) <= 40 and not isinstance(value, np.ndarray):  # long values are shortened in the message
        assert shown in message or str(value) in message, message


@settings(FUZZ, max_examples=400)
@given(knob=st.one_of(*[st.tuples(st.just(name), values) for name, values in BAD_KNOBS.items()]))
def test_any_bad_knob_raises_value_error_naming_it_and_builds_nothing(knob):
    name, value = knob
    with pytest.raises(ValueError) as raised:
        env = gym.make("MinitaurReal-v0", **{name: value})
        env.close()  # reached only if the env was wrongly built
    assert_names(str(raised.value), name, value)


# --- The hardware backend's options ----------------------------------------------------------------------------------

_KNOWN_OPTIONS = set(inspect.signature(HardwareBackend).parameters)
NOT_A_PORT = st.one_of(
    st.integers(max_value=0),
    st.integers(min_value=65536),
    st.booleans(),
    st.floats(1, 65535),
    st.text(max_size=5),
    st.none(),
)
NOT_AN_ADDRESS = st.one_of(
    st.tuples(st.just("127.0.0.1"), NOT_A_PORT),
    st.tuples(st.one_of(st.none(), st.integers(), st.just("")), st.integers(1, 65535)),
    st.text(max_size=16),
    st.lists(st.just("127.0.0.1"), max_size=3).filter(lambda value: len(value) != 2),
    st.none(),
)
BAD_OPTIONS = st.one_of(
    st.dictionaries(st.text(max_size=12).filter(lambda key: key not in _KNOWN_OPTIONS), st.integers(), min_size=1, max_size=2),
    st.fixed_dictionaries({"robot_address": NOT_AN_ADDRESS}),
    st.fixed_dictionaries({"pose_address": NOT_AN_ADDRESS}),
    st.fixed_dictionaries({"kp": st.floats(0.1, 1)}),
    st.fixed_dictionaries({"kd": st.floats(0, 0.1)}),
    st.fixed_dictionaries({"control_period_s": st.floats(0.001, 1)}),
    *[
        st.fixed_dictionaries({name: numbers_outside(low=0.0, low_open=True)})
        for name in ("state_timeout_s", "pose_timeout_s", "deadline_miss_s", "decision_time_s", "connect_timeout_s")
    ],
    st.fixed_dictionaries({"realtime": st.one_of(st.integers(), st.text(max_size=3), st.none(), st.floats())}),
    st.fixed_dictionaries({"operator": st.one_of(st.integers(), st.text(max_size=3), st.floats())}),
    st.lists(st.tuples(st.just("robot_address"), st.just(("127.0.0.1", 9870))), min_size=1, max_size=1),
    st.text(max_size=8),
)


@settings(FUZZ, max_examples=200)
@given(options=BAD_OPTIONS)
def test_any_bad_backend_options_raise_value_error_before_a_control_process_starts(options):
    with pytest.raises(ValueError) as raised:
        env = gym.make("MinitaurReal-v0", backend="hardware", backend_options=options)
        env.close()  # reached only if the backend was wrongly made
    message = str(raised.value)
    if isinstance(options, dict):
        (key, value), *_ = options.items()
        assert repr(key) in message or key in message, message
    else:
        assert "backend_options must be a dict" in message
    assert multiprocessing.active_children() == []
