"""The microphone: a 16 kHz mono waveform synthesised from what happened in the simulation.

- each impact excites the struck body's modes (damped sinusoids whose frequencies come from its material
  and fall with its size) plus a short contact-noise burst; a struck table rings too. Amplitude grows with
  the impulse and falls with the distance to the microphone on the robot's torso, so a chickpea stream is a
  rattle of many faint clicks while a collapsing tower is a few loud knocks;
- sliding on the table gives band-limited scraping noise proportional to friction power;
- the arm's motors hum and whine with a pitch and level that follow the commanded speed; the finger motor
  whines while the fingers move;
- the room adds pink noise and faint mains hum.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from clue_ai.sim.materials import MATERIALS, Material
from clue_ai.sim.sensors import Recording

SAMPLE_RATE = 16_000
MIC_POSITION = np.array([-0.62, 0.0, 0.15])  # on the robot's torso, behind the table edge


def _gain(impulse: float, position: np.ndarray) -> float:
    distance = max(float(np.linalg.norm(position - MIC_POSITION)), 0.25)
    return 0.6 * impulse**0.7 / distance


def _modal(material: Material, size: float, amplitude: float, speed: float, sr: int, rng) -> np.ndarray:
    """Damped modes of one struck body plus a contact click; harder hits excite the higher modes more."""
    scale = (material.ref_size / max(size, 1e-3)) ** 0.8
    freqs = np.array(material.modes_hz) * scale * rng.uniform(0.96, 1.04, len(material.modes_hz))
    freqs = freqs[freqs < 0.45 * sr]
    length = int(min(0.6, 5 * material.decay_s) * sr) + 64
    t = np.arange(length) / sr
    out = np.zeros(length)
    brightness = min(1.0, 0.3 + speed)
    for k, f in enumerate(freqs):
        tau = material.decay_s / (1 + 0.7 * k)
        weight = brightness**k / (1 + k)
        out += weight * np.exp(-t / tau) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    click = int(0.004 * sr)
    burst = rng.normal(0, 1, click) * np.exp(-np.arange(click) / (0.0012 * sr))
    out[:click] += material.noise * 2 * burst
    return amplitude * material.loudness * out


def _impacts(rec: Recording, n: int, sr: int, rng) -> np.ndarray:
    out = np.zeros(n)
    table = MATERIALS["table"]
    for hit in rec.impacts:
        amp = _gain(hit.impulse, hit.position)
        sound = _modal(hit.material, hit.size, amp, hit.speed, sr, rng)
        if hit.table:
            ring = _modal(table, table.ref_size, 0.7 * amp, hit.speed, sr, rng)
            sound = np.pad(sound, (0, max(0, len(ring) - len(sound))))
            sound[: len(ring)] += ring
        start = int(hit.time * sr)
        if 0 <= start < n:
            end = min(n, start + len(sound))
            out[start:end] += sound[: end - start]
    return out


def _envelope(times: np.ndarray, values: np.ndarray, n: int, sr: int) -> np.ndarray:
    return np.interp(np.arange(n) / sr, times, values, left=0.0, right=0.0) if len(times) else np.zeros(n)


def _scrape(rec: Recording, n: int, sr: int, rng) -> np.ndarray:
    if not rec.scrape:
        return np.zeros(n)
    times = np.array([s[0] for s in rec.scrape])
    level = np.array([0.02 * np.sqrt(s[1]) / max(np.linalg.norm(s[2] - MIC_POSITION), 0.25) for s in rec.scrape])
    b, a = signal.butter(2, [500, 3000], btype="band", fs=sr)
    return signal.lfilter(b, a, rng.normal(0, 1, n)) * _envelope(times, level, n, sr)


def _motors(rec: Recording, n: int, sr: int, rng) -> np.ndarray:
    if not rec.motor:
        return np.zeros(n)
    motor = np.array(rec.motor)
    speed = _envelope(motor[:, 0], motor[:, 1], n, sr)
    fingers = _envelope(motor[:, 0], motor[:, 2], n, sr)
    base = rng.uniform(80, 120)
    phase = 2 * np.pi * np.cumsum(base + 900 * speed) / sr
    level = 0.0035 * np.clip(speed / 0.25, 0, 1.5)
    hum = level * (np.sin(phase) + 0.5 * np.sin(2 * phase) + 0.25 * np.sin(3 * phase) + 0.1 * np.sin(11 * phase))
    b, a = signal.butter(2, [150, 2500], btype="band", fs=sr)
    hum += 0.5 * level * signal.lfilter(b, a, rng.normal(0, 1, n))
    finger_phase = 2 * np.pi * np.cumsum(1300 + 4000 * fingers) / sr
    hum += 0.003 * np.clip(fingers / 0.1, 0, 1) * np.sin(finger_phase)
    return hum


def _room(n: int, sr: int, rng) -> np.ndarray:
    white = rng.normal(0, 1, n)
    b, a = [0.049922035, -0.095993537, 0.050612699, -0.004408786], [1, -2.494956002, 2.017265875, -0.522189400]
    pink = signal.lfilter(b, a, white)  # Kellet's pink-noise filter
    mains = rng.choice([50.0, 60.0])
    t = np.arange(n) / sr
    return rng.uniform(0.002, 0.006) * pink / (np.std(pink) + 1e-12) + 0.0015 * np.sin(2 * np.pi * mains * t)


def synthesise(rec: Recording, duration: float, rng: np.random.Generator, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """The microphone waveform for one recording, float32 in [-1, 1] (a soft limiter models the preamp)."""
    n = round(duration * sample_rate)
    mix = (
        _impacts(rec, n, sample_rate, rng)
        + _scrape(rec, n, sample_rate, rng)
        + _motors(rec, n, sample_rate, rng)
        + _room(n, sample_rate, rng)
    )
    return np.tanh(mix).astype(np.float32)
