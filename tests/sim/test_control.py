"""Closed-loop invariants of the quadrotor and its PX4-style cascade."""

import math

import numpy as np
import pytest

from jitgym.control import CascadeConfig, Mixer, PX4Cascade
from jitgym.sim.quadrotor import GRAVITY, Quadrotor, QuadrotorParams

DT = 1.0 / 240.0


def make(params=None, config=None, z=3.0):
    drone = Quadrotor(params)
    ctrl = PX4Cascade(drone.params, config)
    drone.reset(np.array([0.0, 0.0, z]))
    ctrl.reset(position=[0.0, 0.0, z])
    return drone, ctrl


def fly(drone, ctrl, seconds, record=None):
    for _ in range(int(round(seconds / DT))):
        drone.step(ctrl.update(drone), DT)
        if record is not None:
            record.append((drone.position, drone.velocity, drone.rotation))


def test_hover_holds_position_within_5cm_for_10s():
    drone, ctrl = make()
    ctrl.set_position([0.0, 0.0, 3.0], 0.0)
    rec = []
    fly(drone, ctrl, 10.0, rec)
    err = max(np.linalg.norm(p - [0, 0, 3.0]) for p, _, _ in rec)
    assert err < 0.05


def test_position_step_overshoot_below_20_percent_and_settles():
    drone, ctrl = make()
    ctrl.set_position([2.0, 0.0, 3.0], 0.0)
    rec = []
    fly(drone, ctrl, 12.0, rec)
    xs = np.array([p[0] for p, _, _ in rec])
    overshoot = (xs.max() - 2.0) / 2.0
    assert overshoot < 0.20
    assert abs(xs[-1] - 2.0) < 0.05
    assert xs.max() > 1.95  # it actually got there


@pytest.mark.parametrize(
    "vel", [(2.0, 0.0, 0.0), (0.0, -3.0, 0.0), (1.5, 1.5, 1.0), (0.0, 0.0, -1.0)]
)
def test_velocity_setpoint_tracked_within_10_percent(vel):
    drone, ctrl = make(z=20.0)
    ctrl.set_velocity(vel, 0.0)
    rec = []
    fly(drone, ctrl, 8.0, rec)
    v_ss = np.mean([v for _, v, _ in rec[-240:]], axis=0)  # last second
    assert np.linalg.norm(v_ss - vel) <= 0.1 * np.linalg.norm(vel)


def test_yaw_rate_setpoint_tracked():
    drone, ctrl = make()
    ctrl.set_velocity([0.0, 0.0, 0.0], 0.6)
    rec = []
    fly(drone, ctrl, 6.0, rec)
    yaws = np.unwrap([math.atan2(r[1, 0], r[0, 0]) for _, _, r in rec])
    rate = (yaws[-1] - yaws[-241]) / 1.0
    assert abs(rate - 0.6) < 0.06


@pytest.mark.parametrize("drag", [(0.0, 0.0, 0.0), (0.30, 0.30, 0.45)])
def test_free_fall_with_motors_off_gives_g(drag):
    drone = Quadrotor(QuadrotorParams(drag_coeff=drag))
    drone.reset(np.array([0.0, 0.0, 50.0]), hover=False)
    for _ in range(24):  # 0.1 s
        drone.step([0.0] * 4, DT)
    # Vertical linear drag: v(t) = -(g/k)(1 - exp(-k t)), k = c_z / m; k → 0 gives -g t.
    k = drag[2] / drone.params.mass_kg
    v_expected = -GRAVITY * 0.1 if k == 0 else -(GRAVITY / k) * (1 - math.exp(-k * 0.1))
    assert math.isclose(drone.velocity[2], v_expected, rel_tol=1e-3)
    assert math.isclose(drone.velocity[2] / 0.1, -GRAVITY, rel_tol=0.02)
    assert math.isclose(drone.position[2], 50.0 - 0.5 * GRAVITY * 0.1**2, abs_tol=0.005)


def test_tilt_never_exceeds_its_limit():
    cfg = CascadeConfig(max_tilt_deg=25.0)
    drone, ctrl = make(config=cfg, z=10.0)
    rec = []
    for target in ([30.0, 0.0, 10.0], [-20.0, 25.0, 12.0], [0.0, 0.0, 10.0]):
        ctrl.set_position(target, 1.0)
        fly(drone, ctrl, 6.0, rec)
    tilts = [math.degrees(math.acos(np.clip(r[2, 2], -1, 1))) for _, _, r in rec]
    assert max(tilts) > 20.0  # the test really pushes against the limit
    assert max(tilts) <= 25.0 * 1.05


def test_speed_limits_hold():
    cfg = CascadeConfig(max_xy_speed_mps=4.0, max_climb_mps=2.0)
    drone, ctrl = make(config=cfg, z=5.0)
    ctrl.set_velocity([10.0, 0.0, 5.0], 0.0)
    rec = []
    fly(drone, ctrl, 6.0, rec)
    vmax = max(np.hypot(v[0], v[1]) for _, v, _ in rec)
    assert vmax <= 4.0 * 1.05
    assert max(v[2] for _, v, _ in rec) <= 2.0 * 1.05


def test_mixer_inverts_allocation_when_unsaturated():
    p = QuadrotorParams()
    mixer = Mixer(p)
    demand = np.array([p.mass_kg * GRAVITY, 0.05, -0.08, 0.01])
    f = np.array(mixer.thrusts(*demand))
    assert np.allclose(mixer.allocation @ f, demand, atol=1e-9)


def test_mixer_keeps_motors_in_range_and_roll_priority():
    p = QuadrotorParams()
    mixer = Mixer(p)
    f = np.array(mixer.thrusts(4 * p.max_motor_thrust_n, 1.0, 0.0, 0.3))
    assert f.min() >= -1e-9 and f.max() <= p.max_motor_thrust_n + 1e-9
    got = mixer.allocation @ f
    assert math.isclose(got[1], 1.0, rel_tol=1e-6)  # roll torque kept, thrust and yaw gave way


def test_bad_quadrotor_params_raise():
    with pytest.raises(ValueError, match="mass_kg"):
        QuadrotorParams(mass_kg=0.0)
    with pytest.raises(ValueError, match="mass_kg"):
        QuadrotorParams(mass_kg=-1.0)
    with pytest.raises(ValueError, match="thrust-to-weight"):
        QuadrotorParams(mass_kg=10.0)
    with pytest.raises(ValueError, match="max_tilt_deg"):
        CascadeConfig(max_tilt_deg=95.0)
