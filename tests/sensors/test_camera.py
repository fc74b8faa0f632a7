import math

import numpy as np
import pybullet as pb
import pytest

from jitgym.sensors.camera import Camera, CameraConfig, clip_box
from jitgym.sim.frames import quat_from_euler, quat_to_matrix
from jitgym.sim.people import Appearance, Person, PolylinePath
from jitgym.sim.quadrotor import QuadrotorParams
from jitgym.sim.world import World
from jitgym.types import box_iou


@pytest.fixture()
def world():
    w = World(QuadrotorParams())
    yield w
    w.close()


def test_intrinsics_from_fov():
    cfg = CameraConfig(width=256, height=144, hfov_deg=90.0)
    k = cfg.intrinsics
    assert math.isclose(k[0, 0], 128.0) and k[0, 2] == 128.0 and k[1, 2] == 72.0
    assert math.isclose(cfg.vfov_deg, math.degrees(2 * math.atan(72 / 128)))


def test_known_point_projects_to_expected_pixel():
    cam = Camera(CameraConfig(pitch_down_deg=0.0, mount_offset_m=(0.0, 0.0, 0.0)))
    pose = cam.pose(np.array([0.0, 0.0, 2.0]), np.eye(3))
    # 10 m ahead, 2 m to the right (−y), 1 m up: u = cx + f·2/10, v = cy − f·1/10.
    uv, z = cam.project(np.array([[10.0, -2.0, 3.0], [10.0, 0.0, 2.0]]), pose)
    assert np.allclose(uv[0], [128 + 128 * 0.2, 72 - 128 * 0.1])
    assert np.allclose(uv[1], [128, 72]) and np.allclose(z, 10.0)
    # Pitched down 20° and yawed 90°: a point on the optical axis lands on the principal point.
    cam = Camera(CameraConfig(pitch_down_deg=20.0, mount_offset_m=(0.0, 0.0, 0.0)))
    r = quat_to_matrix(quat_from_euler(0.0, 0.0, math.pi / 2))
    pose = cam.pose(np.array([1.0, 2.0, 5.0]), r)
    a = math.radians(20)
    p = np.array([1.0, 2.0, 5.0]) + 7.0 * np.array([0.0, math.cos(a), -math.sin(a)])
    uv, z = cam.project(p[None], pose)
    assert np.allclose(uv[0], [128, 72]) and np.isclose(z[0], 7.0)


def test_ray_directions_invert_projection():
    cam = Camera()
    r = quat_to_matrix(quat_from_euler(0.1, -0.2, 0.7))
    pose = cam.pose(np.array([0.0, 0.0, 3.0]), r)
    px = np.array([[10.0, 20.0], [200.0, 100.0]])
    d = cam.ray_directions(px, pose)
    uv, _ = cam.project(pose.position + 5 * d, pose)
    assert np.allclose(uv, px)


def test_render_matches_projection(world):
    """A small sphere renders centred on the pixel the intrinsics predict (PyBullet vs ours)."""
    world.build((), [], "grass")
    c = world.client
    target = np.array([8.0, 1.5, 0.8])
    vis = c.createVisualShape(pb.GEOM_SPHERE, radius=0.3, rgbaColor=[1, 0, 0, 1])
    body = c.createMultiBody(0, -1, vis, target.tolist())
    cam = Camera()
    r = quat_to_matrix(quat_from_euler(0.05, -0.03, 0.1))
    pose = cam.pose(np.array([0.0, 0.0, 2.0]), r)
    rgb, seg = cam.render(c, pose)
    assert rgb.shape == (144, 256, 3) and rgb.dtype == np.uint8
    ys, xs = np.nonzero(seg == body)
    assert len(xs) > 20
    centroid = np.array([xs.mean() + 0.5, ys.mean() + 0.5])
    uv, _ = cam.project(target[None], pose)
    assert np.linalg.norm(centroid - uv[0]) < 0.3, (centroid, uv[0])


def _person_at(x, y, heading, t=0.3):
    path = PolylinePath(
        np.array([[x, y], [x + 20 * math.cos(heading), y + 20 * math.sin(heading)]]), 1.2
    )
    p = Person(path, Appearance(height_m=1.75), "target")
    p.update(t)
    return p


def test_segmentation_box_matches_projected_box_for_unoccluded_person(world):
    person = _person_at(6.0, 0.5, 1.2)
    world.build((), [person], "asphalt")
    cam = Camera()
    pose = cam.pose(np.array([0.0, 0.0, 2.5]), np.eye(3))
    _, seg = cam.render(world.client, pose)
    (gt,) = cam.ground_truth([person], pose, seg)
    assert gt.visible_box is not None and gt.full_box is not None
    assert np.all(np.abs(gt.visible_box - gt.full_box) <= 1.5), (gt.visible_box, gt.full_box)
    assert box_iou(gt.visible_box, gt.full_box) > 0.85
    assert gt.visibility > 0.8
    # The 3-D box projection contains the silhouette.
    b3 = gt.box3d
    fb = gt.full_box
    assert b3[0] <= fb[0] + 1 and b3[1] <= fb[1] + 1
    assert b3[0] + b3[2] >= fb[0] + fb[2] - 1 and b3[1] + b3[3] >= fb[1] + fb[3] - 1


def test_occluded_person_has_low_visibility(world):
    # Both face the camera (heading π) on the optical axis, standing (t = 0).
    target = _person_at(8.0, 0.0, math.pi, t=0.0)
    blocker = _person_at(3.0, 0.0, math.pi, t=0.0)
    blocker.role = "bystander"
    world.build((), [target, blocker], "grass")
    cam = Camera()
    pose = cam.pose(np.array([0.0, 0.0, 1.5]), np.eye(3))
    _, seg = cam.render(world.client, pose)
    gts = cam.ground_truth([target, blocker], pose, seg)
    assert gts[0].visibility < 0.5 < gts[1].visibility
    geo = cam.geometric_ground_truth(world.client, [target, blocker], pose)
    assert geo[0].visibility < 0.5 < geo[1].visibility


def test_shake_measures_rotation_and_pixels():
    cam = Camera()
    pos = np.array([0.0, 0.0, 3.0])
    assert cam.shake(cam.pose(pos, np.eye(3))).rotation_deg == 0.0
    r = quat_to_matrix(quat_from_euler(0.0, 0.0, math.radians(2.0)))
    s = cam.shake(cam.pose(pos, r))
    assert math.isclose(s.rotation_deg, 2.0, rel_tol=1e-6)
    # A 2° yaw moves the principal point by about f·tan(2°) ≈ 4.5 px.
    assert 3.5 < s.displacement_px < 6.0


def test_clip_box():
    assert np.allclose(clip_box(np.array([-5.0, 10, 20, 10]), 256, 144), [0, 10, 15, 10])
    assert clip_box(np.array([300.0, 10, 20, 10]), 256, 144) is None


@pytest.mark.parametrize("fov", [10.0, 170.0, 5.0, 200.0])
def test_bad_fov_raises(fov):
    with pytest.raises(ValueError, match="hfov_deg"):
        CameraConfig(hfov_deg=fov)


def test_large_silhouette_is_sampled_coarsely_and_agrees_with_its_parts():
    """A person at the lens covers far more than the image; its raster is sampled once per
    pixel (not 4×4), and its box still matches the projected parts' extent."""
    person = _person_at(1.2, 0.0, math.pi, t=0.0)
    cam = Camera()
    pose = cam.pose(np.array([0.0, 0.0, 1.0]), np.eye(3))
    box, n = cam.silhouette(person, pose)
    parts = cam.parts_box(person, pose)
    assert box is not None and parts is not None
    assert box[2] * box[3] > 128 * 128  # past the 4× sampling budget
    assert np.all(np.abs(box - parts) <= 2.0), (box, parts)
    assert 0.3 * box[2] * box[3] < n <= box[2] * box[3]


def test_box3d_corners_span_the_footprint_and_height_and_the_depth_is_the_axis_distance():
    person = _person_at(10.0, 0.0, math.pi / 2, t=0.0)  # walking along +y: forward is y
    ap = person.appearance
    fx, fy = ap.footprint_half
    corners = person.box3d_corners()
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    assert np.allclose(hi - lo, [2 * fy, 2 * fx, ap.height_m])  # turned by the heading
    assert np.allclose((lo + hi)[:2] / 2, person.position[:2]) and np.isclose(lo[2], 0.0)
    with pytest.raises(ValueError):
        ap.box3d_local[0, 0] = 1.0  # the cached corners are read-only
    # Level camera at the origin, 1 m up (inside the person's height), looking along +x: the
    # point 1 m above the feet of a person 10 m ahead is 10 m deep, and the box straddles the
    # principal point.
    cam = Camera(CameraConfig(pitch_down_deg=0.0, mount_offset_m=(0.0, 0.0, 0.0)))
    pose = cam.pose(np.array([0.0, 0.0, 1.0]), np.eye(3))
    box, depth = cam._box3d_and_depth(person, pose)
    assert np.isclose(depth, person.position[0])
    assert np.array_equal(box, cam.box3d(person, pose))
    assert box[0] < 128 < box[0] + box[2] and box[1] < 72 < box[1] + box[3]
