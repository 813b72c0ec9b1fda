"""Frozen torchvision backbones for the visual stage: which network, which weights, which output.

Choices the paper leaves open, and what this module does:

* **Trunk.** The classifier is dropped. VGG16 and AlexNet keep ``features`` (their last pooling
  included): 512×7×7 = 25 088 and 256×6×6 = 9 216 values per 224×224 frame. ResNets keep
  everything up to ``layer4``; ``pooling: avg`` adds their final global average pooling (512 or
  2048 values, what the paper used: "only the dense layers of these models are excluded"),
  ``pooling: none`` flattens the last map (512×7×7, 2048×7×7). ``pooling: auto`` is the paper's
  choice: ``avg`` for ResNets, ``none`` for VGG16/AlexNet (and ``avg`` for EfficientNet-Lite0, whose
  classifier pools globally). ``avg`` on VGG16/AlexNet is global average pooling of the last map (an
  extension, not in the paper).
* **Weights.** ``imagenet`` loads torchvision's ``IMAGENET1K_V1`` checkpoint (the paper-era
  weights for all four networks) from the torch hub cache (``$TORCH_HOME/hub/checkpoints``) and
  never downloads; ``weights_path`` loads a local state dict of the full torchvision model;
  ``efficientnet_lite0`` (not in the paper; :mod:`clue_ai.features.efficientnet_lite`) takes its
  ImageNet checkpoint from the same places and, failing those, from the wheel it installs with, so
  it has ImageNet weights on every machine; ``random`` initialises with ``torch.manual_seed(init_seed)``
  so features (and their cache key) are reproducible; ``auto`` takes the ImageNet file when present
  and otherwise falls back to ``random`` with a loud warning.
* **Precision.** ``precision: fp32 | bf16 | auto`` is the arithmetic of the extraction
  (``torch.autocast`` to bfloat16 around the trunk, channels-last). ``auto`` resolves, per device, to
  the fastest it runs: bf16 on a CPU with AMX or AVX512-BF16 (oneDNN then runs bf16 convolutions at
  ~4× the fp32 rate here; without those units bf16 is emulated, no faster than fp32) and on a CUDA device
  that supports bf16, fp32 otherwise. bf16 features differ from fp32 ones by < 1 % relative (VGG16,
  ResNet18) and are stored widened to fp32, exactly.
* **Compiled trunk.** ``trunk: compiled | eager | auto`` is how the trunk runs when features are
  extracted. ``compiled`` is ``torch.compile`` (inductor, weights frozen as constants, a dynamic
  batch dimension so every batch size shares one compilation): convolutions get their ReLU fused
  as a oneDNN post-op and ResNets' batch norms folded into the convolutions, so no separate pass
  over the activation maps is left (on this project's AMX CPU, bf16: VGG16 1.4–1.9×, AlexNet 2.2×,
  ResNet18 4× the eager rate). Compiling costs ≈ 15–30 s the first time in a machine and ≈ 5 s
  once inductor's on-disk cache holds it. VGG16 and AlexNet give bit-identical features either
  way; folded batch norms change ResNet features by ≈ 0.5 % in bf16 (5e-7 in fp32), so the resolved
  mode is part of the store key and of the provenance, like the precision. ``auto`` is compiled on
  a CPU when a C++ compiler (which inductor needs) is on the PATH, eager otherwise and on CUDA
  (where inductor needs Triton). Grad-CAM always runs the eager trunk (it needs gradients).
* **Provenance.** Every resolution yields a JSON-able dict stored with features, models and
  results, the resolved precision included; its identity part (backbone, pooling, file SHA-256 or
  random seed + torchvision version, whose initialisers define the random weights) is what the
  feature store keys on, with the precision beside it. A model trained on bf16 features accepts
  fp32 ones at prediction (same weights, same features to < 1 %).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import logging
import os
import shutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlparse

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from clue_ai.errors import ConfigError
from clue_ai.features import efficientnet_lite
from clue_ai.machine import BF16_FLAGS as CPU_BF16_FLAGS
from clue_ai.machine import cpu_flags
from clue_ai.preprocess import IMAGENET_MEAN, IMAGENET_STD, normalize_images

log = logging.getLogger(__name__)

BackboneName = Literal["vgg16", "alexnet", "resnet18", "resnet101", "efficientnet_lite0"]
Precision = Literal["auto", "fp32", "bf16"]
ResolvedPrecision = Literal["fp32", "bf16"]
TrunkMode = Literal["auto", "compiled", "eager"]
ResolvedTrunkMode = Literal["compiled", "eager"]
TORCHVISION_BACKBONES: tuple[str, ...] = ("vgg16", "alexnet", "resnet18", "resnet101")
"""The paper's four networks, built by torchvision."""
BACKBONES: tuple[str, ...] = (*TORCHVISION_BACKBONES, "efficientnet_lite0")
FEATURE_MAPS: dict[str, tuple[int, int, int]] = {
    "vgg16": (512, 7, 7),
    "alexnet": (256, 6, 6),
    "resnet18": (512, 7, 7),
    "resnet101": (2048, 7, 7),
    "efficientnet_lite0": efficientnet_lite.FEATURE_MAP,
}
"""Last feature map (channels, height, width) of each trunk for a 224×224 input."""

IMAGENET_WEIGHTS = "IMAGENET1K_V1"
_WEIGHTS_ENUMS = {
    "vgg16": "VGG16_Weights",
    "alexnet": "AlexNet_Weights",
    "resnet18": "ResNet18_Weights",
    "resnet101": "ResNet101_Weights",
}


def gflop_per_frame(name: str) -> float:
    """GFLOP (2 FLOPs per multiply-add) of the full network ``name`` per 224×224 frame, from torchvision's
    published GFLOPS (which count multiply-adds); the classifier the trunk drops is < 1 % of it."""
    if name == "efficientnet_lite0":
        return efficientnet_lite.GFLOP_PER_FRAME
    return 2.0 * _imagenet_weights(name).meta["_ops"]


def _torchvision_models() -> Any:
    """``torchvision.models``, imported on first use rather than at module level: torchvision pulls in
    ``torch._dynamo`` (~2 s), which a CLI command that builds no trunk never needs."""
    import torchvision

    return torchvision.models


def _imagenet_weights(name: str) -> Any:
    """torchvision's ``IMAGENET1K_V1`` weights entry of ``name``."""
    return getattr(_torchvision_models(), _WEIGHTS_ENUMS[name])[IMAGENET_WEIGHTS]


class BackboneSpec(BaseModel):
    """Which frozen backbone produces the visual features, and with which weights."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: BackboneName = "vgg16"
    pooling: Literal["auto", "none", "avg"] = "auto"
    pretrained: Literal["auto", "imagenet", "random"] = "auto"
    weights_path: str | None = None
    init_seed: int = Field(0, description="seed of the random initialisation (pretrained: random)")
    precision: Precision = Field(
        "auto", description="extraction arithmetic; auto = bf16 where the device is fast at it"
    )
    trunk: TrunkMode = Field("auto", description="how the trunk runs; auto = compiled on a CPU with a C++ compiler")

    @property
    def resolved_pooling(self) -> Literal["none", "avg"]:
        """``auto`` made concrete: the paper kept the ResNets' average pooling, VGG/AlexNet have none;
        EfficientNet-Lite0's classifier pools globally too, so it is pooled like the ResNets."""
        if self.pooling != "auto":
            return self.pooling
        return "avg" if self.name.startswith(("resnet", "efficientnet")) else "none"

    def feature_dim(self) -> int:
        """Width of one frame's feature vector for a 224×224 input."""
        channels, height, width = FEATURE_MAPS[self.name]
        return channels if self.resolved_pooling == "avg" else channels * height * width


@dataclass(frozen=True)
class ResolvedWeights:
    """Where a backbone's weights come from: a state-dict file, or seeded random initialisation."""

    spec: BackboneSpec
    provenance: dict[str, Any]
    path: Path | None = None

    @property
    def identity(self) -> dict[str, Any]:
        return weights_identity(self.provenance)


def weights_identity(provenance: dict[str, Any]) -> dict[str, Any]:
    """What makes two extractions interchangeable: a provenance without file paths and notes (``package`` is the
    wheel that shipped packaged weights, ``network`` the code that defines a non-torchvision network's random
    weights; both absent for torchvision's networks, whose identities are as they always were)."""
    keys = ("backbone", "pooling", "weights", "package", "sha256", "init_seed", "torchvision", "network")
    return {k: provenance[k] for k in keys if k in provenance}


def imagenet_file_name(name: str) -> str:
    """The file name of the ImageNet checkpoint of ``name``, its SHA-256 prefix in it (torchvision's, e.g.
    ``vgg16-397923af.pth``; EfficientNet-Lite0's wheel names its file the same way)."""
    if name == "efficientnet_lite0":
        return efficientnet_lite.FILE_NAME
    return os.path.basename(urlparse(_imagenet_weights(name).url).path)


@functools.cache
def cpu_bf16_units() -> tuple[str, ...]:
    """The bf16 units of this CPU (from /proc/cpuinfo) that oneDNN can use; empty without oneDNN or off Linux."""
    if not torch.backends.mkldnn.is_available():
        return ()
    flags = cpu_flags()
    return tuple(flag for flag in CPU_BF16_FLAGS if flag in flags)


def resolve_precision(precision: Precision, device: str) -> ResolvedPrecision:
    """``auto`` made concrete for ``device``; an explicit bf16 on a CUDA device without bf16 is refused."""
    kind = torch.device(device).type
    if precision == "fp32":
        return "fp32"
    cuda_bf16 = kind == "cuda" and torch.cuda.is_bf16_supported()
    if precision == "bf16":
        if kind == "cuda" and not cuda_bf16:
            raise ConfigError(f"precision: bf16, but the CUDA device {device} does not support bfloat16")
        return "bf16"
    if kind == "cuda":
        return "bf16" if cuda_bf16 else "fp32"
    return "bf16" if kind == "cpu" and cpu_bf16_units() else "fp32"


def cxx_compiler() -> str | None:
    """The C++ compiler inductor would use ($CXX, else c++, g++ or clang++ on the PATH), or None."""
    candidates = [os.environ["CXX"]] if os.environ.get("CXX") else ["c++", "g++", "clang++"]
    return next((found for name in candidates if (found := shutil.which(name))), None)


def resolve_trunk_mode(mode: TrunkMode, device: str) -> ResolvedTrunkMode:
    """``auto`` made concrete for ``device``; ``compiled`` without what inductor needs is refused."""
    kind = torch.device(device).type
    if mode == "eager" or (mode == "auto" and kind != "cpu"):
        return "eager"
    if kind == "cpu" and cxx_compiler() is None:
        if mode == "auto":
            return "eager"
        raise ConfigError("trunk: compiled needs a C++ compiler for torch.compile (set CXX, install g++) or use eager")
    return "compiled"


def compile_trunk(trunk: Trunk) -> Callable[[torch.Tensor], torch.Tensor]:
    """``trunk`` through inductor with frozen weights and a dynamic batch dimension (see the module docstring)."""
    return torch.compile(trunk, dynamic=True, options={"freezing": True})


def hub_checkpoint(name: str) -> Path:
    """Where torchvision's weights API reads (and would download) the ImageNet checkpoint of ``name``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / imagenet_file_name(name)


def hash_prefix(path: Path) -> str:
    """The SHA-256 prefix torchvision puts in its checkpoints' names (``resnet18-f37072fd.pth``: f37072fd)."""
    return path.stem.rsplit("-", 1)[-1]


@dataclass(frozen=True)
class FoundCheckpoint:
    """An ImageNet checkpoint file and where it was found: ``weights dir``, ``hub`` or ``package NAME VERSION``."""

    path: Path
    source: str
    package: str | None = None  # "NAME VERSION" of the wheel that shipped the file


def _verified(path: Path, name: str) -> Path:
    """``path`` if its SHA-256 starts with the hex digits in its name; a truncated or foreign file must not pass
    for ImageNet."""
    prefix = hash_prefix(path)
    if not file_sha256(path).startswith(prefix):
        raise ConfigError(
            f"{path}: SHA-256 {file_sha256(path)[:16]}… does not start with {prefix}, the hash in the name of the "
            f"ImageNet weights of {name}: a wrong or damaged file"
        )
    return path


def find_imagenet_checkpoint(name: str, weights_dir: Path | None = None) -> FoundCheckpoint | None:
    """The ImageNet checkpoint of ``name`` under its file name (:func:`imagenet_file_name`): in ``weights_dir``
    first, then the torch hub cache, then (EfficientNet-Lite0) the wheel installed with the suite; None when
    none has it. Every file is verified against the SHA-256 prefix in its name."""
    folders = [("weights dir", Path(weights_dir).expanduser())] if weights_dir else []
    folders.append(("hub", Path(torch.hub.get_dir()) / "checkpoints"))
    for source, folder in folders:
        path = folder / imagenet_file_name(name)
        if path.is_file():
            return FoundCheckpoint(_verified(path, name), source)
    if name == "efficientnet_lite0" and (packaged := efficientnet_lite.packaged_checkpoint()) is not None:
        return FoundCheckpoint(
            _verified(packaged.path, name), f"package {packaged.distribution}", packaged.distribution
        )
    return None


@functools.lru_cache(maxsize=16)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(1 << 22):
            digest.update(block)
    return digest.hexdigest()


def file_sha256(path: Path) -> str:
    """SHA-256 of a file, memoised per (path, size, mtime) because checkpoints are large."""
    stat = path.stat()
    return _sha256(str(path), stat.st_size, stat.st_mtime_ns)


_WARNED: set[str] = set()


def warn_random_fallback(name: str, looked_for: list[str]) -> None:
    """The warning of ``pretrained: auto`` without ImageNet weights, once per backbone and process.

    A logging warning (shown on stderr by the CLI unless ``--quiet``): repeating it for every run of a
    reproduction buried everything else. The weights' identity is recorded with every run anyway.
    """
    if name in _WARNED:
        return
    _WARNED.add(name)
    log.warning(
        "ImageNet weights for %s not found (looked for %s); using RANDOM backbone weights, seeded. "
        "Give --weights-dir with torchvision's checkpoint, use backbone efficientnet_lite0 (ImageNet weights "
        "installed with the suite), or set pretrained: random to silence this.",
        name,
        " and ".join(looked_for),
    )


def random_fallback_warnings() -> tuple[str, ...]:
    """The backbones this process has warned about (a runner hands them to its workers)."""
    return tuple(sorted(_WARNED))


def count_as_warned(names: Iterable[str]) -> None:
    """Treat ``names`` as warned about in this process: a runner's worker, whose driver printed the warning
    already, stays quiet, so a reproduction shows it once per backbone, not once per backbone and worker."""
    _WARNED.update(names)


def resolve_weights(spec: BackboneSpec, weights_dir: Path | None = None, device: str = "cpu") -> ResolvedWeights:
    """Decide where ``spec``'s weights come from (``weights_dir`` searched before the torch hub cache) and its
    precision on ``device``, with a clear error when they cannot be had."""
    base = {
        "backbone": spec.name,
        "pooling": spec.resolved_pooling,
        "precision": resolve_precision(spec.precision, device),
        "trunk": resolve_trunk_mode(spec.trunk, device),
    }
    if spec.weights_path is not None:
        if spec.pretrained == "random":
            raise ConfigError("weights_path is set but pretrained is 'random': choose one")
        path = Path(spec.weights_path).expanduser()
        if not path.is_file():
            raise ConfigError(f"weights_path {path} does not exist (a state dict of torchvision's {spec.name})")
        provenance = {**base, "weights": "file", "source": "weights_path", "path": str(path)}
        return ResolvedWeights(spec, {**provenance, "sha256": file_sha256(path)}, path)
    if spec.pretrained in ("imagenet", "auto"):
        found = find_imagenet_checkpoint(spec.name, weights_dir)
        if found is not None:
            provenance = {
                **base,
                "weights": efficientnet_lite.WEIGHTS_NAME if spec.name == "efficientnet_lite0" else IMAGENET_WEIGHTS,
                "source": found.source,
                **({"package": found.package} if found.package else {}),
                "path": str(found.path),
                "sha256": file_sha256(found.path),
            }
            return ResolvedWeights(spec, provenance, found.path)
        looked = [str(Path(weights_dir) / hub_checkpoint(spec.name).name)] if weights_dir else []
        looked.append(str(hub_checkpoint(spec.name)))
        if spec.pretrained == "imagenet":
            raise ConfigError(
                f"pretrained: imagenet, but the {IMAGENET_WEIGHTS} weights of {spec.name} were not found: looked "
                f"for {' and '.join(looked)}; nothing is downloaded. Put torchvision's checkpoint in a folder "
                "given as --weights-dir (or the torch hub cache, TORCH_HOME), pass weights_path, or use "
                "pretrained: random"
            )
        warn_random_fallback(spec.name, looked)
    code = (
        {"network": f"{efficientnet_lite.NETWORK_PACKAGE} {efficientnet_lite.network_version()}"}
        if spec.name == "efficientnet_lite0"
        else {"torchvision": importlib.metadata.version("torchvision").split("+")[0]}
    )
    provenance = {**base, "weights": "random", "init_seed": spec.init_seed, **code}
    return ResolvedWeights(spec, provenance)


class Trunk(nn.Module):
    """A backbone without its classifier: image batch ``[B, 3, H, W]`` → features ``[B, D]``, with the input
    statistics its weights were trained with (:meth:`prepare`)."""

    def __init__(
        self,
        layers: list[nn.Module],
        gradcam_layer: str,
        input_mean: tuple[float, ...] = IMAGENET_MEAN,
        input_std: tuple[float, ...] = IMAGENET_STD,
    ):
        super().__init__()
        self.layers = nn.Sequential(*layers)
        self.gradcam_layer_name = f"layers.{gradcam_layer}"
        self.input_mean, self.input_std = tuple(input_mean), tuple(input_std)

    def prepare(self, images: np.ndarray) -> np.ndarray:
        """uint8 ``[B, H, W, 3]`` RGB → the float32 ``[B, 3, H, W]`` input this trunk expects."""
        return normalize_images(images, self.input_mean, self.input_std)

    @property
    def gradcam_layer(self) -> nn.Module:
        """The layer Grad-CAM reads: the last convolution (VGG/AlexNet) or last block (ResNets)."""
        return self.get_submodule(self.gradcam_layer_name)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.layers(images)


def _trunk(model: nn.Module, name: str, pooling: str) -> Trunk:
    pool = [nn.AdaptiveAvgPool2d(1)] if pooling == "avg" else []
    if name == "efficientnet_lite0":
        layers, head_conv = efficientnet_lite.trunk_layers(model)
        mean, std = efficientnet_lite.INPUT_MEAN, efficientnet_lite.INPUT_STD
        return Trunk([*layers, *pool, nn.Flatten(1)], str(head_conv), mean, std)
    if name.startswith("resnet"):
        body = [model.conv1, model.bn1, model.relu, model.maxpool, model.layer1, model.layer2, model.layer3]
        # Grad-CAM target: the output of the last residual block (the usual choice for ResNets)
        return Trunk([*body, model.layer4, *pool, nn.Flatten(1)], f"7.{len(model.layer4) - 1}")
    last_conv = [i for i, m in enumerate(model.features) if isinstance(m, nn.Conv2d)][-1]
    return Trunk([model.features, *pool, nn.Flatten(1)], f"0.{last_conv}")


def build_trunk(resolved: ResolvedWeights) -> Trunk:
    """The frozen trunk in eval mode (CPU; callers move it), loaded per ``resolved``."""
    spec = resolved.spec
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(spec.init_seed)
        if spec.name == "efficientnet_lite0":
            model = efficientnet_lite.build_network()
        else:
            model = getattr(_torchvision_models(), spec.name)(weights=None)
    if resolved.path is not None:
        try:
            state = torch.load(resolved.path, map_location="cpu", weights_only=True)
            model.load_state_dict(state)
        except Exception as error:  # a wrong or corrupt file must name itself, not end in a torch traceback
            raise ConfigError(f"cannot load {spec.name} weights from {resolved.path}: {error}") from error
    trunk = _trunk(model, spec.name, spec.resolved_pooling)
    trunk.eval()
    trunk.requires_grad_(False)
    return trunk
