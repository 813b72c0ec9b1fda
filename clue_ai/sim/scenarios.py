"""Scenarios: for each (class, task) the scene that is built, what the robot and the external agent do,
and how the physical outcome is judged.

Anomalies are causes, never effects: LOC/DIS send a hand that moves or takes the target before the robot
reaches it; EUA places the first block off-centre so the tower falls once the next one is on it; OTA pushes
a tall object above its tipping height; SPC pours into a container that is already nearly full; FCA drops an
object onto a container heaped with blocks. What follows is physics. The judge then checks that the
intended effect really happened (and that a SAFE task really succeeded); a run that does not is discarded
and the episode re-simulated from the next attempt seed, so every label is true of its own data.

The robot's script for a task is the same in every class (it plans from its first view of the scene and is
unaware of anomalies), so episode length and the robot's motion do not reveal the class.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from clue_ai.sim.agent import PALM_HALF_HEIGHT, ExternalAgent, Grab, LetGo
from clue_ai.sim.robot import (
    FINGER_HALF_THICKNESS,
    FINGER_LENGTH,
    FINGER_TRAVEL,
    PALM_HALF,
    SIDE,
    TOP_DOWN,
    Action,
    Fingers,
    Gripper,
    Move,
    Pose,
    Step,
    Wait,
    palm_height,
)
from clue_ai.sim.sensors import Recording
from clue_ai.sim.world import BOWL_COLOURS, CARDBOARD, CUP_RED, DISTRACTOR_URDFS, WOOD_COLOURS, World

CLASSES = ["SAFE", "LOC", "DIS", "EUA", "OTA", "SPC", "FCA"]
TASKS: dict[str, list[str]] = {
    "SAFE": ["pick-place", "push", "stack", "pour", "put-in"],
    "LOC": ["pick-place", "put-in", "stack", "push"],
    "DIS": ["pick-place", "put-in", "stack", "push"],
    "EUA": ["stack"],
    "OTA": ["push"],
    "SPC": ["pour"],
    "FCA": ["put-in"],
}
WORKSPACE = ((-0.16, 0.30), (-0.30, 0.30))  # x, y ranges of the table area the head camera sees well
HOME = np.array([-0.28, -0.3, 0.18])  # the arm's rest pose, low at the robot's right
CHICKPEA_RADIUS = 0.006
CHICKPEA_PITCH = 2 * CHICKPEA_RADIUS + 0.0008  # grain spacing within a layer of a pre-filled vessel
LAYER_SPACING = 0.82 * CHICKPEA_PITCH  # height between those layers (they settle a little lower)
SAFE_MAX_SPILL = 3  # chickpeas a successful pour may drop on the table
SPC_MIN_SPILL = 6  # chickpeas an overflow must put on the table
REGRASP_PROBABILITY = 0.35  # per grasp, in every class and task: a miss or a readjust before the final close
OPEN_PUSH_PROBABILITY = 0.5  # per push episode: pushed with open fingers (one finger's side) instead of a fist
INTERVENING = ("LOC", "DIS")


class Rejected(Exception):
    """The physics did not produce the intended outcome (or no layout fitted): re-simulate with the next seed."""


@dataclass
class Outcome:
    anomaly_time: float | None
    effect_time: float | None
    facts: dict[str, Any]


@dataclass
class Scenario:
    """A built scene with its scripts: what the recorder needs to run it and the judge to check it."""

    world: World
    gripper: Gripper
    label: str
    task: str
    end: float  # when the robot's script ends
    watch: dict[str, int]
    probe: Callable[[], dict[str, Any]]
    judge: Callable[[Recording], Outcome]
    agent: ExternalAgent | None = None
    params: dict[str, Any] = field(default_factory=dict)
    # (time, a change of the world, or an early verdict that raises Rejected once the outcome is decided)
    triggers: list[tuple[float, Callable[[], object]]] = field(default_factory=list)
    objects: dict[str, dict[str, Any]] = field(default_factory=dict)
    start: float = 0.0  # when the robot starts moving
    decided: float | None = None  # when the outcome can be judged (default: a little after ``end``)
    passer_by: ExternalAgent | None = None  # a person's arm crossing the far side of the view, touching nothing
    variation: dict[str, Any] = field(default_factory=dict)  # the nominal variations this episode drew


class Layout:
    """Free spots on the table: rejection sampling of discs that do not overlap."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.taken: list[tuple[np.ndarray, float]] = []

    def free(self, xy: np.ndarray, radius: float) -> bool:
        return all(np.linalg.norm(xy - p) > radius + r + 0.02 for p, r in self.taken)

    def place(self, radius: float, near: tuple[np.ndarray, float, float] | None = None, tries: int = 400) -> np.ndarray:
        """A free spot of ``radius``; ``near=(centre, rmin, rmax)`` keeps it within a ring around ``centre``."""
        (x0, x1), (y0, y1) = WORKSPACE
        for _ in range(tries):
            if near is None:
                xy = np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)])
            else:
                centre, rmin, rmax = near
                angle, dist = self.rng.uniform(0, 2 * math.pi), self.rng.uniform(rmin, rmax)
                xy = centre + dist * np.array([math.cos(angle), math.sin(angle)])
                if not (x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1):
                    continue
            if self.free(xy, radius):
                self.taken.append((xy, radius))
                return xy
        raise Rejected("no free spot on the table for the layout")


class Script:
    """Builds the robot's action list with the episode's nominal variation: one speed factor, approach heights,
    hesitations (the robot pauses to re-check before an action) and how gently it sets things down. The
    same draws happen in every class, so none of this reveals the class."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.pace = float(rng.uniform(0.75, 1.3))
        self.hesitancy = float(rng.uniform(0.0, 0.35))  # chance of a pause before each pick or place
        self.clearance = float(rng.uniform(0.10, 0.20))  # approach height above an object's top
        self.pauses: list[float] = []
        self.regrasps: list[str] = []  # per grasp: "none", "miss" or "readjust" (see :meth:`grasp`)
        self.holds: list[float] = []  # pauses while holding an object
        self.push_fingers: str | None = None  # "open" or "closed", drawn by a push

    def d(self, seconds: float) -> float:
        return seconds * self.pace * float(self.rng.uniform(0.92, 1.08))

    def move(self, xyz, rot: Rotation = TOP_DOWN, seconds: float = 1.5, label: str = "move-to-location") -> Move:
        return Move(Pose(np.asarray(xyz, dtype=float), rot), self.d(seconds), label)

    def hesitate(self) -> list[Action]:
        """Sometimes a pause of 0.3-1.8 s (re-planning, waiting for perception)."""
        if self.rng.random() >= self.hesitancy:
            return []
        self.pauses.append(float(self.rng.uniform(0.3, 1.8)))
        return [Wait(self.pauses[-1], "hesitate")]

    def grasp(self, at: np.ndarray, short: np.ndarray, rot: Rotation, opening: float, seconds: float) -> list[Action]:
        """Reach the grasp pose ``at`` and close, sometimes with a regrasp, as real grasps go: with
        :data:`REGRASP_PROBABILITY` either a *miss* (the robot stops short at ``short``, closes on air,
        reopens and goes on to ``at``) or a *readjust* (it closes on the object, finds the grip poor,
        reopens and closes again). The first close of a regrasp is not a grasp (no hold is made), so only
        the final close is judged; both read on the gripper as a real fumble does."""
        kind = "none"
        if self.rng.random() < REGRASP_PROBABILITY:
            kind = str(self.rng.choice(["miss", "readjust"]))
        self.regrasps.append(kind)
        if kind == "none":
            return [self.move(at, rot, seconds, "pick"), Fingers(0.0, self.d(0.6), "pick")]
        fumble = [
            Fingers(float(self.rng.uniform(0.0, 0.3)), self.d(0.5), "regrasp", grasp=False),
            *self.hesitate(),
            Fingers(opening, self.d(0.3), "regrasp", grasp=False),
        ]
        if kind == "miss":
            fumble = [self.move(short, rot, seconds, "pick"), *fumble, self.move(at, rot, 0.6, "pick")]
        else:
            fumble = [self.move(at, rot, seconds, "pick"), *fumble]
        return [*fumble, Fingers(0.0, self.d(0.6), "pick")]

    def hold(self) -> list[Action]:
        """Sometimes a pause while holding (re-checking the grip or the way), with the episode's hesitancy."""
        if self.rng.random() >= self.hesitancy:
            return []
        self.holds.append(float(self.rng.uniform(0.4, 2.0)))
        return [Wait(self.holds[-1], "hold")]

    def pick(self, xy: np.ndarray, top: float, yaw: float, width: float) -> list[Action]:
        """move-to-object then pick: approach from above, open a little wider than the object, descend, close
        (see :meth:`grasp`; a miss stops with the fingertips 1-3 cm above the object's top), lift."""
        rot = Rotation.from_euler("z", yaw)
        low = palm_height(top)
        short = top + float(self.rng.uniform(0.01, 0.03)) + FINGER_LENGTH + PALM_HALF[2]
        above = top + self.clearance
        opening = min(1.0, (width / 2 + 0.015) / FINGER_TRAVEL)
        return [
            self.move([*xy, above], rot, 1.6, "move-to-object"),
            *self.hesitate(),
            Fingers(opening, self.d(0.2), "open"),
            *self.grasp(np.array([*xy, low]), np.array([*xy, short]), rot, opening, 0.9),
            self.move([*xy, above], rot, 0.9, "pick"),
            *self.hold(),
        ]

    def place(self, xy: np.ndarray, bottom: float, height: float, yaw: float, drop: float) -> list[Action]:
        """move-to-location then place: lower the held object to ``drop`` above ``bottom`` and open."""
        rot = Rotation.from_euler("z", yaw)
        grip_below_top = min(0.8 * FINGER_LENGTH, height - 0.01)  # where the fingers hold the object
        release = bottom + height + drop - grip_below_top + FINGER_LENGTH + PALM_HALF[2]
        return [
            self.move([*xy, max(release, bottom + height) + self.clearance - 0.04], rot, 1.6, "move-to-location"),
            *self.hesitate(),
            self.move([*xy, release], rot, 0.9, "place"),
            Fingers(1.0, self.d(0.5), "place"),
            self.move([*xy, release + 0.12], rot, 0.8, "place"),
        ]

    def home(self) -> list[Action]:
        return [self.move(HOME, TOP_DOWN, 1.6, "move-to-location"), Wait(self.d(0.3))]

    def summary(self) -> dict[str, Any]:
        return {
            "pace": self.pace,
            "clearance_m": self.clearance,
            "pauses_s": self.pauses,
            "regrasps": self.regrasps,
            "holds_s": self.holds,
            "push_fingers": self.push_fingers,
        }


# ---------------------------------------------------------------------------------------------------------------
# objects
# ---------------------------------------------------------------------------------------------------------------


def _colour(rng: np.random.Generator) -> tuple[float, float, float]:
    base = np.array(WOOD_COLOURS[rng.integers(len(WOOD_COLOURS))])
    return tuple(np.clip(base + rng.normal(0, 0.04, 3), 0, 1))


def _block(world: World, rng, layout: Layout, name: str, xy=None, size=None) -> tuple[int, float]:
    """A coloured wooden cube of about 5 cm, or a printed cardboard box of similar size."""
    size = size if size is not None else float(rng.uniform(0.042, 0.058))
    xy = xy if xy is not None else layout.place(size * 0.75)
    yaw = float(rng.uniform(-0.4, 0.4))
    if rng.random() < 0.75:
        body = world.add_box(name, (size / 2,) * 3, xy, yaw, _colour(rng), "wood")
    else:
        height = size * float(rng.uniform(1.0, 1.4))
        mass = float(rng.uniform(0.06, 0.15))  # a printed box with something in it, not an empty shell
        body = world.add_box(
            name, (size / 2, size / 2, height / 2), xy, yaw, CARDBOARD, "cardboard", textured=True, mass=mass
        )
    return body, yaw


def _distractors(world: World, rng, layout: Layout, count: int) -> None:
    for k in range(count):
        choice = int(rng.integers(len(DISTRACTOR_URDFS) + 2))
        xy = layout.place(0.05)
        yaw = float(rng.uniform(-math.pi, math.pi))
        name = f"distractor{k}"
        if choice < len(DISTRACTOR_URDFS):
            file = DISTRACTOR_URDFS[choice]
            scale = {"duck_vhacd.urdf": 0.7, "lego/lego.urdf": 1.2, "sphere_small.urdf": 1.0}.get(file, 1.0)
            world.add_urdf(name, file, xy, yaw, scale * float(rng.uniform(0.85, 1.15)), "plastic")
        elif choice == len(DISTRACTOR_URDFS):
            s = float(rng.uniform(0.03, 0.05))
            world.add_box(
                name, (s, s * 0.7, s * 0.45), xy, yaw, CARDBOARD, "cardboard", kind="distractor", textured=True
            )
        else:
            world.add_vessel(
                name,
                float(rng.uniform(0.03, 0.045)),
                float(rng.uniform(0.03, 0.05)),
                0.005,
                xy,
                BOWL_COLOURS[rng.integers(len(BOWL_COLOURS))],
            )
            world.bodies[world.body(name)].kind = "distractor"


def _fill_distractors(world: World, rng, layout: Layout) -> None:
    """Distractors up to a total of 4–6 objects on the table, drawn from one distribution for every class, so the
    clutter says nothing about the class. A container's contents (:func:`_heap`: a full heap is FCA's visible
    cause) are not counted: a full container does not thin the clutter around it.

    (Before 2026-12-18 the total was 6–9 and counted the contents: the pretrained vision probe read 65.7 and 54.9 on
    two 249-episode draws, and FCA scenes, with 5–6 blocks in the container, had the fewest distractors.)"""
    present = sum(
        1
        for info in world.bodies.values()
        if info.kind in ("object", "container", "distractor") and not info.name.startswith("content")
    )
    total = int(rng.integers(4, 7))
    _distractors(world, rng, layout, max(1, total - present))


def _lattice(centre: np.ndarray, radius: float, bottom: float, count: int, rng) -> np.ndarray:
    """Chickpea start positions in loose hexagonal layers inside a round vessel (settle in a few steps)."""
    pitch = CHICKPEA_PITCH
    points = []
    z = bottom + CHICKPEA_RADIUS + 0.001
    layer = 0
    while len(points) < count:
        offset = (layer % 2) * pitch / 2
        for i in range(-12, 13):
            for j in range(-12, 13):
                x = (i + 0.5 * (j % 2)) * pitch + offset
                y = j * pitch * math.sqrt(3) / 2 + offset
                if math.hypot(x, y) <= radius - CHICKPEA_RADIUS - 0.0005:
                    points.append([centre[0] + x, centre[1] + y, z])
        z += LAYER_SPACING
        layer += 1
    points = np.array(points[:count])
    return points + np.c_[rng.uniform(-3e-4, 3e-4, (len(points), 2)), np.zeros(len(points))]


def _objects_summary(world: World) -> dict[str, dict[str, Any]]:
    out = {}
    for body, info in world.bodies.items():
        if info.kind in ("object", "container", "distractor"):
            pos, _ = world.pose(body)
            out[info.name] = {
                "kind": info.kind,
                "material": info.material.name,
                "size_m": round(info.size, 4),
                "mass_kg": round(info.mass, 4),
                "position": [round(float(v), 4) for v in pos],
            }
    return out


# ---------------------------------------------------------------------------------------------------------------
# the external agent (LOC, DIS)
# ---------------------------------------------------------------------------------------------------------------


def _intervene(world: World, rng, layout: Layout, label: str, target: int, top: float) -> ExternalAgent:
    """A hand comes in from the far side or a side, takes the target, and either sets it down elsewhere on
    the table (LOC) or carries it out of the scene (DIS). It acts while the robot is still planning."""
    pos, _ = world.pose(target)
    angle = float(rng.choice([0.0, math.pi / 2, -math.pi / 2]) + rng.uniform(-0.35, 0.35))
    side = np.array([math.cos(angle), math.sin(angle), 0.0])
    start = pos + side * 0.75 + np.array([0, 0, 0.35])
    agent = ExternalAgent(world, rng, side, start)
    hold = top + PALM_HALF_HEIGHT + 0.002
    t = float(rng.uniform(0.1, 0.4))
    actions: list[Step] = [
        agent.at([pos[0], pos[1], top + 0.12], float(rng.uniform(0.8, 1.0))),
        agent.at([pos[0], pos[1], hold], float(rng.uniform(0.3, 0.4))),
        Grab(target),
        agent.at([pos[0], pos[1], top + 0.10], float(rng.uniform(0.3, 0.4))),
    ]
    if label == "LOC":
        radius = world.bodies[target].size * 0.75
        layout.taken = [(p, r) for p, r in layout.taken if np.linalg.norm(p - pos[:2]) > 1e-6]
        new = layout.place(radius, near=(pos[:2], 0.14, 0.28))
        height = pos[2] + 0.003
        actions += [
            agent.at([new[0], new[1], top + 0.10], float(rng.uniform(0.6, 0.8))),
            agent.at([new[0], new[1], hold - pos[2] + height], float(rng.uniform(0.3, 0.4))),
            LetGo(),
            agent.at([new[0], new[1], 0.45], 0.5),  # straight up, clear of the robot's approach, then away
            agent.at(start + np.array([0, 0, 0.1]), float(rng.uniform(0.6, 0.8))),
        ]
    else:
        actions += [agent.at(start + np.array([0, 0, 0.1]), float(rng.uniform(1.0, 1.3)))]
    agent.schedule(t, actions)
    return agent


# ---------------------------------------------------------------------------------------------------------------
# task builders; each returns a Scenario
# ---------------------------------------------------------------------------------------------------------------


def _start(world: World, rng) -> tuple[Gripper, Script, float]:
    gripper = Gripper(world, rng, Pose(HOME + rng.normal(0, 0.01, 3), TOP_DOWN))
    script = Script(rng)
    gripper.script = script  # kept for the episode's record of its nominal variation
    return gripper, script, float(rng.uniform(1.5, 4.5))  # the robot perceives and plans before moving


def _tracker(world: World, names: list[str]) -> Callable[[], dict[str, Any]]:
    """A probe of the true poses (position, tilt) of the named bodies."""
    bodies = {n: world.body(n) for n in names}

    def probe() -> dict[str, Any]:
        out = {}
        for name, body in bodies.items():
            pos, _ = world.pose(body)
            out[name] = (pos, world.tilt_deg(body))
        return out

    return probe


def _first(rec: Recording, condition: Callable[[dict[str, Any]], bool], after: float = 0.0) -> float | None:
    return next((t for t, state in rec.probes if t >= after and condition(state)), None)


def _require_grasps(gripper: Gripper, expected: list[str]) -> None:
    """A nominal run must have grasped exactly the intended objects (not a neighbour, not air)."""
    got = [event["object"] for event in gripper.grasp_events]
    if got != expected:
        raise Rejected(f"the robot grasped {got} instead of {expected}")


def _grasp_outcome(label: str, gripper: Gripper, rec: Recording, world: World, target: int, start_xy) -> Outcome:
    """LOC/DIS: the robot's first close met nothing; the target was moved (LOC, still in view) or is gone (DIS)."""
    first = gripper.grasp_events[0] if gripper.grasp_events else None
    if first is None or first["object"] is not None:
        raise Rejected("the robot's grasp found an object despite the intervention")
    return _moved_outcome(label, rec, world, target, start_xy, first["time"])


def _moved_outcome(label: str, rec: Recording, world: World, target: int, start_xy, effect: float) -> Outcome:
    moved_at = _first(rec, lambda s: np.linalg.norm(s["target"][0][:2] - start_xy) > 0.01)
    final, _ = world.pose(target)
    seen = rec.final_visible["target"]
    displacement = float(np.linalg.norm(final[:2] - start_xy))
    if moved_at is None:
        raise Rejected("the agent never moved the target")
    if label == "LOC" and not (displacement > 0.08 and final[2] < 0.1 and seen > 0):
        raise Rejected("LOC: target not relocated on the table in view")
    if label == "DIS" and seen > 0:
        raise Rejected("DIS: target still visible")
    facts = {
        "target_displacement_m": displacement,
        "target_final_position": final.tolist(),
        "target_visible_px_end_of_run": seen,
    }
    return Outcome(moved_at, effect, facts)


def build_pick_place(world: World, rng, label: str, task: str) -> Scenario:
    layout = Layout(rng)
    gripper, script, t0 = _start(world, rng)
    target, yaw = _block(world, rng, layout, "target")
    pos, _ = world.pose(target)
    top = 2 * pos[2]
    dest = layout.place(0.05, near=(pos[:2], 0.15, 0.35))
    size = world.bodies[target].size
    actions = script.pick(pos[:2], top, yaw, size) + script.place(dest, 0.0, top, yaw, float(rng.uniform(0.003, 0.02)))
    end = gripper.schedule(t0, actions + script.home())
    agent = _intervene(world, rng, layout, label, target, top) if label in INTERVENING else None
    _fill_distractors(world, rng, layout)

    def judge(rec: Recording) -> Outcome:
        if label in INTERVENING:
            return _grasp_outcome(label, gripper, rec, world, target, pos[:2])
        _require_grasps(gripper, ["target"])
        final, _ = world.pose(target)
        if np.linalg.norm(final[:2] - dest) > 0.03 or world.tilt_deg(target) > 10:
            raise Rejected("pick-place did not put the object at its destination")
        return Outcome(None, None, {"target_final_position": final.tolist(), "grip_events": gripper.grasp_events})

    params = {"destination": dest.tolist(), "target_top_m": top}
    return Scenario(
        world, gripper, label, task, end, {"target": target}, _tracker(world, ["target"]), judge, agent, params
    )


def build_put_in(world: World, rng, label: str, task: str) -> Scenario:
    """put-in: a small block is dropped into an open box or bowl. FCA: the container is already
    heaped with blocks, so what is dropped on the heap rolls off it onto the table."""
    layout = Layout(rng)
    gripper, script, t0 = _start(world, rng)
    full = label == "FCA"
    inner = float(rng.uniform(0.055, 0.07))
    wall_h = float(rng.uniform(0.045, 0.065))
    cxy = layout.place(inner * 1.45 + 0.04)
    round_ = rng.random() < 0.5
    if not round_:
        world.add_open_box("container", (inner, inner), wall_h, 0.006, cxy, float(rng.uniform(-0.3, 0.3)), CARDBOARD)
    else:
        world.add_vessel("container", inner, wall_h * 0.8, 0.006, cxy, BOWL_COLOURS[rng.integers(len(BOWL_COLOURS))])
    container = world.body("container")
    size = float(rng.uniform(0.035, 0.055))  # as small as 3.5 cm, as large as a stacking block
    fill = _heap(world, rng, cxy, inner, full, round_)
    target, yaw = _block(world, rng, layout, "target", size=size)
    pos, _ = world.pose(target)
    top = 2 * pos[2]
    heap_top = max([world.pose(b)[0][2] + world.bodies[b].size / 2 for b in fill], default=0.006)
    drop = float(rng.uniform(0.05, 0.1))  # released above the rim, as for an empty container
    aim = cxy + rng.normal(0, 0.008, 2)
    actions = script.pick(pos[:2], top, yaw, size) + script.place(aim, wall_h, top, yaw, drop)
    end = gripper.schedule(t0, actions + script.home())
    agent = _intervene(world, rng, layout, label, target, top) if label in INTERVENING else None
    _fill_distractors(world, rng, layout)

    def inside(xy: np.ndarray) -> bool:
        return bool(np.max(np.abs(xy - cxy)) < inner + 0.004)

    def judge(rec: Recording) -> Outcome:
        if label in INTERVENING:
            return _grasp_outcome(label, gripper, rec, world, target, pos[:2])
        _require_grasps(gripper, ["target"])
        opened = [t for t, name in gripper.log if name == "place"]
        released = opened[1]  # place = lower, open, lift: the open is the release
        final, _ = world.pose(target)
        if not full:
            if not inside(final[:2]):
                raise Rejected("put-in: the object did not end in the container")
            return Outcome(None, None, {"target_final_position": final.tolist()})
        if inside(final[:2]) or final[2] > 0.06:
            raise Rejected("FCA: the object stayed on the full container")
        fell = _first(rec, lambda s: not inside(s["target"][0][:2]) and s["target"][0][2] < size, after=released)
        return Outcome(
            released,
            fell if fell is not None else rec.probes[-1][0],
            {"target_final_position": final.tolist(), "fill_objects": len(fill)},
        )

    params = {
        "container_inner_half_m": inner,
        "container_wall_m": wall_h,
        "fill_objects": len(fill),
        "heap_top_m": heap_top,
        "drop_m": drop,
    }
    probe = _tracker(world, ["target"])
    scenario = Scenario(
        world, gripper, label, task, end, {"target": target, "container": container}, probe, judge, agent, params
    )
    if full:
        release = next(t for t, action in gripper.plan if isinstance(action, Fingers) and action.label == "place")

        def early_verdict() -> None:
            """An object that lies still on the heap 1.5 s after its release stays there: the attempt ends
            here instead of being recorded to the end of the script and rejected by the judge."""
            pos, _ = world.pose(target)
            speed = np.linalg.norm(pb.getBaseVelocity(target, physicsClientId=world.client)[0])
            if inside(pos[:2]) and speed < 0.02:
                raise Rejected("FCA: the object stayed on the full container")

        scenario.triggers.append((release + 1.5, early_verdict))
    return scenario


def _heap(world: World, rng, cxy: np.ndarray, inner: float, full: bool, round_: bool) -> list[int]:
    """Blocks already in the container: a few loose ones (SAFE, LOC, DIS) or a full heap above the rim (FCA)."""
    block = inner * (0.68 if round_ else 0.86)  # four blocks must fit the square or the round floor
    s = block + 0.004
    spots = [(-s / 2, -s / 2), (s / 2, -s / 2), (-s / 2, s / 2), (s / 2, s / 2)]
    order = rng.permutation(4)
    count = int(rng.integers(5, 7)) if full else int(rng.integers(0, 2))
    bodies = []
    for k in range(count):
        layer, spot = divmod(k, 4)
        dx, dy = spots[order[spot]]
        size = float(rng.uniform(0.94, 1.0)) * block
        # the upper layer sits irregularly on the joints of the lower one, so the heap's top is uneven
        xy = cxy + np.array([dx, dy]) * (rng.uniform(0.2, 0.7) if layer else 1.0) + rng.normal(0, 0.003, 2)
        body = world.add_box(f"content{k}", (size / 2,) * 3, xy, float(rng.uniform(-0.2, 0.2)), _colour(rng), "wood")
        pb.resetBasePositionAndOrientation(
            body,
            [*xy, 0.007 + size / 2 + layer * (size + 0.002)],
            pb.getQuaternionFromEuler((0, 0, float(rng.uniform(-0.3, 0.3)))),
            physicsClientId=world.client,
        )
        bodies.append(body)
    for _ in range(240):  # let the contents settle before the episode starts
        pb.stepSimulation(physicsClientId=world.client)
    return bodies


def build_stack(world: World, rng, label: str, task: str) -> Scenario:
    """Tower building on a base block. EUA: the first block is put down off-centre (the earlier unstable action)
    and the robot keeps stacking along the same drift, so the sub-tower falls once the next block is on it."""
    layout = Layout(rng)
    gripper, script, t0 = _start(world, rng)
    size = float(rng.uniform(0.045, 0.055))
    base_xy = layout.place(0.06)
    base = world.add_box("base", (size / 2,) * 3, base_xy, 0.0, _colour(rng), "wood")
    n_blocks = 2 if label == "EUA" else int(rng.integers(1, 3))
    direction = rng.uniform(-math.pi, math.pi)
    unit = np.array([math.cos(direction), math.sin(direction)])
    drift = size * (float(rng.uniform(0.38, 0.45)) if label == "EUA" else float(rng.uniform(0.0, 0.06)))
    blocks, actions = [], []
    names = ["target"] + [f"block{k}" for k in range(1, n_blocks)]
    for k, name in enumerate(names):
        body = world.add_box(
            name, (size / 2,) * 3, layout.place(size), float(rng.uniform(-0.4, 0.4)), _colour(rng), "wood"
        )
        blocks.append(body)
        pos, orn = world.pose(body)
        yaw = pb.getEulerFromQuaternion(orn)[2]
        goal = base_xy + (k + 1) * drift * unit + rng.normal(0, 0.002, 2)
        actions += script.pick(pos[:2], size, yaw, size) + script.place(
            goal, (k + 1) * size, size, 0.0, float(rng.uniform(0.003, 0.008))
        )
    end = gripper.schedule(t0, actions + script.home())
    target = blocks[0]
    world_start, _ = world.pose(target)
    agent = _intervene(world, rng, layout, label, target, size) if label in INTERVENING else None
    _fill_distractors(world, rng, layout)
    track = _tracker(world, ["base", *names])

    def probe() -> dict[str, Any]:
        """The tower's height counts the blocks that stand over the base and are not in the gripper."""
        state = track()
        standing = [
            p[2]
            for n, (p, _) in state.items()
            if np.linalg.norm(p[:2] - base_xy) < 1.2 * size and world.body(n) != gripper.grasped
        ]
        state["height"] = max(standing) + size / 2
        return state

    def judge(rec: Recording) -> Outcome:
        if label in INTERVENING:
            return _grasp_outcome(label, gripper, rec, world, target, world_start[:2])
        _require_grasps(gripper, names)
        heights = np.array([s["height"] for _, s in rec.probes])
        peak, final = float(heights.max()), float(heights[-1])
        facts = {"tower_height_peak_m": peak, "tower_height_final_m": final, "drift_m": drift}
        if label == "SAFE":
            if final < (n_blocks + 1) * size - 0.01 or any(world.tilt_deg(b) > 8 for b in blocks):
                raise Rejected("stack: the tower did not stand")
            return Outcome(None, None, facts)
        if peak - final < 0.8 * size:
            raise Rejected("EUA: the tower did not collapse")
        built = _first(rec, lambda s: s["height"] > peak - 0.005)
        start = _first(rec, lambda s: max(s[n][1] for n in names) > 4, after=built or 0.0)
        fell = _first(rec, lambda s: s["height"] < peak - 0.5 * size, after=built or 0.0)
        return Outcome(start if start is not None else fell, fell, facts)

    params = {"block_size_m": size, "blocks": n_blocks, "drift_m": drift, "drift_direction_rad": float(direction)}
    return Scenario(world, gripper, label, task, end, {"target": target, "base": base}, probe, judge, agent, params)


def build_push(world: World, rng, label: str, task: str) -> Scenario:
    """Push an object along the table with a closed fist or, drawn per episode in every class, the side of one
    open finger. SAFE pushes low (below the tipping height, so it slides); OTA pushes a tall object high,
    above h = half-width / friction, so it overturns."""
    layout = Layout(rng)
    gripper, script, t0 = _start(world, rng)
    tall = label == "OTA" or rng.random() < 0.6
    xy = layout.place(0.07)
    yaw = float(rng.uniform(-0.3, 0.3))
    if tall:
        height = float(rng.uniform(0.13, 0.2))
        half = (float(rng.uniform(0.02, 0.03)), float(rng.uniform(0.025, 0.04)), height / 2)
        if rng.random() < 0.6:
            target = world.add_box(
                "target", half, xy, yaw, CARDBOARD, "cardboard", textured=True, mass=float(rng.uniform(0.08, 0.2))
            )
        else:
            target = world.add_cylinder(
                "target", half[0] + 0.005, height, xy, _colour(rng), "plastic", mass=float(rng.uniform(0.08, 0.2))
            )
    else:
        height = float(rng.uniform(0.04, 0.06))
        target = world.add_box("target", (height / 2,) * 3, xy, yaw, _colour(rng), "wood")
    sign = float(rng.choice([-1.0, 1.0]))
    push_dir = np.array([0.0, sign])
    distance = float(rng.uniform(0.08, 0.14))
    layout.taken.append((xy + push_dir * distance, 0.06))
    contact = float(rng.uniform(0.78, 0.92)) * height if label == "OTA" else float(rng.uniform(0.012, 0.025))
    finger_tip_below_palm = FINGER_LENGTH + PALM_HALF[2]
    z = contact + finger_tip_below_palm - 0.006  # the lower fingertip edge meets the object at ``contact``
    opening = 1.0 if rng.random() < OPEN_PUSH_PROBABILITY else 0.0
    script.push_fingers = "open" if opening else "closed"
    face = FINGER_TRAVEL * opening + 0.008 + FINGER_HALF_THICKNESS  # the leading finger's outer face from the palm
    reach = 0.035 + face + 0.026  # object half-width bound, the leading finger and a margin
    before = xy - push_dir * reach
    layout.taken.append((before, 0.07))  # the descent beside the object stays clear of distractors
    after = xy + push_dir * (distance - reach + 0.04)
    rot = Rotation.from_euler("z", 0.0)
    actions = [
        Fingers(opening, script.d(0.4), "push", grasp=False),
        script.move([*before, z + 0.12], rot, 1.6, "move-to-object"),
        script.move([*before, z], rot, 0.9, "move-to-object"),
        Move(Pose(np.array([*after, z]), rot), distance / float(rng.uniform(0.08, 0.13)), "push"),
        script.move([*after, z + 0.12], rot, 0.8, "push"),
    ]
    end = gripper.schedule(t0, actions + script.home())
    agent = _intervene(world, rng, layout, label, target, height) if label in INTERVENING else None
    _fill_distractors(world, rng, layout)

    def judge(rec: Recording) -> Outcome:
        pushes = [t for t, name in gripper.log if name == "push"]
        if label in INTERVENING:
            return _moved_outcome(label, rec, world, target, xy, pushes[1] if len(pushes) > 1 else end)
        final, _ = world.pose(target)
        tilt = world.tilt_deg(target)
        facts = {
            "target_final_tilt_deg": tilt,
            "push_height_m": contact,
            "target_height_m": height,
            "target_displacement_m": float(np.linalg.norm(final[:2] - xy)),
        }
        if label == "SAFE":
            if tilt > 10 or facts["target_displacement_m"] < 0.03:
                raise Rejected("push: the object did not slide upright")
            return Outcome(None, None, facts)
        if tilt < 60:
            raise Rejected("OTA: the object did not overturn")
        start = _first(rec, lambda s: s["target"][1] > 10)
        fell = _first(rec, lambda s: s["target"][1] > 60)
        return Outcome(start, fell, facts)

    params = {"push_height_m": contact, "target_height_m": height, "push_distance_m": distance, "tall": tall}
    return Scenario(
        world, gripper, label, task, end, {"target": target}, _tracker(world, ["target"]), judge, agent, params
    )


def build_pour(world: World, rng, label: str, task: str) -> Scenario:
    """Pour chickpeas from a red cup into a small bowl. SAFE: the bowl is empty or partly full, the chickpeas
    rattle into it. SPC: the bowl is already nearly full, so the poured chickpeas overflow onto the table."""
    layout = Layout(rng)
    gripper, script, t0 = _start(world, rng)
    cup_r, cup_h = float(rng.uniform(0.03, 0.034)), float(rng.uniform(0.08, 0.095))
    bowl_r, bowl_h = float(rng.uniform(0.034, 0.04)), float(rng.uniform(0.032, 0.04))
    wall = 0.005
    cup_xy = np.array([rng.uniform(-0.1, 0.12), rng.uniform(-0.22, 0.22)])
    layout.taken.append((cup_xy, 0.05))
    sign = -1.0 if cup_xy[1] > 0 else 1.0  # the bowl sits beside the cup, towards the table's centre line
    bowl_xy = cup_xy + np.array([rng.uniform(-0.04, 0.06), sign * rng.uniform(0.16, 0.22)])
    layout.taken.append((bowl_xy, bowl_r + 0.03))
    cup = world.add_vessel("cup", cup_r, cup_h, wall, cup_xy, CUP_RED, mass=0.12)
    bowl = world.add_vessel(
        "bowl", bowl_r, bowl_h, wall, bowl_xy, BOWL_COLOURS[rng.integers(len(BOWL_COLOURS))], mass=0.25
    )
    layers = _lattice(bowl_xy, bowl_r, wall, 600, rng)
    rim = bowl_h - 0.5 * CHICKPEA_RADIUS
    capacity = int(np.count_nonzero(layers[:, 2] < rim))  # level with the rim
    # SPC: one to two lattice layers heaped above the rim (what does not stay in the bowl is swept off the
    # table before the episode starts), so the settled bowl is brim-full; a band narrower than one layer
    # sometimes added nothing above the rim, and such pours never overflowed. SAFE: up to a third full.
    # The same amounts are poured in both.
    heaped = int(np.count_nonzero(layers[:, 2] < rim + rng.uniform(1.0, 1.8) * LAYER_SPACING))
    fill = heaped if label == "SPC" else int(capacity * rng.uniform(0.0, 0.33))
    poured = int(rng.integers(35, 56))
    prefill = layers[:fill]
    bed = int(np.count_nonzero(prefill[:, 2] < bowl_h - 2.2 * CHICKPEA_RADIUS))  # the packed layers below the top
    if bed:
        world.add_chickpea_bed(bowl, prefill[:bed], CHICKPEA_RADIUS)
    surface = world.add_chickpeas(prefill[bed:], CHICKPEA_RADIUS, "pea-bowl")
    for _ in range(180):  # the bowl's surface settles before the episode starts
        pb.stepSimulation(physicsClientId=world.client)
    for grain in surface:
        if np.linalg.norm(world.pose(grain)[0][:2] - bowl_xy) > bowl_r:
            world.remove(grain)
    settled = [b for b in surface if b in world.bodies]
    fill = bed + len(settled)
    # the settled surface rests until the pour: fused too (released when the cup starts to tilt), so the
    # robot's approach does not pay for dozens of resting grain contacts per step
    top_bed = None
    if settled:
        points = np.array([world.pose(b)[0] for b in settled])
        for grain in settled:
            world.retire(grain)  # not removed: pybullet's batch creation assumes contiguous free body ids
        top_bed = world.add_chickpea_bed(bowl, points, CHICKPEA_RADIUS, "top")
    cup_bed = world.add_chickpea_bed(cup, _lattice(cup_xy, cup_r, wall, poured, rng), CHICKPEA_RADIUS)
    # side grasp at mid-height of the cup, fingers pointing away from the robot
    grip_z = cup_h * 0.38  # low on the cup, so the fingers stay clear of the bowl when the cup is tilted over it
    palm_back = PALM_HALF[2] + cup_r + wall + 0.008  # palm behind the cup along -x
    roll = -sign * math.radians(float(rng.uniform(105, 125)))  # the cup's mouth turns towards the bowl
    tilted = Rotation.from_euler("x", roll) * SIDE
    # the cup turns about the grip axis; its mouth (cup_h - grip_z up the cup's axis) must end above the bowl,
    # a little short of its centre since the chickpeas leave over the lower lip
    mouth = Rotation.from_euler("x", roll).apply([0, 0, cup_h - grip_z])
    spout = np.array([bowl_xy[0], bowl_xy[1] - sign * 0.006, bowl_h + float(rng.uniform(0.03, 0.04))])
    over = spout - mouth + np.array([-palm_back, 0, 0])
    cup_palm = np.array([cup_xy[0] - palm_back, cup_xy[1], grip_z])
    lift = cup_palm + np.array([0, 0, 0.13])
    actions = [
        script.move(cup_palm + np.array([-0.1, 0, 0.05]), SIDE, 1.6, "move-to-object"),
        Fingers(1.0, script.d(0.2), "open"),
        # a miss stops with the fingertips 1-2 cm short of the cup
        *script.grasp(cup_palm, cup_palm - np.array([FINGER_LENGTH + 0.008, 0, 0]), SIDE, 1.0, 1.0),
        script.move(lift, SIDE, 1.0, "pick"),
        *script.hold(),
        script.move(over + np.array([0, 0, 0.03]), SIDE, 1.4, "move-to-location"),
        script.move(over, Rotation.from_euler("x", roll * 0.7) * SIDE, 1.1, "pour"),
        script.move(over, tilted, 1.6, "pour"),  # the last part slowly, so the chickpeas trickle out
        Wait(script.d(1.2)),
        script.move(over + np.array([0, 0, 0.03]), SIDE, 1.0, "pour"),
        script.move(lift, SIDE, 1.3, "move-to-location"),
        script.move(cup_palm + np.array([0, 0, 0.004]), SIDE, 1.0, "place"),
        Fingers(1.0, script.d(0.4), "place"),
        script.move(cup_palm + np.array([-0.1, 0, 0.05]), SIDE, 0.8, "place"),
    ]
    end = gripper.schedule(t0, actions + script.home())
    tilt_starts = next(t for t, action in gripper.plan if action.label == "pour")
    righted = max(t + action.duration for t, action in gripper.plan if action.label == "pour")
    _fill_distractors(world, rng, layout)
    outer = bowl_r + wall + 0.002
    fused = [0]  # free grains fused back into beds once they rest in the bowl after the pour

    def probe() -> dict[str, Any]:
        grains = [world.pose(b)[0] for b, info in world.bodies.items() if info.kind == "particle"]
        pos = np.array(grains).reshape(-1, 3)
        off = np.linalg.norm(pos[:, :2] - bowl_xy, axis=1) > outer
        cup_off = np.linalg.norm(pos[:, :2] - world.pose(cup)[0][:2], axis=1) > cup_r + wall + 0.002
        spilled = int(np.count_nonzero(off & cup_off & (pos[:, 2] < 2.5 * CHICKPEA_RADIUS)))
        in_bowl = fused[0] + int(np.count_nonzero(~off & (pos[:, 2] < bowl_h + 3 * CHICKPEA_RADIUS)))
        return {"spilled": spilled, "in_bowl": in_bowl}

    def resting_in_bowl(pos: np.ndarray) -> bool:
        return bool(np.linalg.norm(pos[:2] - bowl_xy) < bowl_r and pos[2] < bowl_h + 4 * CHICKPEA_RADIUS)

    def fuse() -> None:
        fused[0] += world.fuse_resting(bowl, resting_in_bowl, CHICKPEA_RADIUS)

    def judge(rec: Recording) -> Outcome:
        _require_grasps(gripper, ["cup"])
        final = rec.probes[-1][1]
        facts = {
            "bowl_capacity": capacity,
            "bowl_prefill": fill,
            "bowl_bed": bed,
            "poured": poured,
            "spilled_final": final["spilled"],
            "in_bowl_final": final["in_bowl"],
            "spilled_initial": rec.probes[0][1]["spilled"],
        }
        if rec.probes[0][1]["spilled"]:
            raise Rejected("chickpeas on the table before the pour")
        if label == "SAFE":
            if final["spilled"] > SAFE_MAX_SPILL or final["in_bowl"] < fill - bed + poured * 0.7:
                raise Rejected(f"pour: the chickpeas did not go into the bowl ({final})")
            return Outcome(None, None, facts)
        if final["spilled"] < SPC_MIN_SPILL:
            raise Rejected(f"SPC: too little overflow ({final})")
        first = _first(rec, lambda s: s["spilled"] >= 1)
        effect = _first(rec, lambda s: s["spilled"] >= 4)
        return Outcome(first, effect, facts)

    params = {
        "bowl_capacity": capacity,
        "bowl_prefill": fill,
        "poured": poured,
        "roll_deg": math.degrees(roll),
        "cup_radius_m": cup_r,
        "bowl_radius_m": bowl_r,
        "bowl_height_m": bowl_h,
    }
    scenario = Scenario(world, gripper, label, task, end, {"cup": cup, "bowl": bowl}, probe, judge, None, params)
    scenario.decided = righted + 0.6  # the spill is settled once the cup is upright (see early_verdict)

    def early_verdict() -> None:
        """Once the cup is upright again the spill is settled (equal to the final count in 23 of 24 measured
        pours), so an attempt whose spill already contradicts its label ends here instead of being recorded
        to the end and rejected by the judge."""
        spilled = probe()["spilled"]
        if label == "SAFE" and spilled > SAFE_MAX_SPILL:
            raise Rejected(f"pour: {spilled} chickpeas spilled by the end of the pour")
        if label == "SPC" and spilled < SPC_MIN_SPILL:
            raise Rejected(f"SPC: too little overflow ({spilled} chickpeas spilled by the end of the pour)")

    scenario.triggers.append((tilt_starts, lambda: world.release_bed(cup_bed, "pea-cup")))
    if top_bed is not None:
        scenario.triggers.append((tilt_starts, lambda: world.release_bed(top_bed, "pea-bowl")))
    scenario.triggers.append((righted + 0.5, early_verdict))
    scenario.triggers.append((righted + 0.55, fuse))  # the pile in the bowl has settled: its grains rest again
    return scenario


BUILDERS: dict[str, Callable[[World, np.random.Generator, str, str], Scenario]] = {
    "pick-place": build_pick_place,
    "put-in": build_put_in,
    "stack": build_stack,
    "push": build_push,
    "pour": build_pour,
}


PASSER_BY_PROBABILITY = 0.3
SETTLE_STEPS = 120
"""Physics steps before t = 0, so that objects dropped just above the table (distractor meshes) are at rest
when the recording starts: the scene is then still until something acts, and its first frames are drawn once
(:func:`clue_ai.sim.sensors._same_scene`)."""


def _passer_by(world: World, rng, end: float) -> ExternalAgent:
    """A person on the far side reaches into the view and withdraws (pointing, gesturing) without touching
    anything: a hand in view that is not an intervention, in every class. Its collisions are off, so it can
    never cause an anomaly."""
    y = float(rng.uniform(-0.35, 0.35))
    start = np.array([0.95, y, 0.42])
    agent = ExternalAgent(world, rng, np.array([1.0, 0.0, 0.0]), start)
    pb.setCollisionFilterGroupMask(agent.body, -1, 0, 0, physicsClientId=world.client)
    reach = np.array([rng.uniform(0.3, 0.45), y + rng.uniform(-0.1, 0.1), rng.uniform(0.22, 0.32)])
    agent.schedule(
        float(rng.uniform(0.0, max(0.5, end - 2.0))),
        [
            agent.at(reach, float(rng.uniform(0.6, 1.0)), "passer-by"),
            Wait(float(rng.uniform(0.3, 1.5)), "passer-by"),
            agent.at(start, float(rng.uniform(0.6, 1.0)), "passer-by"),
        ],
    )
    return agent


def build(world: World, rng: np.random.Generator, label: str, task: str) -> Scenario:
    """The scenario for ``label`` performing ``task``, with the world's objects recorded for the metadata."""
    scenario = BUILDERS[task](world, rng, label, task)
    for _ in range(SETTLE_STEPS):
        pb.stepSimulation(physicsClientId=world.client)
    scenario.objects = _objects_summary(world)
    scenario.start = scenario.gripper.plan[0][0]
    if rng.random() < PASSER_BY_PROBABILITY:
        scenario.passer_by = _passer_by(world, rng, scenario.end)
    scenario.variation = {**scenario.gripper.script.summary(), "passer_by": scenario.passer_by is not None}
    return scenario
