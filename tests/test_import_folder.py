"""The plain-recordings importer on a generated MJPG video, an image folder, WAV files and gripper CSVs."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from clue_ai.cli import main
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError, DataError
from clue_ai.importers import execute
from clue_ai.importers.folder import plan_folder

H, W = 32, 48


def _video(path: Path, n: int, fps: float) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
    assert writer.isOpened()
    for i in range(n):
        writer.write(np.full((H, W, 3), (20 * i, 100, 200), np.uint8))  # BGR
    writer.release()


def _gripper(path: Path, times: np.ndarray) -> None:
    rows = [f"{t:.3f},{min(1.0, t / 2):.4f},{3 * t:.3f}" for t in times]
    path.write_text("time,openness,force\n" + "\n".join(rows) + "\n")


@pytest.fixture
def recordings(tmp_path: Path) -> Path:
    root = tmp_path / "rec"
    video = root / "trial-01"
    video.mkdir(parents=True)
    _video(video / "video.avi", 12, 10.0)
    sf.write(video / "audio.wav", np.zeros((16000, 2), np.float32) + 0.25, 16000)
    _gripper(video / "gripper.csv", np.arange(0, 1.2, 0.05))

    images = root / "trial-02"
    (images / "frames").mkdir(parents=True)
    for i in range(4):
        cv2.imwrite(str(images / "frames" / f"img{i}.png"), np.full((H, W, 3), (0, 10 * i, 255), np.uint8))
    (images / "frames.csv").write_text("time,file\n" + "".join(f"{100 + 0.25 * i},img{i}.png\n" for i in range(4)))
    _gripper(images / "gripper.csv", 99.5 + np.arange(10) * 0.2)  # starts before the first frame

    named = root / "trial-03"
    (named / "frames").mkdir(parents=True)
    for i in (1, 2, 10):
        cv2.imwrite(str(named / "frames" / f"f{i}.jpg"), np.full((H, W, 3), i, np.uint8))

    (root / "labels.csv").write_text(
        "episode,label,task,anomaly_time,detection_time\n"
        "trial-01,SAFE,pick-place,,\n"
        "trial-02,DIS,push,100.5,100.75\n"
        "trial-03,SAFE,,,\n"
    )
    return root


def test_video_images_audio_and_gripper(recordings, tmp_path):
    summary = execute(plan_folder(recordings, fps=5.0), tmp_path / "ds")
    dataset = Dataset.open(tmp_path / "ds")
    assert dataset.check() == []
    assert summary.written == ["trial-01", "trial-02", "trial-03"] and dataset.classes == ["DIS", "SAFE"]

    video = dataset.load("trial-01")  # --fps 5 overrides the container's 10 fps
    assert video.frames.shape == (12, H, W, 3) and video.task == "pick-place"
    np.testing.assert_allclose(video.frame_times, np.arange(12) / 5.0)
    assert abs(int(video.frames[5][0, 0, 2]) - 100) <= 6  # RGB blue channel of BGR (100, 100, 200), MJPG-lossy
    assert video.audio.ndim == 1 and len(video.audio) == 16000 and video.sample_rate == 16000
    assert video.proprio.shape == (24, 2)
    np.testing.assert_allclose(video.proprio[10], [0.25, 1.5], atol=1e-6)
    assert any("downmixed" in n for n in video.meta["notes"])

    images = dataset.load("trial-02")  # shared clock: origin at the first gripper row (99.5)
    np.testing.assert_allclose(images.frame_times, 0.5 + 0.25 * np.arange(4), atol=1e-9)
    np.testing.assert_allclose(images.proprio_times[:2], [0.0, 0.2], atol=1e-9)
    assert (images.anomaly_time, images.detection_time) == pytest.approx((1.0, 1.25))
    assert images.meta["time_origin"] == pytest.approx(99.5) and images.audio is None
    np.testing.assert_array_equal(images.frames[3][0, 0], [255, 30, 0])

    named = dataset.load("trial-03")  # file-name order at --fps
    assert [int(f[0, 0, 0]) for f in named.frames[:]] == pytest.approx([1, 2, 10], abs=2)
    np.testing.assert_allclose(named.frame_times, [0.0, 0.2, 0.4])
    assert named.task == "unknown" and named.modalities == ("frames",)


def test_cli_folder_import(recordings, tmp_path):
    args = ["import", "folder", str(recordings), "--out", str(tmp_path / "ds"), "--fps", "10"]
    result = CliRunner().invoke(main, [*args, "--classes", "SAFE,DIS,LOC", "--task", "stack", "-q"])
    assert result.exit_code == 0, result.output
    assert "imported 3 episode(s)" in result.output
    dataset = Dataset.open(tmp_path / "ds")
    assert dataset.classes == ["SAFE", "DIS", "LOC"] and dataset.load("trial-03").task == "stack"
    again = CliRunner().invoke(main, args)
    assert again.exit_code == 1 and "already holds a dataset: pass --append" in again.output


def test_missing_label_and_unknown_label(recordings, tmp_path):
    (recordings / "trial-04").mkdir()
    with pytest.raises(DataError, match=r"labels.csv: episode folder\(s\) without a label: trial-04"):
        plan_folder(recordings)
    (recordings / "trial-04").rmdir()
    with pytest.raises(DataError, match=r"unknown label\(s\) \['DIS'\]: the dataset's classes are \['SAFE'\]"):
        execute(plan_folder(recordings, fps=5, classes=["SAFE"]), tmp_path / "ds")
    (recordings / "labels.csv").unlink()
    with pytest.raises(DataError, match=r"labels.csv: file is missing"):
        plan_folder(recordings)


def test_bad_files_are_named(recordings, tmp_path):
    with pytest.raises(ConfigError, match=r"trial-03: frames/ without frames.csv: give --fps"):
        plan_folder(recordings)
    gripper = recordings / "trial-02" / "gripper.csv"
    gripper.write_text("time,openness,force\n0.1,0.5,abc\n")
    with pytest.raises(DataError, match=r"gripper.csv row 2: force 'abc' is not a number"):
        execute(plan_folder(recordings, fps=5), tmp_path / "b")
    gripper.write_text("time,open,force\n0.1,0.5,1\n")
    with pytest.raises(DataError, match=r"gripper.csv: CSV lacks column\(s\) \['openness'\]"):
        execute(plan_folder(recordings, fps=5), tmp_path / "c")
    gripper.unlink()
    (recordings / "trial-02" / "audio.wav").write_text("not audio")
    (recordings / "trial-03" / "frames" / "f2.jpg").write_bytes(b"\xff\xd8broken")
    summary = execute(plan_folder(recordings, fps=5), tmp_path / "d", skip_bad=True)
    reasons = dict(summary.skipped)
    assert "audio.wav: cannot read audio" in reasons[str(recordings / "trial-02")]
    assert "f2.jpg: cannot decode image" in reasons[str(recordings / "trial-03")]
    assert summary.written == ["trial-01"] and Dataset.open(tmp_path / "d").check() == []


def test_unusable_folders_are_found_by_the_scan_before_anything_is_written(recordings, tmp_path):
    (recordings / "trial-04").mkdir()  # no stream at all
    (recordings / "trial-02" / "gripper.csv").write_text("time,openness,force\n")  # header only
    (recordings / "labels.csv").write_text((recordings / "labels.csv").read_text() + "trial-04,SAFE,,,\n")
    out = tmp_path / "ds"
    with pytest.raises(DataError) as refused:
        execute(plan_folder(recordings, fps=5), out)
    text = str(refused.value)
    assert f"{recordings / 'trial-04'}: episode folder has no video, frames/, audio.wav or gripper.csv" in text
    assert f"{recordings / 'trial-02' / 'gripper.csv'}: has a header but no rows" in text
    assert "before anything was written" in text and not out.exists()
    summary = execute(plan_folder(recordings, fps=5), out, skip_bad=True)
    assert summary.written == ["trial-01", "trial-03"] and len(summary.skipped) == 2
    assert Dataset.open(out).check() == []


def test_a_symlink_at_the_staging_path_is_refused_and_nothing_outside_is_touched(recordings, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "precious.txt").write_text("not the suite's")
    out = tmp_path / "e.out"
    (tmp_path / "e.out.import-staging").symlink_to(other)
    result = CliRunner().invoke(main, ["import", "folder", str(recordings), "--fps", "5", "--out", str(out)])
    assert result.exit_code == 1 and "is a symbolic link" in result.output and "Traceback" not in result.output
    assert sorted(p.name for p in other.iterdir()) == ["precious.txt"]
    assert not out.exists() and not out.is_symlink()


def test_a_staging_folder_clue_ai_did_not_make_is_not_cleared(recordings, tmp_path):
    stage = tmp_path / "ds.import-staging"
    stage.mkdir()
    (stage / "precious.txt").write_text("someone's")
    with pytest.raises(ConfigError, match="was not made by a clue-ai import"):
        execute(plan_folder(recordings, fps=5.0), tmp_path / "ds")
    assert (stage / "precious.txt").read_text() == "someone's" and not (tmp_path / "ds").exists()


def test_an_append_killed_while_the_replaced_dataset_is_deleted_leaves_it_to_the_next_import(
    recordings, tmp_path, monkeypatch
):
    import shutil

    from clue_ai.importers import staging

    out = tmp_path / "ds"
    execute(plan_folder(recordings, fps=5.0), out)
    for name in ("trial-13", "trial-23"):  # two more recordings, appended one at a time
        shutil.copytree(recordings / "trial-03", tmp_path / name / name)
        (tmp_path / name / "labels.csv").write_text(f"episode,label\n{name},SAFE\n")
    real = shutil.rmtree

    def killed(path, *args, **kwargs):  # the process dies as the swapped-out dataset is being deleted
        raise KeyboardInterrupt

    monkeypatch.setattr(staging.shutil, "rmtree", killed)
    with pytest.raises(KeyboardInterrupt):
        execute(plan_folder(tmp_path / "trial-13", fps=5.0), out, append=True)
    monkeypatch.setattr(staging.shutil, "rmtree", real)
    assert len(Dataset.open(out)) == 4 and Dataset.open(out).check() == []  # the appended dataset took its place
    again = execute(plan_folder(tmp_path / "trial-23", fps=5.0), out, append=True)
    assert any("left by an interrupted import" in note for note in again.dataset_notes) and len(Dataset.open(out)) == 5


def test_a_truncated_jpeg_frame_is_refused_naming_it(recordings, tmp_path):
    frame = recordings / "trial-03" / "frames" / "f2.jpg"
    frame.write_bytes(frame.read_bytes()[: frame.stat().st_size // 2])
    with pytest.raises(DataError, match=r"f2\.jpg.*truncated JPEG \(no end-of-image marker FFD9\)"):
        execute(plan_folder(recordings, fps=5.0), tmp_path / "ds")
    assert not (tmp_path / "ds").exists()
