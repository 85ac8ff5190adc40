"""prgcn_modules.data: BOP datasets in and out, object samples, synthetic scenes.

- :mod:`prgcn_modules.data.bop`: :class:`BopDataset` (reader), :class:`BopWriter`, presets
  (lm, lmo, ycbv), :func:`compute_gt_info`.
- :mod:`prgcn_modules.data.samples`: :class:`ObjectSample`, :func:`make_object_sample`,
  :func:`collate`, :class:`ObjectSampleDataset` (a torch Dataset of visible instances).
- :mod:`prgcn_modules.data.meshes_io`: mesh files (mm) ↔ trimesh (m), exact diameters.
- :mod:`prgcn_modules.data.render`: :class:`RayCastRenderer`, :func:`render_scene` (depth,
  full and visible masks, RGB by ray casting).
- :mod:`prgcn_modules.data.noise`: :func:`add_depth_noise` (the sensor-noise model).
- :mod:`prgcn_modules.data.meshes`: :func:`make_builtin_models` (procedural objects).
- :mod:`prgcn_modules.data.synth`: :func:`generate_dataset` (``prgcn synth``).
- :mod:`prgcn_modules.data.completion`: :func:`complete_dataset` (``prgcn render-depth``).
- :mod:`prgcn_modules.data.scene`: :class:`SceneSample`, :func:`make_scene_sample`,
  :func:`collate_scenes`, :class:`SceneSampleDataset`, :func:`object_keypoints` (PVN3D-style).

Names are imported on first use, so ``import prgcn_modules.data.bop`` stays light (no torch,
no renderer).
"""

from __future__ import annotations

from .._lazy import lazy_exports

_EXPORTS = {
    "BopDataset": "bop",
    "BopWriter": "bop",
    "CameraInfo": "bop",
    "DatasetPreset": "bop",
    "FrameInfo": "bop",
    "GTInfo": "bop",
    "GTInstance": "bop",
    "ObjectModel": "bop",
    "PRESETS": "bop",
    "TestTarget": "bop",
    "compute_gt_info": "bop",
    "get_preset": "bop",
    "load_models": "bop",
    "load_mesh": "meshes_io",
    "compute_diameter": "meshes_io",
    "Augmentation": "samples",
    "ObjectSample": "samples",
    "ObjectSampleDataset": "samples",
    "SampleStats": "samples",
    "collate": "samples",
    "compute_crop_box": "samples",
    "make_object_sample": "samples",
    "RayCastRenderer": "render",
    "render_scene": "render",
    "add_depth_noise": "noise",
    "make_builtin_models": "meshes",
    "generate_dataset": "synth",
    "complete_dataset": "completion",
    "ObjectKeypoints": "scene",
    "SceneSample": "scene",
    "SceneSampleDataset": "scene",
    "collate_scenes": "scene",
    "compute_keypoints": "scene",
    "make_scene_sample": "scene",
    "object_keypoints": "scene",
    "scene_points": "scene",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
