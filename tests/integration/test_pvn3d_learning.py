"""The PVN3D-style host learns to find the objects of generated frames and beats the trivial
baseline's poses on them.

Seeded and small: the engine's scene model (``model.type: pvn3d``, its CPU defaults with a
narrower RGB branch, 1,024 scene points) trains for a fixed number of steps on the whole
frames of 3 generated scenes (160 x 120, 3 objects each) and is scored on the same frames.

Measured (2026-12-22, the 2-core machine under load from other jobs, torch 2.13 CPU, one
thread; 100 steps of 2 frames, seed 0), with PointNet++ seeing its coordinates in 0.1 m units
(``point_unit``, the CPU default): the segmentation finds all 18 instances (mask IoU 54 %),
ADD(-S) < 0.1 d is 10 % and the ADD(-S) AUC 79.6 % against the trivial baseline's 0 % and
72.0 %, on its own training frames (after 80 steps: 94 % found, IoU 54 %, 20 % and 76.3 %).
The thresholds below are set with margin under these values. The test took 231 s with other
jobs loading the machine (load average 4 to 5 on 2 cores); it trains 100 steps where its former
version (PointNet++ in metres, 181 s) trained 160.
"""

from __future__ import annotations

import math

import pytest
import torch
from prgcn_modules.adapters.pvn3d import PVN3DPoseModel

from prgcn_modules.data.bop import BopDataset
from prgcn_modules.data.scene import SceneSampleDataset, collate_scenes
from prgcn_modules.data.synth import generate_dataset
from prgcn_modules.engine.baseline import baseline_predictor, training_mean_rotations
from prgcn_modules.engine.build import object_metadata
from prgcn_modules.engine.evaluate import evaluate_scene_model

STEPS = 100
BATCH = 2
N_SCENE = 1024
#: the share of the instances whose object the segmentation must find (measured 1.0: 18 of 18)
FOUND_RATE = 0.9
#: the segmentation's mean IoU over the instances (measured 0.54)
MASK_IOU = 0.35
#: ADD(-S) AUC over the trivial baseline's (measured 0.796 against 0.720)
AUC_MARGIN = 0.03


@pytest.fixture
def one_thread():
    """The measurement above ran on one thread; with two, float sums in another order gave 17
    of the 18 instances found and an ADD(-S) AUC of 75.8 % (the same run otherwise)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
@pytest.mark.usefixtures("one_thread")
def test_pvn3d_learns_to_find_its_objects_and_beats_the_trivial_baseline(tmp_path):
    root = generate_dataset(
        tmp_path / "data",
        num_scenes=3,
        frames_per_scene=2,
        seed=5,
        objects_per_frame=3,
        width=160,
        height=120,
        test_scenes=0,
        progress=False,
    )
    bop = BopDataset(root, "train")
    dataset = SceneSampleDataset(bop, n_scene=N_SCENE, seed=0)
    torch.manual_seed(0)
    model = PVN3DPoseModel(
        len(bop.obj_ids),
        sa_npoints=(256, 128, 64, 16),
        texture_pyramid_channels=32,
        texture_psp_channels=64,
        texture_up_channels=(64,),
    )
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(0)
    for step in range(STEPS):
        factor = min(1.0, (step + 1) / 5) * 0.5 * (1 + math.cos(math.pi * step / STEPS))
        for group in optimiser.param_groups:
            group["lr"] = 1e-3 * factor
        dataset.set_epoch(step)
        picks = torch.randint(0, len(dataset), (BATCH,), generator=generator).tolist()
        batch = collate_scenes([dataset[i] for i in picks])
        losses = model.loss(model.train().forward_batch(batch), batch)
        optimiser.zero_grad()
        losses.total.backward()
        optimiser.step()
    dataset.set_epoch(0)
    result = evaluate_scene_model(
        model,
        [collate_scenes([dataset[i] for i in range(len(dataset))])],
        objects=object_metadata(bop, num_points=200),
        baseline=baseline_predictor(training_mean_rotations(bop)),
    )
    found = 1 - result.missed / len(result.records)
    ours, baseline = result.report.mean, result.baseline.mean
    message = (
        f"found {found:.1%} of {len(result.records)} instances, mask IoU {result.mask_iou:.1%}; "
        f"ADD(-S) < 0.1 d {ours.add_or_adds_accuracy:.1%} and ADD(-S) AUC "
        f"{ours.add_or_adds_auc:.1%} against the trivial baseline's "
        f"{baseline.add_or_adds_accuracy:.1%} and {baseline.add_or_adds_auc:.1%}"
    )
    print(message)
    assert found >= FOUND_RATE, message
    assert result.mask_iou >= MASK_IOU, message
    assert ours.add_or_adds_accuracy > baseline.add_or_adds_accuracy, message
    assert ours.add_or_adds_auc > baseline.add_or_adds_auc + AUC_MARGIN, message
