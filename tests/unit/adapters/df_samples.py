"""Tiny object samples (real ``ObjectSample`` tuples, batched by the real ``collate``) and tiny
model sizes for the DenseFusion adapter tests."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from prgcn_modules.data.samples import CropBox, ObjectSample, collate
from prgcn_modules.ops import quaternion_to_matrix

NUM_POINTS = 16
NUM_OBJECTS = 3
#: DenseFusionPoseModel options small enough for a CPU test (every layer still there).
TINY = dict(
    texture_pyramid_channels=8,
    texture_psp_channels=16,
    texture_up_channels=(16,),
    num_refined=16,
    k=4,
    num_refined_samples=8,
    fused_channels=(16,),
    code_channels=(8, 16),
)
#: Smaller still, for the Trainer runs: PRN's wide layers narrowed (the texture encoder is
#: replaced by df_host.StandInPSP there).
TRAIN_TINY = dict(TINY, prn_latent_channels=32, prn_fc_channels=32, prn_code_channels=16)
SIZES = [(24, 32), (16, 24), (24, 16)]  # crop (h, w) per sample index % 3


def make_sample(index: int) -> ObjectSample:
    rng = np.random.default_rng(index)
    h, w = SIZES[index % len(SIZES)]
    q = torch.from_numpy(rng.normal(size=4))
    rotation = quaternion_to_matrix(q / q.norm()).numpy().astype(np.float32)
    translation = np.array([0.0, 0.0, 0.5], np.float32) + rng.normal(0, 0.02, 3).astype(np.float32)
    model_points = rng.uniform(-0.04, 0.04, (24, 3)).astype(np.float32)
    gt_points = rng.uniform(-0.04, 0.04, (32, 3)).astype(np.float32) @ rotation.T + translation
    target = model_points @ rotation.T + translation
    points = (target[:NUM_POINTS] + rng.normal(0, 0.002, (NUM_POINTS, 3))).astype(np.float32)
    return ObjectSample(
        rgb_crop=rng.uniform(0, 1, (3, h, w)).astype(np.float32),
        choose=rng.choice(h * w, NUM_POINTS, replace=False).astype(np.int64),
        points=points,
        model_points=model_points,
        target=target.astype(np.float32),
        gt_points=gt_points.astype(np.float32),
        rotation=rotation,
        translation=translation,
        obj_index=index % NUM_OBJECTS,
        obj_id=1 + index % NUM_OBJECTS,
        symmetric=index % NUM_OBJECTS == 1,
        diameter=0.1,
        scene_id=0,
        im_id=index,
        crop_box=CropBox(0, h, 0, w),
        num_valid=h * w,
    )


class TinySamples(Dataset):
    def __init__(self, size: int = 8):
        self.size = size

    def __len__(self):
        return self.size

    def __getitem__(self, index):
        return make_sample(index)


def build(variant="densefusion", seed=0, *, real_texture=False, **options):
    """A tiny DenseFusionPoseModel; ``real_texture``: the PSPNet-ResNet18 TextureEncoder (narrow
    head) as ``cnn``, else a one-layer stand-in and a narrow PRN (fast enough for many tests)."""
    from df_host import StandInPSP
    from prgcn_modules.adapters.densefusion import DenseFusionPoseModel

    torch.manual_seed(seed)
    if real_texture:
        return DenseFusionPoseModel(NUM_OBJECTS, NUM_POINTS, variant=variant, **{**TINY, **options})
    return DenseFusionPoseModel(
        NUM_OBJECTS,
        NUM_POINTS,
        variant=variant,
        texture_encoder=StandInPSP(),
        **{**TRAIN_TINY, **options},
    )


def batch_of(indices):
    """The collated batch of the samples ``make_sample(i)`` for ``i`` in ``indices``."""
    return collate([make_sample(i) for i in indices])
