"""Hypothesis properties of the PointNet++ neighbourhoods: ball query = its naive twin (grids
with ties and duplicates included), every listed point is in the ball, the count is right;
three-NN weights are a convex combination and interpolation reproduces affine functions."""

from __future__ import annotations

import torch
from hypothesis import given
from hypothesis import strategies as st

from prgcn_modules.ops import (
    ball_query,
    ball_query_naive,
    three_interpolate,
    three_nn,
    three_nn_naive,
)


@st.composite
def clouds(draw, min_points=1):
    batch = draw(st.integers(1, 2))
    count = draw(st.integers(min_points, 30))
    num_centres = draw(st.integers(1, 8))
    generator = torch.Generator().manual_seed(draw(st.integers(0, 2**31 - 1)))
    if draw(st.booleans()):  # integer grid: duplicates and points on the ball's boundary
        points = torch.randint(0, 3, (batch, count, 3), generator=generator).double() / 4
        centres = torch.randint(0, 3, (batch, num_centres, 3), generator=generator).double() / 4
    else:
        points = torch.rand(batch, count, 3, generator=generator, dtype=torch.float64)
        centres = torch.rand(batch, num_centres, 3, generator=generator, dtype=torch.float64)
    lengths = torch.tensor([draw(st.integers(min_points, count)) for _ in range(batch)])
    return centres, points, lengths


@given(case=clouds(), radius=st.sampled_from([0.1, 0.25, 0.5, 1.0]), nsample=st.integers(1, 9))
def test_ball_query_properties(case, radius, nsample):
    centres, points, lengths = case
    result = ball_query(centres, points, radius, nsample, point_lengths=lengths)
    naive = ball_query_naive(centres, points, radius, nsample, point_lengths=lengths)
    assert torch.equal(result.idx, naive.idx) and torch.equal(result.count, naive.count)
    for b in range(points.shape[0]):
        n = int(lengths[b])
        inside = ((points[b, None, :n] - centres[b, :, None]) ** 2).sum(-1) < radius**2
        assert torch.equal(result.count[b], inside.sum(-1).clamp_max(nsample))
        for i in range(centres.shape[1]):
            hits = int(result.count[b, i])
            listed = result.idx[b, i, :hits]
            assert inside[i, listed].all()  # only in-ball points, in index order
            assert listed.tolist() == sorted(listed.tolist())
            assert listed.tolist() == torch.nonzero(inside[i]).flatten()[:hits].tolist()


@given(case=clouds(min_points=3))
def test_three_nn_weights_reproduce_affine_functions(case):
    query, points, lengths = case
    result = three_nn(query, points, point_lengths=lengths)
    naive = three_nn_naive(query, points, point_lengths=lengths)
    torch.testing.assert_close(result.distances, naive.distances)
    torch.testing.assert_close(result.weights, naive.weights)
    assert result.weights.ge(0).all()
    torch.testing.assert_close(result.weights.sum(-1), torch.ones_like(result.weights[..., 0]))
    # a constant field is reproduced exactly; interpolated values stay in the neighbours' hull
    values = torch.full_like(points[..., :1], 2.5)
    out = three_interpolate(values, result.idx, result.weights)
    torch.testing.assert_close(out, torch.full_like(out, 2.5))
    field = points[..., :1] * 3.0 - 1.0
    mixed = three_interpolate(field, result.idx, result.weights)
    low = torch.gather(field[..., 0], 1, result.idx.flatten(1)).view_as(result.idx).amin(-1)
    high = torch.gather(field[..., 0], 1, result.idx.flatten(1)).view_as(result.idx).amax(-1)
    assert (mixed[..., 0] >= low - 1e-12).all() and (mixed[..., 0] <= high + 1e-12).all()
