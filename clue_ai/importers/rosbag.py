"""Import ROS bags (ROS1 ``.bag`` files; ROS2 bag folders with ``metadata.yaml``, sqlite3 or mcap) with ``rosbags``.

One bag is one episode. Three topics are read, each optional (an omitted topic leaves its stream absent):

* camera: ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) or ``sensor_msgs/CompressedImage``;
* microphone: ``audio_common_msgs/AudioData`` (raw bytes: the rate and format come from the options or an
  ``audio_common_msgs/AudioInfo`` topic) or ``AudioDataStamped``; PCM formats or MP3 (audio_capture's default);
* gripper: ``baxter_core_msgs/EndEffectorState`` (position 0..100 -> openness 0..1, force times
  ``force_scale``) or ``sensor_msgs/JointState`` (named finger joints; openness normalised over ``joint_range``).

Times come from message headers (``time_source="header"``; a zero stamp falls back to the bag's receive
time) or the receive time (``"bag"``), and are made relative to the earliest stream start.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import soundfile as sf
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as ReaderError1
from rosbags.rosbag2 import ReaderError as ReaderError2

from clue_ai.data import Episode, images
from clue_ai.errors import ConfigError, DataError, Problem
from clue_ai.importers.common import (
    ImportPlan,
    Job,
    LabelRow,
    LazyImages,
    downmix,
    episode_id,
    place_audio,
    read_labels_csv,
    strictly_increasing,
    to_rgb,
)
from clue_ai.importers.ros_types import fill_missing, typestore

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
AUDIO_TYPES = ("audio_common_msgs/msg/AudioData", "audio_common_msgs/msg/AudioDataStamped")
AUDIO_INFO_TYPES = ("audio_common_msgs/msg/AudioInfo",)
GRIPPER_TYPES = ("baxter_core_msgs/msg/EndEffectorState", "sensor_msgs/msg/JointState")
ROLE_TYPES = {"image": IMAGE_TYPES, "audio": AUDIO_TYPES, "audio_info": AUDIO_INFO_TYPES, "gripper": GRIPPER_TYPES}

ENCODINGS = {"rgb8": (3, "rgb"), "bgr8": (3, "bgr"), "rgba8": (4, "rgb"), "bgra8": (4, "bgr"), "mono8": (1, "rgb")}
PCM_FORMATS = {
    "U8": "u1",
    "S8": "i1",
    "S16LE": "<i2",
    "S16BE": ">i2",
    "S32LE": "<i4",
    "S32BE": ">i4",
    "F32LE": "<f4",
    "F32BE": ">f4",
}
AUDIO_FORMATS = (*PCM_FORMATS, "MP3")
DEFAULT_JOINT_RANGE = (0.0, 0.04)
"""Finger joint position (m) at closed and fully open: one Franka Panda finger. Baxter's electric gripper
``l_finger_joint`` spans 0 .. 0.020833 and its mirrored ``r_finger_joint`` the negative range."""
OPENNESS_SLACK = 1e-3


@dataclass(frozen=True)
class BagOptions:
    """How to read the bags: topics, audio encoding, gripper conversion, clock."""

    image_topic: str | None = None
    audio_topic: str | None = None
    gripper_topic: str | None = None
    audio_info_topic: str | None = None
    audio_rate: int | None = None
    audio_format: str | None = None
    audio_channels: int = 1
    gripper_joints: tuple[str, ...] = ()
    joint_range: tuple[float, float] = DEFAULT_JOINT_RANGE
    force_scale: float = 1.0
    time_source: str = "header"
    frame_stride: int = 1

    def topics(self) -> dict[str, str]:
        roles = {
            "image": self.image_topic,
            "audio": self.audio_topic,
            "audio_info": self.audio_info_topic,
            "gripper": self.gripper_topic,
        }
        return {role: topic for role, topic in roles.items() if topic}


# ---------------------------------------------------------------------------------------------
# Opening bags
# ---------------------------------------------------------------------------------------------


def bag_path(path: Path) -> Path:
    """The path rosbags opens: a ROS1 ``.bag`` file or a ROS2 folder (a ``.db3``/``.mcap`` inside one is accepted)."""
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    if path.is_file() and path.suffix == ".bag":
        return path
    if path.is_dir() and (path / "metadata.yaml").is_file():
        return path
    if not path.exists():
        raise DataError(Problem("bag does not exist", file=str(path)))
    raise DataError(Problem("not a ROS1 .bag file or a ROS2 bag folder with metadata.yaml", file=str(path)))


@contextmanager
def open_bag(path: Path) -> Iterator[AnyReader]:
    """An open reader whose typestore has the bag's own definitions plus the shipped ones."""
    path = bag_path(path)
    fallback = typestore(ros1=path.suffix == ".bag")
    reader = AnyReader([path], default_typestore=fallback)
    try:
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError) as error:
        raise DataError(Problem(f"cannot open bag: {error}", file=str(path))) from None
    try:
        fill_missing(reader.typestore, fallback)
        yield reader
    finally:
        reader.close()


def _short(msgtype: str | None) -> str:
    return (msgtype or "mixed types").replace("/msg/", "/")


def check_topics(reader: AnyReader, path: Path, options: BagOptions) -> dict[str, str]:
    """Each requested topic's message type; a missing or mistyped topic is an error listing the bag's topics."""
    available = {name: info.msgtype for name, info in reader.topics.items()}
    listing = ", ".join(f"{name} ({_short(t)})" for name, t in sorted(available.items())) or "none"
    found = {}
    for role, topic in options.topics().items():
        flag = f"--{role.replace('_', '-')}-topic"
        if topic not in available:
            raise DataError(Problem(f"{flag} {topic} is not in the bag; its topics are: {listing}", file=str(path)))
        if available[topic] not in ROLE_TYPES[role]:
            wanted = " or ".join(_short(t) for t in ROLE_TYPES[role])
            raise DataError(
                Problem(
                    f"{flag} {topic} carries {_short(available[topic])}, expected {wanted}; "
                    f"the bag's topics are: {listing}",
                    file=str(path),
                )
            )
        found[role] = available[topic]
    return found


def _messages(reader: AnyReader, topic: str) -> Iterator[tuple[int, Any, int]]:
    """``(receive time ns, message, index)`` of one topic, in bag order; a damaged bag is a clear error."""
    connections = [c for c in reader.connections if c.topic == topic]
    try:
        for index, (connection, stamp, raw) in enumerate(reader.messages(connections=connections)):
            yield stamp, reader.deserialize(raw, connection.msgtype), index
    except (AnyReaderError, ReaderError1, ReaderError2) as error:
        raise DataError(Problem(f"cannot read {topic}: {error}", file=str(reader.paths[0]))) from None


def _first_message(reader: AnyReader, topic: str) -> Any | None:
    return next((msg for _, msg, _ in _messages(reader, topic)), None)


# ---------------------------------------------------------------------------------------------
# Planning
# ---------------------------------------------------------------------------------------------


def plan_rosbag(
    bags: list[str | Path],
    options: BagOptions,
    *,
    label: str | None = None,
    labels_csv: str | Path | None = None,
    task: str = "unknown",
    classes: list[str] | None = None,
) -> ImportPlan:
    """Check every bag's topics and label before anything is written; one job per bag."""
    if not options.topics().keys() - {"audio_info"}:
        raise ConfigError("give at least one of --image-topic, --audio-topic, --gripper-topic")
    if options.audio_format is not None and options.audio_format.upper() not in AUDIO_FORMATS:
        raise ConfigError(f"--audio-format must be one of {list(AUDIO_FORMATS)}, got {options.audio_format!r}")
    if options.time_source not in ("header", "bag"):
        raise ConfigError(f"--time-source must be header or bag, got {options.time_source!r}")
    low, high = options.joint_range
    if not high > low:
        raise ConfigError(f"--joint-range needs closed < open, got {low}:{high}")
    if options.frame_stride < 1:
        raise ConfigError("--frame-stride must be at least 1")
    if options.audio_topic and not options.audio_info_topic and None in (options.audio_rate, options.audio_format):
        raise ConfigError(
            f"{options.audio_topic} carries raw bytes: give --audio-rate and --audio-format, or --audio-info-topic"
        )
    if not bags:
        raise ConfigError("give at least one bag")
    table = read_labels_csv(Path(labels_csv)) if labels_csv is not None else {}
    plan = ImportPlan(
        importer=__name__,
        source="ROS bag",
        path=", ".join(str(Path(b).resolve()) for b in bags),
        options={
            **{k: v for k, v in options.__dict__.items() if k not in ("gripper_joints", "joint_range")},
            "gripper_joints": list(options.gripper_joints),
            "joint_range": list(options.joint_range),
            "label": label,
            "labels_csv": None if labels_csv is None else str(labels_csv),
            "task": task,
        },
        classes=classes,
        jobs=[],
        sensors={role: {"topic": topic} for role, topic in options.topics().items()},
    )
    for bag in map(Path, bags):
        row = table.get(bag.name) or table.get(bag.stem) or (LabelRow(label) if label else None)
        if row is None:
            where = f"not in {labels_csv} and " if labels_csv else ""
            raise DataError(Problem(f"no label for this bag: {where}no --label given", file=str(bag)))
        with open_bag(bag) as reader:
            types = check_topics(reader, bag, options)
            if types.get("gripper") == "sensor_msgs/msg/JointState":
                _check_joints(_first_message(reader, options.gripper_topic), options, bag)
            streams = [topic for role, topic in options.topics().items() if role != "audio_info"]
            if not any(reader.topics[topic].msgcount for topic in streams):
                plan.bad.append((str(bag), f"none of the requested topics ({', '.join(streams)}) holds a message"))
                continue
        plan.jobs.append(
            Job(
                id=episode_id(bag.stem if bag.suffix == ".bag" else bag.name),
                label=row.label,
                source=str(bag),
                build=partial(_build_episode, bag, options, row, row.task or task, types),
            )
        )
    return plan


def _check_joints(first: Any | None, options: BagOptions, bag: Path) -> None:
    names = list(first.name) if first is not None else []
    if not options.gripper_joints:
        raise ConfigError(
            f"{options.gripper_topic} is a JointState: name the finger joint(s) with --gripper-joints "
            f"(its joints: {', '.join(names) or 'none'})"
        )
    missing = [j for j in options.gripper_joints if j not in names]
    if first is not None and missing:
        raise DataError(
            Problem(
                f"--gripper-joints {missing} not in {options.gripper_topic}; its joints: {', '.join(names)}",
                file=str(bag),
            )
        )


# ---------------------------------------------------------------------------------------------
# Decoding
# ---------------------------------------------------------------------------------------------


def _stamp(msg: Any, received_ns: int, options: BagOptions, header_of: str | None = "header") -> tuple[float, bool]:
    """Seconds of one message, and whether it fell back to the receive time for lack of a stamp."""
    received = received_ns * 1e-9
    if options.time_source == "bag" or header_of is None:
        return received, False
    stamp = msg.header.stamp if header_of == "header" else getattr(msg, header_of)
    seconds = stamp.sec + stamp.nanosec * 1e-9
    return (seconds, False) if seconds > 0 else (received, True)


def decode_image(item: tuple[str, Any], where: str) -> np.ndarray:
    """A stored Image or CompressedImage payload as RGB uint8."""
    kind, msg = item
    if kind == "compressed":
        image, why = images.decode(bytes(msg.data))
        if image is None:
            raise DataError(Problem(f"{why} (compressed, format {msg.format!r})", file=where))
        return to_rgb(image, "bgr", where)
    if msg.encoding not in ENCODINGS:
        raise DataError(
            Problem(f"image encoding {msg.encoding!r} is not supported; supported: {', '.join(ENCODINGS)}", file=where)
        )
    channels, order = ENCODINGS[msg.encoding]
    data = np.asarray(msg.data, dtype=np.uint8)
    row = msg.width * channels
    if msg.step < row or data.size < msg.step * msg.height:
        raise DataError(
            Problem(
                f"image data ({data.size} bytes, step {msg.step}) too short for {msg.width}x{msg.height}", file=where
            )
        )
    pixels = (
        data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row].reshape(msg.height, msg.width, channels)
    )
    return to_rgb(pixels, order, where)


def decode_audio(payload: bytes, rate: int, fmt: str, channels: int, where: str) -> tuple[np.ndarray, int, str | None]:
    """Concatenated AudioData bytes as mono float32 in -1..1; a RIFF stream or MP3 is decoded by libsndfile."""
    if payload[:4] == b"RIFF" or fmt == "MP3":
        try:
            samples, rate = sf.read(io.BytesIO(payload), dtype="float32", always_2d=True)
        except (sf.LibsndfileError, RuntimeError, ValueError) as error:
            raise DataError(Problem(f"cannot decode the audio stream: {error}", file=where)) from None
    else:
        dtype = np.dtype(PCM_FORMATS[fmt])
        frame = dtype.itemsize * channels
        usable = len(payload) - len(payload) % frame
        values = np.frombuffer(payload[:usable], dtype=dtype).reshape(-1, channels).astype(np.float64)
        if dtype.kind == "u":
            values = values / 128.0 - 1.0
        elif dtype.kind == "i":
            values = values / float(2 ** (8 * dtype.itemsize - 1))
        samples = values.astype(np.float32)
    if not len(samples):
        raise DataError(Problem("audio topic holds no samples", file=where))
    mono, note = downmix(samples, where)
    return mono, int(rate), note


def _audio_encoding(reader: AnyReader, options: BagOptions, where: str) -> tuple[int, str, int]:
    """Rate, format and channel count: the options win, else the AudioInfo topic."""
    rate, fmt, channels = options.audio_rate, options.audio_format, options.audio_channels
    if options.audio_info_topic and (rate is None or fmt is None):
        info = _first_message(reader, options.audio_info_topic)
        if info is None:
            raise DataError(Problem(f"{options.audio_info_topic} holds no AudioInfo message", file=where))
        rate = rate or int(info.sample_rate)
        coding = str(info.coding_format).strip().upper()
        fmt = fmt or ("MP3" if coding == "MP3" else str(info.sample_format).strip().upper())
        channels = int(info.channels) or channels
    if rate is None or fmt is None:
        raise DataError(
            Problem(
                f"{options.audio_topic} carries raw bytes: give --audio-rate and --audio-format, or --audio-info-topic",
                file=where,
            )
        )
    fmt = fmt.upper()
    if fmt not in AUDIO_FORMATS:
        raise DataError(
            Problem(f"audio format {fmt!r} is not supported; supported: {', '.join(AUDIO_FORMATS)}", file=where)
        )
    return int(rate), fmt, int(channels)


@dataclass
class _Stream:
    """One topic's samples as read: times (s), payloads, and how many fell back to the receive time."""

    times: list[float] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    fallbacks: int = 0


@dataclass
class _Streams:
    """Everything read from one bag before it is put on the episode clock."""

    frames: _Stream = field(default_factory=_Stream)
    audio: _Stream = field(default_factory=_Stream)
    gripper: _Stream = field(default_factory=_Stream)
    audio_encoding: tuple[int, str, int] | None = None
    ignored: int = 0  # JointState messages without the gripper joints


def _gripper_sample(msg: Any, msgtype: str, options: BagOptions) -> tuple[float, float] | None:
    """(openness unclipped, force in the scaled unit), or None for a JointState without the chosen joints."""
    if msgtype == "baxter_core_msgs/msg/EndEffectorState":
        return float(msg.position) / 100.0, float(msg.force) * options.force_scale
    names = list(msg.name)
    if any(j not in names for j in options.gripper_joints):
        return None
    index = [names.index(j) for j in options.gripper_joints]
    low, high = options.joint_range
    openness = float(np.mean([(msg.position[i] - low) / (high - low) for i in index]))
    effort = np.asarray(msg.effort, dtype=np.float64)
    force = float(np.mean(np.abs(effort[index]))) * options.force_scale if len(effort) == len(names) else 0.0
    return openness, force


def _read_streams(bag: Path, options: BagOptions, types: dict[str, str]) -> _Streams:
    """One pass per requested topic, keeping image payloads undecoded and gripper samples converted."""
    streams = _Streams()
    with open_bag(bag) as reader:
        if options.image_topic:
            kind = "compressed" if types["image"].endswith("CompressedImage") else "raw"
            for received, msg, index in _messages(reader, options.image_topic):
                if index % options.frame_stride == 0:
                    _append(streams.frames, _stamp(msg, received, options), (index, (kind, msg)))
        if options.audio_topic:
            streams.audio_encoding = _audio_encoding(reader, options, str(bag))
            stamped = types["audio"].endswith("Stamped")
            for received, msg, _ in _messages(reader, options.audio_topic):
                stamp = _stamp(msg, received, options, "header" if stamped else None)
                _append(streams.audio, stamp, bytes((msg.audio if stamped else msg).data))
        if options.gripper_topic:
            clock = "timestamp" if types["gripper"] == "baxter_core_msgs/msg/EndEffectorState" else "header"
            for received, msg, _ in _messages(reader, options.gripper_topic):
                sample = _gripper_sample(msg, types["gripper"], options)
                if sample is None:
                    streams.ignored += 1
                else:
                    _append(streams.gripper, _stamp(msg, received, options, clock), sample)
    return streams


def _append(stream: _Stream, stamp: tuple[float, bool], value: Any) -> None:
    stream.times.append(stamp[0])
    stream.values.append(value)
    stream.fallbacks += stamp[1]


def _build_episode(bag: Path, options: BagOptions, row: LabelRow, task: str, types: dict[str, str]) -> Episode:
    """Read one bag's streams into an episode on one clock (frames decoded lazily from the kept payloads)."""
    where = str(bag)
    streams = _read_streams(bag, options, types)
    frames, audio, gripper = streams.frames, streams.audio, streams.gripper
    notes: list[str] = []
    if streams.ignored:
        notes.append(f"{streams.ignored} {options.gripper_topic} message(s) without the gripper joints ignored")
    for name, stream, topic in (
        ("image", frames, options.image_topic),
        ("audio", audio, options.audio_topic),
        ("gripper", gripper, options.gripper_topic),
    ):
        if topic and not stream.times:
            notes.append(f"{topic} has no messages: no {name} stream")
        if stream.fallbacks:
            notes.append(f"{stream.fallbacks} {topic} message(s) had no header stamp: receive time used")
    starts = [min(s.times) for s in (frames, audio, gripper) if s.times]
    if not starts:
        raise DataError(Problem("none of the requested topics holds a message", file=where))
    origin = float(min(starts))
    meta: dict[str, Any] = {
        "source": "rosbag",
        "bag": where,
        "topics": options.topics(),
        "types": {role: _short(t) for role, t in types.items()},
        "time_origin": origin,
        "time_source": options.time_source,
    }

    frame_stack = frame_times = None
    if frames.times:
        order, dropped = strictly_increasing(np.asarray(frames.times))
        if dropped:
            notes.append(f"{dropped} frame(s) with a repeated timestamp dropped")
        frame_times = np.asarray(frames.times)[order] - origin

        def describe(item: tuple[int, Any]) -> str:
            return f"{where} {options.image_topic} message {item[0]}"

        frame_stack = LazyImages(
            [frames.values[i] for i in order], lambda item: decode_image(item[1], describe(item)), describe
        )

    waveform = rate = None
    if audio.times:
        encoding = streams.audio_encoding
        waveform, rate, note = decode_audio(b"".join(audio.values), *encoding, f"{where} {options.audio_topic}")
        notes += [note] if note else []
        waveform, note = place_audio(waveform, rate, min(audio.times) - origin)
        notes += [note] if note else []
        meta["audio_encoding"] = dict(zip(("rate", "format", "channels"), encoding, strict=True))

    proprio = proprio_times = None
    if gripper.times:
        order, dropped = strictly_increasing(np.asarray(gripper.times))
        if dropped:
            notes.append(f"{dropped} gripper sample(s) with a repeated timestamp dropped")
        proprio = np.asarray(gripper.values, dtype=np.float64)[order]
        outside = int(np.sum((proprio[:, 0] < -OPENNESS_SLACK) | (proprio[:, 0] > 1 + OPENNESS_SLACK)))
        if outside:
            notes.append(f"{outside} gripper openness value(s) outside 0..1 clipped (check --joint-range)")
        proprio[:, 0] = np.clip(proprio[:, 0], 0.0, 1.0)
        proprio = proprio.astype(np.float32)
        proprio_times = np.asarray(gripper.times)[order] - origin
        meta["gripper"] = {"force_scale": options.force_scale, "joints": list(options.gripper_joints) or None}
        if types["gripper"] == "sensor_msgs/msg/JointState":
            meta["gripper"]["joint_range"] = list(options.joint_range)

    meta["notes"] = notes
    return Episode(
        id=episode_id(bag.stem if bag.suffix == ".bag" else bag.name),
        label=row.label,
        task=task,
        frames=frame_stack,
        frame_times=frame_times,
        audio=waveform,
        sample_rate=rate,
        proprio=proprio,
        proprio_times=proprio_times,
        anomaly_time=row.anomaly_time,
        detection_time=row.detection_time,
        meta=meta,
    )
