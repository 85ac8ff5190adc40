"""A pure-PyTorch drop-in for DenseFusion's CUDA-only ``lib.knn.KNearestNeighbor``.

DenseFusion's symmetric-object loss (``lib/loss.py``, ``lib/loss_refiner.py``) matches every
predicted model point to its nearest target point with a compiled CUDA extension, the part of
that code base users most often cannot build. This class has the same call and the same
result, on the CPU or the GPU, with nothing to compile::

    knn = KNearestNeighbor(1)
    inds = knn(target.unsqueeze(0), pred.unsqueeze(0))      # (1, 3, n) and (1, 3, m)
    target = torch.index_select(target, 1, inds.view(-1) - 1)  # indices are 1-based

Use it without editing DenseFusion: call :func:`install_densefusion_knn` before DenseFusion's
``lib.loss`` is imported (it puts a ``lib.knn`` module holding this class in ``sys.modules``),
or replace the body of DenseFusion's ``lib/knn/__init__.py`` by
``from prgcn_modules.integrations.densefusion_knn import KNearestNeighbor``.

Convention (as the original): tensors are **channels-first** ``(B, D, n)`` and the returned
indices are **1-based** (``1 .. n_ref``), nearest first. The search is
:func:`prgcn_modules.ops.knn_points` (exact; a k-d tree on the CPU, chunked brute force on the
GPU); ties between equally distant points may pick another index than the CUDA kernel, never
another distance.
"""

from __future__ import annotations

import sys
import types

import torch

from .._validation import check_positive_int, check_tensor, format_shape
from ..errors import InputError, ShapeError
from ..ops import knn_points

__all__ = ["KNearestNeighbor", "install_densefusion_knn"]


class KNearestNeighbor:
    """``KNearestNeighbor(k)(ref, query)``: the ``k`` nearest ``ref`` columns of each query.

    Args:
        k: neighbours per query point, ``1 <= k <= n_ref``.

    Shapes (``__call__`` / ``forward``):
        - ref: ``(B, D, n_ref)`` reference points, channels-first (cast to float32 as the
          original does)
        - query: ``(B, D, n_query)`` query points, same ``B`` and ``D``
        - output: ``(B, k, n_query)`` int64, **1-based** indices into ``ref``'s last dimension,
          nearest first; on ``query``'s device. Not differentiable (as the original).
    """

    def __init__(self, k: int) -> None:
        self.k = check_positive_int(k, "k")

    def __repr__(self) -> str:
        return f"KNearestNeighbor(k={self.k})"

    def __call__(self, ref: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        return self.forward(ref, query)

    def forward(self, ref: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        ref = check_tensor(ref, "ref")
        query = check_tensor(query, "query")
        for name, value in (("ref", ref), ("query", query)):
            if value.ndim != 3:
                raise ShapeError(
                    f"{name} must have shape (B, D, n) (channels-first, as DenseFusion's knn); "
                    f"got {format_shape(value.shape)}"
                )
        if ref.shape[:2] != query.shape[:2]:
            raise ShapeError(
                f"ref and query must share B and D: ref (B, D, n_ref), query (B, D, n_query); "
                f"got ref {format_shape(ref.shape)} and query {format_shape(query.shape)}"
            )
        if self.k > ref.shape[2]:
            raise InputError(
                f"k={self.k} is larger than the {ref.shape[2]} reference point(s) of ref "
                f"{format_shape(ref.shape)}"
            )
        with torch.no_grad():
            points = ref.detach().float().to(query.device).transpose(1, 2).contiguous()
            queries = query.detach().float().transpose(1, 2).contiguous()
            idx = knn_points(queries, points, self.k).idx  # (B, n_query, k), 0-based
        return idx.transpose(1, 2).contiguous() + 1  # (B, k, n_query), 1-based


def install_densefusion_knn(module_name: str = "lib.knn") -> types.ModuleType:
    """Make ``import lib.knn`` (DenseFusion's ``from .knn import KNearestNeighbor``) give this.

    Puts a module named ``module_name`` holding :class:`KNearestNeighbor` into
    ``sys.modules`` (replacing one already there) and sets it as the ``knn`` attribute of its
    parent package when that is imported. Call it before DenseFusion's ``lib.loss`` and
    ``lib.loss_refiner`` are imported.

    Returns:
        The module that now answers to ``module_name``.
    """
    if not isinstance(module_name, str) or not module_name or module_name.startswith("."):
        raise InputError(f"module_name must be an absolute module name; got {module_name!r}")
    module = types.ModuleType(module_name, "prgcn_modules' CPU drop-in for DenseFusion's knn")
    module.KNearestNeighbor = KNearestNeighbor
    sys.modules[module_name] = module
    parent, _, child = module_name.rpartition(".")
    if parent and parent in sys.modules:
        setattr(sys.modules[parent], child, module)
    return module
