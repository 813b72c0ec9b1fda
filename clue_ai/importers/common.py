"""What every importer shares: the plan/execute loop around :class:`DatasetWriter`, lazy image stacks,
WAV and CSV reading, and timestamp ordering.

An importer module only knows its source layout: it scans the source into an :class:`ImportPlan` (one
:class:`Job` per episode, each building its :class:`Episode` on demand) and :func:`execute` writes the
jobs, so appending, skipping bad episodes, provenance and the summary work the same for every source.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Generic, TypeVar

import cv2
import numpy as np
import soundfile as sf

from clue_ai import __version__
from clue_ai.data import Dataset, DatasetWriter, Episode, images
from clue_ai.data.native import DATASET_FILE
from clue_ai.data.validate import EPISODE_ID
from clue_ai.errors import ConfigError, DataError, Problem
from clue_ai.importers.staging import staged

T = TypeVar("T")


# ---------------------------------------------------------------------------------------------
# Plan and execution
# ---------------------------------------------------------------------------------------------


@dataclass
class Job:
    """One episode to import: its id and label (known when scanning) and how to build it."""

    id: str
    label: str
    source: str  # the file or folder the episode comes from, shown in messages
    build: Callable[[], Episode]


@dataclass
class ImportPlan:
    """Everything an importer found in its source, before anything is written."""

    importer: str  # module that scanned the source, e.g. "clue_ai.importers.failure"
    source: str  # human name of the source, e.g. "FAILURE dataset (FINO-Net)"
    path: str  # the original path(s) given by the user
    options: dict[str, Any]
    classes: list[str] | None  # None: the labels found (or the classes of the dataset appended to)
    jobs: list[Job]
    sensors: dict[str, Any] = field(default_factory=dict)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # left out on purpose while scanning: (what, why)
    bad: list[tuple[str, str]] = field(default_factory=list)  # unusable, found while scanning: an error unless skip_bad
    notes: list[str] = field(default_factory=list)  # dataset-level remarks for the summary


@dataclass
class ImportSummary:
    """What an import did: episodes written, episodes skipped and why, and per-episode notes."""

    out: str
    written: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    notes: dict[str, list[str]] = field(default_factory=dict)
    dataset_notes: list[str] = field(default_factory=list)
    classes: list[str] = field(default_factory=list)
    fingerprint: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The summary as stored in ``dataset.yaml``'s provenance (notes counted, not listed)."""
        return {
            "written": len(self.written),
            "skipped": [{"what": what, "why": why} for what, why in self.skipped],
            "episodes_with_notes": len(self.notes),
            "notes": list(self.dataset_notes),
        }

    def lines(self) -> list[str]:
        """The result for the command line: counts, dataset notes, skipped episodes, fingerprint."""
        out = [f"imported {len(self.written)} episode(s) into {self.out} (classes: {', '.join(self.classes)})"]
        out += [f"note: {note}" for note in self.dataset_notes]
        if self.skipped:
            out.append(f"skipped {len(self.skipped)}:")
            out += [f"  {what}: {why}" for what, why in self.skipped]
        if self.fingerprint:
            out.append(f"fingerprint: {self.fingerprint}")
        return out

    def note_lines(self) -> list[str]:
        """Per-episode notes (missing audio, downmixed channels, dropped frames...)."""
        return [f"{episode}: {note}" for episode, notes in sorted(self.notes.items()) for note in notes]


def _existing_info(out: Path, append: bool):
    """The ``dataset.yaml`` of the dataset already in ``out`` (verified when appending), or None."""
    if not (out / DATASET_FILE).is_file():
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise DataError(Problem(f"{out} exists, is not empty and holds no {DATASET_FILE}: choose another --out"))
        return None
    dataset = Dataset.open(out, verify=False)
    if not dataset.finalised:
        raise DataError(
            Problem(
                f"{out} holds an unfinalised dataset (an interrupted write): delete it, or accept its episodes "
                f"with `clue-ai dataset finalise {out}` first",
                file=DATASET_FILE,
            )
        )
    if not append:
        raise DataError(Problem(f"{out} already holds a dataset: pass --append to add episodes to it"))
    dataset.fingerprint  # noqa: B018 - verifies that its files are still those it was finalised with
    return dataset.info


def resolve_classes(plan: ImportPlan, existing: Any) -> list[str]:
    """The dataset's class list: the plan's, else the dataset appended to, else the labels found (sorted)."""
    if plan.classes is not None:
        classes = list(plan.classes)
    elif existing is not None:
        classes = list(existing.classes)
    else:
        classes = sorted({job.label for job in plan.jobs})
    unknown = sorted({job.label for job in plan.jobs} - set(classes))
    if unknown:
        where = sorted({job.source for job in plan.jobs if job.label in unknown})
        raise DataError(
            Problem(f"unknown label(s) {unknown}: the dataset's classes are {classes} (from {', '.join(where[:5])})")
        )
    return classes


def execute(
    plan: ImportPlan,
    out: str | Path,
    *,
    name: str | None = None,
    append: bool = False,
    skip_bad: bool = False,
    frame_codec: str = "png",
    advance: Callable[[], None] | None = None,
) -> ImportSummary:
    """Write every job of ``plan`` into the native dataset ``out`` and finalise it, atomically: the dataset
    is built in a staging folder (:mod:`clue_ai.importers.staging`) and moved into place once finalised,
    so a failed or interrupted import leaves ``out`` as it was.

    ``append`` adds to an existing dataset (same classes); ``skip_bad`` records an episode that fails
    to convert, or that the scan found unusable, in the summary instead of stopping the import.
    """
    out = Path(out)
    if plan.bad and not skip_bad:
        raise DataError(
            [Problem(why, file=what) for what, why in plan.bad]
            + [
                Problem(
                    f"found while scanning {plan.path}, before anything was written: fix or remove "
                    f"{'it' if len(plan.bad) == 1 else 'them'}, or rerun with --skip-bad to import the rest"
                )
            ]
        )
    if not plan.jobs:
        raise DataError(
            [Problem(f"no episodes found in {plan.path}")] + [Problem(f"{what}: {why}") for what, why in plan.bad]
        )
    existing = _existing_info(out, append)
    classes = resolve_classes(plan, existing)
    counts = Counter(job.id for job in plan.jobs)
    taken = {i for i in counts if counts[i] > 1 or (existing is not None and (out / i).is_dir())}
    if taken:
        raise DataError(Problem(f"episode ids already taken: {sorted(taken)[:10]}"))

    provenance = {
        "source": plan.source,
        "importer": plan.importer,
        "path": plan.path,
        "options": plan.options,
        "clue_ai_version": __version__,
        "imported_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if existing is not None and existing.provenance:
        old = dict(existing.provenance)
        provenance["history"] = [*old.pop("history", []), old]
    summary = ImportSummary(
        out=str(out), skipped=list(plan.skipped) + list(plan.bad), dataset_notes=list(plan.notes), classes=classes
    )
    with staged(out, append=existing is not None, notes=summary.dataset_notes) as stage:
        writer = DatasetWriter(
            stage,
            name=name or (existing.name if existing is not None else out.resolve().name),
            classes=classes,
            sensors=plan.sensors or (existing.sensors if existing is not None else {}),
            provenance=provenance,
            frame_codec=frame_codec,
            resume=existing is not None,
        )
        for job in plan.jobs:
            try:
                episode = job.build()
                writer.write(episode)
            except DataError as error:
                if not skip_bad:
                    raise DataError(
                        [
                            *error.problems,
                            Problem(
                                f"import stopped at {job.source}; nothing was written to {out}: fix the file, "
                                "or rerun with --skip-bad to import the other episodes"
                            ),
                        ]
                    ) from None
                summary.skipped.append((job.source, "; ".join(str(p) for p in error.problems)))
            else:
                summary.written.append(job.id)
                if episode.meta.get("notes"):
                    summary.notes[job.id] = list(episode.meta["notes"])
            if advance:
                advance()
        if not summary.written:
            raise DataError(
                [Problem(f"no episode could be imported from {plan.path}; nothing was written to {out}")]
                + [Problem(f"{what}: {why}") for what, why in summary.skipped[:20]]
            )
        writer.info.provenance["summary"] = summary.to_dict()
        summary.fingerprint = writer.finalize()
    return summary


# ---------------------------------------------------------------------------------------------
# Ids and labels
# ---------------------------------------------------------------------------------------------


def episode_id(name: str) -> str:
    """A portable episode id from a source name: characters other than letters, digits, ``_.-`` become ``-``."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-.")
    if not EPISODE_ID.match(cleaned):
        raise DataError(Problem(f"cannot make an episode id from {name!r}"))
    return cleaned


def parse_classes(text: str | None) -> list[str] | None:
    """``--classes a,b,c`` as a list (None when not given)."""
    if text is None:
        return None
    classes = [c.strip() for c in text.split(",") if c.strip()]
    if not classes:
        raise ConfigError("--classes needs at least one class name")
    return classes


@dataclass(frozen=True)
class LabelRow:
    """One row of a labels CSV: ``episode,label[,task,anomaly_time,detection_time]``."""

    label: str
    task: str | None = None
    anomaly_time: float | None = None
    detection_time: float | None = None


def read_labels_csv(path: Path) -> dict[str, LabelRow]:
    """Read a labels CSV (``episode,label`` plus optional ``task,anomaly_time,detection_time``), keyed by episode."""
    rows = read_csv_table(path, required=["episode", "label"], optional=["task", "anomaly_time", "detection_time"])
    labels: dict[str, LabelRow] = {}
    for number, row in rows:
        where = f"{path} row {number}"
        episode = row["episode"]
        if not episode or not row["label"]:
            raise DataError(Problem(f"{where}: episode and label must not be empty", file=str(path)))
        if episode in labels:
            raise DataError(Problem(f"{where}: episode {episode!r} is listed twice", file=str(path)))
        labels[episode] = LabelRow(
            label=row["label"],
            task=row.get("task") or None,
            anomaly_time=optional_float(row.get("anomaly_time"), where, "anomaly_time"),
            detection_time=optional_float(row.get("detection_time"), where, "detection_time"),
        )
    return labels


# ---------------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------------


def read_csv_table(
    path: Path, required: Sequence[str], optional: Sequence[str] = (), text: str | None = None
) -> list[tuple[int, dict[str, str]]]:
    """Rows of a headed CSV as ``(row number, {column: stripped value})``; a clear error naming ``path``
    for a missing file, a missing column or a short row. ``text`` reads from memory (e.g. a zip member)."""
    if text is None:
        if not path.is_file():
            raise DataError(Problem("a folder, not a CSV file" if path.is_dir() else "file is missing", file=str(path)))
        try:
            text = path.read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as error:
            raise DataError(Problem(f"cannot read CSV: {error}", file=str(path))) from None
    try:
        rows = [row for row in csv.reader(io.StringIO(text)) if any(cell.strip() for cell in row)]
    except csv.Error as error:
        raise DataError(Problem(f"cannot parse CSV: {error}", file=str(path))) from None
    if not rows:
        raise DataError(Problem(f"CSV is empty (expected columns {','.join(required)})", file=str(path)))
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise DataError(
            Problem(
                f"CSV lacks column(s) {missing}: expected {','.join(required)}, found {','.join(header)}",
                file=str(path),
            )
        )
    wanted = [c for c in (*required, *optional) if c in header]
    out = []
    for number, row in enumerate(rows[1:], start=2):
        if len(row) < len(header):
            raise DataError(Problem(f"row {number} has {len(row)} columns, the header {len(header)}", file=str(path)))
        out.append((number, {c: row[header.index(c)].strip() for c in wanted}))
    return out


def optional_float(value: str | None, where: str, column: str) -> float | None:
    """A float cell; empty, ``nan`` or ``none`` mean absent."""
    if value is None or value.strip().lower() in ("", "nan", "none", "null"):
        return None
    try:
        number = float(value)
    except ValueError:
        raise DataError(Problem(f"{where}: {column} {value!r} is not a number")) from None
    if not math.isfinite(number):
        raise DataError(Problem(f"{where}: {column} {value!r} is not finite"))
    return number


def float_column(rows: list[tuple[int, dict[str, str]]], column: str, path: Path) -> np.ndarray:
    """One required numeric column of :func:`read_csv_table` rows, naming the row of a bad value."""
    values = []
    for number, row in rows:
        value = optional_float(row[column], f"{path} row {number}", column)
        if value is None:
            raise DataError(Problem(f"row {number}: {column} is empty", file=str(path)))
        values.append(value)
    return np.asarray(values, dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# Images
# ---------------------------------------------------------------------------------------------


def to_rgb(image: np.ndarray, order: str, where: str) -> np.ndarray:
    """An 8-bit mono, RGB(A) or BGR(A) image (``order`` "rgb" or "bgr") as RGB uint8 ``[H, W, 3]``."""
    if image.dtype != np.uint8:
        raise DataError(Problem(f"frame must be 8-bit, got {image.dtype}", file=where))
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    codes = {
        ("bgr", 3): cv2.COLOR_BGR2RGB,
        ("bgr", 4): cv2.COLOR_BGRA2RGB,
        ("rgb", 4): cv2.COLOR_RGBA2RGB,
    }
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise DataError(Problem(f"frame must be mono, RGB or RGBA, got shape {image.shape}", file=where))
    if (order, image.shape[2]) == ("rgb", 3):
        return np.ascontiguousarray(image)
    return cv2.cvtColor(image, codes[(order, image.shape[2])])


def read_image_file(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Decode an image file as stored (OpenCV channel order), naming the file when it cannot."""
    if not path.is_file():
        raise DataError(Problem("image file is missing", file=str(path)))
    image, why = images.decode(path.read_bytes(), flags)
    if image is None:
        raise DataError(Problem(why, file=str(path)))
    return image


def read_rgb_file(path: Path) -> np.ndarray:
    """An image file as RGB uint8."""
    return to_rgb(read_image_file(path), "bgr", str(path))


class LazyImages(Generic[T]):
    """A frame stack decoded one item at a time when indexed, so an import never holds a whole episode.

    ``items`` are whatever ``decode`` turns into one image (paths, message payloads); the first item is
    decoded at once to learn the shape and dtype, and every later image must match it.
    """

    def __init__(self, items: Sequence[T], decode: Callable[[T], np.ndarray], describe: Callable[[T], str]):
        if not items:
            raise DataError(Problem("image stream is empty"))
        self.items = list(items)
        self._decode = decode
        self._describe = describe
        first = decode(self.items[0])
        self.shape = (len(self.items), *first.shape)
        self.dtype = first.dtype
        self._cached = (0, first)

    def __len__(self) -> int:
        return len(self.items)

    def _image(self, i: int) -> np.ndarray:
        if self._cached[0] == i:
            return self._cached[1]
        image = self._decode(self.items[i])
        if image.shape != self.shape[1:] or image.dtype != self.dtype:
            raise DataError(
                Problem(
                    f"image {image.dtype} {image.shape} differs from the episode's first {self.dtype} {self.shape[1:]}",
                    file=self._describe(self.items[i]),
                )
            )
        self._cached = (i, image)
        return image

    def __getitem__(self, index: Any) -> np.ndarray:
        if isinstance(index, (int, np.integer)):
            return self._image(range(len(self))[index])
        picked = np.arange(len(self))[index]
        if not len(picked):
            return np.empty((0, *self.shape[1:]), dtype=self.dtype)
        return np.stack([self._image(int(i)) for i in picked])

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        frames = self[:]
        return frames if dtype is None else frames.astype(dtype)


# ---------------------------------------------------------------------------------------------
# Time and audio
# ---------------------------------------------------------------------------------------------


def strictly_increasing(times: np.ndarray) -> tuple[np.ndarray, int]:
    """Indices that put ``times`` in order keeping the first of equal timestamps, and how many were dropped.

    Recorders sometimes stamp two samples alike; the contract needs strictly increasing times.
    """
    order = np.argsort(times, kind="stable")
    keep = np.concatenate([[True], np.diff(times[order]) > 0]) if len(order) else np.zeros(0, bool)
    return order[keep], int((~keep).sum())


def place_audio(audio: np.ndarray, rate: int, start: float) -> tuple[np.ndarray, str | None]:
    """Align a waveform whose first sample is at ``start`` s on the episode clock (which begins at 0):
    pad with silence when it starts late, drop the samples before 0 when it starts early."""
    shift = round(start * rate)
    if shift > 0:
        padded = np.concatenate([np.zeros(shift, np.float32), audio])
        return padded, f"audio starts {start:.3f} s in: padded with silence"
    if shift < 0:
        return audio[-shift:], f"audio starts {-start:.3f} s before the episode: that part dropped"
    return audio, None


def downmix(samples: np.ndarray, where: str) -> tuple[np.ndarray, str | None]:
    """``[S, C]`` float samples as mono float32 (channel mean), with a note when channels were mixed."""
    if samples.ndim == 1 or samples.shape[1] == 1:
        return np.ascontiguousarray(samples.reshape(-1), dtype=np.float32), None
    mono = samples.mean(axis=1).astype(np.float32)
    return mono, f"{samples.shape[1]}-channel audio in {where} downmixed to mono (channel mean)"


def read_wav(path: Path) -> tuple[np.ndarray, int, list[str]]:
    """A sound file as mono float32, its rate and notes (downmix); a clear error naming an unreadable file."""
    try:
        samples, rate = sf.read(path, dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, ValueError, OSError) as error:
        raise DataError(Problem(f"cannot read audio: {error}", file=str(path))) from None
    if len(samples) == 0:
        raise DataError(Problem("audio file holds no samples", file=str(path)))
    if not np.all(np.isfinite(samples)):
        raise DataError(Problem("audio holds NaN or inf samples", file=str(path)))
    mono, note = downmix(samples, path.name)
    return mono, int(rate), [note] if note else []


def natural_key(name: str) -> list[Any]:
    """Sort key that orders ``frame2`` before ``frame10``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def sorted_naturally(paths: Iterable[Path]) -> list[Path]:
    return sorted(paths, key=lambda p: natural_key(p.name))
