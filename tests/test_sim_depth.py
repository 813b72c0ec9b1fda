"""The head camera's depth model: noise ∝ z², quantisation, and the holes of a structured-light sensor."""

from __future__ import annotations

import numpy as np

from clue_ai.sim.noise import CameraNoise, CameraSensor

FOCAL_PX = 300.0


def _scene() -> np.ndarray:
    """A table 1.0 m away with a box 0.8 m away in columns 100..139 of rows 40..79."""
    metres = np.full((120, 160), 1.0, dtype=np.float32)
    metres[40:80, 100:140] = 0.8
    return metres


def _sensor(**noise: float) -> CameraSensor:
    return CameraSensor(CameraNoise(**noise), np.random.default_rng(0), True, FOCAL_PX, np.random.default_rng(1))


def test_the_projector_shadow_lies_left_of_a_near_object_and_is_as_wide_as_the_disparity_step() -> None:
    holes = _sensor(depth_edge_dropout=0.0).depth_holes(_scene())
    expected = FOCAL_PX * 0.075 * (1 / 0.8 - 1 / 1.0)  # 5.6 px
    row = holes[60]
    shadow = np.flatnonzero(row[:100])
    assert shadow.max() == 99 and abs(len(shadow) - expected) <= 1
    assert not row[100:].any()  # the object and the table to its right are seen
    assert not holes[:40].any() and not holes[80:].any()  # rows without the object: a flat table has no holes


def test_a_smoothly_sloping_table_has_no_shadows() -> None:
    metres = np.tile(np.linspace(0.9, 1.3, 160, dtype=np.float32), (120, 1))
    assert not _sensor().depth_holes(metres).any()


def test_edges_drop_out_with_their_probability_and_out_of_range_reads_nothing() -> None:
    metres = _scene()
    metres[:5] = 0.3  # nearer than the sensor's range
    always = _sensor(depth_edge_dropout=1.0, depth_baseline_m=0.0).depth_holes(metres)
    never = _sensor(depth_edge_dropout=0.0, depth_baseline_m=0.0).depth_holes(metres)
    assert always[:5].all() and never[:5].all()
    box_edge = always[40:80, 99:101]
    assert box_edge.all() and not never[40:80, 99:101].any()
    some = _sensor(depth_edge_dropout=0.5, depth_baseline_m=0.0).depth_holes(metres)
    on_edges = some[always & ~never]
    assert 0.3 < on_edges.mean() < 0.7


def test_millimetres_carry_the_holes_as_zero_and_the_rest_within_the_noise() -> None:
    sensor = _sensor()
    metres = _scene()
    mm = sensor.depth_mm(metres)
    holes = mm == 0
    assert holes[60, 90:100].sum() >= 4  # the shadow
    seen = ~holes
    error = np.abs(mm[seen].astype(np.float64) / 1000 - metres[seen])
    assert error.max() < 6 * 1.5e-3 + 2.85e-3  # six sigma of the z² noise at 1 m plus a quantisation step
    clean = CameraSensor(CameraNoise(), np.random.default_rng(0), False).depth_mm(metres)
    assert (clean > 0).all()  # --clean: the exact depth, no holes
