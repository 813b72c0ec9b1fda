"""The native on-disk dataset format: what the simulator writes and every importer converts to.

Layout (format version 1)::

    DATASET/
      dataset.yaml            name, classes, sensor rates, provenance, format version, fingerprint
      <episode id>/
        meta.json             id, label, task, modalities, anomaly/detection time, stream shapes, meta
        frames.csv            time,file   one row per RGB frame, ascending time
        frames/000000.png     RGB frames (PNG lossless by default, or JPEG)
        depth/000000.png      optional depth, uint16 millimetres, same timestamps as frames
        audio.wav             mono float32 waveform
        proprio.csv           time,openness,force

``meta.json`` is written last, into a hidden staging folder that is renamed into place, so a
folder named after an episode is always complete: an interrupted write leaves only a
``.partial-*`` folder, which a resumed writer removes. Finalising writes ``manifest.json`` (every
file's size, mtime and hash, see :mod:`clue_ai.data.manifest`) and then the fingerprint into
``dataset.yaml``: a dataset without a fingerprint is unfinalised. Opening verifies the files against
the manifest (one ``stat`` per file); reading is otherwise lazy: frames are decoded only when indexed.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import shutil
import uuid
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import soundfile as sf
import yaml
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, ValidationError, field_validator
from scipy.io import wavfile

from clue_ai import atomic
from clue_ai.data import images, manifest
from clue_ai.data.episode import MODALITIES, Episode
from clue_ai.data.validate import episode_problems, label_message
from clue_ai.errors import DataError, Problem
from clue_ai.owned import refuse_link

FORMAT_NAME = "clue-ai-native"
FORMAT_VERSION = 1
DATASET_FILE = "dataset.yaml"
META_FILE = "meta.json"
FRAMES_INDEX = "frames.csv"
AUDIO_FILE = "audio.wav"
PROPRIO_FILE = "proprio.csv"
PARTIAL_PREFIX = ".partial-"

FIELD_FILES = {
    "id": META_FILE,
    "label": META_FILE,
    "task": META_FILE,
    "anomaly_time": META_FILE,
    "detection_time": META_FILE,
    "frames": "frames/",
    "frame_times": FRAMES_INDEX,
    "depth": "depth/",
    "audio": AUDIO_FILE,
    "sample_rate": AUDIO_FILE,
    "proprio": PROPRIO_FILE,
    "proprio_times": PROPRIO_FILE,
}
"""Which file holds each Episode field, so problems found in memory name the file on disk."""

FRAME_CODECS = {"png": ".png", "jpg": ".jpg"}
FRAME_FILE = re.compile(r"^frames/[^/]+\.(png|jpg)$")
"""A ``frames.csv`` file cell: a stored frame inside the episode's ``frames/`` folder."""
AUDIO_SUBTYPES = ("FLOAT", "PCM_24", "PCM_16")
"""WAV sample formats: FLOAT is lossless for float32 waveforms; PCM_16 halves the size."""


SENSOR_SETTING_TYPES: dict[str, tuple[type, ...]] = {
    "rate_hz": (int, float),
    "sample_rate": (int,),
    "width": (int,),
    "height": (int,),
}
"""Sensor settings in ``dataset.yaml`` that have a meaning (and a type) for the checks; others are free-form."""


class DatasetInfo(BaseModel):
    """The contents of ``dataset.yaml``."""

    model_config = ConfigDict(extra="forbid")

    format: str = FORMAT_NAME
    format_version: int = FORMAT_VERSION
    name: str = Field(min_length=1)
    classes: list[str] = Field(min_length=1)
    sensors: dict[str, dict[str, Any]] = Field(default_factory=dict)
    provenance: dict[str, Any] = Field(default_factory=dict)
    modalities: dict[str, StrictInt] | None = None  # episodes carrying each stream (0: absent), set when finalised
    fingerprint: str | None = None

    @field_validator("classes")
    @classmethod
    def _unique_classes(cls, classes: list[str]) -> list[str]:
        duplicates = sorted({c for c in classes if classes.count(c) > 1})
        if duplicates:
            raise ValueError(f"duplicate class names {duplicates}")
        return classes

    @field_validator("sensors")
    @classmethod
    def _typed_sensor_settings(cls, sensors: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        for sensor, settings in sensors.items():
            for key, kinds in SENSOR_SETTING_TYPES.items():
                value = settings.get(key)
                if value is not None and (isinstance(value, bool) or not isinstance(value, kinds)):
                    names = " or ".join(k.__name__ for k in kinds)
                    raise ValueError(f"{sensor}.{key} must be {names}, got {value!r}")
        return sensors

    @field_validator("format")
    @classmethod
    def _known_format(cls, value: str) -> str:
        if value != FORMAT_NAME:
            raise ValueError(f"not a {FORMAT_NAME} dataset (format: {value!r})")
        return value

    @field_validator("format_version")
    @classmethod
    def _known_version(cls, value: int) -> int:
        if value > FORMAT_VERSION:
            raise ValueError(f"format version {value} is newer than this clue-ai reads ({FORMAT_VERSION})")
        return value


@dataclass(frozen=True)
class EpisodeMeta:
    """What ``meta.json`` says of an episode: enough to split and summarise without loading data."""

    id: str
    label: str
    task: str
    modalities: tuple[str, ...]
    duration: float
    anomaly_time: float | None = None
    detection_time: float | None = None
    streams: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)


def pydantic_problems(error: ValidationError, file: str, episode: str | None = None) -> list[Problem]:
    """Turn a pydantic error into problems that name the file and the field."""
    return [
        Problem(item["msg"], episode=episode, file=file, field=".".join(str(p) for p in item["loc"]) or None)
        for item in error.errors()
    ]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class _FramesStream(_Strict):
    count: StrictInt = Field(ge=0)
    height: StrictInt = Field(gt=0)
    width: StrictInt = Field(gt=0)
    codec: str
    rate_hz: StrictFloat | None = None
    depth: StrictBool = False

    @field_validator("codec")
    @classmethod
    def _known_codec(cls, value: str) -> str:
        if value not in FRAME_CODECS:
            raise ValueError(f"unknown codec {value!r}; expected one of {sorted(FRAME_CODECS)}")
        return value


class _AudioStream(_Strict):
    sample_rate: StrictInt = Field(gt=0)
    samples: StrictInt = Field(ge=0)


class _ProprioStream(_Strict):
    samples: StrictInt = Field(ge=0)
    rate_hz: StrictFloat | None = None


class _Streams(_Strict):
    """``meta.json``'s ``streams``: what the writer recorded of each stream, checked against the files."""

    frames: _FramesStream | None = None
    audio: _AudioStream | None = None
    proprio: _ProprioStream | None = None


class _EpisodeMetaModel(_Strict):
    id: str
    label: str
    task: str
    modalities: list[str]
    duration: StrictFloat = Field(ge=0)
    anomaly_time: StrictFloat | None = None
    detection_time: StrictFloat | None = None
    streams: _Streams = Field(default_factory=_Streams)
    meta: dict[str, Any] = Field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# Lazy frames
# ---------------------------------------------------------------------------------------------


def read_image(path: Path, episode: str, relpath: str, depth: bool = False) -> np.ndarray:
    """Decode one stored image (RGB uint8, or uint16 depth), naming the file when it cannot."""
    if not path.is_file():
        raise DataError(Problem("file is missing", episode=episode, file=relpath))
    image, why = images.decode(path.read_bytes())
    if image is None:
        raise DataError(Problem(why, episode=episode, file=relpath))
    if depth:
        if image.ndim != 2 or image.dtype != np.uint16:
            raise DataError(
                Problem(f"depth must be single-channel uint16, got {image.dtype} {image.shape}", episode, relpath)
            )
        return image
    if image.ndim != 3 or image.shape[2] != 3:
        raise DataError(Problem(f"frame must be 3-channel RGB, got shape {image.shape}", episode, relpath))
    if image.dtype != np.uint8:
        raise DataError(Problem(f"frame must be 8-bit, got {image.dtype}", episode, relpath))
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class LazyFrames:
    """A stack of stored images that decodes frames only when they are indexed.

    Behaves like a read-only ``ndarray`` of ``shape`` for ``len``, integer/slice/array indexing
    and ``np.asarray``; a decoded frame whose shape differs from ``shape`` is a clear error.
    """

    def __init__(self, root: Path, episode: str, files: list[str], shape: tuple[int, ...], depth: bool = False):
        self.root = root
        self.episode = episode
        self.files = files
        self.shape = (len(files), *shape[1:])
        self.dtype = np.dtype(np.uint16 if depth else np.uint8)
        self._depth = depth

    def __len__(self) -> int:
        return len(self.files)

    def _frame(self, i: int) -> np.ndarray:
        relpath = self.files[i]
        image = read_image(self.root / relpath, self.episode, relpath, depth=self._depth)
        if image.shape != self.shape[1:]:
            raise DataError(
                Problem(f"image shape {image.shape} differs from the episode's {self.shape[1:]}", self.episode, relpath)
            )
        return image

    def __getitem__(self, index: Any) -> np.ndarray:
        if isinstance(index, (int, np.integer)):
            return self._frame(range(len(self))[index])
        picked = np.arange(len(self))[index]
        frames = np.empty((len(picked), *self.shape[1:]), dtype=self.dtype)
        for k, i in enumerate(picked):
            frames[k] = self._frame(int(i))
        return frames

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        frames = self[:]
        return frames if dtype is None else frames.astype(dtype)

    def problems(self) -> list[Problem]:
        """Decode every frame and report each one that is missing, corrupt or misshapen."""
        found = []
        for i in range(len(self)):
            try:
                self._frame(i)
            except DataError as error:
                found.extend(error.problems)
        return found


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------


def _json_value(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _write_times_csv(path: Path, header: list[str], columns: list[np.ndarray], formats: list[str]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in zip(*columns, strict=True):
            writer.writerow([fmt % v if fmt else v for fmt, v in zip(formats, row, strict=True)])


def write_wav(path: Path, audio: np.ndarray, sample_rate: int, subtype: str) -> None:
    """Write a mono WAV whose bytes depend only on the samples.

    libsndfile stamps float WAVs with a PEAK chunk holding the time of writing, which would make
    the dataset fingerprint change from run to run; scipy writes IEEE-float WAVs without one.
    """
    if subtype == "FLOAT":
        wavfile.write(path, sample_rate, np.asarray(audio, dtype=np.float32))
    else:
        sf.write(path, audio, sample_rate, subtype=subtype)


def mean_rate(times: np.ndarray | None) -> float | None:
    """Mean sample rate of a timestamp vector; None for fewer than two samples."""
    if times is None or len(times) < 2 or times[-1] <= times[0]:
        return None
    return (len(times) - 1) / float(times[-1] - times[0])


class DatasetWriter:
    """Writes a native dataset one episode at a time; safe to resume and to share across processes.

    ``frame_codec`` png is lossless; jpg (``jpeg_quality``) is several times smaller. ``audio_subtype``
    FLOAT keeps float32 audio exactly; PCM_16 halves the size at 16-bit resolution.
    Create it once in the driving process (it writes ``dataset.yaml``), hand it (it pickles) to
    worker processes that call :meth:`write`, then call :meth:`finalize` to stamp the fingerprint.
    """

    def __init__(
        self,
        root: str | Path,
        name: str,
        classes: list[str],
        sensors: Mapping[str, Any] | None = None,
        provenance: Mapping[str, Any] | None = None,
        frame_codec: str = "png",
        jpeg_quality: int = 95,
        audio_subtype: str = "FLOAT",
        resume: bool = False,
    ):
        if frame_codec not in FRAME_CODECS:
            raise DataError(Problem(f"unknown frame codec {frame_codec!r}; choose from {sorted(FRAME_CODECS)}"))
        self.root = Path(root)
        self.frame_codec = frame_codec
        self.jpeg_quality = int(jpeg_quality)
        if audio_subtype not in AUDIO_SUBTYPES:
            raise DataError(Problem(f"unknown audio subtype {audio_subtype!r}; choose from {list(AUDIO_SUBTYPES)}"))
        self.audio_subtype = audio_subtype
        try:
            self.info = DatasetInfo(
                name=name, classes=list(classes), sensors=dict(sensors or {}), provenance=dict(provenance or {})
            )
        except ValidationError as error:
            raise DataError(pydantic_problems(error, DATASET_FILE)) from None
        existing = self.root / DATASET_FILE
        if existing.exists():
            if not resume:
                raise DataError(
                    Problem(
                        f"{self.root} already holds a dataset; resume it or choose another folder", file=DATASET_FILE
                    )
                )
            old = Dataset.open(self.root).info
            if old.classes != self.info.classes:
                raise DataError(
                    Problem(f"cannot resume: classes {old.classes} differ from {self.info.classes}", file=DATASET_FILE)
                )
        elif self.root.exists() and any(not p.name.startswith(".") for p in self.root.iterdir()):  # hidden: markers
            raise DataError(Problem(f"{self.root} exists, is not empty and holds no {DATASET_FILE}"))
        self.root.mkdir(parents=True, exist_ok=True)
        remove_partials(self.root)
        self._write_info()

    def _write_info(self) -> None:
        write_info(self.root, self.info)

    def complete_ids(self) -> set[str]:
        """Episodes already written in full (their folder exists with its ``meta.json``)."""
        return {p.name for p in self.root.iterdir() if p.is_dir() and (p / META_FILE).is_file()}

    def write(self, episode: Episode, overwrite: bool = False) -> Path:
        """Validate ``episode`` and write it atomically; returns its folder."""
        problems = episode_problems(episode, self.info.classes)
        if problems:
            raise DataError(problems)
        target = self.root / episode.id
        refuse_link(target, "episode folder")
        if target.exists() and not overwrite:
            raise DataError(Problem("episode already exists in the dataset", episode=episode.id))
        staging = self.root / f"{PARTIAL_PREFIX}{episode.id}-{uuid.uuid4().hex[:8]}"
        staging.mkdir()
        try:
            self._write_streams(episode, staging)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        if target.exists():
            shutil.rmtree(target)
        os.replace(staging, target)
        return target

    def _write_streams(self, episode: Episode, folder: Path) -> None:
        streams: dict[str, Any] = {}
        if episode.frames is not None:
            streams["frames"] = self._write_frames(episode, folder)
        if episode.audio is not None:
            audio = np.asarray(episode.audio, dtype=np.float32)
            write_wav(folder / AUDIO_FILE, audio, int(episode.sample_rate), self.audio_subtype)
            streams["audio"] = {"sample_rate": int(episode.sample_rate), "samples": len(audio)}
        if episode.proprio is not None:
            proprio = np.asarray(episode.proprio, dtype=np.float32)
            _write_times_csv(
                folder / PROPRIO_FILE,
                ["time", "openness", "force"],
                [np.asarray(episode.proprio_times, dtype=np.float64), proprio[:, 0], proprio[:, 1]],
                ["%.17g", "%.9g", "%.9g"],
            )
            streams["proprio"] = {"samples": len(proprio), "rate_hz": mean_rate(episode.proprio_times)}
        meta = {
            "id": episode.id,
            "label": episode.label,
            "task": episode.task,
            "modalities": list(episode.modalities),
            "duration": float(episode.duration),
            "anomaly_time": None if episode.anomaly_time is None else float(episode.anomaly_time),
            "detection_time": None if episode.detection_time is None else float(episode.detection_time),
            "streams": streams,
            "meta": episode.meta,
        }
        text = json.dumps(meta, indent=2, sort_keys=True, default=_json_value)
        (folder / META_FILE).write_text(text)

    def _write_frames(self, episode: Episode, folder: Path) -> dict[str, Any]:
        ext = FRAME_CODECS[self.frame_codec]
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.frame_codec == "jpg" else []
        (folder / "frames").mkdir()
        files = []
        for i in range(len(episode.frames)):
            relpath = f"frames/{i:06d}{ext}"
            frame = np.ascontiguousarray(episode.frames[i])
            cv2.imwrite(str(folder / relpath), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), params)
            files.append(relpath)
        times = np.asarray(episode.frame_times, dtype=np.float64)
        _write_times_csv(folder / FRAMES_INDEX, ["time", "file"], [times, np.array(files)], ["%.17g", ""])
        _, height, width, _ = episode.frames.shape
        info = {
            "count": len(files),
            "height": int(height),
            "width": int(width),
            "codec": self.frame_codec,
            "rate_hz": mean_rate(times),
        }
        if episode.depth is not None:
            (folder / "depth").mkdir()
            for i in range(len(episode.depth)):
                cv2.imwrite(str(folder / f"depth/{i:06d}.png"), np.asarray(episode.depth[i], dtype=np.uint16))
            info["depth"] = True
        return info

    def finalize(self) -> str:
        """Write the manifest, stamp the content fingerprint into ``dataset.yaml`` and return it."""
        return finalise(self.root, self.info)


# ---------------------------------------------------------------------------------------------
# Finalising and verifying
# ---------------------------------------------------------------------------------------------

REFINALISE = "check it with `clue-ai dataset check {root}`, then accept it with `clue-ai dataset finalise {root}`"
"""How to bless a dataset whose files were changed on purpose (runs and feature keys then use the new content)."""


def remove_partials(root: Path) -> None:
    """Delete the ``.partial-*`` folders that interrupted episode writes leave behind (refusing a link there)."""
    partials = list(root.glob(f"{PARTIAL_PREFIX}*"))
    for partial in partials:
        refuse_link(partial, "unfinished episode folder")
    for partial in partials:
        shutil.rmtree(partial, ignore_errors=True)


def write_info(root: Path, info: DatasetInfo) -> None:
    atomic.write_text(root / DATASET_FILE, yaml.safe_dump(info.model_dump(), sort_keys=False))


def compute_fingerprint(root: Path, info: DatasetInfo) -> str:
    """SHA-256 over the classes and every episode file's path and bytes (names and provenance excluded,
    so a renamed copy of the same data shares its cached features); reads every file."""
    return _fingerprint(info, manifest.build(root))


def _header(info: DatasetInfo) -> dict:
    return manifest.header(info.format_version, info.classes)


def _fingerprint(info: DatasetInfo, entries: Mapping[str, manifest.FileEntry]) -> str:
    return manifest.content_fingerprint(_header(info), {k: e.sha256 for k, e in entries.items()})


def finalise(root: Path, info: DatasetInfo) -> str:
    """Record the dataset's content as it is now: ``manifest.json`` first, then the fingerprint and the
    stream counts in ``dataset.yaml`` (the commit point: until it is written the dataset is unfinalised).
    Files the previous manifest vouches for (same size and mtime) are not read again."""
    entries = manifest.build(root, manifest.load(root))
    dataset = Dataset(root, info)  # unverified: only its meta.json files are read
    counts = {m: 0 for m in MODALITIES}
    for episode_id in dataset.ids:
        for modality in dataset.meta(episode_id).modalities:
            counts[modality] = counts.get(modality, 0) + 1
    fingerprint = _fingerprint(info, entries)
    manifest.save(root, fingerprint, _header(info), entries)
    info.modalities = counts
    info.fingerprint = fingerprint
    write_info(root, info)
    return fingerprint


def _changed(root: Path, detail: str, first: str | None = None) -> DataError:
    """The refusal of a dataset whose files differ from what was finalised; names the first changed file."""
    episode, _, file = (first or "").partition("/")
    return DataError(
        Problem(
            f"dataset changed since it was finalised ({detail}): " + REFINALISE.format(root=root),
            episode=episode or None,
            file=file or (None if episode else DATASET_FILE),
        )
    )


def verify_content(root: Path, info: DatasetInfo) -> str:
    """The fingerprint of the files as they are, if it is the one ``dataset.yaml`` records; else a
    :class:`DataError` naming what changed. Uses the manifest (one ``stat`` per file, hashes only for
    files whose size or mtime moved); a dataset without one is hashed in full once and given one."""
    recorded = manifest.load(root)
    if recorded is None or recorded.fingerprint != info.fingerprint:
        entries = manifest.build(root)
        actual = _fingerprint(info, entries)
        if actual != info.fingerprint:
            raise _changed(root, f"content is {actual}, {DATASET_FILE} records {info.fingerprint}")
        _refresh(root, info, entries)
        return actual
    if recorded.header != _header(info):
        raise _changed(root, f"classes or format version in {DATASET_FILE} differ from the manifest's")
    entries, changes, rehashed = manifest.verify(root, recorded)
    if changes:
        raise _changed(root, changes.describe(), changes.first())
    if rehashed:  # same bytes, new stat data: the fingerprint is the same
        _refresh(root, info, entries)
    return recorded.fingerprint


def _refresh(root: Path, info: DatasetInfo, entries: Mapping[str, manifest.FileEntry]) -> None:
    """Store freshly verified stat data so the next open need not hash again; a read-only dataset keeps its old."""
    with contextlib.suppress(OSError):
        manifest.save(root, info.fingerprint, _header(info), entries)


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------


def _read_csv(path: Path, episode: str, relpath: str, header: list[str]) -> list[list[str]]:
    if not path.is_file():
        raise DataError(Problem("file is missing", episode=episode, file=relpath))
    try:
        with path.open(newline="") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise DataError(Problem(f"cannot read CSV: {error}", episode=episode, file=relpath)) from None
    if not rows or rows[0] != header:
        found = rows[0] if rows else "nothing"
        raise DataError(Problem(f"expected header {','.join(header)}, found {found}", episode=episode, file=relpath))
    bad = [n + 2 for n, row in enumerate(rows[1:]) if len(row) != len(header)]
    if bad:
        raise DataError(Problem(f"rows {bad[:5]} do not have {len(header)} columns", episode=episode, file=relpath))
    return rows[1:]


def _floats(values: list[str], episode: str, relpath: str, column: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in values], dtype=np.float64)
    except ValueError as error:
        raise DataError(Problem(f"non-numeric value ({error})", episode=episode, file=relpath, field=column)) from None


class Dataset:
    """A native dataset opened lazily: episodes are listed at once, their data read on demand."""

    def __init__(self, root: Path, info: DatasetInfo):
        self.root = root
        self.info = info
        self.ids = sorted(e.name for e in manifest.episode_folders(root))
        self._metas: dict[str, EpisodeMeta] = {}
        self._fingerprint: str | None = None

    @classmethod
    def open(cls, path: str | Path, verify: bool = True) -> Dataset:
        """Open the dataset at ``path``, verifying (unless ``verify`` is False) that a finalised dataset's
        files are those it was finalised with; a changed dataset is refused with how to re-finalise it.
        ``verify=False`` opens a changed dataset to inspect it (``dataset check`` does); its
        :attr:`fingerprint` still verifies when first asked for."""
        root = Path(path)
        file = root / DATASET_FILE
        if not root.is_dir():
            what = "is a file, not a dataset folder" if root.exists() else "does not exist"
            raise DataError(Problem(f"dataset folder {root} {what}"))
        if not file.is_file():
            raise DataError(Problem(f"{root} has no {DATASET_FILE}: not a clue-ai dataset", file=DATASET_FILE))
        try:
            raw = yaml.safe_load(file.read_text())
        except yaml.YAMLError as error:
            raise DataError(Problem(f"invalid YAML: {error}", file=DATASET_FILE)) from None
        if not isinstance(raw, dict):
            raise DataError(Problem("must be a mapping of fields", file=DATASET_FILE))
        try:
            info = DatasetInfo(**raw)
        except ValidationError as error:
            raise DataError(pydantic_problems(error, DATASET_FILE)) from None
        dataset = cls(root, info)
        if verify and dataset.finalised:
            dataset._fingerprint = verify_content(root, info)
        return dataset

    @property
    def classes(self) -> list[str]:
        return self.info.classes

    @property
    def finalised(self) -> bool:
        """Whether writing completed: ``dataset.yaml`` has a fingerprint (an interrupted writer leaves none)."""
        return self.info.fingerprint is not None

    def unfinalised_error(self) -> DataError:
        return DataError(
            Problem(
                f"{self.root} is not finalised (no fingerprint): its writing was interrupted or is still going on. "
                "Rerun the command that wrote it to resume it, or accept its current episodes with "
                f"`clue-ai dataset finalise {self.root}`",
                file=DATASET_FILE,
                field="fingerprint",
            )
        )

    @property
    def fingerprint(self) -> str:
        """The content fingerprint, verified against the files (a changed or unfinalised dataset is refused)."""
        if self._fingerprint is None:
            if not self.finalised:
                raise self.unfinalised_error()
            self._fingerprint = verify_content(self.root, self.info)
        return self._fingerprint

    def __len__(self) -> int:
        return len(self.ids)

    def __iter__(self) -> Iterator[Episode]:
        return (self.load(i) for i in self.ids)

    def meta(self, episode_id: str) -> EpisodeMeta:
        """The parsed ``meta.json`` of one episode (cached)."""
        if episode_id not in self._metas:
            self._metas[episode_id] = self._read_meta(episode_id)
        return self._metas[episode_id]

    @property
    def labels(self) -> list[str]:
        """Every episode's label; a label outside the classes is refused here, before any split uses it."""
        labels = [self.meta(i).label for i in self.ids]
        problems = [
            Problem(message, episode=i, file=META_FILE, field="label")
            for i, label in zip(self.ids, labels, strict=True)
            if (message := label_message(label, self.classes))
        ]
        if problems:
            raise DataError(problems)
        return labels

    def _read_meta(self, episode_id: str) -> EpisodeMeta:
        path = self.root / episode_id / META_FILE
        if not path.is_file():
            raise DataError(Problem("file is missing", episode=episode_id, file=META_FILE))
        try:
            raw = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise DataError(Problem(f"invalid JSON: {error}", episode=episode_id, file=META_FILE)) from None
        if not isinstance(raw, dict):
            raise DataError(Problem("must be a JSON object", episode=episode_id, file=META_FILE))
        try:
            model = _EpisodeMetaModel(**raw)
        except ValidationError as error:
            raise DataError(pydantic_problems(error, META_FILE, episode_id)) from None
        if model.id != episode_id:
            raise DataError(
                Problem(f"id {model.id!r} differs from the folder name", episode=episode_id, file=META_FILE, field="id")
            )
        streams = {name: value.model_dump() for name, value in model.streams if value is not None}
        undeclared = sorted(set(streams) - set(model.modalities))
        if undeclared:
            raise DataError(
                Problem(
                    f"streams {undeclared} are described but not in modalities {model.modalities}",
                    episode_id,
                    META_FILE,
                    "streams",
                )
            )
        fields = {**model.model_dump(exclude={"streams"}), "modalities": tuple(model.modalities), "streams": streams}
        return EpisodeMeta(**fields)

    def load(self, episode_id: str) -> Episode:
        """Read one episode (frames stay lazy); raises :class:`DataError` listing all its problems."""
        episode, problems = self._read_episode(episode_id)
        problems += episode_problems(episode, self.classes, FIELD_FILES) if episode else []
        if problems:
            raise DataError(problems)
        episode.dataset_fingerprint = self._fingerprint or ""  # keys its cached features; "" (by pixels) unverified
        return episode

    def _read_episode(self, episode_id: str) -> tuple[Episode | None, list[Problem]]:
        try:
            meta = self.meta(episode_id)
        except DataError as error:
            return None, error.problems
        folder = self.root / episode_id
        episode = Episode(
            id=meta.id,
            label=meta.label,
            task=meta.task,
            anomaly_time=meta.anomaly_time,
            detection_time=meta.detection_time,
            meta=meta.meta,
        )
        readers: dict[str, Callable[[Episode, Path, EpisodeMeta], None]] = {
            "frames": _read_frames,
            "audio": _read_audio,
            "proprio": _read_proprio,
        }
        problems = []
        unknown = [m for m in meta.modalities if m not in readers]
        if unknown:
            problems.append(Problem(f"unknown modalities {unknown}", episode_id, META_FILE, "modalities"))
        for modality in meta.modalities:
            if modality in readers:
                try:
                    readers[modality](episode, folder, meta)
                except DataError as error:
                    problems.extend(error.problems)
        problems += _declared_sensor_problems(meta, self.info.sensors)
        return episode, problems

    def check(self, progress: Callable[[str], None] | None = None) -> list[Problem]:
        """Every problem in the dataset, found in one pass (all frames are decoded, all files hashed)."""
        problems = []
        for partial in sorted(self.root.glob(f"{PARTIAL_PREFIX}*")):
            problems.append(Problem(f"unfinished episode write left behind: {partial.name}"))
        for episode_id in self.ids:
            episode, found = self._read_episode(episode_id)
            if episode is not None:
                found += episode_problems(episode, self.classes, FIELD_FILES)
                for stack in (episode.frames, episode.depth):
                    if isinstance(stack, LazyFrames):
                        found += stack.problems()
            problems.extend(found)
            if progress:
                progress(episode_id)
        if not self.finalised:
            problems.append(
                Problem(
                    "dataset was never finalised (no fingerprint): was writing interrupted? Rerun the command that "
                    f"wrote it, or `clue-ai dataset finalise {self.root}`",
                    file=DATASET_FILE,
                    field="fingerprint",
                )
            )
            return problems
        entries = manifest.build(self.root)
        actual = _fingerprint(self.info, entries)
        if actual != self.info.fingerprint:
            recorded = manifest.load(self.root)
            detail = f"content is {actual}"
            if recorded is not None and recorded.fingerprint == self.info.fingerprint:
                changes = manifest.compare(recorded, entries)
                detail = changes.describe() or detail
            problems.append(
                Problem(
                    f"files changed since the dataset was written ({detail}); once they are right, "
                    f"`clue-ai dataset finalise {self.root}` records them",
                    file=DATASET_FILE,
                    field="fingerprint",
                )
            )
        return problems


def _mismatch(meta: EpisodeMeta, file: str, field: str, what: str, found: Any, declared: Any) -> Problem:
    def show(value: Any) -> str:
        return f"{value:.6g}" if isinstance(value, float) else str(value)

    return Problem(f"{what} is {show(found)}, but {META_FILE} says {show(declared)}", meta.id, file, field)


def _rate_problem(meta: EpisodeMeta, file: str, field: str, what: str, times: np.ndarray, declared: float | None):
    """A mismatch of the measured mean rate with the recorded one; bad timestamps are left to their own check."""
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        return []
    measured = mean_rate(times)
    if measured is None or declared is None:
        same = measured is None and declared is None
    else:
        same = math.isclose(measured, declared, rel_tol=1e-6)
    return [] if same else [_mismatch(meta, file, field, what, measured, declared)]


def _read_frames(episode: Episode, folder: Path, meta: EpisodeMeta) -> None:
    rows = _read_csv(folder / FRAMES_INDEX, meta.id, FRAMES_INDEX, ["time", "file"])
    info = meta.streams.get("frames")
    if info is None:
        raise DataError(Problem("frames declared but streams.frames is missing", meta.id, META_FILE, "streams.frames"))
    misnamed = [n + 2 for n, row in enumerate(rows) if not FRAME_FILE.match(row[1])]
    if misnamed:
        raise DataError(
            Problem(f"rows {misnamed[:5]}: file must be frames/<name>.png or .jpg", meta.id, FRAMES_INDEX, "file")
        )
    shape = (len(rows), info["height"], info["width"], 3)
    files = [row[1] for row in rows]
    episode.frame_times = _floats([row[0] for row in rows], meta.id, FRAMES_INDEX, "time")
    episode.frames = LazyFrames(folder, meta.id, files, shape)
    if info["depth"]:
        depth_files = [f"depth/{Path(f).stem}.png" for f in files]
        episode.depth = LazyFrames(folder, meta.id, depth_files, shape[:3], depth=True)
    problems = []
    if len(rows) != info["count"]:
        problems.append(_mismatch(meta, FRAMES_INDEX, "frames", "the frame count", len(rows), info["count"]))
    problems += _rate_problem(
        meta, FRAMES_INDEX, "frame_times", "the frame rate (Hz)", episode.frame_times, info["rate_hz"]
    )
    if problems:
        raise DataError(problems)


def _read_audio(episode: Episode, folder: Path, meta: EpisodeMeta) -> None:
    path = folder / AUDIO_FILE
    if not path.is_file():
        raise DataError(Problem("file is missing", episode=meta.id, file=AUDIO_FILE))
    try:
        audio, rate = sf.read(path, dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, ValueError) as error:
        raise DataError(Problem(f"cannot read WAV: {error}", episode=meta.id, file=AUDIO_FILE)) from None
    episode.audio = audio[:, 0] if audio.shape[1] == 1 else audio
    episode.sample_rate = int(rate)
    info = meta.streams.get("audio")
    if info is None:
        raise DataError(Problem("audio declared but streams.audio is missing", meta.id, META_FILE, "streams.audio"))
    problems = []
    if rate != info["sample_rate"]:
        problems.append(_mismatch(meta, AUDIO_FILE, "sample_rate", "the WAV sample rate", rate, info["sample_rate"]))
    if audio.shape[1] != 1:
        problems.append(Problem(f"WAV has {audio.shape[1]} channels; the format stores mono", meta.id, AUDIO_FILE))
    if len(audio) and len(audio) != info["samples"]:
        problems.append(_mismatch(meta, AUDIO_FILE, "audio", "the sample count", len(audio), info["samples"]))
    if problems:
        raise DataError(problems)


def _read_proprio(episode: Episode, folder: Path, meta: EpisodeMeta) -> None:
    rows = _read_csv(folder / PROPRIO_FILE, meta.id, PROPRIO_FILE, ["time", "openness", "force"])
    columns = list(zip(*rows, strict=True)) if rows else [(), (), ()]
    episode.proprio_times = _floats(list(columns[0]), meta.id, PROPRIO_FILE, "time")
    episode.proprio = (
        np.stack(
            [
                _floats(list(columns[1]), meta.id, PROPRIO_FILE, "openness"),
                _floats(list(columns[2]), meta.id, PROPRIO_FILE, "force"),
            ],
            axis=1,
        )
        .astype(np.float32)
        .reshape(-1, 2)
    )
    info = meta.streams.get("proprio")
    if info is None:
        raise DataError(
            Problem("proprio declared but streams.proprio is missing", meta.id, META_FILE, "streams.proprio")
        )
    problems = []
    if len(rows) != info["samples"]:
        problems.append(
            _mismatch(meta, PROPRIO_FILE, "proprio", "the gripper sample count", len(rows), info["samples"])
        )
    problems += _rate_problem(
        meta, PROPRIO_FILE, "proprio_times", "the gripper rate (Hz)", episode.proprio_times, info["rate_hz"]
    )
    if problems:
        raise DataError(problems)


DECLARED_SENSORS = {
    ("microphone", "rate_hz"): ("audio", "sample_rate"),
    ("microphone", "sample_rate"): ("audio", "sample_rate"),
    ("camera", "width"): ("frames", "width"),
    ("camera", "height"): ("frames", "height"),
}
"""``dataset.yaml`` sensor settings that every episode's stream must match exactly, where both are given."""


def _declared_sensor_problems(meta: EpisodeMeta, sensors: Mapping[str, Any]) -> list[Problem]:
    problems = []
    for (sensor, key), (stream, field_name) in DECLARED_SENSORS.items():
        declared = (sensors.get(sensor) or {}).get(key)
        recorded = (meta.streams.get(stream) or {}).get(field_name)
        if declared is None or recorded is None:
            continue
        if declared != recorded:
            problems.append(
                Problem(
                    f"streams.{stream}.{field_name} is {recorded}, "
                    f"but {DATASET_FILE} sensors.{sensor}.{key} says {declared}",
                    meta.id,
                    META_FILE,
                    f"streams.{stream}.{field_name}",
                )
            )
    return problems
