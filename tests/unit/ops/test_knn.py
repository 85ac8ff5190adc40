"""kNN search and gathers: values against the naive twins, both backends, padding, errors,
gradients, and the bounded-memory contract at N = 20,000."""

from __future__ import annotations

import math
import tracemalloc

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from prgcn_modules.errors import DeviceError, DTypeError, InputError, ShapeError
from prgcn_modules.ops import (
    KNN,
    gather_points,
    gather_points_naive,
    knn_gather,
    knn_gather_naive,
    knn_graph,
    knn_graph_naive,
    knn_max,
    knn_max_naive,
    knn_points,
    knn_points_naive,
)
from prgcn_modules.ops import knn as knn_module

BACKENDS = ("kdtree", "brute")
DTYPES = (torch.float32, torch.float64)


def _cloud(batch, count, dim=3, *, seed=0, dtype=torch.float64, offset=0.0):
    generator = torch.Generator().manual_seed(seed)
    return torch.rand(batch, count, dim, generator=generator, dtype=dtype) + offset


# --------------------------------------------------------------------------------------------
# knn_points


def test_knn_points_smoke_and_shape():
    result = knn_points(_cloud(2, 7), _cloud(2, 11, seed=1), 4)
    assert isinstance(result, KNN)
    dists, idx = result
    assert dists.shape == (2, 7, 4) and idx.shape == (2, 7, 4)
    assert dists.dtype == torch.float64 and idx.dtype == torch.int64
    assert result.dists is dists and result.idx is idx


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_knn_points_matches_naive(backend, dtype):
    query, points = _cloud(2, 13, dtype=dtype), _cloud(2, 29, seed=1, dtype=dtype)
    fast = knn_points(query, points, 5, backend=backend)
    slow = knn_points_naive(query, points, 5)
    assert torch.equal(fast.idx, slow.idx)
    torch.testing.assert_close(fast.dists, slow.dists)
    assert fast.dists.dtype == dtype


def test_knn_points_hand_values():
    points = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]]])
    query = torch.tensor([[[0.9, 0, 0], [0, 0, 10]]])
    dists, idx = knn_points(query, points, 2)
    assert idx.tolist() == [[[1, 0], [3, 0]]]
    torch.testing.assert_close(dists, torch.tensor([[[0.01, 0.81], [49.0, 100.0]]]))


@pytest.mark.parametrize("dtype", DTYPES)
def test_knn_backends_agree_on_a_large_cloud(dtype):
    # 2,000 points far from the origin, where the matmul form of the brute force is least
    # accurate: its spare candidates and exact re-ranking still find the same neighbours.
    points = _cloud(2, 2000, dtype=dtype, offset=5.0)
    tree = knn_points(points, points, 16, backend="kdtree")
    brute = knn_points(points, points, 16, backend="brute")
    torch.testing.assert_close(tree.dists, brute.dists, rtol=0, atol=0)
    assert torch.equal(tree.idx, brute.idx)


@pytest.mark.parametrize("backend", BACKENDS)
def test_knn_points_high_dimensional_features(backend):
    features, other = _cloud(2, 20, 16), _cloud(2, 25, 16, seed=3)
    fast = knn_points(features, other, 6, backend=backend)
    slow = knn_points_naive(features, other, 6)
    assert torch.equal(fast.idx, slow.idx)
    torch.testing.assert_close(fast.dists, slow.dists)


def test_auto_backend_rule():
    assert knn_module._pick_backend("auto", torch.zeros(1, 32, 3)) == "kdtree"
    assert knn_module._pick_backend("auto", torch.zeros(1, 31, 3)) == "brute"
    assert knn_module._pick_backend("auto", torch.zeros(1, 32, 3, device="meta")) == "brute"
    assert knn_module._pick_backend("auto", torch.zeros(1, 5000, 8)) == "brute"
    assert knn_module._pick_backend("brute", torch.zeros(1, 5000, 3)) == "brute"


@pytest.mark.parametrize("backend", BACKENDS)
def test_knn_ties_list_the_lower_index_first(backend):
    points = torch.tensor([[[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [5, 5, 5]]])
    query = torch.zeros(1, 1, 3)
    dists, idx = knn_points(query, points, 4, backend=backend)
    assert idx.tolist() == [[[0, 1, 2, 3]]]
    assert dists.tolist() == [[[1.0, 1.0, 1.0, 1.0]]]


@pytest.mark.parametrize("backend", BACKENDS)
def test_knn_points_padding_never_changes_the_result(backend):
    query, points = _cloud(2, 9), _cloud(2, 17, seed=1)
    q_len, p_len = torch.tensor([9, 6]), torch.tensor([17, 12])
    padded_q = torch.cat([query, torch.full((2, 4, 3), math.nan)], 1)
    padded_p = torch.cat([points, torch.full((2, 5, 3), 1e3)], 1)
    padded_q[1, 6:] = math.inf
    padded_p[1, 12:] = -7.0
    out = knn_points(
        padded_q, padded_p, 3, query_lengths=q_len, point_lengths=p_len, backend=backend
    )
    for b in range(2):
        ref = knn_points(query[b : b + 1, : q_len[b]], points[b : b + 1, : p_len[b]], 3)
        assert torch.equal(out.idx[b, : q_len[b]], ref.idx[0])
        torch.testing.assert_close(out.dists[b, : q_len[b]], ref.dists[0], rtol=0, atol=0)
    # padded query rows: idx 0, dists 0, documented
    assert out.idx[1, 6:].eq(0).all() and out.dists[1, 6:].eq(0).all()
    assert out.idx[0, 9:].eq(0).all()
    assert out.idx.lt(p_len[:, None, None]).all()


def test_knn_points_naive_padding_rule_matches():
    query, points = _cloud(2, 5), _cloud(2, 8, seed=1)
    lengths = dict(query_lengths=torch.tensor([5, 3]), point_lengths=torch.tensor([8, 4]))
    fast = knn_points(query, points, 2, **lengths)
    slow = knn_points_naive(query, points, 2, **lengths)
    assert torch.equal(fast.idx, slow.idx)
    torch.testing.assert_close(fast.dists, slow.dists)


def test_knn_points_gradients_reach_query_and_points():
    query = _cloud(1, 6).requires_grad_()
    points = _cloud(1, 9, seed=1).requires_grad_()
    fast = knn_points(query, points, 3, backend="kdtree").dists.sum()
    slow = knn_points_naive(query, points, 3).dists.sum()
    grads = torch.autograd.grad(fast, (query, points))
    expected = torch.autograd.grad(slow, (query, points))
    for got, want in zip(grads, expected, strict=True):
        torch.testing.assert_close(got, want)
    assert grads[1].abs().sum() > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_knn_points_gradcheck_float64(backend):
    query = _cloud(1, 4).requires_grad_()
    points = _cloud(1, 6, seed=1).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda q, p: knn_points(q, p, 2, backend=backend).dists, (query, points)
    )


def test_knn_points_then_knn_gather_gradcheck_float64():
    query = _cloud(1, 4).requires_grad_()
    points = _cloud(1, 6, seed=1).requires_grad_()
    features = _cloud(1, 6, 2, seed=2).requires_grad_()

    def path(q, p, f):
        result = knn_points(q, p, 3)
        return knn_gather(f, result.idx) * result.dists[..., None]

    assert torch.autograd.gradcheck(path, (query, points, features))


def test_knn_points_empty_query():
    dists, idx = knn_points(torch.zeros(2, 0, 3, dtype=torch.float64), _cloud(2, 5), 2)
    assert dists.shape == (2, 0, 2) and idx.shape == (2, 0, 2)


def test_knn_points_on_meta_device_rejected_against_cpu():
    with pytest.raises(DeviceError, match="query is on meta but points is on cpu"):
        knn_points(torch.zeros(1, 3, 3, device="meta"), torch.zeros(1, 3, 3), 1)


@pytest.mark.parametrize(
    ("query", "points", "k", "kwargs", "error", "match"),
    [
        ([[0.0, 0, 0]], torch.zeros(1, 4, 3), 1, {}, DTypeError, "query must be a torch.Tensor"),
        (torch.zeros(4, 3), torch.zeros(1, 4, 3), 1, {}, ShapeError, "missing the batch"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 3, 4), 1, {}, ShapeError,
         r"same point dimension D.*points looks channels-first"),
        (torch.zeros(2, 4, 3), torch.zeros(1, 4, 3), 1, {}, ShapeError, "same batch size B; got 2"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 4, 3, dtype=torch.float64), 1, {}, DTypeError,
         "same dtype"),
        (torch.zeros(1, 4, 3, dtype=torch.int64), torch.zeros(1, 4, 3), 1, {}, DTypeError,
         "query must be a floating-point tensor"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), 0, {}, InputError, "k must be >= 1; got 0"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), 2.0, {}, InputError, "k must be an integer"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), 5, {}, InputError,
         r"k=5 is larger than the valid points available: the smallest valid cloud has 4"),
        (torch.zeros(2, 4, 3), torch.zeros(2, 6, 3), 4,
         {"point_lengths": torch.tensor([6, 3])}, InputError, r"k=4 .* smallest valid cloud has 3"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), 1, {"point_lengths": torch.tensor([5])},
         InputError, r"point_lengths must lie in \[0, 4\]"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), 1, {"query_lengths": torch.tensor([1.0])},
         DTypeError, "query_lengths must be an integer tensor"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), 1, {"query_lengths": torch.tensor([1, 2])},
         ShapeError, r"query_lengths must have shape \(1,\)"),
        (torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), 1, {"backend": "faiss"}, InputError,
         r"backend must be one of \['auto', 'kdtree', 'brute'\]"),
    ],
)  # fmt: skip
def test_knn_points_rejects_bad_input(query, points, k, kwargs, error, match):
    with pytest.raises(error, match=match):
        knn_points(query, points, k, **kwargs)


def test_knn_points_rejects_non_finite_valid_points_only():
    points = torch.zeros(1, 5, 3)
    points[0, 1, 2] = math.nan
    with pytest.raises(InputError, match=r"points contains 1 point\(s\) with non-finite"):
        knn_points(torch.zeros(1, 2, 3), points, 1)
    query = torch.zeros(1, 2, 3)
    query[0, 0, 0] = math.inf
    with pytest.raises(InputError, match="query contains 1 point"):
        knn_points(query, torch.zeros(1, 5, 3), 1)
    # the same NaN in a padded slot is fine
    points = torch.zeros(1, 5, 3)
    points[0, 4] = math.nan
    knn_points(torch.zeros(1, 2, 3), points, 1, point_lengths=torch.tensor([4]))


# --------------------------------------------------------------------------------------------
# knn_graph


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("include_self", [False, True])
def test_knn_graph_matches_naive(backend, include_self):
    points = _cloud(2, 25)
    fast = knn_graph(points, 6, include_self=include_self, backend=backend)
    slow = knn_graph_naive(points, 6, include_self=include_self)
    assert fast.shape == (2, 25, 6) and fast.dtype == torch.int64
    assert torch.equal(fast, slow)
    rows = torch.arange(25)[None, :, None]
    assert fast.eq(rows).any(-1).all() == include_self
    if include_self:
        assert torch.equal(fast[..., 0], torch.arange(25).expand(2, 25))


@pytest.mark.parametrize("backend", BACKENDS)
def test_knn_graph_excludes_self_by_index_with_duplicates(backend):
    # Five copies of one point: each copy's neighbours are the four others, by index.
    points = torch.cat([torch.zeros(1, 5, 3), torch.ones(1, 3, 3)], dim=1)
    graph = knn_graph(points, 4, backend=backend)
    for i in range(5):
        assert graph[0, i].tolist() == [j for j in range(5) if j != i]
    # rows 5..7: two copies of themselves, then two of the five tied zeros (any two)
    assert torch.equal(graph[0, 5:, :2], knn_graph_naive(points, 4)[0, 5:, :2])
    assert graph[0, 5:, 2:].lt(5).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_knn_graph_padding_never_changes_the_result(backend):
    points = _cloud(2, 30)
    lengths = torch.tensor([30, 19])
    padded = torch.cat([points, torch.full((2, 6, 3), math.nan)], dim=1)
    padded[1, 19:] = 0.5  # garbage that would be a near neighbour of everything
    graph = knn_graph(padded, 5, lengths=lengths, backend=backend)
    assert torch.equal(graph[0, :30], knn_graph(points[:1], 5)[0])
    assert torch.equal(graph[1, :19], knn_graph(points[1:, :19], 5)[0])
    assert graph[0, 30:].eq(0).all() and graph[1, 19:].eq(0).all()


def test_knn_graph_k_limit_counts_the_excluded_self():
    points = torch.rand(1, 4, 3)
    assert knn_graph(points, 3).shape == (1, 4, 3)
    assert knn_graph(points, 4, include_self=True).shape == (1, 4, 4)
    with pytest.raises(InputError, match=r"k=4 .* smallest valid cloud has 4 .* length - 1"):
        knn_graph(points, 4)
    with pytest.raises(ShapeError, match=r"points must have shape \(B, N, D\)"):
        knn_graph(torch.rand(4, 3), 2)
    with pytest.raises(InputError, match=r"lengths must lie in \[0, 4\]"):
        knn_graph(points, 2, lengths=torch.tensor([-1]))


class _LargestTensor(TorchDispatchMode):
    """Records the element count of the largest tensor any torch op creates."""

    largest = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for item in out if isinstance(out, (tuple, list)) else (out,):
            if isinstance(item, torch.Tensor):
                self.largest = max(self.largest, item.numel())
        return out


def test_knn_memory_is_bounded_at_20000_points(monkeypatch):
    """No op may create an N×N tensor at N = 20,000, k = 30, on either path.

    ``knn_graph`` with the default backend (the k-d tree on CPU) runs on the full cloud; the
    brute-force path is checked on 500 queries against the 20,000 points (the full graph
    takes seconds on 2 cores), and on a full graph of 3,000 points with a chunk budget far
    below N². The recorder itself catches a plain ``cdist``; tracemalloc watches numpy.
    """
    count = 20_000
    points = _cloud(1, count, dtype=torch.float32)
    with _LargestTensor():  # imports (pykdtree, the dispatch machinery) before measuring
        knn_graph(points[:, :100], 30)
    tracemalloc.start()  # sees numpy's buffers (the k-d tree path), not torch's
    try:
        with _LargestTensor() as recorder:
            graph = knn_graph(points, 30)
        numpy_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert graph.shape == (1, count, 30)
    assert recorder.largest <= count * 30 * 3
    assert numpy_peak < 64 * 2**20 < count * count * 4 // 16
    with _LargestTensor() as recorder:
        result = knn_points(points[:, :500], points, 30, backend="brute")
    assert result.idx.shape == (1, 500, 30)
    assert recorder.largest <= knn_module.BRUTE_CHUNK_ELEMENTS < count * count // 16

    small = points[:, :3000]
    monkeypatch.setattr(knn_module, "BRUTE_CHUNK_ELEMENTS", 1 << 18)
    with _LargestTensor() as recorder:
        graph = knn_graph(small, 30, backend="brute")
    gathered = 3000 * (30 + knn_module.BRUTE_EXTRA_CANDIDATES) * 3  # the candidates' coordinates
    assert recorder.largest <= max(1 << 18, gathered) < 3000 * 3000 // 16
    assert torch.equal(graph, knn_graph(small, 30, backend="kdtree"))
    with _LargestTensor() as recorder:
        torch.cdist(small, small).topk(30, largest=False)
    assert recorder.largest >= 3000 * 3000


# --------------------------------------------------------------------------------------------
# gathers


def test_knn_gather_matches_naive_and_is_differentiable():
    values = _cloud(2, 7, 5).requires_grad_()
    idx = torch.randint(0, 7, (2, 4, 3), generator=torch.Generator().manual_seed(0))
    out = knn_gather(values, idx)
    assert out.shape == (2, 4, 3, 5)
    torch.testing.assert_close(out, knn_gather_naive(values, idx))
    assert torch.autograd.gradcheck(lambda v: knn_gather(v, idx), (values,))
    # gradients of repeated indices add up
    grad = torch.autograd.grad(
        knn_gather(values, torch.zeros(2, 1, 3, dtype=torch.long)).sum(), values
    )[0]
    assert grad[:, 0].eq(3).all() and grad[:, 1:].eq(0).all()


def test_gather_points_matches_naive_and_is_differentiable():
    values = _cloud(2, 9, 4).requires_grad_()
    idx = torch.tensor([[8, 0, 3], [1, 1, 2]])
    out = gather_points(values, idx)
    assert out.shape == (2, 3, 4)
    torch.testing.assert_close(out, gather_points_naive(values, idx))
    assert torch.equal(out[0, 0], values[0, 8])
    assert torch.autograd.gradcheck(lambda v: gather_points(v, idx), (values,))


def test_gathers_accept_int32_indices_and_integer_values():
    values = torch.arange(12).view(1, 4, 3)
    out = gather_points(values, torch.tensor([[3, 0]], dtype=torch.int32))
    assert out.tolist() == [[[9, 10, 11], [0, 1, 2]]]


@pytest.mark.parametrize(
    ("func", "values", "idx", "error", "match"),
    [
        (knn_gather, torch.zeros(1, 4, 2), torch.zeros(1, 2, 2), DTypeError,
         r"idx must be an integer tensor \(int64\); got torch.float32"),
        (knn_gather, torch.zeros(1, 4, 2), torch.zeros(1, 2, dtype=torch.long), ShapeError,
         r"idx must have shape \(B, P, k\)"),
        (knn_gather, torch.zeros(4, 2), torch.zeros(1, 2, 2, dtype=torch.long), ShapeError,
         r"values must have shape \(B, N, C\)"),
        (knn_gather, torch.zeros(1, 4, 2), torch.full((1, 2, 2), 4), InputError,
         r"idx must index the N points of values in \[0, 3\]; got values in \[4, 4\]"),
        (gather_points, torch.zeros(1, 4, 2), torch.full((1, 2), -1), InputError,
         r"in \[0, 3\]; got values in \[-1, -1\]"),
        (gather_points, torch.zeros(2, 4, 2), torch.zeros(1, 2, dtype=torch.long), ShapeError,
         "same batch size B; got 1 and 2"),
        (gather_points, torch.zeros(1, 4, 2), torch.zeros(1, 2, 2, dtype=torch.long), ShapeError,
         r"idx must have shape \(B, S\)"),
    ],
)  # fmt: skip
def test_gathers_reject_bad_input(func, values, idx, error, match):
    with pytest.raises(error, match=match):
        func(values, idx)


# -- knn_max -----------------------------------------------------------------------------------


def test_knn_max_equals_the_gather_then_amax_and_its_oracle():
    torch.manual_seed(0)
    values = torch.randn(2, 9, 5, dtype=torch.float64)
    idx = torch.randint(0, 9, (2, 7, 4))
    expected = knn_gather(values, idx).amax(dim=2)
    torch.testing.assert_close(knn_max(values, idx), expected, rtol=0, atol=0)
    torch.testing.assert_close(knn_max_naive(values, idx), expected, rtol=0, atol=0)
    grad_values = values.clone().requires_grad_(True)
    out = knn_max(grad_values, idx)
    torch.testing.assert_close(out.detach(), expected, rtol=0, atol=0)
    assert torch.autograd.gradcheck(lambda v: knn_max(v, idx), (grad_values,), eps=1e-6)


def test_knn_max_gradient_goes_to_the_winner_and_sums_like_amax_on_ties():
    values = torch.tensor([[[1.0, 5.0], [3.0, 5.0], [2.0, 0.0]]], requires_grad=True)
    idx = torch.tensor([[[0, 1, 2], [2, 2, 0]]])  # point 2 twice in the second row
    out = knn_max(values, idx)
    torch.testing.assert_close(out, torch.tensor([[[3.0, 5.0], [2.0, 5.0]]]))
    (grad,) = torch.autograd.grad((out * torch.tensor([[[1.0, 2.0], [3.0, 4.0]]])).sum(), values)
    # channel 0: row 0's max is point 1 (1), row 1's is point 2 (3, once for its two copies);
    # channel 1: points 0 and 1 tie at 5 in row 0 (the lower j, point 0, wins), row 1: point 0
    torch.testing.assert_close(grad, torch.tensor([[[0.0, 6.0], [1.0, 0.0], [3.0, 0.0]]]))
    reference = values.detach().clone().requires_grad_(True)
    amax = knn_gather(reference, idx).amax(dim=2)
    (grad_amax,) = torch.autograd.grad(
        (amax * torch.tensor([[[1.0, 2.0], [3.0, 4.0]]])).sum(), reference
    )
    torch.testing.assert_close(grad.sum(dim=1), grad_amax.sum(dim=1))  # same total per channel


def test_knn_max_bad_input():
    with pytest.raises(DTypeError, match="floating"):
        knn_max(torch.zeros(1, 3, 2, dtype=torch.long), torch.zeros(1, 2, 2, dtype=torch.long))
    with pytest.raises(ShapeError, match="idx"):
        knn_max(torch.zeros(1, 3, 2), torch.zeros(1, 2, dtype=torch.long))
    with pytest.raises(InputError):
        knn_max(torch.zeros(1, 3, 2), torch.full((1, 2, 2), 3))
