import math

import numpy as np

from jitgym.sim.people import Appearance, Person, PolylinePath
from jitgym.sim.quadrotor import QuadrotorParams
from jitgym.sim.world import World


def test_pybullet_figure_matches_the_analytic_parts():
    """The rendered body and Person.parts() (used for silhouettes) are the same geometry."""
    path = PolylinePath(
        np.array([[1.0, 2.0], [1.0 + 10 * math.cos(0.7), 2.0 + 10 * math.sin(0.7)]]), 1.4
    )
    person = Person(path, Appearance(height_m=1.8), "target", gait_phase=0.4)
    world = World(QuadrotorParams())
    try:
        world.build((), [person], "sand")
        for t in (0.0, 0.35, 1.1):
            person.update(t)
            world.pose_people()
            parts = person.parts()
            assert abs(person.swing) > 0 or t == 0.0
            for link, part in zip(range(1, 5), parts[1:], strict=True):
                state = world.client.getLinkState(person.body_id, link)
                pivot = np.array(state[4])
                rot = np.array(world.client.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                center = pivot + rot @ np.array([0.0, 0.0, -part.half_extents[2]])
                assert np.allclose(center, part.center, atol=1e-6)
                assert np.allclose(rot, part.rotation, atol=1e-6)
            head = np.array(world.client.getLinkState(person.body_id, 0)[4])
            assert np.allclose(head, person.head()[0], atol=1e-6)
    finally:
        world.close()


def test_drone_contacts_ignore_the_ground_but_see_people():
    path = PolylinePath(np.array([[5.0, 0.0], [6.0, 0.0]]), 1.0)
    person = Person(path, Appearance(), "bystander")
    world = World(QuadrotorParams())
    try:
        world.build((), [person], "grass")
        assert world.drone_contacts([0.0, 0.0, 0.08], [0, 0, 0, 1]) == []  # resting on the ground
        assert world.drone_contacts([5.0, 0.0, 1.2], [0, 0, 0, 1]) == [person.body_id]
        assert world.body_name(person.body_id) == "bystander"
    finally:
        world.close()


def test_pybullet_connect_writes_nothing_to_stdout():
    """PyBullet's C code writes ``argv[0]=`` to descriptor 1 at every connect; the project's
    clients are made with it pointed elsewhere, so stdout carries only what the project prints
    (a ``--json`` line parses, progress bars stay clean)."""
    import subprocess
    import sys

    code = (
        "import gymnasium as gym, jitgym\n"
        "env = gym.make('jitgym/Follow-v0', perception='oracle')\n"
        "env.reset(seed=0)\n"
        "print('done')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout == "done\n", out.stdout


def test_obstacle_distance_is_bullets_closest_point_distance():
    """ObstacleDistance agrees with PyBullet's closest points to the same collision shapes (a
    probe sphere of 1 mm) for points around every obstacle kind, inside shapes included."""
    import pybullet as pb

    from jitgym.sim.world import ObstacleDistance, ObstacleSpec

    obstacles = (
        ObstacleSpec("box", 2.0, 1.0, (1.5, 0.9, 3.0), yaw=0.6),
        ObstacleSpec("pillar", -3.0, 2.0, (0.3, 5.0, 0.0)),
        ObstacleSpec("tree", 1.0, -4.0, (0.2, 2.8, 1.2), yaw=1.1),
    )
    world = World(QuadrotorParams())
    try:
        world.build(obstacles, [], "sand")
        c = world.client
        probe_r = 1e-3
        probe = c.createMultiBody(0, c.createCollisionShape(pb.GEOM_SPHERE, radius=probe_r), -1)
        distance = ObstacleDistance(obstacles)
        rng = np.random.default_rng(3)
        points = np.column_stack(
            [rng.uniform(-5, 4, 300), rng.uniform(-6, 3.5, 300), rng.uniform(0.2, 6.5, 300)]
        )
        checked_inside = 0
        for point in points:
            c.resetBasePositionAndOrientation(probe, list(point), [0, 0, 0, 1])
            bullet = min(
                cp[8]
                for body in world.obstacle_ids
                for cp in c.getClosestPoints(probe, body, 20.0)
            )
            got = distance(point)
            if bullet > 0:  # Bullet's penetration depth inside a shape is not a distance
                assert abs((got - probe_r) - bullet) < 2e-3, (point, got, bullet)
            else:
                checked_inside += 1
                assert got <= probe_r + 1e-3, (point, got, bullet)
        assert checked_inside > 0
        assert distance(np.array([2.0, 1.0, 1.0])) < 0  # inside the box
        assert ObstacleDistance(())(np.zeros(3)) == math.inf
    finally:
        world.close()
