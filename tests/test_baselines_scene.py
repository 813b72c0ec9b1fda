"""The Violet-LSTM scene parser on frames drawn with OpenCV: objects, positions, containers, spills, tracking."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from baselines.scene import SYMBOLS, SceneConfig, parse_scene, symbol_sequence
from clue_ai.preprocess import crop_and_resize

TABLE = (160, 130, 100)
HEIGHT, WIDTH = 96, 128


def table(seed: int = 0, noise: float = 4.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    image = np.empty((HEIGHT, WIDTH, 3), np.uint8)
    image[:] = TABLE
    return np.clip(image + rng.normal(0, noise, image.shape), 0, 255).astype(np.uint8)


def rectangle(image: np.ndarray, x0: int, y0: int, x1: int, y1: int, colour: tuple[int, int, int]) -> np.ndarray:
    cv2.rectangle(image, (x0, y0), (x1, y1), colour, -1)
    return image


def symbol(row: np.ndarray, name: str) -> float:
    return float(row[SYMBOLS.index(name)])


def test_finds_objects_with_positions_sizes_and_colours():
    image = table()
    rectangle(image, 20, 30, 35, 60, (200, 30, 30))  # red block, 16×31, centre (27.5, 45)
    cv2.circle(image, (95, 40), 14, (40, 60, 200), -1)  # blue disc
    rectangle(image, 60, 70, 79, 79, (40, 170, 60))  # green slab, 20×10
    scene = parse_scene(image)
    assert len(scene.objects) == 3
    found = sorted(scene.objects, key=lambda o: o.x)
    expected = [(27.5, 45.0, 16, 31), (69.5, 74.5, 20, 10), (95.0, 40.0, 29, 29)]
    for obj, (x, y, w, h) in zip(found, expected, strict=True):
        assert abs(obj.x * WIDTH - x) < 1.5 and abs(obj.y * HEIGHT - y) < 1.5
        assert abs(obj.width * WIDTH - w) <= 2 and abs(obj.height * HEIGHT - h) <= 2
    red, green, blue = found
    assert red.colour != green.colour != blue.colour
    assert red.elongation == pytest.approx(31 / 16, rel=0.1)
    assert abs(red.angle - 90) < 5 and (green.angle < 5 or green.angle > 175)
    assert not any(o.inside for o in scene.objects)
    assert scene.n_blobs == 0


def test_object_in_a_container_is_inside_and_spilled_items_are_blobs():
    image = table(seed=1)
    cv2.circle(image, (90, 50), 20, (40, 60, 200), -1)  # blue bowl
    rectangle(image, 85, 45, 95, 55, (230, 210, 40))  # yellow item in it
    spill = [(30, 20), (45, 75), (20, 80), (60, 15), (62, 85)]
    for x, y in spill:
        cv2.circle(image, (x, y), 1, (230, 210, 40), -1)
    scene = parse_scene(image)
    assert len(scene.objects) == 2
    item = min(scene.objects, key=lambda o: o.area)
    bowl = max(scene.objects, key=lambda o: o.area)
    assert item.inside and not bowl.inside
    assert abs(item.x * WIDTH - 90) < 1.5 and abs(item.y * HEIGHT - 50) < 1.5
    assert scene.n_blobs == len(spill)


def test_table_noise_alone_is_an_empty_scene():
    scene = parse_scene(table(seed=2, noise=8.0))
    assert scene.objects == () and scene.n_blobs == 0 and scene.foreground_area < 0.01


def test_touching_objects_of_one_colour_merge_like_a_real_parser():
    """Clutter is where a scene parser fails: two touching red blocks are one object."""
    image = rectangle(rectangle(table(), 20, 30, 35, 60, (200, 30, 30)), 36, 30, 50, 60, (200, 30, 30))
    assert len(parse_scene(image).objects) == 1


def test_symbols_track_disappearance_displacement_and_tipping():
    start = rectangle(rectangle(table(), 20, 30, 29, 59, (200, 30, 30)), 80, 40, 99, 59, (40, 170, 60))
    moved = rectangle(rectangle(table(), 30, 35, 39, 64, (200, 30, 30)), 80, 40, 99, 59, (40, 170, 60))
    tipped = rectangle(rectangle(table(), 25, 55, 54, 64, (200, 30, 30)), 80, 40, 99, 59, (40, 170, 60))
    gone = rectangle(table(), 80, 40, 99, 59, (40, 170, 60))
    rows = symbol_sequence([start, moved, tipped, gone])
    assert rows.shape == (4, len(SYMBOLS)) and rows.dtype == np.float32
    first, shifted, fallen, vanished = rows
    assert symbol(first, "n_objects") == 2 and symbol(first, "max_shift") == 0 and symbol(first, "motion") == 0
    assert symbol(shifted, "moved_dx") == pytest.approx(10 / WIDTH, abs=0.01)
    assert symbol(shifted, "moved_dy") == pytest.approx(5 / HEIGHT, abs=0.01)
    assert symbol(shifted, "n_missing") == 0 and symbol(shifted, "motion") > 0
    assert symbol(fallen, "moved_height_change") < -1.0  # 30 px tall → 10 px tall
    assert symbol(fallen, "moved_aspect_change") < -2.0
    assert symbol(vanished, "n_missing") == 1 and symbol(vanished, "reference_present") == 0.5
    assert symbol(vanished, "n_objects") == 1


def test_threshold_controls_what_counts_as_an_object():
    image = rectangle(table(), 40, 40, 60, 60, (165, 150, 80))  # weighted Lab distance ≈ 22 from the table
    assert len(parse_scene(image, SceneConfig(table_threshold=10.0)).objects) == 1
    assert len(parse_scene(image, SceneConfig(table_threshold=30.0)).objects) == 0


def test_shadows_and_the_room_beyond_the_table_are_not_objects():
    image = table(seed=3)
    image[:20] = (90, 90, 95)  # the room beyond the table's far edge, across the image
    shadow = image[60:90, 10:60].astype(np.int32) * 0.75  # a darker patch of table: the arm's shadow
    image[60:90, 10:60] = shadow.astype(np.uint8)
    rectangle(image, 80, 40, 95, 55, (200, 30, 30))
    scene = parse_scene(image)
    assert len(scene.objects) == 1
    assert abs(scene.objects[0].x * WIDTH - 87.5) < 1.5 and abs(scene.objects[0].y * HEIGHT - 47.5) < 1.5


@pytest.fixture(scope="module")
def simulated_put_in():
    """A small simulated SAFE put-in episode (skipped while the simulator is not importable)."""
    sim = pytest.importorskip("clue_ai.sim", reason="the simulator is not available")
    config = sim.SimConfig(width=160, height=120, depth=False)
    return sim.simulate_episode("SAFE", seed=0, task="put-in", config=config)


def _projected(episode, position) -> tuple[float, float]:
    """Where the simulator's head camera (as recorded in the episode's meta) sees a world point, in the
    parser's coordinates: fractions of the centred square crop."""
    from clue_ai.sim.camera import HeadCamera

    camera = episode.meta["scene"]["camera"]
    height, width = episode.frames.shape[1:3]
    view = HeadCamera(
        0, width, height, np.array(camera["eye"]), np.array(camera["target"]), camera["fov_deg"],
        np.zeros(3), np.ones(3), 0.5, 0.5, 0.1,
    )  # fmt: skip
    u, v, inside = view.project(np.array(position))
    assert inside
    side = min(height, width)
    return (u - (width - side) / 2) / side, (v - (height - side) / 2) / side


def test_parses_simulated_frames(simulated_put_in):
    """On rendered frames: every placed object is found where the simulator's camera sees it, and the
    container's size matches. (Whether the target ends in the container is not asked: a recording stops at a
    class-independent time, often mid-task.)"""
    episode = simulated_put_in
    size = 128
    first, last = (crop_and_resize(episode.frames[i], None, size) for i in (0, len(episode.frames) - 1))
    start, end = parse_scene(first), parse_scene(last)
    placed = episode.meta["scene"]["objects"]
    assert len(start.objects) <= len(placed) + 4  # + the passer-by's hand and shadow blobs the simulator adds
    for name, info in placed.items():
        x, y = _projected(episode, info["position"])
        distance = min(np.hypot(o.x - x, o.y - y) for o in start.objects)
        assert distance < 0.05, f"{name}: nothing parsed within {distance:.3f} of where the camera sees it"
    container_px = episode.meta["visible_px"]["container"][0]
    side = min(episode.frames.shape[1:3])  # the default crop: the centred square
    largest = max(o.area for o in start.objects)
    # the simulator's camera noise and exposure drift cost the colour threshold some of the container's rim
    assert largest == pytest.approx(container_px / side**2, rel=0.5)
    assert len(end.objects) >= 3
