"""Batched multi-seed training: M copies of :class:`ClueAINet` trained as one stacked computation.

**Why.** At the benchmark's sizes a training step of one CLUE-AI network is small (batch 4, a few
frames) and much of its time is per-step overhead: Python, one kernel launch per layer and time
step, one optimiser call. Fitting M seeds (or M folds) one after another pays that M times;
:func:`train_stacked` pays it once for M models whose parameters carry a leading model dimension.

**What is stacked.** The recurrence (:class:`~clue_ai.cluenet.network.Recurrent`: the input
projection over ``[M, B·T, D]``, ``h W_hh^T`` per time step, the gates elementwise on
``[M, B, ·]``), the frame attention and its dense layer, the audio and gripper stages' dense
layers, the fusion head, the loss and one fused Adam over every parameter (Adam is elementwise, so
one optimiser equals M; hence one learning rate for all). The dense layers run through
:class:`_StackedLinear`: ``bmm`` for small weights, but M ``addmm``/``mm`` for the input
projection's large weight, where this CPU's ``bmm`` measured 2–3× slower than ``mm`` (its class
docstring has the numbers).

**What is not.** The audio and gripper *convolutions* run per model, on each model's own real rows,
with each net's own conv parameters (trained in place): a grouped convolution (``groups=M``)
measured 0.7–0.86× the speed of M separate ones on the development CPU. With
``projection="bf16"`` the input projection also runs per model, as ``Recurrent`` runs it
(``F.linear`` on the real frames under bf16 autocast), so that its bf16 rounding is the single
fit's (a bf16 ``baddbmm`` may round the product and the bias differently, a bf16 ulp rather than
fp32 rounding; not measured). Its weight is then used as M slices of the stacked tensor, whose
backward costs M full-size zero fills: not timed at large ``D``. Dropout masks are drawn per model
(below), as cheap as in the single fit.

**Equivalence contract.** Each net ends as :func:`~clue_ai.cluenet.training.train` leaves it when
fitted alone (inside :func:`~clue_ai.cluenet.training.seeded`, after building and standardising
it), to float tolerance:

* shuffling: each model its own ``torch.Generator().manual_seed(config.seed)`` and one
  ``randperm`` per epoch; every step every model takes its next mini-batch. A last batch smaller
  than another model's is padded with dummy rows (length-1 zero frames, zero audio and gripper
  inputs) whose loss weight is 0, so they add exactly zero gradient; frames are padded to the
  longest sequence over all models (padding never enters the recurrence or the attention);
* dropout: the masks are those the single fit draws from torch's global CPU RNG. Per step and
  model the RNG is set to that model's state (``rng_states[m]``, then carried on), and the masks
  are drawn with the single fit's shapes and calls in its order — ``FrameDropout``'s
  ``rand [B_m, T_m, D]`` (``T_m`` that model's batch maximum), the gripper stage's ``nn.Dropout``
  (on the CPU ``empty [B_m, 64].bernoulli_(1 - p)`` then ``/ (1 - p)``, ATen's ``_dropout_impl``),
  ``StreamDropout``'s ``rand [B_m, streams]``, the head's ``nn.Dropout`` on ``[B_m, fusion_hidden]``
  — each only where the single fit's module draws (p > 0; stream dropout with two or more
  streams). The caller's RNG state is restored at the end;
* loss: per model the class-weighted cross-entropy of ``train`` (weighted mean over its real
  rows); the objective is their sum, so each model's gradients are its own loss's.

"Float tolerance": the stacked GEMMs block and sum differently from the single fit's, so values
agree to rounding (one step's gradients within rtol 1e-5/atol 1e-7), and over long training
rounding can grow (Adam divides by ``sqrt(v)``, which turns the rounding of a gradient that nearly
cancels into a sizeable fraction of a step), so the benchmark compares decisions. Measured on the
test's small problem (25–28 episodes, hidden 16, batch 4): at lr 1e-3 parameters agree within
2e-7 after 3 epochs and 7e-7 after 30, probabilities within 1.1e-6; at lr 3e-3 one parameter in
24 576 is 3e-5 off after 3 epochs, 1.4e-4 after 30, probabilities within 3.3e-5, and every
held-out argmax is the same (tests/test_stacked_training.py).

Only the CPU is supported: on CUDA the single fit draws its masks from the CUDA generator
(and ``nn.Dropout`` takes the fused kernel), which ``rng_states`` do not describe.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from sklearn.metrics import f1_score
from torch import nn

from clue_ai.cluenet.network import PROPRIO_WIDTH, ClueAINet, frame_attention
from clue_ai.cluenet.training import ModelInputs, TrainConfig, class_weights, deterministic

# parameters stacked [M, ...]; every other parameter (the convolutions) stays per model
STACKED = (
    "visual.recurrent.weight_ih",
    "visual.recurrent.weight_hh",
    "visual.recurrent.bias_ih",
    "visual.recurrent.bias_hh",
    "visual.attention.0.weight",
    "visual.attention.0.bias",
    "auditory.dense.0.weight",
    "auditory.dense.0.bias",
    "proprio.dense.0.weight",
    "proprio.dense.0.bias",
    "head.0.weight",
    "head.0.bias",
    "head.3.weight",
    "head.3.bias",
)
PER_MODEL = ("auditory.conv.", "proprio.conv.")


def _architecture(net: ClueAINet, inputs: ModelInputs) -> dict[str, object]:
    """What must agree between stacked nets, by name (the first difference is the refusal's reason)."""
    visual, auditory, proprio = net.visual, net.auditory, net.proprio
    return {
        "modalities": tuple(m for m, s in (("frames", visual), ("audio", auditory), ("proprio", proprio)) if s),
        "input modalities": tuple(m for m in ("frames", "audio", "proprio") if getattr(inputs, m) is not None),
        "frame dims": None if visual is None else visual.recurrent.weight_ih.shape[1],
        "hidden": None if visual is None else visual.recurrent.hidden_size,
        "recurrent": None if visual is None else visual.recurrent.cell,
        "attention": None if visual is None else visual.attention is not None,
        "projection": None if visual is None else visual.recurrent.projection,
        "frame_reference": None if visual is None else visual.reference,
        "frame dropout": None if visual is None else visual.dropout.p,
        "audio dims": None if inputs.audio is None else tuple(inputs.audio.shape[1:]),
        "audio_kernels": None if auditory is None else tuple(c.kernel_size for c in auditory.conv if _is_conv(c)),
        "proprio dims": None if inputs.proprio is None else tuple(inputs.proprio.shape[1:]),
        "proprio dropout": None if proprio is None else proprio.dense[2].p,
        "stream_dropout": net.stream_dropout.p,
        "fusion_hidden": net.head[0].out_features,
        "dropout": net.head[2].p,
        "classes": net.head[-1].out_features,
        "parameter shapes": tuple((k, tuple(v.shape)) for k, v in net.state_dict().items()),
    }


def _is_conv(module: nn.Module) -> bool:
    return isinstance(module, (nn.Conv1d, nn.Conv2d))


def can_stack(nets: Sequence[ClueAINet], inputs: Sequence[ModelInputs], configs: Sequence[TrainConfig]) -> str | None:
    """None when ``nets`` can be trained together by :func:`train_stacked`, else a one-line reason."""
    if not nets:
        return "no nets to train"
    if not len(nets) == len(inputs) == len(configs):
        return f"{len(nets)} nets, {len(inputs)} inputs and {len(configs)} configs differ in number"
    first = _architecture(nets[0], inputs[0])
    for m in range(1, len(nets)):
        other = _architecture(nets[m], inputs[m])
        for key, value in first.items():
            if other[key] != value:
                shown = "differ" if key == "parameter shapes" else f"{value} vs {other[key]}"
                return f"different {key}: net 0 and net {m}: {shown}"
    for key in ("epochs", "lr", "batch_size", "device"):
        values = [getattr(c, key) for c in configs]
        if len(set(values)) > 1:
            return f"different {key}: {values}"
    if torch.device(configs[0].device).type != "cpu":
        return f"device {configs[0].device}: stacked training replicates the CPU RNG's dropout masks, CPU only"
    batches = [math.ceil(len(i) / configs[0].batch_size) for i in inputs]
    if len(set(batches)) > 1:
        return f"different number of mini-batches per epoch: {batches}"
    return None


LOOP_NUMEL = 1 << 20
"""A stacked weight of at least this many elements per model runs as M ``addmm``/``mm``, not ``bmm``."""


class _StackedLinear(torch.autograd.Function):
    """``x W_m^T + b_m`` for every model m, its weight gradient computed in the weight's own layout.

    Autograd's ``bmm`` backward computes the gradient of ``W^T`` (``x^T g``, ``[M, in, out]``) and
    transposes it, a transposing copy into the parameter's layout each step. And on this CPU (one
    thread) ``bmm`` is the slower kernel for large weights: at the LSTM's input projection
    (24 rows, 1280 → 1024, M = 10) ``bmm(g^T, x)`` took 26 ms against 8 ms for ten ``mm`` (forward
    12.8 ms against 10.7 ms), while for small weights (≤ 3072 × 64) ``bmm`` was 10–20 % faster and at
    the classifier (256 → 7) 10× faster. So weights of :data:`LOOP_NUMEL` elements or more loop.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        ctx.bias_rows = bias.dim() == 3
        ctx.loop = weight[0].numel() >= LOOP_NUMEL
        bias = bias if ctx.bias_rows else bias[:, None, :]
        if not ctx.loop:
            return torch.baddbmm(bias, x, weight.mT)
        out = x.new_empty(x.shape[0], x.shape[1], weight.shape[1])
        for m in range(x.shape[0]):
            torch.addmm(bias[m], x[m], weight[m].T, out=out[m])
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor]:
        x, weight = ctx.saved_tensors
        if ctx.loop:
            grad_weight = torch.empty_like(weight)
            for m in range(x.shape[0]):
                torch.mm(grad[m].T, x[m], out=grad_weight[m])
        else:
            grad_weight = torch.bmm(grad.mT, x)
        grad_x = torch.bmm(grad, weight) if ctx.needs_input_grad[0] else None
        return grad_x, grad_weight, grad if ctx.bias_rows else grad.sum(dim=1)


def _linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``x`` ``[M, B, in]`` through M dense layers (``weight`` ``[M, out, in]``, ``bias`` ``[M, out]`` or
    ``[M, B, out]``)."""
    return _StackedLinear.apply(x, weight, bias)


def _pad_rows(values: list[torch.Tensor], rows: int) -> torch.Tensor:
    """Per-model ``[B_m, ...]`` → ``[M, rows, ...]``, zero rows appended."""
    padded = [v if len(v) == rows else torch.cat([v, v.new_zeros(rows - len(v), *v.shape[1:])]) for v in values]
    return torch.stack(padded)


class _Masks:
    """One step's dropout masks of every model, drawn as the single fits draw them (module docstring)."""

    def __init__(self, net: ClueAINet, n_streams: int):
        self.frame_p = net.visual.dropout.p if net.visual is not None else 0.0
        self.proprio_p = net.proprio.dense[2].p if net.proprio is not None else 0.0
        self.stream_p = net.stream_dropout.p if n_streams >= 2 else 0.0
        self.head_p = net.head[2].p
        self.n_streams = n_streams
        self.fusion_hidden = net.head[0].out_features

    def draw(self, states: list[torch.Tensor], sizes: list[int], steps: list[int], dim: int | None) -> dict:
        frame, proprio, stream, head = [], [], [], []
        for m, (size, length) in enumerate(zip(sizes, steps, strict=True)):
            torch.set_rng_state(states[m])
            if self.frame_p > 0 and dim is not None:  # FrameDropout: rand_like(x) >= p
                frame.append(
                    (torch.rand(size, length, dim) >= self.frame_p).to(torch.float32).mul_(1 / (1 - self.frame_p))
                )
            if self.proprio_p > 0:  # F.dropout on the CPU: empty_like(x).bernoulli_(1 - p).div_(1 - p)
                proprio.append(torch.empty(size, PROPRIO_WIDTH).bernoulli_(1 - self.proprio_p).div_(1 - self.proprio_p))
            if self.stream_p > 0:  # StreamDropout
                keep = torch.rand(size, self.n_streams) >= self.stream_p
                keep[~keep.any(dim=1)] = True
                stream.append(keep.to(torch.float32))
            if self.head_p > 0:
                head.append(torch.empty(size, self.fusion_hidden).bernoulli_(1 - self.head_p).div_(1 - self.head_p))
            states[m] = torch.get_rng_state()
        rows = max(sizes)
        masks = {}
        if frame:
            out = torch.zeros(len(sizes), rows, max(steps), dim)
            for m, mask in enumerate(frame):
                out[m, : mask.shape[0], : mask.shape[1]] = mask
            masks["frame"] = out
        for key, values in (("proprio", proprio), ("stream", stream), ("head", head)):
            if values:
                masks[key] = _pad_rows(values, rows)
        return masks


class _Stack:
    """The stacked parameters of M nets and the stacked forward pass."""

    def __init__(self, nets: Sequence[ClueAINet], device: torch.device):
        self.nets = list(nets)
        net = nets[0]
        names = [n for n, _ in net.named_parameters()]
        self.names = [n for n in STACKED if n in names]
        loose = [n for n in names if n not in self.names and not n.startswith(PER_MODEL)]
        if loose:
            raise ValueError(f"stacked training does not know the parameters {loose}")
        self.params = {
            n: nn.Parameter(torch.stack([x.get_parameter(n).detach() for x in nets]).to(device).clone())
            for n in self.names
        }
        self.per_model = [p for x in nets for n, p in x.named_parameters() if n.startswith(PER_MODEL)]
        if net.visual is not None:
            self.frame_mean = torch.stack([x.visual.mean for x in nets]).to(device)[:, None, None, :]
            self.frame_std = torch.stack([x.visual.std for x in nets]).to(device)[:, None, None, :]

    def parameters(self) -> list[torch.Tensor]:
        return [*self.params.values(), *self.per_model]

    def write_back(self) -> None:
        with torch.no_grad():
            for m, net in enumerate(self.nets):
                for n in self.names:
                    net.get_parameter(n).copy_(self.params[n][m])
                for (
                    p
                ) in net.parameters():  # the stacked gradients are not copied back; the convolutions' are cleared too
                    p.grad = None

    def _recurrent(self, x: torch.Tensor, lengths: torch.Tensor, sizes: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` ``[M, B, T, D]`` → outputs ``[M, B, T, hidden]`` (0 at padding), last states ``[M, B, hidden]``."""
        p, rec = self.params, self.nets[0].visual.recurrent
        models, rows, steps, dim = x.shape
        real = torch.arange(steps, device=x.device) < lengths[..., None]  # [M, B, T]
        bias = p["visual.recurrent.bias_ih"] + p["visual.recurrent.bias_hh"]
        if rec.projection == "bf16":  # as Recurrent: F.linear on the real frames under bf16 autocast, per model
            projected = []
            for m, size in enumerate(sizes):
                mask = real[m, :size]
                with torch.autocast(x.device.type, dtype=torch.bfloat16):
                    values = nn.functional.linear(x[m, :size][mask], p["visual.recurrent.weight_ih"][m], bias[m])
                out = x.new_zeros(rows, steps, bias.shape[1])
                out[:size][mask] = values.to(out.dtype)
                projected.append(out)
            projected = torch.stack(projected)
        else:
            flat = _linear(x.reshape(models, rows * steps, dim), p["visual.recurrent.weight_ih"], bias)
            projected = flat.reshape(models, rows, steps, -1)
        projected = projected.transpose(1, 2).unbind(1)  # per step [M, B, G]; unbind's backward stacks once
        weight_hh = p["visual.recurrent.weight_hh"]
        h = x.new_zeros(models, rows, rec.hidden_size)
        c = x.new_zeros(models, rows, rec.hidden_size)
        outputs = []
        for t in range(steps):
            gates = _linear(h, weight_hh, projected[t])
            now = real[:, :, t, None]
            if rec.cell == "lstm":
                i, f, g, o = gates.chunk(4, dim=2)
                c_new = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
                h_new = torch.sigmoid(o) * torch.tanh(c_new)
                c = torch.where(now, c_new, c)
            else:
                h_new = torch.tanh(gates)
            h = torch.where(now, h_new, h)
            outputs.append(h_new * now)
        return torch.stack(outputs, dim=2), h

    def forward(self, batch: dict[str, torch.Tensor], masks: dict, sizes: list[int]) -> torch.Tensor:
        """Logits ``[M, B, K]`` of the padded stacked batch."""
        net, p = self.nets[0], self.params
        rows = max(sizes)
        parts = []
        if net.visual is not None:
            frames, lengths = batch["frames"], batch["lengths"]
            x = net.visual.referenced(frames.flatten(0, 1)).view_as(frames)
            x = (x - self.frame_mean) / self.frame_std
            if "frame" in masks:
                x = x * masks["frame"]
            hidden, last = self._recurrent(x, lengths, sizes)
            if net.visual.attention is None:
                parts.append(last)
            else:
                models, _, steps, width = hidden.shape
                weights = frame_attention(hidden.reshape(-1, steps, width), lengths.reshape(-1)).view(
                    models, rows, steps
                )
                context = torch.einsum("mbt,mbth->mbh", weights, hidden)
                attended = torch.tanh(_linear(context, p["visual.attention.0.weight"], p["visual.attention.0.bias"]))
                parts.append(torch.cat([attended, last], dim=2))
        if net.auditory is not None:
            convolved = []
            for m, size in enumerate(sizes):
                stage = self.nets[m].auditory
                mfcc = batch["audio"][m][:size]
                normalised = (mfcc - stage.mean[None, :, None]) / stage.std[None, :, None]
                convolved.append(stage.conv(normalised.transpose(1, 2)[:, None]))
            audio = _linear(_pad_rows(convolved, rows), p["auditory.dense.0.weight"], p["auditory.dense.0.bias"])
            parts.append(torch.relu(audio))
        if net.proprio is not None:
            convolved = []
            for m, size in enumerate(sizes):
                stage = self.nets[m].proprio
                signals = batch["proprio"][m][:size]
                convolved.append(stage.conv((signals - stage.mean[None, :, None]) / stage.std[None, :, None]))
            gripper = torch.relu(
                _linear(_pad_rows(convolved, rows), p["proprio.dense.0.weight"], p["proprio.dense.0.bias"])
            )
            parts.append(gripper * masks["proprio"] if "proprio" in masks else gripper)
        if "stream" in masks:
            keep = masks["stream"]
            parts = [part * keep[:, :, i : i + 1] for i, part in enumerate(parts)]
        fused = torch.relu(_linear(torch.cat(parts, dim=2), p["head.0.weight"], p["head.0.bias"]))
        if "head" in masks:
            fused = fused * masks["head"]
        return _linear(fused, p["head.3.weight"], p["head.3.bias"])


def _batch(inputs: Sequence[ModelInputs], batches: list[list[int]], device: torch.device) -> dict[str, torch.Tensor]:
    """Every model's mini-batch, stacked: ``frames`` ``[M, B, T, D]`` zero-padded (dummy rows length 1)."""
    rows = max(len(b) for b in batches)
    out: dict[str, torch.Tensor] = {}
    if inputs[0].frames is not None:
        steps = max(len(x.frames[i]) for x, b in zip(inputs, batches, strict=True) for i in b)
        padded = np.zeros((len(inputs), rows, steps, inputs[0].frames[0].shape[1]), dtype=np.float32)
        lengths = np.ones((len(inputs), rows), dtype=np.int64)
        for m, (x, batch) in enumerate(zip(inputs, batches, strict=True)):
            for k, i in enumerate(batch):
                padded[m, k, : len(x.frames[i])] = x.frames[i]
                lengths[m, k] = len(x.frames[i])
        out["frames"] = torch.from_numpy(padded).to(device)
        out["lengths"] = torch.from_numpy(lengths).to(device)
    for key in ("audio", "proprio"):
        if getattr(inputs[0], key) is not None:
            # per model, the real rows only (the convolutions run per model)
            out[key] = [torch.from_numpy(getattr(x, key)[b]).to(device) for x, b in zip(inputs, batches, strict=True)]
    return out


def train_stacked(
    nets: Sequence[ClueAINet],
    inputs: Sequence[ModelInputs],
    targets: Sequence[np.ndarray],
    configs: Sequence[TrainConfig],
    rng_states: Sequence[torch.Tensor],
    on_epoch: Callable[[int, int, float, float], None] | None = None,
) -> list[list[float]]:
    """Train every net in place as one stacked computation; returns each net's per-epoch mean losses.

    ``rng_states[m]``: torch's CPU RNG state (``torch.get_rng_state()``) at the moment net m's single
    fit would start training (i.e. inside ``seeded(seed)``, after building and standardising the
    net). ``on_epoch(model, epoch, loss, train_f1)`` is called after each epoch for each model.
    """
    reason = can_stack(nets, inputs, configs)
    if reason is not None:
        raise ValueError(f"cannot train these nets stacked: {reason}")
    if not len(rng_states) == len(targets) == len(nets):
        raise ValueError(f"{len(nets)} nets, {len(targets)} targets and {len(rng_states)} RNG states differ in number")
    config = configs[0]
    device = torch.device(config.device)
    models = len(nets)
    n_classes = nets[0].head[-1].out_features
    net = nets[0]
    n_streams = sum(s is not None for s in (net.visual, net.auditory, net.proprio))
    weights = torch.stack([class_weights(t, n_classes) for t in targets]).to(device)  # [M, K]
    target_tensors = [torch.from_numpy(t.astype(np.int64)) for t in targets]
    shufflers = [torch.Generator().manual_seed(c.seed) for c in configs]
    caller_state = torch.get_rng_state()
    states = [s.clone() for s in rng_states]
    losses: list[list[float]] = [[] for _ in nets]
    dim = int(net.visual.recurrent.weight_ih.shape[1]) if net.visual is not None else None
    draw = _Masks(net, n_streams)
    n_batches = math.ceil(len(targets[0]) / config.batch_size)
    try:
        with deterministic():
            stack = _Stack(nets, device)
            optimiser = torch.optim.Adam(stack.parameters(), lr=config.lr, fused=True)
            for epoch in range(config.epochs):
                for x in nets:
                    x.train()
                orders = [torch.randperm(len(t), generator=g).tolist() for t, g in zip(targets, shufflers, strict=True)]
                totals = [0.0] * models
                predicted = [np.empty(len(t), dtype=np.int64) for t in targets]
                for step in range(n_batches):
                    batches = [o[step * config.batch_size : (step + 1) * config.batch_size] for o in orders]
                    sizes = [len(b) for b in batches]
                    rows = max(sizes)
                    batch = _batch(inputs, batches, device)
                    # T_m: each model's own longest sequence, the frame mask's shape in its single fit
                    steps = [int(batch["lengths"][m, :s].max()) for m, s in enumerate(sizes)] if dim else [0] * models
                    masks = draw.draw(states, sizes, steps, dim)
                    logits = stack.forward(batch, masks, sizes)  # [M, B, K]
                    y = _pad_rows([t[b].to(device) for t, b in zip(target_tensors, batches, strict=True)], rows)
                    real = torch.arange(rows, device=device)[None, :] < torch.tensor(sizes, device=device)[:, None]
                    w = torch.gather(weights, 1, y) * real  # [M, B], 0 for dummy rows
                    nll = -torch.log_softmax(logits, dim=2).gather(2, y[..., None])[..., 0]
                    loss = (w * nll).sum(dim=1) / w.sum(dim=1)  # [M]: each model's weighted mean
                    optimiser.zero_grad(set_to_none=True)
                    loss.sum().backward()
                    optimiser.step()
                    values = loss.tolist()
                    labels = logits.detach().argmax(dim=2).cpu().numpy()
                    for m, b in enumerate(batches):
                        totals[m] += values[m] * len(b)
                        predicted[m][b] = labels[m, : len(b)]
                for m, t in enumerate(targets):
                    losses[m].append(totals[m] / len(t))
                    if on_epoch is not None:
                        f1 = float(f1_score(t, predicted[m], average="weighted", zero_division=0))
                        on_epoch(m, epoch, losses[m][-1], f1)
            stack.write_back()
    finally:
        torch.set_rng_state(caller_state)
    return losses
