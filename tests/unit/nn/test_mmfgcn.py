"""MMFGCN: shapes at the paper's settings, value against a slow reference, invariances, padding."""

from __future__ import annotations

import pytest
import torch

from prgcn_modules.errors import InputError, ShapeError
from prgcn_modules.nn.edgeconv import edge_conv_naive
from prgcn_modules.nn.mmfgcn import MMFGCN
from prgcn_modules.ops import farthest_point_sample_naive, knn_graph_naive

SMALL = {"geometry_channels": (8, 16), "refined_channels": (8, 8), "fc_channels": (24, 12)}


def _cloud(batch=2, count=40, refined=64, channels=32, seed=0):
    gen = torch.Generator().manual_seed(seed)
    centre = torch.tensor([0.05, -0.02, 0.7])
    points = torch.randn(batch, count, 3, generator=gen) * 0.04 + centre
    rgb = torch.randn(batch, count, channels, generator=gen)
    dense = torch.randn(batch, refined, 3, generator=gen) * 0.04 + centre
    return points, rgb, dense


def _model(**kwargs) -> MMFGCN:
    torch.manual_seed(0)
    options = {"k": 8, "num_refined_samples": 20, **SMALL, **kwargs}
    model = MMFGCN(32, **options)
    with torch.no_grad():  # non-trivial running statistics for eval mode
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm1d):
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 2.0)
    return model


def _reference(model: MMFGCN, points, rgb, refined):
    """The data flow written out naively, one batch element at a time."""
    rows = []
    for b in range(points.shape[0]):
        p, f, r = points[b : b + 1], rgb[b : b + 1], refined[b : b + 1]
        centre = p.mean(dim=1, keepdim=True)
        node = torch.cat([f, (p - centre) / model.xyz_scale], dim=-1)
        idx = knn_graph_naive(p, model.k, include_self=True)
        outs = []
        for layer in model.geometry_layers:
            node = edge_conv_naive(layer, node, idx)
            outs.append(node)
        parts = [torch.cat(outs, dim=-1)]
        if model.global_feature:  # every point gets the max over all points of G_f
            parts.append(parts[0].max(dim=1).values[:, None].expand(-1, p.shape[1], -1))
        samples = r[:, farthest_point_sample_naive(r, model.num_refined_samples)[0]]
        ref_idx = knn_graph_naive(samples, model.k, include_self=True)
        ref = (samples - centre) / model.xyz_scale
        ref_outs = []
        for layer in model.refined_layers:
            ref = edge_conv_naive(layer, ref, ref_idx)
            ref_outs.append(ref)
        g_ref = torch.cat(ref_outs, dim=-1)[0]  # (S, C)
        if model.fusion in ("nearest", "both"):
            nearest = torch.cdist(p[0], samples[0]).argmin(dim=1)
            parts.append(g_ref[nearest][None])
        if model.fusion in ("global", "both"):
            parts.append(g_ref.max(dim=0).values.expand(p.shape[1], -1)[None])
        rows.append(model.fc(torch.cat(parts, dim=-1)))
    return torch.cat(rows)


@pytest.mark.parametrize("global_feature", [True, False])
@pytest.mark.parametrize("fusion", ["nearest", "global", "both"])
def test_value_against_the_naive_reference(fusion, global_feature):
    model = _model(fusion=fusion, global_feature=global_feature).eval()
    points, rgb, refined = _cloud()
    torch.testing.assert_close(
        model(points, rgb, refined), _reference(model, points, rgb, refined), atol=1e-5, rtol=1e-4
    )


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("num_refined", [512, 1024])  # Linemod / LM-O and YCB-Video
def test_shapes_at_the_paper_configuration(batch, num_refined):
    torch.manual_seed(0)
    model = MMFGCN()  # paper defaults: k = 30, S = 100
    points, rgb, refined = _cloud(batch=batch, count=100, refined=num_refined)
    out = model(points, rgb, refined)
    assert out.shape == (batch, 100, model.out_channels) == (batch, 100, 512)
    out.mean().backward()
    assert all(p.grad is not None for p in model.parameters())


def test_without_the_refined_cloud():
    model = _model(use_refined=False)
    points, rgb, _ = _cloud()
    assert model(points, rgb).shape == (2, 40, 12)
    assert len(model.refined_layers) == 0
    assert model.fc.in_channels == 48  # G_f (8 + 16) and its max-pool over the points
    assert _model(use_refined=False, global_feature=False).fc.in_channels == 24  # G_f only


def test_the_global_feature_sees_points_outside_the_neighbourhood():
    """Recolouring an isolated point changes a far point's output with the global feature,
    and leaves it untouched without it (the point is in no other point's neighbourhood)."""
    points, rgb, _ = _cloud(count=40)
    points[0, 0] += torch.tensor([1.0, 0.0, 0.0])  # isolated: no other point's neighbour
    recoloured = rgb.clone()
    recoloured[0, 0] += 5.0
    for global_feature, changes in ((True, True), (False, False)):
        model = _model(use_refined=False, global_feature=global_feature).eval()
        a, b = model(points, rgb), model(points, recoloured)
        far = (points[0, 1:] - points[0, :1]).norm(dim=-1).argmax() + 1
        differs = not torch.allclose(a[0, far], b[0, far], atol=1e-6)
        assert differs == changes


def test_translation_invariance():
    model = _model().eval()
    points, rgb, refined = _cloud()
    shift = torch.tensor([0.3, -0.2, 0.5])
    out = model(points, rgb, refined)
    moved = model(points + shift, rgb, refined + shift)
    torch.testing.assert_close(moved, out, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("training", [True, False])
def test_permuting_raw_points_permutes_the_output(training):
    model = _model().train(training)
    points, rgb, refined = _cloud()
    perm = torch.randperm(40)
    out = model(points, rgb, refined)
    torch.testing.assert_close(
        model(points[:, perm], rgb[:, perm], refined), out[:, perm], atol=1e-5, rtol=1e-5
    )


def test_refined_order_does_not_matter_when_fps_keeps_every_point():
    model = _model(num_refined_samples=20).eval()
    points, rgb, refined = _cloud(refined=20)
    out = model(points, rgb, refined)
    perm = torch.randperm(20)
    torch.testing.assert_close(model(points, rgb, refined[:, perm]), out, atol=1e-5, rtol=1e-5)


def test_the_refined_cloud_reaches_the_output():
    model = _model().eval()
    points, rgb, refined = _cloud()
    out = model(points, rgb, refined)
    assert not torch.allclose(model(points, rgb, refined * 1.2), out)


def test_eval_mode_batch_elements_are_independent():
    model = _model().eval()
    points, rgb, refined = _cloud(batch=3)
    whole = model(points, rgb, refined)
    for b in range(3):
        part = model(points[b : b + 1], rgb[b : b + 1], refined[b : b + 1])
        torch.testing.assert_close(part, whole[b : b + 1], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("training", [True, False])
def test_padding_never_changes_a_result(training):
    model = _model().train(training)
    points, rgb, refined = _cloud(batch=1)
    out = model(points, rgb, refined)
    padded_p = torch.cat([points, torch.full((1, 6, 3), float("nan"))], dim=1)
    padded_f = torch.cat([rgb, torch.full((1, 6, 32), float("inf"))], dim=1)
    padded = model(padded_p, padded_f, refined, lengths=torch.tensor([40]))
    torch.testing.assert_close(padded[:, :40], out, atol=1e-5, rtol=1e-5)
    assert (padded[:, 40:] == 0).all()


def test_dynamic_graph_option():
    static = _model().eval()
    dynamic = _model(dynamic_graph=True).eval()
    points, rgb, refined = _cloud()
    assert not torch.allclose(static(points, rgb, refined), dynamic(points, rgb, refined))


def test_float64_and_state_dict_round_trip():
    model = _model().double().eval()
    points, rgb, refined = (t.double() for t in _cloud())
    out = model(points, rgb, refined)
    assert out.dtype == torch.float64
    clone = MMFGCN(32, k=8, num_refined_samples=20, **SMALL).double().eval()
    clone.load_state_dict(model.state_dict())
    torch.testing.assert_close(clone(points, rgb, refined), out)
    assert "fusion='both'" in repr(model) and "EdgeConv(35, 8, k=8" in repr(model)


def test_bad_input():
    model = _model()
    points, rgb, refined = _cloud()
    with pytest.raises(ShapeError, match=r"rgb_features must have shape \(2, 40, 32\)"):
        model(points, rgb[..., :16], refined)
    with pytest.raises(ShapeError, match="looks channels-first"):
        model(points.transpose(1, 2), rgb, refined)
    with pytest.raises(InputError, match="needs the refined cloud"):
        model(points, rgb)
    with pytest.raises(InputError, match="was built with use_refined=False"):
        _model(use_refined=False)(points, rgb, refined)
    with pytest.raises(InputError, match="at least num_refined_samples=20 points; got M=10"):
        model(points, rgb, refined[:, :10])
    with pytest.raises(ShapeError, match=r"refined must have shape \(2, M, 3\)"):
        model(points, rgb, refined[:1])
    bad = points.clone()
    bad[1, 3, 0] = float("nan")
    with pytest.raises(InputError, match="points contains 1 point"):
        model(bad, rgb, refined)
    with pytest.raises(InputError, match="refined contains"):
        model(points, rgb, refined * float("inf"))
    with pytest.raises(InputError, match="fusion must be one of"):
        MMFGCN(fusion="concat")
    with pytest.raises(InputError, match="k must be <= num_refined_samples"):
        MMFGCN(k=30, num_refined_samples=20)
    with pytest.raises(InputError, match="xyz_scale must be a positive length"):
        MMFGCN(xyz_scale=0.0)
