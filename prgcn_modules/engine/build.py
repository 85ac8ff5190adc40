"""The library's own plugin: the factories behind the built-in ``model.type`` names, and the
built-in registrations of every registry (modules, models, adapters, datasets), made through
the public hooks like any plugin's.

:data:`BUILTIN_PLUGIN` is the ``builtin`` entry point of the ``prgcn_modules`` group; the
loader (:mod:`prgcn_modules.plugins`) imports it by that name, as it does any plugin. This
module sits above the rest of the engine, whose factories it registers.

The run-config helpers that used to live here are in :mod:`prgcn_modules.engine.datasets` and
:mod:`prgcn_modules.engine.models` (and are still importable from here).
"""

from __future__ import annotations

from typing import Any

import torch

from ..errors import ConfigError
from ..hookspecs import hookimpl
from .config import validate_section
from .datasets import (
    BATCH_KINDS,
    batch_kind,
    default_cache_dir,
    ensure_dataset,
    object_metadata,
    open_bop,
    open_sample_dataset,
    sample_collate,
    synth_dataset_path,
)
from .models import (
    INPUT_KEYS,
    build_model,
    check_trainable_model,
    forward_batch,
    load_trained_model,
    model_config,
    model_type,
    registered_batch_kind,
)

__all__ = [
    "build_prgcn",
    "build_dgcnn_baseline",
    "densefusion_factory",
    "pvn3d_factory",
    "BuiltinPlugin",
    "BUILTIN_PLUGIN",
    # re-exported: their homes are engine.datasets and engine.models
    "default_cache_dir",
    "synth_dataset_path",
    "ensure_dataset",
    "open_bop",
    "open_sample_dataset",
    "object_metadata",
    "model_config",
    "model_type",
    "BATCH_KINDS",
    "batch_kind",
    "registered_batch_kind",
    "sample_collate",
    "check_trainable_model",
    "INPUT_KEYS",
    "forward_batch",
    "build_model",
    "load_trained_model",
]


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
    build.batch_kind = "scene"  # type: ignore[attr-defined]
    return build


class BuiltinPlugin:
    """The library's own registrations, made through the public hooks like any plugin's."""

    @hookimpl
    def prgcn_register_modules(self, registry):
        from ..nn import (
            DGCNN,
            MMFGCN,
            PRGCN,
            PRN,
            CoordinateHead,
            EdgeConv,
            PointDiscriminator,
            PoseHead,
            ResNet18Backbone,
            TextureEncoder,
        )

        for name, cls in (
            ("prn", PRN),
            ("mmf_gcn", MMFGCN),
            ("prgcn", PRGCN),
            ("edge_conv", EdgeConv),
            ("texture_encoder", TextureEncoder),
            ("resnet18_backbone", ResNet18Backbone),
            ("pose_head", PoseHead),
            ("coordinate_head", CoordinateHead),
            ("point_discriminator", PointDiscriminator),
            ("dgcnn", DGCNN),
        ):
            registry.register_module(name, module=cls)

    @hookimpl
    def prgcn_register_models(self, registry):
        from ..adapters.densefusion import VARIANTS

        registry.register_module("prgcn", module=build_prgcn)
        registry.register_module("dgcnn-baseline", module=build_dgcnn_baseline)
        for variant in VARIANTS:  # the DenseFusion-style host and its Table 6 variants
            registry.register_module(variant, module=densefusion_factory(variant))
        from ..adapters.pvn3d import VARIANTS as PVN3D_VARIANTS

        for variant in PVN3D_VARIANTS:  # the PVN3D-style host (scene models), Table 6
            registry.register_module(variant, module=pvn3d_factory(variant))

    @hookimpl
    def prgcn_register_adapters(self, registry):
        # The built-in adapters: each name builds the wrapped host (``attach(host, ...)``).
        from ..adapters import densefusion, pvn3d

        registry.register_module("densefusion", module=densefusion.attach)
        registry.register_module("pvn3d", module=pvn3d.attach)

    @hookimpl
    def prgcn_register_datasets(self, registry):
        from ..data.bop import BopDataset
        from ..data.synth import generate_dataset

        registry.register_module("bop", module=BopDataset)
        registry.register_module("synthetic", module=generate_dataset)


BUILTIN_PLUGIN = BuiltinPlugin()
"""The built-in plugin object (also declared as the ``builtin`` entry point)."""
