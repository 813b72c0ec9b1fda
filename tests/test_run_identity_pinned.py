"""Run identities pinned: the config and variant hashes of planned runs never change by accident.

A run's hash decides whether a recorded run is reused, so a refactoring that changes one silently
re-runs (or worse, mismatches) every recorded run. The spec and profile are written here, not read
from ``benchmark/specs``, so that editing the suite's specs does not move the pin.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from benchmark.plan import expand
from benchmark.spec import load_profile, load_spec
from clue_ai.preprocess import NOISE_SEED

CLASSES = ["SAFE", "LOC", "DIS", "EUA", "OTA", "SPC", "FCA"]
QUICK = {
    "seeds": 3,
    "test_size": 0.5,
    "test_noise": [0.0, 0.2, 0.4, 0.6, 0.8],
    "params": {
        "clue-ai": {
            "epochs": 30, "lr": 0.0005, "hidden": 256, "batch_size": 4, "projection": "auto", "trunk": "eager",
            "pooling": "avg", "frame_reference": "first", "stream_dropout": 0.3,
        },
        "violet-lstm": {"epochs": 40},
        "ipca-hmm": {"audio_params": {"epochs": 12, "lr": 0.001, "batch_size": 4}},
    },
    "datasets": {"default": {"path": "sim-quick"}},
}  # fmt: skip
COMPARATIVE = {
    "name": "comparative",
    "title": "Comparative performance analysis of different methods",
    "seeds": 10,
    "reference": "CLUE-AI w/ LSTM",
    "variants": [
        {"label": "HMM", "method": "ipca-hmm"},
        {"label": "Violet-LSTM", "method": "violet-lstm"},
        {"label": "CLUE-AI w/ RNN", "params": {"recurrent": "rnn"}},
        {"label": "CLUE-AI w/ LSTM", "params": {"recurrent": "lstm"}},
    ],
    "outputs": [{"kind": "table", "name": "comparative"}],
}
NOISE = {
    "name": "noise",
    "title": "Performance of the CLUE-AI framework on noisy data",
    "seeds": 10,
    "test_noise": [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8],
    "variants": [
        {"label": "CLUE-AI", "params": {}},
        {"label": "v + att", "params": {"modalities": ["frames"], "attention": True}},
    ],
    "outputs": [{"kind": "noise_bars", "name": "noise"}],
}
CROSS = {  # the identity fields only a cross-dataset spec with a Grad-CAM output fills in
    "name": "cross",
    "title": "Simulated to real",
    "method": "ipca-hmm",
    "test_dataset": "real",
    "class_map": {"SAFE": "success", "*": "failure"},
    "preprocess": {"sample_hz": 1.0},
    "variants": [{"label": "HMM", "params": {"n_components": 4}}],
    "outputs": [{"kind": "gradcam", "name": "gradcam_fca", "target_class": "FCA"}],
}
TEST_DATASETS = {"cross": (Path("/data/real"), "sha256:fedcba9876543210")}
WEIGHTS = {"backbone": "vgg16", "weights": "random", "init_seed": 0, "torchvision": "0.0", "precision": "fp32"}

PINNED = {  # (spec, variant, seed): (config_hash, variant_hash), computed before the benchmark layer was split
    ("comparative", "HMM", 0): ("5b5212dc1b65305c", "868f2d17c9d48402"),
    ("comparative", "HMM", 1): ("0d51893ce38e8721", "868f2d17c9d48402"),
    ("comparative", "HMM", 2): ("211d7e8a154db0e5", "868f2d17c9d48402"),
    ("comparative", "Violet-LSTM", 0): ("e64bbbaae81baf5a", "d5b7d5bdd1b747b2"),
    ("comparative", "Violet-LSTM", 1): ("692a5ec92a81fb5f", "d5b7d5bdd1b747b2"),
    ("comparative", "Violet-LSTM", 2): ("7c66afd3b541602f", "d5b7d5bdd1b747b2"),
    ("comparative", "CLUE-AI w/ RNN", 0): ("651e8dfb759691e8", "a84759d22b34397f"),
    ("comparative", "CLUE-AI w/ RNN", 1): ("ed8816f4a388aa92", "a84759d22b34397f"),
    ("comparative", "CLUE-AI w/ RNN", 2): ("f28fc88397302572", "a84759d22b34397f"),
    ("comparative", "CLUE-AI w/ LSTM", 0): ("b3d877f8862500d8", "da5ee77dca731314"),
    ("comparative", "CLUE-AI w/ LSTM", 1): ("f0f781da22499c93", "da5ee77dca731314"),
    ("comparative", "CLUE-AI w/ LSTM", 2): ("393c26b22f1f6b4c", "da5ee77dca731314"),
    # the noise runs moved once, on purpose (issue 23): their corrupted recording is now one per (episode, frame,
    # p) for every seed, and its seed (noise_seed) is in their hash; the other runs kept theirs
    ("noise", "CLUE-AI", 0): ("ef7d973c9c8e4ded", "cbf0ce6b14e941d7"),
    ("noise", "CLUE-AI", 1): ("c558c67cdabbff00", "cbf0ce6b14e941d7"),
    ("noise", "CLUE-AI", 2): ("bcb002ebce85c12d", "cbf0ce6b14e941d7"),
    ("noise", "v + att", 0): ("b2163ee75cca661e", "caabd3542cbe53bc"),
    ("noise", "v + att", 1): ("bfba3d10b54ef55e", "caabd3542cbe53bc"),
    ("noise", "v + att", 2): ("1559f6edc7625aed", "caabd3542cbe53bc"),
    ("cross", "HMM", 0): ("93fac42dcb06ffc5", "bac63cb19b8e70d7"),
    ("cross", "HMM", 1): ("ca7eb3d53ddd82ed", "bac63cb19b8e70d7"),
    ("cross", "HMM", 2): ("3bd5acae64df7eb8", "bac63cb19b8e70d7"),
}


def _runs(tmp_path: Path, spec: dict) -> list:
    (tmp_path / "quick.yaml").write_text(yaml.safe_dump(QUICK))
    (tmp_path / f"{spec['name']}.yaml").write_text(yaml.safe_dump(spec))
    return expand(
        load_spec(tmp_path / f"{spec['name']}.yaml"),
        "quick",
        load_profile(str(tmp_path / "quick.yaml")),
        Path("/data/sim-quick"),
        "sha256:0123456789abcdef",
        CLASSES,
        TEST_DATASETS.get(spec["name"]),
        weights_of=lambda method: WEIGHTS if method.name == "clue-ai" else {},
    )


@pytest.mark.parametrize("spec", [COMPARATIVE, NOISE, CROSS], ids=lambda spec: spec["name"])
def test_planned_runs_keep_their_hashes(tmp_path, spec):
    runs = _runs(tmp_path, spec)
    found = {(spec["name"], r.variant, r.seed): (r.config_hash, r.variant_hash) for r in runs}
    assert found == {key: value for key, value in PINNED.items() if key[0] == spec["name"]}
    assert {r.noise_seed for r in runs} == ({NOISE_SEED} if spec is NOISE else {None})


def test_runs_are_planned_seed_by_seed_over_every_variant(tmp_path):
    runs = _runs(tmp_path, COMPARATIVE)  # the order the dispatcher hands them out in (benchmark.plan.expand)
    variants, seeds = list(dict.fromkeys(r.variant for r in runs)), sorted({r.seed for r in runs})
    assert len(variants) > 1 and len(seeds) > 1
    assert [(r.seed, r.variant) for r in runs] == [(seed, variant) for seed in seeds for variant in variants]
