"""Scene interpretation for the Violet-LSTM baseline: an RGB frame → objects → a fixed symbol vector.

The earlier symbol-based method (Altan et al. 2021) read its visual input from a scene-modelling
system, not from pixels. This module is that system's stand-in, built from classic OpenCV steps
so it behaves the same on simulated and real frames — and fails where a real scene parser fails
(clutter merges objects, a full container hides what falls into it, the gripper hides what it
carries, strong shadows or an object of the table's colour break the table model):

1. **Table model.** The table colour is the image's dominant CIE-Lab colour (the median of the
   most populated 16-unit Lab bin): in a tabletop view the table is the largest uniform region.
2. **Foreground.** Pixels whose Lab distance from the table colour exceeds ``table_threshold``
   (OpenCV 8-bit Lab units, lightness weighted by ``lightness_weight`` so shadows stay table),
   cleaned by an opening with a 3×3 cross (it keeps 2-pixel items; no blur: it would smear table
   colour into object borders; no closing: it would merge scattered items a few pixels apart).
3. **Objects and blobs.** Foreground components that touch the image edge and cover more than
   ``edge_max_area`` are not objects: the room beyond the table, the robot's arm entering the view
   (an object in the gripper merges with it and is lost while carried). Other components smaller
   than ``object_min_area`` (but at least ``blob_min_area``) are *small blobs* — spilled items,
   crumbs, scattered pieces. Larger components are split by colour (12 hue bins plus
   dark/grey/bright for unsaturated pixels), so a red block in a blue bowl are two objects; colour
   segments below ``segment_min_share`` of their component, or without a core that survives a 3×3
   erosion (the rim of blended colours around an object), are dropped; a component with no such
   segment (a patterned object) is one object of its dominant colour. Each object has its
   centroid, area, bounding box, minimum-area-rectangle orientation and elongation, colour bin,
   and whether its centroid lies inside the outline of a larger object (*inside a container*).
4. **Tracking.** The episode's first parsed frame is the reference scene. Its objects are tracked
   frame to frame: each frame's objects are matched to the tracks' last seen positions by the
   Hungarian algorithm on centroid distance, only within the same colour bin and within
   ``match_gate``; a lost track keeps its last position, so an object that reappears nearby is
   found again. Displacements are measured from the reference position.

:data:`SYMBOLS` names the per-frame symbol vector (all scale-free: positions and sizes are
fractions of the image, changes are relative to the reference scene). The *moved object* is the
matched object displaced most from its reference position — the one an action or an external
agent is acting on; when nothing is matched its entries are 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

SYMBOLS: tuple[str, ...] = (
    "n_objects",  # objects in the frame
    "n_missing",  # reference objects with no match now (disappearance, occlusion)
    "n_new",  # objects with no reference match (appeared, fell apart, came into view)
    "n_inside",  # objects whose centroid lies inside a larger object (in a container)
    "n_blobs",  # small scattered blobs (spilled items)
    "blob_area",  # image fraction covered by small blobs
    "foreground_area",  # image fraction that is not table
    "reference_present",  # fraction of reference objects still matched
    "max_shift",  # largest displacement of a matched object from its reference position
    "mean_shift",  # mean displacement of matched objects
    "moved_x",  # moved object's centroid, fraction of width
    "moved_y",  # ... fraction of height
    "moved_dx",  # its displacement from the reference position, fraction of width
    "moved_dy",  # ... fraction of height
    "moved_height_change",  # log ratio of its bounding-box height to the reference one (tipping, collapse)
    "moved_aspect_change",  # log ratio of its box height/width to the reference one
    "moved_inside",  # whether it is inside a container now
    "largest_height",  # bounding-box height of the largest object, fraction of image height
    "largest_height_change",  # log ratio to the reference scene's largest height (tower collapse)
    "motion",  # mean absolute grey-level change since the previous parsed frame, 0..1
)

N_HUE_BINS = 12
CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


@dataclass(frozen=True)
class SceneConfig:
    """Thresholds of the parser; areas are fractions of the image, distances of its width/height."""

    table_threshold: float = 30.0
    lightness_weight: float = 0.5
    edge_max_area: float = 0.03
    object_min_area: float = 0.002
    blob_min_area: float = 0.0002
    segment_min_share: float = 0.05
    saturation_min: int = 60
    value_min: int = 50
    match_gate: float = 0.25


@dataclass(frozen=True)
class SceneObject:
    """One object as the parser sees it."""

    x: float  # centroid, fraction of image width
    y: float  # centroid, fraction of image height
    area: float  # fraction of image area
    width: float  # bounding box, fraction of image width
    height: float  # bounding box, fraction of image height
    angle: float  # orientation of the minimum-area rectangle's long side, degrees in [0, 180)
    elongation: float  # long side / short side of the minimum-area rectangle, >= 1
    colour: int  # colour bin: hue bins 0..11, then dark, grey, bright
    inside: bool  # centroid inside the outline of a larger object


@dataclass(frozen=True)
class Scene:
    """A parsed frame: its objects, small blobs, foreground share and grey image (for motion)."""

    objects: tuple[SceneObject, ...]
    n_blobs: int
    blob_area: float
    foreground_area: float
    grey: np.ndarray  # float32 [H, W] in 0..1


def table_colour(lab: np.ndarray, bin_width: float = 16.0) -> np.ndarray:
    """The dominant Lab colour: median of the pixels in the most populated coarse colour bin."""
    pixels = lab.reshape(-1, 3)
    keys = np.floor(pixels / bin_width).astype(np.int64)
    packed = (keys[:, 0] * 64 + keys[:, 1]) * 64 + keys[:, 2]
    values, counts = np.unique(packed, return_counts=True)
    return np.median(pixels[packed == values[np.argmax(counts)]], axis=0)


def foreground_mask(image: np.ndarray, config: SceneConfig) -> np.ndarray:
    """uint8 mask (0/1) of pixels that differ from the table colour (lightness down-weighted: shadows)."""
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2LAB).astype(np.float32)
    difference = (lab - table_colour(lab)) * np.array([config.lightness_weight, 1.0, 1.0], np.float32)
    mask = (np.linalg.norm(difference, axis=2) > config.table_threshold).astype(np.uint8)
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, CROSS)


def colour_bins(image: np.ndarray, config: SceneConfig) -> np.ndarray:
    """Per-pixel colour bin: hue bin (red centred on bin 0) if saturated, else dark/grey/bright."""
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    hue, sat, val = (hsv[..., i].astype(np.int32) for i in range(3))
    half = 90 // N_HUE_BINS
    bins = ((hue + half) // (180 // N_HUE_BINS)) % N_HUE_BINS
    achromatic = np.where(val < 80, N_HUE_BINS, np.where(val < 170, N_HUE_BINS + 1, N_HUE_BINS + 2))
    chromatic = (sat >= config.saturation_min) & (val >= config.value_min)
    return np.where(chromatic, bins, achromatic)


def _describe(segment: np.ndarray, colour: int, shape: tuple[int, int]) -> tuple[SceneObject, np.ndarray]:
    """A segment mask → its object description and outer contour."""
    height, width = shape
    contours, _ = cv2.findContours(segment, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    contour = max(contours, key=cv2.contourArea)
    ys, xs = np.nonzero(segment)
    _, _, w, h = cv2.boundingRect(contour)
    (_, _), (side_a, side_b), angle = cv2.minAreaRect(contour)
    long_side, short_side = max(side_a, side_b, 1.0), max(min(side_a, side_b), 1.0)
    long_angle = angle if side_a >= side_b else angle + 90.0
    obj = SceneObject(
        x=float(xs.mean()) / width,
        y=float(ys.mean()) / height,
        area=len(xs) / (height * width),
        width=w / width,
        height=h / height,
        angle=float(long_angle % 180.0),
        elongation=float(long_side / short_side),
        colour=int(colour),
        inside=False,
    )
    return obj, contour


def parse_scene(image: np.ndarray, config: SceneConfig | None = None) -> Scene:
    """Objects, small blobs and foreground share of an RGB uint8 frame ``[H, W, 3]``."""
    config = config or SceneConfig()
    height, width = image.shape[:2]
    total = float(height * width)
    mask = foreground_mask(image, config)
    n_components, components, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    bins = colour_bins(image, config)
    found: list[tuple[SceneObject, np.ndarray]] = []
    n_blobs, blob_pixels = 0, 0
    for label in range(1, n_components):
        area = stats[label, cv2.CC_STAT_AREA]
        if area < config.blob_min_area * total:
            continue
        if area < config.object_min_area * total:
            n_blobs, blob_pixels = n_blobs + 1, blob_pixels + area
            continue
        x, y, w, h = (
            stats[label, k] for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
        )
        touches_edge = x == 0 or y == 0 or x + w == width or y + h == height
        if touches_edge and area > config.edge_max_area * total:
            continue  # beyond the table, or the robot's arm entering the view
        component = components == label
        colours, counts = np.unique(bins[component], return_counts=True)
        minimum = max(config.segment_min_share * area, config.object_min_area * total)
        segments = [(component & (bins == colour)).astype(np.uint8) for colour in colours]
        # a real segment has a core: the rim of blended colours around an object erodes away entirely
        solid = [
            count >= minimum and np.count_nonzero(cv2.erode(segment, CROSS)) >= 0.2 * count
            for segment, count in zip(segments, counts, strict=True)
        ]
        if not any(solid):  # a patterned object (a football): one object of its dominant colour
            found.append(_describe(component.astype(np.uint8), colours[np.argmax(counts)], (height, width)))
        found.extend(
            _describe(segment, colour, (height, width))
            for segment, colour, keep in zip(segments, colours, solid, strict=True)
            if keep
        )
    objects = []
    for obj, _ in found:
        centre = (obj.x * width, obj.y * height)
        inside = any(
            other.area > obj.area and cv2.pointPolygonTest(contour, centre, False) > 0 for other, contour in found
        )
        objects.append(SceneObject(**{**obj.__dict__, "inside": inside}))
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    return Scene(tuple(objects), n_blobs, blob_pixels / total, float(mask.mean()), grey)


def match_objects(
    reference: Sequence[SceneObject], current: Sequence[SceneObject], gate: float
) -> list[tuple[int, int]]:
    """Pairs (reference index, current index) of the same colour bin within ``gate``, minimising distance."""
    if not reference or not current:
        return []
    ref_xy = np.array([(o.x, o.y) for o in reference])
    cur_xy = np.array([(o.x, o.y) for o in current])
    distance = np.linalg.norm(ref_xy[:, None] - cur_xy[None], axis=2)
    same_colour = np.array([[r.colour == c.colour for c in current] for r in reference])
    allowed = same_colour & (distance <= gate)
    cost = np.where(allowed, distance, gate * 10 + 1.0)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if allowed[r, c]]


def _log_ratio(now: float, then: float) -> float:
    return float(np.log(max(now, 1e-3) / max(then, 1e-3)))


class Tracker:
    """Follows the reference scene's objects frame to frame (a lost object keeps its last position)."""

    def __init__(self, reference: Scene, config: SceneConfig):
        self.reference = reference
        self.gate = config.match_gate
        self.last = list(reference.objects)

    def update(self, scene: Scene) -> list[tuple[int, int]]:
        """Pairs (reference index, index in ``scene``) of this frame; updates the tracks."""
        pairs = match_objects(self.last, scene.objects, self.gate)
        for r, c in pairs:
            self.last[r] = scene.objects[c]
        return pairs


def symbols(scene: Scene, reference: Scene, pairs: Sequence[tuple[int, int]], previous: Scene | None) -> np.ndarray:
    """The :data:`SYMBOLS` vector (float32) of ``scene`` given its tracked ``pairs`` to the reference."""
    shifts = [
        np.hypot(scene.objects[c].x - reference.objects[r].x, scene.objects[c].y - reference.objects[r].y)
        for r, c in pairs
    ]
    moved = [0.0] * 7
    if pairs:
        r, c = pairs[int(np.argmax(shifts))]
        now, then = scene.objects[c], reference.objects[r]
        moved = [
            now.x,
            now.y,
            now.x - then.x,
            now.y - then.y,
            _log_ratio(now.height, then.height),
            _log_ratio(now.height / now.width, then.height / then.width),
            float(now.inside),
        ]
    largest = max((o.area, o.height) for o in scene.objects)[1] if scene.objects else 0.0
    reference_largest = max((o.area, o.height) for o in reference.objects)[1] if reference.objects else 0.0
    motion = float(np.abs(scene.grey - previous.grey).mean()) if previous is not None else 0.0
    values = [
        len(scene.objects),
        len(reference.objects) - len(pairs),
        len(scene.objects) - len(pairs),
        sum(o.inside for o in scene.objects),
        scene.n_blobs,
        scene.blob_area,
        scene.foreground_area,
        len(pairs) / len(reference.objects) if reference.objects else 1.0,
        max(shifts, default=0.0),
        float(np.mean(shifts)) if shifts else 0.0,
        *moved,
        largest,
        _log_ratio(largest, reference_largest) if largest and reference_largest else 0.0,
        motion,
    ]
    return np.asarray(values, dtype=np.float32)


def symbol_sequence(images: Sequence[np.ndarray], config: SceneConfig | None = None) -> np.ndarray:
    """``[T, len(SYMBOLS)]`` symbols of a frame sequence; the first frame is the reference scene."""
    config = config or SceneConfig()
    scenes = [parse_scene(image, config) for image in images]
    tracker = Tracker(scenes[0], config)
    rows = [
        symbols(scene, scenes[0], tracker.update(scene), scenes[k - 1] if k else None) for k, scene in enumerate(scenes)
    ]
    return np.stack(rows)
