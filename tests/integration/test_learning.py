"""PR-GCN learns poses on generated frames: ADD(-S) < 0.1 d rises well above the trivial baseline.

Seeded and small, so it runs in the default suite: the demo-size model with the learning
settings of ``prgcn demo`` (crops resized to 32², dense coordinates + rigid fit, each point's
vote for the origin, coordinate weight 10, each point's colour in the fusion and at the head,
the MMF-GCN global feature, Adam 1e-3 with warm-up and cosine decay) trains for a fixed
number of steps on the object samples of 4 generated scenes and is scored on the same frames,
unaugmented, beside the trivial baseline (centroid of the points, the training split's mean
rotation). This test says the model can learn the task from its data — it fits poses the
baseline cannot; generalisation to unseen scenes within a CPU budget is what ``prgcn demo``
measures and reports (docs/engine.md, "Learning in a CPU budget").

Measured (2026-12-22, the 2-core machine, torch 2.13 CPU, one thread, a shared machine): 100
steps reach 26.1 % mean ADD(-S) < 0.1 d against the baseline's 1.7 % (+24.4 points). 150 steps
reached 37.2 % (+35.5 points, 2026-12-21) in 72 s with nothing else running; 100 steps are two
thirds of that time (the previous head, without votes or the colour skip, on generator version
1's textures: 30.0 % against 1.7 % in 150 steps). The threshold is about half of the gain of 100
steps: a model that learnt nothing scores at the baseline.
"""

from __future__ import annotations

import math

import pytest
import torch

from prgcn_modules.data.bop import BopDataset
from prgcn_modules.data.samples import ObjectSampleDataset, collate
from prgcn_modules.data.synth import generate_dataset
from prgcn_modules.engine.baseline import baseline_predictor, training_mean_rotations
from prgcn_modules.engine.build import forward_batch
from prgcn_modules.engine.evaluate import evaluate_predictions, model_predictor
from prgcn_modules.nn import PRGCN

STEPS = 100
BATCH = 8
#: The model's ADD(-S) < 0.1 d (mean over objects) must beat the baseline's by this many points
#: (measured: +24.4 points in 100 steps).
THRESHOLD = 12.0


@pytest.mark.slow
def test_prgcn_fits_poses_well_above_the_trivial_baseline(tmp_path):
    root = generate_dataset(
        tmp_path / "data",
        num_scenes=4,
        frames_per_scene=3,
        seed=5,
        objects_per_frame=3,
        width=320,
        height=240,
        test_scenes=0,
        progress=False,
    )
    bop = BopDataset(root, "train")
    train = ObjectSampleDataset(
        bop, num_points=100, num_model_points=200, num_gt_points=256, augment=True, seed=0
    )
    plain = ObjectSampleDataset(
        bop, num_points=100, num_model_points=200, num_gt_points=256, augment=False, seed=0
    )
    eval_batches = [collate([plain[i] for i in range(len(plain))])]
    torch.manual_seed(0)
    model = PRGCN(
        len(bop.obj_ids),
        num_refined=128,
        num_refined_samples=64,
        k=16,
        fused_channels=(256, 256),
        texture_size=32,
        head="coordinates",
        translation="offset",
        coordinate_weight=10.0,
        point_colour=True,
        colour_skip=True,
        use_prn=False,
    )
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(0)
    for step in range(STEPS):
        factor = min(1.0, (step + 1) / 20) * 0.5 * (1 + math.cos(math.pi * step / STEPS))
        for group in optimiser.param_groups:
            group["lr"] = 1e-3 * factor
        train.set_epoch(step)
        picks = torch.randint(0, len(train), (BATCH,), generator=generator).tolist()
        batch = collate([train[i] for i in picks])
        losses = model.loss(forward_batch(model.train(), batch), batch)
        optimiser.zero_grad()
        losses.total.backward()
        optimiser.step()
    learnt = evaluate_predictions(model_predictor(model.eval()), eval_batches).report
    baseline = evaluate_predictions(
        baseline_predictor(training_mean_rotations(bop)), eval_batches
    ).report
    gain = (learnt.mean.add_or_adds_accuracy - baseline.mean.add_or_adds_accuracy) * 100
    assert gain > THRESHOLD, (
        f"model {learnt.mean.add_or_adds_accuracy:.1%} vs trivial baseline "
        f"{baseline.mean.add_or_adds_accuracy:.1%}"
    )
