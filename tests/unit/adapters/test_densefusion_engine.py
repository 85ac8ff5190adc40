"""DenseFusionPoseModel keeps the engine's model contract: every variant's shapes and a
training step at B = 1 and B > 1, batch independence, and real Trainer runs."""

from __future__ import annotations

import json

import pytest
import torch
from df_samples import (
    NUM_OBJECTS,
    NUM_POINTS,
    TINY,
    TinySamples,
    batch_of,
    build,
)
from prgcn_modules.adapters.densefusion import (
    VARIANTS,
    AdaptedDenseFusion,
    DenseFusionNet,
    DenseFusionPoseConfig,
    DenseFusionPoseModel,
)

from prgcn_modules.data.samples import collate
from prgcn_modules.engine.build import forward_batch
from prgcn_modules.engine.config import load_config
from prgcn_modules.engine.seeding import seed_everything
from prgcn_modules.engine.train import Trainer
from prgcn_modules.errors import ConfigError, InputError


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("size", [1, 3])
def test_every_variant_has_the_shapes_and_takes_a_training_step(variant, size):
    model = build(variant)
    batch = batch_of(range(size))
    output = forward_batch(model, batch)
    assert output.rotation.shape == (size, 3, 3) and output.translation.shape == (size, 3)
    assert output.point_quaternions.shape == (size, NUM_POINTS, 4)
    assert output.point_translations.shape == (size, NUM_POINTS, 3)
    assert output.confidence.shape == (size, NUM_POINTS)
    assert output.refinement is None  # the refiner has not started: the estimator's pose
    assert output.rotation is output.estimate_rotation
    has_prn = "prn" in variant or "both" in variant
    assert (output.refined is not None) == has_prn and (model.prn is not None) == has_prn
    assert (model.discriminator is not None) == has_prn
    eye = torch.eye(3).expand(size, 3, 3)
    torch.testing.assert_close(output.rotation @ output.rotation.mT, eye, atol=1e-5, rtol=0)
    losses = model.loss(output, batch)
    assert losses.total.ndim == 0 and torch.isfinite(losses.total)
    torch.testing.assert_close(losses.pose, losses.estimator + losses.refine)
    torch.testing.assert_close(losses.total, losses.pose + losses.prn)
    assert (float(losses.prn.detach()) > 0) == has_prn and float(losses.refine.detach()) == 0
    before = {k: v.clone() for k, v in model.state_dict().items()}
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses.total.backward()
    optimiser.step()
    after = model.state_dict()
    changed = {k.split(".")[0] for k, v in after.items() if not torch.equal(v, before[k])}
    assert changed == {"net"}  # the refiner waits
    assert all(p.grad is None for p in model.refiner.parameters())
    if has_prn:
        prn_keys = [k for k in before if ".prn." in f".{k}"]
        assert any(not torch.equal(before[k], model.state_dict()[k]) for k in prn_keys)
    # once started, the refiner gives the pose and trains; the estimator is frozen
    model.refining.fill_(True)
    optimiser.zero_grad(set_to_none=True)
    output = forward_batch(model, batch)
    assert output.refinement.quaternions.shape == (size, 2, 4)  # 2 refiner iterations
    losses = model.loss(output, batch)
    assert float(losses.refine.detach()) > 0 and not losses.estimator.requires_grad
    before = {k: v.clone() for k, v in model.state_dict().items()}
    losses.total.backward()
    optimiser.step()
    after = model.state_dict()
    changed = {k.split(".")[0] for k, v in after.items() if not torch.equal(v, before[k])}
    assert "refiner" in changed and "net" not in changed


def test_the_final_pose_is_the_refined_estimate():
    model = build("densefusion").eval()
    model.refining.fill_(True)  # the refiner's start condition met
    batch = batch_of(range(2))
    with torch.no_grad():
        output = forward_batch(model, batch)
    torch.testing.assert_close(output.translation, output.refinement.translation)
    best = output.confidence.argmax(1)
    torch.testing.assert_close(output.estimate_translation, output.point_translations[[0, 1], best])
    without = build("densefusion", refine_iterations=0).eval()
    with torch.no_grad():
        plain = forward_batch(without, batch)
    assert plain.refinement is None
    torch.testing.assert_close(plain.translation, plain.estimate_translation)
    assert float(without.loss(plain, batch).refine) == 0.0


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_samples_output_does_not_depend_on_its_batch_mates(variant):
    model = build(variant, real_texture=True).eval()
    mixed = batch_of([1, 0, 2, 4])  # crops 16×24, 24×32, 24×16, 16×24: padded to 24×32
    alone = batch_of([1])
    with torch.no_grad():
        a = forward_batch(model, mixed)
        b = forward_batch(model, alone)
    for name in ("rotation", "translation", "point_translations", "confidence"):
        torch.testing.assert_close(getattr(a, name)[:1], getattr(b, name), atol=1e-5, rtol=1e-4)


def test_the_engine_contract_methods():
    model = build("densefusion+both")
    batch = batch_of(range(2))
    refined = model.prn(batch["points"])
    prn_losses = model.prn_loss(refined, batch)
    assert prn_losses.loss.ndim == 0 and prn_losses.chamfer > 0
    d_loss = model.discriminator_loss(refined, batch)
    d_loss.backward()
    assert all(p.grad is None for p in model.prn.parameters())  # refined detached
    plain = build("densefusion")
    assert plain.prn is None and plain.discriminator is None
    with pytest.raises(InputError, match="needs a variant with PRN"):
        plain.prn_loss(refined, batch)
    with pytest.raises(InputError, match=r"batch is missing \['gt_points'\]"):
        without = {k: v for k, v in batch.items() if k != "gt_points"}
        model.loss(forward_batch(model, batch), without)


def test_variants_are_built_from_the_host_and_attach():
    assert isinstance(build("densefusion").net, DenseFusionNet)
    both = build("densefusion+both")
    assert isinstance(both.net, AdaptedDenseFusion) and both.host is both.net.host
    assert both.net.projection.in_features == TINY["fused_channels"][-1]
    config = DenseFusionPoseConfig(NUM_OBJECTS, NUM_POINTS, variant="densefusion+prn", **TINY)
    rebuilt = DenseFusionPoseModel.from_config(config)
    assert rebuilt.config == config
    with pytest.raises(InputError, match="variant must be one of"):
        build("densefusion+pvn3d")
    with pytest.raises(ConfigError, match=r"unknown option\(s\) \['depth'\]"):
        build("densefusion", depth=3)


def test_bf16_autocast_outputs_give_float32_losses():
    model = build("densefusion+prn", real_texture=True)
    batch = batch_of(range(2))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        output = forward_batch(model, batch)
    losses = model.loss(output, batch)
    assert losses.total.dtype == torch.float32 and torch.isfinite(losses.total)


BASE = [
    "train.batch_size=2",
    "train.prn_batch_size=2",
    "train.progress=false",
    "train.log_every_steps=1",
    "train.device=cpu",
    "train.num_threads=1",
]


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANTS)
def test_the_trainer_trains_every_variant(tmp_path, variant):
    """Three epochs of two steps: PRN-only, alternating and joint phases where PRN exists."""
    config = load_config(
        overrides=[
            *BASE,
            "train.epochs=3",
            "train.max_steps_per_epoch=2",
            "train.schedule.prn_epochs=1",
            "train.schedule.alternate_epochs=1",
            f"output_dir={tmp_path}",
        ]
    )
    seed_everything(0)
    model = build(variant, refine_margin=1.0)  # the refiner starts after the first pose step
    before = {k: v.clone() for k, v in model.state_dict().items()}
    kinds = []
    trainer = Trainer(
        config,
        model,
        TinySamples(8),
        collate_fn=collate,
        on_step_end=[lambda info: kinds.append(info.kind)],
    )
    summary = trainer.fit()
    assert summary.global_step == 6 and summary.nonfinite_steps == 0
    has_prn = model.prn is not None
    assert kinds == (["prn", "prn", "prn", "pose", "joint", "joint"] if has_prn else ["joint"] * 6)
    assert {"total", "pose", "estimator", "refine"} <= set(summary.last_losses)
    if has_prn:
        assert "discriminator" in summary.last_losses
    after = model.state_dict()
    assert bool(after["refining"])
    for part in ("net.", "refiner."):
        assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith(part))
    records = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["event"] for r in records].count("step") == 6
