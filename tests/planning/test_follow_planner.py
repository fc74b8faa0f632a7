"""The follow planner: goal geometry, the policy's actions, triggers, a closed loop in the sim."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from jitgym.envs.config import FollowConfig
from jitgym.envs.follow_env import SensorData
from jitgym.perception.fusion import TargetEstimate
from jitgym.planning.esdf import LocalMapConfig, OccupancyGrid
from jitgym.planning.follow_planner import (
    FollowInputs,
    FollowMode,
    FollowPlanner,
    FollowPlannerConfig,
    ReplanReason,
    TargetState,
    behind_direction,
    follow_goal,
    occupied_within,
    quintic_connection,
)
from jitgym.policies import load_policy
from jitgym.policies.planner import PlannerPolicy
from jitgym.sensors.camera import CameraPose
from jitgym.sensors.lidar import Lidar, LidarConfig, LidarScan
from jitgym.sensors.odometry import Odometry, OdometryReading
from jitgym.sim.frames import quat_from_euler
from jitgym.sim.scenarios import make_scenario
from jitgym.sim.simulator import Simulator
from jitgym.sim.world import obstacle_clearance


def inputs_at(position, velocity=(0, 0, 0), yaw=0.0, target=None, points=None, time_s=0.0):
    return FollowInputs(
        time_s=time_s,
        position_m=np.asarray(position, dtype=float),
        velocity_mps=np.asarray(velocity, dtype=float),
        yaw_rad=yaw,
        lidar_points_m=np.zeros((0, 3)) if points is None else points,
        target=target,
    )


# ---- goal geometry ------------------------------------------------------------------------------


def test_goal_is_behind_a_moving_target_at_the_follow_height():
    target, velocity = np.array([10.0, 5.0, 0.9]), np.array([0.0, 1.2, 0.1])
    # Behind is opposite the velocity whatever side the drone is on.
    for drone in ([10.0, 1.0, 3.0], [14.0, 9.0, 3.0]):
        behind = behind_direction(target, velocity, drone, 0.3)
        np.testing.assert_allclose(behind, [0.0, -1.0])
    goal, goal_velocity = follow_goal(target, velocity, (0.0, -1.0), 4.0, 3.0, 1.0)
    # p + v_xy T + d* b, at the follow height; arrives moving with the target, level.
    np.testing.assert_allclose(goal, [10.0, 5.0 + 1.2 - 4.0, 3.0])
    np.testing.assert_allclose(goal_velocity, [0.0, 1.2, 0.0])


def test_goal_of_a_standing_target_is_on_the_drone_target_line():
    target = np.array([0.0, 0.0, 0.9])
    drone = np.array([3.0, 4.0, 2.0])
    behind = behind_direction(target, (0.1, -0.1, 0.0), drone, 0.3)  # 0.14 m/s: standing
    np.testing.assert_allclose(behind, [0.6, 0.8])
    goal, _ = follow_goal(target, (0.0, 0.0, 0.0), behind, 4.0, 3.0, 1.0)
    np.testing.assert_allclose(goal, [2.4, 3.2, 3.0])


def test_planner_goal_from_constructed_inputs():
    planner = FollowPlanner(FollowPlannerConfig(prediction_horizon_s=1.0))
    target = TargetState((20.0, 0.0, 1.0), (-1.0, 0.0, 0.0), 0.05)  # walking towards -x
    # The drone 4 m behind, flying with the target.
    command = planner.step(inputs_at([24.0, 0.0, 3.0], (-1.0, 0.0, 0.0), target=target))
    assert command.mode is FollowMode.FOLLOW
    assert command.replan_reason is ReplanReason.INITIAL
    # Behind a target walking to -x is +x: 20 - 1 (1 s ahead) + 4.
    np.testing.assert_allclose(command.goal_m, [23.0, 0.0, 3.0])
    # In equilibrium the direct connection (first horizon) is the constant-velocity line.
    horizon = planner.config.direct_horizons_s[0]
    assert command.replan_status == "direct"
    assert planner.trajectory.duration_s == pytest.approx(horizon)
    np.testing.assert_allclose(command.velocity_mps, [-1.0, 0.0, 0.0], atol=1e-6)
    end = planner.trajectory.sample(planner.trajectory.end_time_s).position_m
    np.testing.assert_allclose(end, [20.0 - horizon + 4.0, 0.0, 3.0], atol=1e-9)


def test_drone_keeps_out_of_the_camera_blind_zone_around_the_target():
    planner = FollowPlanner()
    target = TargetState((0.0, 0.0, 0.9), (0.0, 0.0, 0.0), 0.05)  # standing
    command = planner.step(inputs_at([1.5, 0.0, 3.0], target=target))  # too close to see it
    np.testing.assert_allclose(command.goal_m, [4.0, 0.0, 3.0])
    spline = planner.trajectory.spline
    horizontal = np.linalg.norm(spline.position(spline.sample_times(8))[:, :2], axis=1)
    assert np.all(np.diff(horizontal) > -1e-6)  # only ever moves away
    assert horizontal[-1] > 2.3


def test_direct_connection_may_cross_where_a_walking_target_was():
    # From rest behind a fast target the short horizons break the acceleration limit; a longer
    # one ends beyond the target's current position, which is free by the time it is flown.
    planner = FollowPlanner()
    target = TargetState((0.0, 0.0, 0.9), (1.8, 0.0, 0.0), 0.05)
    command = planner.step(inputs_at([-4.0, 0.0, 3.0], target=target))
    assert command.replan_status == "direct"
    trajectory = planner.trajectory
    assert trajectory.duration_s * 1.8 > 4.0  # the goal lies ahead of the target's position now
    times = np.linspace(0.0, trajectory.duration_s, 50)
    positions = trajectory.sample(times).position_m
    assert np.min(np.linalg.norm(positions[:, :2], axis=1)) < 2.3
    walked = np.stack([1.8 * times, np.zeros_like(times)], axis=1)
    assert np.min(np.linalg.norm(positions[:, :2] - walked, axis=1)) > 2.3


def test_bad_arguments_name_the_value():
    with pytest.raises(ValueError, match="follow_distance_m"):
        FollowPlannerConfig(follow_distance_m=-1.0)
    with pytest.raises(ValueError, match="follow_height_m"):
        FollowPlannerConfig(follow_height_m=9.0)  # above the map's height band
    with pytest.raises(ValueError, match="direct_horizons_s"):
        FollowPlannerConfig(direct_horizons_s=(1.0, 0.0))
    with pytest.raises(ValueError, match="behind_xy"):
        follow_goal((0, 0, 0), (1, 0, 0), (2.0, 0.0), 4.0, 3.0, 1.0)
    with pytest.raises(ValueError, match="position_m"):
        inputs_at([0.0, np.nan, 3.0])


# ---- pieces -------------------------------------------------------------------------------------


def test_quintic_connection_meets_both_states_and_keeps_constant_velocity():
    v = np.array([1.2, -0.4, 0.0])
    p0 = np.array([1.0, 2.0, 3.0])
    spline = quintic_connection((p0, v, np.zeros(3)), (p0 + 2.0 * v, v, np.zeros(3)), 2.0, 0.17)
    times = spline.sample_times(4)
    np.testing.assert_allclose(spline.velocity(times), np.tile(v, (len(times), 1)), atol=1e-9)
    a0 = np.array([0.5, 0.0, -0.2])
    p1, v1 = np.array([4.0, 1.0, 3.0]), np.array([0.0, 1.0, 0.0])
    spline = quintic_connection((p0, v, a0), (p1, v1, np.zeros(3)), 2.5, 0.17)
    assert spline.duration_s == pytest.approx(2.5)
    np.testing.assert_allclose(spline.position(0.0)[0], p0, atol=1e-9)
    np.testing.assert_allclose(spline.velocity(0.0)[0], v, atol=1e-9)
    np.testing.assert_allclose(spline.acceleration(0.0)[0], a0, atol=1e-9)
    np.testing.assert_allclose(spline.position(2.5)[0], p1, atol=1e-9)
    np.testing.assert_allclose(spline.velocity(2.5)[0], v1, atol=1e-9)


def test_occupied_within_matches_brute_force():
    grid = OccupancyGrid(LocalMapConfig())
    rng = np.random.default_rng(0)
    grid.update(rng.uniform([-3, -3, 0.5], [3, 3, 3.5], (200, 3)), (0.0, 0.0, 2.0))
    occupied = grid.occupied()
    res = grid.resolution_m
    lo = grid.origin_m + np.argwhere(occupied) * res
    lo = lo[lo[:, 2] >= 0.0]  # the ground's cells are >= 1 m below every query
    queries = rng.uniform([-3, -3, 1.0], [3, 3, 3.5], (300, 3))
    below, above = lo[None] - queries[:, None], queries[:, None] - (lo[None] + res)
    gap = np.maximum(np.maximum(below, above), 0.0)
    expected = np.sqrt(np.sum(gap * gap, axis=2)).min(axis=1) < 0.4
    assert 0 < expected.sum() < len(expected)  # both cases occur
    np.testing.assert_array_equal(occupied_within(grid, queries, 0.4), expected)


def test_collision_ahead_triggers_a_replan_around_a_new_wall():
    planner = FollowPlanner()
    goal = np.array([6.0, 0.0, 3.0])
    first = planner.step(inputs_at([0.0, 0.0, 3.0]), goal_m=goal)
    assert first.replan_reason is ReplanReason.INITIAL and first.replan_status == "success"
    # A wall appears across the planned straight line (a scan of its face).
    y, z = np.meshgrid(np.arange(-1.5, 1.5, 0.05), np.arange(2.0, 4.0, 0.05))
    wall = np.stack([np.full(y.size, 3.0), y.ravel(), z.ravel()], axis=1)
    second = planner.step(inputs_at([0.0, 0.0, 3.0], points=wall, time_s=0.1), goal_m=goal)
    assert second.replan_reason is ReplanReason.COLLISION_AHEAD
    assert second.replan_status == "success"
    positions = planner.trajectory.spline.position(planner.trajectory.spline.sample_times(8))
    assert np.min(planner.local_map.distance(positions)) > 0.4


# ---- the policy ---------------------------------------------------------------------------------


def fake_env(drone, yaw, target, target_velocity=(0.0, 0.0, 0.0), time_s=0.0):
    """An env stand-in whose ``sensor_data()`` says what a drone at ``drone`` senses."""
    state = {"drone": np.asarray(drone, float), "time": time_s, "yaw": yaw}

    def sensor_data():
        position = state["drone"]
        quaternion = np.asarray(quat_from_euler(0.0, 0.0, state["yaw"]))
        estimate = TargetEstimate(
            True,
            np.asarray(target, float),
            np.asarray(target_velocity, float),
            np.eye(6) * 0.01,
            0.0,
            "lidar",
        )
        empty = np.zeros((0, 3), np.float32)
        return SensorData(
            LidarScan(position, empty, np.zeros(0, np.int32), np.zeros(0, np.float32), empty),
            OdometryReading(position, np.zeros(3), quaternion, np.zeros(3)),
            estimate,
            [],
            None,
            CameraPose(position, np.eye(3)),
            state["time"],
        )

    unwrapped = SimpleNamespace(config=FollowConfig(), sensor_data=sensor_data)
    return SimpleNamespace(unwrapped=unwrapped), state


def test_policy_actions_are_bounded_and_point_towards_the_goal():
    # Drone facing +y (yaw 90°); standing target 7 m to its east: the goal is 3 m east, which
    # in the yaw frame is to the right (negative "left"), and the target is 90° to the right.
    env, state = fake_env([0.0, 0.0, 3.0], math.pi / 2, [7.0, 0.0, 0.9])
    policy = load_policy("planner", env)
    assert isinstance(policy, PlannerPolicy)
    policy.reset()
    action = policy.predict(np.zeros(45, np.float32))
    np.testing.assert_allclose(policy.last_command.goal_m, [3.0, 0.0, 3.0], atol=1e-9)
    assert action.dtype == np.float32 and np.all(np.abs(action) <= 1.0)
    assert action[1] < 0 and abs(action[0]) < 0.2 * abs(action[1])
    assert action[3] == pytest.approx(-1.0)  # yaw-rate limit, towards the target
    # Fly the commands as a point mass: it arrives at the goal and faces the target.
    scale = np.array(env.unwrapped.config.action_limits.scale)
    for _ in range(60):
        action = policy.predict(np.zeros(45, np.float32))
        assert np.all(np.abs(action) <= 1.0)
        fwd, left, up, yaw_rate = action * scale
        c, s = math.cos(state["yaw"]), math.sin(state["yaw"])
        world = np.array([c * fwd - s * left, s * fwd + c * left, up])
        state["drone"] = state["drone"] + 0.1 * world
        state["yaw"] += 0.1 * yaw_rate
        state["time"] += 0.1
    np.testing.assert_allclose(state["drone"], [3.0, 0.0, 3.0], atol=0.15)
    assert abs(math.remainder(state["yaw"], 2 * math.pi)) < 0.05


def test_policy_actions_stay_bounded_far_from_a_fast_target():
    env, _ = fake_env([0.0, 0.0, 1.0], 0.0, [-18.0, 12.0, 0.9], target_velocity=(-3.0, 2.0, 0.0))
    policy = load_policy("planner", env)
    policy.reset()
    action = policy.predict(np.zeros(45, np.float32))
    assert np.all(np.abs(action) <= 1.0) and np.all(np.isfinite(action))


def test_planner_policy_needs_the_env():
    with pytest.raises(ValueError, match="pass the env"):
        load_policy("planner")


# ---- closed loop in the simulator ---------------------------------------------------------------


def footprint_distance(obstacle, points_xy):
    """(N,) exact ground-plane distance from points (N, 2) to a box's or a pillar's footprint."""
    offset = points_xy - np.array([obstacle.x, obstacle.y])
    if obstacle.kind == "pillar":
        return np.linalg.norm(offset, axis=1) - obstacle.size[0]
    c, s = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
    local = np.abs(offset @ np.array([[c, -s], [s, c]]))
    excess = local - 0.5 * np.array(obstacle.size[:2])
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=1)
    return outside + np.minimum(np.max(excess, axis=1), 0.0)


def blocked_line(scenario):
    """Start, goal and obstacle: a 10 m line at 3 m that passes through a tall obstacle."""
    for obstacle in scenario.obstacles:
        too_low = obstacle.kind == "box" and obstacle.size[2] < 3.8
        if too_low or (obstacle.kind == "pillar" and obstacle.size[1] < 3.8):
            continue
        if obstacle.kind == "tree":
            continue
        centre = np.array([obstacle.x, obstacle.y])
        for angle in np.linspace(0, 2 * math.pi, 12, endpoint=False):
            direction = np.array([math.cos(angle), math.sin(angle)])
            start, goal = centre - 5.0 * direction, centre + 5.0 * direction
            ends = np.stack([start, goal])
            if np.min(obstacle_clearance(scenario.obstacles, ends)) > 1.5:
                return np.append(start, 3.0), np.append(goal, 3.0), obstacle
    raise AssertionError("no tall obstacle with free space on both sides")


def test_closed_loop_reaches_a_fixed_goal_in_a_cluttered_world_without_collision():
    scenario = make_scenario("cluttered", 3)
    start, goal, obstacle = blocked_line(scenario)
    sim = Simulator()
    rng = np.random.default_rng(0)
    sim.reset(scenario, rng)
    yaw = math.atan2(goal[1] - start[1], goal[0] - start[0])
    sim.drone.reset(start, yaw)
    sim.controller.reset(yaw=yaw, position=start)
    lidar, odometry = Lidar(LidarConfig(rays_per_scan=1000)), Odometry()
    policy_scale = np.array(FollowConfig().action_limits.scale)
    planner = FollowPlanner()
    flown = []
    try:
        for _ in range(250):
            reading = odometry.read(sim.drone, rng)
            scan = lidar.scan(sim.client, sim.drone.position, sim.drone.rotation, rng)
            command = planner.step(
                FollowInputs(
                    sim.time,
                    reading.position,
                    reading.velocity,
                    sim.drone_yaw,
                    scan.points,
                    target=None,
                ),
                goal_m=goal,
            )
            c, s = math.cos(sim.drone_yaw), math.sin(sim.drone_yaw)
            vx, vy, vz = command.velocity_mps
            body = np.array([c * vx + s * vy, -s * vx + c * vy, vz, command.yaw_rate_radps])
            sim.command_velocity_body(*np.clip(body, -policy_scale, policy_scale))
            sim.step()
            flown.append(sim.drone.position.copy())
            assert sim.collision is None, sim.collision
            if np.linalg.norm(sim.drone.position - goal) < 0.3:
                break
        flown = np.array(flown)
        assert np.linalg.norm(flown[-1] - goal) < 0.3
        # The straight line runs through the obstacle; the flight went around it with room to
        # spare (drone radius 0.26 m).
        assert np.min(footprint_distance(obstacle, np.linspace(start, goal, 50)[:, :2])) < 0
        assert np.min(footprint_distance(obstacle, flown[:, :2])) > 0.26 + 0.1
    finally:
        sim.close()
