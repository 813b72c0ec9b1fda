"""Sensor models: what a real gripper, microphone and head camera add to the physics' exact signals.

Every parameter is a field with a default taken from a real sensor's data sheet or a published
measurement (sources in docs/simulator.md, "Sensor models"). ``SensorNoise.clean()`` turns them all
off, which reproduces the simulator's exact signals for debugging (``clue-ai simulate --clean``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class GripperNoise:
    """A Baxter-class electric parallel gripper: position from the motor encoder, force estimated from the
    motor current, both reported in percent of range at about 100 Hz over ROS."""

    position_std: float = 0.004  # openness (fraction of stroke) noise, 0.4 % of stroke
    position_step: float = 0.001  # reported in 0.1 % steps of stroke
    force_std_n: float = 0.8  # current-based force estimate, noise of one reading
    force_offset_std_n: float = 0.5  # per-episode zero offset (the estimate drifts with motor temperature)
    force_gain_std: float = 0.06  # per-episode scale error of the current-to-force model
    force_step_n: float = 0.2  # 1 % of a ~20 N range (reported in whole percent)
    stamp_jitter_s: float = 0.002  # host time-stamping jitter of a 100 Hz ROS topic
    drop_probability: float = 0.01  # messages lost or merged


@dataclass(frozen=True)
class MicrophoneNoise:
    """A digital MEMS microphone on the torso (full scale = 120 dB SPL, i.e. 94 dB SPL at −26 dBFS) in a lab."""

    full_scale_db_spl: float = 120.0
    self_noise_dba: float = 29.0  # 94 dB SPL reference minus an SNR of 65 dB
    room_dba: float = 42.0  # quiet lab / office background
    fan_dba: float = 50.0  # the robot's cooling fans and drives at the torso, idle
    people_rate_hz: float = 0.08  # speech, footsteps, a cup set down elsewhere: events per second
    people_db_spl: tuple[float, float] = (50.0, 64.0)  # conversational speech is ~60 dB SPL at 1 m

    def rms(self, db_spl: float) -> float:
        """Digital RMS level of a sound of ``db_spl`` (A-weighted levels are generated at the same unweighted
        level: for broadband background the difference is below the spread of real rooms)."""
        return 10 ** ((db_spl - self.full_scale_db_spl) / 20)


@dataclass(frozen=True)
class CameraNoise:
    """A small CMOS head camera (8-bit output) with auto-exposure and auto white balance."""

    read_std_dn: float = 1.5  # temporal dark noise, digital numbers
    shot_gain_dn: float = 0.06  # photon shot noise variance per DN of signal (EMVA 1288 linear model)
    exposure_drift_std: float = 0.012  # per-frame step of the auto-exposure gain (log units, mean-reverting)
    white_balance_drift_std: float = 0.006  # per-frame step of each channel's gain (log units, mean-reverting)
    drift_reversion: float = 0.15  # fraction of the drift pulled back per frame
    jitter_px: float = 0.6  # head-camera shake: image translation std, pixels at 640 px width
    jitter_deg: float = 0.08  # and rotation std
    depth_noise_per_m2: float = 1.5e-3  # depth std = k·z² (m), as measured for structured-light RGB-D sensors
    depth_step_per_m2: float = 2.85e-3  # and depth resolution (disparity quantisation step) = k·z² (m)
    depth_noise_cell_px: int = 8  # the noise is correlated over the sensor's ~9×9 px matching window
    depth_baseline_m: float = 0.075  # projector–camera baseline: surfaces the projector cannot see read 0 (shadows)
    depth_range_m: tuple[float, float] = (0.4, 4.0)  # no reading nearer or farther (near-mode structured light)
    depth_edge_jump: float = 0.03  # a step in depth above this fraction of the distance is an object's edge
    depth_edge_dropout: float = 0.5  # probability that a pixel on such an edge has no reading


@dataclass(frozen=True)
class SensorNoise:
    """All sensor models of an episode; ``enabled=False`` gives the physics' exact signals."""

    gripper: GripperNoise = field(default_factory=GripperNoise)
    microphone: MicrophoneNoise = field(default_factory=MicrophoneNoise)
    camera: CameraNoise = field(default_factory=CameraNoise)
    enabled: bool = True

    @classmethod
    def clean(cls) -> SensorNoise:
        return cls(enabled=False)


def gripper_readings(
    times: np.ndarray, raw: np.ndarray, noise: GripperNoise, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Exact openness/force samples ``raw`` [N, 2] at ``times`` → what the gripper's state topic reports."""
    keep = rng.random(len(times)) >= noise.drop_probability
    keep[0] = keep[-1] = True
    times, raw = times[keep], raw[keep]
    stamps = np.sort(times + rng.normal(0, noise.stamp_jitter_s, len(times)))
    stamps = np.maximum(stamps, 0.0)
    openness = raw[:, 0] + rng.normal(0, noise.position_std, len(raw))
    openness = np.clip(np.round(openness / noise.position_step) * noise.position_step, 0.0, 1.0)
    gain = 1.0 + rng.normal(0, noise.force_gain_std)
    offset = rng.normal(0, noise.force_offset_std_n)
    force = raw[:, 1] * gain + offset + rng.normal(0, noise.force_std_n, len(raw))
    force = np.maximum(np.round(force / noise.force_step_n) * noise.force_step_n, 0.0)
    return stamps, np.stack([openness, force], axis=1).astype(np.float32)


class CameraSensor:
    """Per-frame image formation after the renderer: shot and read noise, drifting exposure and white
    balance (mean-reverting random walks over the episode), a little head shake; depth noise ∝ z², correlated
    over the depth sensor's matching window, then quantised in steps ∝ z², with the holes of a structured-light
    sensor (:meth:`depth_holes`).

    ``focal_px`` is the camera's focal length in pixels (the projector shadows' width depends on it);
    ``depth_rng`` draws the edge dropouts, apart from ``rng`` so that the depth model's draws leave every
    other sensor's unchanged."""

    def __init__(
        self,
        noise: CameraNoise,
        rng: np.random.Generator,
        enabled: bool = True,
        focal_px: float = 525.0,
        depth_rng: np.random.Generator | None = None,
    ):
        self.noise, self.rng, self.enabled = noise, rng, enabled
        self.focal_px = focal_px
        self.depth_rng = depth_rng if depth_rng is not None else np.random.default_rng(0)
        self.exposure = 0.0
        self.balance = np.zeros(3)

    def rgb(self, image: np.ndarray) -> np.ndarray:
        """uint8 [H, W, 3] as rendered → as the camera delivers it."""
        if not self.enabled:
            return image
        n, rng = self.noise, self.rng
        self.exposure += -n.drift_reversion * self.exposure + rng.normal(0, n.exposure_drift_std)
        self.balance += -n.drift_reversion * self.balance + rng.normal(0, n.white_balance_drift_std, 3)
        height, width = image.shape[:2]
        scale = width / 640
        angle = float(rng.normal(0, n.jitter_deg))
        shift = rng.normal(0, n.jitter_px * scale, 2)
        matrix = cv2.getRotationMatrix2D((width / 2, height / 2), angle, 1.0)
        matrix[:, 2] += shift
        moved = cv2.warpAffine(image, matrix, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        signal = moved.astype(np.float32) * np.exp(self.exposure + self.balance).astype(np.float32)
        std = np.sqrt(n.read_std_dn**2 + n.shot_gain_dn * np.maximum(signal, 0))
        signal += std * _gaussian(signal.shape, rng)
        return np.clip(signal + 0.5, 0, 255).astype(np.uint8)

    def depth_mm(self, metres: np.ndarray) -> np.ndarray:
        """float metres [H, W] → uint16 millimetres (noisy, then quantised in depth-dependent steps; 0 where the
        sensor has no reading)."""
        if self.enabled:
            holes = self.depth_holes(metres)
            z2 = metres**2
            height, width = metres.shape
            cell = self.noise.depth_noise_cell_px
            coarse = self.rng.standard_normal((max(1, height // cell), max(1, width // cell)), dtype=np.float32)
            field = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_LINEAR)
            metres = metres + self.noise.depth_noise_per_m2 * z2 * field
            step = self.noise.depth_step_per_m2 * z2
            metres = np.where(holes, 0.0, np.round(metres / step) * step)
        return np.clip(metres * 1000 + 0.5, 0, 65535).astype(np.uint16)

    def depth_holes(self, metres: np.ndarray) -> np.ndarray:
        """Where a structured-light sensor has no reading [H, W] bool: out of range; in the projector's shadow
        (a surface hidden from the projector, offset by the baseline to the camera's right, behind a nearer
        edge: a band left of each near object as wide as the disparity step, f·b·(1/z_near − 1/z_far)
        pixels); and, with probability ``depth_edge_dropout``, on a depth edge (mixed pixels the matcher
        rejects)."""
        n = self.noise
        near, far = n.depth_range_m
        holes = (metres < near) | (metres > far)
        # column x is hidden when a pixel x' > x has disparity d[x'] > d[x] + (x' - x): reverse running max of d - x
        reach = self.focal_px * n.depth_baseline_m / np.maximum(metres, 1e-3) - np.arange(metres.shape[1])
        hidden_by = np.maximum.accumulate(reach[:, ::-1], axis=1)[:, ::-1]
        holes[:, :-1] |= hidden_by[:, 1:] > reach[:, :-1] + 0.5
        jump = n.depth_edge_jump * metres
        edge = np.zeros_like(holes)
        step_x = np.abs(np.diff(metres, axis=1)) > jump[:, 1:]
        step_y = np.abs(np.diff(metres, axis=0)) > jump[1:]
        edge[:, 1:] |= step_x
        edge[:, :-1] |= step_x
        edge[1:] |= step_y
        edge[:-1] |= step_y
        return holes | (edge & (self.depth_rng.random(metres.shape) < n.depth_edge_dropout))


def _gaussian(shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Standard normal float32 noise from OpenCV's generator, seeded from ``rng`` (so still determined by the
    episode seed): a third of numpy's cost for a 640×480×3 frame, where it was the camera model's largest
    part."""
    out = np.empty(shape, dtype=np.float32)
    cv2.setRNGSeed(int(rng.integers(2**31)))
    cv2.randn(out.reshape(-1, 1), 0.0, 1.0)  # as one channel: a 3-channel array would get σ in its first only
    return out


def pink(n: int, rng: np.random.Generator) -> np.ndarray:
    """Unit-RMS pink (1/f) noise, Kellet's filter."""
    from scipy import signal

    b, a = [0.049922035, -0.095993537, 0.050612699, -0.004408786], [1, -2.494956002, 2.017265875, -0.522189400]
    out = signal.lfilter(b, a, rng.normal(0, 1, n))
    return out / (np.std(out) + 1e-12)
