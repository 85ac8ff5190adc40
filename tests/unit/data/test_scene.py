"""Scene samples (PVN3D-style): FPS keypoints per mesh (deterministic, cached), labels and
offsets that agree with the masks and poses they came from, skip-and-count, collate, Dataset."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
import trimesh

from prgcn_modules.data.bop import BopDataset
from prgcn_modules.data.samples import SampleStats
from prgcn_modules.data.scene import (
    SCENE_COLLATE_KEYS,
    SceneSample,
    SceneSampleDataset,
    collate_scenes,
    compute_keypoints,
    make_scene_sample,
    object_keypoints,
    scene_points,
)
from prgcn_modules.errors import InputError, ShapeError
from prgcn_modules.ops import backproject


@pytest.fixture(scope="module")
def bop(tiny_scene_dataset, tmp_path_factory):
    # a private copy: the keypoint cache is written beside models_info.json
    root = tmp_path_factory.mktemp("scene-copy") / "tiny"
    shutil.copytree(tiny_scene_dataset, root)
    return BopDataset(root, "train")


def _frame_sample(bop, frame_index=0, n_scene=600, seed=0, keypoints=None):
    frame = bop.frames[frame_index]
    keypoints = keypoints or object_keypoints(bop)
    inst = frame.instances
    return make_scene_sample(
        bop.load_rgb(frame),
        bop.load_depth(frame),
        frame.K,
        bop.load_masks(frame),
        np.array([i.R for i in inst]),
        np.array([i.t for i in inst]),
        obj_indices=[bop.obj_index(i.obj_id) for i in inst],
        obj_ids=[i.obj_id for i in inst],
        keypoints=np.array([keypoints[i.obj_id].keypoints for i in inst]),
        centres=np.array([keypoints[i.obj_id].centre for i in inst]),
        rng=np.random.default_rng(seed),
        n_scene=n_scene,
        scene_id=frame.scene_id,
        im_id=frame.im_id,
    )


def test_compute_keypoints_on_the_surface_spread_and_deterministic():
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    box.apply_translation((0.01, -0.02, 0.005))
    first = compute_keypoints(box, num_keypoints=8, seed=1)
    again = compute_keypoints(box, num_keypoints=8, seed=1)
    assert first.keypoints.shape == (8, 3) and first.keypoints.dtype == np.float32
    np.testing.assert_array_equal(first.keypoints, again.keypoints)
    np.testing.assert_allclose(first.centre, [0.01, -0.02, 0.005], atol=1e-7)
    # on the surface: one coordinate at a face of the box
    half = np.array([0.05, 0.03, 0.02])
    local = np.abs(first.keypoints - first.centre)
    assert (np.abs(local - half).min(axis=1) < 1e-6).all()
    # FPS from the centre on a box picks its corners first: all 8 distinct octants
    octants = {tuple(v) for v in np.sign(first.keypoints - first.centre).astype(int)}
    assert len(octants) == 8
    with pytest.raises(InputError, match="num_keypoints must be an integer >= 1"):
        compute_keypoints(box, num_keypoints=0)


def test_object_keypoints_are_cached_beside_models_info(bop):
    result = object_keypoints(bop)
    assert sorted(result) == list(bop.obj_ids)
    path = bop.models_dir / "keypoints_fps8_n5000_seed0.json"
    data = json.loads(path.read_text())
    obj = bop.obj_ids[0]
    np.testing.assert_allclose(data[str(obj)]["keypoints"], result[obj].keypoints, atol=1e-7)
    data[str(obj)]["centre"] = [9.0, 9.0, 9.0]  # the cache is what a second call reads
    path.write_text(json.dumps(data))
    assert object_keypoints(bop)[obj].centre.tolist() == [9.0, 9.0, 9.0]
    path.write_text("{broken")  # a broken cache is recomputed and rewritten
    np.testing.assert_array_equal(object_keypoints(bop)[obj].centre, result[obj].centre)
    assert json.loads(path.read_text())[str(obj)]["centre"] == result[obj].centre.tolist()


def test_labels_and_offsets_agree_with_the_masks_and_poses(bop):
    frame = bop.frames[0]
    keypoints = object_keypoints(bop)
    sample = _frame_sample(bop, keypoints=keypoints)
    assert isinstance(sample, SceneSample)
    masks = bop.load_masks(frame)
    depth = bop.load_depth(frame)
    height, width = depth.shape
    assert sample.points.shape == (600, 3) and sample.keypoint_offsets.shape == (600, 8, 3)
    # points are the back-projected chosen pixels
    cloud = backproject(torch.from_numpy(depth), torch.from_numpy(frame.K)).numpy()
    np.testing.assert_allclose(sample.points, cloud.reshape(-1, 3)[sample.choose], atol=1e-6)
    assert (depth.reshape(-1)[sample.choose] > 0).all()
    np.testing.assert_allclose(
        sample.colours, bop.load_rgb(frame).reshape(-1, 3)[sample.choose] / 255, atol=1e-6
    )
    on_object = 0
    for i, (inst, mask) in enumerate(zip(frame.instances, masks, strict=True)):
        mine = mask.reshape(-1)[sample.choose]
        on_object += int(mine.sum())
        assert (sample.instance_ids[mine] == i).all()
        assert (sample.labels[mine] == bop.obj_index(inst.obj_id) + 1).all()
        kp_cam = keypoints[inst.obj_id].keypoints @ inst.R.T + inst.t
        votes = sample.points[mine, None, :] + sample.keypoint_offsets[mine]
        np.testing.assert_allclose(votes, np.broadcast_to(kp_cam, votes.shape), atol=1e-5)
        centre_cam = inst.R @ keypoints[inst.obj_id].centre + inst.t
        np.testing.assert_allclose(
            sample.points[mine] + sample.centre_offsets[mine],
            np.broadcast_to(centre_cam, (int(mine.sum()), 3)),
            atol=1e-5,
        )
        np.testing.assert_allclose(sample.rotation[i], inst.R, atol=1e-6)
        np.testing.assert_allclose(sample.translation[i], inst.t, atol=1e-6)
    assert on_object > 0
    background = sample.labels == 0
    assert background.sum() == 600 - on_object
    assert (sample.instance_ids[background] == -1).all()
    assert not sample.keypoint_offsets[background].any()
    assert not sample.centre_offsets[background].any()
    assert sample.num_valid == int((depth > 0).sum()) and height * width >= sample.num_valid


def test_scene_points_take_every_valid_pixel_when_n_scene_is_large(bop):
    frame = bop.frames[1]
    depth = bop.load_depth(frame)
    rgb = bop.load_rgb(frame)
    valid = int((depth > 0).sum())
    choose, points, colours, count = scene_points(
        rgb, depth, frame.K, rng=np.random.default_rng(0), n_scene=valid + 7
    )
    assert count == valid and choose.shape == (valid + 7,)
    np.testing.assert_array_equal(choose[:valid], np.flatnonzero(depth > 0))
    np.testing.assert_array_equal(choose[valid:], choose[:7])  # wrap padding
    again = scene_points(rgb, depth, frame.K, rng=np.random.default_rng(0), n_scene=500)
    other = scene_points(rgb, depth, frame.K, rng=np.random.default_rng(1), n_scene=500)
    assert np.all(np.diff(again[0]) > 0) and not np.array_equal(again[0], other[0])


def test_too_few_points_is_skipped_and_counted(bop):
    frame = bop.frames[0]
    stats = SampleStats()
    empty = np.zeros((120, 160), dtype=np.float32)
    result = make_scene_sample(
        bop.load_rgb(frame), empty, frame.K, [], np.zeros((0, 3, 3)), np.zeros((0, 3)),
        obj_indices=[], obj_ids=[], keypoints=np.zeros((0, 8, 3)), centres=np.zeros((0, 3)),
        rng=np.random.default_rng(0), stats=stats,
    )  # fmt: skip
    assert result is None and stats.skipped["too_few_points"] == 1 and stats.produced == 0


def test_make_scene_sample_errors(bop):
    frame = bop.frames[0]
    args = (bop.load_rgb(frame), bop.load_depth(frame), frame.K, [np.zeros((120, 160), bool)])
    common = dict(rng=np.random.default_rng(0), obj_indices=[0], obj_ids=[1])
    with pytest.raises(ShapeError, match=r"keypoints must have shape \(1, K, 3\)"):
        make_scene_sample(
            *args, np.eye(3)[None], np.zeros((1, 3)), keypoints=np.zeros((2, 8, 3)),
            centres=np.zeros((1, 3)), **common,
        )  # fmt: skip
    with pytest.raises(ShapeError, match=r"masks\[0\] must be an \(H, W\)"):
        make_scene_sample(
            *args[:3], [np.zeros((120, 160), np.uint8)], np.eye(3)[None], np.zeros((1, 3)),
            keypoints=np.zeros((1, 8, 3)), centres=np.zeros((1, 3)), **common,
        )  # fmt: skip
    with pytest.raises(InputError, match="n_scene must be an integer >= 1"):
        scene_points(args[0], args[1], args[2], rng=np.random.default_rng(0), n_scene=0)


def test_collate_scenes_pads_images_and_instances(bop):
    first = _frame_sample(bop, 0, n_scene=300)
    second = _frame_sample(bop, 1, n_scene=300)
    # a smaller image with fewer instances: crop the second frame, drop an instance
    small = second._replace(
        rgb=second.rgb[:, :100, :150].copy(),
        choose=(second.choose % 150) + (second.choose // 160 % 100) * 150,
        rotation=second.rotation[:1], translation=second.translation[:1],
        obj_index=second.obj_index[:1], obj_id=second.obj_id[:1],
        keypoints=second.keypoints[:1], centres=second.centres[:1],
    )  # fmt: skip
    batch = collate_scenes([first, small])
    assert tuple(batch) == SCENE_COLLATE_KEYS
    assert batch["rgb"].shape == (2, 3, 120, 160)
    assert batch["image_size"].tolist() == [[120, 160], [100, 150]]
    rows, cols = small.choose // 150, small.choose % 150
    assert torch.equal(batch["choose"][1], torch.from_numpy(rows * 160 + cols))
    flat = batch["rgb"][1].reshape(3, -1)[:, batch["choose"][1]].T
    np.testing.assert_array_equal(flat.numpy(), small.rgb.reshape(3, -1)[:, small.choose].T)
    count = first.obj_index.shape[0]
    assert batch["num_instances"].tolist() == [count, 1]
    assert batch["obj_index"][1, 1:].eq(-1).all()
    assert torch.equal(batch["rotation"][1, 1:], torch.eye(3).expand(count - 1, 3, 3))
    assert batch["keypoint_offsets"].shape == (2, 300, 8, 3)
    assert batch["labels"].dtype == torch.int64 and batch["points"].dtype == torch.float32
    with pytest.raises(InputError, match="at least one SceneSample"):
        collate_scenes([])
    with pytest.raises(ShapeError, match="choose must have one shape"):
        collate_scenes([first, _frame_sample(bop, 1, n_scene=200)])


def test_dataset_indexes_frames_and_counts_the_bad_ones(bop, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(bop.root, root)
    frame = bop.frames[0]
    scene_dir = root / frame.scene_dir.relative_to(bop.root)
    (scene_dir / "mask_visib" / f"{frame.im_id:06d}_000000.png").unlink()
    dataset = SceneSampleDataset(BopDataset(root, "train"), n_scene=256)
    assert len(dataset) == len(bop.frames) - 1
    assert dataset.index_stats.skipped["no_mask"] == 1
    sample = dataset[0]
    assert sample.points.shape == (256, 3) and sample.im_id == bop.frames[1].im_id
    np.testing.assert_array_equal(dataset[0].choose, sample.choose)  # pure in (seed, epoch, index)
    dataset.set_epoch(1)
    assert not np.array_equal(dataset[0].choose, sample.choose)
    assert "1 frames" in repr(dataset)
    with pytest.raises(IndexError, match="out of range"):
        dataset[5]


def test_a_read_only_models_folder_only_warns(bop, monkeypatch):
    import prgcn_modules.io as io_module

    def refuse(path, text, **kwargs):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(io_module, "atomic_write_text", refuse)
    with pytest.warns(UserWarning, match="could not cache the keypoints"):
        result = object_keypoints(bop, num_keypoints=4)
    assert all(kp.keypoints.shape == (4, 3) for kp in result.values())
    assert not (bop.models_dir / "keypoints_fps4_n5000_seed0.json").exists()
