"""The on-disk feature store: each backbone output is computed once and shared by every run.

Layout::

    ROOT/visual/<context hash>/key.json            the key, readable (dataset, weights, precision, crop, noise)
    ROOT/visual/<context hash>/<episode>/<i>.npz   float32 [D]: frame i of the episode through the backbone
    ROOT/mfcc/<context hash>/<episode>.npz         float32 [n_mfcc, F]

A visual entry is keyed by (dataset fingerprint, episode id, frame index, backbone, pooling,
weights identity, resolved precision, trunk mode, crop box, image size, test-time transform): frame sampling
(rate, cap) is not part of the key, so changing ``max_frames`` reuses every frame already extracted. The dataset
fingerprint is the episode's own (``Episode.dataset_fingerprint``, set when it is loaded), so
episodes of several datasets can share a call. Without one (episodes built in memory) a frame is
keyed by the SHA-256 of its raw pixels instead, which is just as safe. The transform is the
identity of the test-time noise the episode's frames carry
(:func:`clue_ai.preprocess.frames_transform`: the level p and the corrupted recording's seed,
:data:`clue_ai.preprocess.NOISE_SEED` in every run), so one noisy entry per (episode, frame, p) serves
every run seed and method; clean features are shared by every noise level. Noisy entries written when
the seed was derived from each run's seed carry that seed in their key: no key asks for them again.
MFCCs (librosa, ~10 ms per episode but an import of seconds) are cached the same way when a
fingerprint is known; gripper signals are cheaper to compute than to read and are not cached.

**Entries and their checksums.** An entry is an uncompressed ``.npz`` (``np.savez``) holding one
array, ``data``: the zip format stores a CRC-32 of the member, which :func:`read_entry` verifies on
every read (``zipfile`` checks it when the member is read to its end), so a flipped bit, a truncated
file or data zeroed after a valid ``.npy`` header is detected. A corrupt entry is logged (once per
store, then counted in :attr:`StoreStats.corrupt_entries`) and recomputed; ``clue-ai cache verify
[--fix]`` (:func:`verify_store`) walks a whole store. Reading an entry costs ~3× a bare ``np.load``
of a ``.npy`` (~0.1 ms for a VGG16 frame, measured by ``nox -s perf``), negligible beside anything
that uses it. Features are stored in **fp32** whatever the extraction precision (bf16 values
widen to fp32 exactly; every consumer reads fp32 and numpy has no bf16 type): 4·D bytes a frame,
100 KB for VGG16's 25 088 values (50 KB in bf16 would halve the disk use, not the read time that
matters here), 2 KB for pooled ResNet18.

Entries are written to a temporary file in the same folder and ``os.replace``-d into place, so a
reader never sees half an entry; an absent or corrupt entry is recomputed. Two
processes extracting at once take an ``fcntl`` lock per batch and re-check what is missing under
it, so they never compute the same frame twice and never corrupt each other's files.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import re
import time
import uuid
import zipfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import torch

from clue_ai.data.episode import Episode
from clue_ai.errors import ConfigError
from clue_ai.features.backbones import (
    BackboneSpec,
    ResolvedWeights,
    Trunk,
    build_trunk,
    compile_trunk,
    resolve_weights,
)
from clue_ai.owned import refuse_link
from clue_ai.preprocess import (
    PreprocessConfig,
    frame_image,
    frames_transform,
    mfcc_features,
    sampled_indices,
)
from clue_ai.settings import default_cache_dir, default_device

log = logging.getLogger(__name__)

STORE_VERSION = 2  # 2: checksummed .npz entries, precision in the visual key
ENTRY_SUFFIX = ".npz"
ENTRY_MEMBER = "data.npy"  # what np.savez(..., data=array) names the array inside the zip
Progress = Callable[[str, int | None], AbstractContextManager[Callable[..., None]]]
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,120}")


@dataclass
class StoreStats:
    """Counters since the store was created (or :meth:`FeatureStore.reset_stats`)."""

    forward_passes: int = 0  # backbone calls (one per batch)
    frames_extracted: int = 0  # frames run through the backbone and written
    cache_hits: int = 0  # frame entries read from disk
    mfcc_computed: int = 0
    mfcc_hits: int = 0
    extract_seconds: float = 0.0  # wall time computing what was not cached: frames (decode, crop, backbone), MFCCs
    corrupt_entries: int = 0  # entries whose checksum or format failed on read (then recomputed)


def _digest(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:32]


def _episode_dir(episode_id: str) -> str:
    if _SAFE_NAME.fullmatch(episode_id):
        return episode_id
    return "id-" + hashlib.sha256(episode_id.encode()).hexdigest()[:24]


class CorruptEntry(Exception):
    """An entry file that exists but fails its checksum or cannot be parsed."""


def write_entry(path: Path, array: np.ndarray) -> None:
    """Write ``array`` as a checksummed entry, atomically (temporary file, then ``os.replace``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    with tmp.open("wb") as handle:
        np.savez(handle, data=array)
    os.replace(tmp, path)


def read_entry(path: Path) -> np.ndarray:
    """The array of an entry, its CRC-32 verified; FileNotFoundError when absent, CorruptEntry when damaged."""
    try:
        with zipfile.ZipFile(path) as archive, archive.open(ENTRY_MEMBER) as member:
            array = np.lib.format.read_array(member, allow_pickle=False)
            if member.read(1):  # also reads to the member's end, where zipfile compares the CRC-32
                raise CorruptEntry(f"{path}: data after the array")
    except FileNotFoundError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as error:
        raise CorruptEntry(f"{path}: {error}") from None
    return array


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / ".lock").open("a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@dataclass(frozen=True)
class _Slot:
    """One requested frame: which episode and sequence position it fills, and its entry file."""

    episode: int
    position: int
    frame: int
    path: Path
    folder: Path  # the entry's context folder (locked while extracting)


_COMPILED_TRUNKS: dict[tuple[BackboneSpec, str, str], Callable[[torch.Tensor], torch.Tensor]] = {}
"""Compiled trunks by (spec, device, provenance), shared by every store of the process: a runner's
worker compiles a backbone once, not once per run."""


class FeatureStore:
    """Cached frozen-backbone features (and MFCCs) under ``root``; see the module docstring.

    ``device`` defaults to CUDA when available; ``batch_size`` frames go through the backbone at
    once (channels-last, ``torch.inference_mode``). Trunks are built once per process and spec.
    """

    def __init__(
        self, root: str | Path, device: str | None = None, batch_size: int = 32, weights_dir: Path | None = None
    ):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.root = Path(root)
        self.weights_dir = Path(weights_dir) if weights_dir else None
        self.device = device or default_device()
        self.batch_size = batch_size
        self.stats = StoreStats()
        self._resolved: dict[BackboneSpec, ResolvedWeights] = {}
        self._trunks: dict[BackboneSpec, Trunk] = {}
        self._warned_corrupt = False

    def reset_stats(self) -> None:
        self.stats = StoreStats()

    def resolve(self, spec: BackboneSpec) -> ResolvedWeights:
        """Where ``spec``'s weights come from and its precision on this device (resolved once per store,
        so ``auto`` warns once)."""
        if spec not in self._resolved:
            self._resolved[spec] = resolve_weights(spec, self.weights_dir, self.device)
        return self._resolved[spec]

    def precision(self, spec: BackboneSpec) -> str:
        """The resolved extraction precision of ``spec`` on this store's device: ``fp32`` or ``bf16``."""
        return self.resolve(spec).provenance["precision"]

    def trunk_mode(self, spec: BackboneSpec) -> str:
        """How ``spec``'s trunk runs on this store's device when extracting: ``compiled`` or ``eager``."""
        return self.resolve(spec).provenance["trunk"]

    def _read(self, path: Path, recheck: bool = False) -> np.ndarray | None:
        """An entry's array; None when absent or corrupt (counted, and logged once per store, unless this is
        the re-read under the lock of an entry already found missing)."""
        try:
            return read_entry(path)
        except FileNotFoundError:
            return None
        except CorruptEntry as error:
            if recheck:
                return None
            self.stats.corrupt_entries += 1
            if not self._warned_corrupt:
                self._warned_corrupt = True
                log.warning("corrupt feature-store entry, recomputing it (further ones are only counted): %s", error)
            return None

    def trunk(self, spec: BackboneSpec) -> Trunk:
        """The frozen trunk for ``spec`` on this store's device, channels-last (built on first use)."""
        if spec not in self._trunks:
            trunk = build_trunk(self.resolve(spec)).to(self.device, memory_format=torch.channels_last)
            self._trunks[spec] = trunk
        return self._trunks[spec]

    def visual_key(
        self, dataset_fingerprint: str, spec: BackboneSpec, preprocess: PreprocessConfig, transform: dict | None = None
    ) -> dict[str, Any]:
        """Everything but (episode, frame) that decides a visual entry's content."""
        return {
            "kind": "visual",
            "version": STORE_VERSION,
            "dataset": dataset_fingerprint or "content-addressed",
            "weights": self.resolve(spec).identity,
            "precision": self.precision(spec),
            "trunk": self.trunk_mode(spec),
            "crop_box": list(preprocess.crop_box) if preprocess.crop_box else None,
            "image_size": preprocess.image_size,
            "transform": transform,
        }

    def _context_dir(self, kind: str, key: dict[str, Any]) -> Path:
        folder = self.root / kind / _digest(key)
        if not (folder / "key.json").is_file():
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".key.json.{uuid.uuid4().hex}.tmp"
            tmp.write_text(json.dumps(key, indent=2, sort_keys=True))
            os.replace(tmp, folder / "key.json")
        return folder

    def visual(
        self,
        episodes: Sequence[Episode],
        spec: BackboneSpec,
        preprocess: PreprocessConfig,
        progress: Progress | None = None,
    ) -> list[np.ndarray]:
        """Backbone features ``[T_i, D]`` of each episode's sampled frames (see :func:`sampled_indices`).

        Frames already in the store are read; the rest are extracted in batches of ``batch_size``
        and written. Each episode is keyed by its own dataset fingerprint and frame transform.
        """
        rows: list[list[np.ndarray | None]] = []
        missing: list[_Slot] = []
        for e, episode in enumerate(episodes):
            transform = frames_transform(episode)
            key = self.visual_key(episode.dataset_fingerprint, spec, preprocess, transform)
            folder = self._context_dir("visual", key)
            row: list[np.ndarray | None] = []
            for position, frame in enumerate(sampled_indices(episode, preprocess)):
                path = self._frame_path(folder, episode, int(frame), transform is not None)
                cached = self._read(path)
                row.append(cached)
                if cached is None:
                    missing.append(_Slot(e, position, int(frame), path, folder))
                else:
                    self.stats.cache_hits += 1
            rows.append(row)
        if missing:
            started = time.perf_counter()
            with (progress or _silent)(f"extracting {spec.name} features", len(missing)) as advance:
                for start in range(0, len(missing), self.batch_size):
                    chunk = missing[start : start + self.batch_size]
                    for slot, features in self._extract(chunk, episodes, spec, preprocess):
                        rows[slot.episode][slot.position] = features
                    advance(len(chunk))
            self.stats.extract_seconds += time.perf_counter() - started
        return [np.stack(row).astype(np.float32, copy=False) for row in rows]

    def _frame_path(self, folder: Path, episode: Episode, frame: int, noisy: bool) -> Path:
        if episode.dataset_fingerprint:
            return folder / _episode_dir(episode.id) / f"{frame:06d}{ENTRY_SUFFIX}"
        frames = episode.frames.base if noisy else episode.frames  # clean pixels name the entry
        pixels = np.ascontiguousarray(frames[frame])
        name = hashlib.sha256(pixels.tobytes() + str(pixels.shape).encode()).hexdigest()[:40]
        if noisy:  # the noise mask depends on (episode id, frame index): part of a noisy entry's name
            name += f"-{_episode_dir(episode.id)}-{frame}"
        return folder / "content" / name[:2] / f"{name}{ENTRY_SUFFIX}"

    def _extract(
        self, chunk: list[_Slot], episodes: Sequence[Episode], spec: BackboneSpec, preprocess: PreprocessConfig
    ) -> Iterator[tuple[_Slot, np.ndarray]]:
        """Fill ``chunk``: re-read entries another process wrote meanwhile, extract the rest."""
        with contextlib.ExitStack() as locks:
            for folder in sorted({slot.folder for slot in chunk}):  # one order everywhere: no deadlock
                locks.enter_context(_locked(folder))
            todo = []
            for slot in chunk:
                cached = self._read(slot.path, recheck=True)
                if cached is None:
                    todo.append(slot)
                else:
                    self.stats.cache_hits += 1
                    yield slot, cached
            if not todo:
                return
            images = np.stack([frame_image(episodes[s.episode], s.frame, preprocess) for s in todo])
            features = self.forward(spec, images)
            for slot, row in zip(todo, features, strict=True):
                write_entry(slot.path, row)
                yield slot, row

    def forward(self, spec: BackboneSpec, images: np.ndarray) -> np.ndarray:
        """uint8 images ``[B, S, S, 3]`` → float32 features ``[B, D]`` (one counted backbone pass).

        Channels-last, under bf16 autocast when ``spec``'s precision resolves to bf16 on this device,
        through the compiled trunk when ``spec``'s trunk mode resolves to compiled.
        """
        batch = torch.from_numpy(self.trunk(spec).prepare(images)).to(self.device)
        device_type = torch.device(self.device).type
        bf16 = self.precision(spec) == "bf16"
        with torch.inference_mode(), torch.autocast(device_type, dtype=torch.bfloat16, enabled=bf16):
            if self.trunk_mode(spec) == "compiled":
                out = self._compiled_forward(spec, batch.contiguous(memory_format=torch.channels_last))
            else:
                out = self.trunk(spec)(batch.contiguous(memory_format=torch.channels_last))
        self.stats.forward_passes += 1
        self.stats.frames_extracted += len(images)
        return out.float().cpu().numpy()

    def _compiled_forward(self, spec: BackboneSpec, batch: torch.Tensor) -> torch.Tensor:
        """``batch`` through the process's compiled trunk of ``spec`` (compiled on first use; a failure to
        compile is a configuration problem, named as such, and is not cached)."""
        key = (spec, self.device, json.dumps(self.resolve(spec).provenance, sort_keys=True))
        if key not in _COMPILED_TRUNKS:
            _COMPILED_TRUNKS[key] = compile_trunk(self.trunk(spec))
        try:
            return _COMPILED_TRUNKS[key](batch)
        except Exception as error:
            del _COMPILED_TRUNKS[key]
            message = f"torch.compile of the {spec.name} trunk failed ({type(error).__name__}: {error}); "
            raise ConfigError(message + "set the method's trunk: eager") from error

    def mfcc(self, episodes: Sequence[Episode], preprocess: PreprocessConfig) -> list[np.ndarray]:
        """MFCC matrices ``[n_mfcc, F]`` (cached for episodes loaded from a fingerprinted dataset)."""
        fields = ("window_s", "audio_rate", "n_mfcc", "n_fft", "hop_length")
        out = []
        for episode in episodes:
            if not episode.dataset_fingerprint:
                out.append(self._compute_mfcc(episode, preprocess))
                continue
            key = {
                "kind": "mfcc",
                "version": STORE_VERSION,
                "dataset": episode.dataset_fingerprint,
                "librosa": version("librosa"),
                **{f: getattr(preprocess, f) for f in fields},
            }
            path = self._context_dir("mfcc", key) / f"{_episode_dir(episode.id)}{ENTRY_SUFFIX}"
            cached = self._read(path)
            if cached is None:
                cached = self._compute_mfcc(episode, preprocess)
                write_entry(path, cached)
            else:
                self.stats.mfcc_hits += 1
            out.append(cached)
        return out

    def _compute_mfcc(self, episode: Episode, preprocess: PreprocessConfig) -> np.ndarray:
        """One episode's MFCCs, timed as extraction: a run's training and test times must not depend on
        whether it happened to be the first to need an episode's MFCCs (librosa's first call in a
        process also compiles its numba kernels)."""
        started = time.perf_counter()
        features = mfcc_features(episode, preprocess)
        self.stats.mfcc_computed += 1
        self.stats.extract_seconds += time.perf_counter() - started
        return features

    def stats_dict(self) -> dict[str, float]:
        return asdict(self.stats)


@contextlib.contextmanager
def _silent(description: str, total: int | None = None) -> Iterator[Callable[..., None]]:
    yield lambda n=1: None


TEMPORARY_GRACE_SECONDS = 3600.0
"""A writer's temporary file younger than this may still be in use; older ones are left by a killed writer."""


@dataclass
class StoreReport:
    """What :func:`verify_store` found under a store root (paths relative to it)."""

    root: str
    entries: int = 0  # checksummed entries read
    bytes: int = 0
    corrupt: list[str] = field(default_factory=list)  # failed checksum or format: recomputed when next needed
    bad_keys: list[str] = field(default_factory=list)  # key.json missing, unreadable or not its folder's hash
    stale_temporaries: list[str] = field(default_factory=list)  # left by killed writers
    unchecked: int = 0  # store-version-1 entries (.npy, no checksum; no current key reads them)
    removed: int = 0  # files deleted by fix

    @property
    def problems(self) -> int:
        return len(self.corrupt) + len(self.bad_keys) + len(self.stale_temporaries) - self.removed

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "problems": self.problems}


def _key_matches(folder: Path) -> bool:
    try:
        return _digest(json.loads((folder / "key.json").read_text())) == folder.name
    except (OSError, ValueError):
        return False


def verify_store(root: str | Path, fix: bool = False) -> StoreReport:
    """Read every entry under ``root`` and check its checksum, every context folder's key, and leftovers.

    ``fix`` deletes what is damaged: corrupt entries and wrong keys (the next run that needs them writes
    them again) and stale temporary files. Nothing valid is touched.
    """
    root = Path(root)
    report = StoreReport(str(root))
    now = time.time()
    damaged: list[Path] = []
    for kind in ("visual", "mfcc"):
        refuse_link(root / kind, "feature-store folder")
    contexts = sorted(path for kind in ("visual", "mfcc") for path in (root / kind).glob("*") if path.is_dir())
    for context in contexts:
        refuse_link(context, "feature-store context folder")  # never read, nor clean, through a link
        if not _key_matches(context):
            report.bad_keys.append(str((context / "key.json").relative_to(root)))
            if (context / "key.json").is_file():
                damaged.append(context / "key.json")
        for path in sorted(context.rglob("*")):
            if not path.is_file() or path.name in ("key.json", ".lock"):
                continue
            if path.name.endswith(".tmp"):
                if now - path.stat().st_mtime > TEMPORARY_GRACE_SECONDS:
                    report.stale_temporaries.append(str(path.relative_to(root)))
                    damaged.append(path)
            elif path.suffix == ENTRY_SUFFIX:
                report.bytes += path.stat().st_size
                try:
                    read_entry(path)
                    report.entries += 1
                except CorruptEntry:
                    report.corrupt.append(str(path.relative_to(root)))
                    damaged.append(path)
            elif path.suffix == ".npy":
                report.unchecked += 1
    if fix:
        for path in damaged:
            path.unlink(missing_ok=True)
            report.removed += 1
    return report


def open_store(
    settings: Any = None,
    *,
    cache_dir: str | Path | None = None,
    device: str | None = None,
    weights_dir: str | Path | None = None,
) -> FeatureStore:
    """The feature store a command's settings point at: the one construction every command, worker and method uses.

    ``settings`` is anything with ``cache_dir``, ``device`` and ``weights_dir`` (``Resources``, the benchmark's
    options, a worker's run environment); a keyword given overrides it; what neither gives is the default
    (``$CLUE_AI_CACHE`` or ``./cache/features``, CUDA when present).
    """
    cache_dir = cache_dir or getattr(settings, "cache_dir", None) or default_cache_dir()
    device = device or getattr(settings, "device", None)
    weights_dir = weights_dir or getattr(settings, "weights_dir", None)
    return FeatureStore(cache_dir, device=device, weights_dir=weights_dir)
