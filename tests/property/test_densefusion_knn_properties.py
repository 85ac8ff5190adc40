"""Hypothesis: the DenseFusion knn drop-in returns, for every query, k 1-based reference
indices whose distances are the k smallest (ties and duplicate points included)."""

from __future__ import annotations

import torch
from hypothesis import given
from hypothesis import strategies as st
from prgcn_modules.integrations.densefusion_knn import KNearestNeighbor


@st.composite
def cases(draw):
    batch = draw(st.integers(1, 2))
    dim = draw(st.sampled_from([3, 3, 2, 6]))
    n_ref = draw(st.integers(1, 40))
    n_query = draw(st.integers(1, 12))
    k = draw(st.integers(1, n_ref))
    generator = torch.Generator().manual_seed(draw(st.integers(0, 2**31 - 1)))
    if draw(st.booleans()):  # a coarse grid: ties and duplicates are common
        ref = torch.randint(-2, 3, (batch, dim, n_ref), generator=generator).float()
        query = torch.randint(-2, 3, (batch, dim, n_query), generator=generator).float()
    else:
        ref = torch.randn(batch, dim, n_ref, generator=generator)
        query = torch.randn(batch, dim, n_query, generator=generator)
    return ref, query, k


@given(cases())
def test_the_k_smallest_distances_in_order(case):
    ref, query, k = case
    inds = KNearestNeighbor(k)(ref, query)
    B, _, n_ref = ref.shape
    assert inds.shape == (B, k, query.shape[2]) and inds.dtype == torch.int64
    assert bool((inds >= 1).all()) and bool((inds <= n_ref).all())
    squared = ((query[:, :, None, :] - ref[:, :, :, None]) ** 2).sum(1)  # (B, n_ref, Q)
    got = torch.gather(squared, 1, inds - 1)  # (B, k, Q)
    expected = squared.sort(dim=1).values[:, :k]
    torch.testing.assert_close(got, expected)
    for b in range(B):  # k distinct reference points per query
        for q in range(query.shape[2]):
            assert len(set(inds[b, :, q].tolist())) == k
