"""Property: whatever is done to a valid episode's files, the suite either accepts the result and it
works, or refuses it with lines naming the file; never a traceback, never a changed file used silently.

Each example copies a tiny valid dataset, applies one random corruption (truncation, NaN, a wrong type in
meta.json, a wrong rate, a missing file, reordered rows, flipped bytes) and then asserts that

* opening it for training refuses it, naming the changed file (the content differs from what was finalised);
* ``clue-ai dataset check`` exits 1 and names the changed file, without a traceback;
* ``clue-ai dataset finalise`` either refuses (exit 1, lines naming the episode's files) or accepts, and
  an accepted dataset opens and every episode loads with all its frames decoded.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

from clue_ai.cli import main
from clue_ai.data import Dataset
from clue_ai.errors import DataError
from tests.conftest import make_episode, write_dataset

set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "clue-ai-hypothesis")  # no .hypothesis/ in the repo
EPISODE = "e0"
FILES = ["meta.json", "frames.csv", "proprio.csv", "audio.wav", "frames/000001.png", "depth/000002.png"]
CSVS = ["frames.csv", "proprio.csv"]
META_FIELDS = [
    ("label",),
    ("task",),
    ("modalities",),
    ("duration",),
    ("anomaly_time",),
    ("streams", "frames", "count"),
    ("streams", "frames", "height"),
    ("streams", "frames", "rate_hz"),
    ("streams", "frames", "depth"),
    ("streams", "audio", "sample_rate"),
    ("streams", "audio", "samples"),
    ("streams", "proprio", "rate_hz"),
    ("meta",),
]
WRONG_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["", "x", "sixteen-k", "16000", "nan", "SAFE"]),
    st.lists(st.integers(0, 3), max_size=3),
    st.just({"x": 1}),
)


@pytest.fixture(scope="module")
def template() -> Path:
    root = Path(tempfile.mkdtemp(prefix="clue-corrupt-")) / "ds"
    episodes = [
        make_episode(EPISODE, "SAFE", seed=1, n_frames=4, size=(8, 8), sample_rate=1000, proprio_hz=10, depth=True),
        make_episode("e1", "LOC", seed=2, n_frames=4, size=(8, 8), sample_rate=1000, proprio_hz=10),
    ]
    write_dataset(root, episodes, classes=["SAFE", "LOC"])
    yield root
    shutil.rmtree(root.parent)


def truncate(draw, folder: Path) -> str:
    name = draw(st.sampled_from(FILES))
    data = (folder / name).read_bytes()
    (folder / name).write_bytes(data[: draw(st.integers(0, len(data) - 1))])
    return name


def flip_bytes(draw, folder: Path) -> str:
    name = draw(st.sampled_from(FILES))
    data = bytearray((folder / name).read_bytes())
    at = draw(st.integers(0, len(data) - 1))
    data[at] ^= draw(st.integers(1, 255))
    (folder / name).write_bytes(bytes(data))
    return name


def nan_cell(draw, folder: Path) -> str:
    name = draw(st.sampled_from(CSVS))
    lines = (folder / name).read_text().splitlines()
    row = draw(st.integers(1, len(lines) - 1))
    cells = lines[row].split(",")
    cells[draw(st.integers(0, len(cells) - 1))] = draw(st.sampled_from(["nan", "inf", "-1e9", "", "x"]))
    lines[row] = ",".join(cells)
    (folder / name).write_text("\n".join(lines) + "\n")
    return name


def reorder_rows(draw, folder: Path) -> str:
    name = draw(st.sampled_from(CSVS))
    lines = (folder / name).read_text().splitlines()
    body = lines[1:]
    order = draw(st.permutations(range(len(body))).filter(lambda p: list(p) != sorted(p)))
    (folder / name).write_text("\n".join([lines[0], *(body[i] for i in order)]) + "\n")
    return name


def drop_rows(draw, folder: Path) -> str:
    name = draw(st.sampled_from(CSVS))
    lines = (folder / name).read_text().splitlines()
    gone = draw(st.integers(1, len(lines) - 1))
    (folder / name).write_text("\n".join(lines[:gone] + lines[gone + 1 :]) + "\n")
    return name


def wrong_type(draw, folder: Path) -> str:
    meta = json.loads((folder / "meta.json").read_text())
    path = draw(st.sampled_from(META_FIELDS))
    target = meta
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = draw(WRONG_VALUES.filter(lambda v: v != target[path[-1]]))
    (folder / "meta.json").write_text(json.dumps(meta))
    return "meta.json"


def wrong_rate(draw, folder: Path) -> str:
    if draw(st.booleans()):
        audio, _ = sf.read(folder / "audio.wav", dtype="float32")
        sf.write(folder / "audio.wav", audio, draw(st.sampled_from([800, 2000, 16000])), subtype="FLOAT")
        return "audio.wav"
    lines = (folder / "proprio.csv").read_text().splitlines()
    scale = draw(st.sampled_from([0.5, 2.0]))
    rows = [line.split(",") for line in lines[1:]]
    rows = [[repr(float(t) * scale), *rest] for t, *rest in rows]
    (folder / "proprio.csv").write_text("\n".join([lines[0], *(",".join(r) for r in rows)]) + "\n")
    return "proprio.csv"


def remove_file(draw, folder: Path) -> str:
    name = draw(st.sampled_from(FILES))
    (folder / name).unlink()
    return name


CORRUPTIONS = [truncate, flip_bytes, nan_cell, reorder_rows, drop_rows, wrong_type, wrong_rate, remove_file]


def no_traceback(result) -> None:
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    assert "Traceback" not in result.output


@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_corrupted_episode_is_refused_with_its_file_named_or_works(template, data):
    work = Path(tempfile.mkdtemp(prefix="clue-case-"))
    try:
        root = work / "ds"
        shutil.copytree(template, root)
        corruption = data.draw(st.sampled_from(CORRUPTIONS))
        name = corruption(data.draw, root / EPISODE)
        changed = f"{EPISODE}/{name}"

        with pytest.raises(DataError) as refused:  # loading for training: the content is not what was finalised
            Dataset.open(root)
        assert "\n" not in str(refused.value) and changed in str(refused.value)

        check = CliRunner().invoke(main, ["-q", "dataset", "check", str(root)])
        no_traceback(check)
        assert check.exit_code == 1 and changed in check.output

        finalise = CliRunner().invoke(main, ["-q", "dataset", "finalise", str(root)])
        no_traceback(finalise)
        if finalise.exit_code == 0:  # accepted: it must then work end to end
            dataset = Dataset.open(root)
            for episode_id in dataset.ids:
                episode = dataset.load(episode_id)
                if episode.frames is not None:
                    assert np.asarray(episode.frames).shape[0] == len(episode.frame_times)
            assert sorted(set(dataset.labels)) == ["LOC", "SAFE"]
        else:
            problems = [line for line in finalise.output.splitlines() if not line.endswith("nothing was finalised")]
            assert problems and all(line.startswith(f"{EPISODE}/") for line in problems), finalise.output
            with pytest.raises(DataError):
                Dataset.open(root)  # still refused: finalise changed nothing
    finally:
        shutil.rmtree(work)


@pytest.fixture(scope="module")
def jpeg_template() -> Path:
    root = Path(tempfile.mkdtemp(prefix="clue-corrupt-jpg-")) / "ds"
    episodes = [make_episode(EPISODE, "SAFE", seed=1, n_frames=4, size=(16, 16), sample_rate=1000, proprio_hz=10)]
    write_dataset(root, episodes, classes=["SAFE", "LOC"], frame_codec="jpg")
    yield root
    shutil.rmtree(root.parent)


STREAM_FILES = [*FILES, "frames/000001.jpg"]  # every stream's files, a JPEG frame among them


@settings(max_examples=40, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_truncated_file_of_any_stream_is_refused_by_check_and_finalise(template, jpeg_template, data):
    name = data.draw(st.sampled_from(STREAM_FILES))
    work = Path(tempfile.mkdtemp(prefix="clue-trunc-"))
    try:
        root = work / "ds"
        shutil.copytree(jpeg_template if name.endswith(".jpg") else template, root)
        path = root / EPISODE / name
        content = path.read_bytes()
        if name.endswith(".csv"):  # cut after a row: a shortened last number would still be a valid row
            cut = data.draw(st.sampled_from([i + 1 for i, byte in enumerate(content[:-1]) if byte == ord("\n")]))
        else:
            cut = data.draw(st.integers(0, len(content) - 1))
        path.write_bytes(content[:cut])
        changed = f"{EPISODE}/{name}"
        for command in ("check", "finalise"):
            result = CliRunner().invoke(main, ["-q", "dataset", command, str(root)])
            no_traceback(result)
            assert result.exit_code == 1 and changed in result.output, (command, result.output)
    finally:
        shutil.rmtree(work)
