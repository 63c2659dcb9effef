"""The multi-task scheduler's geometry, workspace presets, and the scheduling loop with scripted walkers."""

import json

import numpy as np
import pytest
from conftest import ZERO_ACTION

from minitaur_env.scheduler import FOUR_TASKS, TWO_TASKS, WALKS, RoomScheduler, centre_bearing, schedule_task, task_set
from minitaur_env.testing import ScriptedWalker, creep_from_a_side
from minitaur_env.testing import run_scripted as run_walker
from minitaur_env.workspace import WORKSPACE_PRESETS, Workspace, workspace_size
from train.train import TrainConfig

EPS = 1e-6


@pytest.mark.parametrize(
    "position, yaw, two, four",
    [
        ((-1.0, 0.0), 0.0, "forward", "forward"),  # centre straight ahead
        ((1.0, 0.0), 0.0, "backward", "backward"),  # centre behind
        ((1.0, 0.0), np.pi, "forward", "forward"),  # turned round: now ahead
        ((0.0, -1.0), 0.0, "forward", "left"),  # centre on the left (bearing +pi/2): a border for two tasks
        ((0.0, 1.0), 0.0, "forward", "right"),
        ((0.0, 1.0), np.pi / 2, "backward", "backward"),  # facing +y, centre behind
        ((-1.0, -1.0), 0.0, "forward", "forward"),  # bearing +pi/4: the four-task border belongs to forward
        ((1.0, -1.0), 0.0, "backward", "backward"),  # bearing +3pi/4: backward
    ],
)
def test_robots_at_given_poses_get_the_expected_task(position, yaw, two, four):
    bearing = centre_bearing(position, yaw, (0.0, 0.0))
    assert schedule_task(bearing, TWO_TASKS) == two
    assert schedule_task(bearing, FOUR_TASKS) == four


@pytest.mark.parametrize(
    "border, before, after",
    [
        (np.pi / 4, "forward", "left"),
        (3 * np.pi / 4, "left", "backward"),
        (-np.pi / 4, "forward", "right"),
        (-3 * np.pi / 4, "right", "backward"),
    ],
)
def test_headings_either_side_of_the_four_task_borders(border, before, after):
    inner, outer = np.sign(border) * (abs(border) - EPS), np.sign(border) * (abs(border) + EPS)
    assert schedule_task(inner, FOUR_TASKS) == before
    assert schedule_task(outer, FOUR_TASKS) == after


def test_headings_either_side_of_the_two_task_border():
    for side in (1.0, -1.0):
        assert schedule_task(side * (np.pi / 2 - EPS), TWO_TASKS) == "forward"
        assert schedule_task(side * (np.pi / 2 + EPS), TWO_TASKS) == "backward"


def test_task_sets_and_presets_validate():
    assert task_set(2) == TWO_TASKS and task_set(["backward", "forward"]) == TWO_TASKS and task_set(4) == FOUR_TASKS
    with pytest.raises(ValueError, match="3"):
        task_set(3)
    with pytest.raises(ValueError, match="left"):
        task_set(["forward", "left"])
    assert workspace_size("small") == (1.2, 0.8) and WORKSPACE_PRESETS["large"] == (5.0, 2.0)
    with pytest.raises(ValueError, match="huge"):
        workspace_size("huge")


def test_workspace_leaving_is_near_and_moving_out():
    ws = Workspace(2.0, 1.4, margin=0.2)
    assert ws.leaving((0.9, 0.0), (0.01, 0.0)) and not ws.leaving((0.9, 0.0), (-0.01, 0.0))
    assert ws.leaving((0.0, -0.6), (0.0, -0.01)) and not ws.leaving((0.0, -0.6), (0.01, 0.0))
    assert not ws.leaving((0.5, 0.0), (0.01, 0.0))  # moving out, but far from the edge


def test_the_band_widens_with_the_outward_speed():
    ws = Workspace(5.0, 2.0, margin=0.2, stopping_time_s=0.3)
    assert ws.leaving((0.0, 0.6), (0.0, 1.0))  # 0.3 m from the band at 1 m/s: inside it in 0.3 s
    assert not ws.leaving((0.0, 0.6), (0.0, 0.5)) and not ws.leaving((0.0, 0.6), (0.0, -1.0))
    assert not Workspace(5.0, 2.0, margin=0.2).leaving((0.0, 0.6), (0.0, 1.0))  # the paper's fixed band
    np.testing.assert_allclose(ws.scheduling_goal((1.6, 0.6), (0.0, 1.0)), (1.6, 0.0))
    np.testing.assert_allclose(ws.scheduling_goal((1.6, 0.6)), (0.0, 0.0))
    with pytest.raises(ValueError, match="stopping_time_s"):
        Workspace(5.0, 2.0, stopping_time_s=-0.1)


def test_room_along_a_direction_is_the_distance_to_the_boundary():
    ws = Workspace(5.0, 2.0, center=(1.0, 0.0))
    assert ws.room((1.0, 0.0), (1.0, 0.0)) == pytest.approx(2.5) and ws.room((1.0, 0.0), (0.0, -1.0)) == pytest.approx(1.0)
    # the corner trap of bench.corner_starts: at -50 degrees from (-1.25, -0.71) both ways meet a side within 0.4 m
    heading = np.array([np.cos(np.radians(-50)), np.sin(np.radians(-50))])
    assert ws.room((-1.25, -0.71), heading) == pytest.approx(0.29 / np.sin(np.radians(50)))
    assert ws.room((-1.25, -0.71), -heading) == pytest.approx(0.25 / np.cos(np.radians(50)))
    assert ws.room((4.0, 0.0), (-1.0, 0.0)) == 0.0  # outside


def test_scheduling_goal_is_straight_back_in_from_the_margin():
    ws = Workspace(5.0, 2.0, margin=0.2)
    np.testing.assert_allclose(ws.scheduling_goal((1.6, 0.5)), (0.0, 0.0))  # away from the edges: the centre
    np.testing.assert_allclose(ws.scheduling_goal((1.6, 0.85)), (1.6, 0.0))  # by a long side: across it
    np.testing.assert_allclose(ws.scheduling_goal((-2.4, 0.1)), (0.0, 0.1))  # by a short side
    np.testing.assert_allclose(ws.scheduling_goal((2.4, -0.9)), (0.0, 0.0))  # in a corner: the centre
    np.testing.assert_allclose(Workspace(5.0, 2.0, margin=0.0).scheduling_goal((1.6, 0.99)), (0.0, 0.0))


def test_by_a_long_side_a_steep_walker_is_sent_back_across_it_not_on_towards_it():
    # Stopped at y=0.85 while walking forward at 120 degrees: the centre lies 84 degrees to its right, in the
    # forward half, but forward would carry it on out through the side it is next to.
    position, yaw = (1.6, 0.85), np.radians(120)
    ws = Workspace(5.0, 2.0, margin=0.2)
    assert schedule_task(centre_bearing(position, yaw, ws.center), TWO_TASKS) == "forward"
    assert schedule_task(centre_bearing(position, yaw, ws.scheduling_goal(position)), TWO_TASKS) == "backward"


def walk_steep_and_fast(env, steps=1500, **walker):
    """The late gaits of bench.walking: 1 m/s, 60 degrees off the long axis. From (2.1, -0.2) it reaches the
    long side at x = 1.5, with the centre in its forward half."""
    env.reset(seed=0)
    env.unwrapped.backend.set_torso_pose((2.1, -0.2), np.radians(120))
    walker, path, tasks = ScriptedWalker(speed=1.0, **walker), [], []
    for _ in range(steps):
        _, _, terminated, truncated, info = walker.step(env)
        path.append((info["x"], info["y"]))
        if terminated or truncated:
            tasks.append(env.reset()[1]["task"])
    return np.array(path), tasks, env.unwrapped.human_effort


def test_two_tasks_keep_a_fast_walker_at_a_steep_angle_inside_the_long_workspace(make_env):
    path, tasks, effort = walk_steep_and_fast(make_env(tasks=2, episode_duration_s=2.0))
    assert effort.manual_resets == 0 and effort.boundary_truncations >= 10 and {"forward", "backward"} <= set(tasks)
    assert np.all(np.abs(path[:, 1]) < 0.85)  # turned back as it entered the margin (0.2 m)


def test_a_band_that_widens_with_speed_leaves_a_slow_turner_room(make_env):
    # Reversing 1 m/s in 1 s, it covers 0.25 m before it stops: more than the 0.2 m band.
    fixed = make_env(tasks=2, episode_duration_s=2.0)
    widening = make_env(tasks=2, episode_duration_s=2.0, boundary_stopping_s=0.3)
    _, _, fixed_effort = walk_steep_and_fast(fixed, turnaround_s=1.0)
    path, _, widening_effort = walk_steep_and_fast(widening, turnaround_s=1.0)
    assert fixed_effort.manual_resets_out_of_workspace >= 1
    assert widening_effort.manual_resets == 0 and np.all(np.abs(path[:, 1]) < 0.9)


def run_scripted(env, steps, **walker):
    path, tasks = run_walker(env, steps, **walker)
    return path, tasks, env.unwrapped.human_effort


@pytest.mark.parametrize("tasks", [2, 4])
def test_scheduling_keeps_a_scripted_walker_inside_a_small_workspace(make_env, tasks):
    env = make_env(workspace="small", boundary_margin=0.1, episode_duration_s=2.0, tasks=tasks)
    path, scheduled, effort = run_scripted(env, steps=1500)
    assert effort.manual_resets == 0 and effort.falls == 0
    assert np.all(np.abs(path[:, 0]) <= 0.6) and np.all(np.abs(path[:, 1]) <= 0.4)
    assert {"forward", "backward"} <= set(scheduled)  # it went both ways
    assert effort.boundary_truncations > 0  # and the early termination did its part


def test_single_task_walker_leaves_and_needs_manual_resets(make_env):
    env = make_env(workspace="small", boundary_margin=0.1, episode_duration_s=2.0)  # tasks=None: forward only
    _, scheduled, effort = run_scripted(env, steps=1500)
    assert set(scheduled) == {"forward"}
    assert effort.manual_resets_out_of_workspace >= 5  # 30 s at 0.4 m/s in a 1.2 m workspace


def test_sideways_drift_defeats_two_tasks_but_not_four(make_env):
    # A gait that drifts left while walking (as the SAC probe of the issue did, 3.5 m in 8.9 m): forward and
    # backward both push it out through a long side; turning towards the centre brings it back.
    two = make_env(workspace="medium", episode_duration_s=2.0, tasks=2)
    four = make_env(workspace="medium", episode_duration_s=2.0, tasks=4)
    _, _, effort_two = run_scripted(two, steps=2500, drift=0.15)
    path, scheduled, effort_four = run_scripted(four, steps=2500, drift=0.15)
    assert effort_two.manual_resets_out_of_workspace > 0
    assert effort_four.manual_resets == 0 and {"left", "right"} & set(scheduled)


def test_reset_info_reports_the_scheduled_task_and_switches(make_env):
    env = make_env(tasks=2)
    _, info = env.reset(seed=0)
    assert info["task"] == "forward"  # at the centre: bearing 0
    env.unwrapped.backend.set_torso_pose((1.0, 0.0), 0.0)  # centre behind
    env.step(ZERO_ACTION)
    _, info = env.reset()
    assert info["task"] == "backward" and info["task_switched"] and info["human_effort"]["task_switches"] == 1
    _, _, _, _, step_info = env.step(ZERO_ACTION)
    assert step_info["task"] == "backward"


def test_room_with_an_inset_ends_at_the_line_that_far_inside_and_is_0_past_it():
    ws = Workspace(5.0, 2.0, margin=0.2)
    assert ws.room((0.0, 0.0), (1.0, 0.0), inset=0.5) == pytest.approx(2.0)
    assert ws.room((0.0, 0.0), (0.0, 1.0), inset=0.5) == pytest.approx(0.5)
    assert ws.room((0.0, 0.8), (0.0, 1.0), inset=0.5) == 0.0  # already past it, moving on out
    assert ws.room((0.0, 0.8), (0.0, -1.0), inset=0.5) == pytest.approx(1.3)  # walking back in
    assert ws.band_inset(0.8) == 0.2 and Workspace(5.0, 2.0, margin=0.2, stopping_time_s=0.3).band_inset(0.8) == 0.44


def trained_scheduler(
    speed=0.8,
    yaw_rate=0.0,
    episode_duration_s=2.5,
    turn_before_competent=True,
    reach_margin=1.0,
    **scheduler_kwargs,
):
    """A scheduler whose walks went ``speed`` (m/s) veering at ``yaw_rate``; by default it sends the turns where no walk
    fits whatever they learned, for the tests of where they go."""
    ws = Workspace(*WORKSPACE_PRESETS["large"], margin=0.2, stopping_time_s=0.3)
    scheduler = RoomScheduler(
        ws,
        episode_duration_s,
        smoothing=1.0,
        turn_before_competent=turn_before_competent,
        reach_margin=reach_margin,
        **scheduler_kwargs,
    )
    for task, sign in (("forward", 1), ("backward", -1)):
        scheduler.record_episode(task, (sign * speed, 0.0), yaw_rate, steps=125)
    return scheduler


def test_the_room_scheduler_walks_where_the_walk_fits_and_turns_where_it_does_not():
    scheduler = RoomScheduler(Workspace(5.0, 2.0), 2.5)
    assert scheduler.schedule((0.0, 0.0), np.pi / 2) == "forward"  # gaits that have not moved: everything fits
    scheduler = trained_scheduler()  # 0.8 m/s: 2 m in an episode, before a band 0.44 m wide
    assert scheduler.schedule((0.0, 0.0), 0.0) == "forward"  # 2.06 m ahead, 2.06 m behind: forward on a tie
    assert scheduler.schedule((1.0, 0.0), 0.0) == "backward"  # 1.06 m ahead, 3.06 m behind
    rooms = scheduler.rooms((0.0, 0.0), np.array([np.pi / 2]))
    assert rooms["forward"][0] == pytest.approx(0.56, abs=0.05)  # across the width
    turn = scheduler.schedule((0.0, 0.0), np.radians(80))  # steep: neither way fits
    # towards the long axis, the nearer way: the nearest of the headings with the most room (to the band at an end)
    assert turn == "right" and 0 <= scheduler.target_heading < np.radians(15)
    assert not scheduler.turned(np.radians(40)) and scheduler.turned(scheduler.target_heading + 0.05)
    assert scheduler.schedule((0.0, 0.0), np.radians(3)) in ("forward", "backward") and scheduler.target_heading is None


def test_a_turn_ends_when_it_swings_past_its_target_but_not_when_it_turns_away():
    scheduler = trained_scheduler()
    assert scheduler.schedule((0.0, 0.0), np.radians(-80)) == "left"
    assert not scheduler.turned(np.radians(-20)) and scheduler.turned(np.radians(8))  # past 0 in one step: done
    scheduler.schedule((0.0, 0.0), np.radians(-80))  # the walk after the turn
    assert scheduler.schedule((0.0, 0.0), np.radians(-80)) == "left"
    assert not scheduler.turned(np.radians(-150)) and not scheduler.turned(np.radians(170))  # the wrong way round


def test_the_room_scheduler_predicts_a_veering_gaits_arc():
    straight, veering = trained_scheduler(), trained_scheduler(yaw_rate=0.4)  # 1 rad in an episode, to the left
    position, yaw = (-1.0, -0.3), 0.0
    assert straight.fitting_walk(position, yaw) == "forward"  # 2 m along the axis: room
    assert veering.fitting_walk(position, yaw) is None  # the arc bends into the band by the side within 2 m
    assert veering.schedule(position, yaw) == "right"  # it starts aimed to the right of where it must go


def test_a_walk_fits_only_where_its_room_holds_the_reach_margin_times_its_reach():
    exact, stretched = trained_scheduler(speed=0.6), trained_scheduler(speed=0.6, reach_margin=1.3)  # 1.5 and 1.95 m
    position = (0.3, 0.0)  # facing +x: 1.82 m ahead to the band at 0.6 m/s, 2.42 m behind
    assert exact.rooms(position, np.array([0.0]))["forward"][0] == pytest.approx(1.5)  # rooms stop at the reach
    assert stretched.rooms(position, np.array([0.0]))["forward"][0] == pytest.approx(1.82, abs=0.05)
    assert exact.fitting_walk(position, 0.0, exclude="backward") == "forward"
    assert stretched.fitting_walk(position, 0.0, exclude="backward") is None
    assert stretched.fitting_walk(position, 0.0) == "backward"
    assert stretched.reach("forward") == pytest.approx(1.3 * exact.reach("forward"))


def test_the_room_scheduler_state_round_trips_and_bad_settings_are_refused():
    scheduler = trained_scheduler(yaw_rate=0.1)
    scheduler.schedule((0.0, 0.0), np.radians(80))
    copy = RoomScheduler(scheduler.workspace, 2.5)
    copy.restore(json.loads(json.dumps(scheduler.state())))
    assert copy.state() == json.loads(json.dumps(scheduler.state())) and copy.target_heading is not None
    with pytest.raises(ValueError, match="velocities"):
        copy.restore({**scheduler.state(), "velocities": {"forward": [np.nan, 0.0], "backward": [0.0, 0.0]}})
    for kwargs, named in [
        (dict(fit=0.0), "fit"),
        (dict(smoothing=1.5), "smoothing"),
        (dict(headings=0), "headings"),
        (dict(reach_margin=0.9), "reach_margin"),
    ]:
        with pytest.raises(ValueError, match=named):
            RoomScheduler(scheduler.workspace, 2.5, **kwargs)


def test_the_practice_turn_is_practised_in_every_third_episode_until_a_turn_turns():
    scheduler = trained_scheduler()
    tasks = [scheduler.schedule((0.0, 0.0), 0.0) for _ in range(6)]  # on the long axis: the walks fit
    assert tasks == ["forward", "forward", "left", "forward", "forward", "left"]
    scheduler.record_episode("left", (0.0, 0.0), 0.1, steps=125)  # turns left, slowly
    scheduler.record_episode("right", (0.0, 0.0), -0.12, steps=125)  # turns right a little faster: still left
    assert [scheduler.schedule((0.0, 0.0), 0.0) for _ in range(3)] == ["forward", "forward", "left"]
    rightwards = RoomScheduler(scheduler.workspace, 2.5, practice_turn="right")
    assert [rightwards.schedule((0.0, 0.0), 0.0) for _ in range(3)] == ["forward", "forward", "right"]
    scheduler.record_episode("right", (0.0, 0.0), -0.2, steps=125)  # 0.15 rad/s or more: no more practice
    assert {scheduler.schedule((0.0, 0.0), 0.0) for _ in range(6)} == {"forward"}
    unpractised = RoomScheduler(scheduler.workspace, 2.5, practice_every=None)
    assert {unpractised.schedule((0.0, 0.0), 0.0) for _ in range(6)} == {"forward"}
    with pytest.raises(ValueError, match="practice_every"):
        RoomScheduler(scheduler.workspace, 2.5, practice_every=0)
    with pytest.raises(ValueError, match="practice_turn"):
        RoomScheduler(scheduler.workspace, 2.5, practice_turn="forward")
    with pytest.raises(ValueError, match="turn_before_competent"):
        RoomScheduler(scheduler.workspace, 2.5, turn_before_competent="no")


def test_practice_can_go_on_past_competence_until_a_turn_turns_at_a_higher_rate():
    scheduler = trained_scheduler()
    longer = RoomScheduler(scheduler.workspace, 2.5, practice_until_yaw_rate=0.3)
    longer.velocities, longer.yaw_rates = dict(scheduler.velocities), dict(scheduler.yaw_rates)
    longer.record_episode("left", (0.0, 0.0), 0.6, steps=125)  # a lucky episode: running rate 0.18, competent
    assert longer.turn_rates["left"] >= longer.competent_yaw_rate
    assert [longer.schedule((0.0, 0.0), 0.0) for _ in range(3)] == ["forward", "forward", "left"]  # practised on
    longer.record_episode("left", (0.0, 0.0), 0.6, steps=125)  # 0.31 rad/s: done
    assert {longer.schedule((0.0, 0.0), 0.0) for _ in range(6)} == {"forward"}
    for bad in (0.1, np.nan, True, "fast"):  # below competent_yaw_rate (0.15), not a number
        with pytest.raises(ValueError, match="practice_until_yaw_rate"):
            RoomScheduler(scheduler.workspace, 2.5, practice_until_yaw_rate=bad)


def test_the_env_passes_the_room_schedulers_knobs_and_refuses_unknown_ones(make_env):
    env = make_env(tasks=4, scheduler="room", room_scheduler_kwargs=dict(practice_until_yaw_rate=0.4, practice_every=4))
    scheduler = env.unwrapped.room_scheduler
    assert scheduler.practice_until_yaw_rate == 0.4 and scheduler.practice_every == 4
    assert make_env(tasks=4, scheduler="room").unwrapped.room_scheduler.practice_until_yaw_rate == 0.15
    with pytest.raises(ValueError, match="unknown room_scheduler_kwargs key.*practise_until"):
        make_env(tasks=4, scheduler="room", room_scheduler_kwargs=dict(practise_until=0.4))
    with pytest.raises(ValueError, match="room_scheduler_kwargs are for scheduler='room'"):
        make_env(tasks=4, room_scheduler_kwargs=dict(practice_every=4))
    with pytest.raises(ValueError, match="room_scheduler_kwargs must be"):
        make_env(tasks=4, scheduler="room", room_scheduler_kwargs=[("practice_every", 4)])
    with pytest.raises(ValueError, match="cannot set 'episode_duration_s'"):
        make_env(tasks=4, scheduler="room", room_scheduler_kwargs=dict(episode_duration_s=9.0))
    with pytest.raises(ValueError, match="fit must be.*'wide'"):  # a string from a configuration, named
        make_env(tasks=4, scheduler="room", room_scheduler_kwargs=dict(fit="wide"))


def test_a_walk_the_band_just_stopped_is_not_sent_again_at_once():
    scheduler = trained_scheduler(turn_before_competent=False)
    along = (2.35, 0.0), 0.0  # on the long axis, 0.15 m from the +x end: backward fits, forward has no room
    assert scheduler.schedule(*along) == "backward"
    scheduler.record_episode("backward", (-0.8, 0.0), 0.0, steps=20, stopped_by_band=True)
    assert scheduler.stopped_walk == "backward"
    assert scheduler.schedule(*along) == "forward"  # the other walk, though it does not fit
    assert scheduler.stopped_walk is None
    assert scheduler.schedule(*along) == "backward"  # once only
    scheduler.record_episode("backward", (-0.8, 0.0), 0.0, steps=125)  # ended at its time limit
    assert scheduler.schedule(*along) == "backward"
    # Where a walk fits after the stop, the other one that fits goes (both fit from the centre).
    scheduler.record_episode("forward", (0.8, 0.0), 0.0, steps=20, stopped_by_band=True)
    scheduler.walks_since_turn = 0  # no turn practice due
    assert scheduler.schedule((0.0, 0.0), 0.0) == "backward"
    scheduler.record_episode("left", (0.0, 0.0), 0.0, steps=20, stopped_by_band=True)  # a turn: nothing excluded
    assert scheduler.stopped_walk is None
    scheduler.record_episode("forward", (0.8, 0.0), 0.0, steps=20, stopped_by_band=True)
    copy = RoomScheduler(scheduler.workspace, 2.5)
    copy.restore(json.loads(json.dumps(scheduler.state())))
    assert copy.stopped_walk == "forward"
    with pytest.raises(ValueError, match="stopped_walk"):
        copy.restore({**scheduler.state(), "stopped_walk": "left"})


def test_the_env_tells_the_room_scheduler_which_walk_the_band_stopped(make_env):
    env = make_env(tasks=4, scheduler="room", boundary_grace_s=0.0)
    _, info = env.reset(seed=0)
    assert info["task"] == "forward"  # from the centre, facing along the long axis
    # It went the wrong way, out into the band at the -x end, facing +x: forward would fit from there.
    env.unwrapped.backend.set_torso_pose((-2.4, 0.0), 0.0)
    _, _, _, truncated, step_info = env.step(np.zeros(8, dtype=np.float32))
    assert truncated and step_info["truncation_reason"] == "boundary"
    assert env.unwrapped._room_scheduler.fitting_walk((-2.4, 0.0), 0.0) == "forward"
    _, info = env.reset()
    assert info["task"] == "backward"


def test_by_an_edge_where_no_walk_fits_only_a_competent_turn_is_sent():
    scheduler = trained_scheduler(turn_before_competent=False)
    steep, by_the_edge = np.radians(80), (0.0, 0.85)  # 0.15 m from the +y edge; neither way fits
    assert scheduler.fitting_walk(by_the_edge, steep) is None and scheduler.fitting_walk((0.0, 0.0), steep) is None
    # Neither turn turns yet: the walk with more room (back in) goes, and no turn is under way.
    assert scheduler.schedule(by_the_edge, steep) == "backward" and scheduler.target_heading is None
    scheduler.record_episode("right", (0.0, 0.0), -0.14, steps=125)  # turns right, not yet competently
    assert scheduler.schedule(by_the_edge, steep) == "backward"
    assert scheduler.schedule((0.0, 0.0), steep) == "right"  # in the open it is sent, as it still learns
    scheduler.turned(steep)
    scheduler.schedule((0.0, 0.0), steep)  # that turn ended where it began: a walk
    scheduler.record_episode("left", (0.0, 0.0), 0.16, steps=125)  # a left turn that turns
    # By the edge the left goes (about 65 degrees, to a heading back in), although the right would get to the
    # mirrored heading sooner (about 45 degrees at 0.14 rad/s), as it does where any turn is sent.
    assert scheduler.schedule(by_the_edge, steep) == "left" and scheduler.target_heading is not None
    anyway = trained_scheduler(turn_before_competent=True)
    anyway.restore(scheduler.state())
    anyway.target_heading = None
    assert anyway.schedule(by_the_edge, steep) == "right"


@pytest.mark.parametrize("competent_turns_only", [True, False])
def test_once_a_turn_is_competent_only_competent_turns_go_with_competent_turns_only(competent_turns_only):
    # Near the +x end and the -y side, outside the band's fixed margin, facing along the long axis: no walk fits. The
    # left turn turns, the right one does not yet (0.12 rad/s, below competent_yaw_rate): without the knob the right
    # turn goes, the nearer way round at its running rate, as it went twelve times in a run without getting anywhere.
    scheduler = trained_scheduler(turn_before_competent=False, competent_turns_only=competent_turns_only)
    scheduler.record_episode("left", (0.0, 0.0), 0.3, steps=125)
    scheduler.record_episode("right", (0.0, 0.0), -0.12, steps=125)
    where = (1.9, -0.6)
    assert scheduler.fitting_walk(where, 0.0) is None and not scheduler._by_an_edge(where)
    assert scheduler.schedule(where, 0.0) == ("left" if competent_turns_only else "right")
    # Before any turn is competent both go in the open, as they learn.
    learning = trained_scheduler(turn_before_competent=False, competent_turns_only=True)
    learning.record_episode("right", (0.0, 0.0), -0.12, steps=125)
    assert learning.schedule(where, 0.0) == "right"
    with pytest.raises(ValueError, match="competent_turns_only"):
        trained_scheduler(competent_turns_only="yes")


def test_a_turn_that_works_is_taken_the_long_way_round_where_it_gets_there_sooner():
    scheduler = trained_scheduler()
    scheduler.record_episode("left", (0.0, 0.0), 0.3, steps=125)  # a left turn that turns, a right turn that does not
    assert scheduler.schedule((0.0, 0.0), np.radians(80)) == "left"  # about 90 degrees left, not 80 right to 0
    target = scheduler.target_heading % (2 * np.pi)
    assert np.radians(150) < target <= np.pi  # along the long axis, the other way
    assert not scheduler.turned(target - 0.3) and scheduler.turned(target + 0.03)
    slow = trained_scheduler()
    slow.record_episode("left", (0.0, 0.0), 0.015, steps=125)  # below the floor, as the right turn: the nearer way
    assert slow.schedule((0.0, 0.0), np.radians(80)) == "right"


def test_a_turn_that_ran_out_of_time_goes_on_while_it_makes_progress():
    scheduler = trained_scheduler()
    assert scheduler.schedule((0.0, 0.0), np.radians(80)) == "right"  # to about 0, 80 degrees away
    assert not scheduler.turned(np.radians(60))  # its time ran out 20 degrees on
    assert scheduler.schedule((0.0, 0.0), np.radians(60)) == "right"  # another turn, from here
    assert not scheduler.turned(np.radians(57))  # only 3 degrees on: a turn still learning
    assert scheduler.schedule((0.0, 0.0), np.radians(57)) in ("forward", "backward")  # the walks go on


def test_with_turns_to_fit_a_turn_that_got_there_is_followed_by_a_walk_only_where_one_fits_from_where_it_ended():
    position, moved = (0.0, 0.0), (0.6, -0.2)  # a learned turn travels while it turns
    walks = {}
    for turns_to_fit in (1, 2):
        scheduler = trained_scheduler(turns_to_fit=turns_to_fit)
        assert scheduler.schedule(position, np.radians(80)) == "right"
        target = scheduler.target_heading  # 20 degrees: a line that holds a walk from the centre only
        assert scheduler.fitting_walk(position, target) is not None and scheduler.fitting_walk(moved, target) is None
        assert scheduler.turned(target)  # it got there, 0.6 m further on
        walks[turns_to_fit] = scheduler.schedule(moved, target)
        if turns_to_fit == 2:
            assert walks[2] in ("left", "right") and scheduler.turns_reached == 1  # another turn, from here
            assert scheduler.turned(scheduler.target_heading)
            assert scheduler.schedule(moved, scheduler.target_heading + 0.3) in ("forward", "backward")  # 2 in a row
            assert scheduler.turns_reached == 0 and scheduler.target_heading is None
    assert walks[1] in ("forward", "backward")  # the walk with more room, fitting or not
    state = trained_scheduler(turns_to_fit=2).state()
    assert state["turns_reached"] == 0
    with pytest.raises(ValueError, match="turns_to_fit"):
        trained_scheduler(turns_to_fit=0)


def test_a_room_limited_walk_runs_only_as_long_as_its_room_lasts_at_the_reach_margin():
    limited = trained_scheduler(reach_margin=1.3, room_limited_walks=True)  # 0.8 m/s: a reach of 2.6 m in 2.5 s
    rooms = limited.rooms((0.3, 0.0), np.array([0.0]))  # 1.72 m ahead, 2.34 m behind (checked at 50 points)
    assert rooms["forward"][0] == pytest.approx(1.76, abs=0.05) and rooms["backward"][0] == pytest.approx(2.36, abs=0.05)
    for task in ("forward", "backward"):  # each room at 1.3 x 0.8 m/s: 1.65 s and 2.25 s
        assert limited.walk_duration(task, (0.3, 0.0), 0.0) == pytest.approx(rooms[task][0] / 1.04)
    assert limited.walk_duration("forward", (1.7, 0.0), 0.0) == 1.0  # 0.36 m: min_walk_s
    assert limited.walk_duration("left", (1.7, 0.0), 0.0) == 2.5  # turns run their full time
    assert limited.walk_duration("forward", (-1.0, 0.0), 0.0) == 2.5  # 3.06 m ahead: it fits
    unlimited = trained_scheduler(reach_margin=1.3)
    assert unlimited.walk_duration("forward", (0.3, 0.0), 0.0) == 2.5
    with pytest.raises(ValueError, match="min_walk_s"):
        trained_scheduler(room_limited_walks=True, min_walk_s=0.0)


def test_the_env_ends_a_room_limited_walk_at_its_time_limit_and_a_resumed_one_keeps_it(make_env, tmp_path):
    settings = dict(tasks=4, scheduler="room", episode_duration_s=2.5, boundary_stopping_s=0.3)
    settings["room_scheduler_kwargs"] = dict(reach_margin=1.3, room_limited_walks=True)
    env = make_env(**settings)
    env.reset(seed=0)
    scheduler = env.unwrapped.room_scheduler
    scheduler.velocities = {"forward": np.array([0.8, 0.0]), "backward": np.array([-0.8, 0.0])}  # gaits learned
    env.unwrapped.backend.set_torso_pose((0.0, 0.0), 0.0)  # 2.06 m either way along the axis: neither holds 2.6 m
    _, info = env.reset()
    expected = round(scheduler.walk_duration(info["task"], (0.0, 0.0), 0.0) / 0.02)
    assert info["task"] in ("forward", "backward") and info["time_limit_steps"] == expected < 125
    env.unwrapped.save_resume_state(tmp_path)
    for step in range(1, 126):  # standing still: only the time limit ends it
        _, _, terminated, truncated, step_info = env.step(ZERO_ACTION)
        if terminated or truncated:
            break
    assert step == expected and step_info["truncation_reason"] == "time_limit"
    resumed = make_env(**settings)
    resumed.unwrapped.restore_resume_state(tmp_path)
    _, info = resumed.reset()
    assert info["reset_kind"] == "resume" and info["time_limit_steps"] == expected


def test_a_veer_margin_asks_the_arcs_veering_that_much_more_either_way_to_stay_clear_of_the_band_too():
    straight, wary = trained_scheduler(), trained_scheduler(veer_margin=0.1)  # 0.8 m/s: 2 m in 2.5 s
    by_the_side = (-1.0, 0.4)  # 0.16 m inside the band by the +y side, facing +x
    assert straight.fitting_walk(by_the_side, 0.0) == "forward"
    # veering 0.1 rad/s to the left, the walk is 0.25 m further left after 2 m: in the band after 1.6 m
    assert wary.rooms(by_the_side, np.array([0.0]))["forward"][0] == pytest.approx(1.6, abs=0.05)
    assert wary.fitting_walk(by_the_side, 0.0) is None
    assert wary.fitting_walk((-1.0, 0.0), 0.0) == "forward"  # on the long axis the veer has room either way
    with pytest.raises(ValueError, match="veer_margin"):
        trained_scheduler(veer_margin=-0.1)


def test_a_veer_scatter_margin_widens_each_walks_arcs_by_its_own_learned_scatter():
    ws = Workspace(*WORKSPACE_PRESETS["large"], margin=0.2, stopping_time_s=0.3)
    scheduler = RoomScheduler(ws, 2.5, smoothing=0.1, veer_scatter_margin=1.0, veer_margin=0.05)
    rates = np.random.default_rng(0).normal(0.05, 0.2, 400)  # a forward gait veering 0.05 +- 0.2 rad/s
    for rate in rates:
        scheduler.record_episode("forward", (0.8, 0.0), rate, steps=125)
        scheduler.record_episode("backward", (-0.8, 0.0), 0.0, steps=125)  # a backward gait that never veers
    assert 0.12 < scheduler.veer_scatter("forward") < 0.28 and scheduler.veer_scatter("backward") == 0.0
    assert scheduler.veer_allowance("forward") == pytest.approx(0.05 + scheduler.veer_scatter("forward"))
    assert scheduler.veer_allowance("backward") == pytest.approx(0.05)
    # by the +y side, facing +x (forward) and -x (backward): the scattering walk has less room than the steady one
    by_the_side = (-1.0, 0.4)
    fixed = RoomScheduler(ws, 2.5, smoothing=0.1, veer_margin=0.05)
    fixed.restore(scheduler.state())
    forward = scheduler.rooms(by_the_side, np.array([0.0]))["forward"][0]
    assert forward < fixed.rooms(by_the_side, np.array([0.0]))["forward"][0]
    backward = scheduler.rooms(by_the_side, np.array([np.pi]))["backward"][0]
    assert backward == fixed.rooms(by_the_side, np.array([np.pi]))["backward"][0]
    # the variance is part of the state a resumed run takes up; one saved before it restores with none
    copy = RoomScheduler(ws, 2.5, veer_scatter_margin=1.0)
    copy.restore(json.loads(json.dumps(scheduler.state())))
    assert copy.veer_scatter("forward") == scheduler.veer_scatter("forward")
    copy.restore({key: value for key, value in scheduler.state().items() if key != "yaw_variances"})
    assert copy.yaw_variances == {"forward": 0.0, "backward": 0.0}
    with pytest.raises(ValueError, match="yaw variances"):
        copy.restore({**scheduler.state(), "yaw_variances": {"forward": -1.0, "backward": 0.0}})
    with pytest.raises(ValueError, match="veer_scatter_margin"):
        RoomScheduler(ws, 2.5, veer_scatter_margin=-1.0)


def test_a_scheduler_state_saved_before_turn_practice_restores_with_its_turns_unpractised():
    scheduler = trained_scheduler()
    scheduler.schedule((0.0, 0.0), np.radians(80))
    old = {
        key: value
        for key, value in scheduler.state().items()
        if key in ("velocities", "yaw_rates", "target_heading", "offset")
    }
    copy = RoomScheduler(scheduler.workspace, 2.5)
    copy.restore(json.loads(json.dumps(old)))
    assert copy.turn_rates == {"left": 0.0, "right": 0.0} and copy.walks_since_turn == 0
    assert copy.target_heading == scheduler.target_heading
    with pytest.raises(ValueError, match="turn rates"):
        copy.restore({**scheduler.state(), "turn_rates": {"left": np.inf, "right": 0.0}})


def test_the_room_scheduler_needs_turns(make_env):
    with pytest.raises(ValueError, match="tasks=4"):
        make_env(tasks=2, scheduler="room")
    with pytest.raises(ValueError, match="scheduler"):
        make_env(tasks=4, scheduler="nearest")


def boundary_share(env, steps, **walker):
    """Drive ``env`` with a scripted walker; the share of its episodes that ended at the boundary, and its effort."""
    env.reset(seed=0)
    walker, ends = ScriptedWalker(**walker), []
    for _ in range(steps):
        _, _, terminated, truncated, info = walker.step(env)
        if terminated or truncated:
            ends.append(info["truncation_reason"])
            env.reset()
    return np.mean([end == "boundary" for end in ends]), len(ends), env.unwrapped.human_effort


@pytest.mark.slow
@pytest.mark.parametrize("workspace, yaw_drift", [("large", 0.3), ("large", -0.1), ("medium", -0.2)])
def test_a_fast_veering_walker_trapped_by_the_paper_schedule_is_walked_out_by_the_default_room_scheduler(
    make_env, workspace, yaw_drift
):
    # A walker at the speed of a fast learned gait (0.9 m/s, reversing in 0.5 s) that veers as learned gaits do.
    # Forward and backward alone (5 s episodes) leave it on a steep line, every episode stopped at the band; the
    # training default (four tasks, the room scheduler with its guards, 2.5 s walks, the edge halt and walk in) turns
    # it onto the line with room, and most walks end at their time limit. The medium area is shorter than one walk:
    # every walk meets the band there, but none carries the robot out.
    walker = dict(speed=0.9, turnaround_s=0.5, yaw_drift=yaw_drift)
    paper = make_env(workspace=workspace, boundary_stopping_s=0.3, tasks=2)
    room = make_env(**TrainConfig(workspace=workspace).env_kwargs())
    assert room.unwrapped.room_scheduler.veer_margin > 0  # the guards are on
    paper_share, _, paper_effort = boundary_share(paper, 3000, **walker)
    room_share, episodes, room_effort = boundary_share(room, 10000, **walker)
    assert paper_share > 0.9 and paper_effort.manual_resets == 0
    assert room_effort.manual_resets == 0 and room_effort.falls == 0 and episodes >= 100
    assert room_share < (0.3 if workspace == "large" else 0.9)


def test_a_resumed_env_schedules_as_the_room_scheduler_it_takes_up_would(make_env, tmp_path):
    settings = dict(tasks=4, scheduler="room", episode_duration_s=1.0, boundary_stopping_s=0.3)
    env = make_env(**settings)
    run_walker(env, 400, speed=0.9, yaw_drift=0.2)
    scheduler = env.unwrapped._room_scheduler
    assert scheduler.speed("forward") > 0.3 and scheduler.yaw_rates["forward"] > 0.1  # it learned the gait
    env.unwrapped.save_resume_state(tmp_path)
    resumed = make_env(**settings)
    resumed.unwrapped.restore_resume_state(tmp_path)
    assert resumed.unwrapped._room_scheduler.state() == json.loads(json.dumps(scheduler.state()))
    assert resumed.unwrapped._reorienting == env.unwrapped._reorienting


def test_the_room_scheduler_predicts_a_crabbing_gaits_path():
    # A backward gait that also moves left (to -y when facing -x... here facing +x: to +y) as fast as it backs.
    scheduler = trained_scheduler()
    scheduler.record_episode("backward", (-0.4, 0.4), 0.0, steps=125)  # smoothing 1: this is the gait now
    straight = trained_scheduler()
    position = (1.0, 0.3)
    assert straight.fitting_walk(position, 0.0) == "backward"  # 3 m behind along the axis
    assert scheduler.rooms(position, np.array([0.0]))["backward"][0] < 1.0  # its path runs into the side's band
    assert scheduler.fitting_walk(position, 0.0) != "backward"


def test_from_inside_the_band_only_a_walk_clearly_back_in_fits():
    # At y = -0.85, inside the 0.44 m band of the -y side: along the side, the gait's first sway outwards stops it
    # (a slow early gait stopped there again and again, then left the workspace).
    scheduler = trained_scheduler()
    position = (0.0, -0.85)
    assert scheduler.fitting_walk(position, 0.0) is None
    assert scheduler.rooms(position, np.array([np.radians(60)]))["forward"][0] > 0.5  # back in at 60 degrees
    assert scheduler.schedule(position, 0.0) in ("left", "right")  # turns to walk back in, forward or backward
    assert scheduler.fitting_walk(position, scheduler.target_heading) is not None
    scheduler.record_episode("forward", (0.0, -0.5), 0.0, steps=5)  # a 5-step stop weighs 5 / 25 of a whole episode
    assert scheduler.velocities["forward"] == pytest.approx((0.8 + 0.2 * (0.0 - 0.8), 0.2 * -0.5))


def creeping_turn_ends(make_env, y, along=0.0, **knobs):
    """Where (control step) and how a room-scheduler turn begun in the band at ``y``, by the -y side, ends while its
    torso creeps outwards at 0.2 m/s, and along the side at ``along`` m/s (the env's ``knobs`` over the defaults),
    and the next reset's kind."""
    env = make_env(**{**dict(tasks=4, scheduler="room", boundary_stopping_s=0.3, episode_duration_s=2.5), **knobs})
    env.reset(seed=0)
    scheduler = env.unwrapped._room_scheduler
    for task, sign in (("forward", 1), ("backward", -1)):
        scheduler.record_episode(task, (sign * 0.8, 0.0), 0.0, steps=125)
    scheduler.turn_rates = {"left": 0.3, "right": 0.3}  # turns that turn: by an edge the scheduler sends no other
    backend = env.unwrapped.backend
    backend.set_torso_pose((0.0, y), 0.0)  # in the band by the -y side, facing along it
    env.step(ZERO_ACTION)
    _, info = env.reset()
    assert info["task"] in ("left", "right")
    for k in range(1, 60):  # the torso creeps outwards at 0.2 m/s while it turns a little
        backend.set_torso_pose((along * 0.02 * k, y - 0.004 * k), np.radians(0.1 * k))
        _, _, _, truncated, step_info = env.step(ZERO_ACTION)
        if truncated:
            return k, step_info["truncation_reason"], env.reset()[1]["reset_kind"]
    return None


def test_a_turn_in_the_band_travels_without_being_stopped_until_it_nears_the_edge(make_env):
    k, reason, _ = creeping_turn_ends(make_env, -0.8, along=0.5)
    assert reason == "boundary" and k >= 25  # only once it is 0.1 m from the edge, 0.25 m or more from where it began
    k, reason, _ = creeping_turn_ends(make_env, -0.87)
    assert reason == "boundary" and k < 25  # within 0.1 m of the edge: stopped as a walk is
    assert (1.0 - 0.87 - 0.004 * k) <= 0.1 + 1e-9


def test_with_turn_stopping_s_a_travelling_turn_is_stopped_where_it_would_reach_the_strip_and_halted(make_env):
    # At 0.2 m/s outwards, 0.5 s of travel is 0.1 m: stopped once within 0.2 m of the edge, not 0.1 m
    k, reason, reset_kind = creeping_turn_ends(make_env, -0.75, along=0.5, turn_stopping_s=0.5, edge_halt_s=1.0)
    assert reason == "boundary" and reset_kind == "edge_halt"
    to_edge = 1.0 - 0.75 - 0.004 * k
    assert 0.1 < to_edge <= 0.2 + 1e-9
    k_strip, _, _ = creeping_turn_ends(make_env, -0.75, along=0.5, edge_halt_s=1.0)
    assert k_strip > k  # without it, only in the strip
    with pytest.raises(ValueError, match="turn_stopping_s"):
        make_env(turn_stopping_s=-0.1)


@pytest.mark.parametrize(("travel", "expected"), [(0.4, "backward"), (0.1, "turn")])
def test_with_turn_travel_margin_a_turn_goes_only_where_its_travel_stays_out_of_the_edge_strip(travel, expected):
    # 0.5 m from the +y side, facing it: no walk fits, and a quarter turn at 1 rad/s takes about 1.6 s. At 0.4 m/s it
    # travels 0.63 m, more than the 0.4 m to the edge strip: the walk with more room goes instead; at 0.1 m/s, 0.16 m.
    guarded, unguarded = trained_scheduler(turn_travel_margin=1.0), trained_scheduler()
    for scheduler in (guarded, unguarded):
        for turn, rate in (("left", 1.0), ("right", -1.0)):
            scheduler.record_episode(turn, (0.3 * travel / 0.4, 0.26 * travel / 0.4), rate, steps=125)
    assert guarded.turn_travel["left"] == pytest.approx(np.hypot(0.3, 0.26) * travel / 0.4)
    position, yaw = (0.0, 0.5), np.pi / 2
    assert guarded.fitting_walk(position, yaw) is None
    assert unguarded.schedule(position, yaw) in ("left", "right")
    task = guarded.schedule(position, yaw)
    assert task in ("left", "right") if expected == "turn" else task == expected
    restored = trained_scheduler(turn_travel_margin=1.0)
    restored.restore(json.loads(json.dumps(guarded.state())))
    assert restored.turn_travel == guarded.turn_travel
    with pytest.raises(ValueError, match="turn travel"):
        restored.restore({**guarded.state(), "turn_travel": {"left": -1.0, "right": 0.0}})
    with pytest.raises(ValueError, match="turn_travel_margin"):
        trained_scheduler(turn_travel_margin=-1.0)


def test_turns_are_practised_only_in_the_open():
    scheduler = trained_scheduler()  # 0.8 m/s: a band 0.44 m wide, open to |y| <= 1 - 0.44 - 0.3 = 0.26 m
    assert [scheduler.schedule((0.0, 0.4), 0.0) for _ in range(4)] == ["forward"] * 4  # by a side: walks only
    assert scheduler.schedule((0.0, 0.2), 0.0) == "left"  # in the open: the turn that was due
    with pytest.raises(ValueError, match="practice_clearance"):
        RoomScheduler(scheduler.workspace, 2.5, practice_clearance=-1.0)


def creeping_early_gait(env, episodes, yaw):
    """:func:`~minitaur_env.testing.creep_from_a_side` for ``episodes``, facing ``yaw``; the human effort after them."""
    creep_from_a_side(env, episodes, yaw)
    return env.unwrapped.human_effort


@pytest.mark.slow
def test_an_early_gait_creeping_out_by_a_side_is_walked_back_in_and_never_leaves(make_env):
    # The manual resets of the default runs at 8.5k and 9.8k steps: gaits that cannot walk yet, both moving the robot
    # out by a long side, stopped and halted there again and again until it left. The scripted walk back in after each
    # halt keeps it inside; without it, nothing brings the robot in. Heading 40 degrees off the side: the walk in goes
    # along the heading line, and moves the robot in.
    from train.train import TrainConfig

    edges = TrainConfig().band_kwargs
    settings = dict(workspace="large", tasks=4, scheduler="room", episode_duration_s=2.5, **edges)
    walked = creeping_early_gait(make_env(**settings), 200, yaw=np.radians(40))
    assert walked.manual_resets == 0 and walked.edge_walk_ins >= 5 and walked.falls == 0
    left_alone = creeping_early_gait(make_env(**{**settings, "edge_walk_in_s": 0.0}), 100, yaw=np.radians(40))
    assert left_alone.manual_resets >= 1 and left_alone.edge_walk_ins == 0


@pytest.mark.parametrize("skip_stalled_turns", [True, False])
def test_a_turn_that_stalled_is_left_out_until_the_robot_walks_on_with_skip_stalled_turns(skip_stalled_turns):
    # Near the +x end and the -y side, outside the band's fixed margin, facing along the long axis: no walk fits, and
    # neither turn has learned, so both may go and the right one is the nearer way round. It runs out of time having
    # turned nothing; the walk sent after it is stopped by the band at once. Without the knob the stalled right turn
    # goes again, as it went eleven times in 23 episodes of a run; with it the left turn goes.
    scheduler = trained_scheduler(turn_before_competent=False, skip_stalled_turns=skip_stalled_turns)
    where = (1.9, -0.6)
    assert scheduler.fitting_walk(where, 0.0) is None and not scheduler._by_an_edge(where)
    assert scheduler.schedule(where, 0.0) == "right"
    scheduler.record_episode("right", (0.0, 0.0), 0.0, steps=125)
    assert scheduler.schedule(where, 0.0) in WALKS  # it did what it could: the better walk goes
    assert scheduler.stalled_turn == "right"
    scheduler.record_episode("backward", (0.0, 0.0), 0.0, steps=11, stopped_by_band=True)
    assert scheduler.schedule(where, 0.0) == ("left" if skip_stalled_turns else "right")
    # Saved and restored, the stalled turn is remembered; a state saved before it was remembers none.
    copy = trained_scheduler(turn_before_competent=False, skip_stalled_turns=skip_stalled_turns)
    copy.restore(scheduler.state())
    assert copy.stalled_turn == scheduler.stalled_turn
    copy.restore({name: value for name, value in scheduler.state().items() if name != "stalled_turn"})
    assert copy.stalled_turn is None
    with pytest.raises(ValueError, match="stalled_turn"):
        copy.restore({**scheduler.state(), "stalled_turn": "forward"})
    # A walk that runs without the band stopping it forgets the stall: the nearer way round goes again.
    stalled = trained_scheduler(turn_before_competent=False, skip_stalled_turns=True)
    stalled.schedule(where, 0.0)
    stalled.record_episode("right", (0.0, 0.0), 0.0, steps=125)
    stalled.schedule(where, 0.0)
    stalled.record_episode("forward", (0.8, 0.0), 0.0, steps=125)
    assert stalled.stalled_turn is None and stalled.schedule(where, 0.0) == "right"
    with pytest.raises(ValueError, match="skip_stalled_turns"):
        trained_scheduler(skip_stalled_turns="yes")
