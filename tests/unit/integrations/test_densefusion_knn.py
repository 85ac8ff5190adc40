"""The DenseFusion ``lib.knn`` drop-in: the original call, 1-based indices, a naive twin, and
DenseFusion-style code importing it in place of the CUDA extension."""

from __future__ import annotations

import sys
import textwrap

import pytest
import torch
from prgcn_modules.integrations.densefusion_knn import KNearestNeighbor, install_densefusion_knn

from prgcn_modules.errors import DTypeError, InputError, ShapeError


def knn_1based_naive(ref: torch.Tensor, query: torch.Tensor, k: int) -> torch.Tensor:
    """(B, k, Q) 1-based: for every query column, the k nearest ref columns by plain loops."""
    B, D, n = ref.shape
    out = torch.empty(B, k, query.shape[2], dtype=torch.int64)
    for b in range(B):
        for q in range(query.shape[2]):
            distances = [
                sum((float(query[b, d, q]) - float(ref[b, d, i])) ** 2 for d in range(D))
                for i in range(n)
            ]
            order = sorted(range(n), key=lambda i: (distances[i], i))
            out[b, :, q] = torch.tensor(order[:k]) + 1
    return out


@pytest.mark.parametrize(
    ("batch", "dim", "n_ref", "n_query", "k"),
    [(1, 3, 50, 40, 1), (2, 3, 40, 9, 3), (1, 3, 6, 5, 2), (2, 5, 12, 7, 4)],
    ids=["densefusion", "kdtree-k3", "tiny", "features"],
)
def test_matches_the_naive_twin(batch, dim, n_ref, n_query, k):
    generator = torch.Generator().manual_seed(n_ref + k)
    ref = torch.rand(batch, dim, n_ref, generator=generator)
    query = torch.rand(batch, dim, n_query, generator=generator)
    inds = KNearestNeighbor(k)(ref, query)
    assert inds.shape == (batch, k, n_query) and inds.dtype == torch.int64
    assert int(inds.min()) >= 1 and int(inds.max()) <= n_ref  # 1-based
    assert torch.equal(inds, knn_1based_naive(ref, query, k))
    assert torch.equal(KNearestNeighbor(k).forward(ref.double(), query.double()), inds)


def test_densefusion_symmetric_matching_picks_each_predictions_nearest_target():
    # lib/loss.py: target (3, P) model points, pred (3, bs * num_p * P) posed predictions
    generator = torch.Generator().manual_seed(0)
    target = torch.rand(3, 60, generator=generator)
    pred = torch.rand(3, 4 * 60, generator=generator, requires_grad=True)
    knn = KNearestNeighbor(1)
    inds = knn(target.unsqueeze(0), pred.unsqueeze(0))
    assert not inds.requires_grad
    matched = torch.index_select(target, 1, inds.view(-1) - 1)  # (3, 240)
    nearest = torch.cdist(pred.detach().T, target.T).min(dim=1)
    torch.testing.assert_close((matched - pred.detach()).norm(dim=0), nearest.values)
    assert torch.equal(inds.view(-1) - 1, nearest.indices)


def test_bad_calls_are_explained():
    knn = KNearestNeighbor(2)
    with pytest.raises(ShapeError, match=r"ref must have shape \(B, D, n\).*got \(3, 10\)"):
        knn(torch.rand(3, 10), torch.rand(1, 3, 4))
    with pytest.raises(
        ShapeError,
        match=r"ref and query must share B and D.*\(1, 3, 10\).*"
        r"\(1, 4, 5\)",
    ):
        knn(torch.rand(1, 3, 10), torch.rand(1, 4, 5))
    with pytest.raises(InputError, match=r"k=2 is larger than the 1 reference point"):
        knn(torch.rand(1, 3, 1), torch.rand(1, 3, 5))
    with pytest.raises(DTypeError, match="query must be a torch.Tensor; got list"):
        knn(torch.rand(1, 3, 4), [[0.0]])
    with pytest.raises(InputError, match="k"):
        KNearestNeighbor(0)
    assert repr(KNearestNeighbor(3)) == "KNearestNeighbor(k=3)"


FAKE_DENSEFUSION = {
    "lib/__init__.py": "",
    # the original compiles a CUDA extension here; without it this import fails
    "lib/knn/__init__.py": "from lib.knn.knn_pytorch import knn_pytorch\n",
    "lib/loss.py": """
        import torch
        from .knn import KNearestNeighbor


        def symmetric_targets(target, pred):
            knn = KNearestNeighbor(1)
            inds = knn(target.unsqueeze(0), pred.unsqueeze(0))
            return torch.index_select(target, 1, inds.view(-1) - 1)
    """,
}


@pytest.fixture
def densefusion_tree(tmp_path, monkeypatch):
    for relative, text in FAKE_DENSEFUSION.items():
        path = tmp_path / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for name in [n for n in sys.modules if n == "lib" or n.startswith("lib.")]:
        del sys.modules[name]


def test_densefusion_code_runs_without_its_cuda_extension(densefusion_tree):
    with pytest.raises(ModuleNotFoundError, match="lib.knn.knn_pytorch"):
        import lib.loss  # noqa: F401
    for name in [n for n in sys.modules if n == "lib" or n.startswith("lib.")]:
        del sys.modules[name]
    module = install_densefusion_knn()
    import lib.loss
    from lib import knn

    assert sys.modules["lib.knn"] is module and knn is module
    assert lib.loss.KNearestNeighbor is KNearestNeighbor
    target, pred = torch.rand(3, 30), torch.rand(3, 90)
    matched = lib.loss.symmetric_targets(target, pred)
    nearest = torch.cdist(pred.T, target.T).argmin(dim=1)
    torch.testing.assert_close(matched, target[:, nearest])


def test_install_after_the_package_sets_its_attribute(densefusion_tree):
    import lib

    module = install_densefusion_knn()
    assert lib.knn is module and lib.knn.KNearestNeighbor is KNearestNeighbor


def test_install_refuses_a_relative_name():
    with pytest.raises(InputError, match="module_name must be an absolute module name"):
        install_densefusion_knn(".knn")
