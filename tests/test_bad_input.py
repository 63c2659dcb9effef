"""Bad actions never reach a motor; bad knobs, reset options and backend options raise ValueError naming the value."""

import inspect
import multiprocessing
import re

import gymnasium as gym
import numpy as np
import pytest

from minitaur_env.backends.base import MotorLimits, check_motor_targets
from minitaur_env.backends.hardware import HardwareBackend
from minitaur_env.backends.sim import MotorModel, PyBulletBackend
from minitaur_env.env import MinitaurRealEnv
from minitaur_env.terrain import get_terrain

BAD_ACTIONS = {
    "nan": np.full(8, np.nan),
    "inf": np.r_[np.zeros(7), np.inf],
    "short": np.zeros(7),
    "2d": np.zeros((2, 8)),
    "long": np.zeros(9),
    "strings": np.array(["0.5"] * 8),
    "string": "0.5",
    "bytes": np.zeros(8, dtype="S1"),
    "complex": np.zeros(8, dtype=complex),
    "objects": np.array([object()] * 8),
    "none_among_numbers": [0.0] * 7 + [None],
    "bools": np.ones(8, dtype=bool),
    "ragged": [[0.0] * 4, [0.0] * 3],
    "dates": np.zeros(8, dtype="datetime64[s]"),
    "int_beyond_int64": [10**30] * 8,
    "long_double_beyond_float64": np.full(8, np.longdouble(10) ** 400),
}


@pytest.mark.parametrize("action", BAD_ACTIONS.values(), ids=BAD_ACTIONS.keys())
def test_bad_actions_raise_and_nothing_reaches_the_motors(make_env, action):
    env = make_env()
    env.reset(seed=0)
    env.step(np.zeros(8, dtype=np.float32))  # motor targets of the env's own, not the reset's standing pose
    backend = env.unwrapped.backend
    held, time = backend.motor_targets, backend.read_state().time
    with pytest.raises(ValueError, match="action.*nothing was sent to the motors"):
        env.step(action)
    np.testing.assert_array_equal(backend.motor_targets, held)
    assert backend.read_state().time == time  # no time passed either


def test_integer_and_huge_finite_actions_are_real_numbers_and_clipped(make_env):
    env = make_env()
    env.reset(seed=0)
    obs, reward, *_ = env.step(np.array([2, -3, 0, 1, 0, 0, 0, -1], dtype=np.int16))
    np.testing.assert_array_equal(obs[12:20], [1, -1, 0, 1, 0, 0, 0, -1])
    obs, reward, *_ = env.step([1e300, -1e300, 0.25, 0, 0, 0, 0, np.finfo(np.float64).max])
    np.testing.assert_array_equal(obs[12:20], [1, -1, 0.25, 0, 0, 0, 0, 1])
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)


def test_out_of_range_actions_are_clipped(make_env):
    env = make_env()
    env.reset(seed=0)
    obs, *_ = env.step(np.array([5.0, -5.0, 0.5, 0, 0, 0, 0, -2.0]))
    np.testing.assert_allclose(obs[12:20], [1.0, -1.0, 0.5, 0, 0, 0, 0, -1.0])
    low, high = env.unwrapped.backend.motor_limits.low, env.unwrapped.backend.motor_limits.high
    assert np.all(env.unwrapped.backend.motor_targets >= low) and np.all(env.unwrapped.backend.motor_targets <= high)


@pytest.mark.parametrize("targets", [np.full(8, np.nan), np.full(8, 10.0), np.zeros(3)])
def test_backend_refuses_unsafe_motor_targets(targets):
    with pytest.raises(ValueError, match="motor targets"):
        check_motor_targets(targets, MotorLimits())


@pytest.mark.parametrize(
    "kwargs, named",
    [
        (dict(terrain="ice"), "ice"),
        (dict(terrain=["flat"]), "terrain"),
        (dict(task="sideways"), "sideways"),
        (dict(task=[0.0, 0.0, 0.0]), "task vector"),
        (dict(task=[1.0, np.nan, 0.0]), "task vector.*nan"),
        (dict(task=[True, False, False]), "task vector.*bool"),
        (dict(task=[1j, 0, 0]), "task vector.*complex"),
        (dict(task=None), "task vector.*None"),
        (dict(workspace=(0.0, 2.0)), "0.0"),
        (dict(workspace=(5.0, -1.0)), "-1.0"),
        (dict(workspace=(5.0,)), "workspace"),
        (dict(workspace=5.0), "workspace.*5.0"),
        (dict(workspace=(np.inf, 2.0)), "workspace.*inf"),
        (dict(workspace_center=(np.nan, 0.0)), "workspace_center.*nan"),
        (dict(workspace_center="middle"), "workspace_center.*middle"),
        (dict(workspace_center=(0.0, 0.0, 0.0)), "workspace_center"),
        (dict(episode_duration_s=0), "episode_duration_s"),
        (dict(episode_duration_s=np.inf), "episode_duration_s.*inf"),
        (dict(boundary_margin=1.5), "1.5"),
        (dict(boundary_margin="0.2"), "boundary_margin.*'0.2'"),
        (dict(boundary_grace_s=np.nan), "boundary_grace_s.*nan"),
        (dict(boundary_stopping_s=-np.inf), "boundary_stopping_s.*-inf"),
        (dict(backend="ros"), "ros"),
        (dict(backend=None), "backend.*None"),
        (dict(fall_tilt=0.1), "0.1"),
        (dict(fall_tilt="steep"), "fall_tilt.*steep"),
        (dict(fall_height=np.nan), "fall_height.*nan"),
        (dict(kp=-1.0), "kp"),
        (dict(kp=np.inf), "kp.*inf"),
        (dict(kp=np.nan), "kp.*nan"),
        (dict(kp=6.0), "kp.*6.0"),
        (dict(kp=True), "kp.*True"),
        (dict(kd=np.nan), "kd.*nan"),
        (dict(kd=np.inf), "kd.*inf"),
        (dict(kd=-0.001), "kd.*-0.001"),
        (dict(kd=1 + 0j), "kd.*1\\+0j"),
        (dict(substeps=0), "substeps"),
        (dict(substeps=True), "substeps.*True"),
        (dict(substeps=2.0), "substeps.*2.0"),
        (dict(max_stand_up_attempts=True), "max_stand_up_attempts.*True"),
        (dict(max_stand_up_attempts=1.5), "max_stand_up_attempts.*1.5"),
        (dict(manual_reset_time_s=np.inf), "manual_reset_time_s.*inf"),
        (dict(manual_reset_time_s=np.nan), "manual_reset_time_s.*nan"),
        (dict(manual_reset_time_s=-1.0), "manual_reset_time_s.*-1.0"),
        (dict(swing_range=2.0), "swing_range"),
        (dict(extension_range="wide"), "extension_range.*wide"),
        (dict(filter_cutoff_hz=30.0), "cutoff_hz.*30.0"),
        (dict(filter_cutoff_hz=None), "filter_cutoff_hz.*None"),
        (dict(reward_scale=0.0), "reward_scale"),
        (dict(reward_scale=np.inf), "reward_scale.*inf"),
        (dict(smoothness_weight=np.nan), "smoothness_weight.*nan"),
        (dict(drift_weight=-1.0), "drift_weight"),
        (dict(history_length=0), "history_length"),
        (dict(history_length=True), "history_length.*True"),
        (dict(history_length=6.0), "history_length.*6.0"),
        (dict(tasks=True), "tasks.*True"),
        (dict(tasks=2.0), "tasks.*2.0"),
        (dict(tasks=3), "tasks.*3"),
        (dict(tasks="forward"), "tasks.*forward"),
        (dict(tasks=["forward", 2]), "tasks.*2"),
        (dict(render_width=2.0), "render_width.*2.0"),
        (dict(render_height=True), "render_height.*True"),
        (dict(render_width=0), "render_width.*0"),
    ],
    ids=lambda value: None if isinstance(value, str) else "-".join(f"{k}={v!r}" for k, v in value.items()),
)
def test_bad_knobs_raise_value_error_naming_the_value(kwargs, named):
    with pytest.raises(ValueError, match=named):
        gym.make("MinitaurReal-v0", **kwargs)


def test_unusual_but_valid_knob_types_are_accepted(make_env):
    """numpy scalars and arrays, ints for floats, a task set by name: what a config file or numpy code gives."""
    env = make_env(
        workspace=np.array([2.0, 1.4]),
        workspace_center=[0.5, -0.5],
        boundary_margin=np.float32(0.1),
        episode_duration_s=2,
        task=np.array([0, 1, 0]),
        tasks=("backward", "forward"),
        kp=np.float64(0.6),
        kd=0,
        substeps=np.int64(2),
        history_length=np.int32(3),
        max_stand_up_attempts=np.uint8(2),
    ).unwrapped
    assert env.tasks == ("forward", "backward") and env.backend.substeps == 2
    assert env.workspace.length == 2.0 and env.workspace.center == (0.5, -0.5)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3 * 20,)
    assert make_env(tasks=np.int64(4)).unwrapped.tasks == ("forward", "backward", "left", "right")


@pytest.mark.parametrize(
    "options, named",
    [
        ([("task", "forward")], "reset options must be a dict"),
        ("forward", "reset options.*'forward'"),
        ({"tusk": "forward"}, "unknown reset options key.*'tusk'.*known: task"),
        ({"task": "forward", "seed": 3}, "'seed'"),
        ({"task": "sideways"}, "sideways"),
        ({"task": [True, False, False]}, "bool"),
    ],
)
def test_bad_reset_options_raise_before_anything_happens(make_env, options, named):
    env = make_env(task="backward")
    env.reset(seed=0)
    env.step(np.full(8, 0.3, dtype=np.float32))
    backend = env.unwrapped.backend
    state, held, effort = backend.read_state(), backend.motor_targets, env.unwrapped.human_effort.as_dict()
    with pytest.raises(ValueError, match=named):
        env.reset(options=options)
    after = backend.read_state()
    assert after.time == state.time and env.unwrapped.human_effort.as_dict() == effort
    np.testing.assert_array_equal(after.position, state.position)
    np.testing.assert_array_equal(backend.motor_targets, held)
    np.testing.assert_array_equal(env.unwrapped.task, [-1.0, 0.0, 0.0])  # the task did not change either


@pytest.mark.parametrize(
    "options, named",
    [
        ({"nonsense": 1}, "unknown backend_options key.*'nonsense'.*known: robot_address, pose_address"),
        ({"robot_adress": ("127.0.0.1", 9870)}, "'robot_adress'"),
        ({"kp": 1.0}, "backend_options cannot set 'kp'.*knobs"),
        ({"control_period_s": 0.01}, "control_period_s"),
        ([("robot_address", ("127.0.0.1", 9870))], "backend_options must be a dict"),
        ({"robot_address": ("127.0.0.1", 0)}, "robot_address.*1-65535.*0\\)"),
        ({"robot_address": ("127.0.0.1", 65536)}, "robot_address.*65536"),
        ({"pose_address": ("127.0.0.1", -1)}, "pose_address.*-1"),
        ({"pose_address": ("127.0.0.1", True)}, "pose_address.*True"),
        ({"robot_address": ("127.0.0.1", "9870")}, "robot_address.*'9870'"),
        ({"robot_address": ("127.0.0.1", 9870.0)}, "robot_address.*9870.0"),
        ({"robot_address": "127.0.0.1:9870"}, "robot_address.*'127.0.0.1:9870'"),
        ({"robot_address": (2130706433, 9870)}, "robot_address.*2130706433"),
        ({"robot_address": ("", 9870)}, "robot_address"),
        ({"state_timeout_s": np.nan}, "state_timeout_s.*nan"),
        ({"connect_timeout_s": "2"}, "connect_timeout_s.*'2'"),
        ({"realtime": "no"}, "realtime.*'no'"),
        ({"operator": "bob"}, "operator.*'bob'"),
        ({"motor_limits": (-1.0, 1.0)}, "motor_limits"),
    ],
)
def test_bad_backend_options_raise_before_a_control_process_starts(options, named):
    with pytest.raises(ValueError, match=named):
        gym.make("MinitaurReal-v0", backend="hardware", backend_options=options)
    assert multiprocessing.active_children() == []


def test_unknown_backend_options_list_every_argument_of_the_hardware_backend():
    """The known keys come from HardwareBackend's signature: a new argument there is a known key with no list to edit."""
    with pytest.raises(ValueError) as raised:
        gym.make("MinitaurReal-v0", backend="hardware", backend_options={"nonsense": 1})
    known = re.search(r"known: (.*)$", str(raised.value)).group(1).split(", ")
    arguments = [
        name for name in inspect.signature(HardwareBackend).parameters if name not in ("kp", "kd", "control_period_s")
    ]
    assert known == arguments and "connect_timeout_s" in known


@pytest.mark.parametrize("port", [0, 65536, True, "9870", 9870.0, None])
def test_the_hardware_backend_refuses_bad_ports_itself(port):
    with pytest.raises(ValueError, match="robot_address"):
        HardwareBackend(robot_address=("127.0.0.1", port), connect_timeout_s=0.1)
    with pytest.raises(ValueError, match="pose_address"):
        HardwareBackend(pose_address=("127.0.0.1", port), connect_timeout_s=0.1)
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize(
    "kwargs, named",
    [(dict(kp=np.inf), "kp.*inf"), (dict(kd=np.nan), "kd.*nan"), (dict(kd=np.inf), "kd.*inf"), (dict(kp="0.5"), "kp")],
)
def test_the_motor_model_refuses_non_finite_gains(kwargs, named):
    with pytest.raises(ValueError, match=named):
        MotorModel(**kwargs)


@pytest.mark.parametrize(
    "kwargs, named",
    [(dict(substeps=True), "substeps.*True"), (dict(manual_reset_time_s=np.inf), "manual_reset_time_s.*inf")],
)
def test_the_sim_backend_refuses_bools_for_counts_and_non_finite_times(kwargs, named):
    with pytest.raises(ValueError, match=named):
        PyBulletBackend(get_terrain("flat"), **kwargs)


def test_unsupported_render_mode_names_itself():
    # Directly: gym.make would warn first, or wrap "human" in its HumanRendering wrapper.
    with pytest.raises(ValueError, match="ansi"):
        MinitaurRealEnv(render_mode="ansi")


def test_step_before_reset_is_an_error(make_env):
    env = make_env()
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(8))
