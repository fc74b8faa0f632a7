"""The PyBullet world: ground, static obstacles, people bodies and the drone's collision body.

PyBullet is used for what it is good at here: collision queries, ray casts and rendering. The
drone's dynamics are integrated in numpy-free Python (:mod:`jitgym.sim.quadrotor`) and its
PyBullet body is only posed for collision checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources

import numpy as np
import pybullet as pb

from jitgym.sim.bullet import direct_client
from jitgym.sim.ground import AnalyticGround, check_ground_mode
from jitgym.sim.people import Person
from jitgym.sim.quadrotor import QuadrotorParams

GROUND_TEXTURES = ("grass", "asphalt", "sand", "tiles")
# Where the drone's collision body waits between collision queries: far below the ground, so no
# ray or render ever meets it (rays starting just outside its bounding box were also measured to
# slow rayTestBatch down four-fold).
PARKED_POSITION = (0.0, 0.0, -100.0)


def asset_path(*parts: str) -> str:
    return str(resources.files("jitgym").joinpath("assets", *parts))


@dataclass(frozen=True)
class ObstacleSpec:
    """A static obstacle on the ground (world ENU, metres).

    ``kind``: ``box`` (size = (length, width, height)), ``pillar`` (size = (radius, height, 0)) or
    ``tree`` (size = (trunk radius, trunk height, canopy radius)).
    """

    kind: str
    x: float
    y: float
    size: tuple[float, float, float]
    yaw: float = 0.0
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)

    def __post_init__(self) -> None:
        if self.kind not in ("box", "pillar", "tree"):
            raise ValueError(f"obstacle kind must be box, pillar or tree, got {self.kind!r}")

    @property
    def footprint_radius(self) -> float:
        """Radius of a circle on the ground that contains the obstacle (m)."""
        if self.kind == "box":
            return 0.5 * math.hypot(self.size[0], self.size[1])
        if self.kind == "pillar":
            return self.size[0]
        return self.size[2]


class World:
    """Builds and poses the scene in one PyBullet client (DIRECT, no GUI)."""

    def __init__(self, params: QuadrotorParams) -> None:
        self.client = direct_client()
        self.params = params
        self._textures: dict[str, int] = {}
        self.ground_id = -1
        # Set by build(ground="analytic"): the ground the camera draws by ray casting.
        self.analytic_ground: AnalyticGround | None = None
        self.drone_id = -1
        self.obstacle_ids: list[int] = []
        self.people: list[Person] = []

    def close(self) -> None:
        try:
            self.client.disconnect()
        except pb.error:
            pass

    # ---- building ---------------------------------------------------------------------------
    def build(
        self,
        obstacles: tuple[ObstacleSpec, ...],
        people: list[Person],
        ground_texture: str = "grass",
        ground: str = "mesh",
    ) -> None:
        """Clear the client and create ground, obstacles, people and the drone body.

        ``ground``: ``"mesh"`` gives the ground a textured visual mesh that TinyRenderer draws;
        ``"analytic"`` gives it none and sets :attr:`analytic_ground`, which the camera draws
        by ray casting (:func:`jitgym.sensors.camera.draw_ground`). The collision plane is the same.
        """
        if ground_texture not in GROUND_TEXTURES:
            raise ValueError(
                f"ground_texture must be one of {GROUND_TEXTURES}, got {ground_texture!r}"
            )
        check_ground_mode(ground)
        c = self.client
        c.resetSimulation()
        self._textures = {}
        c.setGravity(0, 0, 0)  # the drone is integrated outside; nothing here is stepped
        col = c.createCollisionShape(pb.GEOM_PLANE)
        texture = asset_path("textures", f"ground_{ground_texture}.png")
        if ground == "mesh":
            vis = c.createVisualShape(pb.GEOM_MESH, fileName=asset_path("ground.obj"))
            self.ground_id = c.createMultiBody(0, col, vis, [0, 0, 0])
            tex = c.loadTexture(texture)
            c.changeVisualShape(self.ground_id, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1])
            self.analytic_ground = None
        else:
            # A body without a visual shape would be drawn from its collision shape (the plane);
            # a one-millimetre speck 50 m under the ground stands in, always behind the ground.
            vis = c.createVisualShape(
                pb.GEOM_SPHERE, radius=1e-3, visualFramePosition=[0, 0, -50], rgbaColor=[0, 0, 0, 1]
            )
            self.ground_id = c.createMultiBody(0, col, vis, [0, 0, 0])
            self.analytic_ground = AnalyticGround(texture, self.ground_id)
        self.obstacle_ids = [self._make_obstacle(o) for o in obstacles]
        self.people = people
        for person in people:
            person.body_id = self._make_person(person)
        self.pose_people()
        p = self.params
        dcol = c.createCollisionShape(
            pb.GEOM_CYLINDER, radius=p.collision_radius_m, height=2 * p.collision_half_height_m
        )
        # Mass > 0 so Bullet reports contacts against the static (mass 0) scene; never stepped.
        self.drone_id = c.createMultiBody(p.mass_kg, dcol, -1, list(PARKED_POSITION))

    def _make_obstacle(self, o: ObstacleSpec) -> int:
        c = self.client
        q = c.getQuaternionFromEuler([0, 0, o.yaw])
        if o.kind == "box":
            half = [o.size[0] / 2, o.size[1] / 2, o.size[2] / 2]
            col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
            vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=o.rgba)
            return c.createMultiBody(0, col, vis, [o.x, o.y, half[2]], q)
        if o.kind == "pillar":
            r, h = o.size[0], o.size[1]
            col = c.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h)
            vis = c.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=h, rgbaColor=o.rgba)
            return c.createMultiBody(0, col, vis, [o.x, o.y, h / 2], q)
        r, h, rc = o.size
        col = c.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h)
        vis = c.createVisualShape(
            pb.GEOM_CYLINDER, radius=r, length=h, rgbaColor=(0.4, 0.27, 0.15, 1)
        )
        ccol = c.createCollisionShape(pb.GEOM_SPHERE, radius=rc)
        cvis = c.createVisualShape(pb.GEOM_SPHERE, radius=rc, rgbaColor=o.rgba)
        return c.createMultiBody(
            0,
            col,
            vis,
            [o.x, o.y, h / 2],
            q,
            linkMasses=[0],
            linkCollisionShapeIndices=[ccol],
            linkVisualShapeIndices=[cvis],
            linkPositions=[[0, 0, h / 2 + 0.7 * rc]],
            linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0],
            linkJointTypes=[pb.JOINT_FIXED],
            linkJointAxis=[[0, 0, 1]],
        )

    def _make_person(self, person: Person) -> int:
        """Torso as base (origin at the pelvis), head fixed, legs and arms revolute about +y."""
        c = self.client
        ap = person.appearance
        th = ap.torso_half
        base_col = c.createCollisionShape(
            pb.GEOM_BOX, halfExtents=th, collisionFramePosition=[0, 0, th[2]]
        )
        base_vis = c.createVisualShape(
            pb.GEOM_BOX, halfExtents=th, rgbaColor=ap.shirt_rgba, visualFramePosition=[0, 0, th[2]]
        )
        head_r = ap.head_radius
        hz = ap.head_center_height - ap.hip_height
        # Link 0 is the head (fixed); links 1-4 the limbs of Appearance.limbs(), revolute about +y.
        shapes = [
            (
                pb.GEOM_SPHERE,
                {"radius": head_r},
                ap.skin_rgba,
                [0, 0, hz],
                [0, 0, 0],
                pb.JOINT_FIXED,
            )
        ]
        for pivot, half, rgba in ap.limbs():
            shapes.append(
                (
                    pb.GEOM_BOX,
                    {"halfExtents": half},
                    rgba,
                    pivot.tolist(),
                    [0, 0, -half[2]],
                    pb.JOINT_REVOLUTE,
                )
            )
        cols, viss, poss, types = [], [], [], []
        for geom, kw, rgba, pos, off, jt in shapes:
            cols.append(c.createCollisionShape(geom, collisionFramePosition=off, **kw))
            viss.append(c.createVisualShape(geom, rgbaColor=rgba, visualFramePosition=off, **kw))
            poss.append(pos)
            types.append(jt)
        n = len(shapes)
        return c.createMultiBody(
            0,
            base_col,
            base_vis,
            [0, 0, 0],
            [0, 0, 0, 1],
            linkMasses=[0] * n,
            linkCollisionShapeIndices=cols,
            linkVisualShapeIndices=viss,
            linkPositions=poss,
            linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=types,
            linkJointAxis=[[0, 1, 0]] * n,
        )

    # ---- posing -----------------------------------------------------------------------------
    def pose_people(self) -> None:
        """Move every person's PyBullet body to its current kinematic state."""
        c = self.client
        for person in self.people:
            pos = person.position
            h = person.heading
            c.resetBasePositionAndOrientation(
                person.body_id,
                [pos[0], pos[1], pos[2] + person.appearance.hip_height],
                [0.0, 0.0, math.sin(h / 2), math.cos(h / 2)],
            )
            for j, a in enumerate(person.joint_angles()):
                c.resetJointState(person.body_id, j + 1, a)

    def drone_contacts(self, position, quaternion) -> list[int]:
        """Bodies (other than the ground) the drone's collision body touches at this pose."""
        c = self.client
        c.resetBasePositionAndOrientation(self.drone_id, list(position), list(quaternion))
        c.performCollisionDetection()
        hits = set()
        for cp in c.getContactPoints(bodyA=self.drone_id):
            if cp[2] != self.ground_id and cp[8] <= 0.0:
                hits.add(cp[2])
        c.resetBasePositionAndOrientation(self.drone_id, list(PARKED_POSITION), [0, 0, 0, 1])
        return sorted(hits)

    def body_name(self, body_id: int) -> str:
        if body_id == self.ground_id:
            return "ground"
        if body_id in self.obstacle_ids:
            return "obstacle"
        for p in self.people:
            if p.body_id == body_id:
                return p.role
        return "unknown"


def obstacle_clearance(obstacles: tuple[ObstacleSpec, ...], points_xy: np.ndarray) -> np.ndarray:
    """(N,) smallest ground-plane distance (m) from each point (N, 2) to any obstacle footprint."""
    if not obstacles:
        return np.full(len(points_xy), np.inf)
    centers = np.array([[o.x, o.y] for o in obstacles])
    radii = np.array([o.footprint_radius for o in obstacles])
    d = np.linalg.norm(points_xy[:, None, :] - centers[None], axis=2) - radii[None]
    return d.min(axis=1)


class ObstacleDistance:
    """Exact Euclidean distance (m) from a 3-D point to the nearest obstacle's collision shapes,
    as :meth:`World._make_obstacle` builds them: a box (yawed), a pillar (a vertical cylinder on
    the ground), a tree (its trunk cylinder and the canopy sphere centred 0.7 canopy radii above
    the trunk's top). Negative inside a shape; ``inf`` with no obstacles."""

    def __init__(self, obstacles: tuple[ObstacleSpec, ...] | list[ObstacleSpec]) -> None:
        boxes = [o for o in obstacles if o.kind == "box"]
        cylinders = [(o.x, o.y, o.size[0], o.size[1]) for o in obstacles if o.kind != "box"]
        self._box_center = np.array([[o.x, o.y, o.size[2] / 2] for o in boxes]).reshape(-1, 3)
        self._box_half = np.array([[s / 2 for s in o.size] for o in boxes]).reshape(-1, 3)
        self._box_cos = np.cos([o.yaw for o in boxes])
        self._box_sin = np.sin([o.yaw for o in boxes])
        self._cyl = np.array(cylinders, dtype=float).reshape(-1, 4)  # x, y, radius, height
        self._sphere = np.array(
            [[o.x, o.y, o.size[1] + 0.7 * o.size[2], o.size[2]] for o in obstacles
             if o.kind == "tree"],
            dtype=float,
        ).reshape(-1, 4)  # fmt: skip

    def __call__(self, point: np.ndarray) -> float:
        px, py, pz = (float(v) for v in point[:3])
        best = math.inf
        if len(self._box_center):
            dx = px - self._box_center[:, 0]
            dy = py - self._box_center[:, 1]
            q = np.abs(
                np.stack(
                    [
                        self._box_cos * dx + self._box_sin * dy,
                        -self._box_sin * dx + self._box_cos * dy,
                        pz - self._box_center[:, 2],
                    ],
                    axis=1,
                )
            ) - self._box_half
            best = min(best, float(np.min(_box_sdf(q))))
        if len(self._cyl):
            c = self._cyl
            radial = np.hypot(px - c[:, 0], py - c[:, 1]) - c[:, 2]
            axial = np.abs(pz - c[:, 3] / 2) - c[:, 3] / 2
            best = min(best, float(np.min(_box_sdf(np.stack([radial, axial], axis=1)))))
        if len(self._sphere):
            s = self._sphere
            d = np.sqrt((px - s[:, 0]) ** 2 + (py - s[:, 1]) ** 2 + (pz - s[:, 2]) ** 2) - s[:, 3]
            best = min(best, float(np.min(d)))
        return best


def _box_sdf(q: np.ndarray) -> np.ndarray:
    """Signed distance of a box-like shape from its per-axis excess ``q`` (rows of |p| − half)."""
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return outside + np.minimum(q.max(axis=1), 0.0)
