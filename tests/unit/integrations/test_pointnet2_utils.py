"""The pointnet2_utils stand-ins: PVN3D's call signatures, layouts and dtypes, each checked
against a python loop that follows the CUDA kernel it replaces."""

from __future__ import annotations

import math

import pytest
import torch
from prgcn_modules.integrations import pointnet2_utils as pu

from prgcn_modules.errors import InputError, ShapeError

# ----------------------------------------------------------------------------- kernel loops


def fps_kernel(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """furthest_point_sampling_kernel: start at 0, temp = 1e10, skip |p|² <= 1e-3, strict >."""
    out = []
    for cloud in xyz.tolist():
        temp = [1e10] * len(cloud)
        old, chosen = 0, [0]
        for _ in range(1, npoint):
            best, besti = -1.0, 0
            for k, p in enumerate(cloud):
                if sum(c * c for c in p) <= 1e-3:
                    continue
                d = sum((a - b) ** 2 for a, b in zip(p, cloud[old], strict=True))
                temp[k] = min(d, temp[k])
                if temp[k] > best:
                    best, besti = temp[k], k
            old = besti
            chosen.append(old)
        out.append(chosen)
    return torch.tensor(out, dtype=torch.int32)


def ball_query_kernel(radius, nsample, xyz, new_xyz) -> torch.Tensor:
    """query_ball_point_kernel on a zero-initialised int tensor."""
    idx = torch.zeros(new_xyz.shape[0], new_xyz.shape[1], nsample, dtype=torch.int32)
    for b in range(xyz.shape[0]):
        for j, centre in enumerate(new_xyz[b].tolist()):
            cnt = 0
            for k, p in enumerate(xyz[b].tolist()):
                d2 = sum((a - c) ** 2 for a, c in zip(p, centre, strict=True))
                if d2 < radius * radius:
                    if cnt == 0:
                        idx[b, j, :] = k
                    idx[b, j, cnt] = k
                    cnt += 1
                    if cnt >= nsample:
                        break
    return idx


def three_nn_kernel(unknown, known):
    """three_nn_kernel: best1..3 = 1e40 with strict <, then the wrapper's sqrt."""
    dists, idxs = [], []
    for b in range(unknown.shape[0]):
        for u in unknown[b].tolist():
            best = [(1e40, 0)] * 3
            for k, p in enumerate(known[b].tolist()):
                d = sum((a - c) ** 2 for a, c in zip(u, p, strict=True))
                if d < best[0][0]:
                    best = [(d, k), best[0], best[1]]
                elif d < best[1][0]:
                    best = [best[0], (d, k), best[1]]
                elif d < best[2][0]:
                    best = [best[0], best[1], (d, k)]
            dists.append([math.sqrt(d) for d, _ in best])
            idxs.append([k for _, k in best])
    shape = (unknown.shape[0], unknown.shape[1], 3)
    return torch.tensor(dists).view(shape), torch.tensor(idxs, dtype=torch.int32).view(shape)


def gather_kernel(features, idx):
    B, C, _ = features.shape
    out = torch.zeros(B, C, idx.shape[1], dtype=features.dtype)
    for b in range(B):
        for c in range(C):
            for s in range(idx.shape[1]):
                out[b, c, s] = features[b, c, int(idx[b, s])]
    return out


def group_kernel(features, idx):
    B, C, _ = features.shape
    out = torch.zeros(B, C, idx.shape[1], idx.shape[2], dtype=features.dtype)
    for b in range(B):
        for c in range(C):
            for p in range(idx.shape[1]):
                for j in range(idx.shape[2]):
                    out[b, c, p, j] = features[b, c, int(idx[b, p, j])]
    return out


def interpolate_kernel(features, idx, weight):
    B, C, _ = features.shape
    out = torch.zeros(B, C, idx.shape[1], dtype=features.dtype)
    for b in range(B):
        for c in range(C):
            for n in range(idx.shape[1]):
                out[b, c, n] = sum(
                    weight[b, n, j] * features[b, c, int(idx[b, n, j])] for j in range(3)
                )
    return out


# ----------------------------------------------------------------------------- tests


def _scene(seed: int, batch=2, count=80) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    xyz = torch.rand(batch, count, 3, generator=generator) - 0.5
    xyz[..., 2] += 0.1  # some points fall inside the skipped sphere around the origin
    return xyz


def test_furthest_point_sample_matches_the_kernel_including_the_origin_skip():
    xyz = _scene(0)
    xyz[0, 5] = torch.tensor([0.01, 0.01, 0.01])  # skipped by the kernel, though isolated
    xyz[1, 7] = torch.tensor([0.0, 0.02, -0.01])
    assert ((xyz**2).sum(-1) <= pu.FPS_SKIP_NORM2)[:, 1:].any(dim=1).all()
    got = pu.furthest_point_sample(xyz, 20)
    assert got.dtype == torch.int32 and got.shape == (2, 20)
    assert torch.equal(got, fps_kernel(xyz, 20))
    assert not (got[0, 1:] == 5).any() and not (got[1, 1:] == 7).any()


def test_furthest_point_sample_too_many_samples():
    xyz = torch.zeros(1, 6, 3)
    xyz[0, :3, 2] = 1.0 + torch.arange(3.0)
    assert pu.furthest_point_sample(xyz, 3).tolist() == [[0, 2, 1]]
    with pytest.raises(InputError, match="npoint=4 is larger than the points the FPS kernel"):
        pu.furthest_point_sample(xyz, 4)


def test_gather_and_grouping_operation_layout_values_and_gradients():
    generator = torch.Generator().manual_seed(1)
    features = torch.rand(2, 5, 30, generator=generator, dtype=torch.float64)
    idx = torch.randint(0, 30, (2, 7), generator=generator, dtype=torch.int32)
    got = pu.gather_operation(features, idx)
    assert got.shape == (2, 5, 7)
    torch.testing.assert_close(got, gather_kernel(features, idx), rtol=0, atol=0)
    group_idx = torch.randint(0, 30, (2, 4, 6), generator=generator, dtype=torch.int32)
    grouped = pu.grouping_operation(features, group_idx)
    assert grouped.shape == (2, 5, 4, 6)
    torch.testing.assert_close(grouped, group_kernel(features, group_idx), rtol=0, atol=0)
    leaf = features.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda f: pu.grouping_operation(f, group_idx), (leaf,))
    assert torch.autograd.gradcheck(lambda f: pu.gather_operation(f, idx), (leaf,))


def test_ball_query_matches_the_kernel():
    xyz = _scene(2)
    new_xyz = xyz[:, :12].contiguous()
    for radius, nsample in ((0.1, 8), (0.3, 16), (1e-4, 4)):
        got = pu.ball_query(radius, nsample, xyz, new_xyz)
        assert got.dtype == torch.int32 and got.shape == (2, 12, nsample)
        assert torch.equal(got, ball_query_kernel(radius, nsample, xyz, new_xyz))


def test_three_nn_and_three_interpolate_match_the_kernels():
    xyz = _scene(3, count=40)
    unknown, known = xyz, xyz[:, ::4].contiguous()
    dist, idx = pu.three_nn(unknown, known)
    want_dist, want_idx = three_nn_kernel(unknown, known)
    assert idx.dtype == torch.int32 and torch.equal(idx, want_idx)
    torch.testing.assert_close(dist, want_dist)
    assert not dist.requires_grad
    # PVN3D's feature propagation: weights from the plain distances
    recip = 1.0 / (dist + 1e-8)
    weight = recip / recip.sum(dim=2, keepdim=True)
    features = torch.rand(2, 6, known.shape[1], dtype=torch.float64, requires_grad=True)
    out = pu.three_interpolate(features, idx, weight)
    assert out.shape == (2, 6, 40)
    torch.testing.assert_close(out, interpolate_kernel(features.detach(), idx, weight.double()))
    assert torch.autograd.gradcheck(lambda f: pu.three_interpolate(f, idx, weight), (features,))
    w = weight.clone().requires_grad_(True)
    assert not pu.three_interpolate(features.detach(), idx, w).requires_grad  # as originally


def test_query_and_group_and_group_all():
    xyz = _scene(4, count=50)
    new_xyz = xyz[:, :10].contiguous()
    features = torch.rand(2, 4, 50)
    out = pu.QueryAndGroup(0.3, 8)(xyz, new_xyz, features)
    assert out.shape == (2, 7, 10, 8)
    idx = ball_query_kernel(0.3, 8, xyz, new_xyz)
    rel = group_kernel(xyz.transpose(1, 2).contiguous(), idx) - new_xyz.transpose(1, 2)[..., None]
    torch.testing.assert_close(out[:, :3], rel)
    torch.testing.assert_close(out[:, 3:], group_kernel(features, idx))
    everything = pu.GroupAll()(xyz, None, features)
    assert everything.shape == (2, 7, 1, 50)
    torch.testing.assert_close(everything[:, :3, 0], xyz.transpose(1, 2))


def test_layout_errors_name_the_argument():
    with pytest.raises(ShapeError, match=r"xyz must have shape \(B, N, 3\).*looks channels-first"):
        pu.furthest_point_sample(torch.rand(1, 3, 20), 4)
    with pytest.raises(ShapeError, match=r"features must have shape \(B, C, N\)"):
        pu.gather_operation(torch.rand(4, 20), torch.zeros(1, 2, dtype=torch.int32))
    with pytest.raises(InputError, match="known must hold at least 3 points"):
        pu.three_nn(torch.rand(1, 5, 3), torch.rand(1, 2, 3))
