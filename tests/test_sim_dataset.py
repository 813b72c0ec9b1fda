"""The simulated dataset: valid, deterministic, resumable, and its cues come from the physics.

One small dataset (2 episodes per class, 160×120) is generated once per session and shared.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import clue_ai.sim.generate as generation
from clue_ai.cli import main
from clue_ai.data import Dataset
from clue_ai.errors import ConfigError, SimulationError
from clue_ai.sim import CLASSES, PAPER_COUNTS, SimConfig, generate_dataset, parse_counts, plan, simulate_episode
from clue_ai.sim.generate import TASK_TABLE
from clue_ai.sim.robot import min_jerk
from clue_ai.sim.scenarios import Rejected

SMALL = {"width": 160, "height": 120}
GRASP_TASKS = ("pick-place", "put-in", "stack")


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    root = tmp_path_factory.mktemp("sim") / "ds"
    generate_dataset(root, per_class=2, seed=7, workers=2, **SMALL)
    return Dataset.open(root)


def _episodes(dataset: Dataset, label: str, tasks: tuple[str, ...] | None = None):
    return [
        dataset.load(i)
        for i in dataset.ids
        if dataset.meta(i).label == label and (tasks is None or dataset.meta(i).task in tasks)
    ]


def test_dataset_is_valid_and_complete(sim_dataset: Dataset) -> None:
    assert sim_dataset.check() == []
    assert sim_dataset.classes == CLASSES
    assert sorted(sim_dataset.labels) == sorted(CLASSES * 2)
    info = sim_dataset.info
    assert info.provenance["generator"] == "clue_ai.sim" and info.provenance["seed"] == 7
    assert info.sensors["microphone"]["rate_hz"] == 16000 and info.sensors["gripper"]["rate_hz"] == 100
    episode = sim_dataset.load(sim_dataset.ids[0])
    assert episode.frames.shape[1:] == (120, 160, 3) and episode.depth.shape == episode.frames.shape[:3]
    assert 20 < float(np.median(np.asarray(episode.depth[0]))) < 3000  # millimetres to the table
    for i in sim_dataset.ids:
        meta = sim_dataset.meta(i)
        if meta.label == "SAFE":  # identified at a detector's false alarm, drawn like the anomalies' detections
            assert meta.anomaly_time is None and 0 < meta.detection_time < meta.duration
        else:
            assert 0 <= meta.anomaly_time <= meta.detection_time < meta.duration


def test_overturned_object_ends_tipped(sim_dataset: Dataset) -> None:
    for episode in _episodes(sim_dataset, "OTA"):
        assert episode.meta["outcome"]["target_final_tilt_deg"] > 60
    for episode in _episodes(sim_dataset, "SAFE", ("push",)):
        assert episode.meta["outcome"]["target_final_tilt_deg"] < 10


def test_overflow_leaves_chickpeas_on_the_table(sim_dataset: Dataset) -> None:
    for episode in _episodes(sim_dataset, "SPC"):
        outcome = episode.meta["outcome"]
        assert outcome["spilled_initial"] == 0 and outcome["spilled_final"] >= 6

    for episode in _episodes(sim_dataset, "SAFE", ("pour",)):
        assert episode.meta["outcome"]["spilled_final"] <= 3


def test_removed_object_leaves_the_view(sim_dataset: Dataset) -> None:
    for episode in _episodes(sim_dataset, "DIS"):
        seen = episode.meta["visible_px"]["target"]
        assert seen[0] > 0 and seen[-1] == 0
    for episode in _episodes(sim_dataset, "LOC"):
        seen = episode.meta["visible_px"]["target"]
        assert seen[0] > 0 and seen[-1] > 0 and episode.meta["outcome"]["target_displacement_m"] > 0.08


def _while_closed(episode, grasp_time: float) -> np.ndarray:
    """Gripper samples from just after a close until the gripper next opens."""
    times, proprio = episode.proprio_times, episode.proprio
    after = times > grasp_time + 0.05
    reopened = np.flatnonzero(after & (proprio[:, 0] > 0.9))
    end = times[reopened[0]] if len(reopened) else times[-1]
    return proprio[after & (times < end - 0.3)]


def test_grasp_on_nothing_reads_closed_without_force(sim_dataset: Dataset) -> None:
    """Closing on air reads closed with no more than the force sensor's noise floor; a real grasp holds."""
    for label in ("LOC", "DIS"):
        for episode in _episodes(sim_dataset, label, GRASP_TASKS):
            first = episode.meta["robot"]["grasps"][0]
            assert first["object"] is None
            closed = _while_closed(episode, first["time"])
            assert len(closed) > 10
            assert np.percentile(closed[:, 0], 90) < 0.05 and np.median(closed[:, 1]) < 2.0
    for episode in _episodes(sim_dataset, "SAFE", GRASP_TASKS):
        grasps = episode.meta["robot"]["grasps"]  # the recording may stop before the first grasp
        if grasps and episode.duration - grasps[0]["time"] > 1.0:
            held = _while_closed(episode, grasps[0]["time"])
            assert grasps[0]["object"] is not None and len(held) > 10
            assert np.median(held[:, 0]) > 0.2 and np.median(held[:, 1]) > 5


def test_collapsing_tower_loses_height_with_loud_impacts(sim_dataset: Dataset) -> None:
    for episode in _episodes(sim_dataset, "EUA"):
        outcome = episode.meta["outcome"]
        size = episode.meta["scene"]["params"]["block_size_m"]
        assert outcome["tower_height_peak_m"] - outcome["tower_height_final_m"] > 0.8 * size
        rate = episode.sample_rate
        window = int(0.1 * rate)
        rms = np.sqrt(np.mean(episode.audio[: len(episode.audio) // window * window].reshape(-1, window) ** 2, 1))
        start = int(episode.anomaly_time / 0.1)
        assert rms[start : int(episode.detection_time / 0.1) + 10].max() > 3 * np.median(rms)


def test_nuisance_features_do_not_give_the_class_away(sim_dataset: Dataset) -> None:
    """Duration, first-frame colour, objects at t=0 and task id: a classifier on these stays far from perfect."""
    from sklearn.model_selection import StratifiedKFold, cross_val_score
    from sklearn.tree import DecisionTreeClassifier

    tasks = sorted({sim_dataset.meta(i).task for i in sim_dataset.ids})
    rows, labels = [], []
    for i in sim_dataset.ids:
        meta = sim_dataset.meta(i)
        episode = sim_dataset.load(i)
        colour = np.asarray(episode.frames[0], dtype=float).mean(axis=(0, 1))
        onehot = [float(meta.task == t) for t in tasks]
        rows.append([meta.duration, *colour, meta.meta["scene"]["objects_at_t0"], *onehot])
        labels.append(meta.label)
    x, y = np.array(rows), np.array(labels)
    folds = StratifiedKFold(n_splits=2, shuffle=True, random_state=0)
    accuracy = cross_val_score(DecisionTreeClassifier(max_depth=4, random_state=0), x, y, cv=folds).mean()
    assert accuracy < 0.7, f"nuisance features identify the class ({accuracy:.2f})"


def test_recording_timing_does_not_depend_on_the_class(sim_dataset: Dataset) -> None:
    """Identification time, duration and frame count: Kruskal–Wallis over the seven classes finds no difference."""
    from scipy.stats import kruskal

    metas = [sim_dataset.meta(i) for i in sim_dataset.ids]
    for name, value in (
        ("identification", lambda m: m.detection_time),
        ("duration", lambda m: m.duration),
        ("after identification", lambda m: m.duration - m.detection_time),
    ):
        groups = [[value(m) for m in metas if m.label == label] for label in CLASSES]
        assert kruskal(*groups).pvalue > 0.05, f"{name} differs between classes: {groups}"


def test_the_lead_in_makes_identification_independent_of_when_the_anomaly_happens() -> None:
    """Markers early and late in a task (a grasp on air at 5 s, a pour at 11 s) give one identification-time
    distribution; the detector's delay has one distribution for every class."""
    from scipy.stats import kruskal

    from clue_ai.sim.timing import Timing

    timing = Timing()
    rng = np.random.default_rng(0)
    early = [timing.draw(float(rng.uniform(3, 7)), rng) for _ in range(400)]
    late = [timing.draw(float(rng.uniform(9, 13)), rng) for _ in range(400)]
    for attribute in ("identification", "duration", "delay", "tail"):
        a, b = [getattr(t, attribute) for t in early], [getattr(t, attribute) for t in late]
        assert kruskal(a, b).pvalue > 0.01, attribute
    assert all(t.lead_in >= 0 and t.identification < t.duration for t in early + late)
    assert min(t.delay for t in early) >= 0.25 and np.mean([t.delay for t in early]) == pytest.approx(0.85, abs=0.06)


def test_clean_switch_gives_the_exact_signals() -> None:
    """--clean: no sensor models; the gripper reads exact values and the same physics underlies both."""
    noisy = simulate_episode("LOC", 4, config=SimConfig(**SMALL))
    clean = simulate_episode("LOC", 4, config=SimConfig(**SMALL, clean=True))
    assert clean.meta["outcome"] == noisy.meta["outcome"]

    def on_the_clock(times: np.ndarray) -> np.ndarray:  # 100 Hz lead-in or 240 Hz physics steps: 1/1200 s grid
        return np.abs(times * 1200 - np.round(times * 1200)) < 1e-6

    assert on_the_clock(clean.proprio_times).all()  # no time-stamp jitter
    assert on_the_clock(noisy.proprio_times).mean() < 0.1 and len(noisy.proprio) < len(clean.proprio)  # lost ones
    closed = clean.proprio[clean.proprio[:, 0] == 0.0]
    # a close on air reads exactly zero force (but for a moment where a closing finger brushes a neighbour)
    assert len(closed) and np.mean(closed[:, 1] == 0.0) > 0.9
    steps = noisy.proprio[:, 1] / 0.2
    assert np.max(np.abs(steps - np.round(steps))) < 1e-3  # force reported in 0.2 N steps


def test_same_seed_same_data_regardless_of_workers(tmp_path: Path) -> None:
    counts = {"OTA": 1, "LOC": 1}
    one = generate_dataset(tmp_path / "a", counts=counts, seed=3, workers=1, **SMALL)
    two = generate_dataset(tmp_path / "b", counts=counts, seed=3, workers=2, **SMALL)
    assert one == two
    other = generate_dataset(tmp_path / "c", counts=counts, seed=4, workers=1, **SMALL)
    assert other != one


def test_episode_seed_depends_only_on_dataset_seed_and_index() -> None:
    jobs = plan({"SAFE": 5, "OTA": 2}, seed=1)
    assert [j.seed for j in jobs] == [j.seed for j in plan({"SAFE": 5, "OTA": 2}, seed=1)]
    assert len({j.task for j in jobs if j.label == "SAFE"}) == 4  # five SAFE episodes: four tasks already
    paper = plan(PAPER_COUNTS, seed=0)
    for label, row in TASK_TABLE.items():
        assert {t: sum(j.label == label and j.task == t for j in paper) for t in row} == row
    assert len({j.id for j in jobs}) == len(jobs)
    a = simulate_episode("OTA", 11, config=SimConfig(**SMALL))
    b = simulate_episode("OTA", 11, config=SimConfig(**SMALL))
    assert np.array_equal(a.frames, b.frames) and np.array_equal(a.audio, b.audio)
    assert np.array_equal(a.proprio, b.proprio)


def test_interrupted_generation_resumes_to_the_same_dataset(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """In one process (as one started with the kernel cap simulates), interrupted after its first episode."""
    monkeypatch.setattr(generation, "started_with", lambda env: True)
    counts = {"OTA": 2, "SAFE": 1}
    reference = generate_dataset(tmp_path / "ref", counts=counts, seed=5, **SMALL)
    out = tmp_path / "ds"

    def interrupt(_n: int) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        generate_dataset(out, counts=counts, seed=5, progress=interrupt, **SMALL)
    written = [p for p in out.iterdir() if p.is_dir()]
    assert len(written) == 1
    shutil.copytree(written[0], out / f".partial-{written[0].name}-deadbeef")  # a write killed half-way
    assert Dataset.open(out).check()  # unfinished: no fingerprint, a partial folder
    assert generate_dataset(out, counts=counts, seed=5, **SMALL) == reference
    assert Dataset.open(out).check() == []


def test_a_dead_simulation_worker_is_one_line_saying_how_to_resume() -> None:
    from concurrent.futures.process import BrokenProcessPool

    from clue_ai.sim.generate import _collect_one

    def died() -> str:
        raise BrokenProcessPool("A process in the process pool was terminated abruptly")

    with pytest.raises(ConfigError, match=r"a simulation worker died .* rerun to resume"):
        _collect_one(died, [], None)


def test_bad_input_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--counts"):
        parse_counts("lots")
    with pytest.raises(ConfigError, match="at least 1"):
        parse_counts("0")
    with pytest.raises(ConfigError, match="unknown classes"):
        generate_dataset(tmp_path / "x", counts={"NOPE": 1})
    generate_dataset(tmp_path / "y", counts={"OTA": 1}, seed=1, **SMALL)
    with pytest.raises(ConfigError, match="other settings"):
        generate_dataset(tmp_path / "y", counts={"OTA": 1}, seed=2, **SMALL)
    runner = CliRunner()
    result = runner.invoke(main, ["simulate", "--out", str(tmp_path / "z"), "--counts", "many"])
    assert result.exit_code == 1 and "--counts must be" in result.output
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    result = runner.invoke(main, ["simulate", "--out", str(blocker / "ds"), "--counts", "1"])
    assert result.exit_code == 1 and "cannot write" in result.output
    if os.geteuid() != 0:  # root may write anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        result = runner.invoke(main, ["simulate", "--out", str(locked / "ds"), "--counts", "1"])
        assert result.exit_code == 1 and "cannot write" in result.output


def test_preview_draws_one_row_per_class(sim_dataset: Dataset, tmp_path: Path) -> None:
    from clue_ai.data.preview import pick_episodes

    chosen = pick_episodes(sim_dataset)
    assert [sim_dataset.meta(i).label for i in chosen] == CLASSES
    out = tmp_path / "preview.png"
    result = CliRunner().invoke(main, ["-q", "dataset", "preview", str(sim_dataset.root), "--out", str(out)])
    assert result.exit_code == 0, result.output
    import matplotlib.image

    image = matplotlib.image.imread(out)
    assert image.shape[0] > 1000 and image.std() > 0.05
    result = CliRunner().invoke(
        main, ["dataset", "preview", str(sim_dataset.root), "--out", str(out), "--episodes", "nope"]
    )
    assert result.exit_code == 1 and "not in" in result.output


def test_meta_records_scene_parameters(sim_dataset: Dataset) -> None:
    meta = json.loads((sim_dataset.root / sim_dataset.ids[0] / "meta.json").read_text())["meta"]
    assert {"scene", "physics", "robot", "outcome", "seed"} <= set(meta)
    assert meta["scene"]["tablecloth"] in ("light-grey", "white", "teal")
    assert meta["scene"]["objects_at_t0"] == len(meta["scene"]["objects"]) >= 4


def test_an_episode_the_physics_cannot_produce_is_a_clear_error_and_the_others_are_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import clue_ai.sim.simulate_one as episode_module

    monkeypatch.setattr(generation, "started_with", lambda env: True)  # in this process, where the patches apply

    def never(*_args, **_kwargs):
        raise Rejected("the physics never obliges in this test")

    with monkeypatch.context() as patch:
        patch.setattr(episode_module, "build", never)
        patch.setattr(episode_module, "MAX_ATTEMPTS", 3)
        with pytest.raises(SimulationError, match=r"episode ep7 \(OTA, push, seed 5\): none of 3 attempts"):
            simulate_episode("OTA", 5, "ep7", "push", SimConfig(**SMALL))

    real = episode_module.simulate_episode

    def fail_ota(label: str, *args, **kwargs):
        if label == "OTA":
            raise SimulationError(f"{label} cannot be produced here")
        return real(label, *args, **kwargs)

    monkeypatch.setattr("clue_ai.sim.generate.simulate_episode", fail_ota)
    out = tmp_path / "ds"
    with pytest.raises(SimulationError, match="1 of 2 episodes could not be simulated") as raised:
        generate_dataset(out, counts={"OTA": 1, "LOC": 1}, seed=2, workers=1, **SMALL)
    assert "OTA cannot be produced here" in str(raised.value)
    written = [p for p in out.iterdir() if p.is_dir()]
    assert [Dataset.open(out).meta(p.name).label for p in written] == ["LOC"]


def test_min_jerk_progress_stays_within_the_unit_interval() -> None:
    s = np.linspace(0.99, 1.01, 20001)
    progress = np.array([min_jerk(float(x)) for x in s])
    assert progress.max() == 1.0 and progress.min() > 0.99
    assert np.all(np.diff(progress) > -1e-12)  # non-decreasing up to rounding


def test_a_data_error_raised_in_a_worker_reaches_the_parent_as_it_was_raised() -> None:
    """Episodes are written in worker processes, whose errors come back pickled."""
    import pickle

    from clue_ai.errors import DataError, Problem

    error = DataError([Problem("episode already exists in the dataset", episode="ep0001"), Problem("bad", file="x")])
    again = pickle.loads(pickle.dumps(error))
    assert type(again) is DataError and again.problems == error.problems and str(again) == str(error)
