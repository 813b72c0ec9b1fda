"""The head camera: a TinyRenderer RGB-D camera above and behind the robot, looking steeply down at the table.

Pose, field of view and lighting are jittered per episode (from the scene's generator) so that no
two scenes are lit or framed identically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

NEAR, FAR = 0.05, 4.0


@dataclass
class HeadCamera:
    """A pinhole camera with pybullet's software renderer and per-episode lighting."""

    client: int
    width: int
    height: int
    eye: np.ndarray
    target: np.ndarray
    fov_deg: float
    light_direction: np.ndarray
    light_colour: np.ndarray
    ambient: float
    diffuse: float
    specular: float

    @classmethod
    def random(cls, client: int, rng: np.random.Generator, width: int, height: int) -> HeadCamera:
        """A humanoid head camera 0.9 m above the table and 0.4 m behind the workspace, looking down at
        about 62°, jittered by a few cm; its field of view frames the workspace in the centred square
        crop the backbones see.

        (Until 0.1 it sat 0.66 m high and 0.62 m back, looking down at 45° with a 50–55° field of view:
        the workspace filled a third of the crop's height and a 4 cm object covered 10 × 7 pixels of
        the 224 × 224 input, half the area it covers now. docs/simulator.md gives the measured effect.)
        """
        eye = np.array([-0.40, 0.0, 0.90]) + rng.normal(0, [0.02, 0.025, 0.02])
        target = np.array([0.07, 0.0, 0.0]) + rng.normal(0, [0.015, 0.015, 0.0])
        light = np.array([rng.uniform(-1.0, 0.6), rng.uniform(-1.0, 1.0), rng.uniform(1.5, 3.0)])
        warmth = rng.uniform(-0.08, 0.08)
        return cls(
            client=client,
            width=width,
            height=height,
            eye=eye,
            target=target,
            fov_deg=float(rng.uniform(41, 43)),
            light_direction=light,
            light_colour=np.clip(np.array([1 + warmth, 1.0, 1 - warmth]), 0, 1),
            ambient=float(rng.uniform(0.45, 0.65)),
            diffuse=float(rng.uniform(0.4, 0.6)),
            specular=float(rng.uniform(0.05, 0.25)),
        )

    def __post_init__(self) -> None:
        self.view = pb.computeViewMatrix(self.eye.tolist(), self.target.tolist(), [0, 0, 1])
        self.projection = pb.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height, NEAR, FAR)

    @property
    def focal_px(self) -> float:
        """The focal length in pixels (``fov_deg`` is vertical, as pybullet takes it)."""
        return self.height / 2 / float(np.tan(np.radians(self.fov_deg) / 2))

    def capture(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The renderer's exact image of the current scene: RGB uint8 [H,W,3], depth float32 metres, body ids
        per pixel (-1 background). The sensor model (:class:`~clue_ai.sim.noise.CameraSensor`) comes after."""
        _, _, rgba, depth, seg = pb.getCameraImage(
            self.width,
            self.height,
            self.view,
            self.projection,
            shadow=1,
            lightDirection=self.light_direction.tolist(),
            lightColor=self.light_colour.tolist(),
            lightAmbientCoeff=self.ambient,
            lightDiffuseCoeff=self.diffuse,
            lightSpecularCoeff=self.specular,
            renderer=pb.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[..., :3]
        buffer = np.asarray(depth, dtype=np.float32).reshape(self.height, self.width)
        metres = FAR * NEAR / (FAR - (FAR - NEAR) * buffer)
        seg = np.asarray(seg, dtype=np.int32).reshape(self.height, self.width)
        # low bits carry the body id; -1 is background
        bodies = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        return np.ascontiguousarray(rgb), metres, bodies

    def project(self, point: np.ndarray) -> tuple[float, float, bool]:
        """Pixel coordinates of a world point and whether it lies inside the image in front of the camera."""
        view = np.array(self.view).reshape(4, 4).T
        proj = np.array(self.projection).reshape(4, 4).T
        clip = proj @ view @ np.append(point, 1.0)
        if clip[3] <= 0:
            return 0.0, 0.0, False
        ndc = clip[:3] / clip[3]
        u = (ndc[0] + 1) / 2 * self.width
        v = (1 - ndc[1]) / 2 * self.height
        return float(u), float(v), bool(0 <= u < self.width and 0 <= v < self.height)
