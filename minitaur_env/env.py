"""``MinitaurReal-v0``: the Minitaur learning to walk with minimal human effort (Ha et al., CoRL 2020)."""

from __future__ import annotations

import dataclasses
import json
import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from minitaur_env import _validation
from minitaur_env.actions import ButterworthFilter, LegModel
from minitaur_env.backends.base import Outline, RobotBackend, RobotState, StandUpResult
from minitaur_env.backends.hardware import HardwareBackend, LinkLost
from minitaur_env.backends.sim import MotorModel, PyBulletBackend
from minitaur_env.effort import HumanEffort
from minitaur_env.hardware.protocol import MAX_KD, MAX_KP
from minitaur_env.robot import CONTROL_FREQUENCY_HZ, CONTROL_PERIOD_S, GYRO_RANGE_RAD_S, NUM_MOTORS, safety_signal, torso_tilt
from minitaur_env.scheduler import BACK_IN, FOUR_TASKS, SCHEDULERS, RoomScheduler, centre_bearing, schedule_task, task_set
from minitaur_env.standup import StandUpController
from minitaur_env.tasks import task_name, task_reward_terms, task_vector, to_frame, wrap_angle
from minitaur_env.terrain import get_terrain
from minitaur_env.trot import trot
from minitaur_env.workspace import EDGE_STRIP_M, Workspace, workspace_size

BACKENDS = ("sim", "hardware")
#: How far (m) inside the band's fixed margin the scripted walk in (``edge_walk_in_s``) takes the robot by default
#: (``edge_walk_in_m``).
WALK_IN_PAST_BAND_M = 0.05
#: Keyword arguments of the hardware backend that the env sets itself, and why they are not ``backend_options``.
_RESERVED_BACKEND_OPTIONS = {
    "kp": "the PD gains are the env's knobs kp and kd",
    "kd": "the PD gains are the env's knobs kp and kd",
    "control_period_s": f"the env's control period is fixed at {CONTROL_PERIOD_S} s",
}
#: Keyword arguments of the room scheduler that the env sets itself.
_SET_BY_THE_ENV = {
    "workspace": "the scheduler's workspace is the env's (workspace, boundary_margin, boundary_stopping_s)",
    "episode_duration_s": "the scheduler's episodes are the env's (episode_duration_s)",
}


def make_room_scheduler(
    workspace: Workspace, episode_duration_s: float, room_scheduler_kwargs: Mapping[str, Any] | None
) -> RoomScheduler:
    """The room scheduler of an env with ``workspace`` and ``episode_duration_s``, with the knobs of its
    ``room_scheduler_kwargs``.

    :raises ValueError: for a non-mapping, an unknown knob, one the env sets, or a bad value, naming it
    """
    knobs = _validation.options(
        "room_scheduler_kwargs", room_scheduler_kwargs, _validation.keyword_names(RoomScheduler), _SET_BY_THE_ENV
    )
    return RoomScheduler(workspace, episode_duration_s, **knobs)


#: The keys ``reset(options=...)`` knows.
RESET_OPTIONS = ("task",)
#: Times a reset asks the operator to restore a lost link before it gives up.
MAX_LINK_RESTORES = 3
# Per control step: 8 motor angles, IMU roll, pitch, roll rate, pitch rate, the 8 numbers of the previous action.
FRAME_SIZE = NUM_MOTORS + 4 + NUM_MOTORS
_FRAME_HIGH = np.concatenate(
    [np.full(NUM_MOTORS, np.pi), [np.pi, np.pi / 2, GYRO_RANGE_RAD_S, GYRO_RANGE_RAD_S], np.ones(NUM_MOTORS)]
).astype(np.float32)


@dataclasses.dataclass
class _Recovery:
    """What one reset did to make the robot ready, across the tries that lost links interrupted: the last kind of
    recovery (``continue``: none), its time (s) and the stand-up attempts."""

    kind: str = "continue"
    elapsed: float = 0.0
    attempts: int = 0

    def count(self, kind: str, elapsed: float, attempts: int = 0) -> None:
        self.kind, self.elapsed, self.attempts = kind, self.elapsed + elapsed, self.attempts + attempts


#: The colours of the boundary and of the band's inner edge in rendered frames.
BOUNDARY_COLOUR, BAND_COLOUR = (230, 20, 20), (255, 150, 0)


def workspace_outlines(workspace: Workspace) -> list[Outline]:
    """The boundary, and the inner edge of the boundary band, as rectangles to draw into frames."""
    low, high = workspace.bounds
    outlines = []
    for inset, colour in ((0.0, BOUNDARY_COLOUR), (workspace.margin, BAND_COLOUR)):
        (x0, y0), (x1, y1) = low + inset, high - inset
        if x0 < x1 and y0 < y1:
            outlines.append((np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), colour))
    return outlines


class MinitaurRealEnv(gym.Env):
    """
    ## Description

    A Minitaur quadruped learns a locomotion task on the robot itself, as in *Learning to Walk in the
    Real World with Minimal Human Effort* (Ha et al., CoRL 2020). The robot is never teleported: an
    episode starts where the last one left it, a fall is followed by the scripted stand-up controller,
    and only a robot outside the workspace or a failed stand-up needs a *manual reset*, which is
    counted (:class:`~minitaur_env.effort.HumanEffort`, ``env.unwrapped.human_effort``).

    One control step (50 Hz): action -> leg model -> first-order Butterworth low-pass (5 Hz) ->
    target motor angles -> PD control with low gains -> one control period of the backend.

    ## Action Space

    ``Box(-1, 1, (8,))``: the leg model's swing of each leg (front-left, back-left, front-right,
    back-right; +-``swing_range`` rad, positive forward) and its extension (+-``extension_range`` rad,
    positive longer) around the standing pose; zero stands. Finite values outside [-1, 1] are clipped.
    Anything but 8 finite real numbers (integer or floating dtype) raises ``ValueError`` and nothing reaches the
    motors: NaN, inf, a wrong shape, and strings, objects, complex numbers or bools, refused before any conversion.

    ## Observation Space

    ``Box((history_length * 20,))``, the last ``history_length`` control steps, newest first
    (``obs.reshape(history_length, 20)[k]`` is ``k`` steps ago). Each step holds the 8 motor angles
    (rad, wrapped to [-pi, pi]), IMU roll and pitch (rad), roll and pitch rates (rad/s, saturating at a
    gyro's +-2000 deg/s) and the previous action (8). Torso position and yaw are not observed.

    ## Rewards

    For the task vector ``w`` (equation (reward) of the paper), times ``reward_scale``::

        [w1, w2] . R0^-1 (x_t - x_{t-1}) + w3 (yaw_t - yaw_{t-1}) - smoothness_weight |a_dd|^2

    ``R0`` is the torso's yaw rotation when the episode began, ``a_dd`` the second difference of the
    desired motor angles (rad per step^2). ``info`` carries ``reward_displacement``, ``reward_turn``,
    ``reward_smoothness`` and ``reward_drift`` (costs, <= 0; the drift cost is 0 unless ``drift_weight`` is
    set), the safety signal ``safety`` =
    ``min(pi/12 - |pitch|, pi/6 - |roll|)`` (positive is safe), the task-frame velocities
    ``forward_velocity``, ``lateral_velocity`` (m/s), ``yaw_rate`` (rad/s), and ``x``, ``y``, ``yaw``.

    ## Starting State

    The first reset (and any reset with a ``seed``, which restarts the simulation) places the robot
    standing at the workspace centre facing +x. Every other reset keeps the robot where it is and
    re-anchors the task frame (x0, R0); a fallen robot first runs the stand-up controller; a robot
    outside the workspace, or one that failed to stand up, gets a manual reset to the centre.
    ``reset(options={"task": ...})`` changes the task for the coming episode (``options`` is ``None`` or a dict;
    another key raises ``ValueError``). The reset ``info``
    says what happened (``reset_kind``, ``reset_time_s``) and carries the ``human_effort`` counters.
    A new env that takes up a checkpointed run (:meth:`restore_resume_state`) starts where that run's robot
    stood, its counters and task going on, with ``reset_kind="resume"`` and nothing counted; a real robot that
    fell or was moved out of the workspace while the trainer was down is first recovered, counted, as after any
    episode (``reset_kind`` then says how).

    ## Episode End

    - Termination: a fall, the torso tilted past ``fall_tilt`` or lower than ``fall_height`` above the ground.
    - Truncation (the critics bootstrap): the time limit ``episode_duration_s``; the robot within
      ``boundary_margin`` of the workspace boundary and moving outward; the robot outside the workspace.
      ``info["truncation_reason"]`` is ``"time_limit"``, ``"boundary"`` or ``"out_of_workspace"`` (and ``"reoriented"``
      for the room scheduler's turns).

    ## Arguments

    - ``backend``: ``"sim"`` (PyBullet, default) or ``"hardware"`` (the real robot over the network:
      :class:`~minitaur_env.backends.hardware.HardwareBackend`, configured by ``backend_options``).
    - ``backend_options``: keyword arguments of the hardware backend (``robot_address``, ``pose_address``,
      ``operator``, ``key_file``, ``bind_address``, timeouts; the names of its signature, less ``kp``, ``kd`` and
      ``control_period_s``, which the env sets); only with ``backend="hardware"``. A lost link (stale state or pose,
      emergency stop) ends the episode as ``truncated`` with ``info["truncation_reason"]`` naming it; one lost
      during a reset is counted (``link_losses``) and the operator hook is asked to restore it (or to clear the
      emergency stop), up to 3 times, the time they took charged to ``link_restore_time_s``.
    - ``terrain``: ``"flat"``, ``"mattress"`` (soft gel foam, 4 cm) or ``"doormat"`` (rubber, 1.5 cm crevices).
    - ``workspace``: (length along x, width along y) in m, or a preset of the paper: ``"small"`` (1.2 x 0.8),
      ``"medium"`` (2.0 x 1.4), ``"large"`` (5.0 x 2.0, the default); ``workspace_center``.
    - ``boundary_margin``: m, default 0.2.
    - ``boundary_grace_s``: s, default 0.2: no early termination in an episode's first 0.2 s, while the robot
      still coasts on the last episode's momentum and the new task's gait takes over, except within
      ``EDGE_STRIP_M`` (0.1 m) of the edge (a manual reset still follows if it leaves the workspace).
    - ``boundary_turnaround_s``: s, default 0 (the grace steps only): a walk that heads clearly back in across the
      edges whose band it is in (its task's direction at the start, ``sin 20 deg`` or more of it inwards) is not
      stopped there for moving outward in its first ``boundary_turnaround_s`` either, except within
      ``EDGE_STRIP_M`` of the edge: a fast gait takes longer than the grace steps to turn round from the last
      episode's momentum, and stopped as it did, its walk back in never began (the README's Autonomy section).
    - ``boundary_stopping_s``: s, default 0 (the paper's fixed band): the band widens by the distance the robot
      covers outward in this time, room for a fast gait to turn round (``train.train`` uses 0.3).
    - ``turn_stopping_s``: s, default 0 (not the paper's): a room-scheduler turn, which goes on in the band while its
      torso moves outwards, is stopped where its velocity would carry it into the ``EDGE_STRIP_M`` strip by the edge
      within this time, not only in the strip, and is halted there as in the strip (``edge_halt_s``): a learned turn
      that travels fast was over the edge before the halt held it (the README's Autonomy section).
    - ``edge_halt_s``: s, default 0 (the paper: the robot walks on into the next episode): after an episode the band
      ended within ``EDGE_STRIP_M`` of the edge, the robot stands and is held until it is at rest, for at most this
      long, before the next episode (reset ``info["reset_kind"]`` ``"edge_halt"``, counted in ``human_effort``'s
      ``edge_halts`` and ``edge_halt_time_s``; ``train.train`` uses 1.0). A robot stopped as it tipped over and
      falling while held counts as a fall and is stood up.
    - ``edge_walk_in_s``: s, default 0 (not the paper's): after such a halt (none without ``edge_halt_s``), the scripted trot
      (:mod:`minitaur_env.trot`) walks the robot, the way along its heading line with more room, until it is
      ``edge_walk_in_m`` (default ``WALK_IN_PAST_BAND_M``, 0.05 m) inside the band's fixed margin, and never more than
      half the way from there to the narrower axis' centre line, for at most this long, and it is halted again
      (counted in ``edge_walk_ins``, its time in ``edge_halt_time_s``; ``train.train`` uses 4.0 s and the default
      distance). An early gait has no way back in from the edge.
    - ``edge_walk_in_widens``: default ``False``: with it, the walk in goes ``edge_walk_in_m`` past the band as wide
      as ``boundary_stopping_s`` makes it for the speed the robot was stopped at, not past the fixed margin (the
      same cap): a walk in to the fixed band left a fast gait inside its own widened band, stopped there again.
    - ``band_tolerance_m``: m, default 0 (the paper: any outward motion): in the band outside ``EDGE_STRIP_M`` of
      the edge, a walk that heads clearly back in across the edges whose band it is in (as ``boundary_turnaround_s``
      judges it) is stopped for moving outward only once it stands more than this further out across one of them
      than where the episode began; less than the band's margin. A slow gait's sway moves it outward at some step of
      any walk, and walks heading back in from the band were stopped there after the grace steps, again and again
      (the README's Autonomy section). A walk along an edge or out is stopped as without it: with the tolerance for
      every walk, the robot walked along a side in the band.
    - ``edge_tolerance_m``: m, default 0 (as in the rest of the band: any outward motion): within ``EDGE_STRIP_M`` of
      the edge an episode is stopped once the robot stands more than this further out than where the episode began,
      or more than half the way from there to the edge (``train.train`` uses 0.01).
    - ``episode_duration_s``: default 5.0 (250 control steps), shorter than a stand-up on the robot.
    - ``task``: ``"forward"``, ``"backward"``, ``"left"``, ``"right"`` or a vector [w1, w2, w3].
    - ``tasks``: ``None`` (the task stays fixed: the paper's single-task baseline), ``2`` (forward, backward) or
      ``4`` (and turn left, turn right): at every reset the scheduler picks the task whose sector of directions
      holds the workspace centre, seen from the robot (reset ``info["task"]``, ``"task_switched"``); within
      ``boundary_margin`` of an edge, the point straight back in across it
      (:meth:`~minitaur_env.workspace.Workspace.scheduling_goal`).
    - ``scheduler``: ``"paper"`` (the rule above, the default) or ``"room"`` (``tasks=4`` only; not the paper's:
      :class:`~minitaur_env.scheduler.RoomScheduler`): walk, the way along the heading line with more room, where
      the walk a gait covers in an episode fits before the band; else turn towards the line with the most room, and
      end the turn there (``info["truncation_reason"]`` ``"reoriented"``). ``room_scheduler_kwargs``: its knobs
      (:class:`~minitaur_env.scheduler.RoomScheduler`'s keywords, ``None``: its defaults).
    - ``reward_scale``, ``smoothness_weight`` (0.001), ``history_length`` (6).
    - ``drift_weight`` (0): an optional cost, not in the paper, on displacement across the task's walking direction
      (``info["reward_drift"]``), against gaits that drift sideways out of the workspace; none for the turns.
    - ``heading_weight`` (0): an optional cost, not in the paper, per rad of a walking task's heading change
      (``info["reward_heading"]``), against gaits that veer off their heading line into a side; none for the turns.
    - ``swing_range``, ``extension_range``: the leg model's reach (rad), 0.5 each.
    - ``filter_cutoff_hz``: the action filter's cutoff, 5 Hz.
    - ``fall_tilt`` (rad, pi/4), ``fall_height`` (m, 0.08).
    - ``kp``, ``kd``: PD gains in duty cycle per rad and per rad/s, the paper's 0.5 and 0.005; within what a command
      to the robot can carry, (0, 5] and [0, 0.5], in sim too.
    - ``substeps``: physics steps per control step (sim), 5.
    - ``max_stand_up_attempts`` (3), ``manual_reset_time_s``: time charged per manual reset in sim (30 s).
    - ``render_mode``: ``None`` or ``"rgb_array"`` (a camera that follows the robot); ``render_width``, ``render_height``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(CONTROL_FREQUENCY_HZ)}
    _spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The spec ``gymnasium.make`` gave, declaring the horizon: ``max_episode_steps`` is the env's own time limit
        (``episode_duration_s``), which the env keeps itself, counting its truncations as effort. The registration
        declares none, so ``make`` adds no ``TimeLimit`` (one of a fixed length would cut episodes of another
        ``episode_duration_s``); tools that read the horizon (``TimeAwareObservation``) find it here."""
        return self._spec

    @spec.setter
    def spec(self, spec: EnvSpec | None) -> None:
        if spec is not None and spec.max_episode_steps is None:
            spec = dataclasses.replace(spec, max_episode_steps=self._episode_steps)
        self._spec = spec

    def __init__(
        self,
        backend: str = "sim",
        backend_options: dict[str, Any] | None = None,
        terrain: str = "flat",
        workspace: str | Sequence[float] = "large",
        workspace_center: Sequence[float] = (0.0, 0.0),
        boundary_margin: float = 0.2,
        boundary_grace_s: float = 0.2,
        boundary_turnaround_s: float = 0.0,
        boundary_stopping_s: float = 0.0,
        turn_stopping_s: float = 0.0,
        band_tolerance_m: float = 0.0,
        edge_halt_s: float = 0.0,
        edge_tolerance_m: float = 0.0,
        edge_walk_in_s: float = 0.0,
        edge_walk_in_m: float = WALK_IN_PAST_BAND_M,
        edge_walk_in_widens: bool = False,
        episode_duration_s: float = 5.0,
        task: str | Sequence[float] = "forward",
        tasks: int | Sequence[str] | None = None,
        scheduler: str = "paper",
        room_scheduler_kwargs: dict[str, Any] | None = None,
        reward_scale: float = 1.0,
        smoothness_weight: float = 0.001,
        drift_weight: float = 0.0,
        heading_weight: float = 0.0,
        history_length: int = 6,
        swing_range: float = 0.5,
        extension_range: float = 0.5,
        filter_cutoff_hz: float = 5.0,
        fall_tilt: float = np.pi / 4,
        fall_height: float = 0.08,
        kp: float = 0.5,
        kd: float = 0.005,
        substeps: int = 5,
        max_stand_up_attempts: int = 3,
        manual_reset_time_s: float = 30.0,
        render_mode: str | None = None,
        render_width: int = 320,
        render_height: int = 240,
    ) -> None:
        # Every knob is checked before a simulation is built or a control process started, whichever backend runs
        # (a sim-only knob is checked with the hardware backend too): here, or by the part it configures just below
        # (task, tasks, the leg model's ranges, the filter's cutoff).
        _validation.one_of("backend", backend, BACKENDS)
        if backend_options is not None and backend != "hardware":
            raise ValueError(f"backend_options are for backend='hardware', got backend={backend!r}")
        backend_options = _validation.options(
            "backend_options", backend_options, _validation.keyword_names(HardwareBackend), _RESERVED_BACKEND_OPTIONS
        )
        for key in ("robot_address", "pose_address"):
            if key in backend_options:
                _validation.address(f"backend_options[{key!r}]", backend_options[key])
        self._terrain = get_terrain(terrain)
        size = workspace_size(workspace)
        center = _validation.pair("workspace_center", workspace_center, what="(x, y) in metres")
        _validation.non_negative("boundary_margin", boundary_margin)  # the workspace checks it against its size
        boundary_stopping_s = _validation.non_negative("boundary_stopping_s", boundary_stopping_s)
        edge_halt_s = _validation.non_negative("edge_halt_s", edge_halt_s)
        band_tolerance_m = _validation.non_negative("band_tolerance_m", band_tolerance_m)
        if band_tolerance_m > 0 and band_tolerance_m >= float(boundary_margin):
            raise ValueError(
                f"band_tolerance_m must be less than boundary_margin={boundary_margin!r} m, got {band_tolerance_m!r}"
            )
        edge_tolerance_m = _validation.real("edge_tolerance_m", edge_tolerance_m, low=0.0, high=EDGE_STRIP_M, why=" (m)")
        edge_walk_in_s = _validation.non_negative("edge_walk_in_s", edge_walk_in_s)
        edge_walk_in_m = _validation.non_negative("edge_walk_in_m", edge_walk_in_m)
        _validation.flag("edge_walk_in_widens", edge_walk_in_widens)
        episode_duration_s = _validation.real(
            "episode_duration_s", episode_duration_s, low=CONTROL_PERIOD_S, why=" (one control period or more, in s)"
        )
        boundary_grace_s = _validation.real(
            "boundary_grace_s", boundary_grace_s, low=0.0, high=episode_duration_s, high_open=True, why=" (s)"
        )
        boundary_turnaround_s = _validation.real(
            "boundary_turnaround_s", boundary_turnaround_s, low=0.0, high=episode_duration_s, high_open=True, why=" (s)"
        )
        reward_scale = _validation.positive("reward_scale", reward_scale)
        smoothness_weight = _validation.non_negative("smoothness_weight", smoothness_weight)
        drift_weight = _validation.non_negative("drift_weight", drift_weight)
        heading_weight = _validation.non_negative("heading_weight", heading_weight)
        history_length = _validation.integer("history_length", history_length)
        fall_tilt = _validation.real(  # beyond the safety limit pi/6: a safety violation is not yet a fall
            "fall_tilt", fall_tilt, low=np.pi / 6, high=np.pi, low_open=True, high_open=True
        )
        _validation.positive("filter_cutoff_hz", filter_cutoff_hz)  # the filter checks it against the Nyquist rate
        fall_height = _validation.positive("fall_height", fall_height)
        # The gains a command can carry to the robot (the wire protocol's limits), in sim too: a sim setting runs on
        # the robot, and no gain of this range overflows the motor model.
        kp = _validation.real("kp", kp, low=0.0, high=MAX_KP, low_open=True)
        kd = _validation.real("kd", kd, low=0.0, high=MAX_KD)
        substeps = _validation.integer("substeps", substeps)
        max_stand_up_attempts = _validation.integer("max_stand_up_attempts", max_stand_up_attempts)
        manual_reset_time_s = _validation.non_negative("manual_reset_time_s", manual_reset_time_s)
        if render_mode is not None:
            _validation.one_of("render_mode", render_mode, self.metadata["render_modes"])
        render_width = _validation.integer("render_width", render_width)
        render_height = _validation.integer("render_height", render_height)

        self._workspace = Workspace(*size, center, boundary_margin, boundary_stopping_s)
        self._episode_steps = int(round(episode_duration_s / CONTROL_PERIOD_S))
        self._limit_steps = self._episode_steps  # this episode's: shorter for a room-limited walk
        self._grace_steps = int(round(boundary_grace_s / CONTROL_PERIOD_S))
        self._turnaround_steps = int(round(boundary_turnaround_s / CONTROL_PERIOD_S))
        self._turn_stopping_s = float(_validation.non_negative("turn_stopping_s", turn_stopping_s))
        self._edge_halt_s = float(edge_halt_s)
        self._edge_tolerance_m = float(edge_tolerance_m)
        self._band_tolerance_m = float(band_tolerance_m)
        self._edge_walk_in_s = float(edge_walk_in_s)
        self._edge_walk_in_m = float(edge_walk_in_m)
        self._edge_walk_in_widens = bool(edge_walk_in_widens)
        self._halt_pending = False  # the band ended the last episode in the edge strip: the robot halts first
        self._stopped_by_band = False  # the band ended the last episode
        self._task = task_vector(task)
        self._tasks = None if tasks is None else task_set(tasks)
        _validation.one_of("scheduler", scheduler, SCHEDULERS)
        if scheduler == "room" and self._tasks != FOUR_TASKS:
            raise ValueError(
                f"scheduler='room' turns the robot where a walk does not fit: it needs tasks=4, got tasks={tasks!r}"
            )
        if room_scheduler_kwargs is not None and scheduler != "room":
            raise ValueError(f"room_scheduler_kwargs are for scheduler='room', got scheduler={scheduler!r}")
        self._room_scheduler = (
            make_room_scheduler(self._workspace, episode_duration_s, room_scheduler_kwargs) if scheduler == "room" else None
        )
        self._reorienting = False  # the room scheduler's turn under way, which ends where a walk fits
        self._reward_scale = float(reward_scale)
        self._smoothness_weight = float(smoothness_weight)
        self._drift_weight = float(drift_weight)
        self._heading_weight = float(heading_weight)
        self._history_length = history_length
        self._leg_model = LegModel(swing_range, extension_range)
        self._filter = ButterworthFilter(filter_cutoff_hz, CONTROL_FREQUENCY_HZ)
        self._fall_tilt = float(fall_tilt)
        self._fall_height = float(fall_height)
        self._kp, self._kd, self._substeps = kp, kd, substeps
        self._backend_kind, self._backend_options = backend, backend_options
        self._manual_reset_time_s = manual_reset_time_s
        self._stand_up = StandUpController(max_attempts=max_stand_up_attempts, ground_height=self._terrain.surface_height)
        self.render_mode = render_mode
        self._render_size = (render_width, render_height)
        self._make_backend()  # now, not at the first reset: a hardware backend connects here

        self.action_space = spaces.Box(-1.0, 1.0, (NUM_MOTORS,), dtype=np.float32)
        high = np.tile(_FRAME_HIGH, history_length)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)

        self.human_effort = HumanEffort()
        self._started = False
        self._resuming = False  # restore_resume_state() was called: the first reset continues a checkpointed run
        self._resumed_physically = False  # and put the robot back as it was (sim): nothing to recover
        self._history: deque[np.ndarray] = deque(maxlen=history_length)
        self._steps = 0
        self._velocity = np.zeros(2)  # the torso's horizontal velocity over the last control step (m/s, world)

    # --- Properties a researcher reads --------------------------------------------------------------------------

    @property
    def backend(self) -> RobotBackend:
        """The robot the env drives."""
        return self._backend

    @property
    def workspace(self) -> Workspace:
        return self._workspace

    @property
    def room_scheduler(self) -> RoomScheduler | None:
        """The room scheduler (``scheduler="room"``), else ``None``."""
        return self._room_scheduler

    @property
    def task(self) -> np.ndarray:
        """The current task vector."""
        return self._task.copy()

    @property
    def tasks(self) -> tuple[str, ...] | None:
        """The scheduled task set, or ``None`` when the task is fixed."""
        return self._tasks

    # --- gymnasium API -----------------------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        options = _validation.options("reset options", options, RESET_OPTIONS)  # refused before anything happens
        task = task_vector(options["task"]) if "task" in options else self._task
        if self._room_scheduler is not None and self._started and self._steps > 0:  # the episode that just ended
            duration = self._steps * CONTROL_PERIOD_S
            covered = to_frame(self._last_xy - self._start_xy, self._start_yaw)  # ahead, left of where it started
            turned = wrap_angle(self._last_yaw - self._start_yaw)
            self._room_scheduler.record_episode(
                self._task_name, covered / duration, turned / duration, self._steps, stopped_by_band=self._stopped_by_band
            )
        super().reset(seed=seed)
        self._task = task
        if seed is not None and self._started and self._backend_kind == "sim":  # the real world cannot be rebuilt
            self._backend.close()
            self._make_backend()
            self._halt_pending = False  # the rebuilt robot stands still at the centre
        reset_info, state = self._recover_through_link_losses()
        self._resuming = False
        self._started = True

        switched = False
        # The scheduler picks the task after the robot has been stood up or carried back (a resumed run keeps its task).
        if self._tasks is not None and reset_info["reset_kind"] != "resume":
            # a robot that walks on from the last episode is still moving: its band is the one that stopped it
            velocity = self._velocity if reset_info["reset_kind"] == "continue" else np.zeros(2)
            if self._room_scheduler is not None:
                scheduled_name = self._room_scheduler.schedule(state.position, state.yaw)
                scheduled = task_vector(scheduled_name)
                self._reorienting = not scheduled[0]  # a turn: it ends where a walk fits
                duration = self._room_scheduler.walk_duration(scheduled_name, state.position, state.yaw)
                self._limit_steps = min(self._episode_steps, max(1, int(round(duration / CONTROL_PERIOD_S))))
            else:
                goal = self._workspace.scheduling_goal(state.position, velocity)
                scheduled = task_vector(schedule_task(centre_bearing(state.position, state.yaw, goal), self._tasks))
            switched = not np.array_equal(scheduled, self._task)
            self.human_effort.task_switches += switched
            self._task = scheduled
        self._start_xy, self._start_yaw = state.position[:2].copy(), state.yaw
        self._last_xy, self._last_yaw, self._last_state = state.position[:2].copy(), state.yaw, state
        held = self._backend.motor_targets
        held = state.motor_angles if held is None else held
        self._filter.reset(held)  # the first command continues the one being held: no jump
        self._desired = deque([held, held], maxlen=2)  # the last two desired motor angles, for a_dd
        self._action = self._leg_model.action(held).astype(np.float32)
        self._history.clear()
        self._history.extend([self._frame(state)] * self._history_length)
        self._steps = 0
        self._task_name = task_name(self._task)
        info = {
            **reset_info,
            "task": self._task_name,
            "task_vector": self._task.copy(),
            "task_switched": switched,
            "time_limit_steps": self._limit_steps,
            "x": float(state.position[0]),
            "y": float(state.position[1]),
            "yaw": float(state.yaw),
            "human_effort": self.human_effort.as_dict(),
        }
        return self._get_obs(), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        # The dtype before any conversion: a float cast would take "1" for 1.0, True for 1 and drop imaginary parts.
        action = _validation.real_array("action", action, self.action_space.shape, note="; nothing was sent to the motors")
        action = np.clip(action, -1.0, 1.0)
        desired = self._leg_model.motor_targets(action)
        try:
            self._backend.apply_motor_targets(self._filter(desired))
            state = self._backend.advance()
        except LinkLost as lost:
            return self._link_lost(lost)
        self._steps += 1

        acceleration = desired - 2 * self._desired[-1] + self._desired[-2]
        self._desired.append(desired)
        self._action = action.astype(np.float32)
        reward, info = self._get_rew(state, acceleration)
        self._history.appendleft(self._frame(state))

        self._velocity = (state.position[:2] - self._last_xy) / CONTROL_PERIOD_S
        terminated = self._fallen(state)
        truncation_reason = None if terminated else self._truncation_reason(state)
        if terminated:
            self.human_effort.falls += 1
        elif truncation_reason == "time_limit":
            self.human_effort.time_limit_truncations += 1
        elif truncation_reason in ("boundary", "out_of_workspace"):
            self.human_effort.boundary_truncations += 1
        self._stopped_by_band = truncation_reason == "boundary"
        self._halt_pending = (
            self._stopped_by_band
            and self._edge_halt_s > 0
            and (self._in_edge_strip(state.position[:2]) or self._turn_in_band_nears_edge(state.position[:2]))
        )
        if terminated or truncation_reason:
            info["truncation_reason"] = truncation_reason
            info["human_effort"] = self.human_effort.as_dict()
        self._last_xy, self._last_yaw, self._last_state = state.position[:2].copy(), state.yaw, state
        return self._get_obs(), reward, terminated, truncation_reason is not None, info

    def _link_lost(self, lost: LinkLost) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """End the episode where the link to the robot was lost: no reward, the last good reading, the reason."""
        self.human_effort.link_losses += 1
        _, info = self._get_rew(self._last_state, np.zeros(NUM_MOTORS))
        info.update(truncation_reason=lost.reason, link_lost=str(lost), human_effort=self.human_effort.as_dict())
        return self._get_obs(), 0.0, False, True, info

    def __getstate__(self) -> dict[str, Any]:
        # A pickled copy would hold a dead physics client (or a second controller of one robot): refuse, clearly.
        raise TypeError(
            "a MinitaurReal-v0 env cannot be pickled or deep-copied: it holds a live connection to its physics server "
            "(or to the robot). Make another with gymnasium.make('MinitaurReal-v0', ...); vector envs "
            "(SubprocVecEnv, gymnasium's AsyncVectorEnv) take a function that makes one."
        )

    def render(self) -> np.ndarray | None:
        """A frame from a camera that follows the robot, with the workspace boundary drawn on the floor in red and
        the inner edge of its band (``boundary_margin`` inside) in orange."""
        if self.render_mode == "rgb_array":
            return self._backend.render(*self._render_size, outlines=workspace_outlines(self._workspace))
        return None

    def close(self) -> None:
        self._backend.close()

    # --- The pieces of a step ----------------------------------------------------------------------------------------

    def _frame(self, state: RobotState) -> np.ndarray:
        imu = np.array(
            [
                state.roll,
                state.pitch,
                np.clip(state.roll_rate, -GYRO_RANGE_RAD_S, GYRO_RANGE_RAD_S),
                np.clip(state.pitch_rate, -GYRO_RANGE_RAD_S, GYRO_RANGE_RAD_S),
            ]
        )
        motor_angles = (state.motor_angles + np.pi) % (2 * np.pi) - np.pi
        return np.concatenate([motor_angles, imu, self._action]).astype(np.float32)

    def _get_obs(self) -> np.ndarray:
        return np.concatenate(self._history)

    def _get_rew(self, state: RobotState, acceleration: np.ndarray) -> tuple[float, dict[str, Any]]:
        # R0^-1 (x_t - x_{t-1}): the displacement in the frame the robot had when the episode began.
        displacement = to_frame(state.position[:2] - self._last_xy, self._start_yaw)
        yaw_change = wrap_angle(state.yaw - self._last_yaw)
        terms = task_reward_terms(
            self._task,
            displacement,
            yaw_change,
            acceleration,
            self._smoothness_weight,
            self._drift_weight,
            self._heading_weight,
        )
        reward = self._reward_scale * sum(terms.values())
        info = {
            **terms,
            "task": self._task_name,
            "safety": safety_signal(state.roll, state.pitch),
            "forward_velocity": float(displacement[0]) / CONTROL_PERIOD_S,
            "lateral_velocity": float(displacement[1]) / CONTROL_PERIOD_S,
            "yaw_rate": yaw_change / CONTROL_PERIOD_S,
            "x": float(state.position[0]),
            "y": float(state.position[1]),
            "yaw": float(state.yaw),
        }
        return float(reward), info

    def _fallen(self, state: RobotState) -> bool:
        return bool(
            torso_tilt(state.roll, state.pitch) > self._fall_tilt
            or state.position[2] - self._terrain.surface_height < self._fall_height
        )

    def _truncation_reason(self, state: RobotState) -> str | None:
        xy = state.position[:2]
        if not self._workspace.contains(xy):
            return "out_of_workspace"
        # After the grace steps only: at a reset next to the boundary the robot still moves outward on its
        # momentum for a few steps, and ending each of those steps' episodes would leave a cascade of
        # one-step episodes while it coasts (bench.walking found them: 12 in a row).
        if self._in_edge_strip(xy):
            if self._leaving_edge_strip(xy):
                return "boundary"
        elif (
            self._steps > self._grace_steps
            and self._leaving_band(xy)
            and not self._turn_in_band(xy)
            and not self._turning_round(xy)
        ):
            return "boundary"
        # The room scheduler's turn is done once a walk fits: the turn could go on (the critics bootstrap), but the
        # robot is where the schedule needs it.
        if self._reorienting and self._room_scheduler.turned(state.yaw):
            return "reoriented"
        if self._steps >= self._limit_steps:
            return "time_limit"
        return None

    def _leaving_band(self, xy: np.ndarray) -> bool:
        """Whether the robot, in the band by an edge, moves towards it (the paper's early termination); with
        ``band_tolerance_m``, a walk that heads clearly back in (:meth:`_heads_back_in`) only once it also stands more
        than that further out across such an edge than where the episode began."""
        near_edge, moving_out = self._workspace.near_edges(xy, self._velocity)
        leaving = near_edge & moving_out  # Workspace.leaving, per axis
        if not leaving.any() or self._band_tolerance_m == 0 or not self._heads_back_in(xy):
            return bool(leaving.any())
        xy = np.asarray(xy[:2], dtype=float)
        moved_out = np.sign(xy - self._workspace.center) * (xy - self._start_xy)
        return bool(np.any(leaving & (moved_out > self._band_tolerance_m)))

    def _turn_in_band(self, xy: np.ndarray) -> bool:
        """Whether a room-scheduler turn under way may go on in the band although its torso moves outwards: a turn in
        the band sways its torso, and the learned turns travel while they turn. Stopping it there as a walk is stopped
        left the robot trapped in the band, its turns stopped within a few steps (the README's Autonomy section). Only
        the band's outer strip stops it: a turn let move there carried a robot to the edge, and the next walk out of
        the workspace."""
        return self._reorienting and not self._in_edge_strip(xy) and not self._turn_in_band_nears_edge(xy)

    def _turn_in_band_nears_edge(self, xy: np.ndarray) -> bool:
        """Whether a room-scheduler turn's torso, moving at its velocity, reaches the edge strip within
        ``turn_stopping_s``."""
        return (
            self._reorienting
            and self._turn_stopping_s > 0
            and self._in_edge_strip(np.asarray(xy[:2]) + self._turn_stopping_s * self._velocity[:2])
        )

    def _turning_round(self, xy: np.ndarray) -> bool:
        """Whether a walk in its first ``boundary_turnaround_s`` heads clearly back in (:meth:`_heads_back_in`): it is
        turning round."""
        return self._steps <= self._turnaround_steps and self._heads_back_in(xy)

    def _heads_back_in(self, xy: np.ndarray) -> bool:
        """Whether the episode's walk heads clearly back in (its task's direction at the start, ``BACK_IN`` or more of
        it inwards) across every edge whose band ``xy`` lies in and towards which the robot moves
        (``Workspace.leaving``); a turn does not."""
        if self._task[0] == 0:
            return False
        direction = np.sign(self._task[0]) * np.array([np.cos(self._start_yaw), np.sin(self._start_yaw)])
        near_edge, moving_out = self._workspace.near_edges(xy, self._velocity)
        inwards = -np.sign(np.asarray(xy[:2], dtype=float) - self._workspace.center) * direction
        return bool(np.all(inwards[near_edge & moving_out] >= BACK_IN))

    def _leaving_edge_strip(self, xy: np.ndarray) -> bool:
        """Whether the robot, within the edge strip, moves out (no grace steps, no turn's sway): with
        ``edge_tolerance_m`` 0 at any outward speed, as in the rest of the band; else once it stands more than that
        further out across an edge in whose strip it is than where the episode began. A gait's first steps from rest
        sway, and stopped by the first outward one, the walk back in never began (the README's Autonomy section)."""
        if self._edge_tolerance_m == 0:
            return self._workspace.leaving(xy, self._velocity)
        offset = np.asarray(xy[:2], dtype=float) - self._workspace.center
        in_strip = self._workspace.half_extent - np.abs(offset) <= EDGE_STRIP_M
        outward = np.sign(offset)
        moved_out = outward * (np.asarray(xy[:2], dtype=float) - self._start_xy)
        # At most half the room the episode began with: each episode's allowance taken from where it began would
        # ratchet a robot stopped again and again along an edge out of the workspace (a few mm an episode).
        room_at_start = self._workspace.half_extent - outward * (self._start_xy - self._workspace.center)
        tolerance = np.minimum(self._edge_tolerance_m, 0.5 * np.maximum(room_at_start, 0.0))
        return bool(np.any(in_strip & (moved_out > tolerance)))

    def _in_edge_strip(self, xy: np.ndarray) -> bool:
        """Whether ``xy`` lies within ``EDGE_STRIP_M`` of the workspace's edge."""
        to_edge = self._workspace.half_extent - np.abs(np.asarray(xy[:2], dtype=float) - self._workspace.center)
        return bool(np.any(to_edge <= EDGE_STRIP_M))

    # --- Between episodes: the robot stays where it is, unless it must not --------------------------------------

    def _recover_through_link_losses(self) -> tuple[dict[str, Any], RobotState]:
        """:meth:`_recover` (or, at the start, nothing) and the state after it; a link lost meanwhile (a stall, a
        stale reading, an emergency stop) is counted and the operator asked to restore it, and the reset begins
        again, at most ``MAX_LINK_RESTORES`` times: a reset never ends training for a lost link that a person
        can restore. What an interrupted try did stays done: each stand-up and manual reset is counted once, with
        its time, however many tries the reset took."""
        restores, restore_time = 0, 0.0
        done = _Recovery()  # across the tries: a try begun again does not count the earlier one's work again
        first = not self._started
        # The start needs nothing; a resumed run whose robot was put back physically (sim) neither. A real robot may
        # have fallen or been moved while the trainer was down: recovered like after any episode.
        recover = not first or (self._resuming and not self._resumed_physically)
        while True:
            try:
                if recover:
                    self._recover(done)
                state = self._backend.read_state()
                break
            except LinkLost as lost:
                self.human_effort.link_losses += 1
                if restores == MAX_LINK_RESTORES:
                    raise RuntimeError(f"the link to the robot stayed lost after {restores} restorations: {lost}") from lost
                restores += 1
                spent = self._backend.restore_link(lost)  # raises without an operator hook, as a manual reset does
                self.human_effort.link_restore_time_s += spent
                restore_time += spent
        kind = done.kind
        if first and kind == "continue":  # nothing to recover: a start, or a resumed run that goes on as it was
            kind = "resume" if self._resuming else "start"
        reset_info = {"reset_kind": kind, "reset_time_s": done.elapsed + restore_time}
        if recover:
            reset_info["stand_up_attempts"] = done.attempts
        return {**reset_info, "link_restores": restores, "link_restore_time_s": restore_time}, state

    def _recover(self, done: _Recovery) -> None:
        """Stand the robot up if it has fallen, and have a person bring it back if it must; count both, in ``done``
        too (a link lost meanwhile propagates, what was done before it counted)."""
        halt, self._halt_pending = self._halt_pending, False  # once: a lost link's retry walks on
        if halt and not self._fallen(self._backend.read_state()):
            self._halt(done)
            # A robot the band stopped as it tipped over falls while it is held: a fall, and stood up as any.
            self.human_effort.falls += self._fallen(self._backend.read_state())
        if self._fallen(self._backend.read_state()):  # a crouched or leaning robot that did not fall walks on
            if not self._stand_up_once(done).success:
                self.human_effort.stand_up_failures += 1
                self._manual_reset(done, "manual_reset_stuck")
        if not self._workspace.contains(self._backend.read_state().position):
            self._manual_reset(done, "manual_reset_out_of_workspace")

    def _halt(self, done: _Recovery) -> None:
        """Bring the robot to rest where it stands after the band stopped it in the edge strip, walk it back in with
        ``edge_walk_in_s``, and count both.

        Stopping an episode does not stop the robot: it moved on into the next episode, and with no grace steps in
        the strip that episode was stopped too, after a step, and the next, each carrying the robot a few mm further
        out until it left the workspace (the README's Autonomy section)."""
        spent = self._stand_up.halt(self._backend, self._edge_halt_s)
        halted = self._backend.read_state()
        # Not from outside the workspace: a robot that left it needs a person (a manual reset), wherever it could walk.
        if self._edge_walk_in_s > 0 and not self._fallen(halted) and self._workspace.contains(halted.position):
            spent += self._walk_in()
        self.human_effort.edge_halts += 1
        self.human_effort.edge_halt_time_s += spent
        done.count("edge_halt", spent)

    def _walk_in(self) -> float:
        """Trot the halted robot, the way along its heading line with more room, until it is ``edge_walk_in_m``
        inside the band's inner edge (with ``edge_walk_in_widens``, of the band as wide as the speed the robot was
        stopped at makes it), ``edge_walk_in_s`` at most, and halt it again; return the time it took (s).
        The trot stops early where the robot falls, or has no more than the band's margin of room ahead (a heading
        along an edge walks along it, towards a corner)."""
        state = self._backend.read_state()
        start = state.time
        heading = np.array([np.cos(state.yaw), np.sin(state.yaw)])
        ahead, behind = (self._workspace.room(state.position[:2], way * heading) for way in (1.0, -1.0))
        direction = 1 if ahead >= behind else -1
        # A walk in to the fixed band's edge left a fast gait inside the band its own speed widens, and its next walk
        # was stopped there again (the README's Autonomy section); an early gait's slow creep widens it little.
        margin = self._workspace.margin
        widened = (
            self._workspace.band_inset(float(np.linalg.norm(self._velocity))) - margin if self._edge_walk_in_widens else 0.0
        )
        # past the margin, but no more than half the way to the centre line: a small workspace may have no floor that far in
        inside = margin + min(widened + self._edge_walk_in_m, (float(np.min(self._workspace.half_extent)) - margin) / 2)

        def keep_going(now: RobotState) -> bool:
            way = direction * np.array([np.cos(now.yaw), np.sin(now.yaw)])
            # From the edge it wobbled across (the trot's first steps may sway a robot not quite at rest) the room ahead
            # is the room from the edge.
            room = self._workspace.room(np.clip(now.position[:2], *self._workspace.bounds), way)
            return self._workspace.clearance(now.position) < inside and room > self._workspace.margin and not self._fallen(now)

        trot(self._backend, direction, self._edge_walk_in_s, keep_going)
        if not self._fallen(self._backend.read_state()):
            self._stand_up.halt(self._backend, self._edge_halt_s)
        self.human_effort.edge_walk_ins += 1
        return self._backend.read_state().time - start

    def _stand_up_once(self, done: _Recovery) -> StandUpResult:
        """Run the stand-up controller and count the run (one that a lost link interrupted too: it ran, for the
        time until the loss, on the wall clock, as a real robot's does)."""
        started = time.monotonic()
        try:
            result = self._backend.stand_up(self._stand_up, toward=self._workspace.center, clearance=self._workspace.clearance)
        except LinkLost:
            self._count_stand_up(done, time.monotonic() - started, attempts=1)
            raise
        self._count_stand_up(done, result.duration_s, result.attempts)
        return result

    def _count_stand_up(self, done: _Recovery, spent: float, attempts: int) -> None:
        self.human_effort.stand_ups += 1
        self.human_effort.stand_up_time_s += spent
        done.count("stand_up", spent, attempts)

    def _manual_reset(self, done: _Recovery, kind: str) -> None:
        """Have a person put the robot upright at the workspace centre; count it (``kind`` says why). A link lost
        once the person is done (the hardware backend's first command after it) still counts it, with its time."""
        started = time.monotonic()
        try:
            spent = self._backend.manual_reset(self._workspace.center, 0.0)
        except LinkLost:
            spent = time.monotonic() - started
            self._count_manual_reset(done, kind, spent)
            raise
        self._count_manual_reset(done, kind, spent)

    def _count_manual_reset(self, done: _Recovery, kind: str, spent: float) -> None:
        if kind == "manual_reset_stuck":
            self.human_effort.manual_resets_stuck += 1
        else:
            self.human_effort.manual_resets_out_of_workspace += 1
        self.human_effort.manual_reset_time_s += spent
        done.count(kind, spent)

    # --- Resuming a run from a checkpoint ------------------------------------------------------------------------------

    def save_resume_state(self, folder: str | Path) -> bool:
        """Write what a resumed run needs to go on where this one stands: the human-effort counters, the task, the
        torso's velocity and (sim) the robot's physical state (``env.json``, and the backend's files).

        :param folder: an existing folder
        :return: whether the backend saved the robot's physical state (the simulator does, a real robot cannot)
        """
        folder = Path(folder)
        physical = self._backend.save_state(folder)
        state = dict(
            human_effort=dataclasses.asdict(self.human_effort),
            task=self._task.tolist(),
            limit_steps=self._limit_steps,
            velocity=self._velocity.tolist(),
            physical_state=physical,
        )
        if self._room_scheduler is not None:
            state.update(room_scheduler=self._room_scheduler.state(), reorienting=self._reorienting)
        (folder / "env.json").write_text(json.dumps(state, indent=2))
        return physical

    def restore_resume_state(self, folder: str | Path) -> bool:
        """Take up a checkpointed run in this new env: its counters, task and robot (see :meth:`save_resume_state`).

        The counters go on from the saved ones, so ``info["human_effort"]`` continues. In sim the robot is put back
        exactly as it was (pose, joints, velocities, the held command); a real robot stands wherever it is. The first
        reset then keeps the task, counts nothing (no manual reset) and reports ``reset_kind="resume"``, unless the
        robot was not put back (hardware) and has fallen or stands outside the workspace: then that reset recovers it
        as after any episode (stand-up, manual reset, counted) and ``reset_kind`` says how.

        :param folder: a folder written by :meth:`save_resume_state`
        :return: whether the robot's physical state was restored
        :raises RuntimeError: if the env has been reset already
        :raises FileNotFoundError, ValueError: if the saved state is missing or damaged
        """
        if self._started:
            raise RuntimeError("restore_resume_state() takes up a run in a new env, before its first reset")
        path = Path(folder) / "env.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: no saved env state")
        try:
            state = json.loads(path.read_text())
            effort = HumanEffort(**state["human_effort"])
            task, velocity = task_vector(state["task"]), np.asarray(state["velocity"], dtype=float)
            limit_steps = _validation.integer(
                "limit_steps", state.get("limit_steps", self._episode_steps), high=self._episode_steps
            )
            physical = state["physical_state"]
            if self._room_scheduler is not None and "room_scheduler" in state:  # a run of the paper's scheduler has none
                self._room_scheduler.restore(state["room_scheduler"])
                self._reorienting = bool(state["reorienting"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{path} is damaged: {error}") from None
        if velocity.shape != (2,):
            raise ValueError(f"{path} is damaged: velocity must have 2 numbers, got {state['velocity']!r}")
        restored = bool(physical) and self._backend_kind == "sim"
        if restored:
            self._backend.restore_state(folder)
        self.human_effort, self._task, self._velocity, self._limit_steps = effort, task, velocity, limit_steps
        self._resuming, self._resumed_physically = True, restored
        return restored

    def _make_backend(self) -> None:
        if self._backend_kind == "hardware":
            self._backend = HardwareBackend(kp=self._kp, kd=self._kd, **self._backend_options)
            return
        extent = (self._workspace.length + 4.0, self._workspace.width + 4.0)
        self._backend = PyBulletBackend(
            self._terrain,
            terrain_center=self._workspace.center,
            terrain_extent=extent,
            substeps=self._substeps,
            motor_model=MotorModel(kp=self._kp, kd=self._kd),
            manual_reset_time_s=self._manual_reset_time_s,
        )
