"""The built-in plugin: the library's own registrations of every registry (modules, models,
adapters, datasets, tasks), made through the public hooks like any plugin's.

:data:`BUILTIN_PLUGIN` is the ``builtin`` entry point of the ``prgcn_modules`` group; the
loader (:mod:`prgcn_modules.plugins`) imports it by that name, as it does any plugin.
"""

from __future__ import annotations

from ..hookspecs import hookimpl
from .factories import build_dgcnn_baseline, build_prgcn, densefusion_factory, pvn3d_factory

__all__ = ["BuiltinPlugin", "BUILTIN_PLUGIN"]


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

    @hookimpl
    def prgcn_register_tasks(self, registry):
        # The built-in batch kinds: one cropped object per sample, one whole frame per sample.
        from ..engine.object_task import ObjectTask
        from .scene import SceneTask

        for task in (ObjectTask, SceneTask):
            registry.register_module(task.name, module=task)


BUILTIN_PLUGIN = BuiltinPlugin()
"""The built-in plugin object (also declared as the ``builtin`` entry point)."""
