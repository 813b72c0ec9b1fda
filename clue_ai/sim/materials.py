"""Materials: the physical and acoustic properties shared by the physics world and the microphone model.

One table, so an object's friction/restitution in pybullet and the spectrum of the sound it makes
when struck come from the same description. Modal frequencies are given for an object of
``ref_size`` metres and scale inversely with size (a bigger body rings lower).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Material:
    """Physics (pybullet dynamics) and acoustics (damped modal sinusoids + a contact noise burst)."""

    name: str
    density: float  # kg/m³ of the solid
    friction: float
    restitution: float
    modes_hz: tuple[float, ...]  # modal frequencies at ref_size
    ref_size: float  # metres
    decay_s: float  # 1/e decay time of the lowest mode; higher modes decay faster
    noise: float  # share of broadband contact noise (soft, rough materials are noisier)
    loudness: float  # radiation efficiency relative to ceramic


MATERIALS: dict[str, Material] = {
    m.name: m
    for m in (
        Material("wood", 650, 0.6, 0.35, (820.0, 2150.0, 3900.0), 0.05, 0.045, 0.35, 0.8),
        Material("ceramic", 2300, 0.5, 0.3, (2300.0, 5400.0, 7300.0), 0.08, 0.35, 0.15, 1.0),
        Material("cardboard", 120, 0.7, 0.15, (260.0, 640.0, 1300.0), 0.1, 0.03, 0.7, 0.45),
        Material("plastic", 1000, 0.45, 0.45, (1400.0, 3300.0, 5800.0), 0.05, 0.09, 0.3, 0.6),
        Material("chickpea", 1300, 0.3, 0.15, (3600.0, 6900.0), 0.012, 0.012, 0.45, 0.9),
        Material("table", 0, 0.55, 0.3, (110.0, 240.0, 520.0), 1.0, 0.06, 0.5, 0.7),
        Material("metal", 2700, 0.6, 0.3, (1800.0, 4300.0, 6900.0), 0.06, 0.2, 0.2, 0.8),
        Material("skin", 1000, 0.9, 0.05, (180.0, 420.0), 0.08, 0.015, 0.9, 0.2),
    )
}
"""Every material used in the scenes. The table is static (density 0)."""
