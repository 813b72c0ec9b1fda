"""A dataset is used only as it was finalised: opening verifies the files against the manifest, every
stream is checked against its metadata, and labels outside the classes are refused before any split."""

from __future__ import annotations

import json
import os
import shutil
import time

import numpy as np
import pytest
import soundfile as sf
import yaml
from click.testing import CliRunner

from clue_ai.cli import main
from clue_ai.data import Dataset, DatasetWriter, manifest
from clue_ai.data.native import compute_fingerprint, finalise, write_info
from clue_ai.errors import DataError
from tests.conftest import PAPER_CLASSES, make_episode, write_dataset


@pytest.fixture
def ds(tmp_path):
    episodes = [make_episode(f"e{i}", PAPER_CLASSES[i % 2], seed=i, sample_rate=16000) for i in range(4)]
    return write_dataset(tmp_path / "ds", episodes)


def hashes_during(monkeypatch, action) -> list[str]:
    """The files ``action`` reads in full to hash them."""
    read = []
    real = manifest.file_sha256

    def counting(path, *args):
        read.append(path.name)
        return real(path, *args)

    monkeypatch.setattr(manifest, "file_sha256", counting)
    action()
    return read


# -- identity from content (issue 14, "what fails" 2) ------------------------------------------


def test_an_episode_copied_in_is_refused_until_refinalised(ds):
    before = Dataset.open(ds).fingerprint
    shutil.copytree(ds / "e1", ds / "e9")
    meta = json.loads((ds / "e9" / "meta.json").read_text())
    (ds / "e9" / "meta.json").write_text(json.dumps({**meta, "id": "e9"}))
    with pytest.raises(DataError) as refused:
        Dataset.open(ds)
    message = str(refused.value)
    assert "\n" not in message and message.startswith("e9/")
    assert "added e9/ (" in message and f"clue-ai dataset finalise {ds}" in message
    result = CliRunner().invoke(main, ["-q", "dataset", "finalise", str(ds)])
    assert result.exit_code == 0, result.output
    after = Dataset.open(ds)
    assert after.fingerprint != before and len(after) == 5 and after.fingerprint == compute_fingerprint(ds, after.info)


def test_a_deleted_frame_is_refused_even_when_only_the_fingerprint_is_asked(ds):
    (ds / "e2" / "frames" / "000003.png").unlink()
    with pytest.raises(DataError, match=r"^e2/frames/000003.png: dataset changed .*removed e2/frames/000003.png"):
        Dataset.open(ds)
    lazy = Dataset.open(ds, verify=False)  # what `dataset check` uses to inspect it
    with pytest.raises(DataError, match="dataset finalise"):
        lazy.fingerprint  # noqa: B018 - the property verifies


def test_an_edited_wav_is_refused(ds):
    audio, rate = sf.read(ds / "e0" / "audio.wav", dtype="float32")
    sf.write(ds / "e0" / "audio.wav", audio * 0.5, rate, subtype="FLOAT")
    with pytest.raises(DataError, match=r"modified e0/audio.wav"):
        Dataset.open(ds)


def test_classes_edited_in_dataset_yaml_are_refused(ds):
    info = yaml.safe_load((ds / "dataset.yaml").read_text())
    info["classes"] = list(reversed(info["classes"]))
    (ds / "dataset.yaml").write_text(yaml.safe_dump(info))
    with pytest.raises(DataError, match=r"classes or format version in dataset\.yaml"):
        Dataset.open(ds)


def test_unchanged_open_hashes_only_metadata_and_a_touched_file_once(ds, monkeypatch):
    metadata = sorted(["meta.json", "frames.csv"] * 4)  # tiny, hashed on every open; media files by stat
    time.sleep(0.02)  # past the manifest's timestamp tick: no entry is racily clean
    Dataset.open(ds)  # refreshes entries written in the same tick as the manifest
    written = (ds / "manifest.json").stat().st_mtime_ns
    assert sorted(hashes_during(monkeypatch, lambda: Dataset.open(ds))) == metadata
    assert (ds / "manifest.json").stat().st_mtime_ns == written  # an unchanged open writes nothing
    stamp = time.time_ns()
    os.utime(ds / "e1" / "proprio.csv", ns=(stamp, stamp))  # same bytes, new mtime
    assert sorted(hashes_during(monkeypatch, lambda: Dataset.open(ds))) == sorted([*metadata, "proprio.csv"])
    time.sleep(0.02)
    Dataset.open(ds)
    assert sorted(hashes_during(monkeypatch, lambda: Dataset.open(ds))) == metadata


def test_a_label_edited_keeping_size_and_mtime_is_refused_until_refinalised(ds):
    meta_path = ds / "e1" / "meta.json"
    old = time.time_ns() - 10**10
    os.utime(meta_path, ns=(old, old))
    before = Dataset.open(ds).fingerprint  # records the old mtime: the manifest now vouches for it by stat
    text = meta_path.read_text()
    edited = text.replace('"label": "LOC"', '"label": "DIS"')
    assert edited != text and len(edited) == len(text)
    meta_path.write_text(edited)
    os.utime(meta_path, ns=(old, old))
    with pytest.raises(DataError, match=r"^e1/meta.json: .*modified e1/meta.json"):
        Dataset.open(ds)
    runner = CliRunner()
    for args in (
        ["dataset", "info", str(ds)],
        ["train", str(ds), "--method", "ipca-hmm", "--out", str(ds.parent / "m")],
    ):
        result = runner.invoke(main, ["-q", *args])
        assert result.exit_code == 1 and "modified e1/meta.json" in result.output, result.output
    assert runner.invoke(main, ["-q", "dataset", "finalise", str(ds)]).exit_code == 0
    after = Dataset.open(ds)
    assert after.fingerprint != before and after.labels[1] == "DIS"


def test_a_dataset_without_manifest_is_verified_in_full_once(ds):
    fingerprint = Dataset.open(ds).fingerprint
    (ds / "manifest.json").unlink()  # as finalised by an older clue-ai
    assert Dataset.open(ds).fingerprint == fingerprint
    assert manifest.load(ds).fingerprint == fingerprint  # written on that first open
    (ds / "manifest.json").unlink()
    (ds / "e3" / "proprio.csv").write_text("time,openness,force\n0,0.5,1\n")
    with pytest.raises(DataError, match=r"dataset.yaml: dataset changed since it was finalised \(content is sha256:"):
        Dataset.open(ds)


def test_a_stale_manifest_from_another_finalise_is_not_trusted(ds):
    (ds / "manifest.json").write_text(
        json.dumps({"version": 1, "fingerprint": "sha256:other", "header": {}, "files": {}})
    )
    Dataset.open(ds)  # verified in full instead, and the manifest rewritten
    assert manifest.load(ds).fingerprint == Dataset.open(ds).fingerprint


def test_unfinalised_dataset_is_named_by_every_command(tmp_path):
    root = tmp_path / "partial"
    writer = DatasetWriter(root, name="t", classes=PAPER_CLASSES)  # as an interrupted simulate leaves it
    writer.write(make_episode("a"))
    dataset = Dataset.open(root)
    assert not dataset.finalised
    with pytest.raises(DataError, match="not finalised"):
        dataset.fingerprint  # noqa: B018
    for args in (["dataset", "info", str(root)], ["dataset", "preview", str(root), "--out", str(tmp_path / "p.png")]):
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 1 and "is not finalised" in result.output and "dataset finalise" in result.output
    assert not (tmp_path / "p.png").exists()


def test_finalise_refuses_a_broken_dataset_and_changes_nothing(ds):
    before = (ds / "dataset.yaml").read_text()
    (ds / "e1" / "frames" / "000001.png").write_bytes(b"not a png")
    result = CliRunner().invoke(main, ["-q", "dataset", "finalise", str(ds)])
    assert result.exit_code == 1 and "e1/frames/000001.png: cannot decode image" in result.output
    assert "nothing was finalised" in result.output and (ds / "dataset.yaml").read_text() == before


@pytest.mark.parametrize("codec", ["jpg", "png"])
def test_a_frame_cut_to_half_its_bytes_is_refused_everywhere(tmp_path, codec):
    episodes = [make_episode(f"e{i}", PAPER_CLASSES[i % 2], seed=i, size=(64, 96)) for i in range(2)]
    root = write_dataset(tmp_path / "ds", episodes, frame_codec=codec)
    relpath = f"e1/frames/000001.{codec}"
    frame = root / relpath
    frame.write_bytes(frame.read_bytes()[: frame.stat().st_size // 2])
    expected = f"{relpath}: cannot decode image: truncated {'JPEG' if codec == 'jpg' else 'PNG'}"
    for command in ("finalise", "check"):
        result = CliRunner().invoke(main, ["-q", "dataset", command, str(root)])
        assert result.exit_code == 1 and expected in result.output, (command, result.output)
    _bless(root)  # as if an older build had finalised it: loading still refuses the frame
    with pytest.raises(DataError, match=r"truncated"):
        np.asarray(Dataset.open(root).load("e1").frames)


# -- every stream checked against its metadata (issue 14, "what fails" 4) ----------------------


def _bless(root):
    """Record the dataset's content as it is, unchecked and without a manifest (as a buggy or older writer would)."""
    info = Dataset.open(root, verify=False).info
    info.fingerprint = compute_fingerprint(root, info)
    write_info(root, info)
    (root / "manifest.json").unlink()


def test_a_wav_at_another_rate_than_meta_json_is_refused(ds):
    audio, _ = sf.read(ds / "e0" / "audio.wav", dtype="float32")
    sf.write(ds / "e0" / "audio.wav", audio, 8000, subtype="FLOAT")
    _bless(ds)
    dataset = Dataset.open(ds)
    expected = "e0/audio.wav [sample_rate]: the WAV sample rate is 8000, but meta.json says 16000"
    with pytest.raises(DataError, match=expected.replace("[", r"\[").replace("]", r"\]")):
        dataset.load("e0")
    assert expected in [str(p) for p in dataset.check()]
    result = CliRunner().invoke(main, ["-q", "dataset", "check", str(ds)])
    assert result.exit_code == 1 and expected in result.output


def _edit_meta(root, episode, **streams):
    path = root / episode / "meta.json"
    meta = json.loads(path.read_text())
    for name, fields in streams.items():
        meta["streams"][name].update(fields)
    path.write_text(json.dumps(meta))


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ({"audio": {"sample_rate": "sixteen-k"}}, "e1/meta.json [streams.audio.sample_rate]: Input should be a valid"),
        ({"audio": {"sample_rate": 16000.0}}, "e1/meta.json [streams.audio.sample_rate]: Input should be a valid"),
        ({"frames": {"height": "48"}}, "e1/meta.json [streams.frames.height]"),
        ({"frames": {"codec": "gif"}}, "e1/meta.json [streams.frames.codec]: Value error, unknown codec 'gif'"),
        ({"frames": {"count": 7}}, "e1/frames.csv [frames]: the frame count is 6, but meta.json says 7"),
        ({"frames": {"rate_hz": 2.0}}, "e1/frames.csv [frame_times]: the frame rate (Hz) is 1, but meta.json says 2"),
        (
            {"proprio": {"samples": 1}},
            "e1/proprio.csv [proprio]: the gripper sample count is 300, but meta.json says 1",
        ),
        ({"proprio": {"rate_hz": 100.0}}, "e1/proprio.csv [proprio_times]: the gripper rate (Hz) is 50"),
        ({"audio": {"samples": 5}}, "e1/audio.wav [audio]: the sample count is 96000, but meta.json says 5"),
        ({"audio": {"bits": 16}}, "e1/meta.json [streams.audio.bits]: Extra inputs are not permitted"),
    ],
)
def test_meta_json_fields_are_typed_and_match_the_files(ds, edit, expected):
    _edit_meta(ds, "e1", **edit)
    _bless(ds)
    problems = [str(p) for p in Dataset.open(ds).check()]
    assert any(p.startswith(expected) for p in problems), problems
    with pytest.raises(DataError, match=r"^e1/"):
        Dataset.open(ds).load("e1")


def test_a_stereo_wav_is_refused(ds):
    audio, rate = sf.read(ds / "e2" / "audio.wav", dtype="float32")
    sf.write(ds / "e2" / "audio.wav", np.stack([audio, audio], axis=1), rate, subtype="FLOAT")
    _edit_meta(ds, "e2")
    _bless(ds)
    with pytest.raises(DataError, match=r"e2/audio.wav: WAV has 2 channels; the format stores mono"):
        Dataset.open(ds).load("e2")


def test_declared_sensor_settings_are_typed_and_matched(tmp_path):
    episode = make_episode("a", sample_rate=16000)
    root = write_dataset(tmp_path / "ds", [episode], sensors={"microphone": {"rate_hz": 8000}})
    problems = [str(p) for p in Dataset.open(root).check()]
    assert (
        "a/meta.json [streams.audio.sample_rate]: streams.audio.sample_rate is 16000, but dataset.yaml "
        in (problems[0][:99])
    )
    info = yaml.safe_load((root / "dataset.yaml").read_text())
    info["sensors"] = {"microphone": {"rate_hz": "fast"}}
    (root / "dataset.yaml").write_text(yaml.safe_dump(info))
    with pytest.raises(DataError, match=r"dataset.yaml \[sensors\]: Value error, microphone.rate_hz must be int"):
        Dataset.open(root)


# -- unknown labels (issue 14, "what fails" 5) --------------------------------------------------


def test_train_refuses_an_unknown_label_with_the_checks_message(tmp_path):
    episodes = [make_episode(f"s{i}", "SAFE", seed=i) for i in range(3)] + [make_episode("m0", "MYSTERY")]
    root = write_dataset(tmp_path / "ds", episodes, classes=["SAFE", "LOC", "MYSTERY"])
    info = Dataset.open(root).info
    info.classes = ["SAFE", "LOC"]  # a dataset whose classes no longer name every label
    finalise(root, info)
    expected = "m0/meta.json [label]: label 'MYSTERY' is not one of the dataset's classes ['SAFE', 'LOC']"
    with pytest.raises(DataError, match=r"m0/meta.json \[label\]: label 'MYSTERY'"):
        Dataset.open(root).labels  # noqa: B018
    assert expected in [str(p) for p in Dataset.open(root).check()]
    result = CliRunner().invoke(main, ["-q", "train", str(root), "--out", str(tmp_path / "model")])
    assert result.exit_code == 1, result.output
    assert expected in result.output and "fewer than 2 episodes" not in result.output
    assert "Traceback" not in result.output and not (tmp_path / "model").exists()


def test_a_frames_csv_row_that_names_no_frame_file_is_named(ds):
    index = ds / "e3" / "frames.csv"
    lines = index.read_text().splitlines()
    lines[2] = lines[2].split(",")[0] + ","  # found by the property test: an empty file cell
    index.write_text("\n".join(lines) + "\n")
    result = CliRunner().invoke(main, ["-q", "dataset", "finalise", str(ds)])
    assert result.exit_code == 1
    assert "e3/frames.csv [file]: rows [3]: file must be frames/<name>.png or .jpg" in result.output


def test_preview_marks_a_stream_one_episode_lacks_and_drops_one_all_lack(tmp_path):
    import warnings

    from clue_ai.data.preview import render_preview

    full, bare = make_episode("a", "SAFE"), make_episode("b", "LOC", seed=1)
    bare.proprio = bare.proprio_times = None
    mixed = write_dataset(tmp_path / "mixed", [full, bare])
    audio_only = make_episode("c", "SAFE", seed=2)
    audio_only.frames = audio_only.frame_times = audio_only.proprio = audio_only.proprio_times = None
    only = write_dataset(tmp_path / "audio-only", [audio_only])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. matplotlib's "No artists with labels found to put in legend"
        for root in (mixed, only):
            assert render_preview(Dataset.open(root), tmp_path / f"{root.name}.png").stat().st_size > 0
