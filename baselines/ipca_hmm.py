"""IPCA-HMM: the paper's HMM baseline — IPCA image features, one two-state HMM per class, plus audio.

The paper ("Overall performance analysis") says: IPCA extracts features from the input images,
one HMM with binary latent states (safe and the corresponding anomaly type) is trained per anomaly
type, the observation history is scored by every model, and the likelihoods are combined with the
auditory stage's result. What it leaves open is decided here:

* **What the IPCA sees.** The frames the visual stage samples (``clue_ai.preprocess``: the run's
  ``sample_hz`` — paper 0.125 Hz — up to the identification time, plus the frame at that time),
  cropped like every other method's, scaled to ``image_size``×``image_size`` RGB (default 32×32,
  3072 pixel values in 0..1; test-time noise arrives in the episodes' frames). scikit-learn's
  ``IncrementalPCA`` (``n_components``, default 16, whitened so every component has unit variance
  on the training frames) is fitted on all training frames in batches of ``ipca_batch``; when
  there are fewer training frames than components, the number is reduced to fit (and logged).
* **The HMMs.** One ``hmmlearn`` ``GaussianHMM`` per class *including SAFE* (so SAFE needs no
  hand-set threshold: it wins when the nominal model explains the sequence best), each with two
  left-to-right states: the sequence starts in state 0 ("safe", start probability 1) and may move
  to state 1 ("the class's anomaly") but never back. For SAFE both states are nominal phases.
  Emissions are Gaussian (``covariance_type``, default diagonal), initialised by k-means
  (seeded) and trained by Baum-Welch for ``n_iter`` iterations on that class's training
  sequences. Weak priors keep a state that no training sequence reaches (short sequences) valid:
  one pseudo-count per allowed transition, and a pull of its mean to the feature mean.
* **Scores.** Each class model's log-likelihood of an episode's sequence is divided by the
  sequence length (per-frame log-likelihood, so episodes of different lengths are comparable) and
  turned into a distribution with a softmax at ``temperature``. A class with no training episode
  gets probability 0.
* **Audio.** The auditory stage is the suite's CLUE-AI auditory stream trained alone, taken from
  the registry: ``make_method("clue-ai", {"modalities": ["audio"], **audio_params})``. The result
  is the weighted average ``(1 - audio_weight) * p_hmm + audio_weight * p_audio``; the paper gives
  no weight, so the default 0.5 weighs the two stages equally. ``audio_weight=0`` disables the
  auditory stage (and the need for the "clue-ai" method).

Everything is seeded by ``ctx.seed``; the same seed and data give the same probabilities.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from hmmlearn.hmm import GaussianHMM
from pydantic import BaseModel, ConfigDict, Field
from sklearn.decomposition import IncrementalPCA

from clue_ai.data import Episode
from clue_ai.errors import ConfigError
from clue_ai.methods import Method, MethodContext, available_methods, make_method
from clue_ai.methods.state import estimator_state, rebuild_estimator
from clue_ai.preprocess import PreprocessConfig, visual_frames

AUDIO_METHOD = "clue-ai"
START_PROB = np.array([1.0, 0.0])  # every sequence starts in the "safe" state
TRANSMAT_INIT = np.array([[0.8, 0.2], [0.0, 1.0]])  # left-to-right: the anomaly state is absorbing
# One Dirichlet pseudo-count per allowed transition: a state no training sequence reaches (short
# sequences) keeps a valid row, and the forbidden anomaly → safe transition stays impossible.
TRANSMAT_PRIOR = np.array([[2.0, 2.0], [1.0, 2.0]])
HMM_FITTED = ("startprob_", "transmat_", "means_", "_covars_", "n_features")  # what scoring a sequence reads


def softmax(scores: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """Row-wise softmax of ``scores / temperature``; ``-inf`` entries get probability 0."""
    scaled = scores / temperature
    scaled = scaled - scaled.max(axis=1, keepdims=True)
    weights = np.exp(scaled)
    return weights / weights.sum(axis=1, keepdims=True)


def combine(visual: np.ndarray, audio: np.ndarray | None, audio_weight: float) -> np.ndarray:
    """The weighted average of the HMM stage's and the auditory stage's class probabilities."""
    if audio is None or audio_weight == 0:
        return visual
    if audio.shape != visual.shape:
        raise ValueError(f"auditory probabilities have shape {audio.shape}, expected {visual.shape}")
    return (1.0 - audio_weight) * visual + audio_weight * audio


class ClassHMMs:
    """One left-to-right two-state Gaussian HMM per class, scoring sequences by per-step log-likelihood."""

    def __init__(self, covariance_type: str = "diag", n_iter: int = 50, seed: int = 0):
        self.covariance_type = covariance_type
        self.n_iter = n_iter
        self.seed = seed
        self.models: dict[str, GaussianHMM] = {}

    def fit(self, sequences: Mapping[str, Sequence[np.ndarray]]) -> ClassHMMs:
        """Train each class's model on its sequences (each ``[T, D]``); classes without any are skipped."""
        self.models = {}
        for label, seqs in sequences.items():
            if not seqs:
                continue
            model = GaussianHMM(
                n_components=2,
                covariance_type=self.covariance_type,
                n_iter=self.n_iter,
                random_state=self.seed,
                means_weight=1e-2,
                transmat_prior=TRANSMAT_PRIOR,
                init_params="mc",
                params="stmc",
            )
            model.startprob_ = START_PROB.copy()
            model.transmat_ = TRANSMAT_INIT.copy()
            model.fit(np.concatenate(seqs), lengths=[len(s) for s in seqs])
            self.models[label] = model
        return self

    def state(self) -> dict[str, Any]:
        """Each class model as its constructor parameters and fitted arrays (for a model folder)."""
        return {label: estimator_state(model, HMM_FITTED) for label, model in self.models.items()}

    def restore(self, state: Mapping[str, Any]) -> ClassHMMs:
        """The models of :meth:`state` back."""
        self.models = {label: rebuild_estimator(GaussianHMM, s, f"HMM of {label}") for label, s in state.items()}
        return self

    def per_step_log_likelihood(self, sequence: np.ndarray, classes: Sequence[str]) -> np.ndarray:
        """Log-likelihood of ``sequence`` under each class's model divided by its length (``-inf``: no model)."""
        return np.array(
            [self.models[c].score(sequence) / len(sequence) if c in self.models else -np.inf for c in classes]
        )


class IPCAHMM(Method):
    """IPCA features of the sampled frames, one two-state HMM per class, averaged with the auditory stage.

    The paper's HMM baseline (IPCA-HMM). See the module documentation for every choice the paper
    leaves open.
    """

    name = "ipca-hmm"

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")

        image_size: int = Field(32, ge=16, description="side of the RGB image the IPCA sees, pixels")
        n_components: int = Field(16, ge=1, description="IPCA components (reduced if fewer training frames)")
        ipca_batch: int = Field(256, ge=1, description="frames per IncrementalPCA batch")
        sample_hz: float | None = Field(
            None, gt=0, description="frame sampling rate of the HMM sequences; None = the run's (paper 0.125 Hz)"
        )
        covariance_type: Literal["diag", "spherical", "full", "tied"] = Field(
            "diag", description="HMM emission covariance"
        )
        n_iter: int = Field(50, ge=1, description="Baum-Welch iterations per class model")
        temperature: float = Field(1.0, gt=0, description="softmax temperature on per-frame log-likelihoods")
        audio_weight: float = Field(
            0.5, ge=0, le=1, description="weight of the auditory stage in the average (0 = HMMs only)"
        )
        audio_params: dict[str, Any] = Field(
            default_factory=dict, description="extra parameters of the clue-ai auditory stage, e.g. epochs"
        )

    def __init__(self, params: BaseModel | Mapping[str, Any] | None = None, **overrides: Any):
        super().__init__(params, **overrides)
        self._ipca: IncrementalPCA | None = None
        self._hmms: ClassHMMs | None = None
        self._audio: Method | None = None

    @property
    def modalities(self) -> tuple[str, ...]:
        return ("frames", "audio") if self.params.audio_weight > 0 else ("frames",)

    def resolved_weights(self, features: Any) -> dict[str, Any]:
        """The auditory stage's (none today: it uses no pretrained backbone)."""
        if self.params.audio_weight == 0:
            return {}
        audio = make_method(AUDIO_METHOD, {"modalities": ["audio"], **self.params.audio_params})
        return audio.resolved_weights(features)

    @classmethod
    def search_space(cls, trial: Any) -> dict[str, Any]:
        return {
            "n_components": trial.suggest_int("n_components", 4, 64, log=True),
            "temperature": trial.suggest_float("temperature", 0.1, 10.0, log=True),
            "audio_weight": trial.suggest_float("audio_weight", 0.0, 1.0),
        }

    def _preprocess(self, ctx: MethodContext) -> PreprocessConfig:
        update: dict[str, Any] = {"image_size": self.params.image_size}
        if self.params.sample_hz is not None:
            update["sample_hz"] = self.params.sample_hz
        return ctx.preprocess.model_copy(update=update)

    def _pixels(self, episodes: Sequence[Episode], ctx: MethodContext) -> list[np.ndarray]:
        """Each episode's sampled frames as ``[T, image_size² · 3]`` float32 rows in 0..1."""
        config = self._preprocess(ctx)
        out = []
        with ctx.progress(f"{self.name}: reading frames", len(episodes)) as advance:
            for episode in episodes:
                _, images = visual_frames(episode, config)
                out.append(images.reshape(len(images), -1).astype(np.float32) / 255.0)
                advance()
        return out

    def _fit(self, train: list[Episode], ctx: MethodContext) -> None:
        if self.params.audio_weight > 0 and AUDIO_METHOD not in available_methods():
            raise ConfigError(
                f"{self.name}: the auditory stage is the {AUDIO_METHOD!r} method's audio stream, which is not "
                f"registered (registered: {', '.join(available_methods()) or 'none'}); install it or set audio_weight=0"
            )
        self._audio = None  # built first, so bad audio_params fail before any work
        if self.params.audio_weight > 0:
            self._audio = make_method(AUDIO_METHOD, {"modalities": ["audio"], **self.params.audio_params})
        pixels = self._pixels(train, ctx)
        frames = np.concatenate(pixels)
        n_components = min(self.params.n_components, len(frames), frames.shape[1])
        if n_components < self.params.n_components:
            ctx.logger.warning(
                "%s: %d training frames allow only %d of %d IPCA components",
                self.name,
                len(frames),
                n_components,
                self.params.n_components,
            )
        batch = max(self.params.ipca_batch, n_components)
        self._ipca = IncrementalPCA(n_components=n_components, whiten=True, batch_size=batch).fit(frames)
        ctx.logger.info(
            "%s: IPCA keeps %.1f%% of the pixel variance with %d components",
            self.name,
            100 * self._ipca.explained_variance_ratio_.sum(),
            n_components,
        )
        by_class: dict[str, list[np.ndarray]] = {c: [] for c in ctx.classes}
        for episode, rows in zip(train, pixels, strict=True):
            by_class[episode.label].append(self._ipca.transform(rows))
        self._hmms = ClassHMMs(self.params.covariance_type, self.params.n_iter, ctx.seed).fit(by_class)
        if self._audio is not None:
            self._audio.fit(train, dataclasses.replace(ctx, report=None))

    def _state(self) -> dict[str, Any]:
        """The IPCA and the HMMs by their arrays, and the auditory stage's own state."""
        fitted = [k for k in vars(self._ipca) if k.endswith("_") and not k.startswith("_")]
        return {
            "ipca": estimator_state(self._ipca, fitted),
            "hmms": self._hmms.state(),
            "audio": self._audio._state() if self._audio is not None else None,
        }

    def _from_state(self, state: dict[str, Any]) -> None:
        self._ipca = rebuild_estimator(IncrementalPCA, state["ipca"], f"{self.name} IPCA")
        self._hmms = ClassHMMs(self.params.covariance_type, self.params.n_iter).restore(state["hmms"])
        self._audio = None
        if state["audio"] is not None:
            self._audio = make_method(AUDIO_METHOD, {"modalities": ["audio"], **self.params.audio_params})
            self._audio.classes_, self._audio.preprocess_ = list(self.classes_), self.preprocess_
            self._audio._from_state(state["audio"])

    def _predict_proba(self, episodes: list[Episode], ctx: MethodContext) -> np.ndarray:
        pixels = self._pixels(episodes, ctx)
        scores = np.stack(
            [self._hmms.per_step_log_likelihood(self._ipca.transform(rows), ctx.classes) for rows in pixels]
        )
        visual = softmax(scores, self.params.temperature)
        audio = self._audio.predict_proba(episodes, dataclasses.replace(ctx, report=None)) if self._audio else None
        return combine(visual, audio, self.params.audio_weight)
