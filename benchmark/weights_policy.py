"""The weights policy: a profile that requires pretrained backbones refuses to start with random ones.

Checked before any dataset is simulated or opened, so a paper reproduction without ImageNet
checkpoints fails in a second rather than after hours. Whether a configured method would fall back
to random weights is the method's to say (:meth:`clue_ai.methods.Method.falls_back_to_random_weights`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from benchmark.settings import BenchOptions
from benchmark.spec import ExperimentSpec, Profile, variant_params
from clue_ai.errors import ConfigError
from clue_ai.features.store import open_store
from clue_ai.methods import Method, get_method


def random_weight_variants(
    specs: Sequence[ExperimentSpec], profile: Profile, resolve: Callable[[Method], dict[str, Any]]
) -> list[str]:
    """The variants (``spec / label (backbone)``) whose configured method would fall back to random weights."""
    found = []
    for spec in specs:
        for variant in spec.variants:
            method = get_method(spec.method_of(variant))(variant_params(spec, variant, profile))
            weights = resolve(method)
            if method.falls_back_to_random_weights(weights):
                found.append(f"{spec.name} / {variant.label} ({weights.get('backbone')})")
    return found


def check_pretrained(specs: Sequence[ExperimentSpec], options: BenchOptions) -> None:
    """A profile that requires pretrained backbones refuses random ones unless ``--allow-random-weights``."""
    profile = options.loaded_profile()
    if not profile.require_pretrained or options.allow_random_weights:
        return
    store = open_store(options)
    missing = random_weight_variants(specs, profile, lambda method: method.resolved_weights(store))
    if missing:
        shown = "; ".join(missing[:4]) + (f"; and {len(missing) - 4} more" if len(missing) > 4 else "")
        raise ConfigError(
            f"profile {options.profile!r} needs ImageNet backbone weights, but these variants would run with random "
            f"ones: {shown}. Give --weights-dir DIR with torchvision's checkpoints (see `clue-ai doctor`), or pass "
            "--allow-random-weights to run with random weights anyway (the report will say so)"
        )


__all__ = ["check_pretrained", "random_weight_variants"]
