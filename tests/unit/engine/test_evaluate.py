"""Evaluation on hand-made estimates: metric values, files written, and their parse-back."""

from __future__ import annotations

import csv
import json
import math

import cv2
import numpy as np
import pytest
import torch

from prgcn_modules.engine.config import EvalConfig
from prgcn_modules.engine.data import BadSample, LoadedBatch
from prgcn_modules.engine.evaluate import (
    BOP_CSV_HEADER,
    PoseEstimate,
    evaluate_model,
    evaluate_predictions,
    pose_errors,
    read_bop_results,
    write_bop_results,
    write_evaluation,
)
from prgcn_modules.errors import InputError


def _random_rotations(count, generator):
    q = torch.randn(count, 4, generator=generator, dtype=torch.float64)
    q = q / q.norm(dim=1, keepdim=True)
    w, x, y, z = q.unbind(1)
    return (
        torch.stack(
            [
                1 - 2 * (y * y + z * z),
                2 * (x * y - w * z),
                2 * (x * z + w * y),
                2 * (x * y + w * z),
                1 - 2 * (x * x + z * z),
                2 * (y * z - w * x),
                2 * (x * z - w * y),
                2 * (y * z + w * x),
                1 - 2 * (x * x + y * y),
            ],
            dim=1,
        )
        .reshape(count, 3, 3)
        .float()
    )


def make_batch(count=4, *, obj_ids=(1, 1, 5, 5), seed=0, im_offset=0):
    generator = torch.Generator().manual_seed(seed)
    model_points = (torch.rand(count, 50, 3, generator=generator) - 0.5) * 0.1
    return {
        "points": torch.rand(count, 10, 3, generator=generator),
        "model_points": model_points,
        "rotation": _random_rotations(count, generator),
        "translation": torch.rand(count, 3, generator=generator) + torch.tensor([0, 0, 0.5]),
        "obj_id": torch.tensor(obj_ids[:count]),
        "obj_index": torch.tensor([0 if o == 1 else 1 for o in obj_ids[:count]]),
        "symmetric": torch.tensor([o == 5 for o in obj_ids[:count]]),
        "diameter": torch.full((count,), 0.1),
        "scene_id": torch.full((count,), 2),
        "im_id": torch.arange(count) // 2 + im_offset,
    }


def perfect(batch):
    return batch["rotation"], batch["translation"], torch.ones(batch["rotation"].shape[0])


def test_perfect_poses_give_zero_error_and_full_accuracy():
    result = evaluate_predictions(perfect, [make_batch(), make_batch(seed=1, im_offset=2)])
    assert len(result.records) == 8
    assert all(r.add == 0.0 and r.add_s == pytest.approx(0.0, abs=1e-7) for r in result.records)
    for row in result.report.rows:
        assert row.add_or_adds_accuracy == 1.0
        assert row.adds_below == 1.0
        assert row.adds_auc == pytest.approx(1.0)
    assert [row.label for row in result.report.rows] == ["1", "5", "mean", "all"]


def test_a_translation_offset_gives_its_length_as_add_and_add_s():
    batch = make_batch()
    offset = torch.tensor([0.0, 0.006, 0.008])  # 1 cm

    def shifted(batch):
        return batch["rotation"], batch["translation"] + offset, torch.zeros(4)

    add_errors, adds_errors = pose_errors(*shifted(batch)[:2], batch)
    assert torch.allclose(add_errors, torch.full((4,), 0.01, dtype=torch.float64), atol=1e-6)
    assert torch.all(adds_errors <= add_errors + 1e-9)
    result = evaluate_predictions(shifted, [batch], config=EvalConfig(threshold_fraction=0.05))
    # 1 cm error against 0.05 x 10 cm = 5 mm: every sample fails ADD(-S), passes ADD-S < 2 cm
    assert result.report.all.add_or_adds_accuracy == 0.0
    assert result.report.all.adds_below == 1.0


def test_non_finite_estimates_count_as_misses():
    batch = make_batch()

    def diverged(batch):
        rotation = batch["rotation"].clone()
        rotation[0] = float("nan")
        return rotation, batch["translation"], torch.ones(4)

    result = evaluate_predictions(diverged, [batch])
    assert math.isinf(result.records[0].add)
    assert result.report.all.add_or_adds_accuracy == pytest.approx(0.75)


def test_skipped_samples_are_counted_and_max_samples_respected():
    loaded = [
        LoadedBatch(make_batch(), [BadSample(7, "DatasetError: no depth")]),
        LoadedBatch(None, [BadSample(8, "DatasetError: no depth"), BadSample(9, "OSError: x")]),
        LoadedBatch(make_batch(seed=3), []),
    ]
    result = evaluate_predictions(perfect, loaded, config=EvalConfig(max_samples=6))
    assert len(result.records) == 6
    assert result.skipped == 3
    assert result.skip_reasons == {"DatasetError": 2, "OSError": 1}
    with pytest.raises(InputError, match=r"no sample could be evaluated \(1 skipped"):
        evaluate_predictions(perfect, [LoadedBatch(None, [BadSample(1, "OSError: x")])])


def test_files_are_written_and_parse_back(tmp_path):
    batches = [make_batch(), make_batch(seed=1, im_offset=2)]
    result = evaluate_predictions(perfect, batches, object_names={1: "ape", 5: "can"})
    files = write_evaluation(result, tmp_path / "eval", bop_name="prgcn_lmo-test")
    assert "| 1 | ape | no | 4 |" in files["markdown"].read_text()
    with open(files["csv"], newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [row["label"] for row in rows] == ["1", "5", "mean", "all"]
    assert float(rows[-1]["add_or_adds_accuracy_pct"]) == 100.0
    data = json.loads(files["json"].read_text())
    assert data["rows"][0]["name"] == "ape"
    samples = [json.loads(line) for line in files["samples"].read_text().splitlines()]
    assert len(samples) == 8 and samples[0]["add"] == 0.0
    pngs = sorted(files["plots"].glob("*.png"))
    assert [p.name for p in pngs] == ["accuracy_obj_000001.png", "accuracy_obj_000005.png"]
    image = cv2.imread(str(pngs[0]))
    assert image is not None and image.shape[2] == 3
    assert files["bop"].name == "prgcn_lmo-test.csv"
    estimates = read_bop_results(files["bop"])
    assert len(estimates) == 8
    for estimate, original in zip(estimates, result.estimates, strict=True):
        assert (estimate.scene_id, estimate.im_id, estimate.obj_id) == (
            original.scene_id,
            original.im_id,
            original.obj_id,
        )
        np.testing.assert_allclose(estimate.rotation, original.rotation, atol=1e-6)
        np.testing.assert_allclose(estimate.translation, original.translation, atol=1e-8)
    # BOP19: the same time for every estimate of an image
    times = {}
    for estimate in estimates:
        times.setdefault((estimate.scene_id, estimate.im_id), set()).add(estimate.time_s)
    assert all(len(v) == 1 for v in times.values())


def test_bop_csv_format_is_what_the_toolkit_reads(tmp_path):
    rotation = np.arange(9, dtype=np.float64).reshape(3, 3)
    estimate = PoseEstimate(2, 7, 5, 0.5, rotation, np.array([0.1, -0.2, 0.75]), 0.031)
    path = write_bop_results(tmp_path / "x.csv", [estimate])
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(BOP_CSV_HEADER)
    fields = lines[1].split(",")
    assert fields[:4] == ["2", "7", "5", "0.500000"]
    assert [float(v) for v in fields[4].split(" ")] == list(range(9))  # row-major
    assert [float(v) for v in fields[5].split(" ")] == [100.0, -200.0, 750.0]  # millimetres
    assert float(fields[6]) == pytest.approx(0.031)
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n")
    with pytest.raises(InputError, match="must start with the header"):
        read_bop_results(bad)


def test_evaluate_model_uses_the_most_confident_pose_and_restores_train_mode():
    class Fixed(torch.nn.Module):
        def forward(self, rgb_crop, choose, points, obj_index, *, crop_sizes=None):
            batch = make_batch()
            from collections import namedtuple

            Output = namedtuple("Output", "rotation translation confidence")
            confidence = torch.tensor([[0.1, 0.9], [0.2, 0.3], [0.5, 0.4], [0.0, 0.0]])
            return Output(batch["rotation"], batch["translation"], confidence)

    batch = make_batch()
    batch["rgb_crop"] = torch.zeros(4, 3, 8, 8)
    batch["choose"] = torch.zeros(4, 10, dtype=torch.int64)
    model = Fixed().train()
    result = evaluate_model(model, [batch])
    assert model.training
    assert [e.score for e in result.estimates] == pytest.approx([0.9, 0.3, 0.5, 0.0])
    assert result.report.all.add_accuracy == 1.0


def test_a_samples_pose_does_not_depend_on_its_batch_mates(tiny_dataset, tiny_model_file):
    """A real (tiny) PR-GCN on collated test samples of different crop sizes: each sample's
    estimate in one padded batch equals its estimate in a batch of its own."""
    from prgcn_modules.data.samples import collate
    from prgcn_modules.engine.build import load_trained_model, open_bop, open_sample_dataset

    model, _, config = load_trained_model(tiny_model_file)
    bop = open_bop(tiny_dataset, "test", config.data)
    dataset = open_sample_dataset(bop, config.data, train=False, seed=0)
    samples = [dataset[i] for i in range(min(len(dataset), 6))]
    assert len({s.rgb_crop.shape for s in samples}) > 1  # the test needs different crop sizes
    together = evaluate_model(model, [collate(samples)]).estimates
    alone = evaluate_model(model, [collate([s]) for s in samples]).estimates
    for a, b in zip(together, alone, strict=True):
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-5)
        np.testing.assert_allclose(a.translation, b.translation, atol=1e-6)
        assert a.score == pytest.approx(b.score, abs=1e-6)


def test_a_densefusion_model_reports_its_estimator_beside_the_final_pose(
    tiny_dataset, tiny_model_file, tmp_path
):
    """``result.estimator`` scores the pose before the refiner (None for PR-GCN); until the
    refiner has started the final pose is the estimator's, so the two reports are equal."""
    from prgcn_modules.adapters.densefusion import DenseFusionPoseModel

    from prgcn_modules.data.samples import collate
    from prgcn_modules.engine.build import load_trained_model, open_bop, open_sample_dataset
    from prgcn_modules.engine.evaluate import compare_estimator

    prgcn, state, config = load_trained_model(tiny_model_file)
    bop = open_bop(tiny_dataset, "test", config.data)
    dataset = open_sample_dataset(bop, config.data, train=False, seed=0)
    batches = [collate([dataset[i] for i in range(min(len(dataset), 4))])]
    assert evaluate_model(prgcn, batches).estimator is None

    torch.manual_seed(0)
    model = DenseFusionPoseModel(
        len(state["objects"]["obj_ids"]),
        config.data.num_points,
        texture_pyramid_channels=8,
        texture_psp_channels=16,
        texture_up_channels=(16,),
    )
    result = evaluate_model(model, batches)
    assert result.estimator is not None and not bool(model.refining)
    assert result.estimator.to_dict() == result.report.to_dict()
    assert result.estimator_records == result.records
    files = write_evaluation(result, tmp_path / "eval", plots=False)
    assert json.loads(files["estimator_json"].read_text()) == json.loads(files["json"].read_text())
    assert files["estimator_markdown"].name == "estimator.md"
    line = compare_estimator(result.report, result.estimator)
    assert line.startswith("estimator -> final pose: mean ADD(-S) <0.1d") and "(+0.0)" in line

    model.refining.fill_(True)  # the refiner started: the final pose is the refined one
    refined = evaluate_model(model, batches)
    assert refined.estimator.to_dict() == result.report.to_dict()  # the same estimator
    assert [r.add for r in refined.records] != [r.add for r in result.records]


def test_instance_ious_by_hand():
    from prgcn_modules.engine.evaluate import instance_ious

    # one frame, 6 points; class 0 is the background. Instance 0 (object class 1) owns points
    # 0-2, instance 1 (class 0) owns points 3-4, point 5 is background.
    instance_ids = torch.tensor([[0, 0, 0, 1, 1, -1]])
    predicted = torch.tensor([[2, 2, 0, 1, 0, 2]])  # labels: class c is label c + 1
    segmentation = torch.nn.functional.one_hot(predicted, 3).float()
    rows = [(0, 0, 1), (0, 1, 0)]
    # instance 0: predicted label 2 on points {0, 1, 5}, truth {0, 1, 2}: 2 / 4
    # instance 1: predicted label 1 on {3}, truth {3, 4}: 1 / 2
    assert instance_ious(segmentation, instance_ids, rows) == pytest.approx([0.5, 0.5])
    none = torch.nn.functional.one_hot(torch.zeros(1, 6, dtype=torch.int64), 3).float()
    assert instance_ious(none, instance_ids, rows) == [0.0, 0.0]
    perfect = torch.nn.functional.one_hot(torch.tensor([[2, 2, 2, 1, 1, 0]]), 3).float()
    assert instance_ious(perfect, instance_ids, rows) == [1.0, 1.0]


def test_scene_rows_keep_only_the_bop19_targets():
    from prgcn_modules.engine.scene_scoring import _scene_rows

    batch = {
        "num_instances": torch.tensor([3, 1]),
        "obj_id": torch.tensor([[1, 5, 5], [1, 0, 0]]),
        "scene_id": torch.tensor([2, 2]),
        "im_id": torch.tensor([7, 8]),
    }
    lookup = {1: 0, 5: 1}
    assert _scene_rows(batch, lookup) == [(0, 0, 0), (0, 1, 1), (0, 2, 1), (1, 0, 0)]
    targets = {(2, 7, 5): 1, (2, 8, 1): 1}  # one of the two 5s of image 7, the 1 of image 8
    assert _scene_rows(batch, lookup, targets) == [(0, 1, 1), (1, 0, 0)]


def test_sheet_poses_say_which_estimates_pass_add_s():
    from prgcn_modules.engine.evaluate import sheet_poses

    offsets = torch.tensor([0.005, 0.02, 0.0, math.nan])  # diameter 0.1: passes below 0.01

    def shifted(batch):
        translation = batch["translation"] + torch.stack(
            [offsets, torch.zeros(4), torch.zeros(4)], dim=1
        )
        return batch["rotation"], translation, torch.ones(4)

    result = evaluate_predictions(shifted, [make_batch()], object_names={1: "ape", 5: "can"})
    frames = sheet_poses(result)
    assert list(frames) == [(2, 0), (2, 1)]  # by (scene, image), two estimates each
    poses = [p for key in frames for p in frames[key]]
    assert [p.correct for p in poses] == [True, False, True, False]
    assert [p.name for p in poses] == ["ape", "ape", "can", "can"]
    np.testing.assert_allclose(poses[0].gt_translation, make_batch()["translation"][0].numpy())
    assert not np.isfinite(poses[3].translation).all()
    assert [p.correct for key, ps in sheet_poses(result, fraction=0.3).items() for p in ps] == [
        True, True, True, False]  # fmt: skip
    result.truths.pop()
    with pytest.raises(InputError, match="4 records, 4 estimates and 3 ground truths"):
        sheet_poses(result)


def test_every_report_gets_a_contact_sheet_linked_from_report_md(
    tiny_dataset, tiny_model_file, tmp_path, recwarn
):
    import dataclasses
    import types

    from prgcn_modules.data.bop import BopDataset
    from prgcn_modules.engine.build import load_trained_model
    from prgcn_modules.engine.config import config_to_dict, load_config
    from prgcn_modules.engine.evaluate import run_evaluation, write_contact_sheet
    from prgcn_modules.engine.pictures import CORRECT, WRONG

    model, state, config = load_trained_model(tiny_model_file)
    sets = ["eval.bop19=false", "eval.batch_size=4", "eval.bop_csv=false"]

    def evaluate(folder, *more):
        run = load_config(base=config_to_dict(config), overrides=[*sets, *more])
        return run_evaluation(model=model, objects=state["objects"], config=run,
                              dataset_root=tiny_dataset, output_dir=folder, missing_ok=False,
                              print_fn=lambda _text: None)  # fmt: skip

    result = evaluate(tmp_path / "eval")
    sheet = tmp_path / "eval" / "contact_sheet.png"
    image = cv2.imread(str(sheet))
    assert image is not None and image.shape[1] == 3 * 400 + 4 * 4  # 3 frames side by side
    assert result.files["contact_sheet"] == sheet
    report = (tmp_path / "eval" / "report.md").read_text()
    assert "[contact_sheet.png](contact_sheet.png)" in report
    assert json.loads((tmp_path / "eval" / "report.json").read_text())["contact_sheet"] == (
        "contact_sheet.png"
    )
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    assert not any(r.add < 0.01 for r in result.records)  # an untrained model: all red
    assert (rgb == WRONG).all(axis=2).sum() > 100 and not (rgb == CORRECT).all(axis=2).any()
    # the same frames with perfect estimates (one a miss): green, one red-free miss, no crash
    bop = BopDataset(tiny_dataset, "test")
    perfect = dataclasses.replace(
        result,
        records=[dataclasses.replace(r, add=0.0, add_s=0.0) for r in result.records],
        estimates=[e._replace(rotation=R, translation=t)
                   for e, (R, t) in zip(result.estimates, result.truths, strict=True)],
    )  # fmt: skip
    perfect.estimates[0] = perfect.estimates[0]._replace(rotation=np.full((3, 3), np.nan))
    write_contact_sheet(perfect, bop, tmp_path / "perfect.png", frames=2)
    rgb = cv2.cvtColor(cv2.imread(str(tmp_path / "perfect.png")), cv2.COLOR_BGR2RGB)
    assert rgb.shape[1] == 2 * 400 + 3 * 4  # two frames asked for
    assert (rgb == CORRECT).all(axis=2).sum() > 100 and not (rgb == WRONG).all(axis=2).any()
    # off: eval.contact_sheet=false, or eval.plots=false (every picture, as the study sets)
    evaluate(tmp_path / "off", "eval.contact_sheet=false")
    assert not (tmp_path / "off" / "contact_sheet.png").exists()
    assert "contact_sheet" not in (tmp_path / "off" / "report.md").read_text()
    files = write_evaluation(perfect, tmp_path / "no-plots", plots=False, dataset=bop)
    assert "contact_sheet" not in files
    assert not (tmp_path / "no-plots" / "contact_sheet.png").exists()
    assert not [w for w in recwarn if "contact sheet" in str(w.message)]
    # a sheet that cannot be drawn (frames the dataset does not hold) is a warning, never a
    # lost evaluation
    other = types.SimpleNamespace(root="elsewhere", frames=[], models={})
    with pytest.raises(InputError, match=r"elsewhere holds no frame \(scene, image\) \(0, 0\)"):
        write_contact_sheet(perfect, other, tmp_path / "never.png")
    with pytest.warns(UserWarning, match="no contact sheet: InputError: the dataset"):
        files = write_evaluation(perfect, tmp_path / "wrong-data", dataset=other)
    assert "contact_sheet" not in files and files["markdown"].is_file()
    assert "contact_sheet" not in files["markdown"].read_text()
    assert not (tmp_path / "never.png").exists()
