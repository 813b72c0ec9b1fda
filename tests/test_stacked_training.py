"""Stacked multi-seed training (clue_ai.cluenet.stacked) equals M single fits of clue_ai.cluenet.training.train."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clue_ai.cluenet.network import ClueAINet
from clue_ai.cluenet.stacked import can_stack, train_stacked
from clue_ai.cluenet.training import ModelInputs, TrainConfig, predict, seeded, standardise, train

DIMS = {"frames": 32, "audio": (8, 40), "proprio": 24}
K = 4
NET = {"hidden": 16, "fusion_hidden": 16, "dropout": 0.4, "stream_dropout": 0.3, "frame_reference": "first"}


def _data(n: int, seed: int, dims=DIMS) -> tuple[ModelInputs, np.ndarray]:
    rng = np.random.default_rng(seed)
    targets = np.arange(n) % K
    rng.shuffle(targets)
    shift = targets[:, None].astype(np.float32) * 0.5  # learnable: the class shifts every input
    inputs = ModelInputs(
        frames=[
            rng.normal(size=(int(rng.integers(3, 7)), dims["frames"])).astype(np.float32) + shift[i] * 0.3
            for i in range(n)
        ]
        if "frames" in dims
        else None,
        audio=(rng.normal(size=(n, *dims["audio"])) + shift[:, :, None]).astype(np.float32)
        if "audio" in dims
        else None,
        proprio=(rng.normal(size=(n, 2, dims["proprio"])) + shift[:, :, None]).astype(np.float32)
        if "proprio" in dims
        else None,
    )
    return inputs, targets


def _build(seed: int, inputs: ModelInputs, dims, net_kw) -> tuple[ClueAINet, torch.Tensor]:
    """As method._fit: built and standardised under seeded(seed); the RNG state training starts from."""
    with seeded(seed):
        net = ClueAINet(dims, K, **net_kw)
        standardise(net, inputs)
        return net, torch.get_rng_state()


def _single(seed: int, inputs, targets, config, dims, net_kw) -> tuple[ClueAINet, list[float]]:
    with seeded(seed):
        net = ClueAINet(dims, K, **net_kw)
        standardise(net, inputs)
        losses = train(net, inputs, targets, config)
    return net, losses


def _stacked(seeds, data, configs, dims, net_kw, on_epoch=None):
    built = [_build(s, x, dims, net_kw) for s, (x, _) in zip(seeds, data, strict=True)]
    nets = [n for n, _ in built]
    losses = train_stacked(nets, [x for x, _ in data], [t for _, t in data], configs, [s for _, s in built], on_epoch)
    return nets, losses


def _assert_same(single: ClueAINet, stacked: ClueAINet, held: ModelInputs, rtol=1e-4, atol=1e-5, proba_atol=1e-4):
    assert stacked.training == single.training
    ours, theirs = dict(stacked.named_parameters()), dict(single.named_parameters())
    for name, value in theirs.items():
        torch.testing.assert_close(ours[name], value, rtol=rtol, atol=atol, msg=lambda m, n=name: f"{n}: {m}")
    for name, value in single.state_dict().items():
        if name.endswith(("mean", "std")):
            torch.testing.assert_close(stacked.state_dict()[name], value, rtol=0, atol=0)
    p_single, a_single = predict(single, held, 4, "cpu")
    p_stacked, a_stacked = predict(stacked, held, 4, "cpu")
    assert (p_single.argmax(1) == p_stacked.argmax(1)).all()
    np.testing.assert_allclose(p_stacked, p_single, atol=proba_atol)
    assert (a_single is None) == (a_stacked is None)
    for ours, theirs in zip(a_stacked or [], a_single or [], strict=True):
        np.testing.assert_allclose(ours, theirs, atol=proba_atol)


CASES = {
    "all modalities, lstm, attention": (DIMS, {}),
    "rnn without attention": (DIMS, {"recurrent": "rnn", "attention": False}),
    "audio and gripper only": ({k: DIMS[k] for k in ("audio", "proprio")}, {}),
    "frames only, bf16 projection": ({"frames": 32}, {"projection": "bf16"}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_stacked_models_equal_their_single_fits(case):
    dims, extra = CASES[case]
    net_kw = {**NET, **extra}
    seeds = [3, 11, 42]
    # different training sets: 25, 27 and 28 episodes, 7 mini-batches of 4 each, last batches of 1, 3 and 4
    data = [_data(n, 100 + s, dims) for n, s in zip((25, 27, 28), seeds, strict=True)]
    configs = [TrainConfig(3, 1e-3, 4, s, "cpu") for s in seeds]
    reported = []
    before = torch.get_rng_state()
    nets, losses = _stacked(seeds, data, configs, dims, net_kw, lambda *a: reported.append(a))
    assert torch.equal(torch.get_rng_state(), before)  # the caller's RNG is left as it was
    held, _ = _data(10, 999, dims)
    for m, seed in enumerate(seeds):
        inputs, targets = data[m]
        single, single_losses = _single(seed, inputs, targets, configs[m], dims, net_kw)
        np.testing.assert_allclose(losses[m], single_losses, rtol=1e-5)
        _assert_same(single, nets[m], held)
    assert [(m, e) for m, e, *_ in reported] == [(m, e) for e in range(3) for m in range(3)]
    assert all(0 <= f1 <= 1 for *_, f1 in reported)


def test_a_single_model_stacks_and_a_different_seed_does_not_match():
    """M = 1 works, and the comparison can fail: another seed's fit (init, masks, order) is not equal."""
    data = [_data(26, 7)]
    config = TrainConfig(2, 1e-3, 4, 5, "cpu")
    (net,), (losses,) = _stacked([5], data, [config], DIMS, NET)
    single, single_losses = _single(5, *data[0], config, DIMS, NET)
    np.testing.assert_allclose(losses, single_losses, rtol=1e-5)
    held, _ = _data(10, 999)
    _assert_same(single, net, held)
    other, other_losses = _single(6, *data[0], TrainConfig(2, 1e-3, 4, 6, "cpu"), DIMS, NET)
    with pytest.raises(AssertionError):
        _assert_same(other, net, held)
    assert not np.allclose(other_losses, losses, rtol=1e-5)


def test_masks_are_the_single_fits_masks():
    """Same init and order, masks drawn from another RNG state: the fit differs, so the masks matter and match."""
    data = [_data(26, 7)]
    config = TrainConfig(1, 3e-3, 4, 5, "cpu")
    net, _ = _build(5, data[0][0], DIMS, NET)
    with seeded(99):
        wrong = torch.get_rng_state()
    train_stacked([net], [data[0][0]], [data[0][1]], [config], [wrong])
    single, _ = _single(5, *data[0], config, DIMS, NET)
    with pytest.raises(AssertionError):
        _assert_same(single, net, _data(10, 999)[0])
    # dropout off: the RNG state no longer matters, and the fits agree
    quiet = {**NET, "dropout": 0.0, "stream_dropout": 0.0}
    net, _ = _build(5, data[0][0], DIMS, quiet)
    train_stacked([net], [data[0][0]], [data[0][1]], [config], [wrong])
    _assert_same(_single(5, *data[0], config, DIMS, quiet)[0], net, _data(10, 999)[0])


def test_mask_draws_replicate_torch_dropout_on_the_cpu():
    """The calls the stacked masks are drawn with give nn.Dropout's and FrameDropout's masks bit for bit."""
    from clue_ai.cluenet.network import FrameDropout

    x = torch.ones(5, 64)
    torch.manual_seed(1)
    reference = torch.nn.Dropout(0.4).train()(x)
    torch.manual_seed(1)
    assert torch.equal(x * torch.empty(5, 64).bernoulli_(0.6).div_(0.6), reference)
    frames = torch.ones(3, 4, 8)
    torch.manual_seed(2)
    reference = FrameDropout(0.4).train()(frames)
    torch.manual_seed(2)
    assert torch.equal(frames * (torch.rand(3, 4, 8) >= 0.4).to(torch.float32).mul_(1 / 0.6), reference)


@pytest.mark.slow
def test_after_thirty_epochs_the_decisions_agree():
    seeds = [3, 11]
    data = [_data(n, 100 + s) for n, s in zip((25, 28), seeds, strict=True)]
    configs = [TrainConfig(30, 3e-3, 4, s, "cpu") for s in seeds]
    nets, losses = _stacked(seeds, data, configs, DIMS, NET)
    held, _ = _data(40, 999)
    for m, seed in enumerate(seeds):
        single, single_losses = _single(seed, *data[m], configs[m], DIMS, NET)
        np.testing.assert_allclose(losses[m], single_losses, rtol=1e-3)
        p_single, _ = predict(single, held, 4, "cpu")
        p_stacked, _ = predict(nets[m], held, 4, "cpu")
        assert (p_single.argmax(1) == p_stacked.argmax(1)).all()
        np.testing.assert_allclose(p_stacked, p_single, atol=1e-4)


def test_can_stack_refuses_with_a_reason():
    data = [_data(25, 1), _data(27, 2)]
    inputs = [x for x, _ in data]
    configs = [TrainConfig(1, 1e-3, 4, s, "cpu") for s in (1, 2)]
    a, _ = _build(1, inputs[0], DIMS, NET)
    b, _ = _build(2, inputs[1], DIMS, NET)
    assert can_stack([a, b], inputs, configs) is None
    c, _ = _build(2, inputs[1], DIMS, {**NET, "hidden": 8})
    assert "hidden" in can_stack([a, c], inputs, configs)
    d, _ = _build(2, inputs[1], DIMS, {**NET, "recurrent": "rnn"})
    assert "recurrent" in can_stack([a, d], inputs, configs)
    assert "lr" in can_stack([a, b], inputs, [configs[0], TrainConfig(1, 1e-4, 4, 2, "cpu")])
    short = _data(21, 3)[0]  # 6 mini-batches against 7
    e, _ = _build(3, short, DIMS, NET)
    reason = can_stack([a, e], [inputs[0], short], configs)
    assert "mini-batches" in reason
    targets = [data[0][1], np.arange(21) % K]
    with pytest.raises(ValueError, match="mini-batches"):
        train_stacked([a, e], [inputs[0], short], targets, configs, [torch.get_rng_state()] * 2)
    with pytest.raises(ValueError, match="hidden"):
        train_stacked([a, c], inputs, [t for _, t in data], configs, [torch.get_rng_state()] * 2)


def test_one_step_gradients_equal_the_single_fits():
    """Before Adam amplifies rounding: one padded stacked step's gradients are each single step's, to rounding."""
    from clue_ai.cluenet.stacked import _batch, _Masks, _pad_rows, _Stack
    from clue_ai.cluenet.training import class_weights

    seeds = [3, 11]
    data = [_data(n, 100 + s) for n, s in zip((25, 27), seeds, strict=True)]
    built = [_build(s, x, DIMS, NET) for s, (x, _) in zip(seeds, data, strict=True)]
    batches = [[0, 5, 9], [2, 4, 6, 26]]  # different sizes and lengths: dummy rows and frame padding
    singles = []
    for (net, state), (x, t), b in zip(built, data, batches, strict=True):
        net.train()
        torch.set_rng_state(state)
        logits, _ = net(**x.batch(b, "cpu"))
        loss_fn = torch.nn.CrossEntropyLoss(weight=class_weights(t, K))
        loss_fn(logits, torch.from_numpy(t[b].astype(np.int64))).backward()
        singles.append({n: p.grad.clone() for n, p in net.named_parameters()})
        net.zero_grad(set_to_none=True)
    stack = _Stack([n for n, _ in built], torch.device("cpu"))
    batch = _batch([x for x, _ in data], batches, torch.device("cpu"))
    sizes = [len(b) for b in batches]
    steps = [max(len(x.frames[i]) for i in b) for (x, _), b in zip(data, batches, strict=True)]
    masks = _Masks(built[0][0], 3).draw([s for _, s in built], sizes, steps, DIMS["frames"])
    logits = stack.forward(batch, masks, sizes)
    y = _pad_rows([torch.from_numpy(t[b].astype(np.int64)) for (_, t), b in zip(data, batches, strict=True)], 4)
    w = torch.stack([class_weights(t, K) for _, t in data]).gather(1, y) * torch.tensor([[1, 1, 1, 0], [1, 1, 1, 1]])
    nll = -torch.log_softmax(logits, dim=2).gather(2, y[..., None])[..., 0]
    ((w * nll).sum(dim=1) / w.sum(dim=1)).sum().backward()
    for m, (net, _) in enumerate(built):
        for name, grad in singles[m].items():
            ours = stack.params[name].grad[m] if name in stack.params else net.get_parameter(name).grad
            torch.testing.assert_close(ours, grad, rtol=1e-5, atol=1e-7, msg=lambda s, n=name: f"{n}: {s}")
