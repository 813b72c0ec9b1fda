"""The recorder: steps the physics and samples every sensor on its own clock.

- camera: at ``camera_hz`` the pose of every body is snapshotted; the frames are rendered from those
  snapshots only once the attempt has been judged and the recording's extent is known (:meth:`Recorder.render`),
  so a rejected attempt, and the part of the run after the recording stops, costs no rendering. Each frame
  also gives per-frame pixel counts of watched bodies, from the renderer's segmentation, so "the object left
  the view" is measured, not assumed;
- gripper: the exact openness and grip force at ``proprio_hz`` (the sensor model is applied afterwards);
- contacts, every ``contact_every`` physics steps: the impulse each free body received, measured as its
  change of momentum beyond what gravity explains. Reading velocities rather than the instantaneous contact
  list catches impacts that begin and end between two reads; the contact list then only names the partner.
  Sliding contacts with the table give friction power (scraping).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as pb

from clue_ai.sim.camera import HeadCamera
from clue_ai.sim.materials import Material
from clue_ai.sim.robot import Gripper, Hand
from clue_ai.sim.world import GRAVITY, PARKED, World

MIN_IMPACT_DV = 0.04  # m/s of unexplained velocity change that counts as an impact
STILL_M = 5e-4  # a scene whose bodies all moved less than this (m, and quaternion components) draws the same frame


@dataclass
class Impact:
    time: float
    material: Material  # of the struck body (kept here: bodies can be removed and their ids reused)
    size: float
    impulse: float  # N·s
    speed: float  # m/s, velocity change
    position: np.ndarray
    table: bool  # struck the (static) table, which then rings too


@dataclass
class Snapshot:
    """The scene at one camera instant: every body's base pose and the gripper's finger joints."""

    time: float
    poses: dict[int, tuple[tuple[float, ...], tuple[float, ...]]]
    fingers: tuple[float, float]


@dataclass
class Recording:
    """Everything the sensors saw during one run."""

    snapshots: list[Snapshot] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)  # rendered, exact (the camera model comes later)
    depth: list[np.ndarray] = field(default_factory=list)  # metres
    frame_times: list[float] = field(default_factory=list)
    visible: dict[str, list[int]] = field(default_factory=dict)
    final_visible: dict[str, int] = field(default_factory=dict)  # at the end of the run, before rendering
    proprio: list[tuple[float, float]] = field(default_factory=list)  # exact openness, force
    proprio_times: list[float] = field(default_factory=list)
    motor: list[tuple[float, float, float]] = field(default_factory=list)  # time, arm speed, finger speed
    impacts: list[Impact] = field(default_factory=list)
    scrape: list[tuple[float, float, np.ndarray]] = field(default_factory=list)  # time, friction power W, position
    probes: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    steps: int = 0


class Recorder:
    """Runs the world forward, driving every scripted hand and sampling every sensor."""

    def __init__(
        self,
        world: World,
        camera: HeadCamera,
        gripper: Gripper,
        rng: np.random.Generator,
        camera_hz: float,
        proprio_hz: float = 100.0,
        contact_every: int = 2,
        watch: dict[str, int] | None = None,
    ):
        self.world, self.camera, self.gripper, self.rng = world, camera, gripper, rng
        self.hands: list[Hand] = [gripper]
        self.camera_period = 1.0 / camera_hz
        self.proprio_period = 1.0 / proprio_hz
        self.contact_every = contact_every
        self.watch = dict(watch or {})
        self.rec = Recording(visible={name: [] for name in self.watch})
        self.step_index = 0
        self.triggers: list[tuple[float, Callable[[], object]]] = []  # scripted changes of the world, by time
        self._free: list[int] = []
        self._velocity = np.zeros((0, 3))
        self._track_bodies()
        self._next_frame = 0.0
        self._next_proprio = 0.0
        self._next_probe = 0.0

    def _track_bodies(self) -> None:
        """(Re)list the free bodies whose impacts are heard, keeping the velocities of those already known."""
        known = dict(zip(self._free, self._velocity, strict=True))
        self._free = [
            b for b, info in self.world.bodies.items() if info.mass > 0 and info.kind not in ("robot", "agent")
        ]
        self._masses = np.array([self.world.bodies[b].mass for b in self._free])
        self._velocity = np.array(
            [
                known[b] if b in known else pb.getBaseVelocity(b, physicsClientId=self.world.client)[0]
                for b in self._free
            ]
        ).reshape(-1, 3)

    @property
    def time(self) -> float:
        return self.step_index * self.world.timestep

    def run(self, until: float, probe: Callable[[], dict[str, Any]] | None = None, probe_hz: float = 20.0) -> None:
        """Simulate up to time ``until``, sampling sensors (and the scenario's ``probe`` of the true state)."""
        dt = self.world.timestep
        client = self.world.client
        while self.time < until - 1e-9:
            t = self.time
            if t >= self._next_frame - 1e-9:
                self._frame(t)
                self._next_frame += self.camera_period
            if t >= self._next_proprio - 1e-9:
                self._proprio(t, dt)
                self._next_proprio += self.proprio_period
            if probe is not None and t >= self._next_probe - 1e-9:
                self.rec.probes.append((t, probe()))
                self._next_probe += 1.0 / probe_hz
            while self.triggers and self.triggers[0][0] <= t:
                self.triggers.pop(0)[1]()
                self._track_bodies()
            for hand in self.hands:
                hand.tick(t, dt)
            pb.stepSimulation(physicsClientId=client)
            self.step_index += 1
            if self.step_index % self.contact_every == 0:
                self._contacts(self.time, dt * self.contact_every)
        self.rec.steps = self.step_index

    def _frame(self, t: float) -> None:
        client = self.world.client
        ids = [pb.getBodyUniqueId(i, physicsClientId=client) for i in range(pb.getNumBodies(physicsClientId=client))]
        poses = {b: pb.getBasePositionAndOrientation(b, physicsClientId=client) for b in ids}
        fingers = tuple(pb.getJointState(self.gripper.body, j, physicsClientId=client)[0] for j in (0, 1))
        self.rec.snapshots.append(Snapshot(t, poses, fingers))

    def visible_now(self) -> dict[str, int]:
        """Pixels of each watched body in a view of the scene as it is now (for judging before rendering)."""
        _, _, bodies = self.camera.capture()
        return {name: int(np.count_nonzero(bodies == body)) for name, body in self.watch.items()}

    def render(self, until: float) -> None:
        """Render the snapshots up to time ``until``; call once the physics is finished (it moves every body).

        Bodies created after a snapshot (free grains released from a bed) are parked out of view for it."""
        client = self.world.client
        ids = [pb.getBodyUniqueId(i, physicsClientId=client) for i in range(pb.getNumBodies(physicsClientId=client))]
        drawn: Snapshot | None = None
        for shot in self.rec.snapshots:
            if shot.time > until + 1e-9:
                break
            if drawn is None or not _same_scene(drawn, shot):
                for body in ids:
                    pos, orn = shot.poses.get(body, (PARKED, (0.0, 0.0, 0.0, 1.0)))
                    pb.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=client)
                for joint, q in enumerate(shot.fingers):
                    pb.resetJointState(self.gripper.body, joint, q, physicsClientId=client)
                rgb, depth, bodies = self.camera.capture()
                drawn = shot
            self.rec.frames.append(rgb)
            self.rec.depth.append(depth)
            self.rec.frame_times.append(shot.time)
            for name, body in self.watch.items():
                self.rec.visible[name].append(int(np.count_nonzero(bodies == body)))

    def _proprio(self, t: float, dt: float) -> None:
        self.rec.proprio.append(self.gripper.read())
        self.rec.proprio_times.append(t)
        self.rec.motor.append((t, self.gripper.speed, self.gripper.finger_velocity()))

    def _contacts(self, t: float, interval: float) -> None:
        client = self.world.client
        if not self._free:
            return
        velocity = np.array([pb.getBaseVelocity(b, physicsClientId=client)[0] for b in self._free])
        dv = velocity - self._velocity
        dv[:, 2] += GRAVITY * interval  # what free fall would have added is not an impact
        self._velocity = velocity
        excess = np.linalg.norm(dv, axis=1) - 1.5 * GRAVITY * interval  # resting support is not an impact
        table = self.world.table
        for k in np.flatnonzero(excess > MIN_IMPACT_DV):
            body = self._free[k]
            pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=client)
            touching = {c[2] for c in pb.getContactPoints(bodyA=body, physicsClientId=client)}
            near_table = pos[2] < self.world.bodies[body].size * 0.6 + 0.01
            jitter = self.rng.uniform(-interval, 0)
            info = self.world.bodies[body]
            self.rec.impacts.append(
                Impact(
                    t + jitter,
                    info.material,
                    info.size,
                    float(self._masses[k] * excess[k]),
                    float(excess[k]),
                    np.array(pos),
                    table in touching or (not touching and near_table),
                )
            )
        power = 0.0
        where = np.zeros(3)
        slip = np.linalg.norm(velocity[:, :2], axis=1)
        sliding = {
            b: (float(slip[k]), self.world.bodies[b].material.friction)
            for k in np.flatnonzero(slip > 0.01)
            if self.world.bodies[b := self._free[k]].kind != "particle"
        }
        if sliding:
            for c in pb.getContactPoints(bodyA=table, physicsClientId=client):
                if c[2] in sliding:
                    speed, friction = sliding[c[2]]
                    power += friction * c[9] * speed
                    where = np.array(c[6])
        if power > 0:
            self.rec.scrape.append((t, power, where))


def _same_scene(a: Snapshot, b: Snapshot) -> bool:
    """Whether two snapshots draw the same frame: nothing moved by more than half a millimetre (half a pixel at
    640×480, less than the camera model's head shake; resting vessels creep by about that much per second).
    A scene at rest, before the robot moves or after it is home, is then rendered once, not once per frame."""
    if a.poses.keys() != b.poses.keys() or not np.allclose(a.fingers, b.fingers, rtol=0, atol=STILL_M):
        return False
    before = np.array([[*pos, *orn] for pos, orn in a.poses.values()])
    after = np.array([[*pos, *orn] for pos, orn in b.poses.values()])
    return bool(np.max(np.abs(before - after)) < STILL_M)
