"""The multi-task schedulers: at each reset, the task to practise next, from where the robot stands.

``"paper"``: the task that walks towards the workspace centre. The centre is expressed in the robot's frame, and
the task whose sector of directions holds it is chosen (:func:`schedule_task`). Within the boundary margin of an
edge the env asks for the point straight back in across that edge instead
(:meth:`~minitaur_env.workspace.Workspace.scheduling_goal`). Not round-robin: tasks learn at different rates, and
only a schedule driven by where the robot is keeps it inside.

``"room"`` (four tasks; not the paper's): walk where the walk fits, turn where it does not
(:class:`RoomScheduler`). Forward and backward move the robot only along its heading line; a learned gait veers
a little in every episode, and once that line crosses a long workspace steeply both ways along it run into the
band within a few tenths of a metre, whichever way the centre lies. The room scheduler walks, the way along the
heading line with more room, only while that room holds the distance the walking gait covers in an episode;
otherwise it turns the robot (the turn towards the nearer heading whose line has that room) and ends the turn
there.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

from minitaur_env import _validation
from minitaur_env._validation import show
from minitaur_env.tasks import to_frame
from minitaur_env.workspace import EDGE_STRIP_M, Workspace

TWO_TASKS = ("forward", "backward")
FOUR_TASKS = ("forward", "backward", "left", "right")
TASK_SETS: dict[int, tuple[str, ...]] = {2: TWO_TASKS, 4: FOUR_TASKS}


def task_set(tasks: int | Sequence[str]) -> tuple[str, ...]:
    """The task set for ``2``, ``4`` or a sequence of task names (a set the scheduler has sectors for).

    :raises ValueError: for any other set, and for ``True``, ``2.0``, a string or anything else that is neither
    """
    if isinstance(tasks, numbers.Integral) and not isinstance(tasks, bool):  # True would be 1 task
        if tasks not in TASK_SETS:
            raise ValueError(f"tasks must be 2 or 4 (or their names), got {show(tasks)}")
        return TASK_SETS[int(tasks)]
    if isinstance(tasks, (Sequence, np.ndarray)) and not isinstance(tasks, (str, bytes)):
        names = tuple(np.ravel(tasks)) if isinstance(tasks, np.ndarray) else tuple(tasks)
        if all(isinstance(name, str) for name in names):
            for known in TASK_SETS.values():
                if sorted(names) == sorted(known):
                    return known
    raise ValueError(f"tasks must be 2, 4 or the names of {TWO_TASKS} or {FOUR_TASKS}, got tasks={show(tasks)}")


def centre_bearing(position: Sequence[float], yaw: float, centre: Sequence[float]) -> float:
    """Direction (rad, in (-pi, pi], 0 ahead, positive to the left) of ``centre`` seen from the robot."""
    ahead, left = to_frame((centre[0] - position[0], centre[1] - position[1]), yaw)
    return float(np.arctan2(left, ahead))


def schedule_task(bearing: float, tasks: Sequence[str]) -> str:
    """The task whose sector holds ``bearing``.

    Two tasks: the front half (``|bearing| <= pi/2``) is forward, the back half backward. Four tasks: the
    front and back quarters (``|bearing| <= pi/4``, ``>= 3 pi/4``) are forward and backward, the side quarters
    turn towards the centre (left for positive bearings). Borders belong to forward, then backward.
    """
    magnitude = abs(bearing)
    if tuple(tasks) == TWO_TASKS:
        return "forward" if magnitude <= np.pi / 2 else "backward"
    if tuple(tasks) == FOUR_TASKS:
        if magnitude <= np.pi / 4:
            return "forward"
        if magnitude >= 3 * np.pi / 4:
            return "backward"
        return "left" if bearing > 0 else "right"
    raise ValueError(f"no sectors for tasks={tasks!r}; use {TWO_TASKS} or {FOUR_TASKS}")


SCHEDULERS = ("paper", "room")
#: In the band by an edge, the least share of a walk's motion that must head back in across it (sin 20 deg).
BACK_IN = float(np.sin(np.radians(20.0)))
WALKS = ("forward", "backward")
TURNS = ("left", "right")
#: The least yaw rate (rad/s) a turn is credited with when the scheduler weighs how soon each turn gets there.
RATE_FLOOR = 0.02


class RoomScheduler:
    """Walk where the episode's walk fits, turn where it does not (four tasks).

    Each walking task's gait is learned from the episodes it ran: its velocity in the robot's frame (a gait crabs
    sideways too) and its yaw rate (it veers), each a running average over its recent episodes. From them the
    scheduler predicts the path a walk would take from where the robot stands: an arc, as long as the gait covers in
    an episode (its *reach*), stretched by ``reach_margin``.
    Its *room* is how far along that arc the robot stays inside the band's inner edge for its speed
    (:meth:`~minitaur_env.workspace.Workspace.band_inset`); with ``veer_margin``, along the arcs veering that much
    more either way too, the least of them (a stochastic gait's veer scatters from one episode to the next). A walk
    fits where its room holds its reach, or, where no heading would give it that (a workspace shorter than the
    reach), ``fit`` times the most room any heading would.
    While the gaits are slow everything fits and the schedule walks, as the paper's does.

    Where no walk fits, the robot turns towards the *target heading*, the one from which a walk has the most room,
    and the turn ends once the heading lies within ``tolerance`` of it (or has swung past it): at the best heading,
    not at the first that just fits. Each turn's running yaw rate in its own direction is learned as the walks'
    are, and the turn is the one that gets there sooner at that rate (the nearer way round while neither turns).
    A turn that ran out of time goes on in the next episode while it still brings the heading ``min_progress``
    closer to its target; after one that made less (a turn policy still learning, a workspace too small) comes a
    walk, so that it does not hold up the walks. After a turn that got there comes a walk too, the one with more
    room; with ``turns_to_fit`` above 1 only if one fits from where the turn left the robot (a learned turn travels
    while it turns, and the heading it reached from where it began may hold no walk from where it ended), else
    another turn, from there, up to ``turns_to_fit`` turns in a row that got there.

    The turns are needed only once the walks are fast, and a turn policy learns only in the episodes it is given:
    scheduled only where needed, the turns got a few per cent of the steps and did not learn to turn (the README's
    Autonomy section). So until a turn turns at ``practice_until_yaw_rate`` (by default ``competent_yaw_rate``),
    every ``practice_every``-th episode where a walk fits practises ``practice_turn`` instead, its episode ending at
    the time limit: one turn that works faces the robot any way, and four learners in one run's steps leave each too
    few to learn two turns in time (practising the turn that turned best so far flipped between the two on noise and
    split their steps). Only in the open, ``practice_clearance`` or more inside the bands: a turn still learning
    wanders, and one practised by a side carried a robot into the band it could not yet walk out of, and out of the
    workspace.

    For the same reason, within the band's fixed margin of an edge only a competent turn is sent where no walk
    fits (unless ``turn_before_competent``): a turn still learning there reached its target heading once in three
    runs, fell, and was stopped again and again in the edge strip until it left the workspace (the README's
    Autonomy section). Until one turns, the walk with more room goes instead. Further in, a turn still learning
    is sent as before: in a workspace too small for open floor those are the only steps the turns get.

    :param workspace: the training area
    :param episode_duration_s: the episodes' time limit (s)
    :param fit: the share of the best heading's room that is enough for a walk, in (0, 1]
    :param reach_margin: the factor (at least 1) on a gait's running reach that its room must hold: a stochastic
        policy's walks scatter about the running speed and veer, and a walk longer than its room ends at the band.
        1: the running reach itself
    :param smoothing: the weight of an episode in its task's running velocity and yaw rate, in (0, 1]
    :param min_steps: an episode shorter than this (control steps) weighs in proportion to its steps: a stop at the
        band after a few steps is noisy, but says where the gait went
    :param tolerance: how close (rad) to the target heading a turn ends
    :param headings: how many headings, evenly spaced, the search for the target heading tries
    :param points: the points along a predicted path where its room is checked
    :param min_progress: how much closer (rad) to its target a turn that ran out of time must have brought the
        heading for the next episode to turn on
    :param practice_every: one episode in this many, where a walk fits, practises a turn that is not yet
        competent; ``None``: the turns run only where needed
    :param competent_yaw_rate: the running yaw rate (rad/s, in the turn's direction) from which a turn is competent:
        sent where no walk fits by an edge too
    :param practice_clearance: how far (m) inside the band's inner edge, on every side, the robot must be for a turn
        to be practised
    :param practice_turn: the turn practised, ``"left"`` or ``"right"``
    :param practice_until_yaw_rate: the running yaw rate (rad/s) a turn must reach for the turns not to be practised
        any more, at least ``competent_yaw_rate``; ``None``: ``competent_yaw_rate``. A running rate can cross a low
        threshold on a few lucky episodes of a stochastic policy long before the turn has learned (the README's
        Autonomy section)
    :param turn_before_competent: whether a turn is sent where no walk fits within the band's margin of an edge
        before it turns at ``competent_yaw_rate`` (``False``: the walk with more room goes instead)
    :param competent_turns_only: whether, once a turn turns at ``competent_yaw_rate``, only the competent turns are
        sent where no walk fits, in the open too (``False``: there any turn, as it still learns). A turn that never
        learned to turn, sent because the rate floor made it the nearer way round, made no progress episode after
        episode beside an edge, each walk between stopped by the band (the README's Autonomy section)
    :param skip_stalled_turns: whether a turn that ran out of time having brought the heading less than
        ``min_progress`` closer is left out of the turns sent where no walk fits, while the other turn may go, until a
        walk runs without the band stopping it or a turn gets to its target (``False``: it goes again wherever it is
        the nearer way round). An unlearned turn beside a long side, the nearer way round at the rate floor, stalled
        again and again, the walks between them stopped by the band (the README's Autonomy section)
    :param turns_to_fit: how many turns in a row that got to their target headings may go before a walk goes,
        fitting or not; 1: the walk with more room goes after each turn that got there
    :param room_limited_walks: whether a walk sent where its room holds less than its reach runs only as long as
        its room lasts at ``reach_margin`` times its running speed, ``min_walk_s`` at least
        (:meth:`walk_duration`; the episode ends at that time limit): a gait whose walk is about half the
        workspace's length walks into the band from most of the floor, whichever way it goes. ``False``: every
        episode runs to the full time limit unless something stops it
    :param min_walk_s: the shortest time limit (s) of a room-limited walk (``episode_duration_s`` where that is shorter)
    :param veer_margin: how much more (rad/s) than its running yaw rate, either way, a walk's arc may veer and still
        stay clear of the band for the room to count; 0: the running yaw rate's arc only
    :param veer_scatter_margin: how many times its running veer scatter (the running standard deviation of its
        episodes' yaw rates about its running yaw rate, :attr:`veer_scatter`) a walk's arc may veer more either way,
        on top of ``veer_margin``: a learned walk's veer scatters from one episode to the next by more than a fixed
        margin allows for (the README's Autonomy section), and by how much differs from gait to gait
    :param turn_travel_margin: a turn goes only where the robot stands at least this many times the turn's running
        travel over its time to the target heading (at its running yaw rate, the episode's time limit at most) inside
        the edge strip (``EDGE_STRIP_M``), where the env stops it; where neither turn has that room, the walk with
        more room goes (a turn goes on in the band while it travels, and one that travelled fast was over the edge
        before the halt held it: the README's Autonomy section). 0: the turns go wherever they reach soonest
    """

    def __init__(
        self,
        workspace: Workspace,
        episode_duration_s: float,
        fit: float = 0.7,
        reach_margin: float = 1.0,
        smoothing: float = 0.3,
        min_steps: int = 25,
        tolerance: float = np.radians(5.0),
        headings: int = 180,
        points: int = 50,
        min_progress: float = np.radians(10.0),
        practice_every: int | None = 3,
        competent_yaw_rate: float = 0.15,
        practice_clearance: float = 0.3,
        practice_turn: str = "left",
        practice_until_yaw_rate: float | None = None,
        turn_before_competent: bool = False,
        competent_turns_only: bool = False,
        skip_stalled_turns: bool = False,
        turns_to_fit: int = 1,
        room_limited_walks: bool = False,
        min_walk_s: float = 1.0,
        veer_margin: float = 0.0,
        veer_scatter_margin: float = 0.0,
        turn_travel_margin: float = 0.0,
    ) -> None:
        self.workspace = workspace
        self.episode_duration_s = _validation.positive("episode_duration_s", episode_duration_s)
        self.fit = _validation.real("fit", fit, low=0.0, high=1.0, low_open=True)
        self.reach_margin = _validation.real("reach_margin", reach_margin, low=1.0)
        self.smoothing = _validation.real("smoothing", smoothing, low=0.0, high=1.0, low_open=True)
        self.min_steps = _validation.integer("min_steps", min_steps)
        self.tolerance = _validation.positive("tolerance", tolerance)
        self._headings = np.linspace(-np.pi, np.pi, _validation.integer("headings", headings), endpoint=False)
        points = _validation.integer("points", points)
        self.min_progress = _validation.positive("min_progress", min_progress)
        self.practice_every = None if practice_every is None else _validation.integer("practice_every", practice_every)
        self.competent_yaw_rate = _validation.positive("competent_yaw_rate", competent_yaw_rate)
        self.practice_clearance = _validation.non_negative("practice_clearance", practice_clearance)
        self.practice_turn = _validation.one_of("practice_turn", practice_turn, TURNS)
        self.practice_until_yaw_rate = (
            self.competent_yaw_rate
            if practice_until_yaw_rate is None
            else _validation.real(
                "practice_until_yaw_rate", practice_until_yaw_rate, low=self.competent_yaw_rate, why=" (competent_yaw_rate)"
            )
        )
        self.turn_before_competent = _validation.flag("turn_before_competent", turn_before_competent)
        self.competent_turns_only = _validation.flag("competent_turns_only", competent_turns_only)
        self.skip_stalled_turns = _validation.flag("skip_stalled_turns", skip_stalled_turns)
        self.turns_to_fit = _validation.integer("turns_to_fit", turns_to_fit)
        self.room_limited_walks = _validation.flag("room_limited_walks", room_limited_walks)
        self.veer_margin = _validation.non_negative("veer_margin", veer_margin)
        self.veer_scatter_margin = _validation.non_negative("veer_scatter_margin", veer_scatter_margin)
        self.turn_travel_margin = _validation.non_negative("turn_travel_margin", turn_travel_margin)
        self.min_walk_s = _validation.positive("min_walk_s", min_walk_s)
        self._fractions = np.linspace(0.0, 1.0, points + 1)[1:]  # of the reach, along the path
        #: each walking task's running velocity in the robot's frame (ahead, left; m/s) and yaw rate (rad/s, left
        #: positive)
        self.velocities = {task: np.zeros(2) for task in WALKS}
        self.yaw_rates = dict.fromkeys(WALKS, 0.0)
        #: each walking task's running variance of its episodes' yaw rates about its running yaw rate ((rad/s)^2)
        self.yaw_variances = dict.fromkeys(WALKS, 0.0)
        #: each turn's running yaw rate in its own direction (rad/s; negative: the wrong way)
        self.turn_rates = dict.fromkeys(TURNS, 0.0)
        #: each turn's running travel: the speed (m/s) of its episodes' mean velocity (a learned turn travels)
        self.turn_travel = dict.fromkeys(TURNS, 0.0)
        #: the turn under way: its target heading (rad), its direction (1 left, -1 right), the angle (rad) it had to
        #: turn at its start and the angle still to turn at the last step, and whether it got there
        self.target_heading: float | None = None
        self._direction = 1
        self._start_remaining = self._remaining = 0.0
        self._reached = False
        #: walks scheduled since the last turn
        self.walks_since_turn = 0
        #: turns that got to their target headings since the last walk
        self.turns_reached = 0
        #: the walk the band stopped in the episode just ended, if it was one
        self.stopped_walk: str | None = None
        #: the last turn that ran out of time short of ``min_progress``, until a walk runs unstopped or a turn gets there
        self.stalled_turn: str | None = None

    def record_episode(
        self, task: str, velocity: Sequence[float], yaw_rate: float, steps: int, stopped_by_band: bool = False
    ) -> None:
        """Take a finished episode's mean velocity in the frame the robot had at its start (ahead, left; m/s) and
        its yaw rate (rad/s) into the task's running values; ``stopped_by_band``: the band ended it (a walk so
        stopped is not sent again next: :meth:`schedule`)."""
        self.stopped_walk = task if stopped_by_band and task in WALKS else None
        if task in WALKS and not stopped_by_band:  # the robot walked on: a turn that stalled may work from here
            self.stalled_turn = None
        if steps <= 0:
            return
        # A short episode (a stop at the band) counts less: its few steps are noisy, but where it went matters.
        weight = self.smoothing * min(1.0, steps / self.min_steps)
        if task in WALKS:
            self.velocities[task] = self.velocities[task] + weight * (np.asarray(velocity[:2], float) - self.velocities[task])
            deviation = float(yaw_rate) - self.yaw_rates[task]
            self.yaw_rates[task] += weight * deviation
            # The exponentially weighted variance that goes with the running mean (West's update).
            self.yaw_variances[task] = (1 - weight) * (self.yaw_variances[task] + weight * deviation**2)
        elif task in TURNS:
            own_direction = float(yaw_rate) if task == "left" else -float(yaw_rate)
            self.turn_rates[task] += weight * (own_direction - self.turn_rates[task])
            travel = float(np.linalg.norm(np.asarray(velocity[:2], float)))
            self.turn_travel[task] += weight * (travel - self.turn_travel[task])

    def veer_scatter(self, task: str) -> float:
        """A walking task's running veer scatter: the standard deviation of its episodes' yaw rates about its running
        yaw rate (rad/s)."""
        return float(np.sqrt(self.yaw_variances[task]))

    def veer_allowance(self, task: str) -> float:
        """How much more than its running yaw rate (rad/s), either way, a walk's arc may veer for its room to count:
        ``veer_margin`` and ``veer_scatter_margin`` times its :meth:`veer_scatter`."""
        return self.veer_margin + self.veer_scatter_margin * self.veer_scatter(task)

    def speed(self, task: str) -> float:
        """A walking task's running speed (m/s)."""
        return float(np.linalg.norm(self.velocities[task]))

    def reach(self, task: str) -> float:
        """How far (m) a walk of ``task`` must have room for: its running speed over an episode, times
        ``reach_margin``."""
        return self.reach_margin * self.speed(task) * self.episode_duration_s

    def walk_duration(self, task: str, position: Sequence[float], yaw: float) -> float:
        """The time limit (s) of an episode of ``task`` from ``position`` facing ``yaw``: the episode's full length,
        except, with ``room_limited_walks``, for a walk whose room there holds less than its reach: the time its
        running speed takes to cover its room shrunk by ``reach_margin``, ``min_walk_s`` at least (so that the
        walks that scatter faster than the running speed stop short of the band as the reach margin lets them)."""
        if not self.room_limited_walks or task not in WALKS or self.speed(task) <= 1e-3:
            return self.episode_duration_s
        room = float(self.rooms(position, np.array([yaw]))[task][0])
        if room >= self.reach(task):
            return self.episode_duration_s
        shortest = min(self.min_walk_s, self.episode_duration_s)
        return float(np.clip(room / self.reach(task) * self.episode_duration_s, shortest, self.episode_duration_s))

    def rooms(self, position: Sequence[float], yaws: np.ndarray, beyond_reach: bool = False) -> dict[str, np.ndarray]:
        """Each walk's room (m) from ``position`` facing each of ``yaws``: how far along its predicted path it goes
        before the band would stop it, up to its reach (or up to 1 m for a gait that has not moved yet; with
        ``beyond_reach``, up to the workspace's diagonal)."""
        offset = np.asarray(position[:2], dtype=float) - self.workspace.center
        yaws = np.asarray(yaws, dtype=float)[:, None]
        # The arc of the running yaw rate and those veering its allowance more either way: the least room of them.
        rooms = {}
        for task in WALKS:
            allowance = self.veer_allowance(task)
            veers = (0.0,) if allowance == 0 else (-allowance, 0.0, allowance)
            rooms[task] = np.min([self._path_room(task, offset, yaws, beyond_reach, veer) for veer in veers], axis=0)
        return rooms

    def _path_room(self, task: str, offset: np.ndarray, yaws: np.ndarray, beyond_reach: bool, veer: float) -> np.ndarray:
        """A walk's room along its predicted arc veering ``veer`` (rad/s) more than its running yaw rate, from
        ``offset`` (from the centre) facing each of ``yaws`` (a column)."""
        nominal = 1.0 if task == "forward" else -1.0
        speed, yaw_rate = self.speed(task), self.yaw_rates[task] + veer
        # A gait that has not moved yet: its task's direction, with room for a metre.
        velocity = self.velocities[task] if speed > 1e-3 else np.array([nominal, 0.0])
        length = max(self.reach(task), 1.0)
        if beyond_reach:
            length = float(np.hypot(self.workspace.length, self.workspace.width))
        distance = length * self._fractions  # along the path
        time = distance / np.linalg.norm(velocity)
        # The arc of a constant body-frame velocity (u, v) turning at a constant yaw rate w: in the start frame,
        # int_0^t R(w s) (u, v) ds = (u S - v C, u C + v S), S = sin(w t) / w, C = (1 - cos(w t)) / w.
        turned = yaw_rate * time
        small = np.abs(turned) < 1e-9
        safe = np.where(small, 1.0, turned)
        sine = np.where(small, time, np.sin(turned) / safe * time)
        versine = np.where(small, 0.0, (1 - np.cos(turned)) / safe * time)
        ahead = velocity[0] * sine - velocity[1] * versine
        left = velocity[0] * versine + velocity[1] * sine
        cos, sin = np.cos(yaws), np.sin(yaws)
        xy = offset + np.stack([ahead * cos - left * sin, ahead * sin + left * cos], axis=-1)
        step = np.diff(np.concatenate([np.broadcast_to(offset, (len(yaws), 1, 2)), xy], axis=1), axis=1)
        # Stopped where the env stops it: in the band by an edge and moving towards that edge, or outside the
        # workspace. In the band only a walk clearly back in goes on: one along the edge is stopped by the
        # gait's first sway outwards.
        inner = self.workspace.half_extent - self.workspace.band_inset(speed)
        back_in = -np.sign(xy) * step >= BACK_IN * np.linalg.norm(step, axis=-1, keepdims=True)
        stopped = np.any((np.abs(xy) > inner) & ~back_in, axis=-1)
        stopped |= np.any(np.abs(xy) > self.workspace.half_extent, axis=-1)
        first_stop = np.where(stopped.any(axis=1), np.argmax(stopped, axis=1), len(distance))
        return np.concatenate([[0.0], distance])[first_stop]

    def _needed(self, best_rooms: dict[str, float]) -> dict[str, float]:
        needed = {}
        for task in WALKS:
            reach = self.reach(task)
            # The whole reach where some heading has it (rooms stop at the reach), else a share of the best.
            needed[task] = reach if best_rooms[task] >= reach else self.fit * best_rooms[task]
        return needed

    def fitting_walk(self, position: Sequence[float], yaw: float, exclude: str | None = None) -> str | None:
        """The walk that fits from ``position`` facing ``yaw`` (the one with more room to spare if both do), other
        than ``exclude``, or ``None``."""
        here = self.rooms(position, np.array([yaw]))
        best = {task: float(rooms.max()) for task, rooms in self.rooms(position, self._headings).items()}
        needed = self._needed(best)
        spare = {
            task: here[task][0] - needed[task]
            for task in WALKS
            if task != exclude and here[task][0] > 0 and here[task][0] >= needed[task]
        }
        return max(spare, key=spare.get) if spare else None

    def schedule(self, position: Sequence[float], yaw: float) -> str:
        """The task to practise from ``position`` facing ``yaw``: the walk that fits (or, now and then, a turn to
        practise), else the turn, the nearer way round, towards the heading with the most room (which
        :meth:`turned` then watches). After a turn that reached its target, or ran out of time having made less
        than ``min_progress``, the walk with more room, fitting or not (:meth:`_better_walk`).

        A walk the band has just stopped is not sent again at once: it went out where its running velocity said it
        would go in (a gait still learning walks differently from rest by an edge than on average), and sent again
        and again it was stopped each time, the robot creeping out with every halt until it left the workspace
        (the README's Autonomy section). So the next schedule leaves it out: the other walk if that fits, else as
        where no walk fits (a turn, or the other walk)."""
        stopped, self.stopped_walk = self.stopped_walk, None
        refit = False  # a turn that got there, after which only a walk that fits goes
        if self.target_heading is not None:  # a turn has just ended
            progress = self._start_remaining - self._to_turn(yaw)
            reached, self.target_heading = self._reached, None
            self.turns_reached += reached
            refit = reached and self.turns_reached < self.turns_to_fit
            if reached:
                self.stalled_turn = None
            elif progress < self.min_progress:
                self.stalled_turn = "left" if self._direction == 1 else "right"
            if (reached and not refit) or progress < self.min_progress:  # it did what it could: walk the better way
                return self._walk(self._better_walk(position, yaw))
        walk = self.fitting_walk(position, yaw, exclude=stopped)
        if walk is not None:
            practice = self._turn_to_practise(position)
            return self._walk(walk) if practice is None else self._turn(practice)
        # The turns that may go: by an edge only the competent ones (unless turn_before_competent), and with
        # competent_turns_only, anywhere once one is.
        competent = [turn for turn in TURNS if self.turn_rates[turn] >= self.competent_yaw_rate]
        competent_only = (not self.turn_before_competent and self._by_an_edge(position)) or (
            self.competent_turns_only and bool(competent)
        )
        allowed = competent if competent_only else list(TURNS)
        if self.skip_stalled_turns and self.stalled_turn in allowed and len(allowed) > 1:
            allowed.remove(self.stalled_turn)
        if not allowed:
            return self._walk(self._better_walk(position, yaw, exclude=stopped))
        needed = self._needed({task: float(room.max()) for task, room in self.rooms(position, self._headings).items()})
        # Each heading's walk with the most room against what it needs, the room measured past the reach too, so
        # that the headings with room to spare rank above those that just fit; of the best (within 5 %, and fitting
        # where any fits: a turn onto a heading a few degrees on that still does not fit changes nothing), the one
        # the turns that may go reach soonest, each at its running yaw rate (at least RATE_FLOOR: the nearer way round
        # while neither turns).
        rooms = self.rooms(position, self._headings, beyond_reach=True)
        score = np.max([rooms[task] / max(needed[task], 1e-9) for task in WALKS], axis=0)
        best = score.max()
        candidates = self._headings[score >= (max(0.95 * best, 1.0) if best >= 1.0 else 0.95 * best)]
        left = np.array([_angle_to(heading, yaw) for heading in candidates]) % (2 * np.pi)  # turned left
        rates = [max(self.turn_rates[turn], RATE_FLOOR) if turn in allowed else 0.0 for turn in TURNS]
        with np.errstate(divide="ignore"):  # a turn that may not go takes forever
            times = np.stack([left, (2 * np.pi - left) % (2 * np.pi)]) / np.array([[rate] for rate in rates])
        way, best = np.unravel_index(int(np.argmin(times)), times.shape)
        if refit and min(left[best], 2 * np.pi - left[best]) <= self.tolerance:  # it stands where a turn would end
            return self._walk(self._better_walk(position, yaw))
        if self.turn_travel_margin > 0:  # only a turn whose travel stays out of the edge strip
            room = self.workspace.clearance(position) - EDGE_STRIP_M
            travels = [
                self.turn_travel_margin * self.turn_travel[turn] * min(float(times[k].min()), self.episode_duration_s)
                for k, turn in enumerate(TURNS)
            ]
            if travels[way] > room:
                other = 1 - way
                if TURNS[other] not in allowed or travels[other] > room:
                    return self._walk(self._better_walk(position, yaw, exclude=stopped))
                way, best = other, int(np.argmin(times[other]))
        self.target_heading, self._direction, self._reached = float(candidates[best]), (1, -1)[way], False
        self._start_remaining = self._remaining = self._to_turn(yaw)
        return self._turn(TURNS[way])

    def _better_walk(self, position: Sequence[float], yaw: float, exclude: str | None = None) -> str:
        """The walk with more room from ``position`` facing ``yaw``, fitting or not; where neither has any (deep in
        the band of a small workspace), the one towards the centre, as the paper's rule picks; the other one if
        that is ``exclude``."""
        if exclude is not None:
            return next(task for task in WALKS if task != exclude)
        here = self.rooms(position, np.array([yaw]))
        if max(here[task][0] for task in WALKS) > 0:
            return max(WALKS, key=lambda task: here[task][0])
        return schedule_task(centre_bearing(position, yaw, self.workspace.center), TWO_TASKS)

    def _to_turn(self, yaw: float) -> float:
        """The angle (rad, in [0, 2 pi)) the turn under way still has to turn from ``yaw``, in its direction."""
        return float((self._direction * _angle_to(self.target_heading, yaw)) % (2 * np.pi))

    def _turn_to_practise(self, position: Sequence[float]) -> str | None:
        """The turn that is due for practice from ``position`` instead of a walk that fits, if any: ``practice_turn``
        until a turn turns at ``practice_until_yaw_rate``, in the open only."""
        if self.practice_every is None or self.walks_since_turn < self.practice_every - 1:
            return None
        if np.any(np.abs(np.asarray(position[:2], dtype=float) - self.workspace.center) > self._open_half_extent()):
            return None
        if max(self.turn_rates.values()) >= self.practice_until_yaw_rate:
            return None
        return self.practice_turn

    def _open_half_extent(self) -> np.ndarray:
        """The half extent (m) of the open floor where turns are practised: ``practice_clearance`` inside the band
        for the faster walk."""
        fastest = max(self.speed(task) for task in WALKS)
        return self.workspace.half_extent - self.workspace.band_inset(fastest) - self.practice_clearance

    def _by_an_edge(self, position: Sequence[float]) -> bool:
        """Whether ``position`` lies within the band's fixed margin of an edge."""
        to_edge = self.workspace.half_extent - np.abs(np.asarray(position[:2], dtype=float) - self.workspace.center)
        return bool(np.any(to_edge < self.workspace.margin))

    def _walk(self, task: str) -> str:
        self.walks_since_turn += 1
        self.turns_reached = 0
        return task

    def _turn(self, task: str) -> str:
        self.walks_since_turn = 0
        return task

    def turned(self, yaw: float) -> bool:
        """Whether the turn under way has brought the heading within ``tolerance`` of its target, or past it (the
        angle still to turn jumped up by more than half a turn: it went through 0)."""
        if self.target_heading is None:
            return False
        remaining = self._to_turn(yaw)
        crossed = remaining > self._remaining + np.pi
        self._remaining = remaining
        self._reached = min(remaining, 2 * np.pi - remaining) <= self.tolerance or crossed
        return self._reached

    def state(self) -> dict[str, Any]:
        """What a resumed run needs to schedule as this one would."""
        return dict(
            velocities={task: velocity.tolist() for task, velocity in self.velocities.items()},
            yaw_rates=dict(self.yaw_rates),
            yaw_variances=dict(self.yaw_variances),
            turn_rates=dict(self.turn_rates),
            turn_travel=dict(self.turn_travel),
            target_heading=self.target_heading,
            direction=self._direction,
            start_remaining=self._start_remaining,
            remaining=self._remaining,
            reached=self._reached,
            walks_since_turn=self.walks_since_turn,
            turns_reached=self.turns_reached,
            stopped_walk=self.stopped_walk,
            stalled_turn=self.stalled_turn,
        )

    def restore(self, state: dict[str, Any]) -> None:
        """Take up :meth:`state` (one saved before the turns were practised has no turn rates: they start at 0)."""
        velocities, yaw_rates = state["velocities"], state["yaw_rates"]
        arrays = {task: np.asarray(velocity, dtype=float) for task, velocity in velocities.items()}
        if set(arrays) != set(WALKS) or not all(v.shape == (2,) and np.isfinite(v).all() for v in arrays.values()):
            raise ValueError(f"scheduler velocities must be pairs of numbers for {WALKS}, got {velocities!r}")
        if set(yaw_rates) != set(WALKS) or not all(np.isfinite(v) for v in yaw_rates.values()):
            raise ValueError(f"scheduler yaw rates must be numbers for {WALKS}, got {yaw_rates!r}")
        self.velocities = arrays
        self.yaw_rates = {task: float(yaw_rates[task]) for task in WALKS}
        yaw_variances = state.get("yaw_variances", dict.fromkeys(WALKS, 0.0))  # a state saved before: none learned
        if set(yaw_variances) != set(WALKS) or not all(np.isfinite(v) and v >= 0 for v in yaw_variances.values()):
            raise ValueError(f"scheduler yaw variances must be non-negative numbers for {WALKS}, got {yaw_variances!r}")
        self.yaw_variances = {task: float(yaw_variances[task]) for task in WALKS}
        turn_rates = state.get("turn_rates", dict.fromkeys(TURNS, 0.0))
        if set(turn_rates) != set(TURNS) or not all(np.isfinite(v) for v in turn_rates.values()):
            raise ValueError(f"scheduler turn rates must be numbers for {TURNS}, got {turn_rates!r}")
        self.turn_rates = {task: float(turn_rates[task]) for task in TURNS}
        turn_travel = state.get("turn_travel", dict.fromkeys(TURNS, 0.0))  # a state saved before: no travel learned
        if set(turn_travel) != set(TURNS) or not all(np.isfinite(v) and v >= 0 for v in turn_travel.values()):
            raise ValueError(f"scheduler turn travel must be non-negative numbers for {TURNS}, got {turn_travel!r}")
        self.turn_travel = {task: float(turn_travel[task]) for task in TURNS}
        self.target_heading = None if state["target_heading"] is None else float(state["target_heading"])
        if "direction" in state:
            self._direction = int(state["direction"])
            self._start_remaining, self._remaining = float(state["start_remaining"]), float(state["remaining"])
        else:  # an older state: its turn went the nearer way round, and is judged from where it then was
            offset = state.get("offset") or 0.0
            self._direction = 1 if offset >= 0 else -1
            self._start_remaining = self._remaining = abs(offset)
        if self._direction not in (1, -1):
            raise ValueError(f"scheduler turn direction must be 1 or -1, got {state['direction']!r}")
        self._reached = bool(state.get("reached", False))
        self.walks_since_turn = int(state.get("walks_since_turn", 0))
        self.turns_reached = int(state.get("turns_reached", 0))
        stopped_walk = state.get("stopped_walk")
        if stopped_walk is not None and stopped_walk not in WALKS:
            raise ValueError(f"scheduler stopped_walk must be one of {WALKS} or None, got {stopped_walk!r}")
        self.stopped_walk = stopped_walk
        stalled_turn = state.get("stalled_turn")  # a state saved before: none remembered
        if stalled_turn is not None and stalled_turn not in TURNS:
            raise ValueError(f"scheduler stalled_turn must be one of {TURNS} or None, got {stalled_turn!r}")
        self.stalled_turn = stalled_turn


def _angle_to(target: float, yaw: float) -> float:
    """The signed angle (rad, in [-pi, pi)) from ``yaw`` to ``target``: positive to the left."""
    return float((target - yaw + np.pi) % (2 * np.pi) - np.pi)
