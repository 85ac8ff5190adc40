"""Inference: input readers, overlay drawing, and poses from a real (tiny) model."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from prgcn_modules.engine.build import load_trained_model
from prgcn_modules.engine.infer import (
    InstanceMask,
    PoseResult,
    bop_frame_instances,
    box_corners,
    draw_overlay,
    estimate_poses,
    read_depth,
    read_intrinsics,
    read_mask,
    read_rgb,
    run_inference,
)
from prgcn_modules.errors import DatasetError, InputError, ShapeError

K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])


def _objects():
    return {
        "obj_ids": [3],
        "names": ["box"],
        "diameters": [0.1],
        "symmetric": [False],
        "min_corner": torch.tensor([[-0.02, -0.02, -0.02]]),
        "extents": torch.tensor([[0.04, 0.04, 0.04]]),
        "points": torch.zeros(1, 1, 3),  # a single point at the object origin
    }


def test_box_corners_are_the_eight_bit_patterns():
    corners = box_corners(np.array([0.0, 0, 0]), np.array([1.0, 2, 3]))
    assert corners.shape == (8, 3)
    assert corners[0].tolist() == [0, 0, 0] and corners[7].tolist() == [1, 2, 3]
    assert corners[5].tolist() == [1, 0, 3]  # bits x=1, y=0, z=1


def test_overlay_draws_at_the_projected_pose():
    rgb = np.zeros((120, 160, 3), dtype=np.uint8)
    pose = PoseResult(3, "box", np.eye(3), np.array([0.01, 0.0, 0.5]), 0.9)
    image = draw_overlay(rgb, K, [pose], _objects(), mode="points")
    u, v = 500 * 0.01 / 0.5 + 80, 60  # (90, 60)
    assert image[int(v), int(u)].any()
    assert image[5, 5].sum() == 0
    boxed = draw_overlay(rgb, K, [pose], _objects(), mode="box")
    corner_u = 500 * (0.01 - 0.02) / 0.48 + 80  # the near face's left edge at z = 0.48
    assert boxed[:, int(round(corner_u))].any()
    assert rgb.sum() == 0  # the input is not drawn on
    behind = PoseResult(3, "box", np.eye(3), np.array([0.0, 0.0, -1.0]), 0.1)
    assert draw_overlay(rgb, K, [behind], _objects()).sum() == 0  # nothing behind the camera
    with pytest.raises(InputError, match="mode must be"):
        draw_overlay(rgb, K, [pose], _objects(), mode="wire")


def test_readers(tmp_path):
    depth_mm = np.array([[1000, 0], [250, 65535]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), depth_mm)
    depth = read_depth(tmp_path / "d.png", depth_scale=0.1)
    np.testing.assert_allclose(depth, depth_mm.astype(np.float32) * 1e-4)
    np.save(tmp_path / "d.npy", np.ones((2, 2)))
    assert read_depth(tmp_path / "d.npy").dtype == np.float32
    cv2.imwrite(str(tmp_path / "bad.png"), np.zeros((2, 2), dtype=np.uint8))
    with pytest.raises(DatasetError, match="single-channel 16-bit"):
        read_depth(tmp_path / "bad.png")
    with pytest.raises(DatasetError, match="does not exist"):
        read_depth(tmp_path / "none.png")
    mask = np.zeros((3, 3), dtype=np.uint8)
    mask[1, 1] = 255
    cv2.imwrite(str(tmp_path / "m.png"), mask)
    assert read_mask(tmp_path / "m.png").sum() == 1
    cv2.imwrite(str(tmp_path / "c.png"), np.full((2, 2, 3), (255, 0, 0), dtype=np.uint8))
    assert read_rgb(tmp_path / "c.png")[0, 0].tolist() == [0, 0, 255]  # BGR file → RGB
    with pytest.raises(DatasetError, match="cannot be read"):
        read_rgb(tmp_path / "none.png")
    np.testing.assert_allclose(
        read_intrinsics("500,501,80,60"), [[500, 0, 80], [0, 501, 60], [0, 0, 1]]
    )
    (tmp_path / "camera.json").write_text(json.dumps({"fx": 1, "fy": 2, "cx": 3, "cy": 4}))
    assert read_intrinsics(str(tmp_path / "camera.json"))[1, 2] == 4
    with pytest.raises(InputError, match="fx,fy,cx,cy"):
        read_intrinsics("500,500")


def test_poses_from_a_bop_frame(tiny_dataset, tiny_model_file, tmp_path):
    rgb, depth, K_frame, instances = bop_frame_instances(tiny_dataset, "test", 0, 0)
    assert instances and all(i.rotation is not None for i in instances)
    content = run_inference(
        tiny_model_file,
        output_dir=tmp_path / "out",
        rgb=rgb,
        depth=depth,
        K=K_frame,
        instances=instances,
    )
    saved = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert saved["instances"] == content["instances"]
    assert len(saved["instances"]) + len(saved["skipped"]) == len(instances)
    for item in saved["instances"]:
        R = np.array(item["R"])
        assert R.shape == (3, 3)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
        assert len(item["t"]) == 3 and 0 <= item["score"] <= 1
        assert item["add"] >= item["add_s"] >= 0  # GT known: errors reported
    overlay = cv2.imread(str(tmp_path / "out" / "overlay.png"))
    assert overlay.shape[:2] == rgb.shape[:2]


def test_an_instances_pose_does_not_depend_on_the_other_instances(tiny_dataset, tiny_model_file):
    """Instances of one frame (crops of different sizes) estimated in one batch get the poses
    each gets alone (the first instance keeps its point selection either way)."""
    model, state, config = load_trained_model(tiny_model_file)
    rgb, depth, K_frame, instances = bop_frame_instances(tiny_dataset, "test", 0, 0)
    assert len(instances) >= 2
    for first in range(len(instances)):
        ordered = [instances[first], *instances[:first], *instances[first + 1 :]]
        kwargs = dict(num_points=config.data.num_points)
        together, _ = estimate_poses(
            model, state["objects"], rgb, depth, K_frame, ordered, **kwargs
        )
        alone, _ = estimate_poses(
            model, state["objects"], rgb, depth, K_frame, ordered[:1], **kwargs
        )
        np.testing.assert_allclose(together[0].rotation, alone[0].rotation, atol=1e-5)
        np.testing.assert_allclose(together[0].translation, alone[0].translation, atol=1e-6)
        assert together[0].score == pytest.approx(alone[0].score, abs=1e-6)


def test_estimate_poses_skips_unusable_masks_and_names_unknown_objects(
    tiny_dataset, tiny_model_file
):
    model, state, config = load_trained_model(tiny_model_file)
    rgb, depth, K_frame, instances = bop_frame_instances(tiny_dataset, "test", 0, 0)
    tiny = np.zeros_like(instances[0].mask)
    tiny[0, 0] = True
    results, skipped = estimate_poses(
        model,
        state["objects"],
        rgb,
        depth,
        K_frame,
        [instances[0], InstanceMask(tiny, instances[0].obj_id, "tiny.png")],
        num_points=config.data.num_points,
    )
    assert len(results) == 1 and results[0].obj_id == instances[0].obj_id
    assert skipped == [
        {"obj_id": instances[0].obj_id, "mask": "tiny.png", "reason": "too_few_points"}
    ]
    with pytest.raises(InputError, match="unknown object id 999"):
        estimate_poses(
            model,
            state["objects"],
            rgb,
            depth,
            K_frame,
            [InstanceMask(instances[0].mask, 999)],
            num_points=100,
        )
    with pytest.raises(ShapeError, match="must have the same height and width"):
        run_inference(
            tiny_model_file, output_dir="unused", rgb=rgb[:10], depth=depth, K=K_frame, instances=[]
        )


def test_read_camera_gives_the_stated_depth_scale(tmp_path):
    from prgcn_modules.engine.infer import read_camera

    assert read_camera("500,500,80,60").depth_scale is None
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"fx": 500, "fy": 500, "cx": 80, "cy": 60, "depth_scale": 0.1}))
    assert read_camera(str(camera)).depth_scale == 0.1
    scene = tmp_path / "scene_camera.json"
    entry = {"cam_K": [500, 0, 80, 0, 501, 60, 0, 0, 1], "depth_scale": 0.25}
    scene.write_text(json.dumps({"3": entry, "4": {**entry, "depth_scale": 0.5}}))
    read = read_camera(str(scene), im_id=4)
    assert read.depth_scale == 0.5 and read.K[1, 1] == 501
    with pytest.raises(InputError, match="name the image with --image"):
        read_camera(str(scene))
    with pytest.raises(DatasetError, match="no entry for image 7"):
        read_camera(str(scene), im_id=7)
    camera.write_text(json.dumps({"fx": 500, "fy": 500, "cx": 80, "cy": 60, "depth_scale": 0}))
    with pytest.raises(DatasetError, match="depth_scale must be > 0"):
        read_camera(str(camera))


def test_read_depth_scales_png_and_npy_alike_and_refuses_an_ambiguous_integer_npy(tmp_path):
    values = np.array([[10000, 0], [2500, 65535]], dtype=np.uint16)
    np.save(tmp_path / "d.npy", values)
    cv2.imwrite(str(tmp_path / "d.png"), values)
    for name in ("d.npy", "d.png"):
        depth = read_depth(tmp_path / name, depth_scale=0.1)  # 0.1 mm per unit
        np.testing.assert_allclose(depth, values * 1e-4, rtol=1e-6)
    with pytest.raises(DatasetError, match=r"d\.npy holds integers .* --depth-scale"):
        read_depth(tmp_path / "d.npy")
    np.save(tmp_path / "f.npy", np.full((2, 2), 0.75))
    assert read_depth(tmp_path / "f.npy")[0, 0] == pytest.approx(0.75)  # float: metres


@pytest.mark.parametrize("camera_kind", ["camera.json", "scene_camera.json"])
def test_infer_reads_a_ycbv_style_depth_scale_from_the_camera_file(
    tiny_dataset, tiny_model_file, tmp_path, monkeypatch, capsys, camera_kind
):
    """A depth PNG in units of 0.1 mm (YCB-Video) with the scale stated only in the camera
    file: the back-projected points land where the BOP frame's own depth puts them."""
    import prgcn_modules.engine.infer as infer
    from prgcn_modules.cli import main as prgcn
    from prgcn_modules.ops import backproject

    rgb, depth, K_frame, instances = bop_frame_instances(tiny_dataset, "test", 0, 0)
    cv2.imwrite(str(tmp_path / "rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    units = np.floor(depth.astype(np.float64) * 1000 / 0.1 + 0.5)
    assert units.max() < 65535
    cv2.imwrite(str(tmp_path / "depth.png"), units.astype(np.uint16))
    cv2.imwrite(str(tmp_path / "mask.png"), instances[0].mask.astype(np.uint8) * 255)
    fx, fy, cx, cy = K_frame[0, 0], K_frame[1, 1], K_frame[0, 2], K_frame[1, 2]
    if camera_kind == "camera.json":
        content = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "depth_scale": 0.1}
        extra = []
    else:
        content = {"5": {"cam_K": K_frame.reshape(-1).tolist(), "depth_scale": 0.1}}
        extra = ["--image", "5"]
    (tmp_path / camera_kind).write_text(json.dumps(content))
    seen = {}
    real = infer.run_inference

    def spy(*args, **kwargs):
        seen["depth"] = kwargs["depth"]
        return real(*args, **kwargs)

    monkeypatch.setattr(infer, "run_inference", spy)
    argv = ["infer", str(tiny_model_file), "--rgb", str(tmp_path / "rgb.png"),
            "--depth", str(tmp_path / "depth.png"), "--camera", str(tmp_path / camera_kind),
            "--mask", f"{tmp_path / 'mask.png'}={instances[0].obj_id}",
            "--output", str(tmp_path / "out"), *extra]  # fmt: skip
    assert prgcn(argv) == 0, capsys.readouterr().err
    mask = torch.from_numpy(instances[0].mask)
    K_t = torch.as_tensor(K_frame, dtype=torch.float32)
    points = backproject(torch.from_numpy(seen["depth"]), K_t)[mask]
    truth = backproject(torch.from_numpy(depth), K_t)[mask]
    torch.testing.assert_close(points, truth, atol=1e-4, rtol=0)  # within 0.1 mm
    assert float(points[:, 2].median()) == pytest.approx(float(truth[:, 2].median()), abs=1e-4)
    assert (tmp_path / "out" / "poses.json").is_file()


def test_the_overlay_outlines_the_estimate_in_its_colour_and_the_truth_in_white():
    import trimesh

    from prgcn_modules.data.meshes_io import sample_surface_points
    from prgcn_modules.engine.pictures import TRUTH, pose_silhouette

    cube = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    objects = {**_objects(), "points": torch.from_numpy(
        np.asarray(sample_surface_points(cube, 1500, seed=np.random.default_rng(0)), np.float32)
    )[None]}  # fmt: skip
    rgb = np.zeros((120, 160, 3), dtype=np.uint8)
    estimate = np.array([-0.03, -0.03, 0.5])
    truth = np.array([0.03, 0.03, 0.5])
    pose = PoseResult(3, "box", np.eye(3), estimate, 0.9, gt_rotation=np.eye(3),
                      gt_translation=truth)  # fmt: skip
    image = draw_overlay(rgb, K, [pose], objects, mode="outline")
    colour = np.array([230, 25, 75])  # the first instance's colour
    for where, ink in ((estimate, colour), (truth, np.array(TRUTH))):
        mask = pose_silhouette(np.eye(3), where, K, (120, 160), points=objects["points"][0].numpy())
        border = mask & ~(cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
        assert (image[border] == ink).all(axis=1).mean() > 0.9  # drawn on the silhouette's border
        inside = cv2.erode(mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        # an outline, not a fill (the estimate's name and score are written at its centre)
        assert inside.sum() > 50 and image[inside].any(axis=1).mean() < 0.15
    alone = draw_overlay(rgb, K, [PoseResult(3, "box", np.eye(3), estimate, 0.9)], objects,
                         mode="outline")  # fmt: skip
    assert not (alone == np.array(TRUTH)).all(axis=2).any()  # no ground truth: no white
    nan = PoseResult(3, "box", np.full((3, 3), np.nan), estimate, 0.9, gt_rotation=np.eye(3),
                     gt_translation=truth)  # fmt: skip
    drawn = draw_overlay(rgb, K, [nan], objects, mode="both")  # a diverged estimate: truth only
    assert (drawn == np.array(TRUTH)).all(axis=2).any() and not (drawn == colour).all(axis=2).any()
