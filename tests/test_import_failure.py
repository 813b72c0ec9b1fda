"""The FAILURE (FINO-Net) importer on a small dataset laid out as published, built in the test."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import soundfile as sf
import yaml
from click.testing import CliRunner

from clue_ai.cli import main
from clue_ai.data import Dataset
from clue_ai.errors import DataError
from clue_ai.importers import execute
from clue_ai.importers.failure import plan_failure

ORIGIN = 1_600_000_000.25  # absolute ROS time of the first frame
STEP = 0.5
SIZE = (24, 32)


def _frame(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (*SIZE, 3), dtype=np.uint8)


def _bag(root: Path, action: str, bag: str, n: int, depth: str | None, seed: int) -> None:
    frames = root / "imgs_awb" / action / bag
    frames.mkdir(parents=True)
    for i in range(n):
        stem = f"frame{i * 24:07d}"  # the released stems jump by the camera's frame counter
        cv2.imwrite(str(frames / f"{stem}.png"), cv2.cvtColor(_frame(seed + i), cv2.COLOR_RGB2BGR))
        (frames / f"{stem}.txt").write_text(f"{ORIGIN + i * STEP:.6f}\n")
        if depth:
            folder = root / "depth_imgs" / action / bag
            folder.mkdir(parents=True, exist_ok=True)
            mm = np.full(SIZE, 700 + 10 * i, np.uint16)
            image = mm if depth == "uint16" else (mm / 1000.0).astype(np.float32)
            assert cv2.imwrite(str(folder / f"{stem}.tiff"), image)


def _wav(root: Path, action: str, bag: str, seconds: float, channels: int) -> None:
    folder = root / "audio" / action
    folder.mkdir(parents=True, exist_ok=True)
    samples = np.random.default_rng(1).uniform(-0.5, 0.5, (int(seconds * 8000), channels)).astype(np.float32)
    sf.write(folder / f"{bag}.wav", samples, 8000, subtype="PCM_16")


def failure_folder(root: Path, bags: int, audio_every: int = 1, action: str = "place") -> Path:
    """A FAILURE-layout folder of ``bags`` bags of one action, alternately success and failure (failing 1 s in),
    with depth, and audio for all but every ``audio_every``-th bag (1: all have audio)."""
    rows = ["name,label,start"]
    for k in range(bags):
        _bag(root, action, str(k), 4 + k % 3, "uint16", seed=10 * k)
        if audio_every == 1 or k % audio_every:
            _wav(root, action, str(k), 2.0, channels=1)
        rows.append(f"{k},{k % 2},{ORIGIN + 1.0 if k % 2 else ''}")
    (root / "imgs_awb" / action / "annotation.txt").write_text("\n".join(rows) + "\n")
    return root


@pytest.fixture
def failure_root(tmp_path: Path) -> Path:
    """place: per-action annotation.txt with start (old names ``3_...``); pour: the released annotation.zip."""
    root = tmp_path / "failure"
    _bag(root, "place", "3", 4, "uint16", seed=0)
    _bag(root, "place", "12", 5, "uint16", seed=10)
    _bag(root, "place", "40", 3, "uint16", seed=20)  # not annotated
    _bag(root, "pour", "7", 4, "float32", seed=30)
    _bag(root, "pour", "9", 4, None, seed=40)  # no depth folder
    _wav(root, "place", "3", 2.0, channels=2)
    _wav(root, "place", "12", 2.5, channels=1)
    _wav(root, "pour", "9", 2.0, channels=1)  # pour/7 has no wav
    (root / "imgs_awb" / "place" / "annotation.txt").write_text(
        f"name,label,start\n3_2020-10-01,0,\n12_2020-10-02,1,{ORIGIN + 1.25}\n"
    )
    with zipfile.ZipFile(root / "annotation.zip", "w") as bundle:
        bundle.writestr("annotation/pour_annotation.txt", "name,label\n7,1\n9,0\n11,1\n")
    return root


def test_import_converts_the_published_layout(failure_root, tmp_path):
    plan = plan_failure(failure_root)
    summary = execute(plan, tmp_path / "ds")
    dataset = Dataset.open(tmp_path / "ds")
    assert dataset.check() == []
    assert dataset.classes == ["success", "failure"]
    assert dataset.ids == ["place-12", "place-3", "pour-7", "pour-9"]
    assert dict(zip(dataset.ids, dataset.labels, strict=True)) == {
        "place-12": "failure",
        "place-3": "success",
        "pour-7": "failure",
        "pour-9": "success",
    }
    assert summary.skipped == [("place/40", "bag is not in the annotation file")]
    assert any("pour: annotated bag(s) without frames: 11" in n for n in summary.dataset_notes)

    failed = dataset.load("place-12")
    assert failed.task == "place" and failed.proprio is None
    np.testing.assert_allclose(failed.frame_times, np.arange(5) * STEP, atol=1e-6)
    assert failed.meta["time_origin"] == pytest.approx(ORIGIN)
    assert failed.anomaly_time == pytest.approx(1.25, abs=1e-6)  # start is on the frame clock
    np.testing.assert_array_equal(failed.frames[2], _frame(12))
    assert failed.depth.dtype == np.uint16 and int(failed.depth[4][0, 0]) == 740
    assert len(failed.audio) == 20000 and failed.sample_rate == 8000

    stereo = dataset.load("place-3")
    assert stereo.anomaly_time is None and stereo.audio.ndim == 1
    assert any("2-channel audio" in n and "downmixed" in n for n in stereo.meta["notes"])

    metres = dataset.load("pour-7")  # float tiffs in metres, no wav, annotation without start
    assert metres.meta["depth_unit"] == "m" and int(metres.depth[1][5, 5]) == 710
    assert metres.audio is None and metres.modalities == ("frames",)
    assert metres.anomaly_time is None
    assert any("no failure start time" in n for n in metres.meta["notes"])
    assert any("no audio" in n for n in metres.meta["notes"])
    assert dataset.load("pour-9").depth is None

    info = yaml.safe_load((tmp_path / "ds" / "dataset.yaml").read_text())
    assert info["provenance"]["importer"] == "clue_ai.importers.failure"
    assert info["provenance"]["path"] == str(failure_root.resolve())
    assert info["provenance"]["options"]["classes"] == "outcome"
    assert info["provenance"]["summary"]["written"] == 4


def test_action_outcome_classes_and_released_annotation_folder(failure_root, tmp_path):
    released = tmp_path / "annotation"
    released.mkdir()
    (released / "place_annotation.txt").write_text("name,label\n3,1\n12,0\n40,1\n")
    (released / "pour_annotation.txt").write_text("name,label\n7,0\n9,1\n")
    execute(plan_failure(failure_root, annotations=released, classes="action-outcome", depth=False), tmp_path / "ds")
    dataset = Dataset.open(tmp_path / "ds")
    assert dataset.check() == []
    assert dataset.classes[:4] == ["place-success", "place-failure", "pour-success", "pour-failure"]
    assert "put-in-failure" in dataset.classes
    labels = dict(zip(dataset.ids, dataset.labels, strict=True))
    assert labels == {
        "place-12": "place-success",
        "place-3": "place-failure",
        "place-40": "place-failure",
        "pour-7": "pour-success",
        "pour-9": "pour-failure",
    }
    assert all(dataset.load(i).depth is None for i in dataset.ids)


def test_cli_imports_with_summary(failure_root, tmp_path):
    result = CliRunner().invoke(main, ["import", "failure", str(failure_root), "--out", str(tmp_path / "ds"), "-q"])
    assert result.exit_code == 0, result.output
    assert "imported 4 episode(s)" in result.output and "skipped 1" in result.output
    check = CliRunner().invoke(main, ["dataset", "check", str(tmp_path / "ds")])
    assert check.exit_code == 0 and "ok: 4 episodes" in check.output


def test_missing_root_and_missing_annotations_are_clear(tmp_path):
    result = CliRunner().invoke(main, ["import", "failure", str(tmp_path / "nope"), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 1 and "does not exist" in result.output
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no imgs_awb or rgb_imgs/ folder"):
        plan_failure(tmp_path / "empty")
    root = tmp_path / "f"
    _bag(root, "push", "1", 2, None, seed=0)
    with pytest.raises(DataError, match=r"no annotation file for action 'push'; looked for: .*push_annotation.txt"):
        plan_failure(root)


def test_bad_label_and_corrupt_frame_name_the_file(failure_root, tmp_path):
    annotation = failure_root / "imgs_awb" / "place" / "annotation.txt"
    annotation.write_text("name,label\n3,2\n")
    with pytest.raises(DataError, match=r"annotation.txt: row 2: label must be 0 \(success\) or 1"):
        plan_failure(failure_root)
    annotation.write_text("name,label\n3,0\n12,1\n")
    corrupt = failure_root / "imgs_awb" / "place" / "12" / "frame0000048.png"
    corrupt.write_bytes(b"not a png")
    with pytest.raises(DataError, match=r"frame0000048.png: cannot decode image"):
        execute(plan_failure(failure_root), tmp_path / "ds")
    summary = execute(plan_failure(failure_root), tmp_path / "ds2", skip_bad=True)
    assert [s[0] for s in summary.skipped][-1].endswith("place/12")
    assert "place-12" not in Dataset.open(tmp_path / "ds2").ids
    assert Dataset.open(tmp_path / "ds2").check() == []


def test_unreadable_wav_names_the_file(failure_root, tmp_path):
    (failure_root / "audio" / "place" / "3.wav").write_bytes(b"RIFF0000garbage")
    with pytest.raises(DataError, match=r"3.wav: cannot read audio") as caught:
        execute(plan_failure(failure_root, actions=["place"]), tmp_path / "ds")
    assert "import stopped at" in str(caught.value) and "nothing was written to" in str(caught.value)
    assert not (tmp_path / "ds").exists() and not (tmp_path / "ds.import-staging").exists()
    summary = execute(plan_failure(failure_root, actions=["place"]), tmp_path / "ds2", skip_bad=True)
    assert summary.written == ["place-12"]
    meta = json.loads((tmp_path / "ds2" / "place-12" / "meta.json").read_text())
    assert meta["label"] == "failure" and meta["anomaly_time"] == pytest.approx(1.25, abs=1e-6)


def test_bags_without_timestamp_files_need_fps(failure_root, tmp_path):
    for stamp in (failure_root / "imgs_awb" / "pour" / "9").glob("*.txt"):
        stamp.unlink()
    with pytest.raises(DataError, match=r"pour/9: bag has no <stem>.txt timestamp files: give --fps"):
        execute(plan_failure(failure_root, actions=["pour"]), tmp_path / "ds")
    execute(plan_failure(failure_root, actions=["pour"], fps=4.0), tmp_path / "ds2")
    episode = Dataset.open(tmp_path / "ds2").load("pour-9")
    np.testing.assert_allclose(episode.frame_times, [0.0, 0.25, 0.5, 0.75])
    assert "frames timed by file order at 4 fps" in episode.meta["notes"][0]


# -- atomic imports (issue 14, "what fails" 6) --------------------------------------------------


def _import(root: Path, out: Path, *extra: str):
    return CliRunner().invoke(main, ["-q", "import", "failure", str(root), "--out", str(out), *extra])


def test_a_corrupt_frame_leaves_out_untouched_and_the_rerun_imports(failure_root, tmp_path):
    frame = failure_root / "imgs_awb" / "pour" / "7" / "frame0000024.png"
    good = frame.read_bytes()
    frame.write_bytes(b"not a png")  # pour/7 comes after the place bags: some episodes were already converted
    out = tmp_path / "ds"
    result = _import(failure_root, out)
    assert result.exit_code == 1 and "frame0000024.png: cannot decode image" in result.output
    assert f"nothing was written to {out}" in result.output and "Traceback" not in result.output
    assert not out.exists() and not (tmp_path / "ds.import-staging").exists()
    frame.write_bytes(good)
    result = _import(failure_root, out)
    assert result.exit_code == 0, result.output
    assert Dataset.open(out).check() == [] and len(Dataset.open(out)) == 4


def test_an_empty_bag_folder_is_found_by_the_scan(failure_root, tmp_path):
    for path in (failure_root / "imgs_awb" / "place" / "12").iterdir():
        path.unlink()
    result = _import(failure_root, tmp_path / "ds")
    assert result.exit_code == 1 and not (tmp_path / "ds").exists()
    assert "imgs_awb/place/12: annotated bag folder holds no PNG frames" in result.output
    assert "before anything was written" in result.output
    summary = execute(plan_failure(failure_root), tmp_path / "ds", skip_bad=True)
    assert "place-12" not in summary.written and str(failure_root / "imgs_awb" / "place" / "12") in dict(
        summary.skipped
    )
    assert Dataset.open(tmp_path / "ds").check() == []


def test_a_header_only_annotation_file_is_an_error(failure_root, tmp_path):
    (failure_root / "imgs_awb" / "place" / "annotation.txt").write_text("name,label,start\n")
    result = _import(failure_root, tmp_path / "ds")
    assert result.exit_code == 1 and not (tmp_path / "ds").exists()
    assert "place/annotation.txt: annotation file has a header but no rows" in result.output
    summary = execute(plan_failure(failure_root), tmp_path / "ds", skip_bad=True)
    assert summary.written == ["pour-7", "pour-9"]
    assert (
        "no place bag is labelled" in dict(summary.skipped)[str(failure_root / "imgs_awb" / "place" / "annotation.txt")]
    )


def test_the_absent_gripper_stream_is_recorded_and_shown(failure_root, tmp_path):
    import warnings

    out = tmp_path / "ds"
    execute(plan_failure(failure_root), out)
    assert yaml.safe_load((out / "dataset.yaml").read_text())["modalities"] == {"frames": 4, "audio": 3, "proprio": 0}
    info = CliRunner().invoke(main, ["dataset", "info", str(out)])
    assert info.exit_code == 0 and "audio in 3 of 4 episodes, proprio absent" in info.output
    summary = json.loads(CliRunner().invoke(main, ["dataset", "info", "--json", str(out)]).output)
    assert summary["absent_streams"] == ["proprio"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        preview = CliRunner().invoke(main, ["-q", "dataset", "preview", str(out), "--out", str(tmp_path / "p.png")])
    assert preview.exit_code == 0, preview.output
    assert not [w for w in caught if "legend" in str(w.message)]
    from clue_ai.data.preview import render_preview

    figure_columns = []
    import matplotlib.figure

    real = matplotlib.figure.Figure.add_gridspec

    def spy(self, nrows, ncols, **kwargs):
        figure_columns.append(ncols)
        return real(self, nrows, ncols, **kwargs)

    matplotlib.figure.Figure.add_gridspec = spy
    try:
        render_preview(Dataset.open(out), tmp_path / "q.png")
    finally:
        matplotlib.figure.Figure.add_gridspec = real
    assert figure_columns == [5]  # four frames and the microphone: no gripper column


def test_an_interrupted_import_leaves_nothing_and_reruns(failure_root, tmp_path):
    out = tmp_path / "ds"
    out.mkdir()  # an empty --out is fine, and stays as it was

    def interrupt() -> None:
        raise KeyboardInterrupt  # SIGINT after the first episode

    with pytest.raises(KeyboardInterrupt):
        execute(plan_failure(failure_root), out, advance=interrupt)
    assert list(out.iterdir()) == [] and not (tmp_path / "ds.import-staging").exists()
    execute(plan_failure(failure_root), out)
    assert Dataset.open(out).check() == []


def test_an_import_killed_with_sigkill_is_cleaned_up_by_the_rerun(failure_root, tmp_path):
    import os
    import subprocess
    import sys

    script = (
        "import os, signal, sys\n"
        "from clue_ai.importers import execute\n"
        "from clue_ai.importers.failure import plan_failure\n"
        "done = []\n"
        "def advance():\n"
        "    done.append(1)\n"
        "    if len(done) == 2:\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n"
        "execute(plan_failure(sys.argv[1]), sys.argv[2], advance=advance)\n"
    )
    out = tmp_path / "ds"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    killed = subprocess.run([sys.executable, "-c", script, str(failure_root), str(out)], env=env, timeout=120)
    assert killed.returncode == -9
    assert not out.exists() and any((tmp_path / "ds.import-staging").iterdir())  # only the staging folder is left
    summary = execute(plan_failure(failure_root), out)
    assert any("left by an interrupted import" in n for n in summary.dataset_notes)
    assert Dataset.open(out).check() == [] and not (tmp_path / "ds.import-staging").exists()


def test_a_failed_append_leaves_the_dataset_as_it_was(failure_root, tmp_path):
    out = tmp_path / "ds"
    execute(plan_failure(failure_root, actions=["place"]), out)
    (out / "NOTES.txt").write_text("kept by an append")  # a file of the user's beside the episodes
    before = Dataset.open(out).fingerprint
    (failure_root / "imgs_awb" / "pour" / "9" / "frame0000048.png").write_bytes(b"broken")
    with pytest.raises(DataError, match="nothing was written to"):
        execute(plan_failure(failure_root, actions=["pour"]), out, append=True)
    assert Dataset.open(out).fingerprint == before and Dataset.open(out).ids == ["place-12", "place-3"]
    assert not (tmp_path / "ds.import-staging").exists()
    summary = execute(plan_failure(failure_root, actions=["pour"]), out, append=True, skip_bad=True)
    dataset = Dataset.open(out)
    assert summary.written == ["pour-7"] and dataset.ids == ["place-12", "place-3", "pour-7"]
    assert dataset.fingerprint != before and dataset.check() == []
    assert (out / "NOTES.txt").read_text() == "kept by an append"
    assert yaml.safe_load((out / "dataset.yaml").read_text())["provenance"]["history"][0]["options"]["actions"] == [
        "place"
    ]


def test_a_second_import_into_the_same_folder_is_refused_while_one_runs(failure_root, tmp_path):
    import fcntl
    import os

    stage = tmp_path / "ds.import-staging"
    stage.mkdir()
    fd = os.open(stage, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)  # what a running import holds
    try:
        with pytest.raises(DataError, match=r"another import into .* is running"):
            execute(plan_failure(failure_root), tmp_path / "ds")
    finally:
        os.close(fd)
    assert not (tmp_path / "ds").exists()


def test_appending_to_a_changed_dataset_is_refused(failure_root, tmp_path):
    out = tmp_path / "ds"
    execute(plan_failure(failure_root, actions=["place"]), out)
    (out / "place-3" / "audio.wav").unlink()
    with pytest.raises(DataError, match=r"dataset changed since it was finalised \(removed place-3/audio.wav\)"):
        execute(plan_failure(failure_root, actions=["pour"]), out, append=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "failure"]
