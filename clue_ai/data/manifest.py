"""The per-file manifest that lets opening a dataset verify its content without reading it.

``manifest.json`` (beside ``dataset.yaml``, written when a dataset is finalised) records every episode
file's size, modification time and SHA-256, and the fingerprint they add up to. Verifying a dataset
then costs one ``stat`` per file: as git's index does, a file's hash is recomputed only when its size
or mtime differs from the manifest's, or when its mtime is not older than the manifest itself (a
"racily clean" file, changed in the same timestamp tick as the manifest was written). Episode metadata
(``meta.json``, which holds the label, and ``frames.csv``) is tiny and decides what an episode *is*, so it is
hashed on every open: an edit that keeps its size and mtime is refused too. The fingerprint
is a function of the per-file hashes (and the header), so a verified manifest gives the verified fingerprint
without recomputing it.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

MANIFEST_FILE = "manifest.json"
MANIFEST_VERSION = 1
METADATA_FILES = frozenset({"meta.json", "frames.csv"})  # tiny: an edit that keeps size and mtime is still seen


@dataclass(frozen=True)
class FileEntry:
    """What the manifest knows of one file: its stat signature and content hash (hex)."""

    size: int
    mtime_ns: int
    sha256: str


@dataclass(frozen=True)
class Manifest:
    """A loaded ``manifest.json``: the fingerprint it certifies, the header (format version and classes)
    that went into it, its entries and its own mtime."""

    fingerprint: str
    header: dict
    files: dict[str, FileEntry]
    written_ns: int


@dataclass
class Changes:
    """How the files on disk differ from a manifest (paths relative to the dataset root)."""

    added: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    modified: list[str] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.added or self.removed or self.modified)

    def first(self) -> str:
        return min(self.added + self.removed + self.modified)

    def describe(self, limit: int = 4) -> str:
        """One line: each kind of change with a few paths, whole episodes named once."""
        parts = []
        for kind, paths in (("added", self.added), ("removed", self.removed), ("modified", self.modified)):
            if paths:
                shown = _collapse(paths)
                more = f" and {len(shown) - limit} more" if len(shown) > limit else ""
                parts.append(f"{kind} {', '.join(shown[:limit])}{more}")
        return "; ".join(parts)


def _collapse(paths: list[str]) -> list[str]:
    """``ep9/meta.json, ep9/audio.wav, ...`` (every file of one episode) as ``ep9/ (N files)``."""
    by_episode: dict[str, list[str]] = {}
    for path in sorted(paths):
        by_episode.setdefault(path.split("/", 1)[0], []).append(path)
    out = []
    for episode, files in by_episode.items():
        out += [f"{episode}/ ({len(files)} files)"] if len(files) > 2 else files
    return out


def path_key(relpath: str) -> list[str]:
    """Sort key of a relative path by its parts, the order ``sorted(Path)`` gave the fingerprint."""
    return relpath.split("/")


def episode_folders(root: Path) -> list[os.DirEntry]:
    """The episode folders of a dataset: its non-hidden subfolders."""
    with os.scandir(root) as entries:
        return [e for e in entries if not e.name.startswith(".") and e.is_dir()]


def scan(root: Path) -> dict[str, tuple[int, int]]:
    """``{relative path: (size, mtime_ns)}`` of every file inside the episode folders."""
    found: dict[str, tuple[int, int]] = {}

    def walk(folder: str, prefix: str) -> None:
        with os.scandir(folder) as entries:
            for entry in entries:
                name = prefix + entry.name
                if entry.is_dir(follow_symlinks=False):
                    walk(entry.path, name + "/")
                elif entry.is_file():
                    stat = entry.stat()
                    found[name] = (stat.st_size, stat.st_mtime_ns)

    for episode in episode_folders(root):
        walk(episode.path, episode.name + "/")
    return found


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def header(format_version: int, classes: Iterable[str]) -> dict:
    """What of ``dataset.yaml`` enters the fingerprint."""
    return {"format_version": format_version, "classes": list(classes)}


def content_fingerprint(head: dict, hashes: Mapping[str, str]) -> str:
    """SHA-256 over the header (format version, classes) and every file's path and hash, in path order."""
    digest = hashlib.sha256()
    digest.update(json.dumps(head).encode())
    for relpath in sorted(hashes, key=path_key):
        digest.update(relpath.encode() + b"\0")
        digest.update(bytes.fromhex(hashes[relpath]))
    return "sha256:" + digest.hexdigest()


def load(root: Path) -> Manifest | None:
    """The dataset's manifest, or None when there is none or it cannot be read (it is then rebuilt)."""
    path = root / MANIFEST_FILE
    try:
        written_ns = path.stat().st_mtime_ns
        raw = json.loads(path.read_text())
        files = {rel: FileEntry(int(size), int(mtime), str(sha)) for rel, (size, mtime, sha) in raw["files"].items()}
        if raw.get("version") != MANIFEST_VERSION or not isinstance(raw["fingerprint"], str):
            return None
        return Manifest(raw["fingerprint"], dict(raw["header"]), files, written_ns)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def save(root: Path, fingerprint: str, head: dict, files: Mapping[str, FileEntry]) -> None:
    """Write the manifest atomically (a concurrent reader sees the old one or the new one)."""
    data = {
        "version": MANIFEST_VERSION,
        "fingerprint": fingerprint,
        "header": head,
        "files": {rel: [e.size, e.mtime_ns, e.sha256] for rel, e in sorted(files.items())},
    }
    tmp = root / f".{MANIFEST_FILE}.{uuid.uuid4().hex}.tmp"
    tmp.write_text(json.dumps(data, separators=(",", ":")))
    os.replace(tmp, root / MANIFEST_FILE)


def is_metadata(relpath: str) -> bool:
    """Whether a dataset file is an episode's small metadata (its label, its frame index): hashed on every open."""
    return relpath.rsplit("/", 1)[-1] in METADATA_FILES


def _stat_clean(entry: FileEntry | None, stat: tuple[int, int], manifest: Manifest) -> bool:
    """Whether ``stat`` is the entry's, recorded before the manifest was written (not "racily clean")."""
    return entry is not None and (entry.size, entry.mtime_ns) == stat and entry.mtime_ns < manifest.written_ns


def _trusted(relpath: str, entry: FileEntry | None, stat: tuple[int, int], manifest: Manifest) -> bool:
    """Whether the entry vouches for the file without reading it: media files by stat, metadata never."""
    return not is_metadata(relpath) and _stat_clean(entry, stat, manifest)


def build(root: Path, previous: Manifest | None = None) -> dict[str, FileEntry]:
    """Entries for the files on disk now, hashing only those ``previous`` cannot vouch for."""
    entries = {}
    for relpath, stat in scan(root).items():
        old = previous.files.get(relpath) if previous else None
        if previous is not None and _trusted(relpath, old, stat, previous):
            entries[relpath] = old
        else:
            entries[relpath] = FileEntry(*stat, file_sha256(root / relpath))
    return entries


def compare(recorded: Manifest, entries: Mapping[str, FileEntry]) -> Changes:
    """How fully hashed ``entries`` differ from a manifest."""
    return Changes(
        added=sorted(set(entries) - set(recorded.files)),
        removed=sorted(set(recorded.files) - set(entries)),
        modified=sorted(
            k for k in entries.keys() & recorded.files.keys() if entries[k].sha256 != recorded.files[k].sha256
        ),
    )


def verify(root: Path, manifest: Manifest) -> tuple[dict[str, FileEntry], Changes, bool]:
    """The current entries, how the files differ from ``manifest``, and whether any entry was re-hashed
    (its stat changed but not its content: the manifest is worth refreshing)."""
    current = scan(root)
    changes = Changes(
        added=sorted(set(current) - set(manifest.files)), removed=sorted(set(manifest.files) - set(current))
    )
    entries: dict[str, FileEntry] = {}
    rehashed = False
    for relpath, stat in current.items():
        old = manifest.files.get(relpath)
        if old is None:
            continue
        if _trusted(relpath, old, stat, manifest):
            entries[relpath] = old
            continue
        entries[relpath] = FileEntry(*stat, file_sha256(root / relpath))
        if entries[relpath].sha256 != old.sha256:
            changes.modified.append(relpath)
        elif not _stat_clean(old, stat, manifest):
            rehashed = True
    changes.modified.sort()
    return entries, changes, rehashed
