"""One simulated episode, in memory: build the scene, run it with every sensor, judge it, synthesise the audio.

A run whose physics does not produce the intended outcome is discarded and re-simulated from the next
attempt seed (derived from the episode seed), so the result depends only on the episode seed. The order
within an attempt: simulate (snapshotting the scene at each camera instant) until the outcome can be
judged, judge, draw the recording's extent (``timing``), simulate on if the recording needs it, render
the frames it keeps, then apply the sensor models (``noise``) and synthesise the audio.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clue_ai import __version__
from clue_ai.data import Episode
from clue_ai.errors import ConfigError, SimulationError
from clue_ai.sim.audio import SAMPLE_RATE, synthesise
from clue_ai.sim.camera import HeadCamera
from clue_ai.sim.noise import CameraSensor, SensorNoise, gripper_readings
from clue_ai.sim.scenarios import CLASSES, INTERVENING, TASKS, Rejected, Scenario, build
from clue_ai.sim.sensors import Recorder, Recording
from clue_ai.sim.timing import Timing, false_alarm
from clue_ai.sim.world import World

MAX_ATTEMPTS = 30  # FCA and SPC accept 40-60 % of attempts; 30 leave failure odds below 1e-6 per episode


@dataclass(frozen=True)
class SimConfig:
    """Sensor and physics settings shared by every episode of a dataset."""

    width: int = 640
    height: int = 480
    camera_hz: float = 1.0
    proprio_hz: float = 100.0
    sample_rate: int = SAMPLE_RATE
    timestep: float = 1 / 240
    contact_every: int = 2
    depth: bool = True
    clean: bool = False  # no sensor models: the physics' exact signals (for debugging)

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"image size {self.width}x{self.height} is too small (at least 16x16)")
        if not 0 < self.camera_hz <= 30:
            raise ConfigError(f"camera rate {self.camera_hz} Hz must be in (0, 30]")
        if self.contact_every < 1:
            raise ConfigError("contacts must be read at least every step (contact_every >= 1)")


def simulate_episode(
    label: str, seed: int, episode_id: str = "ep", task: str | None = None, config: SimConfig | None = None
) -> Episode:
    """Simulate one episode of class ``label`` (task drawn from the class's tasks unless given)."""
    config = config or SimConfig()
    if label not in CLASSES:
        raise ConfigError(f"unknown class {label!r}; choose from {CLASSES}")
    if task is not None and task not in TASKS[label]:
        raise ConfigError(f"class {label} has no task {task!r}; its tasks are {TASKS[label]}")
    seeds = np.random.SeedSequence(seed).spawn(MAX_ATTEMPTS)
    rejections = []
    for attempt, child in enumerate(seeds):
        rng = np.random.default_rng(child)
        chosen = task or str(rng.choice(TASKS[label]))
        try:
            return _attempt(label, chosen, rng, episode_id, config, seed, attempt, rejections)
        except Rejected as why:
            rejections.append(str(why))
    raise SimulationError(
        f"episode {episode_id} ({label}, {task or 'any task'}, seed {seed}): none of {MAX_ATTEMPTS} attempts "
        f"produced the intended outcome (the last: {rejections[-1]}); the seed decides every attempt, so choose "
        "another one"
    )


def _attempt(label, task, rng, episode_id, config: SimConfig, seed, attempt, rejections) -> Episode:
    world = World(rng, config.timestep)
    try:
        scenario = build(world, rng, label, task)
        camera = HeadCamera.random(world.client, rng, config.width, config.height)
        recorder = Recorder(
            world,
            camera,
            scenario.gripper,
            rng,
            config.camera_hz,
            config.proprio_hz,
            config.contact_every,
            scenario.watch,
        )
        recorder.hands += [hand for hand in (scenario.agent, scenario.passer_by) if hand is not None]
        recorder.triggers = sorted(scenario.triggers, key=lambda item: item[0])
        decided = scenario.decided if scenario.decided is not None else scenario.end + float(rng.uniform(0.8, 2.0))
        recorder.run(decided, scenario.probe)
        if label in INTERVENING:
            recorder.rec.final_visible = recorder.visible_now()
        outcome = scenario.judge(recorder.rec)
        if label == "SAFE":
            marker = false_alarm(scenario.start, scenario.end, rng)
        elif outcome.anomaly_time is None or outcome.effect_time is None:
            raise Rejected("the anomaly's timing could not be measured")
        else:
            marker = outcome.effect_time
        times = Timing(frame_period_s=1.0 / config.camera_hz).draw(marker, rng)
        if times.sim_end > recorder.time:
            recorder.run(times.sim_end, scenario.probe)
        recorder.render(times.sim_end)
        return _episode(label, task, episode_id, config, seed, attempt, rejections, scenario, recorder, outcome, times)
    finally:
        world.close()


def _episode(label, task, episode_id, config, seed, attempt, rejections, scenario: Scenario, recorder, outcome, times):
    """Put the recording together on its own clock: the lead-in, the sensor models, the audio."""
    rec: Recording = recorder.rec
    rng = recorder.rng
    noise = SensorNoise.clean() if config.clean else SensorNoise()
    lead = times.lead_in
    depth_rng = np.random.default_rng(np.random.SeedSequence([seed, attempt, 0xDE]))  # apart: see CameraSensor
    camera = CameraSensor(noise.camera, rng, noise.enabled, recorder.camera.focal_px, depth_rng)
    n_lead = round(lead * config.camera_hz)  # the scene at rest before t = 0 of the simulation
    raw_frames = [rec.frames[0]] * n_lead + rec.frames
    frames = np.stack([camera.rgb(frame) for frame in raw_frames])
    depth = np.stack([camera.depth_mm(d) for d in [rec.depth[0]] * n_lead + rec.depth]) if config.depth else None
    frame_times = np.concatenate([np.arange(n_lead) / config.camera_hz, np.array(rec.frame_times) + lead])
    sim_times = np.array(rec.proprio_times)
    kept = sim_times <= times.sim_end + 1e-9
    raw = np.array(rec.proprio)[kept]
    n_pre = int(np.floor(lead * config.proprio_hz + 1e-9))
    proprio_times = np.concatenate([np.arange(n_pre) / config.proprio_hz, sim_times[kept] + lead])
    raw = np.concatenate([np.repeat(raw[:1], n_pre, axis=0), raw])
    if noise.enabled:
        proprio_times, proprio = gripper_readings(proprio_times, raw, noise.gripper, rng)
    else:
        proprio = raw.astype(np.float32)
    audio = synthesise(
        rec, times.duration, rng, config.sample_rate, offset=lead, noise=noise.microphone if noise.enabled else None
    )
    meta = {
        "source": "clue-ai-sim",
        "generator_version": __version__,
        "seed": int(seed),
        "attempt": attempt,
        "rejected_attempts": rejections,
        "scene": {
            **scenario.world.scene,
            "camera": _camera_meta(recorder.camera),
            "objects": scenario.objects,
            "objects_at_t0": len(scenario.objects),
            "params": scenario.params,
        },
        "physics": {
            "timestep_s": config.timestep,
            "steps": rec.steps,
            "contact_every": config.contact_every,
            "impacts": len(rec.impacts),
        },
        "recording": {
            "lead_in_s": lead,
            "marker": "false-alarm" if label == "SAFE" else "effect",
            "marker_sim_s": round(times.marker, 4),
            "detection_delay_s": round(times.delay, 4),
            "tail_s": round(times.tail, 4),
            "sensor_models": noise.enabled,
        },
        "robot": {
            "actions": [[round(t + lead, 3), name] for t, name in scenario.gripper.log if t <= times.sim_end],
            "grasps": [
                {**event, "time": round(event["time"] + lead, 4)}
                for event in scenario.gripper.grasp_events
                if event["time"] <= times.sim_end
            ],
            "grip_force_limit_n": scenario.gripper.grip_force,
            "variation": scenario.variation,
        },
        "agent": None
        if scenario.agent is None
        else {
            "grabs": [{**g, "time": round(g["time"] + lead, 4)} for g in scenario.agent.grabs],
            "actions": [[round(t + lead, 3), n] for t, n in scenario.agent.log],
        },
        "visible_px": {name: [counts[0]] * n_lead + counts for name, counts in rec.visible.items()},
        "outcome": {
            "anomaly_time": None if outcome.anomaly_time is None else outcome.anomaly_time + lead,
            "effect_time": None if outcome.effect_time is None else outcome.effect_time + lead,
            **outcome.facts,
        },
    }
    return Episode(
        id=episode_id,
        label=label,
        task=task,
        frames=frames,
        frame_times=frame_times,
        depth=depth,
        audio=audio,
        sample_rate=config.sample_rate,
        proprio=proprio,
        proprio_times=proprio_times,
        anomaly_time=None if label == "SAFE" else outcome.anomaly_time + lead,
        detection_time=times.identification,
        meta=meta,
    )


def _camera_meta(camera: HeadCamera) -> dict:
    return {
        "eye": camera.eye.round(4).tolist(),
        "target": camera.target.round(4).tolist(),
        "fov_deg": round(camera.fov_deg, 3),
        "light_direction": camera.light_direction.round(3).tolist(),
        "ambient": round(camera.ambient, 3),
        "diffuse": round(camera.diffuse, 3),
    }
