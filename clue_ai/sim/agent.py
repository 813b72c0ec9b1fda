"""The external agent: a person's hand and forearm that reaches into the scene and moves or takes an object.

It is a rigid body driven like the robot's gripper (a constraint along min-jerk waypoints) and takes
hold of an object with a fixed constraint, the way a hand closes around it. It collides with
everything on its way, so what it disturbs, it really disturbs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from clue_ai.sim.materials import MATERIALS
from clue_ai.sim.robot import Hand, Move, Pose, Step
from clue_ai.sim.world import BodyInfo, World, compound_collision, hold_in_place

SKIN_TONES = [(0.93, 0.76, 0.64), (0.80, 0.60, 0.45), (0.55, 0.38, 0.26), (0.36, 0.24, 0.17)]
SLEEVES = [(0.15, 0.2, 0.45), (0.3, 0.3, 0.32), (0.6, 0.1, 0.15), (0.2, 0.45, 0.3), (0.85, 0.85, 0.8)]
PALM_HALF_HEIGHT = 0.014


@dataclass
class Grab:
    """Close the hand around the named object (it must be within reach of the palm)."""

    target: int
    duration: float = 0.25
    label: str = "agent-grab"


@dataclass
class LetGo:
    duration: float = 0.25
    label: str = "agent-let-go"


class ExternalAgent(Hand):
    """A person's hand entering from ``side`` (the direction it comes from, a unit vector in the table plane)."""

    def __init__(self, world: World, rng: np.random.Generator, side: np.ndarray, start: np.ndarray):
        self.side = side / np.linalg.norm(side)
        self.yaw = float(np.arctan2(self.side[1], self.side[0]))
        body = _build_hand(world, SKIN_TONES[rng.integers(len(SKIN_TONES))], SLEEVES[rng.integers(len(SLEEVES))])
        self.rot = Rotation.from_euler("z", self.yaw)
        pb.resetBasePositionAndOrientation(
            body, start.tolist(), self.rot.as_quat().tolist(), physicsClientId=world.client
        )
        world.register(body, BodyInfo("agent", "agent", MATERIALS["skin"], 0.2, 1.0))
        super().__init__(world, body, Pose(start, self.rot), max_force=300.0)
        self.held: int | None = None
        self.hold_constraint: int | None = None
        self.grabs: list[dict] = []

    def at(self, pos: np.ndarray, duration: float, label: str = "agent-move") -> Move:
        return Move(Pose(np.asarray(pos, dtype=float), self.rot), duration, label)

    def _begin(self, action: Step, t: float) -> None:
        if isinstance(action, LetGo) and self.hold_constraint is not None:
            pb.removeConstraint(self.hold_constraint, physicsClientId=self.client)
            self.hold_constraint, self.held = None, None

    def _end(self, action: Step, t: float) -> None:
        if isinstance(action, Grab):
            hand, _ = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
            obj, _ = pb.getBasePositionAndOrientation(action.target, physicsClientId=self.client)
            distance = float(np.linalg.norm(np.subtract(hand, obj)))
            if distance > 0.15:
                self.grabs.append({"time": t, "held": False, "distance": distance})
                return
            self.hold_constraint = hold_in_place(self.client, self.body, action.target, max_force=150)
            self.held = action.target
            self.grabs.append({"time": t, "held": True, "distance": distance})


def _build_hand(world: World, skin: tuple, sleeve: tuple) -> int:
    """Palm, four fingers and a thumb (boxes) plus a sleeved forearm (cylinder) pointing back along +x."""
    c = world.client
    parts = [  # (type, half extents or (radius, length), position, rgb)
        (pb.GEOM_BOX, (0.045, 0.042, PALM_HALF_HEIGHT), (0.0, 0.0, 0.0), skin),
        *[(pb.GEOM_BOX, (0.035, 0.008, 0.009), (-0.078, y, -0.004), skin) for y in (-0.03, -0.01, 0.01, 0.03)],
        (pb.GEOM_BOX, (0.025, 0.01, 0.01), (-0.03, 0.055, -0.006), skin),
        (pb.GEOM_CYLINDER, (0.04, 0.30), (0.19, 0.0, 0.06), sleeve),
    ]
    types = [p[0] for p in parts]
    halves = [list(p[1]) if p[0] == pb.GEOM_BOX else [0, 0, 0] for p in parts]
    radii = [p[1][0] if p[0] == pb.GEOM_CYLINDER else 0 for p in parts]
    lengths = [p[1][1] if p[0] == pb.GEOM_CYLINDER else 0 for p in parts]
    tilt = pb.getQuaternionFromEuler((0, np.radians(70), 0))  # forearm rises away from the hand
    orientations = [list(tilt) if p[0] == pb.GEOM_CYLINDER else [0, 0, 0, 1] for p in parts]
    positions = [list(p[2]) for p in parts]
    col = compound_collision(c, types, halves, radii, lengths, positions, orientations)
    # one visual per part so skin and sleeve get their own colours: the extra ones ride on massless fixed links
    visuals = [
        pb.createVisualShape(
            t,
            halfExtents=h,
            radius=r,
            length=ln,
            rgbaColor=(*p[3], 1),
            visualFramePosition=pos,
            visualFrameOrientation=o,
            physicsClientId=c,
        )
        for t, h, r, ln, pos, o, p in zip(types, halves, radii, lengths, positions, orientations, parts, strict=True)
    ]
    n = len(visuals) - 1
    body = pb.createMultiBody(
        baseMass=1.0,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=visuals[0],
        linkMasses=[0.0] * n,
        linkCollisionShapeIndices=[-1] * n,
        linkVisualShapeIndices=visuals[1:],
        linkPositions=[[0, 0, 0]] * n,
        linkOrientations=[[0, 0, 0, 1]] * n,
        linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
        linkParentIndices=[0] * n,
        linkJointTypes=[pb.JOINT_FIXED] * n,
        linkJointAxis=[[0, 0, 1]] * n,
        physicsClientId=c,
    )
    pb.changeDynamics(body, -1, lateralFriction=0.9, physicsClientId=c)
    return body
