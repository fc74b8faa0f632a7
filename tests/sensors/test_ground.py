"""The ray-cast ground against TinyRenderer's rasterised ground mesh."""

import dataclasses
import math

import numpy as np
import pybullet as pb
import pytest

from jitgym.envs.config import FollowConfig
from jitgym.sensors.camera import Camera, CameraConfig, shading_table
from jitgym.sensors.lidar import Lidar
from jitgym.sim.frames import quat_from_euler, quat_to_matrix
from jitgym.sim.ground import GROUND_HALF_EXTENT_M, GROUND_TILE_M
from jitgym.sim.quadrotor import QuadrotorParams
from jitgym.sim.scenarios import make_scenario
from jitgym.sim.simulator import SimConfig, Simulator
from jitgym.sim.world import GROUND_TEXTURES, World, asset_path


def test_ground_mesh_matches_constants():
    """The mesh's extent and texture coordinates are what the ray caster assumes."""
    verts, uvs = [], []
    with open(asset_path("ground.obj")) as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(v) for v in line.split()[1:]])
            elif line.startswith("vt "):
                uvs.append([float(v) for v in line.split()[1:]])
    verts, uvs = np.array(verts), np.array(uvs)
    assert np.allclose(np.abs(verts[:, :2]).max(axis=0), GROUND_HALF_EXTENT_M)
    assert np.all(verts[:, 2] == 0.0)
    assert np.allclose(uvs, (verts[:, :2] + GROUND_HALF_EXTENT_M) / GROUND_TILE_M, atol=1e-4)


def _pair(texture: str, seed: int):
    sc = dataclasses.replace(make_scenario("occlusion", seed), ground_texture=texture)
    sims = [Simulator(SimConfig(ground=g)) for g in ("mesh", "analytic")]
    for s in sims:
        s.reset(sc, np.random.default_rng(seed))
    return sc, sims


@pytest.mark.parametrize(
    ("texture", "camera"),
    [(t, CameraConfig()) for t in GROUND_TEXTURES]
    + [("grass", CameraConfig(width=160, height=120, hfov_deg=70.0, pitch_down_deg=35.0))],
)
def test_analytic_ground_draws_the_mesh_pixels(texture, camera):
    """On flown frames of each texture, ≥ 99.9 % of pixels and ≥ 99.99 % of ids are the same
    (the default camera, and one of another size, field of view and pitch)."""
    cam = Camera(camera)
    sc, sims = _pair(texture, 3)
    rng = np.random.default_rng(0)
    same_px, same_id, ground_share = [], [], []
    try:
        for _ in range(6):
            v, yr = rng.uniform(-2, 2, 3), rng.uniform(-1, 1)
            frames = []
            for s in sims:
                s.command_velocity_world(v, yr)
                s.step()
                pose = cam.pose(s.drone.position, s.drone.rotation)
                frames.append(
                    cam.render(
                        s.client,
                        pose,
                        sc.light_direction,
                        sc.light_ambient,
                        ground=s.world.analytic_ground,
                    )
                )
            (rgb_m, seg_m), (rgb_a, seg_a) = frames
            # Without a segmentation mask (the env's rgb_array render) the pixels are the same.
            rgb_n, seg_n = cam.render(
                s.client,
                pose,
                sc.light_direction,
                sc.light_ambient,
                segmentation=False,
                ground=s.world.analytic_ground,
            )
            assert seg_n is None and np.array_equal(rgb_n, rgb_a)
            same_px.append(np.all(rgb_m == rgb_a, axis=-1).mean())
            same_id.append((seg_m == seg_a).mean())
            ground_share.append((seg_m == sims[0].world.ground_id).mean())
    finally:
        for s in sims:
            s.close()
    assert min(ground_share) > 0.4  # the frames do look at the ground
    assert min(same_px) >= 0.999, same_px
    assert min(same_id) >= 0.9999, same_id


def test_analytic_ground_hides_what_is_below_it():
    """A box half sunk into the ground shows only its upper half, as with the mesh."""
    cam = Camera()
    r = quat_to_matrix(quat_from_euler(0.0, 0.0, 0.0))
    pose = cam.pose(np.array([0.0, 0.0, 4.0]), r)
    shown = {}
    for mode in ("mesh", "analytic"):
        w = World(QuadrotorParams())
        try:
            w.build((), [], "grass", ground=mode)
            c = w.client
            vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=[0.5, 0.5, 0.5])
            body = c.createMultiBody(0, -1, vis, [6.0, 0.0, 0.0])
            _, seg = cam.render(c, pose, ground=w.analytic_ground)
            rows = np.flatnonzero((seg == body).any(axis=1))
            shown[mode] = (rows.min(), rows.max(), int((seg == body).sum()))
        finally:
            w.close()
    # Unsunk, the box would reach well below the horizon row the ground line ends at.
    assert shown["analytic"][2] > 50
    assert abs(shown["analytic"][1] - shown["mesh"][1]) <= 1
    assert abs(shown["analytic"][2] - shown["mesh"][2]) <= 0.02 * shown["mesh"][2]


def test_shading_table_follows_the_light():
    """The measured table is monotone, and a brighter ambient term brightens the ground."""
    light = (0.3, 0.2, 1.0)
    dim = shading_table(light, 0.3).astype(int)
    bright = shading_table(light, 0.7).astype(int)
    assert dim.shape == (3, 256)
    assert np.all(np.diff(dim, axis=1) >= 0) and np.all(np.diff(bright, axis=1) >= 0)
    assert np.all(bright >= dim) and bright[:, 200].min() > dim[:, 200].max()
    assert dim[0, 0] == 0
    assert not shading_table(light, 0.3).flags.writeable


def test_lidar_meets_the_analytic_ground():
    """The collision plane is there without the visual mesh: the scan is the mesh world's."""
    scans = {}
    for mode in ("mesh", "analytic"):
        w = World(QuadrotorParams())
        try:
            w.build((), [], "sand", ground=mode)
            scan = Lidar().scan(
                w.client, np.array([0.0, 0.0, 3.0]), np.eye(3), np.random.default_rng(0)
            )
            scans[mode] = (scan, w.ground_id)
        finally:
            w.close()
    (mesh, gid_m), (ana, gid_a) = scans["mesh"], scans["analytic"]
    assert gid_m == gid_a
    assert (ana.body_ids == gid_a).sum() > 50
    assert np.array_equal(mesh.body_ids, ana.body_ids)
    assert np.array_equal(mesh.points, ana.points)


def test_ground_mode_is_validated():
    with pytest.raises(ValueError, match="ground must be one of"):
        SimConfig(ground="flat")
    with pytest.raises(ValueError, match="ground_render must be one of"):
        FollowConfig(ground_render="rasterised")
    w = World(QuadrotorParams())
    try:
        with pytest.raises(ValueError, match="ground must be one of"):
            w.build((), [], "grass", ground="plane")
    finally:
        w.close()


def test_texel_lookup_wraps_every_tile():
    """Points one tile apart show the same texel; x = −60 m is texel column 0."""
    w = World(QuadrotorParams())
    try:
        w.build((), [], "tiles", ground="analytic")
        g = w.analytic_ground
        x = np.array([-60.0, -60.0 + GROUND_TILE_M, 1.23, 1.23 + 3 * GROUND_TILE_M])
        y = np.array([0.5, 0.5, -7.0, -7.0])
        idx = g.texels_at(x, y)
        w_tex = g.texels.shape[1]
        assert idx[0] == idx[1] and idx[2] == idx[3]
        assert idx[0] % w_tex == 0
        assert math.floor((1.23 + 60) / GROUND_TILE_M % 1 * w_tex) == idx[2] % w_tex
    finally:
        w.close()
