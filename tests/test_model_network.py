"""The CLUE-AI network's shapes, attention and masking (no backbone involved)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from clue_ai.cluenet.network import ClueAINet, Recurrent, frame_attention
from clue_ai.cluenet.training import ModelInputs, class_weights
from clue_ai.preprocess import PreprocessConfig

PAPER = PreprocessConfig()
DIMS = {"frames": 25088, "audio": (PAPER.n_mfcc, PAPER.mfcc_frames), "proprio": PAPER.proprio_steps}


def _inputs(n: int, lengths: list[int], dims=DIMS) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(0)
    data = ModelInputs(
        frames=[rng.random((t, dims["frames"]), dtype=np.float32) for t in lengths] if "frames" in dims else None,
        audio=rng.normal(size=(n, *dims["audio"])).astype(np.float32) if "audio" in dims else None,
        proprio=rng.random((n, 2, dims["proprio"]), dtype=np.float32) if "proprio" in dims else None,
    )
    return data.batch(list(range(n)), "cpu")


@pytest.mark.parametrize(
    ("modalities", "attention", "hidden", "widths", "fused"),
    [
        (("frames", "audio", "proprio"), True, 512, {"frames": 1024, "audio": 64, "proprio": 64}, 1152),
        (("frames", "audio", "proprio"), False, 512, {"frames": 512, "audio": 64, "proprio": 64}, 640),
        (("frames",), True, 512, {"frames": 1024}, 1024),
        (("audio", "proprio"), True, 512, {"audio": 64, "proprio": 64}, 128),
        (("frames", "proprio"), True, 128, {"frames": 256, "proprio": 64}, 320),
    ],
)
def test_stage_and_fusion_widths(modalities, attention, hidden, widths, fused):
    dims = {m: DIMS[m] for m in modalities}
    net = ClueAINet(dims, n_classes=7, hidden=hidden, attention=attention).eval()
    inputs = _inputs(2, [3, 2], dims)
    parts, weights = net.represent(**inputs)
    assert {m: p.shape[1] for m, p in parts.items()} == widths
    assert net.fused_dim == fused
    logits, _ = net(**inputs)
    assert logits.shape == (2, 7)
    assert (weights is not None) == ("frames" in modalities and attention)


def test_attention_sums_to_one_over_real_frames_and_ignores_padding():
    net = ClueAINet({"frames": 64}, n_classes=3, hidden=16).eval()
    rng = np.random.default_rng(1)
    seqs = [rng.random((t, 64), dtype=np.float32) for t in (4, 1, 6)]
    batch = ModelInputs(frames=seqs).batch([0, 1, 2], "cpu")
    with torch.no_grad():
        logits, weights = net(**batch)
        for k, seq in enumerate(seqs):  # the same episode alone, without padding, gives the same answer
            alone, alone_weights = net(**ModelInputs(frames=[seq]).batch([0], "cpu"))
            torch.testing.assert_close(alone[0], logits[k], rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(alone_weights[0], weights[k, : len(seq)], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(weights.sum(dim=1), torch.ones(3))
    assert weights[1, 1:].abs().sum() == 0 and weights[0, 4:].abs().sum() == 0
    assert (weights[2] > 0).all()


def test_frame_attention_is_scaled_dot_product_softmax_averaged_over_queries():
    hidden = torch.randn(1, 3, 8)
    weights = frame_attention(hidden, torch.tensor([3]))
    rows = torch.softmax(hidden[0] @ hidden[0].T / np.sqrt(8), dim=-1)
    torch.testing.assert_close(weights[0], rows.mean(dim=0))


@pytest.mark.parametrize("kernels", ["square", "rectangular"])
@pytest.mark.parametrize("recurrent", ["lstm", "rnn"])
def test_variants_run_on_the_papers_input_sizes(kernels, recurrent):
    dims = {"frames": 512, "audio": DIMS["audio"], "proprio": DIMS["proprio"]}
    net = ClueAINet(dims, n_classes=7, recurrent=recurrent, audio_kernels=kernels)
    kernel_shapes = [m.kernel_size for m in net.auditory.conv if isinstance(m, torch.nn.Conv2d)]
    assert kernel_shapes == ([(3, 3)] * 4 if kernels == "square" else [(16, 4), (16, 5), (16, 4), (16, 5)])
    assert net.visual.recurrent.cell == recurrent
    logits, _ = net(**_inputs(2, [5, 3], dims))
    logits.sum().backward()
    assert logits.shape == (2, 7)


@pytest.mark.parametrize(("cell", "reference"), [("lstm", torch.nn.LSTM), ("rnn", torch.nn.RNN)])
def test_recurrent_equals_torch_on_packed_sequences(cell, reference):
    torch.manual_seed(0)
    ours, theirs = Recurrent(10, 6, cell), reference(10, 6, batch_first=True)
    with torch.no_grad():
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            getattr(theirs, f"{name}_l0").copy_(getattr(ours, name))
    x, lengths = torch.randn(3, 5, 10), torch.tensor([5, 2, 3])
    outputs, last = ours(x, lengths)
    packed, state = theirs(pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False))
    expected, _ = pad_packed_sequence(packed, batch_first=True, total_length=5)
    torch.testing.assert_close(outputs, expected)
    torch.testing.assert_close(last, (state[0] if cell == "lstm" else state)[-1])


def test_class_weights_value_rare_classes_more():
    weights = class_weights(np.array([0, 0, 0, 1, 2, 2]), 4)
    np.testing.assert_allclose(weights.numpy(), [6 / (4 * 3), 6 / 4, 6 / (4 * 2), 0.0])


def test_frame_dropout_is_inverted_dropout():
    """Kept entries are scaled by 1/(1-p), about 1-p of them are kept, and evaluation passes inputs through."""
    from clue_ai.cluenet.network import FrameDropout

    torch.manual_seed(0)
    drop, x = FrameDropout(0.4), torch.ones(200, 500)
    out = drop.train()(x)
    assert out.unique().tolist() == pytest.approx([0.0, 1 / 0.6])
    assert (out > 0).float().mean().item() == pytest.approx(0.6, abs=0.01)
    assert torch.equal(drop.eval()(x), x) and torch.equal(FrameDropout(0.0).train()(x), x)


def test_first_frame_reference_sees_only_the_change_within_an_episode():
    """With frame_reference="first", adding a constant to every frame of an episode (another table, other
    light) changes nothing, the standardisation statistics are taken of the changes, and the first step is 0;
    the paper's "none" sees the shift."""
    from clue_ai.cluenet.training import standardise

    rng = np.random.default_rng(1)
    seqs = [rng.random((t, 32), dtype=np.float32) for t in (4, 3)]
    shifted = [s + rng.random(32, dtype=np.float32) for s in seqs]
    outputs = {}
    for reference in ("first", "none"):
        torch.manual_seed(0)
        net = ClueAINet({"frames": 32}, n_classes=3, hidden=8, frame_reference=reference).eval()
        standardise(net, ModelInputs(frames=seqs))
        changes = np.concatenate([s - s[:1] if reference == "first" else s for s in seqs])
        torch.testing.assert_close(net.visual.mean, torch.from_numpy(changes.mean(axis=0)))
        with torch.no_grad():
            outputs[reference] = [net(**ModelInputs(frames=x).batch([0, 1], "cpu"))[0] for x in (seqs, shifted)]
    torch.testing.assert_close(*outputs["first"])
    assert not torch.allclose(*outputs["none"])
    with pytest.raises(ValueError, match="frame reference"):
        ClueAINet({"frames": 32}, n_classes=3, frame_reference="mean")


def test_stream_dropout_zeroes_whole_streams_in_training_only_and_never_all():
    from clue_ai.cluenet.network import StreamDropout

    drop = StreamDropout(0.6).train()
    parts = [torch.ones(2000, 3), torch.ones(2000, 5)]
    torch.manual_seed(0)
    out = drop(parts)
    kept = torch.stack([o.amax(dim=1) for o in out], dim=1)  # [B, streams], 1 = kept
    assert all(((o == 0) | (o == 1)).all() and (o.amin(dim=1) == o.amax(dim=1)).all() for o in out)
    assert (kept.sum(dim=1) >= 1).all()  # no episode loses every stream
    assert 0.2 < 1 - kept[:, 0].mean() < 0.28  # dropped 0.6 of the time, less the 0.36 with both dropped (restored)
    assert all(o is p for o, p in zip(drop.eval()(parts), parts, strict=True))
    assert StreamDropout(0.6).train()(parts[:1])[0] is parts[0]  # one stream: nothing to drop
    with pytest.raises(ValueError, match="stream dropout"):
        StreamDropout(1.0)
