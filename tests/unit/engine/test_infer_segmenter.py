"""``prgcn infer`` without masks: an object model's instances from a segmenter, a scene model
looking for every object it knows, and the refusals that name the arguments."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

import prgcn_modules.engine.evaluate as evaluate_module
from prgcn_modules.cli import main as prgcn
from prgcn_modules.data.bop import BopDataset
from prgcn_modules.engine.build import load_trained_model
from prgcn_modules.engine.infer import (
    bop_frame_instances,
    estimate_poses,
    run_inference,
    segmenter_instances,
)
from prgcn_modules.errors import ConfigError, InputError


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def class_masks(root, scene_id=0, im_id=0):
    """The frame's ground-truth visible masks by class ``(O, H, W)`` and the object ids."""
    bop = BopDataset(root, "test", scene_ids=[scene_id])
    frame = next(f for f in bop.frames if f.im_id == im_id)
    depth = bop.load_depth(frame)
    masks = torch.zeros(len(bop.obj_ids), *depth.shape, dtype=torch.bool)
    for instance, mask in zip(frame.instances, bop.load_masks(frame), strict=True):
        masks[bop.obj_index(instance.obj_id)] |= torch.from_numpy(mask)
    return masks, [int(o) for o in bop.obj_ids]


def oracle(masks, obj_ids, seen=None):
    """A stand-in for load_segmenter whose segmenter returns ``masks`` for any frame."""

    def load(path, *, device="cpu", what="eval.masks"):
        if seen is not None:
            seen.append((str(path), what))
        return (lambda rgb, depth, K: masks.clone()), list(obj_ids)

    return load


def frame_files(root, folder):
    rgb, depth, K, _ = bop_frame_instances(root, "test", 0, 0)
    cv2.imwrite(str(folder / "rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "depth.png"), np.round(depth * 1000).astype(np.uint16))
    camera = ",".join(str(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    return ["--rgb", str(folder / "rgb.png"), "--depth", str(folder / "depth.png"),
            "--camera", camera]  # fmt: skip


def test_a_segmenter_of_the_true_masks_gives_the_poses_of_those_masks(
    tiny_dataset, tiny_model_file, tmp_path, monkeypatch, capsys
):
    masks, obj_ids = class_masks(tiny_dataset)
    present = [o for c, o in enumerate(obj_ids) if int(masks[c].sum()) >= 50]
    assert len(present) >= 2
    seen = []
    monkeypatch.setattr(evaluate_module, "load_segmenter", oracle(masks, obj_ids, seen))
    frame = frame_files(tiny_dataset, tmp_path)
    given = []
    for obj_id in present:  # the masks, as files, in the pose model's object order
        path = tmp_path / f"mask_{obj_id}.png"
        cv2.imwrite(str(path), masks[obj_ids.index(obj_id)].numpy().astype(np.uint8) * 255)
        given += ["--mask", f"{path}={obj_id}"]
    model = str(tiny_model_file)
    assert prgcn(["infer", model, *frame, *given, "--output", str(tmp_path / "m")]) == 0
    assert prgcn(["infer", model, *frame, "--segmenter", "oracle-run",
                  "--output", str(tmp_path / "s")]) == 0, capsys.readouterr().err  # fmt: skip
    assert seen == [("oracle-run", "--segmenter")]
    printed = capsys.readouterr().out
    for o in set(obj_ids) - set(present):
        pixels = int(masks[obj_ids.index(o)].sum())
        assert f"obj {o} (segmenter oracle-run): not_found (mask of {pixels} pixels)" in printed
    by_mask = json.loads((tmp_path / "m" / "poses.json").read_text())
    by_segmenter = json.loads((tmp_path / "s" / "poses.json").read_text())
    assert [i["obj_id"] for i in by_segmenter["instances"]] == present
    for ours, theirs in zip(by_segmenter["instances"], by_mask["instances"], strict=True):
        assert (ours["R"], ours["t"], ours["score"]) == (theirs["R"], theirs["t"], theirs["score"])
        assert ours["mask"].startswith("segmenter oracle-run: ")
        written = cv2.imread(ours["mask"].split(": ", 1)[1], cv2.IMREAD_UNCHANGED)
        assert np.array_equal(written > 0, masks[obj_ids.index(ours["obj_id"])].numpy())
    absent = sorted(set(obj_ids) - set(present))
    assert sorted(i["obj_id"] for i in by_segmenter["skipped"]) == absent
    assert all(i["reason"] == "not_found" for i in by_segmenter["skipped"])
    assert by_segmenter["files"]["masks"] == str(tmp_path / "s" / "masks")
    assert sorted(p.name for p in (tmp_path / "s" / "masks").iterdir()) == [
        f"obj_{o:06d}.png" for o in present
    ]  # nothing else: no temporary file left behind


def test_segmenter_instances_keep_the_big_enough_masks(tiny_dataset, tiny_model_file, monkeypatch):
    _, state, _ = load_trained_model(tiny_model_file)
    masks, obj_ids = class_masks(tiny_dataset)
    rgb, depth, K, _ = bop_frame_instances(tiny_dataset, "test", 0, 0)
    monkeypatch.setattr(evaluate_module, "load_segmenter", oracle(masks, obj_ids))
    sizes = {o: int(masks[c].sum()) for c, o in enumerate(obj_ids)}
    cut = sorted(v for v in sizes.values() if v)[0] + 1  # just above the smallest object
    instances, missing = segmenter_instances("run", state["objects"], rgb, depth, K,
                                             min_mask_pixels=cut)  # fmt: skip
    assert [i.obj_id for i in instances] == [o for o in obj_ids if sizes[o] >= cut]
    assert {m["obj_id"]: m["pixels"] for m in missing} == {
        o: sizes[o] for o in obj_ids if sizes[o] < cut
    }
    assert all(i.source == "segmenter run" for i in instances)
    with pytest.raises(InputError, match="min_mask_pixels must be an integer >= 1; got 0"):
        segmenter_instances("run", state["objects"], rgb, depth, K, min_mask_pixels=0)


def test_the_refusals_name_the_arguments(tiny_dataset, tiny_model_file, tmp_path, monkeypatch):
    rgb, depth, K, instances = bop_frame_instances(tiny_dataset, "test", 0, 0)
    frame = dict(rgb=rgb, depth=depth, K=K, output_dir=tmp_path / "out")
    with pytest.raises(InputError, match=r"object model \('prgcn'\).*--mask FILE=OBJ.*--segmenter"):
        run_inference(tiny_model_file, **frame)
    with pytest.raises(InputError, match=r"--mask FILE=OBJ\) or a segmenter .*not both"):
        run_inference(tiny_model_file, **frame, instances=instances, segmenter="run")
    masks, obj_ids = class_masks(tiny_dataset)
    other = [*obj_ids[:-1], 999]
    monkeypatch.setattr(evaluate_module, "load_segmenter", oracle(masks, other))
    pattern = (rf"--segmenter run knows objects \[{', '.join(map(str, sorted(other)))}\] but "
               rf"the pose model knows \[{', '.join(map(str, obj_ids))}\]")  # fmt: skip
    with pytest.raises(InputError, match=pattern):
        run_inference(tiny_model_file, **frame, segmenter="run")
    assert not (tmp_path / "out" / "poses.json").exists()
    model, state, config = load_trained_model(tiny_model_file)
    with pytest.raises(InputError, match=r"instances is None.*--mask FILE=OBJ.*--segmenter SEG"):
        estimate_poses(model, state["objects"], rgb, depth, K, None, num_points=100)
    monkeypatch.undo()
    with pytest.raises(ConfigError, match=r"--segmenter: segmenter .* has no semantic head"):
        run_inference(tiny_model_file, **frame, segmenter=tiny_model_file)


def test_the_cli_says_both_ways_for_an_object_model(
    tiny_dataset, tiny_model_file, tmp_path, capsys
):
    frame = frame_files(tiny_dataset, tmp_path)
    assert prgcn(["infer", str(tiny_model_file), *frame, "--output", str(tmp_path / "o")]) == 2
    error = capsys.readouterr().err
    assert "--mask FILE=OBJ" in error and "--segmenter SEG" in error


class FrameOracle(torch.nn.Module):
    """A scene model that predicts one frame's true labels and offsets at its pixels."""

    def __init__(self, sample, num_objects):
        from prgcn_modules.adapters.pvn3d import PVN3DPoseModel

        super().__init__()
        tiny = {"sa_npoints": (64, 32, 16, 8), "texture_pyramid_channels": 16,
                "texture_psp_channels": 32, "texture_up_channels": (), "k": 8}  # fmt: skip
        self.host = PVN3DPoseModel(num_objects, **tiny)
        self.sample, self.num_objects = sample, num_objects
        self.row = {int(pixel): row for row, pixel in enumerate(sample.choose)}

    batch_kind = "scene"

    def forward_batch(self, batch):
        from prgcn_modules.adapters.pvn3d import PVN3DOutput

        rows = torch.tensor([self.row[int(c)] for c in batch["choose"][0]])
        labels = torch.from_numpy(self.sample.labels)[rows]
        segmentation = torch.nn.functional.one_hot(labels, self.num_objects + 1).float() * 20
        keypoints = torch.from_numpy(self.sample.keypoint_offsets)[rows]
        centres = torch.from_numpy(self.sample.centre_offsets)[rows]
        return PVN3DOutput(keypoints[None], segmentation[None], centres[None])

    def estimate_poses(self, output, batch):
        return self.host.estimate_poses(output, batch)


def test_a_scene_model_without_masks_finds_the_frames_objects(tiny_scene_dataset):
    from prgcn_modules.adapters.pvn3d import keypoint_table

    from prgcn_modules.data.scene import SceneSampleDataset, object_keypoints
    from prgcn_modules.engine.build import object_metadata

    bop = BopDataset(tiny_scene_dataset, "train")
    frame = bop.frames[0]
    depth = bop.load_depth(frame)
    keypoints = object_keypoints(bop)
    every = SceneSampleDataset(bop, n_scene=int((depth > 0).sum()), keypoints=keypoints)[0]
    model = FrameOracle(every, len(bop.obj_ids))
    objects = object_metadata(bop)
    objects["keypoints"], objects["centres"] = keypoint_table(keypoints, bop.obj_ids)
    results, skipped = estimate_poses(
        model, objects, bop.load_rgb(frame), depth, frame.K, None, num_points=100, n_scene=2048
    )
    truth = {int(i.obj_id): i for i in frame.instances}
    assert len(bop.obj_ids) > len(truth)  # objects the frame does not hold are looked for too
    assert sorted(r.obj_id for r in results) == sorted(truth)  # found without being told
    for result in results:
        assert result.source == "scene model" and result.add is None
        np.testing.assert_allclose(result.translation, truth[result.obj_id].t, atol=1e-4)
    assert sorted(s["obj_id"] for s in skipped) == sorted(set(bop.obj_ids) - set(truth))
    assert all(s["reason"] == "not_found" for s in skipped)


def test_prgcn_infer_of_a_scene_run_needs_no_mask(tiny_scene_dataset, tmp_path, capsys):
    from prgcn_modules.adapters.pvn3d import keypoint_table

    from prgcn_modules.data.scene import object_keypoints
    from prgcn_modules.engine.build import build_model, object_metadata, open_bop
    from prgcn_modules.engine.config import load_config
    from prgcn_modules.engine.seeding import seed_everything
    from prgcn_modules.engine.train import export_model

    sets = ["model.type=pvn3d", "model.sa_npoints=[64,32,16,8]", "data.n_scene=256"]
    config = load_config(overrides=[*sets, f"data.root={tiny_scene_dataset}"])
    bop = open_bop(tiny_scene_dataset, "train", config.data)
    seed_everything(0)
    objects = object_metadata(bop)
    objects["keypoints"], objects["centres"] = keypoint_table(object_keypoints(bop), bop.obj_ids)
    run = tmp_path / "pvn3d-run"
    export_model(run / "model.pt", build_model(config, num_objects=len(bop.obj_ids)),
                 config=config, metadata={"objects": objects})  # fmt: skip
    frame = frame_files(tiny_scene_dataset, tmp_path)
    out = tmp_path / "out"
    assert prgcn(["infer", str(run), *frame, "--output", str(out)]) == 0, capsys.readouterr().err
    content = json.loads((out / "poses.json").read_text())
    listed = [i["obj_id"] for i in content["instances"]] + [i["obj_id"] for i in content["skipped"]]
    assert sorted(listed) == sorted(int(o) for o in bop.obj_ids)  # every object looked for
    assert all(i["reason"] == "not_found" for i in content["skipped"])
    assert (out / "overlay.png").is_file() and "masks" not in content["files"]
    assert prgcn(["infer", str(run), *frame, "--segmenter", str(run), "--output", str(out)]) == 2
    assert "--segmenter applies to object models" in capsys.readouterr().err
