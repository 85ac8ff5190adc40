"""EdgeConv: convention, fast form against the gather form, graph sources, padding, gradients."""

from __future__ import annotations

import warnings

import pytest
import torch

from prgcn_modules.errors import DTypeError, InputError, ShapeError
from prgcn_modules.nn import edgeconv as edgeconv_module
from prgcn_modules.nn.edgeconv import EdgeConv, edge_conv_naive
from prgcn_modules.ops import knn_graph


def _layer(in_channels=5, out_channels=8, *, k=4, norm="batch", seed=0, **kwargs) -> EdgeConv:
    torch.manual_seed(seed)
    layer = EdgeConv(in_channels, out_channels, k=k, norm=norm, **kwargs)
    if layer.norm is not None:
        with torch.no_grad():  # non-trivial affine and running statistics, negative scales too
            layer.norm.weight.uniform_(-1.5, 1.5)
            layer.norm.bias.uniform_(-0.5, 0.5)
            if norm == "batch":
                layer.norm.running_mean.uniform_(-0.5, 0.5)
                layer.norm.running_var.uniform_(0.5, 2.0)
    return layer


def _ring_graph(batch: int, count: int, k: int) -> torch.Tensor:
    ids = torch.arange(count)
    idx = torch.stack([(ids + j) % count for j in range(k)], dim=-1)  # (N, k)
    return idx.expand(batch, count, k).clone()


def test_convention_edge_feature_order():
    # 1 -> 1 channel, no norm: W = [1, 0] keeps f_j − f_i, W = [0, 1] keeps f_i.
    layer = EdgeConv(1, 1, k=2, norm="none")
    features = torch.tensor([[[0.0], [1.0], [3.0]]])
    idx = torch.tensor([[[1, 2], [0, 2], [0, 1]]])
    with torch.no_grad():
        layer.lin.bias.zero_()
        layer.lin.weight.copy_(torch.tensor([[1.0, 0.0]]))
    out = layer(features, idx=idx)
    # point 0: max(1 − 0, 3 − 0) = 3; point 1: max(0 − 1, 3 − 1) = 2;
    # point 2: max(0 − 3, 1 − 3) = −2 -> LeakyReLU(−2) = −0.4. (f_i − f_j would give 0, 1, 3.)
    torch.testing.assert_close(out, torch.tensor([[[3.0], [2.0], [-0.4]]]))
    with torch.no_grad():
        layer.lin.weight.copy_(torch.tensor([[0.0, 1.0]]))
    torch.testing.assert_close(layer(features, idx=idx), features)
    torch.testing.assert_close(edge_conv_naive(layer, features, idx), features)


@pytest.mark.parametrize("norm", ["batch", "group", "none"])
@pytest.mark.parametrize("training", [True, False])
@pytest.mark.parametrize("batch", [1, 3])
def test_fast_form_equals_gather_form(norm, training, batch):
    layer = _layer(norm=norm, num_groups=4)
    layer.train(training)
    features = torch.randn(batch, 12, 5)
    points = torch.randn(batch, 12, 3)
    for source in ({"points": points}, {}, {"idx": _ring_graph(batch, 12, 4)}):
        fast = layer(features, **source)
        naive = layer.forward_naive(features, **source)
        assert fast.shape == (batch, 12, 8)
        torch.testing.assert_close(fast, naive, atol=1e-5, rtol=1e-5)


def test_fast_form_never_gathers_the_input_width(monkeypatch):
    calls = []
    for name in ("knn_gather", "knn_max"):
        real = getattr(edgeconv_module, name)

        def recording(values, idx, _real=real, _name=name):
            calls.append((_name, values.shape[-1]))
            return _real(values, idx)

        monkeypatch.setattr(edgeconv_module, name, recording)
    layer = _layer(in_channels=6, out_channels=16)
    for training in (True, False):
        layer.train(training)
        layer(torch.randn(2, 10, 6))
    # BatchNorm in both modes: only the max over C_out-wide values; no edge tensor at all
    assert calls == [("knn_max", 16), ("knn_max", 16)]
    calls.clear()
    _layer(in_channels=6, out_channels=16, norm="group", num_groups=4)(torch.randn(2, 10, 6))
    assert calls == [("knn_gather", 16)]  # GroupNorm: the (B, N, k, C_out) edges, not 2C
    calls.clear()
    layer.forward_naive(torch.randn(2, 10, 6))
    assert calls == [("knn_gather", 6)]


def test_graph_sources():
    layer = _layer(k=3).eval()
    features = torch.randn(2, 9, 5)
    points = torch.randn(2, 9, 3)
    static = knn_graph(points, 3, include_self=True)
    dynamic = knn_graph(features, 3, include_self=True)
    torch.testing.assert_close(layer(features, points=points), layer(features, idx=static))
    torch.testing.assert_close(layer(features), layer(features, idx=dynamic))
    torch.testing.assert_close(layer.build_graph(features, points=points), static)
    without_self = _layer(k=3, include_self=False).eval()
    assert not (without_self.build_graph(features) == torch.arange(9)[None, :, None]).any()


@pytest.mark.parametrize("norm", ["batch", "group", "none"])
@pytest.mark.parametrize("training", [True, False])
def test_permuting_points_permutes_output(norm, training):
    layer = _layer(norm=norm, num_groups=2, k=5)
    layer.train(training)
    features, points = torch.randn(2, 15, 5), torch.randn(2, 15, 3)
    perm = torch.randperm(15)
    for source, permuted in (({"points": points}, {"points": points[:, perm]}), ({}, {})):
        out = layer(features, **source)
        out_perm = layer(features[:, perm], **permuted)
        torch.testing.assert_close(out_perm, out[:, perm], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("norm", ["batch", "group", "none"])
@pytest.mark.parametrize("training", [True, False])
def test_padding_never_changes_a_result(norm, training):
    layer = _layer(norm=norm, num_groups=2, k=4)
    layer.train(training)
    features, points = torch.randn(1, 10, 5), torch.randn(1, 10, 3)
    padded_f = torch.cat([features, torch.full((1, 4, 5), float("nan"))], dim=1)
    padded_p = torch.cat([points, torch.full((1, 4, 3), 1e6)], dim=1)
    lengths = torch.tensor([10])
    for source, padded in (({"points": points}, {"points": padded_p}), ({}, {})):
        out = layer(features, **source)
        out_pad = layer(padded_f, lengths=lengths, **padded)
        naive_pad = layer.forward_naive(padded_f, lengths=lengths, **padded)
        torch.testing.assert_close(out_pad[:, :10], out, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(naive_pad, out_pad, atol=1e-5, rtol=1e-5)
        assert (out_pad[:, 10:] == 0).all()


def test_batchnorm_train_mode_statistics_skip_padding():
    plain, padded_layer = _layer(norm="batch"), _layer(norm="batch")
    features = torch.randn(1, 10, 5)
    padded = torch.cat([features, torch.randn(1, 6, 5) * 100], dim=1)
    plain.train()(features)
    padded_layer.train()(padded, lengths=torch.tensor([10]))
    torch.testing.assert_close(padded_layer.norm.running_mean, plain.norm.running_mean)
    torch.testing.assert_close(padded_layer.norm.running_var, plain.norm.running_var)


def test_eval_mode_batch_elements_are_independent():
    layer = _layer().eval()
    features = torch.randn(3, 12, 5)
    whole = layer(features)
    for b in range(3):
        torch.testing.assert_close(layer(features[b : b + 1]), whole[b : b + 1])


@pytest.mark.parametrize(
    ("norm", "training"), [("batch", True), ("batch", False), ("group", True), ("none", True)]
)
def test_gradcheck_float64(norm, training):
    layer = _layer(in_channels=3, out_channels=4, k=3, norm=norm, num_groups=2).double()
    layer.train(training)
    features = torch.randn(2, 6, 3, dtype=torch.float64, requires_grad=True)
    idx = knn_graph(features.detach(), 3, include_self=True)

    def fast(f):
        return layer(f, idx=idx)

    def naive(f):
        return layer.forward_naive(f, idx=idx)

    assert torch.autograd.gradcheck(
        fast, (features,), eps=1e-6, atol=1e-5, fast_mode=norm != "none"
    )
    assert torch.autograd.gradcheck(naive, (features,), eps=1e-6, atol=1e-5, fast_mode=True)


def test_parameters_receive_gradients_and_follow_float64():
    layer = _layer().double()
    out = layer(torch.randn(2, 10, 5, dtype=torch.float64))
    assert out.dtype == torch.float64
    out.square().sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in layer.parameters())


def test_state_dict_round_trip_and_trace():
    layer = _layer().eval()
    clone = EdgeConv(5, 8, k=4)
    clone.load_state_dict(layer.state_dict())
    clone.eval()
    features = torch.randn(2, 10, 5)
    torch.testing.assert_close(clone(features), layer(features))
    points = torch.randn(2, 10, 3)

    class StaticGraph(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.layer = layer

        def forward(self, f, p):
            return self.layer(f, points=p)

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # shape checks become constants
        traced = torch.jit.trace(StaticGraph().eval(), (features, points), check_trace=False)
    torch.testing.assert_close(traced(features, points), layer(features, points=points))


def test_reset_parameters_and_repr():
    layer = _layer()
    with torch.no_grad():
        layer.lin.weight.zero_()
    layer.norm.running_mean.fill_(3.0)
    layer.reset_parameters()
    assert layer.lin.weight.abs().sum() > 0
    assert (layer.norm.running_mean == 0).all() and (layer.norm.weight == 1).all()
    assert repr(layer) == "EdgeConv(5, 8, k=4, norm='batch', include_self=True)"
    assert layer.lin.bias is None and EdgeConv(5, 8, norm="none").lin.bias is not None


def test_bad_input():
    layer = _layer()
    with pytest.raises(
        ShapeError,
        match=r"features must have shape \(B, N, 5\); got \(2, 5, 10\)"
        r": looks channels-first",
    ):
        layer(torch.randn(2, 5, 10))
    with pytest.raises(ShapeError, match="features must have shape"):
        layer(torch.randn(10, 5))
    with pytest.raises(DTypeError, match="features must be a floating-point tensor"):
        layer(torch.ones(2, 10, 5, dtype=torch.int64))
    with pytest.raises(DTypeError, match="features must be a torch.Tensor"):
        layer([[1.0] * 5])
    features = torch.randn(2, 10, 5)
    with pytest.raises(ShapeError, match=r"points must have shape \(2, 10, D\)"):
        layer(features, points=torch.randn(2, 9, 3))
    with pytest.raises(ShapeError, match=r"idx must have shape \(2, 10, k\)"):
        layer(features, idx=torch.zeros(2, 10, dtype=torch.int64))
    with pytest.raises(DTypeError, match="idx must be an int64 tensor"):
        layer(features, idx=torch.zeros(2, 10, 4, dtype=torch.int32))
    with pytest.raises(InputError, match=r"idx must lie in \[0, 10\); got values in \[10, 10\]"):
        layer(features, idx=torch.full((2, 10, 4), 10))
    with pytest.raises(InputError, match="k=4 is larger than the valid points"):
        layer(features, lengths=torch.tensor([10, 3]))
    with pytest.raises(InputError, match=r"lengths must lie in \[0, 10\]"):
        layer(features, lengths=torch.tensor([10, 11]))
    with pytest.raises(InputError, match="norm must be one of"):
        EdgeConv(5, 8, norm="layer")
    with pytest.raises(InputError, match="num_groups must divide out_channels"):
        EdgeConv(5, 6, norm="group", num_groups=4)
    with pytest.raises(InputError, match="out_channels must be >= 1"):
        EdgeConv(5, 0)


@pytest.mark.parametrize("momentum", [0.1, None])
@pytest.mark.parametrize("adjacency", [True, False])
def test_batchnorm_train_mode_matches_torch_batchnorm_statistics_and_gradients(
    momentum, adjacency, monkeypatch
):
    """Train-mode BatchNorm without the edge tensor: outputs, every gradient, the running
    statistics and the batch counter equal those of the gather form (which calls
    ``nn.BatchNorm1d`` on the edges), step after step, with padding and a repeated neighbour;
    neighbour sums from the edge-count matmul and from the gathered values alike."""
    if not adjacency:
        monkeypatch.setattr(edgeconv_module, "ADJACENCY_MAX_POINTS", 0)
    fast = _layer(in_channels=4, out_channels=6, k=3).double().train()
    fast.norm.momentum = momentum
    naive = _layer(in_channels=4, out_channels=6, k=3).double().train()
    naive.norm.momentum = momentum
    naive.load_state_dict(fast.state_dict())
    lengths = torch.tensor([7, 5])
    for step in range(3):
        features = torch.randn(2, 7, 4, dtype=torch.float64) * (step + 1) + step
        idx = knn_graph(features, 3, include_self=True, lengths=lengths)
        idx[1, 0, 2] = idx[1, 0, 1]  # a neighbour counted twice
        weights = torch.randn(2, 7, 6, dtype=torch.float64)
        fast.zero_grad()
        naive.zero_grad()
        out = fast(features, idx=idx, lengths=lengths)
        ref = naive.forward_naive(features, idx=idx, lengths=lengths)
        torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-10)
        (out * weights).sum().backward()
        (ref * weights).sum().backward()
        for (name, p), q in zip(fast.named_parameters(), naive.parameters(), strict=True):
            torch.testing.assert_close(p.grad, q.grad, rtol=1e-9, atol=1e-10, msg=name)
        for name in ("running_mean", "running_var", "num_batches_tracked"):
            torch.testing.assert_close(
                getattr(fast.norm, name), getattr(naive.norm, name), rtol=1e-10, atol=1e-12
            )
    assert int(fast.norm.num_batches_tracked) == 3


def test_batchnorm_train_mode_one_edge_is_refused_like_batchnorm():
    layer = _layer(k=1).train()
    with pytest.raises(ValueError, match="more than 1 value per channel"):
        layer(torch.randn(1, 1, 5), idx=torch.zeros(1, 1, 1, dtype=torch.long))


def test_bf16_autocast_train_mode_is_close_to_the_gather_form():
    layer = _layer(in_channels=16, out_channels=32, k=8).train()
    features = torch.randn(4, 40, 16)
    idx = knn_graph(features, 8, include_self=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        fast = layer(features, idx=idx).float()
        naive = layer.forward_naive(features, idx=idx).float()
    assert (fast - naive).abs().max() < 0.05 * naive.abs().max()


def test_edge_batch_norm_path_gives_the_same_values(monkeypatch):
    """``EdgeConv.edge_free_batch_norm = False`` (the benchmarks' before path) normalises the
    edge tensor itself: same outputs and running statistics as the default."""
    default, edges = _layer(), _layer()
    features = torch.randn(3, 12, 5)
    out = default.train()(features)
    monkeypatch.setattr(EdgeConv, "edge_free_batch_norm", False)
    torch.testing.assert_close(edges.train()(features), out, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(edges.norm.running_var, default.norm.running_var)


def test_frozen_batchnorm_in_a_training_layer_uses_the_running_statistics():
    """``train.frozen_norm`` puts only the norms in eval mode: the layer, in train mode, must
    then normalise with the running statistics and leave them unchanged, as the gather form
    (``nn.BatchNorm1d`` in eval mode on the edges) does."""
    layer = _layer().train()
    layer.norm.eval()
    before = layer.norm.running_mean.clone()
    features = torch.randn(2, 12, 5)
    torch.testing.assert_close(
        layer(features), layer.forward_naive(features), atol=1e-5, rtol=1e-5
    )
    assert torch.equal(layer.norm.running_mean, before)
