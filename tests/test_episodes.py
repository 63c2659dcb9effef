"""Episode semantics of DESIGN.md items 3-7 and 10: standing, falls and stand-ups, truncation without teleporting, reward."""

import numpy as np
import pytest
from conftest import ZERO_ACTION, run_until_done, tip_over

from minitaur_env.robot import CONTROL_PERIOD_S
from minitaur_env.standup import REST_RATE_RAD_S, REST_SPEED_M_S, StandUpController
from minitaur_env.tasks import task_reward_terms, to_frame
from minitaur_env.workspace import Workspace


def test_standing_action_stays_upright_and_safe_for_a_whole_episode(make_env):
    env = make_env(episode_duration_s=5.0)
    env.reset(seed=0)
    safety = []
    for _ in range(250):
        _, _, terminated, truncated, info = env.step(ZERO_ACTION)
        safety.append(info["safety"])
        assert not terminated
    assert truncated and info["truncation_reason"] == "time_limit"
    assert min(safety) > 0


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_push_tips_the_robot_over_and_the_stand_up_controller_rights_it(make_env, side):
    env = make_env(workspace=(5.0, 5.0))  # the fall rolls it about half a metre sideways: keep it inside
    env.reset(seed=0)
    info = tip_over(env, force=(0.0, side * 120.0, 0.0))
    assert info["safety"] < 0 and info["human_effort"]["falls"] == 1
    fallen_at = np.array([info["x"], info["y"]])
    _, reset_info = env.reset()
    assert reset_info["reset_kind"] == "stand_up"
    assert reset_info["reset_time_s"] > 0
    effort = reset_info["human_effort"]
    assert effort["stand_ups"] == 1 and effort["stand_up_failures"] == 0 and effort["manual_resets"] == 0
    state = env.unwrapped.backend.read_state()
    assert abs(state.roll) < np.pi / 12 and abs(state.pitch) < np.pi / 12 and state.position[2] > 0.12
    assert np.linalg.norm(state.position[:2] - fallen_at) < 1.0  # it stood up where it fell, not at the centre
    _, _, terminated, _, info = env.step(ZERO_ACTION)
    assert not terminated and info["safety"] > 0


def test_truncation_keeps_the_pose_and_reanchors_the_task_frame(make_env):
    env = make_env(episode_duration_s=1.0)
    env.reset(seed=0)
    env.unwrapped.backend.set_torso_pose((0.3, -0.2), 1.0)  # somewhere off-centre, facing 1 rad
    *_, truncated, info, steps = run_until_done(env)
    assert truncated and info["truncation_reason"] == "time_limit" and steps == 50
    before = env.unwrapped.backend.read_state()
    _, reset_info = env.reset()
    assert reset_info["reset_kind"] == "continue"
    assert (reset_info["x"], reset_info["y"], reset_info["yaw"]) == pytest.approx(
        (before.position[0], before.position[1], before.yaw)
    )
    assert reset_info["human_effort"]["manual_resets"] == 0
    # Moving 5 cm along the new heading is forward progress in the re-anchored task frame.
    heading = before.yaw
    target = before.position[:2] + 0.05 * np.array([np.cos(heading), np.sin(heading)])
    env.unwrapped.backend.set_torso_pose(tuple(target), heading)
    _, reward, _, _, info = env.step(ZERO_ACTION)
    assert info["reward_displacement"] == pytest.approx(0.05, abs=0.01)
    assert info["forward_velocity"] == pytest.approx(0.05 / CONTROL_PERIOD_S, rel=0.2)
    assert reward > 0.04


@pytest.mark.parametrize("task, sign", [("forward", 1.0), ("backward", -1.0)])
def test_displacement_along_the_start_heading_earns_w1_dx(make_env, task, sign):
    env = make_env(task=task)
    env.reset(seed=0)
    start = env.unwrapped.backend.read_state()
    dx = 0.04
    env.unwrapped.backend.set_torso_pose((start.position[0] + dx, start.position[1]), start.yaw)
    _, _, _, _, info = env.step(ZERO_ACTION)
    assert info["reward_displacement"] == pytest.approx(sign * dx, abs=0.005)
    assert info["reward_smoothness"] == 0.0  # a zero action from the standing pose is perfectly smooth


@pytest.mark.parametrize("task, w3", [("left", 0.5), ("right", -0.5)])
def test_yaw_change_earns_w3_dyaw(make_env, task, w3):
    env = make_env(task=task)
    env.reset(seed=0)
    start = env.unwrapped.backend.read_state()
    env.unwrapped.backend.set_torso_pose(tuple(start.position[:2]), start.yaw + 0.2)
    _, _, _, _, info = env.step(ZERO_ACTION)
    assert info["reward_turn"] == pytest.approx(w3 * 0.2, abs=0.01)
    assert info["reward_displacement"] == pytest.approx(0.0, abs=0.005)


def test_reward_terms_follow_the_papers_equation():
    # Facing +y at the start, a world step along +y is straight ahead in the start frame.
    local = to_frame(np.array([0.0, 0.1]), np.pi / 2)
    np.testing.assert_allclose(local, [0.1, 0.0], atol=1e-12)
    terms = task_reward_terms(np.array([1.0, 0.0, 0.0]), local, 0.0, np.zeros(8))
    assert terms["reward_displacement"] == pytest.approx(0.1)
    terms = task_reward_terms(np.array([0.0, 0.0, 0.5]), np.zeros(2), 0.3, np.full(8, 0.5))
    assert terms["reward_turn"] == pytest.approx(0.15)
    assert terms["reward_smoothness"] == pytest.approx(-0.001 * 8 * 0.25)


@pytest.mark.parametrize("task", ["forward", "backward"])
def test_drift_cost_counts_only_the_sideways_part_and_is_off_by_default(task):
    w = np.array([1.0, 0.0, 0.0]) * (1 if task == "forward" else -1)
    terms = task_reward_terms(w, np.array([0.05, -0.03]), 0.0, np.zeros(8), drift_weight=2.0)
    assert terms["reward_drift"] == pytest.approx(-2.0 * 0.03)  # only the part across the walking direction
    assert task_reward_terms(w, np.array([0.0, 0.05]), 0.0, np.zeros(8))["reward_drift"] == 0.0  # off by default
    turn = task_reward_terms(np.array([0.0, 0.0, 0.5]), np.array([0.03, 0.04]), 0.0, np.zeros(8), drift_weight=1.0)
    assert turn["reward_drift"] == 0.0  # a turn's displacement is not drift: the paper's turn reward


@pytest.mark.parametrize("task", ["forward", "backward"])
def test_the_heading_cost_charges_a_walks_yaw_change_either_way_and_is_off_by_default(task, make_env):
    w = np.array([1.0, 0.0, 0.0]) * (1 if task == "forward" else -1)
    for yaw_change in (0.01, -0.01):
        terms = task_reward_terms(w, np.array([0.01, 0.0]), yaw_change, np.zeros(8), heading_weight=3.0)
        assert terms["reward_heading"] == pytest.approx(-0.03)
    assert task_reward_terms(w, np.zeros(2), 0.01, np.zeros(8))["reward_heading"] == 0.0  # off by default
    turn = task_reward_terms(np.array([0.0, 0.0, 0.5]), np.zeros(2), 0.01, np.zeros(8), heading_weight=3.0)
    assert turn["reward_heading"] == 0.0 and turn["reward_turn"] == pytest.approx(0.005)  # a turn's yaw is its task
    env = make_env(task=task, heading_weight=3.0)
    env.reset(seed=0)
    info = env.step(np.zeros(8, dtype=np.float32))[4]
    assert info["reward_heading"] == pytest.approx(-3.0 * abs(info["yaw_rate"]) * 0.02)
    with pytest.raises(ValueError, match="heading_weight"):
        make_env(heading_weight=-1.0)


def test_smoothness_cost_is_negative_for_jerky_actions_and_zero_for_constant_ones(make_env):
    env = make_env()
    env.reset(seed=0)
    constant = np.full(8, 0.3, dtype=np.float32)
    costs = [env.step(constant)[4]["reward_smoothness"] for _ in range(6)]
    assert costs[0] < 0  # the jump away from the held pose
    assert costs[2:] == [0.0] * 4
    jerky = [env.step(constant * (-1) ** k)[4]["reward_smoothness"] for k in range(6)]
    assert max(jerky[1:]) < -0.001  # (the first step repeats the constant)


def test_boundary_truncation_when_near_and_moving_out(make_env):
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, boundary_grace_s=0.1)
    env.reset(seed=0)
    backend = env.unwrapped.backend
    for _ in range(5):  # the grace period: 0.1 s
        env.step(ZERO_ACTION)
    backend.set_torso_pose((0.85, 0.0), 0.0)  # inside the 0.2 m margin of the +x edge
    _, _, _, truncated, info = env.step(ZERO_ACTION)  # the jump there counts as moving out
    assert truncated and info["truncation_reason"] == "boundary"
    env.reset()
    for _ in range(5):
        env.step(ZERO_ACTION)
    backend.set_torso_pose((0.83, 0.0), 0.0)
    env.step(ZERO_ACTION)
    backend.set_torso_pose((0.80, 0.0), 0.0)  # near the edge, moving in: go on
    _, _, terminated, truncated, _ = env.step(ZERO_ACTION)
    assert not terminated and not truncated


def test_no_early_termination_while_the_robot_coasts_at_an_episode_start(make_env):
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2)  # grace 0.2 s: 10 steps
    env.reset(seed=0)
    backend = env.unwrapped.backend
    for step in range(1, 15):
        backend.set_torso_pose((0.81 + 0.001 * step, 0.0), 0.0)  # in the margin, creeping outward
        _, _, _, truncated, info = env.step(ZERO_ACTION)
        if truncated:
            break
    assert info["truncation_reason"] == "boundary" and step == 11


@pytest.mark.parametrize("task, stopped_at", [("backward", 26), ("forward", 11)])
def test_a_walk_heading_back_in_turns_round_unstopped_for_boundary_turnaround_s(make_env, task, stopped_at):
    # grace 0.2 s (10 steps), turnaround 0.5 s (25 steps); facing +x, so backward heads back in from the +x edge
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, boundary_turnaround_s=0.5, task=task)
    env.reset(seed=0)
    backend = env.unwrapped.backend
    for step in range(1, 40):
        backend.set_torso_pose((0.8 + 0.001 * step, 0.0), 0.0)  # in the band, still coasting outward
        _, _, _, truncated, info = env.step(ZERO_ACTION)
        if truncated:
            break
    assert info["truncation_reason"] == "boundary" and step == stopped_at  # forward walks out: the grace only
    env.reset(options={"task": "backward"})
    backend.set_torso_pose((0.911, 0.0), 0.0)  # in the edge strip nothing moves out unstopped, turning round or not
    _, _, _, truncated, info = env.step(ZERO_ACTION)
    assert truncated and info["truncation_reason"] == "boundary"


def test_in_the_bands_outer_strip_an_outward_move_is_stopped_at_once_even_at_an_episode_start(make_env):
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2)  # grace 0.2 s: 10 steps; the strip: 0.1 m
    env.reset(seed=0)
    backend = env.unwrapped.backend
    backend.set_torso_pose((0.91, 0.0), 0.0)  # 0.09 m from the +x edge
    env.step(ZERO_ACTION)
    env.reset()
    backend.set_torso_pose((0.911, 0.0), 0.0)  # creeping outward in the first step of an episode
    _, _, _, truncated, info = env.step(ZERO_ACTION)
    assert truncated and info["truncation_reason"] == "boundary"
    env.reset()
    backend.set_torso_pose((0.905, 0.0), 0.0)  # moving back in: goes on
    _, _, terminated, truncated, _ = env.step(ZERO_ACTION)
    assert not terminated and not truncated


@pytest.mark.parametrize("edge_halt_s", [1.0, 0.0])
def test_a_robot_the_band_stopped_in_the_outer_strip_is_halted_before_the_next_episode(make_env, edge_halt_s):
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, edge_halt_s=edge_halt_s)
    env.reset(seed=0)
    backend = env.unwrapped.backend
    client = backend._client
    backend.set_torso_pose((0.92, 0.0), 0.0)  # 0.08 m from the +x edge
    client.resetBaseVelocity(backend.robot_id, [0.3, 0.0, 0.0], [0.0, 0.0, 0.0])  # moving out, as a gait leaves it
    _, _, terminated, truncated, info = env.step(ZERO_ACTION)
    assert truncated and not terminated and info["truncation_reason"] == "boundary"
    _, reset_info = env.reset()
    effort = reset_info["human_effort"]
    speed = float(np.linalg.norm(client.getBaseVelocity(backend.robot_id)[0][:2]))
    if edge_halt_s:
        assert reset_info["reset_kind"] == "edge_halt" and effort["edge_halts"] == 1
        assert 0 < effort["edge_halt_time_s"] <= edge_halt_s + StandUpController.HALT_RAMP_S
        assert reset_info["reset_time_s"] == pytest.approx(effort["edge_halt_time_s"]) == effort["reset_time_s"]
        assert speed < REST_SPEED_M_S and effort["stand_ups"] == effort["manual_resets"] == 0
    else:  # the paper's: the next episode begins with the robot still moving out
        assert reset_info["reset_kind"] == "continue" and effort["edge_halts"] == 0 and effort["reset_time_s"] == 0
        assert speed > 0.1
    assert env.unwrapped.workspace.contains(np.array([reset_info["x"], reset_info["y"]]))


def _stopped_in_the_strip(env, xy, yaw, outward_velocity):
    """Put the robot at ``xy`` facing ``yaw``, moving at ``outward_velocity`` (m/s, world frame), and step: the band
    stops the episode there."""
    env.reset(seed=0)
    backend = env.unwrapped.backend
    backend.set_torso_pose(xy, yaw)
    backend._client.resetBaseVelocity(backend.robot_id, [*outward_velocity, 0.0], [0.0, 0.0, 0.0])
    _, _, terminated, truncated, info = env.step(ZERO_ACTION)
    assert truncated and not terminated and info["truncation_reason"] == "boundary"
    return backend


@pytest.mark.parametrize(("yaw", "way"), [(np.pi - 0.5, "forward"), (0.5, "backward")])
@pytest.mark.parametrize("edge_walk_in_s", [4.0, 0.0])
def test_a_robot_halted_in_the_outer_strip_is_walked_back_in_past_the_band(make_env, yaw, way, edge_walk_in_s):
    # 0.08 m from the +x edge, its heading line 0.5 rad off the edge's normal: facing in (forward goes in) or out.
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, edge_halt_s=1.0, edge_walk_in_s=edge_walk_in_s)
    _stopped_in_the_strip(env, (0.92, 0.0), yaw, (0.3, 0.0))
    _, reset_info = env.reset()
    effort, workspace = reset_info["human_effort"], env.unwrapped.workspace
    clearance = workspace.clearance(np.array([reset_info["x"], reset_info["y"]]))
    assert reset_info["reset_kind"] == "edge_halt" and effort["edge_halts"] == 1
    assert effort["manual_resets"] == effort["falls"] == 0
    if edge_walk_in_s:
        assert effort["edge_walk_ins"] == 1 and clearance > workspace.margin  # out of the band, whichever way it faced
        assert reset_info["reset_time_s"] <= 2 * (1.0 + StandUpController.HALT_RAMP_S) + edge_walk_in_s
    else:  # only the halt: still in the strip
        assert effort["edge_walk_ins"] == 0 and clearance < 0.1


# time enough for each; 0.4 m past the margin is more than half the way to the 1.4 m width's centre line: that far only
@pytest.mark.parametrize(("edge_walk_in_m", "edge_walk_in_s"), [(0.05, 4.0), (0.2, 10.0), (0.4, 10.0)])
def test_the_walk_in_takes_the_robot_edge_walk_in_m_past_the_bands_margin(make_env, edge_walk_in_m, edge_walk_in_s):
    env = make_env(
        workspace=(2.0, 1.4),
        boundary_margin=0.2,
        edge_halt_s=1.0,
        edge_walk_in_s=edge_walk_in_s,
        edge_walk_in_m=edge_walk_in_m,
    )
    _stopped_in_the_strip(env, (0.92, 0.0), np.pi - 0.5, (0.3, 0.0))  # facing in, 0.5 rad off the edge's normal
    _, reset_info = env.reset()
    clearance = env.unwrapped.workspace.clearance(np.array([reset_info["x"], reset_info["y"]]))
    assert reset_info["human_effort"]["edge_walk_ins"] == 1
    past_margin = min(edge_walk_in_m, (0.7 - 0.2) / 2)
    assert 0.2 + past_margin <= clearance < 0.2 + past_margin + 0.05  # the trot stops there (and the halt)


@pytest.mark.parametrize("edge_walk_in_widens", [True, False])
def test_a_widening_walk_in_takes_a_robot_stopped_fast_past_the_band_its_speed_widened(make_env, edge_walk_in_widens):
    # The band widens by 0.3 s of outward speed: stopped moving out at 0.8 m/s, the robot's next walk out is stopped
    # some 0.24 m further in than the fixed margin, and a walk in to 0.05 m past the margin leaves it inside that band.
    env = make_env(
        workspace=(3.0, 2.0),
        boundary_margin=0.2,
        boundary_stopping_s=0.3,
        edge_halt_s=1.0,
        edge_walk_in_s=10.0,
        edge_walk_in_widens=edge_walk_in_widens,
    )
    _stopped_in_the_strip(env, (1.42, 0.0), np.pi - 0.5, (0.8, 0.0))
    env.unwrapped._velocity = np.array([0.8, 0.0])  # the last step's, which the teleport above made meaningless
    widened = 0.3 * 0.8 if edge_walk_in_widens else 0.0
    _, reset_info = env.reset()
    clearance = env.unwrapped.workspace.clearance(np.array([reset_info["x"], reset_info["y"]]))
    assert reset_info["human_effort"]["edge_walk_ins"] == 1
    assert 0.2 + widened + 0.05 <= clearance < 0.2 + widened + 0.1


def test_the_walk_in_widening_is_a_flag(make_env):
    with pytest.raises(ValueError, match="edge_walk_in_widens"):
        make_env(edge_walk_in_widens=1)


def test_a_robot_halted_facing_along_the_edge_walks_along_it_towards_the_room_and_stays_inside(make_env):
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, edge_halt_s=1.0, edge_walk_in_s=4.0)
    _stopped_in_the_strip(env, (0.92, 0.3), np.pi / 2, (0.3, 0.0))  # facing +y, 0.4 m of room ahead, 1.0 m behind
    _, reset_info = env.reset()
    assert reset_info["reset_kind"] == "edge_halt" and reset_info["human_effort"]["edge_walk_ins"] == 1
    assert reset_info["y"] < 0.3 - 0.2  # backward, the way with more room
    assert 0.05 < 1.0 - reset_info["x"] < 0.12  # along the edge: no closer to it, and no further in
    assert env.unwrapped.workspace.room(np.array([reset_info["x"], reset_info["y"]]), np.array([0.0, -1.0])) > 0.1


def test_a_robot_that_its_halt_leaves_outside_the_workspace_is_carried_back_not_walked(make_env, monkeypatch):
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, edge_halt_s=1.0, edge_walk_in_s=4.0)
    backend = _stopped_in_the_strip(env, (0.95, 0.0), np.pi, (0.3, 0.0))
    controller = env.unwrapped._stand_up

    def halt_that_slides_out(backend_, max_wait_s):  # a halt whose robot slid on out, 1 cm past the edge
        backend_.set_torso_pose((1.01, 0.0), np.pi)
        return 0.5

    monkeypatch.setattr(controller, "halt", halt_that_slides_out)
    _, reset_info = env.reset()
    effort = reset_info["human_effort"]
    assert reset_info["reset_kind"] == "manual_reset_out_of_workspace" and effort["manual_resets_out_of_workspace"] == 1
    assert effort["edge_halts"] == 1 and effort["edge_walk_ins"] == 0  # a person's job, not the trot's
    assert backend.read_state().position[0] < 0.5  # carried back in


def test_a_robot_that_falls_while_it_is_halted_is_counted_as_fallen_and_stood_up(make_env):
    env = make_env(workspace=(5.0, 5.0), edge_halt_s=1.0)
    env.reset(seed=0)
    backend = env.unwrapped.backend
    client = backend._client
    height = client.getBasePositionAndOrientation(backend.robot_id)[0][2]
    # 0.08 m from the +y edge, moving out, and tipping over sideways: not yet past the fall tilt at the step's end.
    client.resetBasePositionAndOrientation(backend.robot_id, [0.0, 2.42, height], client.getQuaternionFromEuler([-0.5, 0, 0]))
    client.resetBaseVelocity(backend.robot_id, [0.0, 0.3, 0.0], [-4.0, 0.0, 0.0])
    _, _, terminated, truncated, info = env.step(ZERO_ACTION)
    assert truncated and not terminated and info["truncation_reason"] == "boundary"
    _, reset_info = env.reset()
    effort = reset_info["human_effort"]
    assert effort["edge_halts"] == 1 and effort["falls"] == 1 and effort["stand_ups"] == 1
    assert reset_info["reset_kind"] == "stand_up" and effort["manual_resets"] == 0
    assert env.unwrapped._stand_up.is_standing(backend.read_state())


def test_a_stop_by_the_band_outside_the_outer_strip_is_not_halted(make_env):
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, boundary_grace_s=0.0, edge_halt_s=1.0)
    env.reset(seed=0)
    env.unwrapped.backend.set_torso_pose((0.84, 0.0), 0.0)  # moved out into the band, 0.16 m from the +x edge
    _, _, _, truncated, info = env.step(ZERO_ACTION)
    assert truncated and info["truncation_reason"] == "boundary"
    _, reset_info = env.reset()
    assert reset_info["reset_kind"] == "continue" and reset_info["human_effort"]["edge_halts"] == 0


def _begin_episode_at(env, x: float):
    """Begin an episode with the torso at (``x``, 0), facing +x (put there, one step, reset: the robot walks on from
    where it stands); returns the sim backend."""
    env.reset(seed=0)
    backend = env.unwrapped.backend
    backend.set_torso_pose((x, 0.0), 0.0)
    env.step(ZERO_ACTION)
    env.reset()
    return backend


def test_in_the_outer_strip_with_a_tolerance_a_sway_goes_on_and_a_net_move_out_is_stopped(make_env):
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, edge_tolerance_m=0.01)
    backend = _begin_episode_at(env, 0.92)  # 0.08 m from the +x edge
    # A gait's first steps sway: out 6 mm, back in, out again; never more than 1 cm out of where it began.
    for x in (0.924, 0.926, 0.921, 0.918, 0.925, 0.929):
        backend.set_torso_pose((x, 0.0), 0.0)
        _, _, terminated, truncated, _ = env.step(ZERO_ACTION)
        assert not terminated and not truncated, x
    backend.set_torso_pose((0.931, 0.0), 0.0)  # 11 mm out of where it began
    _, _, _, truncated, info = env.step(ZERO_ACTION)
    assert truncated and info["truncation_reason"] == "boundary"
    # Without the tolerance the first outward sway stops it, as in the rest of the band.
    strict = make_env(workspace=(2.0, 1.4), boundary_margin=0.2)
    _begin_episode_at(strict, 0.92).set_torso_pose((0.924, 0.0), 0.0)
    _, _, _, truncated, info = strict.step(ZERO_ACTION)
    assert truncated and info["truncation_reason"] == "boundary"


def _sway_in_the_band(env, yaw: float) -> tuple[int, str | None]:
    """Begin a forward walk at (0.86, 0) facing ``yaw``, in the 0.2 m band of the +x edge outside its outer strip, and
    sway it: back in, out 3 mm, in, out again to 19 mm past where it began, then 21 mm. Return the step it was stopped
    at (1-based; 8 if never) and why."""
    env.reset(seed=0)
    backend = env.unwrapped.backend
    backend.set_torso_pose((0.86, 0.0), yaw)
    env.step(ZERO_ACTION)
    env.reset()
    for k, x in enumerate((0.855, 0.858, 0.85, 0.853, 0.862, 0.879, 0.881), start=1):
        backend.set_torso_pose((x, 0.0), yaw)
        _, _, terminated, truncated, info = env.step(ZERO_ACTION)
        assert not terminated
        if truncated:
            return k, info["truncation_reason"]
    return 8, None


def test_in_the_band_with_a_tolerance_a_walk_back_in_that_sways_goes_on_and_a_net_move_out_is_stopped(make_env):
    settings = dict(workspace=(2.0, 1.4), boundary_margin=0.2, boundary_grace_s=0.0)
    # Facing -x, the forward walk heads back in: only a net move out of more than 2 cm past where it began stops it.
    assert _sway_in_the_band(make_env(**settings, band_tolerance_m=0.02), np.pi) == (7, "boundary")
    # Facing +x it heads out, and without the tolerance (the paper's band) either way: the first outward sway stops it.
    assert _sway_in_the_band(make_env(**settings, band_tolerance_m=0.02), 0.0) == (2, "boundary")
    assert _sway_in_the_band(make_env(**settings), np.pi) == (2, "boundary")
    for bad in (-0.01, 0.2, float("nan")):
        with pytest.raises(ValueError, match="band_tolerance_m"):
            make_env(**settings, band_tolerance_m=bad)


def test_close_to_the_edge_an_episode_may_move_out_at_most_half_its_room(make_env):
    # Stopped again and again along an edge, each episode's full tolerance would ratchet the robot out.
    env = make_env(workspace=(2.0, 1.4), boundary_margin=0.2, edge_tolerance_m=0.01)
    backend = _begin_episode_at(env, 0.992)  # 8 mm from the +x edge: it may move out 4 mm, not 10
    backend.set_torso_pose((0.9955, 0.0), 0.0)
    _, _, _, truncated, _ = env.step(ZERO_ACTION)
    assert not truncated
    backend.set_torso_pose((0.9965, 0.0), 0.0)
    _, _, _, truncated, info = env.step(ZERO_ACTION)
    assert truncated and info["truncation_reason"] == "boundary"


def test_leaving_the_workspace_truncates_and_the_next_reset_is_a_manual_one(make_env):
    env = make_env(workspace=(2.0, 1.4))
    env.reset(seed=0)
    env.unwrapped.backend.set_torso_pose((1.5, 0.3), 0.0)
    _, _, terminated, truncated, info = env.step(ZERO_ACTION)
    assert truncated and not terminated and info["truncation_reason"] == "out_of_workspace"
    _, reset_info = env.reset()
    assert reset_info["reset_kind"] == "manual_reset_out_of_workspace"
    assert reset_info["human_effort"]["manual_resets_out_of_workspace"] == 1
    assert reset_info["human_effort"]["manual_reset_time_s"] == pytest.approx(30.0)
    assert abs(reset_info["x"]) < 0.1 and abs(reset_info["y"]) < 0.1


def test_reset_options_change_the_task(make_env):
    env = make_env()
    _, info = env.reset(seed=0, options={"task": "backward"})
    assert info["task"] == "backward"
    _, info = env.reset(options={"task": [0.0, 1.0, 0.0]})
    np.testing.assert_array_equal(info["task_vector"], [0.0, 1.0, 0.0])


def test_a_crouching_robot_that_did_not_fall_is_not_stood_up(make_env):
    env = make_env(episode_duration_s=1.0)
    env.reset(seed=0)
    crouch = np.r_[np.zeros(4), -np.ones(4)].astype(np.float32)  # shortest legs: torso at about 0.11 m
    *_, terminated, truncated, _, _ = run_until_done(env, crouch)
    assert truncated and not terminated
    _, info = env.reset()
    assert info["reset_kind"] == "continue" and info["human_effort"]["stand_ups"] == 0


def test_the_stand_up_lets_a_rolling_robot_come_to_rest_before_it_tucks(make_env):
    env = make_env()
    env.reset(seed=0)
    backend = env.unwrapped.backend
    client = backend._client
    client.resetBasePositionAndOrientation(backend.robot_id, [0.0, 0.0, 0.2], client.getQuaternionFromEuler([1.2, 0, 0]))
    client.resetBaseVelocity(backend.robot_id, [0.3, 0.0, 0.0], [4.0, 0.0, 0.0])  # falling over, rolling fast
    held = backend.motor_targets.copy()
    at_tuck = []  # the reading as the tuck begins: the first targets other than those the fall left
    apply = backend.apply_motor_targets

    def recording_apply(targets):
        if not at_tuck and not np.allclose(targets, held):
            at_tuck.append(backend.read_state())
        apply(targets)

    backend.apply_motor_targets = recording_apply
    assert abs(backend.read_state().roll_rate) > 1.0  # precondition: it rolls as the stand-up begins
    assert StandUpController().run(backend).success
    assert max(abs(at_tuck[0].roll_rate), abs(at_tuck[0].pitch_rate)) < REST_RATE_RAD_S


#: Leg angles (rad) and roll (rad) of two robots that a default run's falls left propped on a side, where the stand-up
#: controller's rise failed three times over (seed 1, 57k steps): one rolled each way.
PROPPED_ON_A_SIDE = {
    -1.25: [0.676, 1.666, 1.538, 0.617, 1.59, 2.544, 1.447, 0.716],
    1.17: [2.257, 1.894, 1.973, 1.175, 1.155, 0.954, 1.571, 0.595],
}


@pytest.mark.parametrize("roll", sorted(PROPPED_ON_A_SIDE))
def test_a_robot_propped_on_its_side_is_kicked_onto_its_belly_and_stands(make_env, roll):
    from minitaur_env.actions import STANDING_EXTENSION, leg_pose_targets
    from minitaur_env.backends.sim import MOTOR_DIRECTIONS

    angles = np.array(PROPPED_ON_A_SIDE[roll])
    env = make_env()
    env.reset(seed=0)
    backend = env.unwrapped.backend
    client = backend._client
    client.resetBasePositionAndOrientation(backend.robot_id, [0.0, 0.0, 0.16], client.getQuaternionFromEuler([roll, 0, 0]))
    for joint, angle, direction in zip(backend.motor_joint_ids, angles, MOTOR_DIRECTIONS):
        client.resetJointState(backend.robot_id, joint, direction * angle, targetVelocity=0.0)
    backend.apply_motor_targets(angles)
    for _ in range(100):
        state = backend.advance()
    # Preconditions: it rests on that side, and tucking and rising (the controller's way from the belly) leave it there.
    assert np.pi / 4 < abs(state.roll) < np.pi / 2 and np.sign(state.roll) == np.sign(roll) and abs(state.roll_rate) < 0.1
    resting = client.saveState()
    controller = StandUpController()
    tucked = leg_pose_targets(0.0, controller.tuck_extension)
    controller._ramp(backend, angles, tucked, controller.TUCK_S)
    risen = controller._hold(backend, leg_pose_targets(0.0, STANDING_EXTENSION), controller.RISE_S + controller.SETTLE_S)
    assert not controller.is_standing(risen) and abs(risen.roll) > np.pi / 4

    client.restoreState(resting)
    backend.apply_motor_targets(angles)
    result = controller.run(backend)
    assert result.success and result.attempts == 1, result


def test_a_robot_on_its_back_by_a_long_side_flips_over_away_from_the_edge(make_env):
    # On its back at 0.2 m from the +y side, its body along the line to the centre (as a fall left it in a default
    # run): both sides are as near to the centre, and the flip carries the robot about 0.6 m towards one of them.
    workspace = Workspace(5.0, 2.0)
    env = make_env()
    env.reset(seed=0)
    backend = env.unwrapped.backend
    client = backend._client
    position = np.array([-1.1, 0.8])
    yaw = float(np.arctan2(-position[1], -position[0]))  # facing the centre
    for body_yaw in (yaw, yaw + np.pi):  # either end towards it
        env.reset(seed=0)
        backend = env.unwrapped.backend
        client = backend._client
        orientation = client.getQuaternionFromEuler([np.pi, 0.0, body_yaw])
        client.resetBasePositionAndOrientation(backend.robot_id, [*position, 0.2], orientation)
        for _ in range(50):  # it comes to rest on its back
            backend.advance()
        result = StandUpController().run(backend, toward=workspace.center, clearance=workspace.clearance)
        state = backend.read_state()
        assert result.success and result.attempts == 1
        assert workspace.clearance(state.position) > 0.3, state.position  # rolled away from the side, not out
