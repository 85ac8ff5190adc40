"""Object samples: crops, choose, points, wrap padding, skip-and-count, collate, Dataset."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import trimesh
from hypothesis import example, given
from hypothesis import strategies as st
from trimesh.ray.ray_pyembree import RayMeshIntersector

from prgcn_modules.data.bop import BopDataset, BopWriter
from prgcn_modules.data.samples import (
    COLLATE_KEYS,
    Augmentation,
    ObjectSample,
    ObjectSampleDataset,
    SampleStats,
    collate,
    compute_crop_box,
    make_object_sample,
)
from prgcn_modules.errors import DatasetError, DTypeError, InputError, ShapeError

H, W = 120, 160
K = np.array([[300.0, 0.0, 80.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]])
TABLE_Z = 0.9


def _rotation(angle: float, axis=(0.3, 1.0, 0.2)) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]


def _meshes() -> dict[int, trimesh.Trimesh]:
    big = trimesh.creation.box(extents=(0.10, 0.08, 0.06))
    small = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    tiny = trimesh.creation.box(extents=(0.004, 0.004, 0.004))
    return {1: big, 2: small, 3: tiny}


def _box_surface_distance(points: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Unsigned distance of object-frame points to the surface of a centred box."""
    q = np.abs(points) - np.asarray(extents) / 2
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(q.max(axis=1), 0)
    return np.abs(outside + inside)


def _render(instances):
    """A z-buffer by ray casting: one ray per pixel centre (integer u, v), depth = hit z.

    Returns depth (H, W) metres (the table plane at TABLE_Z behind everything), full masks
    (each mesh alone) and visible masks (nearest hit).
    """
    meshes = _meshes()
    v, u = np.mgrid[0:H, 0:W]
    pixels = np.stack([u.ravel(), v.ravel(), np.ones(H * W)], axis=1)
    directions = pixels @ np.linalg.inv(K).T  # z = 1
    origins = np.zeros_like(directions)
    depths = []
    for obj_id, R, t in instances:
        posed = meshes[obj_id].copy()
        posed.apply_transform(np.block([[R, t[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]))
        z = np.full(H * W, np.inf)
        locations, rays, _ = RayMeshIntersector(posed).intersects_location(
            origins, directions, multiple_hits=False
        )
        z[rays] = locations[:, 2]
        depths.append(z.reshape(H, W))
    stack = np.stack(depths)
    nearest = stack.min(axis=0)
    full = [np.isfinite(z) for z in depths]
    visib = [np.isfinite(z) & (z == nearest) for z in depths]
    depth = np.where(np.isfinite(nearest), nearest, TABLE_Z)
    return depth, full, visib


SCENES = {
    # scene_id: [(obj_id, R, t), ...] per frame
    1: [
        [
            (1, _rotation(0.4), np.array([0.0, 0.0, 0.6])),
            (2, _rotation(1.1), np.array([0.05, 0.03, 0.5])),
        ],
        [
            (1, _rotation(-0.7), np.array([-0.08, 0.02, 0.55])),
            (3, np.eye(3), np.array([0.1, -0.08, 0.7])),
        ],
    ],
    2: [
        [
            (2, _rotation(2.0), np.array([0.1, 0.08, 0.45])),
            (1, _rotation(0.2), np.array([-0.05, -0.03, 0.4])),
        ],
    ],
}


@pytest.fixture(scope="module")
def bop_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("samples") / "ds"
    writer = BopWriter(root)
    writer.write_camera(K, W, H)
    writer.write_models(_meshes())
    rng = np.random.default_rng(0)
    for scene_id, frames in SCENES.items():
        for im_id, instances in enumerate(frames):
            depth, full, visib = _render(instances)
            rgb = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
            writer.write_frame(
                "test",
                scene_id,
                im_id,
                rgb=rgb,
                depth=depth,
                K=K,
                instances=instances,
                masks=full,
                masks_visib=visib,
            )
        writer.finish_scene("test", scene_id)
    # a scene without depth: its instances are counted as no_depth
    writer.write_frame("test", 3, 0, rgb=rgb, depth=None, K=K, instances=SCENES[1][0])
    writer.finish_scene("test", 3)
    return root


@pytest.fixture(scope="module")
def bop(bop_root) -> BopDataset:
    return BopDataset(bop_root, "test")


def _inputs(bop, frame_index=0, instance_index=0):
    frame = bop.frames[frame_index]
    instance = frame.instances[instance_index]
    pool = np.random.default_rng(1).normal(scale=0.03, size=(40, 3))
    return dict(
        rgb=bop.load_rgb(frame),
        depth=bop.load_depth(frame),
        mask=bop.load_mask(frame, instance),
        K=frame.K,
        rotation=instance.R,
        translation=instance.t,
        model_points=pool[:30],
        surface_points=pool[30:],
        obj_id=instance.obj_id,
        scene_id=frame.scene_id,
        im_id=frame.im_id,
    )


# -- crops -------------------------------------------------------------------------------------


def test_compute_crop_box_hand_cases():
    # a 40 x 25 box: rows stay 40, cols round up to 40, centred at col (20 + 45) // 2 = 32
    assert compute_crop_box((10, 50, 20, 45), 120, 160) == (10, 50, 12, 52)
    assert compute_crop_box((10, 51, 20, 45), 120, 160) == (0, 80, 12, 52)  # 41 -> 80, shifted
    assert compute_crop_box((100, 118, 150, 160), 120, 160) == (80, 120, 120, 160)  # at the edge
    assert compute_crop_box((-30, 500, 5, 6), 120, 160) == (0, 120, 0, 40)  # capped by the image
    assert compute_crop_box((200, 230, 0, 10), 120, 160) is None  # outside
    assert compute_crop_box((0, 479, 0, 700), 480, 800).width == 680  # DenseFusion's 680 cap
    with pytest.raises(InputError, match="must be at least 40 pixels"):
        compute_crop_box((0, 5, 0, 5), 30, 160)


@given(
    row=st.integers(-50, 130),
    col=st.integers(-50, 170),
    height=st.integers(1, 200),
    width=st.integers(1, 200),
)
@example(row=0, col=0, height=120, width=160)
def test_property_crop_sides_multiple_of_40_inside_image_and_containing_the_box(
    row, col, height, width
):
    crop = compute_crop_box((row, row + height, col, col + width), H, W)
    clipped = (max(row, 0), min(row + height, H), max(col, 0), min(col + width, W))
    if clipped[1] <= clipped[0] or clipped[3] <= clipped[2]:
        assert crop is None
        return
    assert crop.height % 40 == 0 and crop.width % 40 == 0
    assert 0 <= crop.row_min < crop.row_max <= H and 0 <= crop.col_min < crop.col_max <= W
    assert crop.row_min <= clipped[0] and clipped[1] <= crop.row_max
    assert crop.col_min <= clipped[2] and clipped[3] <= crop.col_max


# -- one sample ----------------------------------------------------------------------------------


def test_sample_shapes_choose_and_points(bop):
    inputs = _inputs(bop)
    sample = make_object_sample(**inputs, rng=np.random.default_rng(0), num_points=100)
    crop = sample.crop_box
    assert crop.height % 40 == 0 and crop.width % 40 == 0
    assert sample.rgb_crop.shape == (3, crop.height, crop.width)
    assert sample.rgb_crop.dtype == np.float32 and 0 <= sample.rgb_crop.min() <= 1
    assert sample.choose.dtype == np.int64 and sample.choose.shape == (100,)
    assert (np.diff(sample.choose) > 0).all()  # distinct, row-major order
    assert sample.choose.max() < crop.height * crop.width
    rows = crop.row_min + sample.choose // crop.width
    cols = crop.col_min + sample.choose % crop.width
    assert inputs["mask"][rows, cols].all() and (inputs["depth"][rows, cols] > 0).all()
    # points are the back-projection of exactly those pixels
    z = inputs["depth"][rows, cols]
    expected = np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], 1)
    np.testing.assert_allclose(sample.points, expected, rtol=1e-6, atol=1e-7)
    # the RGB crop holds the image pixels
    np.testing.assert_allclose(
        sample.rgb_crop[:, sample.choose // crop.width, sample.choose % crop.width].T,
        inputs["rgb"][rows, cols] / 255.0,
        atol=1e-6,
    )
    assert sample.points.dtype == np.float32 and sample.points.shape == (100, 3)
    R, t = inputs["rotation"], inputs["translation"]
    np.testing.assert_allclose(sample.target, inputs["model_points"] @ R.T + t, atol=1e-6)
    np.testing.assert_allclose(sample.gt_points, inputs["surface_points"] @ R.T + t, atol=1e-6)
    np.testing.assert_allclose(sample.rotation, R, atol=1e-7)
    assert sample.num_valid > 100


def test_sample_points_lie_on_the_posed_mesh(bop):
    """The rendered depth, the writer, the reader and the sampler agree with the pose."""
    frame = bop.frames[0]
    instance = frame.instances[0]
    inputs = _inputs(bop)
    sample = make_object_sample(**inputs, rng=np.random.default_rng(0), num_points=64)
    local = (sample.points - instance.t) @ instance.R  # back to the object frame
    distance = _box_surface_distance(local, bop.models[instance.obj_id].extents)
    assert distance.max() < 1e-3  # 1 mm: depth quantisation (1 mm steps) + float32


def test_sample_wrap_padding_and_skip_and_count():
    rgb = np.zeros((H, W, 3), np.uint8)
    depth = np.full((H, W), 0.5)
    mask = np.zeros((H, W), bool)
    mask[20:26, 30:40] = True  # 60 pixels
    depth[20, 30:35] = 0  # 5 of them unmeasured: 55 valid
    common = dict(
        rgb=rgb,
        depth=depth,
        K=K,
        rotation=np.eye(3),
        translation=np.zeros(3),
        model_points=np.zeros((5, 3)),
        surface_points=np.zeros((6, 3)),
    )
    stats = SampleStats()
    sample = make_object_sample(
        mask=mask, rng=np.random.default_rng(0), num_points=100, stats=stats, **common
    )
    assert sample.num_valid == 55
    np.testing.assert_array_equal(sample.choose[55:], sample.choose[:45])
    np.testing.assert_array_equal(sample.points[55:], sample.points[:45])
    assert len(np.unique(sample.choose)) == 55
    assert (
        make_object_sample(
            mask=mask,
            rng=np.random.default_rng(0),
            num_points=50,
            min_points=56,
            stats=stats,
            **common,
        )
        is None
    )
    assert (
        make_object_sample(
            mask=np.zeros((H, W), bool), rng=np.random.default_rng(0), stats=stats, **common
        )
        is None
    )
    assert (
        make_object_sample(
            mask=mask, box=(200, 240, 0, 40), rng=np.random.default_rng(0), stats=stats, **common
        )
        is None
    )
    assert stats.produced == 1
    assert dict(stats.skipped) == {"too_few_points": 2, "out_of_image": 1}
    assert stats.summary() == "1 samples, 3 skipped (too_few_points 2, out_of_image 1)"
    merged = stats.merge(stats)
    assert merged.produced == 2 and merged.total_skipped == 6
    with pytest.raises(InputError, match="reason must be one of"):
        stats.record_skip("bad_luck")


def test_sample_is_deterministic_for_a_seed(bop):
    inputs = _inputs(bop)
    a = make_object_sample(**inputs, rng=np.random.default_rng(5), augmentation=Augmentation())
    b = make_object_sample(**inputs, rng=np.random.default_rng(5), augmentation=Augmentation())
    c = make_object_sample(**inputs, rng=np.random.default_rng(6), augmentation=Augmentation())
    for name in ("rgb_crop", "choose", "points", "target", "translation"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.choose, c.choose)


def test_augmentation_moves_cloud_and_ground_truth_by_one_translation(bop):
    inputs = _inputs(bop)
    plain = make_object_sample(**inputs, rng=np.random.default_rng(3))
    shift_only = Augmentation(brightness=0, contrast=0, saturation=0, hue=0, depth_noise_std=0)
    moved = make_object_sample(**inputs, rng=np.random.default_rng(3), augmentation=shift_only)
    np.testing.assert_array_equal(moved.choose, plain.choose)
    np.testing.assert_array_equal(moved.rgb_crop, plain.rgb_crop)
    offset = moved.translation - plain.translation
    assert 0 < np.abs(offset).max() <= 0.03
    for name in ("points", "target", "gt_points"):
        np.testing.assert_allclose(
            getattr(moved, name) - getattr(plain, name),
            np.broadcast_to(offset, getattr(plain, name).shape),
            atol=1e-6,
        )
    np.testing.assert_array_equal(moved.model_points, plain.model_points)
    np.testing.assert_array_equal(moved.rotation, plain.rotation)

    noise_only = Augmentation(brightness=0, contrast=0, saturation=0, hue=0, translation_noise=0)
    noisy = make_object_sample(**inputs, rng=np.random.default_rng(3), augmentation=noise_only)
    scale = noisy.points[:, 2:3] / plain.points[:, 2:3]  # each point slides along its ray
    np.testing.assert_allclose(noisy.points, plain.points * scale, rtol=1e-5, atol=1e-7)
    assert 0 < np.abs(noisy.points[:, 2] - plain.points[:, 2]).max() < 0.006
    np.testing.assert_array_equal(noisy.target, plain.target)

    colour = make_object_sample(
        **inputs,
        rng=np.random.default_rng(3),
        augmentation=Augmentation(depth_noise_std=0, translation_noise=0),
    )
    assert not np.allclose(colour.rgb_crop, plain.rgb_crop)
    assert colour.rgb_crop.min() >= 0 and colour.rgb_crop.max() <= 1
    np.testing.assert_array_equal(colour.points, plain.points)


def test_sample_bad_input(bop):
    inputs = _inputs(bop)
    rng = np.random.default_rng(0)
    with pytest.raises(DTypeError, match="mask must be a bool array; got uint8"):
        make_object_sample(**{**inputs, "mask": inputs["mask"].astype(np.uint8)}, rng=rng)
    with pytest.raises(ShapeError, match=r"depth must have shape \(H, W\) = \(120, 160\)"):
        make_object_sample(**{**inputs, "depth": inputs["depth"][:10]}, rng=rng)
    with pytest.raises(DTypeError, match="rgb must be uint8"):
        make_object_sample(**{**inputs, "rgb": inputs["rgb"].astype(np.float32)}, rng=rng)
    with pytest.raises(InputError, match="num_points and min_points must be >= 1"):
        make_object_sample(**inputs, rng=rng, num_points=0)
    with pytest.raises(InputError, match="hue must lie in"):
        Augmentation(hue=0.7)
    with pytest.raises(InputError, match="translation_noise must be a finite number"):
        Augmentation(translation_noise=-1.0)


# -- collate -----------------------------------------------------------------------------------


def _varied_samples(bop) -> list[ObjectSample]:
    samples = []
    for frame_index, instance_index in ((0, 0), (0, 1), (2, 0)):
        inputs = _inputs(bop, frame_index, instance_index)
        samples.append(make_object_sample(**inputs, rng=np.random.default_rng(0), num_points=80))
    assert len({s.rgb_crop.shape for s in samples}) > 1  # the test needs different crop sizes
    return samples


def test_collate_keys_shapes_and_dtypes(bop):
    samples = _varied_samples(bop)
    batch = collate(samples)
    assert tuple(batch) == COLLATE_KEYS
    max_h = max(s.rgb_crop.shape[1] for s in samples)
    max_w = max(s.rgb_crop.shape[2] for s in samples)
    shapes = {
        "rgb_crop": (3, 3, max_h, max_w),
        "choose": (3, 80),
        "crop_size": (3, 2),
        "points": (3, 80, 3),
        "model_points": (3, 30, 3),
        "target": (3, 30, 3),
        "gt_points": (3, 10, 3),
        "rotation": (3, 3, 3),
        "translation": (3, 3),
        "obj_index": (3,),
        "obj_id": (3,),
        "symmetric": (3,),
        "diameter": (3,),
        "scene_id": (3,),
        "im_id": (3,),
    }
    for key, shape in shapes.items():
        assert tuple(batch[key].shape) == shape, key
        if batch[key].is_floating_point():
            assert batch[key].dtype == torch.float32, key
    for key in ("choose", "crop_size", "obj_index", "obj_id", "scene_id", "im_id"):
        assert batch[key].dtype == torch.int64
    assert batch["symmetric"].dtype == torch.bool
    assert batch["scene_id"].tolist() == [1, 1, 2]


def test_collate_reindexes_choose_into_the_padded_crop(bop):
    samples = _varied_samples(bop)
    batch = collate(samples)
    max_w = batch["rgb_crop"].shape[3]
    for b, sample in enumerate(samples):
        h, w = sample.rgb_crop.shape[1:]
        flat_padded = batch["rgb_crop"][b].reshape(3, -1)
        original = sample.rgb_crop.reshape(3, -1)[:, sample.choose]
        np.testing.assert_array_equal(flat_padded[:, batch["choose"][b]].numpy(), original)
        rows, cols = batch["choose"][b] // max_w, batch["choose"][b] % max_w
        assert (rows < h).all() and (cols < w).all()
        assert (batch["rgb_crop"][b, :, h:, :] == 0).all() and (
            batch["rgb_crop"][b, :, :, w:] == 0
        ).all()


def test_collate_keeps_each_crops_valid_size(bop):
    samples = _varied_samples(bop)
    batch = collate(samples)
    assert batch["crop_size"].tolist() == [list(s.rgb_crop.shape[1:]) for s in samples]
    max_w = batch["rgb_crop"].shape[3]
    for b, sample in enumerate(samples):
        h, w = batch["crop_size"][b].tolist()
        # the valid window of the padded crop is the sample's crop, and re-indexing choose
        # from the padded width back to the crop's width gives the sample's own choose
        np.testing.assert_array_equal(batch["rgb_crop"][b, :, :h, :w].numpy(), sample.rgb_crop)
        rows, cols = batch["choose"][b] // max_w, batch["choose"][b] % max_w
        np.testing.assert_array_equal((rows * w + cols).numpy(), sample.choose)
    single = collate(samples[:1])
    assert single["crop_size"].tolist() == [list(single["rgb_crop"].shape[2:])]


def test_collate_bad_input(bop):
    with pytest.raises(InputError, match="at least one ObjectSample"):
        collate([])
    samples = _varied_samples(bop)
    odd = samples[1]._replace(choose=samples[1].choose[:10], points=samples[1].points[:10])
    with pytest.raises(ShapeError, match="every sample's choose must have one shape"):
        collate([samples[0], odd])


# -- Dataset -----------------------------------------------------------------------------------


def test_dataset_index_and_skip_counts(bop):
    ds = ObjectSampleDataset(bop, num_points=64, num_model_points=50, num_gt_points=60)
    # scene 1: 2 + 2 instances (the tiny box is too small); scene 2: 2; scene 3: no depth
    assert len(ds) == 5
    assert dict(ds.index_stats.skipped) == {"too_few_points": 1, "no_depth": 2}
    assert ds.index_stats.produced == 5
    sample = ds[0]
    assert sample.points.shape == (64, 3) and sample.model_points.shape == (50, 3)
    assert sample.gt_points.shape == (60, 3)
    assert sample.obj_index == bop.obj_index(sample.obj_id)
    assert sample.diameter == pytest.approx(bop.models[sample.obj_id].diameter)
    assert "5 instances" in repr(ds)
    with pytest.raises(IndexError, match="out of range"):
        ds[5]
    # model and gt points are surface points of the mesh
    extents = bop.models[sample.obj_id].extents
    assert _box_surface_distance(sample.model_points, extents).max() < 1e-6
    local = (sample.gt_points - sample.translation) @ sample.rotation
    assert _box_surface_distance(local, extents).max() < 1e-6


def test_dataset_is_deterministic_per_seed_epoch_and_index(bop):
    a = ObjectSampleDataset(bop, augment=True, seed=3, num_points=32)
    b = ObjectSampleDataset(bop, augment=True, seed=3, num_points=32)
    np.testing.assert_array_equal(a[2].points, b[2].points)
    np.testing.assert_array_equal(a[2].rgb_crop, b[2].rgb_crop)
    first = a[2]
    a.set_epoch(1)
    assert not np.array_equal(a[2].points, first.points)
    c = ObjectSampleDataset(bop, augment=True, seed=4, num_points=32)
    assert not np.array_equal(c[2].model_points, first.model_points)
    evaluation = ObjectSampleDataset(bop, seed=3, num_points=32)
    item = bop.frames[evaluation.items[2].frame_index].instances[evaluation.items[2].instance_index]
    np.testing.assert_allclose(evaluation[2].translation, item.t, atol=1e-7)  # no noise


def test_dataset_works_with_dataloader_workers(bop):
    ds = ObjectSampleDataset(bop, augment=True, seed=1, num_points=32)
    loader = torch.utils.data.DataLoader(ds, batch_size=5, num_workers=2, collate_fn=collate)
    (batch,) = list(loader)
    expected = collate([ds[i] for i in range(len(ds))])
    for key in COLLATE_KEYS:
        torch.testing.assert_close(batch[key], expected[key], rtol=0, atol=0)


def test_dataset_replaces_an_instance_that_fails_at_load_time(bop_root, tmp_path):
    root = shutil.copytree(bop_root, tmp_path / "ds")
    bop = BopDataset(root, "test", scene_ids=[2])
    ds = ObjectSampleDataset(bop, num_points=32)
    assert len(ds) == 2
    frame = bop.frames[0]
    first = ds.items[0]
    # erase the first instance's depth after indexing: its mask pixels lose their depth
    depth = bop.load_depth(frame)
    depth[bop.load_mask(frame, frame.instances[first.instance_index])] = 0
    writer_depth = np.round(depth * 1000).astype(np.uint16)
    cv2.imwrite(str(frame.depth_path), writer_depth)
    sample = ds[0]
    assert sample.obj_id == frame.instances[ds.items[1].instance_index].obj_id
    assert dict(ds.runtime_stats.skipped) == {"too_few_points": 1}
    cv2.imwrite(str(frame.depth_path), np.zeros_like(writer_depth))
    with pytest.raises(DatasetError, match="yields a sample"):
        ds[1]


def test_dataset_bad_arguments(bop):
    with pytest.raises(InputError, match="num_points must be an integer >= 1"):
        ObjectSampleDataset(bop, num_points=0)
    with pytest.raises(InputError, match="surface_pool_size"):
        ObjectSampleDataset(bop, surface_pool_size=10)


def test_dataset_sample_with_a_given_mask(bop):
    """``sample(i, mask=...)`` (eval.masks' segmenter path) is ``sample(i)`` with that mask:
    the file's own mask gives the same sample, a shrunk mask fewer points, an empty one None
    (counted), and a mask of the wrong size names the given mask."""
    ds = ObjectSampleDataset(bop, num_points=32)
    item = ds.items[0]
    frame = bop.frames[item.frame_index]
    own = bop.load_mask(frame, frame.instances[item.instance_index])
    plain, given = ds.sample(0), ds.sample(0, mask=own)
    for a, b in zip(plain, given, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rows, cols = np.nonzero(own)
    half = np.zeros_like(own)
    keep = rows <= np.median(rows)
    half[rows[keep], cols[keep]] = True
    shrunk = ds.sample(0, mask=half)
    assert 0 < shrunk.num_valid < plain.num_valid
    assert ds.sample(0, mask=np.zeros_like(own)) is None
    assert ds.runtime_stats.total_skipped == 1
    with pytest.raises(DatasetError, match="the given mask is"):
        ds.sample(0, mask=own[:-1])
