import numpy as np
import pytest

from jitgym.sim.people import CrossingPath, PolylinePath
from jitgym.sim.scenarios import make_scenario, scenario_config, scenario_names
from jitgym.sim.world import obstacle_clearance


def test_registry_has_the_documented_scenarios():
    assert set(scenario_names()) >= {
        "straight",
        "turning",
        "aggressive",
        "occlusion",
        "cluttered",
        "crowd",
    }


def test_unknown_scenario_lists_valid_names():
    with pytest.raises(ValueError, match="valid names.*occlusion"):
        make_scenario("foggy", 0)
    with pytest.raises(ValueError, match="unknown ScenarioConfig fields"):
        scenario_config("straight", wind=3)
    with pytest.raises(ValueError, match="seed"):
        make_scenario("straight", -1)


@pytest.mark.parametrize(
    "name", ["straight", "turning", "aggressive", "occlusion", "cluttered", "crowd"]
)
def test_same_seed_same_scenario_other_seed_different(name):
    a, b, c = make_scenario(name, 5), make_scenario(name, 5), make_scenario(name, 6)
    assert a.obstacles == b.obstacles and a.drone_start_position == b.drone_start_position
    pa = [p.path.position(7.3) for p in a.people()]
    pb_ = [p.path.position(7.3) for p in b.people()]
    assert np.allclose(pa, pb_)
    assert a.obstacles != c.obstacles or not np.allclose(
        a.target_path.position(10), c.target_path.position(10)
    )


def test_people_walk_at_their_speed():
    path = PolylinePath(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), 1.5)
    assert np.allclose(path.position(4.0), [6.0, 0.0, 0.0])
    assert np.allclose(path.position(8.0), [10.0, 2.0, 0.0])
    assert np.isclose(np.linalg.norm(path.velocity(2.0)), 1.5)
    assert np.allclose(path.position(100.0), [10.0, 10.0, 0.0])


def test_occlusion_distractor_crosses_between_target_and_drone():
    sc = make_scenario("occlusion", 3)
    people = sc.people()
    target = next(p for p in people if p.role == "target")
    dist = next(p for p in people if p.role == "distractor")
    assert isinstance(dist.path, CrossingPath)
    # Same clothing as the target (similar-looking), within the documented shade range.
    assert np.allclose(dist.appearance.pants_rgba, target.appearance.pants_rgba)
    lateral = []
    for t in np.arange(0, 40, 0.5):
        h = target.path.heading(t)
        n = np.array([-np.sin(h), np.cos(h)])
        d = dist.path.position(t)[:2] - target.path.position(t)[:2]
        along = d @ np.array([np.cos(h), np.sin(h)])
        assert along < 0  # always on the drone's side of the target
        lateral.append(d @ n)
    lateral = np.array(lateral)
    crossings = np.sum(np.sign(lateral[1:]) != np.sign(lateral[:-1]))
    assert crossings >= 4  # back and forth, repeatedly


def test_cluttered_obstacles_near_but_not_on_the_route():
    sc = make_scenario("cluttered", 2)
    path = sc.target_path
    route = np.array([path.position(t)[:2] for t in np.arange(0, 60, 0.25)])
    clearance = obstacle_clearance(sc.obstacles, route)
    assert clearance.min() > 0.9  # the person can walk
    near = [o for o in sc.obstacles if obstacle_clearance((o,), route).min() < 3.5]
    assert len(near) >= 8


def test_aggressive_shakes_harder_than_straight():
    assert (
        make_scenario("aggressive", 0).config.jitter.roll_amp_deg
        > make_scenario("straight", 0).config.jitter.roll_amp_deg
    )
