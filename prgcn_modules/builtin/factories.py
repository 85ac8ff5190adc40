"""The factories behind the built-in ``model.type`` names: ``prgcn``, ``dgcnn-baseline``, the
DenseFusion-style host and its variants, the PVN3D-style host and its variant.

Each is called with the run's ``model`` section (less ``type``) as keyword arguments, as any
models-registry entry is (:func:`prgcn_modules.engine.models.build_model`).
"""

from __future__ import annotations

from typing import Any

import torch

from ..engine.config import validate_section
from ..errors import ConfigError
from .scene import SceneTask

__all__ = ["build_prgcn", "build_dgcnn_baseline", "densefusion_factory", "pvn3d_factory"]


def build_prgcn(**options: Any) -> torch.nn.Module:
    """``model.type: prgcn`` — :class:`~prgcn_modules.nn.prgcn.PRGCN` from PRGCNConfig fields.

    ``options`` are :class:`~prgcn_modules.nn.prgcn.PRGCNConfig` fields (``num_objects``
    required); an unknown one is a ConfigError naming ``model.<key>`` and close matches.
    """
    from ..nn.prgcn import PRGCN, PRGCNConfig

    return PRGCN.from_config(validate_section(PRGCNConfig, options, "model"))


def build_dgcnn_baseline(**options: Any) -> torch.nn.Module:
    """``model.type: dgcnn-baseline`` — PR-GCN with a plain DGCNN in place of MMF-GCN.

    The paper's Table 5 baseline: the per-point features and the refined cloud concatenated
    into one dynamic-graph CNN (:class:`~prgcn_modules.nn.dgcnn.DGCNN`), everything else as
    :func:`build_prgcn` (``use_mmfgcn=False``; other PRGCNConfig fields as given).
    """
    from ..nn.prgcn import PRGCNConfig

    if "use_mmfgcn" in options and validate_section(PRGCNConfig, options, "model").use_mmfgcn:
        raise ConfigError(
            "model.use_mmfgcn must be false for model.type 'dgcnn-baseline' (it is the model "
            "without MMF-GCN); use model.type=prgcn for MMF-GCN"
        )
    return build_prgcn(**{**options, "use_mmfgcn": False})


def densefusion_factory(variant: str):
    """The factory of ``model.type: <variant>`` for the DenseFusion-style host and its PR-GCN
    variants (``densefusion``, ``densefusion+prn``, ``densefusion+mmfgcn``,
    ``densefusion+both``, the paper's Table 6): a
    :class:`~prgcn_modules.adapters.densefusion.DenseFusionPoseModel` from
    :class:`~prgcn_modules.adapters.densefusion.DenseFusionPoseConfig` fields."""

    def build(**options: Any) -> torch.nn.Module:
        from ..adapters.densefusion import DenseFusionPoseConfig, DenseFusionPoseModel

        options = {**options, "variant": variant}
        config = validate_section(DenseFusionPoseConfig, options, "model")
        return DenseFusionPoseModel.from_config(config)

    build.__name__ = build.__qualname__ = f"build_{variant.replace('+', '_')}"
    build.__doc__ = f"``model.type: {variant}`` (see :func:`densefusion_factory`)."
    return build


def pvn3d_factory(variant: str):
    """The factory of ``model.type: <variant>`` for the PVN3D-style host (``pvn3d``,
    ``pvn3d+mmfgcn``, the paper's Table 6): a scene model
    (:class:`~prgcn_modules.adapters.pvn3d.PVN3DPoseModel`, CPU-sized by default) from
    :class:`~prgcn_modules.adapters.pvn3d.PVN3DPoseConfig` fields. ``num_points`` (the object
    samples' size) does not apply and is dropped; the scene size is ``data.n_scene``."""

    def build(**options: Any) -> torch.nn.Module:
        from ..adapters.pvn3d import PVN3DPoseConfig, PVN3DPoseModel

        options = {key: value for key, value in options.items() if key != "num_points"}
        config = validate_section(PVN3DPoseConfig, {**options, "variant": variant}, "model")
        return PVN3DPoseModel.from_config(config)

    build.__name__ = build.__qualname__ = f"build_{variant.replace('+', '_')}"
    build.__doc__ = f"``model.type: {variant}`` (see :func:`pvn3d_factory`)."
    build.batch_kind = SceneTask.name  # type: ignore[attr-defined]
    return build
