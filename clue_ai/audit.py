"""The shortcut detector (``clue-ai dataset audit``): how much of the class cheap probes read from a dataset.

A benchmark measures methods only if its classes cannot be told apart by how the episodes were recorded.
Each probe is a small scikit-learn classifier trained on one family of features, cross-validated with
the suite's own stratified splits (:func:`clue_ai.splits.stratified_split`, seeds 0..n-1), and scored
by accuracy and macro-F1 with 95 % bootstrap confidence intervals (episodes resampled, all of an
episode's test predictions together):

- ``process``: recording-process features only (duration, identification time, time from
  identification to the end, frame count and frames up to identification, the window's start, audio
  and gripper sample counts and rates). These are artefacts of how an episode was recorded, never of
  what happened; a probe well above chance means the dataset gives the class away;
- ``task``: the task id alone (what a method learns for free where classes and tasks are coupled);
- ``proprio`` / ``audio`` / ``vision``: each modality alone, through the same window the benchmark's
  methods see (:mod:`clue_ai.preprocess`), with a deliberately simple model. What a sensor physically
  senses is a legitimate cue; these probes say how much of the task one stream alone solves, to be read
  next to the paper's single-modality scores on real data. ``vision`` has two probes: thumbnails (what
  pixels alone give) and **pretrained** features: EfficientNet-Lite0 with its ImageNet weights
  (:mod:`clue_ai.features.efficientnet_lite`, average-pooled, 1 280 values a frame) on exactly the frames
  the visual stage samples, through the feature store (so the benchmark reuses what the audit extracted);
  per episode the identification frame's features, their change since the first sampled frame and their
  mean over the sampled frames, into a standardised logistic regression. It says whether the simulated
  anomalies are visible to the kind of network the paper uses, before any of the suite's own training;
- ``depth``: the depth camera alone (what FINO-Net's fourth channel adds): thumbnails of the first and the
  identification frame's depth in metres (holes filled with the frame's median reading) and their
  change, plus each frame's share of holes.

A probe whose macro-F1 exceeds its threshold is flagged. A modality the dataset lacks is reported and
its probe skipped.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from clue_ai.data import Dataset, Episode
from clue_ai.errors import ConfigError
from clue_ai.features.backbones import BackboneSpec
from clue_ai.features.store import FeatureStore, open_store
from clue_ai.preprocess import PreprocessConfig, mfcc_features, proprio_features, sample_frame_indices
from clue_ai.splits import stratified_split

PAPER_SINGLE_MODALITY_F1 = {"proprio": 50.5, "audio": 80.5, "vision": 88.7}
"""CLUE-AI's single-modality F1 on the paper's real Baxter data (weighted F1, %)."""
DEFAULT_THRESHOLDS = {"task": 50.0, "proprio": 65.0, "audio": 95.0, "vision": 100.0, "depth": 100.0}
"""Macro-F1 (%) above which a probe is flagged: proprioception alone must stay within ~15 points of the
paper's 50.5. The ``process`` probe's threshold is :data:`PROCESS_FACTOR` × chance unless given."""
PROCESS_FACTOR = 2.1  # the recording process may give at most about twice chance: 30 for seven classes
MODALITY_OF = {"proprio": "proprio", "audio": "audio", "vision": "frames", "depth": "depth"}
TINY = (16, 12)  # width, height of the downsampled frames the vision probe sees
EPISODES_PER_BATCH = 8  # episodes whose features are computed together (their frames share backbone batches)


PRETRAINED_BACKBONE = {"name": "efficientnet_lite0", "pooling": "avg", "pretrained": "imagenet", "trunk": "eager"}
"""The backbone of the pretrained vision probe: the one with ImageNet weights on every machine."""


@dataclass(frozen=True)
class ProbeSpec:
    name: str  # family: process | task | proprio | audio | vision | depth
    model: str  # logreg | forest | pca-logreg
    description: str
    features: str = ""  # which features (FEATURES key); the family's own by default

    @property
    def feature_set(self) -> str:
        return self.features or self.name


PROBES = [
    ProbeSpec("process", "forest", "recording-process features only (timing, counts)"),
    ProbeSpec("task", "logreg", "task id alone (one-hot)"),
    ProbeSpec("proprio", "logreg", "gripper openness+force over the 24 s window, 2×48 points"),
    ProbeSpec("proprio", "forest", "gripper openness+force over the 24 s window, 2×48 points"),
    ProbeSpec("audio", "logreg", "MFCC mean and std over the window and over its last 3 s"),
    ProbeSpec("vision", "pca-logreg", "16×12 thumbnails of the first and identification frames + colour histogram"),
    ProbeSpec(
        "vision",
        "logreg",
        "ImageNet EfficientNet-Lite0 features of the sampled frames: last, last − first, mean",
        "vision-pretrained",
    ),
    ProbeSpec("depth", "pca-logreg", "16×12 depth thumbnails of the first and identification frames + hole shares"),
]
FAMILIES = tuple(dict.fromkeys(spec.name for spec in PROBES))


@dataclass
class ProbeResult:
    name: str
    model: str
    description: str
    episodes: int = 0
    features: int = 0
    accuracy: float | None = None
    accuracy_ci: tuple[float, float] | None = None
    macro_f1: float | None = None
    macro_f1_ci: tuple[float, float] | None = None
    paper_f1: float | None = None
    threshold: float | None = None
    flagged: bool = False
    skipped: str | None = None


@dataclass
class AuditReport:
    dataset: str
    fingerprint: str
    episodes: int
    classes: dict[str, int]
    tasks: dict[str, dict[str, int]]  # class -> task -> episodes
    seeds: int
    chance_accuracy: float
    chance_macro_f1: float
    probes: list[ProbeResult] = field(default_factory=list)

    @property
    def flagged(self) -> list[ProbeResult]:
        return [p for p in self.probes if p.flagged]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---------------------------------------------------------------------------------------------------- features


def process_features(episode: Episode, window_s: float) -> list[float]:
    """How the episode was recorded: nothing here depends on what happened in it."""
    end, duration = episode.end_time, episode.duration
    frames = 0 if episode.frame_times is None else len(episode.frame_times)
    before = 0 if episode.frame_times is None else int(np.searchsorted(episode.frame_times, end, side="right"))
    audio = 0 if episode.audio is None else len(episode.audio)
    proprio = 0 if episode.proprio_times is None else len(episode.proprio_times)
    proprio_rate = proprio / duration if duration > 0 else 0.0
    return [duration, end, duration - end, frames, before, end - window_s, audio, proprio, proprio_rate]


def _thumbnail(image: np.ndarray) -> np.ndarray:
    """``image`` averaged down to :data:`TINY`, flattened to float32."""
    import cv2

    return cv2.resize(np.asarray(image), TINY, interpolation=cv2.INTER_AREA).astype(np.float32).ravel()


def _tiny(frame: np.ndarray) -> np.ndarray:
    return _thumbnail(frame) / 255


def vision_features(episode: Episode, config: PreprocessConfig) -> np.ndarray:
    """Thumbnails of the first and the identification frame, their difference, and the last one's colour
    histogram (8 bins per channel)."""
    indices = sample_frame_indices(episode.frame_times, episode.end_time, config.sample_hz, config.max_frames)
    first, last = np.asarray(episode.frames[int(indices[0])]), np.asarray(episode.frames[int(indices[-1])])
    a, b = _tiny(first), _tiny(last)
    hist = np.concatenate([np.histogram(last[..., c], bins=8, range=(0, 256))[0] for c in range(3)])
    return np.concatenate([b, b - a, hist / max(1, hist.sum() / 3)])


def depth_features(episode: Episode, config: PreprocessConfig) -> np.ndarray:
    """Thumbnails (metres) of the depth at the first and the identification frame, their change and each frame's
    share of pixels without a reading (a hole reads as the frame's median, so the thumbnail keeps its scale)."""
    indices = sample_frame_indices(episode.frame_times, episode.end_time, config.sample_hz, config.max_frames)
    thumbnails, holes = [], []
    for index in (int(indices[0]), int(indices[-1])):
        mm = np.asarray(episode.depth[index]).astype(np.float32)
        valid = mm > 0
        filled = np.where(valid, mm, np.median(mm[valid]) if valid.any() else 0.0) / 1000
        thumbnails.append(_thumbnail(filled))
        holes.append(1.0 - float(valid.mean()))
    first, last = thumbnails
    return np.concatenate([last, last - first, holes])


def has_stream(episode: Episode, stream: str | None) -> bool:
    """Whether ``episode`` carries ``stream`` (a modality, or ``depth``); None: every episode does."""
    if stream == "depth":
        return episode.depth is not None
    return stream is None or stream in episode.modalities


def audio_features(episode: Episode, config: PreprocessConfig) -> np.ndarray:
    mfcc = mfcc_features(episode, config)
    tail = mfcc[:, -max(1, round(3.0 * config.audio_rate / config.hop_length)) :]
    return np.concatenate([mfcc.mean(1), mfcc.std(1), tail.mean(1), tail.std(1)])


def proprio_window(episode: Episode, config: PreprocessConfig) -> np.ndarray:
    signals = proprio_features(episode, config)  # [2, window_s * proprio_hz]
    steps = signals.shape[1] - signals.shape[1] % 48
    return signals[:, -steps:].reshape(2, 48, -1).mean(axis=2).ravel()


def pretrained_vision_features(
    store: FeatureStore,
) -> Callable[[Sequence[Episode], PreprocessConfig], list[np.ndarray]]:
    """Per episode, from ``store``'s ImageNet EfficientNet-Lite0 features of its sampled frames: the identification
    frame's, their change since the first sampled frame and their mean (3 × 1 280 values). Called for a few
    episodes at once, so that their frames share the backbone's batches."""
    spec = BackboneSpec(**PRETRAINED_BACKBONE)

    def features(episodes: Sequence[Episode], config: PreprocessConfig) -> list[np.ndarray]:
        return [np.concatenate([f[-1], f[-1] - f[0], f.mean(0)]) for f in store.visual(episodes, spec, config)]

    return features


FEATURES: dict[str, Callable[[Episode, PreprocessConfig], Any]] = {
    "process": lambda episode, config: process_features(episode, config.window_s),
    "proprio": proprio_window,
    "audio": audio_features,
    "vision": vision_features,
    "depth": depth_features,
}


def _per_episode(
    function: Callable[[Episode, PreprocessConfig], Any],
) -> Callable[[Sequence[Episode], PreprocessConfig], list[Any]]:
    """A per-episode feature function applied to a few episodes at once, as the pretrained one is."""
    return lambda episodes, config: [function(episode, config) for episode in episodes]


def extract(
    dataset: Dataset,
    families: Sequence[str],
    progress: Callable[[], None] | None = None,
    store: FeatureStore | None = None,
) -> dict[str, Any]:
    """One pass over the dataset: the features of each probe's feature set, per episode (None where a stream is
    absent). The pretrained vision features come from ``store`` (default: the feature store's default place)."""
    config = PreprocessConfig()
    functions = {name: _per_episode(function) for name, function in FEATURES.items()}
    functions["vision-pretrained"] = pretrained_vision_features(store or open_store())
    sets = {spec.feature_set: spec.name for spec in PROBES if spec.name in families and spec.feature_set in functions}
    ids, labels, tasks = [], [], []
    rows: dict[str, list] = {feature_set: [] for feature_set in sets}
    chunk: list[Episode] = []

    def add(episodes: list[Episode]) -> None:
        for feature_set, values in rows.items():
            stream = MODALITY_OF.get(sets[feature_set])
            present = [has_stream(episode, stream) for episode in episodes]
            computed = iter(
                functions[feature_set]([e for e, has in zip(episodes, present, strict=True) if has], config)
            )
            values += [next(computed) if has else None for has in present]
        if progress:
            for _ in episodes:
                progress()

    for episode in dataset:
        ids.append(episode.id)
        labels.append(episode.label)
        tasks.append(episode.task)
        chunk.append(episode)
        if len(chunk) == EPISODES_PER_BATCH:
            add(chunk)
            chunk = []
    add(chunk)
    return {"ids": ids, "labels": labels, "tasks": tasks, **rows}


# ---------------------------------------------------------------------------------------------------- models


def _model(kind: str, n_train: int):
    from sklearn.decomposition import PCA
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if kind == "forest":
        return RandomForestClassifier(n_estimators=150, min_samples_leaf=2, random_state=0, n_jobs=1)
    logreg = LogisticRegression(max_iter=3000, C=0.5)
    if kind == "pca-logreg":
        return make_pipeline(StandardScaler(), PCA(n_components=min(30, n_train - 1), random_state=0), logreg)
    return make_pipeline(StandardScaler(), logreg)


def cross_validate(
    x: np.ndarray, ids: list[str], labels: list[str], kind: str, fingerprint: str, seeds: int
) -> tuple[list[int], list[str], list[str]]:
    """Test predictions of ``seeds`` stratified 80/20 splits: (episode index, true, predicted) lists."""
    index = {episode: k for k, episode in enumerate(ids)}
    rows, truth, predicted = [], [], []
    for seed in range(seeds):
        split = stratified_split(ids, labels, fingerprint, seed)
        train = [index[e] for e in split.train]
        test = [index[e] for e in split.test]
        with threadpool_limits(1, user_api="blas"):  # tiny problems: a second BLAS thread made lbfgs 20x slower
            model = _model(kind, len(train)).fit(x[train], [labels[k] for k in train])
        rows += test
        truth += [labels[k] for k in test]
        predicted += list(model.predict(x[test]))
    return rows, truth, predicted


def _macro_f1(truth: np.ndarray, predicted: np.ndarray, n_classes: int) -> float:
    """Macro-F1 over ``n_classes`` integer-coded classes (a class never predicted and never true scores 0)."""
    counts = np.bincount(truth * n_classes + predicted, minlength=n_classes * n_classes).reshape(n_classes, -1)
    tp = np.diag(counts).astype(float)
    denominator = counts.sum(0) + counts.sum(1)
    return float(np.mean(np.divide(2 * tp, denominator, out=np.zeros(n_classes), where=denominator > 0)))


def bootstrap_ci(
    rows: list[int], truth: list[str], predicted: list[str], classes: list[str], resamples: int = 2000
) -> tuple[float, float, tuple[float, float], tuple[float, float]]:
    """Accuracy and macro-F1 with 95 % percentile intervals, resampling episodes (with all their predictions)."""
    code = {c: k for k, c in enumerate(classes)}
    truth_a = np.array([code[t] for t in truth])
    pred_a = np.array([code[p] for p in predicted])
    rows_a = np.array(rows)

    def scores(index: np.ndarray) -> tuple[float, float]:
        t, p = truth_a[index], pred_a[index]
        return float(np.mean(t == p)), _macro_f1(t, p, len(classes))

    accuracy, macro = scores(np.arange(len(truth_a)))
    episodes, inverse = np.unique(rows_a, return_inverse=True)
    members = [np.flatnonzero(inverse == k) for k in range(len(episodes))]
    rng = np.random.default_rng(0)
    draws = [
        scores(np.concatenate([members[k] for k in rng.integers(0, len(episodes), len(episodes))]))
        for _ in range(resamples)
    ]
    lo, hi = np.percentile(np.array(draws), [2.5, 97.5], axis=0)
    return accuracy, macro, (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def _matrix(spec: ProbeSpec, data: dict[str, Any]) -> tuple[np.ndarray | None, list[int], str | None]:
    """The feature matrix of one probe over the episodes that have its stream, or why the probe cannot run."""
    family = spec.name
    if family == "task":
        names = sorted(set(data["tasks"]))
        if len(names) < 2:
            return None, [], f"every episode has the same task ({names[0]!r}): the task carries no information"
        one_hot = np.array([[t == n for n in names] for t in data["tasks"]], dtype=float)
        return one_hot, list(range(len(data["tasks"]))), None
    values = data[spec.feature_set]
    keep = [k for k, v in enumerate(values) if v is not None]
    if not keep:
        return None, [], f"the dataset has no {MODALITY_OF.get(family, family)} stream"
    return np.array([values[k] for k in keep], dtype=float), keep, None


def run_probes(
    data: dict[str, Any],
    classes: list[str],
    fingerprint: str,
    seeds: int = 5,
    thresholds: Mapping[str, float] | None = None,
    families: Sequence[str] = FAMILIES,
) -> list[ProbeResult]:
    chance = 100 / len(classes)
    thresholds = {**DEFAULT_THRESHOLDS, "process": round(PROCESS_FACTOR * chance, 1), **(thresholds or {})}
    results = []
    for spec in (spec for spec in PROBES if spec.name in families):
        result = ProbeResult(spec.name, spec.model, spec.description, paper_f1=PAPER_SINGLE_MODALITY_F1.get(spec.name))
        result.threshold = thresholds[spec.name]
        x, keep, why = _matrix(spec, data)
        if x is not None:
            ids = [data["ids"][k] for k in keep]
            labels = [data["labels"][k] for k in keep]
            counts = {c: labels.count(c) for c in set(labels)}
            if len(keep) < len(data["ids"]) and min(counts.values()) < 5:
                why = (
                    f"only {len(keep)} of {len(data['ids'])} episodes have the "
                    f"{MODALITY_OF[spec.name]} stream, too few per class to cross-validate"
                )
        if why is not None:
            result.skipped = why
            results.append(result)
            continue
        rows, truth, predicted = cross_validate(x, ids, labels, spec.model, fingerprint, seeds)
        accuracy, macro, acc_ci, f1_ci = bootstrap_ci(rows, truth, predicted, sorted(set(labels)))
        result.episodes, result.features = len(keep), int(x.shape[1])
        result.accuracy, result.macro_f1 = 100 * accuracy, 100 * macro
        result.accuracy_ci = (100 * acc_ci[0], 100 * acc_ci[1])
        result.macro_f1_ci = (100 * f1_ci[0], 100 * f1_ci[1])
        result.flagged = result.macro_f1 > result.threshold
        results.append(result)
    return results


def audit(
    dataset: Dataset,
    seeds: int = 5,
    thresholds: Mapping[str, float] | None = None,
    families: Sequence[str] = FAMILIES,
    progress: Callable[[], None] | None = None,
    store: FeatureStore | None = None,
) -> AuditReport:
    """Run the probes of ``families`` (default: all) on ``dataset``; ``store`` holds the pretrained vision features."""
    if seeds < 1:
        raise ConfigError(f"--seeds must be at least 1, got {seeds}")
    for what, names in (("thresholds", thresholds or {}), ("probes", families)):
        unknown = sorted(set(names) - set(FAMILIES))
        if unknown:
            raise ConfigError(f"unknown probe(s) {unknown} in {what}; the probes are {list(FAMILIES)}")
    data = extract(dataset, families, progress, store)
    labels = data["labels"]
    present = sorted(set(labels), key=labels.index)
    counts = {c: labels.count(c) for c in present}
    table: dict[str, dict[str, int]] = {c: {} for c in present}
    for label, task in zip(labels, data["tasks"], strict=True):
        table[label][task] = table[label].get(task, 0) + 1
    report = AuditReport(
        dataset=str(dataset.root),
        fingerprint=dataset.fingerprint,
        episodes=len(labels),
        classes=counts,
        tasks=table,
        seeds=seeds,
        chance_accuracy=100 * max(counts.values()) / len(labels),
        chance_macro_f1=100 / len(counts),
    )
    report.probes = run_probes(data, present, dataset.fingerprint, seeds, thresholds, families)
    return report


# ---------------------------------------------------------------------------------------------------- output


def _ci(value: float | None, ci: tuple[float, float] | None) -> str:
    return "-" if value is None or ci is None else f"{value:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"


def markdown(report: AuditReport) -> str:
    """The report as a Markdown page (what reports/dataset-audit.md holds)."""
    lines = [
        "# Dataset audit",
        "",
        f"`clue-ai dataset audit` of `{report.dataset}`: {report.episodes} episodes, fingerprint "
        f"`{report.fingerprint}`. Probes are cross-validated on the suite's stratified 80/20 splits "
        f"(seeds 0–{report.seeds - 1}); 95 % bootstrap intervals over episodes. Chance: accuracy "
        f"{report.chance_accuracy:.1f} (majority class), macro-F1 {report.chance_macro_f1:.1f} (guessing by "
        "the class shares).",
        "",
        "| probe | model | features | accuracy % [95 % CI] | macro-F1 % [95 % CI] | paper F1 | threshold | |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for p in report.probes:
        if p.skipped:
            lines.append(f"| {p.name} | {p.model} | - | skipped: {p.skipped} | | | | |")
            continue
        paper = "-" if p.paper_f1 is None else f"{p.paper_f1:.1f}"
        flag = "**FLAGGED**" if p.flagged else "ok"
        lines.append(
            f"| {p.name} | {p.model} | {p.features} | {_ci(p.accuracy, p.accuracy_ci)} | "
            f"{_ci(p.macro_f1, p.macro_f1_ci)} | {paper} | {p.threshold:.0f} | {flag} |"
        )
    tasks = sorted({t for row in report.tasks.values() for t in row})
    lines += ["", "Episodes per class and task:", "", "| class | " + " | ".join(tasks) + " |"]
    lines.append("| --- |" + " --- |" * len(tasks))
    for label, row in report.tasks.items():
        lines.append(f"| {label} | " + " | ".join(str(row.get(t, 0)) for t in tasks) + " |")
    lines += [
        "",
        "How to read it: `process` must stay near chance (the recording gives nothing away); `task` is what the "
        "class/task coupling gives for free; the modality probes are what one stream alone solves with a "
        "simple model, next to the paper's single-modality F1 on real data (weighted F1 there, macro-F1 here). "
        'See docs/simulator.md, "Auditing a dataset".',
        "",
    ]
    return "\n".join(lines)


def figure(report: AuditReport, path: Path) -> Path:
    """A bar chart of every probe's macro-F1 with its interval, chance, thresholds and the paper's scores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [p for p in report.probes if not p.skipped]
    fig, ax = plt.subplots(figsize=(7, 3.4))
    x = np.arange(len(done))
    values = [p.macro_f1 for p in done]
    errors = np.array([[p.macro_f1 - p.macro_f1_ci[0], p.macro_f1_ci[1] - p.macro_f1] for p in done]).T
    colours = ["tab:red" if p.flagged else "tab:blue" for p in done]
    ax.bar(x, values, yerr=errors if len(done) else None, color=colours, capsize=3)
    for k, p in enumerate(done):
        ax.plot([k - 0.4, k + 0.4], [p.threshold] * 2, color="grey", ls=":", lw=1)
    paper = [(k, p.paper_f1) for k, p in enumerate(done) if p.paper_f1 is not None]
    if paper:
        ax.plot(*zip(*paper, strict=True), marker="D", color="black", ms=5, ls="none", label="paper F1 (real data)")
    ax.axhline(report.chance_macro_f1, color="tab:orange", ls="--", lw=1, label="chance")
    ax.set_xticks(x, [f"{p.name}\n{p.model}" for p in done], fontsize=8)
    ax.set_ylabel("macro-F1 (%)")
    ax.set_ylim(0, 100)
    ax.set_title(f"dataset audit: {report.episodes} episodes (red = flagged, dotted = threshold)", fontsize=9)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write(report: AuditReport, out: Path) -> list[Path]:
    """``dataset-audit.json``, ``.md`` and ``.png`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "dataset-audit.json", out / "dataset-audit.md"]
    paths[0].write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    paths[1].write_text(markdown(report))
    paths.append(figure(report, out / "dataset-audit.png"))
    return paths
