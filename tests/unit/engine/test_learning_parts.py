"""The learning instruments: trivial baseline, learning-rate schedule, validation curves."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from engine_standin import TinyDataset, TinyModel, collate

from prgcn_modules.engine.baseline import (
    baseline_predictor,
    mean_rotation,
    training_mean_rotations,
)
from prgcn_modules.engine.config import OptimConfig, load_config
from prgcn_modules.engine.curves import format_curves, plot_learning_curves, read_curves
from prgcn_modules.engine.evaluate import compare_to_baseline, evaluate_predictions
from prgcn_modules.engine.seeding import seed_everything
from prgcn_modules.engine.train import WARMUP_SHARE, Trainer, learning_rate_factor
from prgcn_modules.errors import ConfigError, InputError, ShapeError
from prgcn_modules.ops import quaternion_to_matrix


def _rotations(count, seed=0, spread=0.3):
    gen = torch.Generator().manual_seed(seed)
    q = torch.tensor([1.0, 0, 0, 0]) + spread * torch.randn(count, 4, generator=gen)
    return quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True)).double()


# ------------------------------------------------------------------ baseline


def test_mean_rotation_of_copies_and_of_symmetric_pairs():
    R = _rotations(1, seed=1)[0]
    torch.testing.assert_close(mean_rotation(R.expand(5, 3, 3)), R)
    axis = torch.tensor([0.0, 0.6, 0.8])
    K = torch.tensor([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    turn = torch.linalg.matrix_exp(0.4 * K.double())
    pair = torch.stack([R @ turn, R @ turn.T])  # ±0.4 rad about one axis: the mean is R
    torch.testing.assert_close(mean_rotation(pair), R, atol=1e-6, rtol=0)  # R: float32-made


def test_mean_rotation_minimises_the_chordal_distance():
    rotations = _rotations(20, seed=2, spread=0.5)
    mean = mean_rotation(rotations)
    assert abs(float(torch.linalg.det(mean)) - 1) < 1e-10
    cost = ((rotations - mean) ** 2).sum()
    for other in _rotations(50, seed=3, spread=0.05):
        assert float(((rotations - mean @ other) ** 2).sum()) >= float(cost) - 1e-9


def test_mean_rotation_bad_input():
    with pytest.raises(ShapeError, match="rotations must have shape"):
        mean_rotation(torch.zeros(0, 3, 3))
    with pytest.raises(InputError, match="finite"):
        mean_rotation(torch.full((2, 3, 3), float("nan")))


def test_training_mean_rotations_per_object_in_class_order():
    R1, R2 = _rotations(2, seed=4)
    frame = lambda *instances: SimpleNamespace(instances=instances)  # noqa: E731
    inst = lambda obj, R: SimpleNamespace(obj_id=obj, R=R.numpy())  # noqa: E731
    bop = SimpleNamespace(
        obj_ids=(7, 3, 9), frames=[frame(inst(3, R1), inst(7, R2)), frame(inst(3, R1))]
    )
    means = training_mean_rotations(bop)
    assert means.shape == (3, 3, 3) and means.dtype == torch.float32
    torch.testing.assert_close(means[0], R2.float(), atol=1e-6, rtol=0)  # obj 7
    torch.testing.assert_close(means[1], R1.float(), atol=1e-6, rtol=0)  # obj 3
    torch.testing.assert_close(means[2], torch.eye(3))  # obj 9 never seen: identity


def test_baseline_predictor_centroid_and_rotation_table():
    table = _rotations(2, seed=5).float()
    points = torch.randn(2, 6, 3)
    batch = {"points": points, "obj_index": torch.tensor([1, 0]), "lengths": torch.tensor([6, 3])}
    R, t, score = baseline_predictor(table)(batch)
    torch.testing.assert_close(R, table[[1, 0]])
    torch.testing.assert_close(t[0], points[0].mean(0))
    torch.testing.assert_close(t[1], points[1, :3].mean(0))
    assert score.tolist() == [1.0, 1.0]
    with pytest.raises(InputError, match="obj_index must lie in"):
        baseline_predictor(table)({"points": points, "obj_index": torch.tensor([2, 0])})
    with pytest.raises(ShapeError, match="mean_rotations must have shape"):
        baseline_predictor(torch.zeros(3, 3))


def _batch(count=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    model = (torch.rand(count, 50, 3, generator=gen) - 0.5) * 0.1
    R = _rotations(count, seed=seed).float()
    t = torch.tensor([0, 0, 0.7]) + 0.01 * torch.randn(count, 3, generator=gen)
    return {
        "model_points": model,
        "rotation": R,
        "translation": t,
        "points": model @ R.transpose(1, 2) + t[:, None],
        "obj_index": torch.tensor([0, 1, 0, 1][:count]),
        "obj_id": torch.tensor([1, 2, 1, 2][:count]),
        "symmetric": torch.zeros(count, dtype=torch.bool),
        "diameter": torch.full((count,), 0.17),
    }


def test_evaluation_scores_the_baseline_on_the_same_samples_and_compares():
    batch = _batch()
    exact = lambda b: (b["rotation"], b["translation"], torch.ones(len(b["rotation"])))  # noqa: E731
    far = lambda b: (  # noqa: E731
        b["rotation"], b["translation"] + 0.5, torch.ones(len(b["rotation"]))
    )
    result = evaluate_predictions(exact, [batch], baseline=far)
    assert result.report.mean.add_or_adds_accuracy == 1.0
    assert result.baseline.mean.add_or_adds_accuracy == 0.0
    assert result.baseline.mean.n == result.report.mean.n == 4
    text = compare_to_baseline(result.report, result.baseline)
    assert "beats the trivial baseline by 100.0 points" in text
    same = compare_to_baseline(result.baseline, result.baseline)
    assert "has NOT learnt" in same
    # a preset with published results adds them, labelled as another setting; others do not
    assert "Published" not in text and "Published" not in compare_to_baseline(
        result.report, result.baseline, preset="ycbv"
    )
    lmo = compare_to_baseline(result.report, result.baseline, preset="lmo")
    assert lmo.startswith(text)
    published = lmo[len(text) :]
    assert "a different setting" in published and "for reference only" in published
    assert "PR-GCN (Zhou et al., ICCV 2021, Table 3) 65.0" in published
    assert "PVN3D (same table) 63.2" in published
    assert "This run: 100.0." in published  # the model's own mean ADD(-S) AUC, exact poses


# ------------------------------------------------------------------ learning-rate schedule


def test_learning_rate_factor_warmup_cosine_and_budget():
    optim = OptimConfig(schedule="cosine", warmup_steps=10)
    f = lambda step, **kw: learning_rate_factor(  # noqa: E731
        optim, epoch=0, global_step=step, epochs=5, total_steps=100, **kw
    )
    assert f(0) == pytest.approx(0.1 * 0.5 * (1 + math.cos(0)))
    assert f(9) == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.09)))
    assert f(50) == pytest.approx(0.5)
    assert f(100) == pytest.approx(0.0)
    # a time budget: the larger share wins
    assert f(10, elapsed=75.0, budget=100.0) == pytest.approx(0.5 * (1 + math.cos(0.75 * math.pi)))
    assert f(80, elapsed=10.0, budget=100.0) == pytest.approx(0.5 * (1 + math.cos(0.8 * math.pi)))


def test_learning_rate_warmup_ends_by_the_clock_for_a_slow_budgeted_run():
    # A run that takes 4 s a step in a 200 s budget: warm-up over 40 steps would last 160 s,
    # the whole run. WARMUP_SHARE (5 %) of the budget ends it at 10 s whatever the step count.
    optim = OptimConfig(schedule="cosine", warmup_steps=40)
    f = lambda step, elapsed: learning_rate_factor(  # noqa: E731
        optim, epoch=0, global_step=step, epochs=5, total_steps=10_000, elapsed=elapsed,
        budget=200.0,
    )
    assert WARMUP_SHARE == 0.05
    cosine = lambda share: 0.5 * (1 + math.cos(math.pi * share))  # noqa: E731
    assert f(0, 4.0) == pytest.approx(max(1 / 40, 4.0 / 10.0) * cosine(0.02))  # 0.4: the clock
    assert f(2, 10.0) == pytest.approx(cosine(0.05))  # full rate after 10 s, 3 steps
    assert f(30, 120.0) == pytest.approx(cosine(0.6))
    # a fast run: the steps end the warm-up first (40 steps in 2 s)
    assert f(39, 2.0) == pytest.approx(cosine(0.01))
    assert f(19, 1.0) == pytest.approx(0.5 * cosine(0.005))  # max(20/40, 1/10)
    # no budget: steps alone, as before
    assert learning_rate_factor(
        optim, epoch=0, global_step=3, epochs=5, total_steps=100
    ) == pytest.approx(0.1 * cosine(0.03))


def test_learning_rate_factor_step_schedule_by_epoch_or_by_budget():
    optim = OptimConfig()  # the paper's: x0.3 at half the epochs
    f = lambda epoch, **kw: learning_rate_factor(  # noqa: E731
        optim, epoch=epoch, global_step=0, epochs=10, total_steps=100, **kw
    )
    assert [f(e) for e in (0, 4, 5, 9)] == pytest.approx([1, 1, 0.3, 0.3])
    assert f(0, elapsed=49.0, budget=100.0) == pytest.approx(1.0)
    assert f(0, elapsed=51.0, budget=100.0) == pytest.approx(0.3)
    with pytest.raises(ConfigError, match="train.optim.schedule must be one of"):
        learning_rate_factor(
            OptimConfig(schedule="linear"), epoch=0, global_step=0, epochs=1, total_steps=1
        )


# ------------------------------------------------------------------ validation and curves

BASE = [
    "train.epochs=3",
    "train.batch_size=4",
    "train.prn_batch_size=6",
    "train.progress=false",
    "train.log_every_steps=1",
    "train.device=cpu",
]


def test_trainer_sets_the_rate_and_validates_every_epoch(tmp_path):
    config = load_config(
        overrides=[
            *BASE,
            f"output_dir={tmp_path}",
            "train.optim.schedule=cosine",
            "train.optim.warmup_steps=2",
        ]
    )
    seed_everything(0)
    calls = []

    def validate(model):
        calls.append(model.training)
        return {"ADD(-S) < 0.1d": 0.1 * len(calls)}

    trainer = Trainer(config, TinyModel(), TinyDataset(), collate_fn=collate, validate=validate)
    trainer.fit()
    assert len(calls) == 3  # once per epoch
    assert trainer.model.training  # back in training mode after each validation
    lines = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    vals = [line for line in lines if line["event"] == "val"]
    assert [v["epoch"] for v in vals] == [0, 1, 2]
    assert [v["metrics"]["ADD(-S) < 0.1d"] for v in vals] == pytest.approx([0.1, 0.2, 0.3])
    rates = [line["lr"] for line in lines if line["event"] == "step"]
    assert rates[0] == pytest.approx(0.5 * 1e-4 * 0.5 * (1 + math.cos(0)))  # warm-up 1/2
    assert rates[-1] < 0.2 * max(rates)  # the cosine decays to the end of the run
    assert all("samples_seen" in line for line in lines if line["event"] == "step")


def test_curves_read_format_and_plot(tmp_path):
    log = tmp_path / "metrics.jsonl"
    records = [{"event": "baseline", "metrics": {"ADD(-S) < 0.1d": 0.05}}]
    for step in range(1, 5):
        records.append(
            {"event": "step", "samples_seen": 8 * step, "losses": {"total": 1.0 / step}}
        )
    records.append({"event": "val", "samples_seen": 32, "metrics": {"ADD(-S) < 0.1d": 0.4}})
    log.write_text("\n".join(json.dumps(r) for r in records) + "\n")
    curves = read_curves(log)
    assert curves.samples == [8, 16, 24, 32]
    assert curves.losses["total"] == pytest.approx([1, 0.5, 1 / 3, 0.25])
    assert "pose" not in curves.losses  # parts never logged are left out
    assert curves.val == {"ADD(-S) < 0.1d": [0.4]} and curves.baseline["ADD(-S) < 0.1d"] == 0.05
    table = format_curves(curves)
    assert "| 32 | 40.0 |" in table and "| trivial baseline | 5.0 |" in table
    png = plot_learning_curves(log, tmp_path / "curves.png")
    assert png is not None and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert np.isfinite(curves.losses["total"]).all()
