"""Ball query, grouping, three-NN interpolation: hand-derived values, the naive twins, padding,
chunking, gradients (float64 gradcheck) and the error paths."""

from __future__ import annotations

import pytest
import torch

from prgcn_modules.errors import DTypeError, InputError, ShapeError
from prgcn_modules.ops import (
    BallQuery,
    ThreeNN,
    ball_query,
    ball_query_naive,
    group_points,
    group_points_naive,
    three_interpolate,
    three_interpolate_naive,
    three_nn,
    three_nn_naive,
)
from prgcn_modules.ops import grouping as grouping_module


def _line(*xs: float) -> torch.Tensor:
    return torch.tensor([[[x, 0.0, 0.0] for x in xs]], dtype=torch.float64)


# ----------------------------------------------------------------------------- ball query


def test_ball_query_hand_derived_index_order_and_padding():
    points = _line(0.5, 0.1, 0.0, 0.05, 2.0, 0.15)  # indices 0..5
    centres = _line(0.0, 3.0)
    result = ball_query(centres, points, 0.2, 3)
    assert isinstance(result, BallQuery)
    # in-ball points of centre 0 (d < 0.2): 1, 2, 3, 5 -> the first three in index order,
    # not the three nearest (2, 3, 1)
    assert result.idx[0, 0].tolist() == [1, 2, 3]
    assert result.count[0].tolist() == [3, 0]
    # an empty ball: zeros, and count says so
    assert result.idx[0, 1].tolist() == [0, 0, 0]
    padded = ball_query(centres[:, :1], points, 0.12, 4)  # 1 (0.1), 2, 3 -> padded with 1
    assert padded.idx[0, 0].tolist() == [1, 2, 3, 1]
    assert padded.count[0, 0] == 3


def test_ball_query_boundary_is_strict():
    points = _line(0.0, 0.25)  # 0.25² = 0.0625 exactly in binary
    result = ball_query(_line(0.0), points, 0.25, 2)
    assert result.idx[0, 0].tolist() == [0, 0] and result.count[0, 0] == 1


def test_ball_query_matches_naive_and_chunking(monkeypatch):
    generator = torch.Generator().manual_seed(3)
    points = torch.rand(2, 60, 3, generator=generator)
    centres = torch.rand(2, 17, 3, generator=generator)
    expected = ball_query_naive(centres, points, 0.3, 7)
    monkeypatch.setattr(grouping_module, "BALL_CHUNK_ELEMENTS", 2 * 60 * 4)  # 4 centres a chunk
    got = ball_query(centres, points, 0.3, 7)
    assert torch.equal(got.idx, expected.idx) and torch.equal(got.count, expected.count)


def test_ball_query_more_samples_than_points():
    points = _line(0.0, 0.1)
    result = ball_query(_line(0.0), points, 1.0, 5)
    assert result.idx[0, 0].tolist() == [0, 1, 0, 0, 0] and result.count[0, 0] == 2


def test_ball_query_padding_never_changes_a_result():
    generator = torch.Generator().manual_seed(4)
    points = torch.rand(2, 30, 3, generator=generator, dtype=torch.float64)
    centres = torch.rand(2, 9, 3, generator=generator, dtype=torch.float64)
    lengths = torch.tensor([30, 18])
    centre_lengths = torch.tensor([9, 5])
    dirty = points.clone()
    dirty[1, 18:] = float("nan")
    result = ball_query(
        centres, dirty, 0.4, 6, centre_lengths=centre_lengths, point_lengths=lengths
    )
    alone = ball_query(centres[1:, :5], points[1:, :18], 0.4, 6)
    assert torch.equal(result.idx[1, :5], alone.idx[0])
    assert result.idx[1, 5:].eq(0).all() and result.count[1, 5:].eq(0).all()
    naive = ball_query_naive(
        centres, dirty, 0.4, 6, centre_lengths=centre_lengths, point_lengths=lengths
    )
    assert torch.equal(result.idx, naive.idx)


def test_ball_query_errors():
    points = torch.rand(1, 10, 3)
    with pytest.raises(InputError, match="radius must be a positive"):
        ball_query(points, points, 0.0, 4)
    with pytest.raises(InputError, match="nsample must be >= 1"):
        ball_query(points, points, 0.1, 0)
    with pytest.raises(ShapeError, match="looks channels-first"):
        ball_query(points, points.transpose(1, 2).contiguous(), 0.1, 4)
    with pytest.raises(DTypeError, match="same dtype"):
        ball_query(points.double(), points, 0.1, 4)
    with pytest.raises(InputError, match="at least one valid point"):
        ball_query(points, points, 0.1, 4, point_lengths=torch.tensor([0]))
    bad = points.clone()
    bad[0, 3, 1] = float("inf")
    with pytest.raises(InputError, match="non-finite"):
        ball_query(points, bad, 0.1, 4)


def test_ball_query_scene_size_in_bounded_memory():
    """12,288 points x 2,048 centres: never an N x N block (chunks of 2**22 distances)."""
    generator = torch.Generator().manual_seed(0)
    points = torch.rand(1, 12288, 3, generator=generator)
    centres = points[:, :2048]
    result = ball_query(centres, points, 0.05, 16)
    assert result.idx.shape == (1, 2048, 16)
    assert result.idx[0, :, 0].le(torch.arange(2048)).all()  # the centre itself is in its ball
    sub = ball_query_naive(centres[:, :3], points, 0.05, 16)
    assert torch.equal(result.idx[:, :3], sub.idx)


# ----------------------------------------------------------------------------- grouping


def test_group_points_hand_derived():
    points = _line(1.0, 2.0, 3.0)
    features = torch.tensor([[[10.0], [20.0], [30.0]]], dtype=torch.float64)
    idx = torch.tensor([[[2, 0]]])
    centres = _line(1.5)
    out = group_points(points, idx, centres=centres, features=features)
    assert out.shape == (1, 1, 2, 4)
    assert out[0, 0].tolist() == [[1.5, 0.0, 0.0, 30.0], [-0.5, 0.0, 0.0, 10.0]]
    only = group_points(points, idx, features=features, use_xyz=False)
    assert only[0, 0, :, 0].tolist() == [30.0, 10.0]
    assert group_points(points, idx)[0, 0, 0].tolist() == [3.0, 0.0, 0.0]


def test_group_points_matches_naive_and_gradcheck():
    generator = torch.Generator().manual_seed(5)
    points = torch.rand(2, 7, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    features = torch.rand(2, 7, 2, generator=generator, dtype=torch.float64, requires_grad=True)
    centres = torch.rand(2, 3, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    idx = torch.randint(0, 7, (2, 3, 4), generator=generator)
    fast = group_points(points, idx, centres=centres, features=features)
    slow = group_points_naive(points, idx, centres=centres, features=features)
    torch.testing.assert_close(fast, slow, rtol=0, atol=0)
    assert torch.autograd.gradcheck(
        lambda p, c, f: group_points(p, idx, centres=c, features=f), (points, centres, features)
    )


def test_group_points_errors():
    points = torch.rand(1, 5, 3)
    with pytest.raises(InputError, match=r"idx must index the N points in \[0, 4\]"):
        group_points(points, torch.tensor([[[5]]]))
    with pytest.raises(DTypeError, match="integer tensor"):
        group_points(points, torch.zeros(1, 1, 1))
    with pytest.raises(ShapeError, match="centres must have shape"):
        group_points(points, torch.zeros(1, 2, 3, dtype=torch.long), centres=torch.rand(1, 3, 3))
    with pytest.raises(ShapeError, match="features must have shape"):
        group_points(points, torch.zeros(1, 2, 3, dtype=torch.long), features=torch.rand(1, 4, 2))
    with pytest.raises(InputError, match="use_xyz=False needs features"):
        group_points(points, torch.zeros(1, 2, 3, dtype=torch.long), use_xyz=False)


# ----------------------------------------------------------------------------- three-NN


def test_three_nn_hand_derived_weights():
    points = _line(0.0, 1.0, 3.0, 10.0)
    result = three_nn(_line(0.5), points)
    assert isinstance(result, ThreeNN)
    assert result.idx[0, 0].tolist() == [0, 1, 2]
    torch.testing.assert_close(result.distances[0, 0], torch.tensor([0.5, 0.5, 2.5]).double())
    inverse = torch.tensor([2.0, 2.0, 0.4], dtype=torch.float64)  # 1 / d (eps negligible)
    torch.testing.assert_close(result.weights[0, 0], inverse / inverse.sum())
    on_point = three_nn(_line(1.0), points)  # d = 0: weight ~1 on that point, finite
    assert on_point.weights[0, 0, 0] > 1 - 1e-6 and torch.isfinite(on_point.weights).all()


def test_three_nn_matches_naive_and_padding():
    generator = torch.Generator().manual_seed(6)
    query = torch.rand(2, 25, 3, generator=generator, dtype=torch.float64)
    points = torch.rand(2, 40, 3, generator=generator, dtype=torch.float64)
    q_len, p_len = torch.tensor([25, 11]), torch.tensor([40, 5])
    fast = three_nn(query, points, query_lengths=q_len, point_lengths=p_len)
    slow = three_nn_naive(query, points, query_lengths=q_len, point_lengths=p_len)
    assert torch.equal(fast.idx, slow.idx)
    torch.testing.assert_close(fast.distances, slow.distances)
    torch.testing.assert_close(fast.weights, slow.weights)
    assert fast.weights[1, 11:].eq(0).all() and fast.idx[1].lt(5).all()
    torch.testing.assert_close(fast.weights[0].sum(-1), torch.ones(25, dtype=torch.float64))


def test_three_nn_gradcheck_and_zero_distance_gradient():
    generator = torch.Generator().manual_seed(7)
    query = torch.rand(1, 4, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    points = torch.rand(1, 6, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda q, p: tuple(three_nn(q, p)[i] for i in (0, 2)), (query, points)
    )
    same = points.detach()[:, :2].clone().requires_grad_(True)
    three_nn(same, points).weights.sum().backward()
    assert torch.isfinite(same.grad).all()


def test_three_nn_errors():
    with pytest.raises(InputError, match="at least 3 valid points"):
        three_nn(torch.rand(1, 4, 3), torch.rand(1, 2, 3))
    with pytest.raises(ShapeError, match="same batch size"):
        three_nn(torch.rand(2, 4, 3), torch.rand(1, 5, 3))


def test_three_interpolate_hand_derived_naive_and_gradcheck():
    values = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]]], dtype=torch.float64)
    idx = torch.tensor([[[0, 1, 2], [2, 2, 0]]])
    weights = torch.tensor([[[0.5, 0.25, 0.25], [0.1, 0.2, 0.7]]], dtype=torch.float64)
    out = three_interpolate(values, idx, weights)
    torch.testing.assert_close(out[0], torch.tensor([[1.0, 0.75], [1.3, 0.6]]).double())
    torch.testing.assert_close(out, three_interpolate_naive(values, idx, weights))
    v = values.clone().requires_grad_(True)
    w = weights.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: three_interpolate(a, idx, b), (v, w))


def test_three_interpolate_errors():
    values = torch.rand(1, 5, 4)
    with pytest.raises(ShapeError, match="idx and weights must have one shape"):
        three_interpolate(values, torch.zeros(1, 2, 3, dtype=torch.long), torch.rand(1, 2, 2))
    with pytest.raises(DTypeError, match="same dtype"):
        three_interpolate(
            values, torch.zeros(1, 2, 3, dtype=torch.long), torch.rand(1, 2, 3).double()
        )
    with pytest.raises(InputError, match="idx must index"):
        three_interpolate(values, torch.full((1, 2, 3), 9), torch.rand(1, 2, 3))
