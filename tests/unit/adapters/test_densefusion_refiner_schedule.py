"""DenseFusionPoseModel's refiner schedule (DenseFusion's tools/train.py): the refiner waits
until the EMA of the training distance is below refine_margin, then takes over with the
estimator frozen; lr and w decay once below decay_margin; the state lives in buffers."""

from __future__ import annotations

import math
import re

import pytest
import torch
from df_samples import (
    TinySamples,
    batch_of,
    build,
)
from prgcn_modules.adapters.densefusion import DenseFusionPoseModel

from prgcn_modules.data.samples import collate
from prgcn_modules.engine.build import forward_batch
from prgcn_modules.engine.checkpoint import load_module_state
from prgcn_modules.engine.config import load_config
from prgcn_modules.engine.train import Trainer, learning_rate_factor
from prgcn_modules.errors import InputError

SCHEDULE_KEYS = ("distance_ema", "distance_steps", "refining", "decayed")


def at_distance(output, batch, distance):
    """``batch`` with its target moved to the estimator's pose plus a translation of length
    ``distance`` (no symmetric object): the loss's best distance is exactly ``distance``."""
    offset = torch.tensor([0.6, 0.0, 0.8]) * distance
    posed = batch["model_points"] @ output.estimate_rotation.detach().mT
    target = posed + output.estimate_translation.detach()[:, None] + offset
    return {**batch, "target": target, "symmetric": torch.zeros_like(batch["symmetric"])}


def test_the_refiner_changes_nothing_before_its_margin_then_takes_over():
    model = build(distance_momentum=0.0)  # the EMA is the last batch's distance
    batch = batch_of(range(3))
    output = forward_batch(model, batch)
    assert output.refinement is None
    assert torch.equal(output.rotation, output.estimate_rotation)
    assert torch.equal(output.translation, output.estimate_translation)
    losses = model.loss(output, batch)
    assert float(losses.refine) == 0.0
    assert float(model.distance_ema) > model.config.refine_margin  # an untrained estimator
    assert not bool(model.refining)
    losses.total.backward()
    assert all(p.grad is None for p in model.refiner.parameters())
    assert any(p.grad is not None for p in model.net.parameters())
    model.zero_grad(set_to_none=True)

    # the same forward with the target on the estimate: distance 0 < margin
    output = forward_batch(model, batch)
    assert output.refinement is None  # loss() has not seen the distance yet
    model.loss(output, at_distance(output, batch, 0.0))
    assert bool(model.refining)

    output = forward_batch(model, batch)
    assert output.refinement is not None
    assert not torch.allclose(output.rotation, output.estimate_rotation)
    losses = model.loss(output, batch)
    assert float(losses.refine.detach()) > 0 and not losses.estimator.requires_grad
    losses.total.backward()
    assert all(p.grad is None for p in model.net.parameters())
    assert all(p.grad is not None for p in model.refiner.parameters())


def test_the_switch_follows_the_hand_computed_ema_and_happens_once():
    model = build(distance_momentum=0.5, refine_margin=0.013, decay_margin=0.03)
    batch = batch_of(range(2))
    # distances 0.05, 0.02, 0, 0, 0.2 → EMA 0.05, 0.035, 0.0175, 0.00875, 0.104375
    expected = [
        (0.05, False, False),
        (0.035, False, False),
        (0.0175, True, False),  # below decay_margin 0.03, above refine_margin 0.013
        (0.00875, True, True),
        (0.104375, True, True),  # back above both margins: neither flag goes back
    ]
    for step, (distance, (ema, decayed, refining)) in enumerate(
        zip([0.05, 0.02, 0.0, 0.0, 0.2], expected, strict=True), start=1
    ):
        was_refining = bool(model.refining)
        output = forward_batch(model, batch)
        assert (output.refinement is not None) == was_refining  # decided before this step
        model.loss(output, at_distance(output, batch, distance))
        assert float(model.distance_ema) == pytest.approx(ema, abs=1e-6), step
        assert int(model.distance_steps) == step
        assert (bool(model.decayed), bool(model.refining)) == (decayed, refining), step
    model.eval()  # evaluation losses do not move the schedule
    output = forward_batch(model, batch)
    model.loss(output, at_distance(output, batch, 0.5))
    assert float(model.distance_ema) == pytest.approx(0.104375, abs=1e-6)


def test_a_non_finite_distance_does_not_move_the_schedule():
    model = build(refine_margin=1.0)
    model._observe_distance(torch.tensor(float("nan")))  # a diverged step's distance
    assert int(model.distance_steps) == 0 and float(model.distance_ema) == 0.0
    assert not bool(model.refining)


def test_decay_scales_w_and_the_learning_rate_factor():
    model = build(decay_margin=0.02)
    batch = batch_of(range(2))
    output = forward_batch(model, batch)
    far = at_distance(output, batch, 0.05)
    assert model.lr_factor == 1.0 and model.confidence_weight == pytest.approx(0.015)
    before = model.loss(output, far).estimator  # EMA 0.05 (the first batch)
    assert not bool(model.decayed) and float(model.distance_ema) == pytest.approx(0.05)
    model.distance_ema.fill_(0.016)  # next: 0.9 · 0.016 + 0.1 · 0.05 = 0.0194 < 0.02
    after = model.loss(output, far).estimator  # still the undecayed w in this step
    assert float(model.distance_ema) == pytest.approx(0.0194, abs=1e-6)
    torch.testing.assert_close(after, before)
    assert bool(model.decayed) and not bool(model.refining)
    assert model.lr_factor == 0.3 and model.confidence_weight == pytest.approx(0.0045)
    decayed = model.loss(output, far).estimator
    # L = mean(e c) − w · mean(log c): w 0.015 → 0.0045 adds 0.0105 · mean(log c)
    mean_log_c = torch.log(output.confidence.detach()).mean()
    torch.testing.assert_close(decayed - before, 0.0105 * mean_log_c, rtol=1e-4, atol=1e-7)


def test_the_trainer_multiplies_the_models_lr_factor(tmp_path):
    config = load_config(
        overrides=[
            "train.batch_size=2",
            "train.epochs=2",
            "train.device=cpu",
            "train.progress=false",
            f"output_dir={tmp_path}",
        ]
    )
    model = build()
    trainer = Trainer(config, model, TinySamples(4), collate_fn=collate)
    optim = config.train.optim
    base = learning_rate_factor(
        optim, epoch=0, global_step=0, epochs=2, total_steps=trainer.total_steps()
    )
    trainer._update_learning_rate(0, 0.0)
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(optim.lr * base)
    model.decayed.fill_(True)
    trainer._update_learning_rate(0, 0.0)
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(optim.lr * base * 0.3)


def test_the_frozen_estimator_is_in_eval_mode_and_keeps_its_statistics():
    model = build("densefusion+prn", real_texture=True, distance_momentum=0.0).train()
    norms = [m for m in model.host.cnn.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert norms and all(m.training for m in norms)
    batch = batch_of(range(2))
    output = forward_batch(model, batch)
    model.loss(output, at_distance(output, batch, 0.0))
    assert bool(model.refining)
    assert not any(m.training for m in norms)  # frozen at the switch
    model.train()  # the Trainer calls this after every validation
    assert model.training and model.refiner.training and model.discriminator.training
    assert not any(m.training for e in model.estimator_modules() for m in e.modules())
    stats = [m.running_mean.clone() for m in norms]
    forward_batch(model, batch)
    assert all(torch.equal(m.running_mean, s) for m, s in zip(norms, stats, strict=True))


def test_the_schedule_survives_a_state_dict_and_an_old_one_loads_as_not_started():
    model = build(decay_margin=1.0, refine_margin=1.0)
    batch = batch_of(range(2))
    output = forward_batch(model, batch)
    model.loss(output, at_distance(output, batch, 0.004))
    assert bool(model.refining) and bool(model.decayed)
    state = model.state_dict()
    assert set(SCHEDULE_KEYS) <= set(state)
    restored = build(seed=1)
    restored.load_state_dict(state)
    assert bool(restored.refining) and bool(restored.decayed) and restored.lr_factor == 0.3
    assert float(restored.distance_ema) == pytest.approx(0.004, abs=1e-6)
    assert int(restored.distance_steps) == 1

    old = {k: v for k, v in state.items() if k not in SCHEDULE_KEYS}  # before the schedule
    restored.load_state_dict(old)  # strict
    assert not bool(restored.refining) and not bool(restored.decayed)
    assert int(restored.distance_steps) == 0 and restored.lr_factor == 1.0
    assert forward_batch(restored.eval(), batch).refinement is None
    again = build(seed=2)
    again.refining.fill_(True)
    load_module_state(again, DenseFusionPoseModel.upgrade_state_dict(old), name="model",
                      source="old")  # fmt: skip
    assert not bool(again.refining)
    torch.testing.assert_close(again.state_dict()["refiner.conv1_r.weight"],
                               state["refiner.conv1_r.weight"])  # fmt: skip


def test_without_a_refiner_the_schedule_never_freezes_the_estimator():
    model = build(refine_iterations=0, refine_margin=1.0, decay_margin=1.0)
    batch = batch_of(range(2))
    output = forward_batch(model, batch)
    model.loss(output, at_distance(output, batch, 0.0))
    assert not bool(model.refining) and bool(model.decayed)
    losses = model.loss(forward_batch(model, batch), batch)
    assert losses.estimator.requires_grad


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("refine_margin", 0.0),
        ("refine_margin", -0.013),
        ("refine_margin", math.nan),
        ("decay_margin", math.inf),
        ("decay_margin", "0.016"),
        ("decay_rate", 0.0),
        ("decay_rate", 1.5),
        ("distance_momentum", 1.0),
        ("distance_momentum", -0.1),
    ],
)
def test_bad_schedule_values_are_refused_naming_the_field(field, value):
    with pytest.raises(InputError, match=rf"^{field} must .*; got {re.escape(repr(value))}$"):
        build(**{field: value})
