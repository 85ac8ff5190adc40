"""A pure-PyTorch drop-in for DenseFusion's CUDA-only ``lib.knn.KNearestNeighbor``.

DenseFusion's symmetric-object loss (``lib/loss.py``, ``lib/loss_refiner.py``) matches every
predicted model point to its nearest target point with a compiled CUDA extension, the part of
that code base users most often cannot build. This class has the same call and the same
result, on the CPU or the GPU, with nothing to compile::

    knn = KNearestNeighbor(1)
    inds = knn(target.unsqueeze(0), pred.unsqueeze(0))      # (1, 3, n) and (1, 3, m)
    target = torch.index_select(target, 1, inds.view(-1) - 1)  # indices are 1-based

Use it without editing DenseFusion: call :func:`install_densefusion_knn` once before
DenseFusion's ``lib.loss``, ``lib.loss_refiner`` or ``tools/eval_linemod.py`` import it (their
``from lib.knn.__init__ import KNearestNeighbor`` then gets this class; the extension is never
imported), or run a DenseFusion script through this module, which calls it first::

    python -m prgcn_modules.integrations.densefusion_knn tools/eval_linemod.py --dataset_root ...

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
from .stand_ins import check_module_name, install_stand_ins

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
    """Make DenseFusion's ``lib.knn`` (and ``lib.knn.__init__``) import as this drop-in.

    After this call, every form DenseFusion uses finds :class:`KNearestNeighbor` without
    running its ``lib/knn/__init__.py`` (which imports the compiled ``knn_pytorch``):
    ``from lib.knn.__init__ import KNearestNeighbor`` (``lib/loss.py``, ``lib/loss_refiner.py``,
    ``tools/eval_linemod.py``), ``from lib.knn import KNearestNeighbor``, ``import lib.knn``.
    A ``lib.knn`` imported before is replaced (and ``lib.knn`` set to the new one). Calling it
    again is harmless. Undo with
    ``prgcn_modules.integrations.stand_ins.remove_stand_ins(module_name)``.

    Args:
        module_name: where DenseFusion's knn package lives (``lib.knn`` in every branch).

    Returns:
        The package module that now answers to ``module_name``.
    """
    module_name = check_module_name(module_name)
    package = types.ModuleType(module_name, "prgcn_modules' CPU/GPU drop-in for DenseFusion's knn")
    package.__path__ = []  # a package: `lib.knn.__init__` is a name inside it
    package.KNearestNeighbor = KNearestNeighbor
    # DenseFusion imports `lib.knn.__init__` by name: Python treats it as a submodule
    init = types.ModuleType(module_name + ".__init__", package.__doc__)
    init.KNearestNeighbor = KNearestNeighbor
    install_stand_ins({module_name: package, module_name + ".__init__": init})
    return package


if __name__ == "__main__":
    from prgcn_modules.integrations.densefusion_knn import install_densefusion_knn as _install
    from prgcn_modules.integrations.stand_ins import run_with_stand_ins

    run_with_stand_ins(_install, sys.argv[1:], "prgcn_modules.integrations.densefusion_knn")
