"""DenseFusionNet, DenseFusionLoss and DenseFusionRefiner: layout, batching, values."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from df_samples import NUM_OBJECTS, NUM_POINTS
from prgcn_modules.adapters.densefusion import (
    DenseFusionLoss,
    DenseFusionNet,
    DenseFusionRefiner,
    quaternion_multiply,
    strip_module_prefix,
)

from prgcn_modules.errors import InputError, ShapeError
from prgcn_modules.losses import pose_loss_naive
from prgcn_modules.nn.texture import TextureEncoder
from prgcn_modules.ops import quaternion_to_matrix


def tiny_texture():
    return TextureEncoder(32, pyramid_channels=8, psp_channels=16, up_channels=(16,))


@pytest.fixture(scope="module")
def host():
    torch.manual_seed(0)
    return DenseFusionNet(NUM_POINTS, NUM_OBJECTS, texture_encoder=tiny_texture()).eval()


def inputs(batch, seed=0, h=24, w=32):
    g = torch.Generator().manual_seed(seed)
    img = torch.rand(batch, 3, h, w, generator=g)
    points = torch.randn(batch, NUM_POINTS, 3, generator=g) * 0.03 + torch.tensor([0, 0, 0.6])
    choose = torch.stack([torch.randperm(h * w, generator=g)[:NUM_POINTS] for _ in range(batch)])
    obj = torch.arange(batch)[:, None] % NUM_OBJECTS
    return img, points, choose[:, None, :], obj


def naive_posenet(host, img, points, choose, obj):
    """Element by element, every layer as an explicit matrix product (the oracle)."""
    out_r, out_t, out_c = [], [], []

    def lin(conv, x):  # 1×1 Conv1d as W x + b on (C, N)
        return conv.weight[:, :, 0] @ x + conv.bias[:, None]

    for b in range(img.shape[0]):
        full = host.cnn(img[b : b + 1])[0].reshape(32, -1)  # (32, H·W)
        emb = full[:, choose[b, 0]]  # (32, N)
        x = points[b].T  # (3, N)
        f = host.feat
        g1, c1 = torch.relu(lin(f.conv1, x)), torch.relu(lin(f.e_conv1, emb))
        g2, c2 = torch.relu(lin(f.conv2, g1)), torch.relu(lin(f.e_conv2, c1))
        mid = torch.cat([g2, c2])
        glob = torch.relu(lin(f.conv6, torch.relu(lin(f.conv5, mid)))).mean(1, keepdim=True)
        feats = torch.cat([g1, c1, mid, glob.expand(-1, NUM_POINTS)])  # (1408, N)
        o = int(obj[b, 0])
        for tag, width, store in (("r", 4, out_r), ("t", 3, out_t), ("c", 1, out_c)):
            h = feats
            for layer in (1, 2, 3):
                h = torch.relu(lin(getattr(host, f"conv{layer}_{tag}"), h))
            h = lin(getattr(host, f"conv4_{tag}"), h)[o * width : (o + 1) * width]
            store.append((torch.sigmoid(h) if tag == "c" else h).T)
    return torch.stack(out_r), torch.stack(out_t), torch.stack(out_c)


@pytest.mark.parametrize("batch", [1, 3])
def test_posenet_layout_and_values_match_the_layer_list(host, batch):
    img, points, choose, obj = inputs(batch)
    with torch.no_grad():
        out = host(img, points, choose, obj)
        want = naive_posenet(host, img, points, choose, obj)
    assert out.pred_r.shape == (batch, NUM_POINTS, 4)
    assert out.pred_t.shape == (batch, NUM_POINTS, 3)
    assert out.pred_c.shape == (batch, NUM_POINTS, 1)
    assert out.emb.shape == (batch, 32, NUM_POINTS) and not out.emb.requires_grad
    for got, expected in zip(out[:3], want, strict=True):
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-4)
    assert host.feat.out_channels == 1408 and host.conv1_r.in_channels == 1408


def test_every_batch_element_selects_its_own_class(host):
    img, points, choose, _ = inputs(3)
    with torch.no_grad():
        a = host(img, points, choose, torch.tensor([[0], [1], [2]]))
        b = host(img, points, choose, torch.tensor([[2], [1], [0]]))
    torch.testing.assert_close(a.pred_r[1], b.pred_r[1])  # same class → same output
    assert not torch.allclose(a.pred_r[0], b.pred_r[0])  # another class → another output
    alone = host(img[2:], points[2:], choose[2:], torch.tensor([[2]]))
    torch.testing.assert_close(a.pred_t[2:], alone.pred_t, atol=1e-6, rtol=1e-5)


def test_posenet_rejects_bad_layouts(host):
    img, points, choose, obj = inputs(2)
    with pytest.raises(InputError, match="num_points=16"):
        host(img, points[:, :8], choose[..., :8], obj)
    with pytest.raises(ShapeError, match=r"choose must have shape \(2, 1, 16\)"):
        host(img, points, choose.transpose(1, 2), obj)
    with pytest.raises(InputError, match=r"obj must lie in \[0, 3\)"):
        host(img, points, choose, obj + 3)
    with pytest.raises(ShapeError, match="looks channels-last"):
        host(img.permute(0, 2, 3, 1), points, choose, obj)


def test_quaternion_multiply_composes_rotations():
    g = torch.Generator().manual_seed(1)
    q1, q2 = F.normalize(torch.randn(2, 5, 4, generator=g, dtype=torch.float64), dim=-1)
    torch.testing.assert_close(
        quaternion_to_matrix(quaternion_multiply(q1, q2)),
        quaternion_to_matrix(q1) @ quaternion_to_matrix(q2),
    )


def test_strip_module_prefix_keeps_inner_parts():
    state = {"module.cnn.model.module.w": 1, "module.module.conv1_r.bias": 2, "feat.x": 3}
    assert strip_module_prefix(state) == {"cnn.model.module.w": 1, "conv1_r.bias": 2, "feat.x": 3}


# ------------------------------------------------------------------------------- loss


def loss_inputs(batch=3, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    pred_r = torch.randn(batch, NUM_POINTS, 4, generator=g, dtype=dtype)
    pred_t = torch.randn(batch, NUM_POINTS, 3, generator=g, dtype=dtype) * 0.01
    pred_c = torch.rand(batch, NUM_POINTS, 1, generator=g, dtype=dtype) * 0.9 + 0.05
    points = torch.randn(batch, NUM_POINTS, 3, generator=g, dtype=dtype) * 0.03 + 0.5
    model = torch.randn(batch, 20, 3, generator=g, dtype=dtype) * 0.04
    target = model @ quaternion_to_matrix(torch.randn(batch, 4, generator=g, dtype=dtype)).mT
    target = target + 0.5
    symmetric = torch.tensor([False, True, False][:batch])
    return pred_r, pred_t, pred_c, target, model, points, symmetric


def test_loss_is_densefusions_with_offsets_anchored_at_the_points():
    pred_r, pred_t, pred_c, target, model, points, symmetric = loss_inputs()
    out = DenseFusionLoss()(pred_r, pred_t, pred_c, target, model, points, symmetric)
    want = pose_loss_naive(pred_r, points + pred_t, pred_c[..., 0], model, target, symmetric)
    torch.testing.assert_close(out.loss, want.loss)
    torch.testing.assert_close(out.distances, want.distances)
    torch.testing.assert_close(out.distance, want.best_distance)
    # new_points / new_target: the raw points and the target in the best estimate's frame
    rows = torch.arange(3)
    R = quaternion_to_matrix(pred_r[rows, out.best_index])
    t = (points + pred_t)[rows, out.best_index]
    torch.testing.assert_close(out.new_points @ R.mT + t[:, None], points)
    torch.testing.assert_close(out.new_target @ R.mT + t[:, None], target)


def test_loss_of_a_batch_is_the_mean_of_its_elements():
    args = loss_inputs()
    loss = DenseFusionLoss(w=0.01)
    whole = loss(*args).loss
    parts = [loss(*(a[b : b + 1] for a in args)).loss for b in range(3)]
    torch.testing.assert_close(whole, torch.stack(parts).mean())
    assert loss(*args, w=0.0).loss < whole  # the per-call w of DenseFusion's decay is used


# ------------------------------------------------------------------------------- refiner


def test_refiner_composes_residual_poses_as_densefusion():
    torch.manual_seed(0)
    refiner = DenseFusionRefiner(NUM_POINTS, NUM_OBJECTS)
    for layer in (refiner.conv3_r, refiner.conv3_t):
        torch.nn.init.zeros_(layer.weight)
    delta_q = F.normalize(torch.tensor([1.0, 0.1, -0.2, 0.05]), dim=0)
    delta_t = torch.tensor([0.01, -0.02, 0.03])
    with torch.no_grad():
        refiner.conv3_r.bias.copy_(delta_q.repeat(NUM_OBJECTS))
        refiner.conv3_t.bias.copy_(delta_t.repeat(NUM_OBJECTS))
    _, points, _, obj = inputs(2)
    q0 = F.normalize(torch.randn(2, 4), dim=-1)
    t0 = torch.tensor([[0.0, 0.0, 0.6], [0.1, 0.0, 0.5]])
    out = refiner(points, torch.rand(2, 32, NUM_POINTS), obj, q0, t0)
    assert out.quaternions.shape == (2, 2, 4) and out.translations.shape == (2, 2, 3)
    # hand-derived: T ← T · T_Δ twice, i.e. R ← R R_Δ², t ← t + R t_Δ + R R_Δ t_Δ
    R0, Rd = quaternion_to_matrix(q0), quaternion_to_matrix(delta_q)
    torch.testing.assert_close(out.rotation, R0 @ Rd @ Rd, atol=1e-6, rtol=1e-5)
    want_t = t0 + (R0 @ delta_t) + (R0 @ Rd @ delta_t)
    torch.testing.assert_close(out.translation, want_t, atol=1e-6, rtol=1e-5)


def test_refiner_loss_is_the_mean_distance_of_each_iteration():
    torch.manual_seed(0)
    refiner = DenseFusionRefiner(NUM_POINTS, NUM_OBJECTS, iterations=3)
    _, points, _, obj = inputs(3)
    q0, t0 = F.normalize(torch.randn(3, 4), dim=-1), points.mean(1)
    out = refiner(points, torch.rand(3, 32, NUM_POINTS), obj, q0, t0)
    _, _, _, target, model, _, symmetric = loss_inputs(dtype=torch.float32)
    got = DenseFusionRefiner.loss(out, model, target, symmetric).loss
    ones = torch.ones(3, 3)
    hypotheses = (out.quaternions.detach(), out.translations.detach(), ones)
    want = pose_loss_naive(*hypotheses, model, target, symmetric, w=0)
    torch.testing.assert_close(got, want.loss, atol=1e-5, rtol=1e-5)
    got.backward()
    assert refiner.conv3_t.weight.grad is not None and refiner.conv3_t.weight.grad.abs().sum() > 0


def test_refiner_handles_each_batch_element_alone():
    torch.manual_seed(0)
    refiner = DenseFusionRefiner(NUM_POINTS, NUM_OBJECTS).eval()
    _, points, _, obj = inputs(3)
    emb = torch.rand(3, 32, NUM_POINTS)
    q0, t0 = F.normalize(torch.randn(3, 4), dim=-1), points.mean(1)
    whole = refiner(points, emb, obj, q0, t0)
    alone = refiner(points[1:2], emb[1:2], obj[1:2], q0[1:2], t0[1:2])
    torch.testing.assert_close(whole.rotation[1:2], alone.rotation, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(whole.translation[1:2], alone.translation, atol=1e-6, rtol=1e-5)


def test_texture_size_resizes_every_crop_and_runs_the_cnn_once():
    from prgcn_modules.adapters.densefusion import gather_embedding

    from prgcn_modules.nn.texture import resized_crop_features

    torch.manual_seed(0)
    cnn = tiny_texture().eval()
    sized = DenseFusionNet(NUM_POINTS, NUM_OBJECTS, texture_encoder=cnn, texture_size=16).eval()
    img, points, choose, obj = inputs(3)
    crop_sizes = torch.tensor([[24, 32], [16, 20], [24, 32]])
    g = torch.Generator().manual_seed(1)
    inside = torch.randperm(16 * 20, generator=g)[:NUM_POINTS]  # pixels of the 16 x 20 crop
    choose = choose.clone()
    choose[1, 0] = (inside // 20) * 32 + inside % 20  # as indices into the padded 24 x 32
    calls = []
    hook = cnn.register_forward_hook(lambda module, args, out: calls.append(args[0].shape))
    try:
        emb = gather_embedding(cnn, img, choose[:, 0], crop_sizes, texture_size=16)
    finally:
        hook.remove()
    assert not calls or all(shape[-2:] == (16, 16) for shape in calls)
    expected = resized_crop_features(cnn, img, choose[:, 0], crop_sizes, 16).transpose(1, 2)
    torch.testing.assert_close(emb, expected)
    # each crop alone (eval mode): the same embedding as in the batch
    alone = gather_embedding(cnn, img[1:2], choose[1:2, 0], crop_sizes[1:2], texture_size=16)
    torch.testing.assert_close(alone[0], emb[1], atol=1e-5, rtol=1e-5)
    with torch.no_grad():
        out = sized(img, points, choose, obj, crop_sizes=crop_sizes)
    assert out.pred_r.shape == (3, NUM_POINTS, 4) and torch.isfinite(out.pred_r).all()
    torch.testing.assert_close(out.emb, emb)
    with pytest.raises(InputError, match="texture_size must be a multiple of 8"):
        DenseFusionNet(NUM_POINTS, NUM_OBJECTS, texture_encoder=cnn, texture_size=12)
