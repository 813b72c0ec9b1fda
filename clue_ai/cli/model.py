"""``clue-ai train``, ``clue-ai evaluate`` and ``clue-ai identify``: any registered method from the command line.

All three go through the run pipeline (:mod:`clue_ai.pipeline`), the same code the benchmark
runner uses, so ``evaluate`` on a saved model reproduces the test scores ``train`` printed.
Heavy libraries (torch, the feature store) are imported inside the commands.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click
from rich.table import Table

from clue_ai.cli.common import OutputPath, progress_bar, state
from clue_ai.errors import ConfigError
from clue_ai.methods.errors import method_errors
from clue_ai.settings import DEFAULT_TEST_SIZE, Resources, cli_options, parse_assignment, read_yaml


def parse_settings(config_file: Path | None, overrides: Sequence[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Model parameters and preprocessing settings from a YAML file plus ``key=value`` overrides.

    The YAML holds parameter names at the top level and an optional ``preprocess:`` mapping;
    ``--set preprocess.max_frames=8`` reaches into it. Values parse as YAML scalars/flow lists.
    """
    params: dict[str, Any] = {}
    if config_file is not None:
        loaded = read_yaml(config_file, "parameter file") or {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{config_file}: must be a mapping of parameter names to values")
        params = dict(loaded)
    preprocess = params.pop("preprocess", None) or {}
    if not isinstance(preprocess, dict):
        raise ConfigError("preprocess: must be a mapping of preprocessing settings")
    for item in overrides:
        key, value = parse_assignment(item)
        if key.startswith("preprocess."):
            preprocess[key.removeprefix("preprocess.")] = value
        else:
            params[key] = value
    return params, preprocess


def preprocess_config(values: dict[str, Any]):
    from pydantic import ValidationError

    from clue_ai.preprocess import PreprocessConfig

    try:
        return PreprocessConfig(**values)
    except ValidationError as error:
        details = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in error.errors())
        raise ConfigError(f"invalid preprocess setting(s): {details}") from None


def make_pipeline(dataset, cache_dir: Path | None, weights_dir: Path | None, preprocess=None):
    """The run pipeline on ``dataset`` with the feature store the CLI is pointed at, and a progress bar."""
    from clue_ai.features import open_store
    from clue_ai.pipeline import Pipeline

    store = open_store(cache_dir=cache_dir, weights_dir=weights_dir)
    return Pipeline(dataset, store, store.device, preprocess, progress=progress_bar)


def print_scores(scores, classes: Sequence[str], title: str) -> None:
    out = state().out
    out.print(
        f"{title}: precision {scores.precision:.4f}  recall {scores.recall:.4f}  "
        f"f1 {scores.f1:.4f}  accuracy {scores.accuracy:.4f}",
        markup=False,
    )
    table = Table("class", "precision", "recall", "f1", "support", title="per class")
    for name in classes:
        row = scores.per_class[name]
        table.add_row(name, f"{row['precision']:.3f}", f"{row['recall']:.3f}", f"{row['f1']:.3f}", str(row["support"]))
    out.print(table)


def scores_json(scores, classes: Sequence[str]) -> dict[str, Any]:
    import numpy as np

    return {
        **scores.summary(),
        "per_class": scores.per_class,
        "classes": list(classes),
        "confusion": np.asarray(scores.confusion).tolist(),
    }


store_options = cli_options(Resources, "cache_dir", "weights_dir")  # declared once, with the benchmark's
json_option = click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")


@click.command("train")
@click.argument("dataset_path", metavar="DATASET", type=click.Path(path_type=Path))
@click.option("--method", "method_name", default="clue-ai", show_default=True, help="Registered method name.")
@click.option(
    "--config",
    "config_file",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    help="YAML of method parameters (and an optional preprocess: mapping).",
)
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override a parameter (YAML value), e.g. --set epochs=5 --set preprocess.max_frames=8.",
)
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=OutputPath("folder"),
    help="Folder to write the trained model to.",
)
@click.option("--seed", default=0, show_default=True, help="Seed of the split, initialisation and shuffling.")
@click.option(
    "--test-size",
    default=DEFAULT_TEST_SIZE,
    show_default=True,
    type=click.FloatRange(0, 1, min_open=True, max_open=True),
)
@click.option("--all", "use_all", is_flag=True, help="Train on every episode (no test split, no scores).")
@store_options
@json_option
def train_command(
    dataset_path: Path,
    method_name: str,
    config_file: Path | None,
    overrides: tuple[str, ...],
    out_dir: Path,
    seed: int,
    test_size: float,
    use_all: bool,
    cache_dir: Path | None,
    weights_dir: Path | None,
    as_json: bool,
) -> None:
    """Train METHOD on DATASET (the seed's stratified train split) and print its test scores.

    The parameters are the method's defaults (the paper's) plus --config/--set; see
    `clue-ai methods list`. The benchmark's quick profile uses other values: see benchmark/profiles.yaml.
    """
    from clue_ai.data import Dataset
    from clue_ai.methods import make_method
    from clue_ai.methods.base import check_model_folder

    check_model_folder(out_dir)  # before the training, not after it
    params, preprocess_values = parse_settings(config_file, overrides)
    method = make_method(method_name, params)
    dataset = Dataset.open(dataset_path)
    pipeline = make_pipeline(dataset, cache_dir, weights_dir, preprocess_config(preprocess_values))
    training: dict[str, Any] = {
        "dataset": str(dataset_path),
        "dataset_name": dataset.info.name,
        "dataset_fingerprint": dataset.fingerprint,
        "seed": seed,
        "test_size": test_size,
    }
    if use_all:
        ids = list(dataset.ids)
        with method_errors(method):
            pipeline.fit(method, pipeline.load(ids), seed)
        training.update(split="all", train_ids=ids, test_ids=[])
        result_json: dict[str, Any] = {"test_scores": None}
    else:
        with method_errors(method):
            result = pipeline.run(method, seed, test_size)
        clean = result.evaluations[0]
        training.update(split="stratified", train_ids=result.train_ids, test_ids=result.test_ids)
        training["test_scores"] = clean.scores.summary()
        result_json = {"test_episodes": len(clean.ids), "scores": scores_json(clean.scores, clean.classes)}
        if not as_json:
            print_scores(clean.scores, clean.classes, f"test ({len(clean.ids)} episodes)")
    method.save(out_dir, extra={"training": training})
    stats = pipeline.features.stats
    if as_json:
        summary = {"model": str(out_dir), "method": method.name, "seed": seed, "weights": method.provenance}
        state().out.print(json.dumps({**summary, **result_json}, indent=2), markup=False)
    state().err.print(
        f"model written to {out_dir}; feature store {pipeline.features.root}: {stats.frames_extracted} frames "
        f"extracted in {stats.forward_passes} backbone passes, {stats.cache_hits} read from the cache",
        markup=False,
        soft_wrap=True,
    )


@click.command("evaluate")
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@click.argument("dataset_path", metavar="DATASET", type=click.Path(path_type=Path))
@click.option("--all", "use_all", is_flag=True, help="Score every episode, not the model's test split.")
@click.option(
    "--noise",
    "noise_p",
    default=0.0,
    show_default=True,
    type=click.FloatRange(0, 1),
    help="Pixel-dropout probability applied to the test frames (the benchmark's corrupted recording at that level).",
)
@click.option(
    "--class-map",
    default=None,
    metavar="MAP",
    help="Score on another label set: MODEL_CLASS=TARGET,... with *=TARGET for the rest "
    "(e.g. SAFE=success,*=failure); every episode of DATASET is scored.",
)
@store_options
@json_option
def evaluate_command(
    model_dir: Path,
    dataset_path: Path,
    use_all: bool,
    noise_p: float,
    class_map: str | None,
    cache_dir: Path | None,
    weights_dir: Path | None,
    as_json: bool,
) -> None:
    """Score the model in MODEL_DIR on DATASET: the model's test split (the same episodes `train` scored when
    DATASET is the training dataset), or --all episodes."""
    from clue_ai.data import Dataset
    from clue_ai.methods import Method
    from clue_ai.pipeline import ClassMap, check_classes

    method, description = Method.load(model_dir)
    training = description.get("training", {})
    seed = int(training.get("seed", 0))
    dataset = Dataset.open(dataset_path)
    pipeline = make_pipeline(dataset, cache_dir, weights_dir)
    mapping = ClassMap.parse(class_map) if class_map else None
    if mapping is not None:
        mapping.check_sources(method.classes_)
    check_classes(method.classes_, dataset.classes, mapping)  # before any episode is loaded
    same_data = dataset.fingerprint == training.get("dataset_fingerprint")
    if use_all or mapping is not None:
        ids = list(dataset.ids)
        if same_data and training.get("train_ids") and not mapping:
            state().err.print(
                "warning: DATASET is the training dataset: --all scores episodes the model was trained on"
            )
    elif same_data and training.get("split") == "stratified":
        ids = list(training["test_ids"])
    elif same_data:
        raise ConfigError(f"{model_dir}: the model was trained on all of {dataset_path}; it has no test split (--all)")
    else:
        ids = pipeline.split(seed, float(training.get("test_size", DEFAULT_TEST_SIZE)))[1]
    episodes = pipeline.load(ids)
    with method_errors(method):
        (evaluation,) = pipeline.evaluate(method, episodes, seed, [noise_p], class_map=mapping, classes=dataset.classes)
    if as_json:
        result = {
            "model": str(model_dir),
            "method": method.name,
            "dataset": str(dataset_path),
            "episodes": len(ids),
            "seed": seed,
            "noise_p": noise_p,
            "class_map": dict(mapping.mapping) if mapping else None,
            "weights": method.provenance,
            "scores": scores_json(evaluation.scores, evaluation.classes),
        }
        state().out.print(json.dumps(result, indent=2), markup=False)
    else:
        scored = "all" if use_all or mapping else "test"
        print_scores(evaluation.scores, evaluation.classes, f"{scored} ({len(ids)} episodes)")


@click.command("identify")
@click.argument("episode_dir", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option(
    "--model",
    "model_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Trained model folder (clue-ai train --out).",
)
@click.option(
    "--gradcam",
    "gradcam_png",
    type=OutputPath("file", (".png",)),
    help="Write the class activation map of one frame over that frame as a PNG (methods that explain).",
)
@click.option(
    "--frame",
    type=int,
    default=None,
    help="Frame index (into the episode's frames) for --gradcam; default: the most attended frame.",
)
@store_options
@json_option
def identify_command(
    episode_dir: Path,
    model_dir: Path,
    gradcam_png: Path | None,
    frame: int | None,
    cache_dir: Path | None,
    weights_dir: Path | None,
    as_json: bool,
) -> None:
    """Identify the anomaly of one episode folder (inside a native dataset) with a trained model.

    Inference only: the episode's dataset may list any classes (or other ones than the model's).
    """
    from clue_ai.data import Dataset
    from clue_ai.data.native import DATASET_FILE
    from clue_ai.methods import Method

    if frame is not None and gradcam_png is None:
        raise ConfigError("--frame chooses the Grad-CAM frame: give --gradcam PNG too")
    method, description = Method.load(model_dir)
    episode_dir = episode_dir.resolve()
    if (episode_dir / DATASET_FILE).is_file():
        raise ConfigError(f"{episode_dir} is a dataset, not one of its episodes: give DATASET/EPISODE")
    dataset = Dataset.open(episode_dir.parent)
    episode = dataset.load(episode_dir.name)
    pipeline = make_pipeline(dataset, cache_dir, weights_dir)
    ctx = pipeline.context(int(description.get("training", {}).get("seed", 0)))
    with method_errors(method):  # explain first: --gradcam of a method that cannot explain fails before any work
        explanation = method.explain(episode, ctx, frame) if method.can_explain() or gradcam_png else None
        proba = method.predict_proba([episode], ctx)[0]
    probabilities = {c: float(v) for c, v in zip(method.classes_, proba, strict=True)}
    result: dict[str, Any] = {
        "episode": episode.id,
        "method": method.name,
        "predicted": max(probabilities, key=probabilities.get),
        "probabilities": probabilities,
        "frames": None,
    }
    if explanation is not None:
        weights = explanation.frame_weights
        result["frames"] = [
            {"position": k, "index": i, "time": t, "attention": weights[k] if weights else None}
            for k, (i, t) in enumerate(zip(explanation.frame_indices, explanation.frame_times, strict=True))
        ]
        if gradcam_png is not None:
            _write_png(gradcam_png, explanation.overlay())
            result["gradcam"] = {
                "path": str(gradcam_png),
                "frame_index": explanation.frame_index,
                "target": explanation.target,
            }
    _print_identification(result, as_json)


def _write_png(path: Path, rgb) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise ConfigError(f"cannot write the image {path}")


def _print_identification(result: dict[str, Any], as_json: bool) -> None:
    out = state().out
    if as_json:
        out.print(json.dumps(result, indent=2), markup=False)
        return
    out.print(f"{result['episode']}: [bold]{result['predicted']}[/bold] ({result['method']})")
    table = Table("class", "probability", title="probabilities")
    for name, value in sorted(result["probabilities"].items(), key=lambda kv: -kv[1]):
        table.add_row(name, f"{value:.4f}")
    out.print(table)
    if result["frames"] is None:
        out.print(f"method {result['method']!r} gives no per-frame explanation", markup=False)
    elif result["frames"]:
        frames = Table("position", "frame", "time (s)", "attention", title="attention per frame")
        for row in result["frames"]:
            weight = "-" if row["attention"] is None else f"{row['attention']:.4f}"
            frames.add_row(str(row["position"]), str(row["index"]), f"{row['time']:.2f}", weight)
        out.print(frames)
    if "gradcam" in result:
        cam = result["gradcam"]
        out.print(f"Grad-CAM of frame {cam['frame_index']} for {cam['target']}: {cam['path']}", markup=False)
