import math

import numpy as np
import pytest

from jitgym.sensors.camera import Camera
from jitgym.sim.scenarios import make_scenario
from jitgym.sim.simulator import SimConfig, Simulator, control_decimation


def test_control_period_must_be_integer_physics_steps():
    assert control_decimation(240, 10) == 24
    with pytest.raises(ValueError, match="integer multiple"):
        control_decimation(240, 7)
    with pytest.raises(ValueError, match="integer multiple"):
        SimConfig(physics_hz=250.0, control_hz=15.0)
    with pytest.raises(ValueError, match="> 0"):
        SimConfig(control_hz=0.0)


def rollout(seed, steps=40, render=False):
    sim = Simulator()
    try:
        sc = make_scenario("aggressive", seed)
        sim.reset(sc, np.random.default_rng(seed))
        cam = Camera()
        states, images = [], []
        for k in range(steps):
            sim.command_velocity_body(1.0, 0.3 * math.sin(k / 5), 0.0, 0.2)
            sim.step()
            states.append(
                np.concatenate(
                    [sim.drone.position, sim.drone.quaternion, *[p.position for p in sim.people]]
                )
            )
            if render and k % 10 == 0:
                images.append(
                    cam.render(sim.client, cam.pose(sim.drone.position, sim.drone.rotation))[0]
                )
        return np.array(states), images
    finally:
        sim.close()


def test_same_seed_gives_identical_trajectories_and_images():
    a, ia = rollout(4, render=True)
    b, ib = rollout(4, render=True)
    assert np.array_equal(a, b)
    assert all(np.array_equal(x, y) for x, y in zip(ia, ib, strict=True))
    c, _ = rollout(5)
    assert not np.allclose(a[:, :7], c[:, :7])  # drone pose differs with another seed


def test_jitter_shakes_the_attitude():
    sim = Simulator()
    sim.reset(make_scenario("aggressive", 1), np.random.default_rng(1))
    cam = Camera()
    shakes = []
    for _ in range(50):
        sim.command_velocity_body(0.0, 0.0, 0.0, 0.0)
        sim.step()
        shakes.append(cam.shake(cam.pose(sim.drone.position, sim.drone.rotation)).rotation_deg)
    calm = Simulator()
    calm.reset(make_scenario("straight", 1), np.random.default_rng(1))
    cam2 = Camera()
    calm_shakes = []
    for _ in range(50):
        calm.step()
        calm_shakes.append(
            cam2.shake(cam2.pose(calm.drone.position, calm.drone.rotation)).rotation_deg
        )
    assert np.mean(shakes[1:]) > 3 * np.mean(calm_shakes[1:])
    assert sim.collision is None


def test_flying_into_an_obstacle_is_a_collision():
    sim = Simulator()
    sc = make_scenario("cluttered", 2)
    sim.reset(sc, np.random.default_rng(0))
    o = next(o for o in sc.obstacles if o.kind == "pillar" and o.size[1] > 4.0)
    sim.drone.reset(np.array([o.x - 3.0, o.y, 2.0]))
    sim.controller.reset(position=[o.x - 3.0, o.y, 2.0])
    sim.command_position([o.x + 3.0, o.y, 2.0], 0.0)
    for _ in range(60):
        sim.step()
        if sim.collision:
            break
    assert sim.collision is not None and sim.collision.kind == "obstacle"


def test_soft_landing_is_fine_a_motor_cut_is_a_crash():
    sim = Simulator()
    sim.reset(make_scenario("straight", 0), np.random.default_rng(0))
    sim.command_velocity_world([0.0, 0.0, -1.0], 0.0)
    sim.run(5.0)
    assert sim.drone.on_ground and sim.collision is None
    sim.reset(make_scenario("straight", 0), np.random.default_rng(0))
    sim.controller.armed = False  # kill switch: motors spin down, the drone drops 3 m
    sim.run(2.0)
    assert sim.collision is not None and sim.collision.kind == "ground"
    assert sim.drone.max_impact_speed > 5.0
