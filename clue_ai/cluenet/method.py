"""The ``clue-ai`` method: the CLUE-AI network behind the suite's estimator interface.

``_fit`` gets backbone features from the feature store (``ctx.features``; a store under
:func:`~clue_ai.features.default_cache_dir` when None), MFCCs and gripper signals, and trains the
network; ``_predict_proba`` does the same for the episodes it is handed (test-time noise arrives
in their frames, and noisy features are cached under their own key); ``_explain`` gives the
per-frame attention and a Grad-CAM map (:mod:`clue_ai.cluenet.gradcam`).

**What ``ctx.report`` receives** once per epoch: the weighted F1 on validation episodes when
there are any (``ctx.validation`` or ``validation_fraction > 0``, a stratified hold-out of the
training episodes), otherwise the weighted F1 of the epoch's training predictions. Both are
"higher is better". Exceptions from ``ctx.report`` (a tuner's prune signal) propagate.

**Weights at prediction time.** A fitted model remembers the backbone weights it was trained on
(their provenance): prediction resolves the same weights again and refuses different ones (a
model trained on ImageNet features never silently gets random features).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator
from sklearn.metrics import f1_score
from sklearn.model_selection import train_test_split

from clue_ai.cluenet import training
from clue_ai.cluenet.network import ClueAINet, FrameReference
from clue_ai.cluenet.stacked import can_stack, train_stacked
from clue_ai.cluenet.training import ModelInputs, TrainConfig, predict, seeded, standardise
from clue_ai.data.episode import MODALITIES, Episode
from clue_ai.errors import ConfigError
from clue_ai.features.backbones import (
    BackboneName,
    BackboneSpec,
    Precision,
    TrunkMode,
    resolve_precision,
    weights_identity,
)
from clue_ai.features.store import FeatureStore, open_store
from clue_ai.methods.base import Explanation, Method, MethodContext
from clue_ai.methods.state import load_module_state, module_state
from clue_ai.preprocess import frame_image, proprio_features, sampled_indices


class ClueAIParams(BaseModel):
    """CLUE-AI hyperparameters; defaults are the paper's (batch size and fusion width are not given there)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backbone: BackboneName = Field("vgg16", description="frozen visual backbone")
    pooling: Literal["auto", "none", "avg"] = Field(
        "auto", description="ResNet final average pooling: auto = paper (avg for ResNets, none for VGG/AlexNet)"
    )
    pretrained: Literal["auto", "imagenet", "random"] = Field(
        "auto", description="backbone weights; auto = ImageNet if cached, else random with a warning"
    )
    weights_path: str | None = Field(None, description="local state dict of the torchvision backbone")
    init_seed: int = Field(0, description="seed of random backbone weights")
    precision: Precision = Field(
        "auto", description="backbone extraction arithmetic: fp32, bf16, or auto (bf16 where the device is fast at it)"
    )
    projection: Precision = Field(
        "fp32",
        description="arithmetic of the LSTM's input projection: fp32, bf16 (fp32 master weights and Adam state), "
        "or auto (bf16 where the device is fast at it)",
    )
    trunk: TrunkMode = Field(
        "auto", description="how the backbone runs when extracting: compiled, eager, or auto (compiled where possible)"
    )
    frame_reference: FrameReference = Field(
        "none",
        description="visual features as extracted (none, the paper) or as their change since the episode's first "
        "sampled frame (first)",
    )
    stream_dropout: float = Field(
        0.0, ge=0, lt=1, description="probability of zeroing a stream's output in training (0 = the paper; ModDrop)"
    )
    recurrent: Literal["lstm", "rnn"] = Field("lstm", description="recurrent layer of the visual stage")
    hidden: int = Field(512, ge=1, description="recurrent hidden size (r^v has 2x this with attention)")
    attention: bool = Field(True, description="self-attention over the recurrent outputs")
    audio_kernels: Literal["square", "rectangular"] = Field("square", description="auditory CNN kernel shape")
    modalities: tuple[str, ...] = Field(MODALITIES, description="streams to fuse: frames, audio, proprio")
    fusion_hidden: int = Field(256, ge=1, description="width of the fusion dense layer")
    epochs: int = Field(40, ge=1)
    lr: float = Field(1e-4, gt=0, description="Adam learning rate")
    dropout: float = Field(0.4, ge=0, lt=1)
    batch_size: int = Field(16, ge=1, description="training mini-batch (episodes)")
    validation_fraction: float = Field(
        0.0, ge=0, lt=1, description="stratified hold-out of the training episodes for ctx.report (0 = none)"
    )

    @field_validator("modalities", mode="before")
    @classmethod
    def _modalities(cls, value: Any) -> tuple[str, ...]:
        names = (value,) if isinstance(value, str) else tuple(value)
        if not names:
            raise ValueError(f"at least one modality is needed; choose from {list(MODALITIES)}")
        unknown = sorted(set(names) - set(MODALITIES))
        if unknown:
            raise ValueError(f"unknown modalities {unknown}; choose from {list(MODALITIES)}")
        return tuple(m for m in MODALITIES if m in names)

    def backbone_spec(self) -> BackboneSpec:
        return BackboneSpec(
            name=self.backbone,
            pooling=self.pooling,
            pretrained=self.pretrained,
            weights_path=self.weights_path,
            init_seed=self.init_seed,
            precision=self.precision,
            trunk=self.trunk,
        )


class ClueAI(Method):
    """CLUE-AI (paper section 3): frozen CNN + LSTM + attention, audio CNN, gripper CNN, late fusion."""

    name: ClassVar[str] = "clue-ai"
    Params: ClassVar[type[BaseModel]] = ClueAIParams
    natural_reference: ClassVar[bool] = True  # the full model is what the paper compares every row with

    def __init__(self, params: BaseModel | dict[str, Any] | None = None, **overrides: Any):
        super().__init__(params, **overrides)
        self.network: ClueAINet | None = None
        self.weights: dict[str, Any] | None = None
        self.dims: dict[str, Any] = {}
        self.history: list[dict[str, float]] = []
        self.projection_: str = "fp32"  # the input projection's resolved precision (fit resolves ``projection``)

    # -- inputs -------------------------------------------------------------------------------

    def _store(self, ctx: MethodContext) -> FeatureStore:
        return ctx.features if ctx.features is not None else open_store(device=ctx.device)

    def _projection(self, store: FeatureStore) -> str:
        """The LSTM input projection's precision, resolved for the store's device: the one place both the
        training (``_fit``) and the run's identity (:meth:`resolved_weights`) take it from."""
        return resolve_precision(self.params.projection, store.device)

    def _check_weights(self, store: FeatureStore) -> None:
        """Resolve the backbone weights; once fitted, insist on the very weights the model was trained on."""
        identity = store.resolve(self.params.backbone_spec()).identity
        if self.weights is not None:
            trained = weights_identity(self.weights)
            if trained != identity:
                raise ConfigError(
                    f"the model was trained on backbone weights {trained}, but {identity} are available now; "
                    "provide the same weights (--weights-dir, TORCH_HOME or weights_path)"
                )

    def _inputs(self, episodes: Sequence[Episode], ctx: MethodContext) -> ModelInputs:
        store = self._store(ctx)
        inputs = ModelInputs()
        if "frames" in self.params.modalities:
            self._check_weights(store)
            inputs.frames = store.visual(episodes, self.params.backbone_spec(), ctx.preprocess, progress=ctx.progress)
        if "audio" in self.params.modalities:
            inputs.audio = np.stack(store.mfcc(episodes, ctx.preprocess))
        if "proprio" in self.params.modalities:
            inputs.proprio = np.stack([proprio_features(e, ctx.preprocess) for e in episodes])
        return inputs

    def _targets(self, episodes: Sequence[Episode]) -> np.ndarray:
        return np.array([self.classes_.index(e.label) for e in episodes], dtype=np.int64)

    # -- fit / predict ------------------------------------------------------------------------

    def _fit(self, train: list[Episode], ctx: MethodContext) -> None:
        """Train on ``train``; ``ctx.validation`` (or a ``validation_fraction`` hold-out) feeds ``ctx.report``."""
        p = self.params
        validation = ctx.validation
        if validation is None and p.validation_fraction > 0:
            labels = [e.label for e in train]
            try:
                kept, held = train_test_split(
                    list(range(len(train))), test_size=p.validation_fraction, stratify=labels, random_state=ctx.seed
                )
            except ValueError as error:
                message = f"clue-ai: cannot hold out validation_fraction={p.validation_fraction}: {error}"
                raise ConfigError(message) from None
            train, validation = [train[i] for i in kept], [train[i] for i in held]
        inputs, targets = self._training_inputs(train, ctx)
        val_inputs = self._inputs(validation, ctx) if validation else None
        val_targets = self._targets(validation) if validation else None

        def on_epoch(epoch: int, loss: float, train_f1: float) -> None:
            value = train_f1
            record = {"epoch": epoch, "loss": loss, "train_f1": train_f1}
            if val_inputs is not None:
                proba, _ = predict(self.network, val_inputs, p.batch_size, ctx.device)
                value = record["val_f1"] = float(
                    f1_score(val_targets, proba.argmax(axis=1), average="weighted", zero_division=0)
                )
            self._record_epoch(record, ctx)
            advance()
            if ctx.report is not None:
                ctx.report(epoch, value)

        with seeded(ctx.seed), ctx.progress("training clue-ai", p.epochs) as advance:
            self._start_network(inputs, ctx)
            training.train(self.network, inputs, targets, self._train_config(ctx), on_epoch)

    @classmethod
    def _fit_together(cls, methods: list[Method], trains: list[list[Episode]], contexts: list[MethodContext]) -> None:
        """The seeds' networks trained as one stacked computation (:mod:`clue_ai.cluenet.stacked`), each equal to
        its own fit; one by one where they cannot be stacked (a validation set or hold-out, a tuner's report,
        different architectures or batch counts: the reason is logged)."""
        models: list[ClueAI] = list(methods)  # fit_together checked they are all of this class
        if any(
            m.params.validation_fraction > 0 or c.validation or c.report for m, c in zip(models, contexts, strict=True)
        ):
            if len(models) > 1:
                contexts[0].logger.info(
                    "clue-ai: fitting %d models one by one: validation episodes or a tuner's report need one fit at a "
                    "time",
                    len(models),
                )
            super()._fit_together(methods, trains, contexts)
            return
        prepared = [m._training_inputs(t, c) for m, t, c in zip(models, trains, contexts, strict=True)]
        inputs, targets = [i for i, _ in prepared], [t for _, t in prepared]
        states = []
        for model, model_inputs, ctx in zip(models, inputs, contexts, strict=True):
            with seeded(ctx.seed):
                model._start_network(model_inputs, ctx)
                states.append(torch.get_rng_state())  # where its single fit's dropout draws would start
        configs = [m._train_config(c) for m, c in zip(models, contexts, strict=True)]
        nets = [m.network for m in models]
        reason = can_stack(nets, inputs, configs)
        if reason is not None:  # each prepared network trains as its single fit would, from its own RNG state
            contexts[0].logger.info("clue-ai: fitting %d models one by one: %s", len(models), reason)
            for m, model in enumerate(models):
                ctx = contexts[m]
                with seeded(ctx.seed), ctx.progress("training clue-ai", model.params.epochs) as advance:
                    torch.set_rng_state(states[m])
                    training.train(nets[m], inputs[m], targets[m], configs[m], model._epoch_recorder(ctx, advance))
            return

        def on_epoch(model: int, epoch: int, loss: float, train_f1: float) -> None:
            models[model]._record_epoch({"epoch": epoch, "loss": loss, "train_f1": train_f1}, contexts[model])
            if model == len(models) - 1:
                advance()

        ctx = contexts[0]
        with seeded(ctx.seed), ctx.progress(f"training clue-ai ×{len(models)}", models[0].params.epochs) as advance:
            train_stacked(nets, inputs, targets, configs, states, on_epoch)

    def _training_inputs(self, train: list[Episode], ctx: MethodContext) -> tuple[ModelInputs, np.ndarray]:
        """The training episodes' network inputs and targets; records the weights, dims and projection they fix."""
        store = self._store(ctx)
        spec = self.params.backbone_spec()
        self.weights = dict(store.resolve(spec).provenance) if "frames" in self.params.modalities else None
        inputs = self._inputs(train, ctx)
        self.dims = {}
        if inputs.frames is not None:
            self.dims["frames"] = int(inputs.frames[0].shape[1])
        if inputs.audio is not None:
            self.dims["audio"] = list(inputs.audio.shape[1:])
        if inputs.proprio is not None:
            self.dims["proprio"] = int(inputs.proprio.shape[2])
        self.projection_ = self._projection(store)
        self.history = []
        return inputs, self._targets(train)

    def _start_network(self, inputs: ModelInputs, ctx: MethodContext) -> None:
        """A fresh network (initialised from torch's RNG: call it seeded) standardised on the training inputs."""
        self.network = self._build().to(ctx.device)
        standardise(self.network, inputs)

    def _train_config(self, ctx: MethodContext) -> TrainConfig:
        return TrainConfig(self.params.epochs, self.params.lr, self.params.batch_size, ctx.seed, ctx.device)

    def _record_epoch(self, record: dict[str, float], ctx: MethodContext) -> None:
        self.history.append(record)
        ctx.logger.info("epoch %d: %s", record["epoch"], record)

    def _epoch_recorder(self, ctx: MethodContext, advance) -> Callable[[int, float, float], None]:
        """``training.train``'s per-epoch callback for a fit without validation: record the epoch, advance the bar."""

        def on_epoch(epoch: int, loss: float, train_f1: float) -> None:
            self._record_epoch({"epoch": epoch, "loss": loss, "train_f1": train_f1}, ctx)
            advance()

        return on_epoch

    def _build(self) -> ClueAINet:
        p = self.params
        dims = {k: tuple(v) if isinstance(v, list) else v for k, v in self.dims.items()}
        return ClueAINet(
            dims,
            len(self.classes_),
            p.hidden,
            p.recurrent,
            p.attention,
            p.audio_kernels,
            p.fusion_hidden,
            p.dropout,
            projection=self.projection_,
            frame_reference=p.frame_reference,
            stream_dropout=p.stream_dropout,
        )

    def _predict_proba(self, episodes: list[Episode], ctx: MethodContext) -> np.ndarray:
        proba, _ = predict(self.network.to(ctx.device), self._inputs(episodes, ctx), self.params.batch_size, ctx.device)
        return proba

    def can_explain(self) -> bool:
        """Only a model that sees frames has frames to weigh and a class activation map to draw."""
        return "frames" in self.params.modalities

    def _explain(self, episode: Episode, ctx: MethodContext, frame: int | None, target: str | None) -> Explanation:
        """Attention per sampled frame and Grad-CAM of one frame's backbone map through the whole model.

        ``frame`` (an index into the episode's frames, one of those the model samples) defaults to
        the most attended sampled frame, or the last one without attention.
        """
        from clue_ai.cluenet.gradcam import gradcam  # grad-cam is imported only by those who explain

        net = self.network.to(ctx.device)
        inputs = self._inputs([episode], ctx)
        proba, attention = predict(net, inputs, 1, ctx.device)
        sampled = sampled_indices(episode, ctx.preprocess).tolist()
        weights = None if attention is None else attention[0].tolist()
        if frame is None:
            position = int(np.argmax(weights)) if weights else len(sampled) - 1
        elif frame in sampled:
            position = sampled.index(frame)
        else:
            raise ConfigError(
                f"episode {episode.id}: frame {frame} is not one the model sees; its frames are {sampled}"
            )
        target = target or self.classes_[int(proba[0].argmax())]
        image = frame_image(episode, sampled[position], ctx.preprocess)
        trunk = self._store(ctx).trunk(self.params.backbone_spec())
        heatmap = gradcam(net, trunk, inputs.batch([0], ctx.device), position, image, self.classes_.index(target))
        return Explanation(
            episode=episode.id,
            target=target,
            probabilities={c: float(v) for c, v in zip(self.classes_, proba[0], strict=True)},
            frame_indices=sampled,
            frame_times=[float(episode.frame_times[i]) for i in sampled],
            frame_weights=weights,
            frame_index=sampled[position],
            image=image,
            heatmap=heatmap,
        )

    @property
    def provenance(self) -> dict[str, Any]:
        """The backbone weights the model was trained on (empty before fitting or without frames)."""
        return dict(self.weights) if self.weights else {}

    def resolved_weights(self, features: Any) -> dict[str, Any]:
        if "frames" not in self.params.modalities:
            return {}
        store = features if features is not None else open_store()
        spec = self.params.backbone_spec()
        # how the features were computed and the input projection's precision decide the results too
        extraction = {"precision": store.precision(spec), "trunk": store.trunk_mode(spec)}
        return {**store.resolve(spec).identity, **extraction, "projection": self._projection(store)}

    @property
    def epochs(self) -> int:
        return self.params.epochs

    def falls_back_to_random_weights(self, weights: Mapping[str, Any]) -> bool:
        """Random weights count as a fallback unless ``pretrained: random`` asked for them."""
        return super().falls_back_to_random_weights(weights) and self.params.pretrained != "random"

    @classmethod
    def search_space(cls, trial: Any) -> dict[str, Any]:
        return {
            "lr": trial.suggest_float("lr", 1e-5, 1e-3, log=True),
            "hidden": trial.suggest_categorical("hidden", [128, 256, 512]),
            "dropout": trial.suggest_float("dropout", 0.1, 0.6),
            "batch_size": trial.suggest_categorical("batch_size", [8, 16, 32]),
            "fusion_hidden": trial.suggest_categorical("fusion_hidden", [128, 256, 512]),
        }

    def _state(self) -> dict[str, Any]:
        """The network's arrays (on the CPU: a model trained on a GPU loads anywhere) and what rebuilds it."""
        return {
            "network": module_state(self.network),
            "weights": self.weights,
            "dims": self.dims,
            "history": self.history,
            "projection": self.projection_,
        }

    def _from_state(self, state: dict[str, Any]) -> None:
        self.weights, self.dims, self.history = state["weights"], state["dims"], state["history"]
        self.projection_ = state["projection"]
        self.network = load_module_state(self._build(), state["network"], f"{self.name} network").eval()

    def __getstate__(self) -> dict[str, Any]:
        """Pickled (to worker processes) with the network on the CPU."""
        if self.network is not None:
            self.network = self.network.cpu()
        return self.__dict__.copy()
