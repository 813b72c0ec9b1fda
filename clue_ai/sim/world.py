"""The physical world: a pybullet client with a clothed table, lighting, and builders for scene objects.

Every body created here is registered with its material and size, so the sensors know what each
body sounds like when struck and the scenarios can query object states by name.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb
import pybullet_data

from clue_ai.sim.materials import MATERIALS, Material

TABLE_HALF = (0.55, 0.6)  # half extents (x, y) of the table top, metres; the top surface is z = 0
TABLE_THICKNESS = 0.04
FLOOR_Z = -0.72
GRAVITY = 9.81
PARKED = (0.0, 0.0, -20.0)  # where retired and not-yet-created bodies wait, out of every view

TABLECLOTHS = {
    "light-grey": (0.80, 0.80, 0.79),
    "white": (0.92, 0.91, 0.89),
    "teal": (0.22, 0.52, 0.53),
}
WOOD_COLOURS = [
    (0.85, 0.15, 0.12),
    (0.95, 0.75, 0.10),
    (0.15, 0.45, 0.80),
    (0.15, 0.62, 0.25),
    (0.93, 0.45, 0.10),
    (0.55, 0.25, 0.65),
]
CHICKPEA_COLOUR = (0.86, 0.73, 0.49)
CUP_RED = (0.78, 0.08, 0.07)
BOWL_COLOURS = [(0.93, 0.92, 0.88), (0.25, 0.40, 0.70), (0.45, 0.62, 0.42), (0.88, 0.80, 0.62)]
CARDBOARD = (0.72, 0.56, 0.38)
DISTRACTOR_URDFS = ["duck_vhacd.urdf", "lego/lego.urdf", "sphere_small.urdf", "cube_small.urdf"]


@dataclass
class BodyInfo:
    """What the sensors and scenarios need to know about a body."""

    name: str
    kind: str  # object | container | particle | distractor | robot | agent | static
    material: Material
    size: float  # characteristic size (largest extent), metres
    mass: float


class World:
    """One pybullet DIRECT client holding a randomised table scene.

    ``rng`` decides the tablecloth, lighting and camera jitter, so a scene is reproducible from its seed.
    """

    def __init__(self, rng: np.random.Generator, timestep: float = 1 / 240):
        self.rng = rng
        self.client = pb.connect(pb.DIRECT)
        self.timestep = timestep
        self.bodies: dict[int, BodyInfo] = {}
        self.names: dict[str, int] = {}
        self.beds: dict[int, tuple[np.ndarray, float, int]] = {}  # bed body -> local centres, radius, constraint
        self._textures = tempfile.TemporaryDirectory(prefix="clue-ai-tex-")
        self._texture_count = 0
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        pb.setGravity(0, 0, -GRAVITY, physicsClientId=self.client)
        # deterministic pair order: otherwise the broadphase order (and the result) depends on memory addresses
        pb.setPhysicsEngineParameter(
            fixedTimeStep=timestep, numSolverIterations=20, deterministicOverlappingPairs=1, physicsClientId=self.client
        )
        self.cloth_name = str(rng.choice(list(TABLECLOTHS)))
        cloth = np.clip(np.array(TABLECLOTHS[self.cloth_name]) + rng.normal(0, 0.025, 3), 0, 1)
        self.table = self._static_box(
            "table", (*TABLE_HALF, TABLE_THICKNESS / 2), (0, 0, -TABLE_THICKNESS / 2), (1, 1, 1, 1)
        )
        pb.changeVisualShape(self.table, -1, textureUniqueId=self._cloth_texture(cloth), physicsClientId=self.client)
        floor = np.array([0.36, 0.33, 0.30]) + rng.normal(0, 0.03, 3)
        self._static_box("floor", (3.0, 3.0, 0.05), (0, 0, FLOOR_Z - 0.05), (*np.clip(floor, 0, 1), 1.0))
        self.scene = {
            "tablecloth": self.cloth_name,
            "tablecloth_rgb": [round(float(c), 3) for c in cloth],
        }

    # ------------------------------------------------------------------ registry

    def register(self, body: int, info: BodyInfo) -> int:
        self.bodies[body] = info
        self.names[info.name] = body
        return body

    def remove(self, body: int) -> None:
        pb.removeBody(body, physicsClientId=self.client)
        del self.names[self.bodies.pop(body).name]

    def retire(self, body: int) -> None:
        """Take a body out of the scene without deleting it: no collisions, parked far below the floor.

        Frames are rendered after the physics has run (from per-frame pose snapshots), so a body that
        existed when an earlier frame was taken must still exist to be drawn there."""
        pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=self.client)
        pb.resetBasePositionAndOrientation(body, PARKED, (0, 0, 0, 1), physicsClientId=self.client)
        hold = pb.createConstraint(
            body, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], PARKED, physicsClientId=self.client
        )
        pb.changeConstraint(hold, maxForce=1e6, physicsClientId=self.client)
        del self.names[self.bodies.pop(body).name]

    def body(self, name: str) -> int:
        return self.names[name]

    def pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return np.array(pos), np.array(orn)

    def tilt_deg(self, body: int) -> float:
        """Angle between the body's up axis and the world's up axis."""
        _, orn = self.pose(body)
        up = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
        return float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
        self._textures.cleanup()

    # ------------------------------------------------------------------ textures

    def _texture(self, image: np.ndarray) -> int:
        path = Path(self._textures.name) / f"tex{self._texture_count}.png"
        self._texture_count += 1
        cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        return pb.loadTexture(str(path), physicsClientId=self.client)

    def _cloth_texture(self, rgb: np.ndarray) -> int:
        """A woven-cloth texture: the base colour with a fine thread pattern and faint folds."""
        size = 256
        yy, xx = np.mgrid[0:size, 0:size]
        weave = 0.02 * np.sin(xx * 1.9) * np.sin(yy * 1.9) + self.rng.normal(0, 0.006, (size, size))
        folds = 0.04 * np.sin(xx / 37.0 + self.rng.uniform(0, 6)) * np.sin(yy / 53.0 + self.rng.uniform(0, 6))
        image = np.clip(rgb[None, None, :] * (1 + weave + folds)[..., None], 0, 1)
        return self._texture((image * 255).astype(np.uint8))

    def print_texture(self, base: tuple[float, float, float]) -> int:
        """A printed cardboard box: brown board with coloured bands, a logo disc and text lines."""
        size = 128
        image = np.clip(np.array(base) + self.rng.normal(0, 0.02, (size, size, 3)), 0, 1)
        image = (image * 255).astype(np.uint8)
        ink = tuple(int(c) for c in self.rng.integers(0, 200, 3))
        top = int(self.rng.integers(10, 50))
        cv2.rectangle(image, (0, top), (size, top + int(self.rng.integers(12, 30))), ink, -1)
        centre = (int(self.rng.integers(30, 98)), int(self.rng.integers(60, 110)))
        cv2.circle(image, centre, int(self.rng.integers(8, 20)), tuple(255 - c for c in ink), -1)
        for row in range(3):
            y = 90 + 10 * row
            cv2.line(image, (12, y), (int(self.rng.integers(50, 116)), y), (40, 30, 25), 2)
        return self._texture(image)

    # ------------------------------------------------------------------ builders

    def _static_box(self, name: str, half: tuple[float, float, float], pos, rgba) -> int:
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.client)
        body = pb.createMultiBody(0, col, vis, basePosition=pos, physicsClientId=self.client)
        self._dynamics(body, MATERIALS["table"])
        return self.register(body, BodyInfo(name, "static", MATERIALS["table"], 2 * max(half), 0.0))

    def _dynamics(self, body: int, material: Material, link: int = -1) -> None:
        pb.changeDynamics(
            body,
            link,
            lateralFriction=material.friction,
            restitution=material.restitution,
            rollingFriction=0.0002,
            spinningFriction=0.0005,
            physicsClientId=self.client,
        )

    def add_box(
        self,
        name: str,
        half: tuple[float, float, float],
        xy: tuple[float, float],
        yaw: float,
        rgb: tuple[float, float, float],
        material: str,
        kind: str = "object",
        textured: bool = False,
        mass: float | None = None,
    ) -> int:
        """A solid box resting on the table (wooden cube, printed cardboard box, ...)."""
        mat = MATERIALS[material]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=(*rgb, 1), physicsClientId=self.client)
        mass = mass if mass is not None else mat.density * 8 * half[0] * half[1] * half[2]
        orn = pb.getQuaternionFromEuler((0, 0, yaw))
        body = pb.createMultiBody(mass, col, vis, (xy[0], xy[1], half[2] + 1e-4), orn, physicsClientId=self.client)
        self._dynamics(body, mat)
        if textured:  # the texture carries the colour; the vertex colour must then be white
            pb.changeVisualShape(
                body, -1, rgbaColor=(1, 1, 1, 1), textureUniqueId=self.print_texture(rgb), physicsClientId=self.client
            )
        return self.register(body, BodyInfo(name, kind, mat, 2 * max(half), mass))

    def add_cylinder(self, name, radius, height, xy, rgb, material, kind="object", mass=None) -> int:
        """A solid upright cylinder (bottle, can)."""
        mat = MATERIALS[material]
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=self.client)
        vis = pb.createVisualShape(
            pb.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=(*rgb, 1), physicsClientId=self.client
        )
        mass = mass if mass is not None else mat.density * math.pi * radius**2 * height
        body = pb.createMultiBody(mass, col, vis, (xy[0], xy[1], height / 2 + 1e-4), physicsClientId=self.client)
        self._dynamics(body, mat)
        return self.register(body, BodyInfo(name, kind, mat, max(2 * radius, height), mass))

    def add_vessel(
        self,
        name: str,
        inner_radius: float,
        height: float,
        wall: float,
        xy: tuple[float, float],
        rgb: tuple[float, float, float],
        material: str = "ceramic",
        segments: int = 14,
        mass: float | None = None,
    ) -> int:
        """An open round vessel (cup, bowl): a bottom disc and a ring of wall slabs, one rigid body."""
        mat = MATERIALS[material]
        r_mid = inner_radius + wall / 2
        half_tangent = r_mid * math.tan(math.pi / segments) + wall / 2
        types, halves, radii, lengths, positions, orientations = (
            [pb.GEOM_CYLINDER],
            [[0, 0, 0]],
            [r_mid + wall / 2],
            [wall],
            [[0, 0, wall / 2]],
            [[0, 0, 0, 1]],
        )
        for k in range(segments):
            angle = 2 * math.pi * k / segments
            types.append(pb.GEOM_BOX)
            halves.append([wall / 2, half_tangent, (height - wall) / 2])
            radii.append(0)
            lengths.append(0)
            # walls stand on the bottom disc, so only the disc touches the table (a handful of contacts)
            positions.append([r_mid * math.cos(angle), r_mid * math.sin(angle), (height + wall) / 2])
            orientations.append(list(pb.getQuaternionFromEuler((0, 0, angle))))
        body = self._compound(types, halves, radii, lengths, positions, orientations, rgb, mat, xy, mass, height)
        return self.register(
            body,
            BodyInfo(
                name,
                "container",
                mat,
                max(2 * (inner_radius + wall), height),
                pb.getDynamicsInfo(body, -1, physicsClientId=self.client)[0],
            ),
        )

    def add_open_box(self, name, inner_half: tuple[float, float], height, wall, xy, yaw, rgb, material="cardboard"):
        """An open-topped box container (a tray or a cardboard box with its flaps cut off)."""
        mat = MATERIALS[material]
        hx, hy = inner_half
        types = [pb.GEOM_BOX] * 5
        wall_half, wall_z = (height - wall) / 2, (height + wall) / 2  # walls stand on the bottom slab
        halves = [
            [hx + wall, hy + wall, wall / 2],
            [wall / 2, hy + wall, wall_half],
            [wall / 2, hy + wall, wall_half],
            [hx, wall / 2, wall_half],
            [hx, wall / 2, wall_half],
        ]
        positions = [
            [0, 0, wall / 2],
            [hx + wall / 2, 0, wall_z],
            [-hx - wall / 2, 0, wall_z],
            [0, hy + wall / 2, wall_z],
            [0, -hy - wall / 2, wall_z],
        ]
        body = self._compound(
            types, halves, [0] * 5, [0] * 5, positions, [[0, 0, 0, 1]] * 5, rgb, mat, xy, None, height, yaw=yaw
        )
        pb.changeVisualShape(
            body, -1, rgbaColor=(1, 1, 1, 1), textureUniqueId=self.print_texture(rgb), physicsClientId=self.client
        )
        mass = pb.getDynamicsInfo(body, -1, physicsClientId=self.client)[0]
        return self.register(body, BodyInfo(name, "container", mat, 2 * max(hx, hy, height / 2), mass))

    def _compound(self, types, halves, radii, lengths, positions, orientations, rgb, mat, xy, mass, height, yaw=0.0):
        col = compound_collision(self.client, types, halves, radii, lengths, positions, orientations)
        vis = pb.createVisualShapeArray(
            shapeTypes=types,
            halfExtents=halves,
            radii=radii,
            lengths=lengths,
            visualFramePositions=positions,
            visualFrameOrientations=orientations,
            physicsClientId=self.client,
        )
        if mass is None:
            volume = sum(
                8 * h[0] * h[1] * h[2] if t == pb.GEOM_BOX else math.pi * r**2 * ln
                for t, h, r, ln in zip(types, halves, radii, lengths, strict=True)
            )
            mass = mat.density * volume
        orn = pb.getQuaternionFromEuler((0, 0, yaw))
        body = pb.createMultiBody(mass, col, vis, (xy[0], xy[1], 1e-4), orn, physicsClientId=self.client)
        pb.changeVisualShape(body, -1, rgbaColor=(*rgb, 1), physicsClientId=self.client)
        self._dynamics(body, mat)
        return body

    def add_chickpeas(self, positions: np.ndarray, radius: float, prefix: str) -> list[int]:
        """Chickpeas as small spheres, created in one batch (much faster than one call per sphere)."""
        if len(positions) == 0:
            return []
        mat = MATERIALS["chickpea"]
        col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=self.client)
        shade = np.clip(np.array(CHICKPEA_COLOUR) + self.rng.normal(0, 0.02, 3), 0, 1)
        vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=radius, rgbaColor=(*shade, 1), physicsClientId=self.client)
        mass = mat.density * 4 / 3 * math.pi * radius**3
        ids = pb.createMultiBody(
            mass, col, vis, batchPositions=[list(map(float, p)) for p in positions], physicsClientId=self.client
        )
        ids = [ids] if isinstance(ids, int) else list(ids)
        for k, body in enumerate(ids):
            self._dynamics(body, mat)
            pb.changeDynamics(body, -1, rollingFriction=0.0005, physicsClientId=self.client)
            self.register(body, BodyInfo(f"{prefix}{k}", "particle", mat, 2 * radius, mass))
        return ids

    def add_chickpea_bed(
        self, vessel: int, points: np.ndarray, radius: float, part: str = "bed", rgba: tuple | None = None
    ) -> int:
        """Chickpeas at rest in a vessel, fused into one body riding on it: the packed lower layers of a
        bowl's pile, a cup's contents while the cup is carried upright (see :meth:`release_bed`), or poured
        grains once they have come to rest (see :meth:`fuse_resting`, which passes their colour as ``rgba``).

        Grains at rest relative to their vessel do not move, and fusing them removes hundreds of resting
        sphere-sphere contacts per step (measured: 6.6 → 0.7 ms per step for a full bowl). Beds do not collide
        with each other (each rides on its vessel; packed layers that touch would push apart)."""
        c = self.client
        centre, _ = self.pose(vessel)
        local = (points - centre).tolist()
        n = len(local)
        col = pb.createCollisionShapeArray(
            [pb.GEOM_SPHERE] * n, radii=[radius] * n, collisionFramePositions=local, physicsClientId=c
        )
        vis = pb.createVisualShapeArray(
            [pb.GEOM_SPHERE] * n, radii=[radius] * n, visualFramePositions=local, physicsClientId=c
        )
        mat = MATERIALS["chickpea"]
        mass = n * mat.density * 4 / 3 * math.pi * radius**3
        bed = pb.createMultiBody(mass, col, vis, centre.tolist(), physicsClientId=c)
        if rgba is None:
            rgba = (*np.clip(np.array(CHICKPEA_COLOUR) + self.rng.normal(0, 0.02, 3), 0, 1), 1)
        pb.changeVisualShape(bed, -1, rgbaColor=rgba, physicsClientId=c)
        self._dynamics(bed, mat)
        for other in [vessel, *self.beds]:
            pb.setCollisionFilterPair(bed, other, -1, -1, 0, physicsClientId=c)
        joint = pb.createConstraint(
            vessel, -1, bed, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c
        )
        self.beds[bed] = (np.asarray(local), radius, joint)
        return self.register(bed, BodyInfo(f"{self.bodies[vessel].name}-{part}", "bed", mat, 2 * radius, mass))

    def release_bed(self, bed: int, prefix: str) -> list[int]:
        """Turn a fused bed back into free chickpeas where its grains are, moving as the bed moved (a cup's
        contents are released when it starts to tilt, before anything can flow)."""
        local, radius, joint = self.beds.pop(bed)
        pos, orn = pb.getBasePositionAndOrientation(bed, physicsClientId=self.client)
        linear, angular = pb.getBaseVelocity(bed, physicsClientId=self.client)
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        offsets = local @ rot.T
        points = np.asarray(pos) + offsets
        pb.removeConstraint(joint, physicsClientId=self.client)
        self.retire(bed)
        grains = self.add_chickpeas(points, radius, prefix)
        for grain, offset in zip(grains, offsets, strict=True):
            velocity = np.asarray(linear) + np.cross(angular, offset)
            pb.resetBaseVelocity(grain, velocity.tolist(), angular, physicsClientId=self.client)
        return grains

    def fuse_resting(self, vessel: int, inside: Callable[[np.ndarray], bool], radius: float) -> int:
        """Fuse the free chickpeas that have come to rest inside ``vessel`` (``inside`` of their position, speed
        below 1 cm/s) into beds on it, one per colour, so that a poured pile stops costing its resting contacts
        every step; returns how many grains were fused. Grains still moving stay free."""
        groups: dict[tuple, list[int]] = {}
        for body, info in list(self.bodies.items()):
            if info.kind != "particle":
                continue
            pos, _ = self.pose(body)
            if inside(pos) and np.linalg.norm(pb.getBaseVelocity(body, physicsClientId=self.client)[0]) < 0.01:
                rgba = tuple(pb.getVisualShapeData(body, physicsClientId=self.client)[0][7])
                groups.setdefault(rgba, []).append(body)
        for k, (rgba, grains) in enumerate(groups.items()):
            points = np.array([self.pose(grain)[0] for grain in grains])
            for grain in grains:
                self.retire(grain)
            self.add_chickpea_bed(vessel, points, radius, f"settled{k}", rgba)
        return sum(len(grains) for grains in groups.values())

    def add_urdf(self, name: str, file: str, xy, yaw: float, scale: float, material: str, kind="distractor") -> int:
        """A mesh object from pybullet_data (duck, lego brick, ...), dropped just above the table."""
        orn = pb.getQuaternionFromEuler((0, 0, yaw))
        body = pb.loadURDF(file, (xy[0], xy[1], 0.0), orn, globalScaling=scale, physicsClientId=self.client)
        lo, hi = pb.getAABB(body, -1, physicsClientId=self.client)
        pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
        pb.resetBasePositionAndOrientation(
            body, (xy[0], xy[1], pos[2] - lo[2] + 1e-3), orn, physicsClientId=self.client
        )
        mat = MATERIALS[material]
        self._dynamics(body, mat)
        mass = pb.getDynamicsInfo(body, -1, physicsClientId=self.client)[0]
        return self.register(body, BodyInfo(name, kind, mat, float(max(np.subtract(hi, lo))), mass))


def hold_in_place(client: int, holder: int, target: int, max_force: float) -> int:
    """A fixed constraint that keeps ``target`` where it is relative to ``holder`` (a grasp); returns its id."""
    holder_pos, holder_orn = pb.getBasePositionAndOrientation(holder, physicsClientId=client)
    target_pos, target_orn = pb.getBasePositionAndOrientation(target, physicsClientId=client)
    inv_pos, inv_orn = pb.invertTransform(holder_pos, holder_orn)
    rel_pos, rel_orn = pb.multiplyTransforms(inv_pos, inv_orn, target_pos, target_orn)
    constraint = pb.createConstraint(
        holder, -1, target, -1, pb.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0],
        parentFrameOrientation=rel_orn, physicsClientId=client,
    )  # fmt: skip
    pb.changeConstraint(constraint, maxForce=max_force, physicsClientId=client)
    return constraint


def compound_collision(client: int, types, halves, radii, lengths, positions, orientations) -> int:
    """One collision shape made of boxes and cylinders (pybullet's parallel-list form); returns its id."""
    return pb.createCollisionShapeArray(
        shapeTypes=types,
        halfExtents=halves,
        radii=radii,
        lengths=lengths,
        collisionFramePositions=positions,
        collisionFrameOrientations=orientations,
        physicsClientId=client,
    )
