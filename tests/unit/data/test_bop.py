"""BOP writer and reader: round trip, depth quantisation, gt_info, presets, every error path."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from prgcn_modules import io as pio
from prgcn_modules.data.bop import (
    PRESETS,
    UINT16_MAX,
    BopDataset,
    BopWriter,
    compute_gt_info,
    depth_to_uint16,
    get_preset,
    load_models,
)
from prgcn_modules.data.meshes_io import compute_diameter, load_mesh
from prgcn_modules.errors import DatasetError, DTypeError, InputError, ShapeError

H, W = 24, 32
K = np.array([[40.0, 0.0, 15.5], [0.0, 41.0, 11.25], [0.0, 0.0, 1.0]])


def _rotation(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    return trimesh.transformations.quaternion_matrix(q / np.linalg.norm(q))[:3, :3]


def _meshes() -> dict[int, trimesh.Trimesh]:
    box = trimesh.creation.box(extents=(0.04, 0.06, 0.02))
    box.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(box.vertices), 1))
    cylinder = trimesh.creation.cylinder(radius=0.03, height=0.05, sections=24)
    return {1: box, 3: cylinder}


def _frame(seed: int):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 1.2, size=(H, W))
    depth[:3] = 0.0
    full = [np.zeros((H, W), bool), np.zeros((H, W), bool)]
    full[0][4:15, 5:20] = True
    full[1][10:22, 12:30] = True
    visib = [full[0] & ~full[1], full[1].copy()]
    instances = [
        (1, _rotation(seed), np.array([0.01, -0.02, 0.7]) + seed * 1e-3),
        (3, _rotation(seed + 100), np.array([-0.05, 0.03, 0.9])),
    ]
    for (_, _, t), visible in zip(instances, visib, strict=True):  # the surface near t_z
        depth[visible] = t[2] + rng.uniform(-0.02, 0.02, size=int(visible.sum()))
    return rgb, depth, instances, full, visib


def _write_dataset(root: Path, *, scenes=(1, 2), frames=(0, 3), depth_scale=0.1) -> Path:
    writer = BopWriter(root)
    writer.write_camera(K, W, H, depth_scale=depth_scale)
    symmetries = {3: {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0.001]}]}}
    writer.write_models(_meshes(), symmetries)
    for scene in scenes:
        for im_id in frames:
            rgb, depth, instances, full, visib = _frame(scene * 10 + im_id)
            writer.write_frame(
                "test",
                scene,
                im_id,
                rgb=rgb,
                depth=depth,
                K=K,
                depth_scale=depth_scale,
                instances=instances,
                masks=full,
                masks_visib=visib,
            )
        writer.finish_scene("test", scene)
    writer.write_test_targets("test")
    return root


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    return _write_dataset(tmp_path_factory.mktemp("bop") / "ds")


def _hash_tree(root: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        digest.update(str(path.relative_to(root)).encode())
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _copy(root: Path, dest: Path) -> Path:
    shutil.copytree(root, dest)
    return dest


# -- round trip --------------------------------------------------------------------------------


def test_round_trip_poses_camera_rgb_masks(dataset_root):
    ds = BopDataset(dataset_root, "test")
    assert ds.obj_ids == (1, 3)
    assert [(f.scene_id, f.im_id) for f in ds.frames] == [(1, 0), (1, 3), (2, 0), (2, 3)]
    np.testing.assert_allclose(ds.camera.K, K)
    assert (ds.camera.width, ds.camera.height, ds.camera.depth_scale) == (W, H, 0.1)
    for frame in ds.frames:
        rgb, depth, instances, full, visib = _frame(frame.scene_id * 10 + frame.im_id)
        np.testing.assert_allclose(frame.K, K)
        assert frame.depth_scale == 0.1
        assert [i.obj_id for i in frame.instances] == [1, 3]
        assert [i.gt_index for i in frame.instances] == [0, 1]
        for got, (_, R, t) in zip(frame.instances, instances, strict=True):
            np.testing.assert_allclose(got.R, R, atol=1e-12)
            np.testing.assert_allclose(got.t, t, atol=1e-12)
        np.testing.assert_array_equal(ds.load_rgb(frame), rgb)
        for got, want in zip(ds.load_masks(frame, visible=True), visib, strict=True):
            np.testing.assert_array_equal(got, want)
        for got, want in zip(ds.load_masks(frame, visible=False), full, strict=True):
            np.testing.assert_array_equal(got, want)
        loaded = ds.load_depth(frame)
        assert loaded.dtype == np.float32 and loaded.shape == (H, W)
        # quantisation: depth_scale (0.1) mm per step, so within 0.05 mm (+ float32)
        assert np.abs(loaded - depth).max() <= 0.05e-3 + 1e-6
        assert (loaded[:3] == 0).all()


def test_round_trip_gt_info_is_computed_from_masks(dataset_root):
    ds = BopDataset(dataset_root, "test")
    frame = ds.frames[0]
    _, depth, _, full, visib = _frame(10)
    for info, f_mask, v_mask in zip(frame.gt_info, full, visib, strict=True):
        want = compute_gt_info(f_mask, v_mask, depth)
        assert info._asdict() == {
            **want,
            "bbox_obj": tuple(want["bbox_obj"]),
            "bbox_visib": tuple(want["bbox_visib"]),
        }
    assert frame.gt_info[0].bbox_obj == (5, 4, 14, 10)
    assert frame.gt_info[0].px_count_all == 11 * 15


def test_round_trip_models_info_and_meshes(dataset_root):
    ds = BopDataset(dataset_root, "test")
    meshes = _meshes()
    for obj_id, mesh in meshes.items():
        model = ds.models[obj_id]
        vertices = np.asarray(mesh.vertices)
        exact = max(np.linalg.norm(vertices[:, None] - vertices[None], axis=-1).max(), 0.0)
        assert abs(model.diameter - exact) < 1e-6
        np.testing.assert_allclose(model.extents, vertices.max(0) - vertices.min(0), atol=1e-9)
        np.testing.assert_allclose(model.min_corner, vertices.min(0), atol=1e-9)
        np.testing.assert_allclose(model.mesh.vertices, vertices, atol=1e-7)
        assert model.name == f"obj_{obj_id:06d}"
    assert ds.models[1].symmetric is False
    assert ds.models[3].symmetric is True  # declared in models_info, no preset
    sym = ds.models[3].symmetries_continuous[0]
    np.testing.assert_allclose(sym["axis"], [0, 0, 1])
    np.testing.assert_allclose(sym["offset"], [0, 0, 0.001])
    colours = np.asarray(ds.models[1].mesh.visual.vertex_colors)[:, :3]
    assert (colours == [200, 30, 30]).all()
    info = json.loads((dataset_root / "models" / "models_info.json").read_text())
    assert info["1"]["diameter"] == pytest.approx(
        np.linalg.norm([40.0, 60.0, 20.0]), abs=1e-6
    )  # stored in mm


def test_round_trip_targets(dataset_root):
    ds = BopDataset(dataset_root, "test", scene_ids=[2])
    assert ds.scene_ids == (2,)
    assert [(t.scene_id, t.im_id, t.obj_id, t.inst_count) for t in ds.targets] == [
        (2, 0, 1, 1),
        (2, 0, 3, 1),
        (2, 3, 1, 1),
        (2, 3, 3, 1),
    ]


def test_reading_never_modifies_the_dataset(dataset_root):
    before = _hash_tree(dataset_root)
    ds = BopDataset(dataset_root, "test")
    for frame in ds.frames:
        ds.load_rgb(frame), ds.load_depth(frame), ds.load_masks(frame)
    _ = [m.mesh for m in ds.models.values()], ds.targets
    assert _hash_tree(dataset_root) == before


def test_dataset_without_depth_and_masks_reads_and_explains(tmp_path):
    writer = BopWriter(tmp_path / "ds")
    writer.write_camera(K, W, H)
    writer.write_models(_meshes())
    rgb, _, instances, _, _ = _frame(0)
    assert writer.write_frame("val", 5, 7, rgb=rgb, depth=None, K=K, instances=instances) is None
    writer.finish_scene("val", 5)
    ds = BopDataset(tmp_path / "ds", "val")
    (frame,) = ds.frames
    assert frame.depth_path is None and frame.gt_info is None
    assert not (tmp_path / "ds" / "val" / "000005" / "scene_gt_info.json").exists()
    with pytest.raises(DatasetError, match="has no depth file.*render-depth"):
        ds.load_depth(frame)
    with pytest.raises(DatasetError, match=r"mask_visib/000007_000000.png does not exist"):
        ds.load_masks(frame)
    assert ds.targets is None


# -- depth quantisation --------------------------------------------------------------------------


def test_depth_to_uint16_rounds_half_up_and_clips():
    depth = np.array([0.0, 0.00049, 0.0005, 0.0015, 1.2344, 65.535, 70.0, -0.2, np.nan, np.inf])
    got = depth_to_uint16(depth, 1.0)
    assert got.dtype == np.uint16
    assert got.tolist() == [0, 0, 1, 2, 1234, UINT16_MAX, UINT16_MAX, 0, 0, 0]
    assert depth_to_uint16(np.array([0.12345]), 0.1).tolist() == [1235]  # 1234.5 steps


@given(
    depth=st.floats(0.0, 6.0, allow_nan=False),
    depth_scale=st.sampled_from([0.1, 0.25, 1.0]),
)
def test_property_depth_round_trip_within_half_a_step(depth, depth_scale):
    stored = depth_to_uint16(np.array([depth]), depth_scale)
    back_mm = float(stored[0]) * depth_scale
    assert abs(back_mm - depth * 1000.0) <= depth_scale / 2 + 1e-9


def test_written_depth_png_is_uint16_and_clipped(tmp_path):
    writer = BopWriter(tmp_path / "ds")
    rgb, depth, instances, _, _ = _frame(1)
    depth[5, 5] = 80.0  # beyond 65.535 m
    writer.write_frame("test", 1, 0, rgb=rgb, depth=depth, K=K, instances=instances)
    raw = cv2.imread(str(tmp_path / "ds/test/000001/depth/000000.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[5, 5] == UINT16_MAX and raw[0, 0] == 0
    assert raw[10, 10] == int(np.floor(depth[10, 10] * 1000 + 0.5))


# -- gt_info -------------------------------------------------------------------------------------


def test_compute_gt_info_hand_values():
    full = np.zeros((10, 12), bool)
    full[2:6, 3:9] = True  # 4 rows x 6 cols = 24 px, rows 2..5, cols 3..8
    visib = full.copy()
    visib[2:6, 3:5] = False  # 16 px, cols 5..8
    depth = np.ones((10, 12))
    depth[2, 3:9] = 0  # 6 unmeasured pixels inside the silhouette
    info = compute_gt_info(full, visib, depth)
    assert info == {
        "bbox_obj": [3, 2, 5, 3],  # BOP: w = x_max - x_min
        "bbox_visib": [5, 2, 3, 3],
        "px_count_all": 24,
        "px_count_valid": 18,
        "px_count_visib": 16,
        "visib_fract": 16 / 24,
    }
    assert compute_gt_info(full, visib, None)["px_count_valid"] == 0
    outside = compute_gt_info(full, visib, depth, bbox_obj=[-4, 2, 12, 3])
    assert outside["bbox_obj"] == [-4, 2, 12, 3] and outside["bbox_visib"] == [5, 2, 3, 3]


def test_compute_gt_info_nothing_visible_gives_minus_one_boxes():
    full = np.zeros((5, 5), bool)
    full[1:3, 1:3] = True
    info = compute_gt_info(full, np.zeros((5, 5), bool), None)
    assert info["bbox_obj"] == [-1, -1, -1, -1] and info["bbox_visib"] == [-1, -1, -1, -1]
    assert info["px_count_all"] == 4 and info["visib_fract"] == 0.0
    empty = compute_gt_info(np.zeros((5, 5), bool), np.zeros((5, 5), bool), None)
    assert empty["visib_fract"] == 0.0


def test_compute_gt_info_counts_the_silhouette_beyond_the_image_when_given():
    full = np.zeros((10, 12), bool)
    full[2:6, 0:4] = True  # 16 px inside; the renderer saw 24 more beyond the left edge
    visib = full.copy()
    visib[2:4] = False  # 8 px visible
    info = compute_gt_info(full, visib, None, bbox_obj=[-6, 2, 9, 3], px_count_all=40)
    assert info["px_count_all"] == 40 and info["px_count_visib"] == 8
    assert info["visib_fract"] == 8 / 40  # truncation counts as invisible, as in BOP
    assert info["bbox_obj"] == [-6, 2, 9, 3] and info["bbox_visib"] == [0, 4, 3, 1]
    # the default is the count inside the image, and np.integer counts are accepted
    assert compute_gt_info(full, visib, None)["px_count_all"] == 16
    same = compute_gt_info(full, visib, None, px_count_all=np.int64(16))
    assert same == compute_gt_info(full, visib, None)
    hidden = compute_gt_info(full, np.zeros_like(full), None, px_count_all=40)
    assert hidden["visib_fract"] == 0.0 and hidden["bbox_obj"] == [-1, -1, -1, -1]
    with pytest.raises(InputError, match="px_count_all must be >= the 16 pixels of mask_full"):
        compute_gt_info(full, visib, None, px_count_all=15)
    with pytest.raises(InputError, match="px_count_all must be an integer; got 20.5"):
        compute_gt_info(full, visib, None, px_count_all=20.5)
    with pytest.raises(InputError, match="px_count_all must be an integer; got True"):
        compute_gt_info(full, visib, None, px_count_all=True)


def _gt_info_naive(full, visib, depth):
    """The BOP definitions written out with np.nonzero and boolean indexing."""

    def box(mask):
        rows, cols = np.nonzero(mask)
        return [int(cols.min()), int(rows.min()), int(np.ptp(cols)), int(np.ptp(rows))]

    count_all, count_visib = int(full.sum()), int(visib.sum())
    return {
        "bbox_obj": box(full) if count_visib and count_all else [-1] * 4,
        "bbox_visib": box(visib) if count_visib else [-1] * 4,
        "px_count_all": count_all,
        "px_count_valid": int((depth[full] > 0).sum()),
        "px_count_visib": count_visib,
        "visib_fract": count_visib / count_all if count_all else 0.0,
    }


@settings(max_examples=60)
@given(
    full=hnp.arrays(np.bool_, st.tuples(st.integers(1, 9), st.integers(1, 11))),
    seed=st.integers(0, 2**16),
)
def test_property_compute_gt_info_matches_the_naive_definitions(full, seed):
    rng = np.random.default_rng(seed)
    visib = full & (rng.random(full.shape) < 0.6)
    depth = np.where(rng.random(full.shape) < 0.7, rng.uniform(0.3, 2.0, full.shape), 0.0)
    assert compute_gt_info(full, visib, depth) == _gt_info_naive(full, visib, depth)
    # a visible mask that leaves the full one (not a silhouette) is still counted as given
    stray = rng.random(full.shape) < 0.3
    assert compute_gt_info(full, stray, depth) == _gt_info_naive(full, stray, depth)


def test_compute_gt_info_bad_input():
    mask = np.zeros((4, 4), bool)
    with pytest.raises(DTypeError, match="mask_full must be a bool array; got uint8"):
        compute_gt_info(mask.astype(np.uint8), mask, None)
    with pytest.raises(ShapeError, match=r"mask_visib must have the shape of mask_full \(4, 4\)"):
        compute_gt_info(mask, np.zeros((4, 5), bool), None)
    with pytest.raises(ShapeError, match="depth must have the shape of the masks"):
        compute_gt_info(mask, mask, np.zeros((3, 4)))
    with pytest.raises(ShapeError, match=r"mask_full must have shape \(H, W\)"):
        compute_gt_info(np.zeros((4, 4, 1), bool), mask, None)
    with pytest.raises(ShapeError, match=r"bbox_obj must be \[x, y, w, h\]; got \[1, 2\]"):
        compute_gt_info(mask, mask, None, bbox_obj=[1, 2])


# -- a bare models/ folder -----------------------------------------------------------------------


def test_load_models_reads_a_bare_models_folder_like_the_reader(dataset_root, tmp_path):
    folder = _copy(dataset_root / "models", tmp_path / "models")  # no dataset around it
    models = load_models(folder)
    reader = BopDataset(dataset_root, "test").models
    assert list(models) == list(reader) == [1, 3]
    for obj_id, model in models.items():
        other = reader[obj_id]
        assert (model.name, model.symmetric) == (other.name, other.symmetric)
        assert model.diameter == other.diameter
        np.testing.assert_array_equal(model.extents, other.extents)
        np.testing.assert_array_equal(model.min_corner, other.min_corner)
        assert model.mesh_path == folder / f"obj_{obj_id:06d}.ply"
        np.testing.assert_allclose(model.mesh.vertices, other.mesh.vertices)
    np.testing.assert_allclose(models[3].symmetries_continuous[0]["offset"], [0, 0, 0.001])


def test_load_models_with_a_preset(lmo_root):
    models = load_models(lmo_root / "models", preset="lmo")
    assert list(models) == list(PRESETS["lmo"].obj_ids)
    assert models[10].name == "eggbox" and models[10].symmetric
    assert not models[1].symmetric
    assert models[1].diameter == pytest.approx(0.102099, abs=1e-6)


def test_load_models_errors(tmp_path, dataset_root):
    with pytest.raises(DatasetError, match="models folder .*nowhere does not exist"):
        load_models(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"empty/models_info.json does not exist"):
        load_models(tmp_path / "empty")
    with pytest.raises(DatasetError, match=r"no entry for object\(s\) \[2, 4, 5"):
        load_models(dataset_root / "models", preset="lm")
    with pytest.raises(InputError, match="preset must be one of"):
        load_models(dataset_root / "models", preset="nope")


# -- durability ----------------------------------------------------------------------------------


def _record_fsyncs(monkeypatch) -> list[str]:
    synced: list[str] = []
    real = os.fsync

    def recording(descriptor):
        synced.append(os.readlink(f"/proc/self/fd/{descriptor}"))
        real(descriptor)

    monkeypatch.setattr(pio.os, "fsync", recording)
    return synced


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc to name descriptors")
def test_scene_sync_makes_the_images_durable_before_the_scene_is_finished(tmp_path, monkeypatch):
    writer = BopWriter(tmp_path / "ds")
    synced = _record_fsyncs(monkeypatch)
    images = []
    for im_id in (0, 1):
        rgb, depth, instances, full, visib = _frame(im_id)
        writer.write_frame(
            "test",
            4,
            im_id,
            rgb=rgb,
            depth=depth,
            K=K,
            instances=instances,
            masks=full,
            masks_visib=visib,
        )
        images += [p for p in (tmp_path / "ds" / "test" / "000004").rglob("*.png")]
    assert synced == []  # no fsync while frames are written
    assert not writer.scene_finished("test", 4)
    writer.finish_scene("test", 4)
    scene = tmp_path / "ds" / "test" / "000004"
    written = sorted(str(p) for p in scene.rglob("*.png"))
    assert len(written) == 2 * (2 + 2 + 2)  # rgb, depth, 2 masks, 2 visible masks
    first_json = next(i for i, p in enumerate(synced) if ".scene_" in p)
    before = synced[:first_json]
    assert sorted(p for p in before if p.endswith(".png")) == written  # every image, first
    for folder in ("rgb", "depth", "mask", "mask_visib", ""):
        assert str(scene / folder).rstrip("/") in before  # and the folders holding them
    assert str(scene.parent) in before  # the split folder holds the new scene folder
    assert os.path.basename(synced[-2]).startswith(".scene_gt.json.")  # scene_gt.json last
    assert writer.scene_finished("test", 4)


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc to name descriptors")
def test_file_sync_syncs_every_file_as_it_is_written(tmp_path, monkeypatch):
    writer = BopWriter(tmp_path / "ds", sync="file")
    synced = _record_fsyncs(monkeypatch)
    rgb, depth, instances, full, visib = _frame(0)
    writer.write_frame(
        "test",
        1,
        0,
        rgb=rgb,
        depth=depth,
        K=K,
        instances=instances,
        masks=full,
        masks_visib=visib,
    )
    assert len(synced) == 2 * 6  # each of the 6 images and its folder
    assert sum(p.endswith(".tmp") for p in synced) == 6
    with pytest.raises(InputError, match=r"sync must be one of \['scene', 'file'\]; got 'never'"):
        BopWriter(tmp_path / "other", sync="never")


def test_png_files_are_lossless_and_masks_are_8_bit(tmp_path):
    writer = BopWriter(tmp_path / "ds")
    rgb, depth, instances, full, visib = _frame(3)
    full = [np.asfortranarray(m) for m in full]  # a non-contiguous layout is fine too
    writer.write_frame(
        "test",
        1,
        0,
        rgb=rgb,
        depth=depth,
        K=K,
        instances=instances,
        masks=full,
        masks_visib=visib,
    )
    scene = tmp_path / "ds" / "test" / "000001"
    raw = cv2.imread(str(scene / "mask" / "000000_000001.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint8 and raw.ndim == 2 and set(np.unique(raw)) == {0, 255}
    np.testing.assert_array_equal(raw > 0, full[1])
    bgr = cv2.imread(str(scene / "rgb" / "000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(bgr[..., ::-1], rgb)
    stored = cv2.imread(str(scene / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(stored, depth_to_uint16(depth, 1.0))


# -- presets -------------------------------------------------------------------------------------


def test_presets_objects_and_names():
    assert PRESETS["lm"].obj_ids == (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15)
    assert PRESETS["lmo"].obj_ids == (1, 5, 6, 8, 9, 10, 11, 12)
    assert PRESETS["ycbv"].obj_ids == tuple(range(1, 22))
    assert PRESETS["lmo"].names[10] == "eggbox" and PRESETS["lm"].names[15] == "phone"
    assert PRESETS["ycbv"].names[1] == "002_master_chef_can"
    assert PRESETS["ycbv"].names[21] == "061_foam_brick"
    from prgcn_modules.metrics import SYMMETRIC_OBJECTS

    for name, preset in PRESETS.items():
        assert preset.symmetric_obj_ids == frozenset(SYMMETRIC_OBJECTS[name])
    with pytest.raises(
        InputError, match=r"preset must be one of \['builtin', 'lm', 'lmo', 'ycbv'\]"
    ):
        get_preset("linemod")


def test_builtin_preset_names_the_generators_objects_and_agrees_on_symmetry(tmp_path):
    from prgcn_modules.data.meshes import make_builtin_models

    builtin = make_builtin_models()
    writer = BopWriter(tmp_path / "builtin")
    folder = writer.write_models(
        {i: m.mesh for i, m in builtin.items()}, {i: m.symmetries for i, m in builtin.items()}
    )
    named = load_models(folder, preset="builtin")
    plain = load_models(folder)  # symmetric = "models_info.json declares a symmetry"
    assert list(named) == list(plain) == [1, 2, 3, 4, 5, 6]
    assert [named[i].name for i in named] == [builtin[i].name for i in builtin]
    assert [named[i].name for i in named][:3] == ["box", "can", "mug"]
    assert [plain[i].name for i in plain][0] == "obj_000001"
    assert {i for i in named if named[i].symmetric} == {i for i in plain if plain[i].symmetric}
    assert {i for i in named if named[i].symmetric} == {6}


def test_preset_drops_objects_outside_it(tmp_path):
    writer = BopWriter(tmp_path / "lm")
    writer.write_camera(K, W, H)
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    writer.write_models({i: box for i in range(1, 16)})
    rgb, _, _, _, _ = _frame(0)
    R, t = np.eye(3), np.array([0, 0, 0.8])
    writer.write_frame("test", 2, 0, rgb=rgb, depth=None, K=K, instances=[(3, R, t), (2, R, t)])
    writer.write_frame("test", 2, 1, rgb=rgb, depth=None, K=K, instances=[(7, R, t)])
    writer.finish_scene("test", 2)
    ds = BopDataset(tmp_path / "lm", "test", preset="lm")
    assert len(ds.obj_ids) == 13 and 3 not in ds.models and 7 not in ds.models
    assert ds.object_names[:3] == ("ape", "benchvise", "camera")
    assert ds.obj_index(4) == 2
    (frame,) = ds.frames  # image 1 holds only the cup: dropped
    assert [(i.obj_id, i.gt_index) for i in frame.instances] == [(2, 1)]
    assert len(BopDataset(tmp_path / "lm", "test", preset="lm", keep_empty_frames=True)) == 2
    assert ds.models[10].symmetric and ds.models[11].symmetric and not ds.models[1].symmetric
    with pytest.raises(InputError, match="obj_id 3 is not one of this dataset's objects"):
        ds.obj_index(3)


# -- writer rules --------------------------------------------------------------------------------


def test_writer_refuses_a_foreign_folder(tmp_path, lmo_root):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "camera.json").write_text("{}")
    with pytest.raises(DatasetError, match="refusing to write into an existing dataset"):
        BopWriter(foreign)
    with pytest.raises(DatasetError, match="refusing to write into an existing dataset"):
        BopWriter(lmo_root)
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="it is a file"):
        BopWriter(tmp_path / "file")
    empty = tmp_path / "empty"
    empty.mkdir()
    BopWriter(empty)  # an empty folder is fine


def test_writer_resumes_and_never_rewrites_a_finished_scene(tmp_path):
    root = _write_dataset(tmp_path / "ds", scenes=(1,), frames=(0,))
    before = _hash_tree(root)
    writer = BopWriter(root)  # resume: same folder, marker present
    assert writer.scene_finished("test", 1) and not writer.scene_finished("test", 2)
    rgb, depth, instances, full, visib = _frame(0)
    with pytest.raises(DatasetError, match="already finished; it is never rewritten"):
        writer.write_frame("test", 1, 5, rgb=rgb, depth=depth, K=K, instances=instances)
    with pytest.raises(DatasetError, match="already finished"):
        writer.finish_scene("test", 1)
    writer.write_camera(K, W, H, depth_scale=0.1)  # identical content: accepted, unchanged
    writer.write_models(
        _meshes(),
        {3: {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0.001]}]}},
    )
    assert _hash_tree(root) == before
    with pytest.raises(DatasetError, match="a resumed run must write the same camera"):
        writer.write_camera(K, W, H, depth_scale=1.0)
    writer.write_frame("test", 2, 0, rgb=rgb, depth=depth, K=K, instances=instances)
    writer.finish_scene("test", 2)
    assert len(BopDataset(root, "test")) == 2
    assert not list(root.rglob("*.tmp"))


def test_writer_bad_input_messages(tmp_path):
    writer = BopWriter(tmp_path / "ds")
    rgb, depth, instances, full, visib = _frame(0)
    kwargs = dict(rgb=rgb, depth=depth, K=K, instances=instances, masks=full, masks_visib=visib)
    with pytest.raises(DTypeError, match="rgb must be uint8; got float64"):
        writer.write_frame("test", 1, 0, **{**kwargs, "rgb": rgb.astype(float)})
    with pytest.raises(ShapeError, match=r"rgb must have shape \(H, W, 3\); got \(24, 32\)"):
        writer.write_frame("test", 1, 0, **{**kwargs, "rgb": rgb[..., 0]})
    with pytest.raises(ShapeError, match=r"depth must have shape \(H, W\) = \(24, 32\)"):
        writer.write_frame("test", 1, 0, **{**kwargs, "depth": depth[:5]})
    with pytest.raises(DTypeError, match="depth must be a float array in metres; got uint16"):
        writer.write_frame("test", 1, 0, **{**kwargs, "depth": depth.astype(np.uint16)})
    with pytest.raises(InputError, match="masks must hold 2 masks"):
        writer.write_frame("test", 1, 0, **{**kwargs, "masks": full[:1]})
    with pytest.raises(DTypeError, match=r"masks_visib\[0\] must be bool; got uint8"):
        writer.write_frame(
            "test", 1, 0, **{**kwargs, "masks_visib": [m.astype(np.uint8) for m in visib]}
        )
    with pytest.raises(ShapeError, match=r"instances\[0\] R must have shape \(3, 3\)"):
        writer.write_frame("test", 1, 0, **{**kwargs, "instances": [(1, np.eye(2), [0, 0, 1])]})
    with pytest.raises(InputError, match=r"instances\[0\] obj_id must be an integer >= 1"):
        writer.write_frame("test", 1, 0, **{**kwargs, "instances": [(0, np.eye(3), [0, 0, 1])]})
    with pytest.raises(InputError, match="split must be a plain folder name"):
        writer.write_frame("../x", 1, 0, **kwargs)
    with pytest.raises(InputError, match="scene_id must be an integer >= 0"):
        writer.write_frame("test", -1, 0, **kwargs)
    with pytest.raises(ShapeError, match=r"K must have shape \(3, 3\)"):
        writer.write_camera(np.eye(4), W, H)
    with pytest.raises(InputError, match="depth_scale must be a positive number"):
        writer.write_camera(K, W, H, depth_scale=0.0)
    with pytest.raises(InputError, match="models must hold at least one"):
        writer.write_models({})
    with pytest.raises(DTypeError, match=r"models\[1\] must be a trimesh.Trimesh"):
        writer.write_models({1: np.zeros((3, 3))})
    with pytest.raises(InputError, match=r"symmetries names object\(s\) \[9\]"):
        writer.write_models(_meshes(), {9: {}})
    with pytest.raises(InputError, match="has no frames written by this writer"):
        writer.finish_scene("test", 4)
    writer.write_frame("test", 1, 0, **kwargs)
    with pytest.raises(InputError, match="image 0 of scene .* was already written"):
        writer.write_frame("test", 1, 0, **kwargs)


# -- reader errors -------------------------------------------------------------------------------


def test_reader_missing_folders_and_files(tmp_path, dataset_root):
    with pytest.raises(DatasetError, match=r"dataset folder .*nowhere does not exist"):
        BopDataset(tmp_path / "nowhere")
    root = _copy(dataset_root, tmp_path / "a")
    with pytest.raises(DatasetError, match=r"split folder .*train_pbr does not exist"):
        BopDataset(root, "train_pbr")
    with pytest.raises(DatasetError, match=r"scene\(s\) \[9\] not found in"):
        BopDataset(root, "test", scene_ids=[1, 9])
    (root / "camera.json").unlink()
    with pytest.raises(DatasetError, match=r"camera.json does not exist"):
        BopDataset(root, "test")
    root = _copy(dataset_root, tmp_path / "b")
    (root / "models" / "models_info.json").unlink()
    with pytest.raises(DatasetError, match=r"models_info.json does not exist"):
        BopDataset(root, "test")
    root = _copy(dataset_root, tmp_path / "c")
    (root / "test" / "000002" / "scene_camera.json").unlink()
    with pytest.raises(DatasetError, match=r"000002/scene_camera.json does not exist"):
        BopDataset(root, "test")
    root = _copy(dataset_root, tmp_path / "d")
    (root / "test" / "000001" / "rgb" / "000003.png").unlink()
    with pytest.raises(DatasetError, match=r"rgb has no image 000003.png or 000003.jpg"):
        BopDataset(root, "test")
    root = _copy(dataset_root, tmp_path / "e")
    (root / "models" / "obj_000003.ply").unlink()
    ds = BopDataset(root, "test")  # meshes load lazily
    with pytest.raises(DatasetError, match=r"obj_000003.ply does not exist"):
        _ = ds.models[3].mesh
    empty = tmp_path / "f"
    (empty / "test").mkdir(parents=True)
    (empty / "models").mkdir()
    (empty / "models" / "models_info.json").write_text("{}")
    (empty / "camera.json").write_text(
        json.dumps({"fx": 2, "fy": 2, "cx": 1, "cy": 1, "width": 2, "height": 2})
    )
    with pytest.raises(DatasetError, match="holds no scene folders"):
        BopDataset(empty, "test")


def test_reader_malformed_json_and_bad_entries(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")
    path = root / "test" / "000001" / "scene_gt.json"
    path.write_text(path.read_text()[:-10])
    with pytest.raises(DatasetError, match=r"scene_gt.json is not valid JSON: .* at line"):
        BopDataset(root, "test")

    def edit(name, change):
        target = _copy(dataset_root, tmp_path / name)
        file = target / "test" / "000001" / "scene_gt.json"
        data = json.loads(file.read_text())
        change(data)
        file.write_text(json.dumps(data))
        return target

    root = edit("b", lambda d: d["0"][0].update(obj_id=42))
    with pytest.raises(DatasetError, match="instance 0 has obj_id 42, which has no model"):
        BopDataset(root, "test")
    root = edit("c", lambda d: d["0"][1].pop("cam_t_m2c"))
    with pytest.raises(DatasetError, match="image 0 instance 1 lacks the key 'cam_t_m2c'"):
        BopDataset(root, "test")
    root = edit("d", lambda d: d["3"][0].update(cam_R_m2c=[1, 0, 0]))
    with pytest.raises(DatasetError, match="must have 9 numbers; got 3"):
        BopDataset(root, "test")
    root = edit("e", lambda d: d.update(x=[]))
    with pytest.raises(DatasetError, match="image key 'x' is not an integer image id"):
        BopDataset(root, "test")

    root = _copy(dataset_root, tmp_path / "f")
    info = root / "test" / "000002" / "scene_gt_info.json"
    data = json.loads(info.read_text())
    data["3"] = data["3"][:1]
    info.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match="scene_gt_info.json: image 3 must list 2 entries"):
        BopDataset(root, "test")
    root = _copy(dataset_root, tmp_path / "g")
    (root / "models" / "models_info.json").write_text(json.dumps({"1": {"diameter": 1.0}}))
    with pytest.raises(DatasetError, match="object 1 lacks the key 'min_x'"):
        BopDataset(root, "test")
    with pytest.raises(DatasetError, match="has no entry for object"):
        BopDataset(dataset_root, "test", preset="lmo")


def test_reader_bad_images(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")
    ds = BopDataset(root, "test")
    frame = ds.frames[0]
    cv2.imwrite(str(frame.depth_path), np.zeros((H, W), np.uint8))
    with pytest.raises(DatasetError, match="must be a single-channel uint16 PNG; got uint8"):
        ds.load_depth(frame)
    frame.rgb_path.write_bytes(b"not a png")
    with pytest.raises(DatasetError, match="could not be decoded as an image"):
        ds.load_rgb(frame)


def test_compute_diameter_matches_brute_force():
    rng = np.random.default_rng(3)
    for points in (rng.normal(size=(300, 3)), rng.normal(size=(3, 3)), np.zeros((5, 3))):
        brute = np.linalg.norm(points[:, None] - points[None], axis=-1).max()
        assert abs(compute_diameter(points, chunk=64) - brute) < 1e-12
    flat = np.c_[rng.normal(size=(50, 2)), np.zeros(50)]  # coplanar: qhull fails, fallback
    brute = np.linalg.norm(flat[:, None] - flat[None], axis=-1).max()
    assert abs(compute_diameter(flat) - brute) < 1e-12
    with pytest.raises(ShapeError, match=r"points must have shape \(V, 3\)"):
        compute_diameter(np.zeros((4, 2)))
    with pytest.raises(InputError, match="at least one point"):
        compute_diameter(np.zeros((0, 3)))


def test_load_mesh_errors(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        load_mesh(tmp_path / "none.ply")
    bad = tmp_path / "bad.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(DatasetError, match="bad.ply"):
        load_mesh(bad)


# -- physical cross-checks -----------------------------------------------------------------------


def _edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def test_a_key_written_twice_is_refused_naming_file_and_key(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")
    camera = root / "camera.json"
    text = camera.read_text()
    camera.write_text(text.replace('"fx":', '"fx": 99.0, "fx":', 1))
    with pytest.raises(DatasetError, match=r"camera\.json: the key 'fx' appears twice"):
        BopDataset(root, "test")


def test_one_instance_listed_twice_is_refused(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")
    gt = root / "test" / "000001" / "scene_gt.json"
    info = root / "test" / "000001" / "scene_gt_info.json"
    _edit_json(gt, lambda d: d["0"].append(d["0"][0]))
    _edit_json(info, lambda d: d["0"].append(d["0"][0]))
    with pytest.raises(
        DatasetError, match=r"scene_gt\.json: image 0 instances 0 and 2 are both obj_id 1 .* twice"
    ):
        BopDataset(root, "test")


def test_a_png_and_a_jpg_of_one_image_are_refused(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")
    folder = root / "test" / "000001" / "rgb"
    cv2.imwrite(str(folder / "000003.jpg"), np.zeros((H, W, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"two files of image 3: 000003\.jpg and 000003\.png"):
        BopDataset(root, "test")


def test_an_image_of_another_size_than_the_camera_is_refused(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")
    _edit_json(root / "camera.json", lambda d: d.update(width=W * 2, cx=W))
    with pytest.raises(DatasetError, match=rf"camera\.json: width x height = {2 * W}x{H} but"):
        BopDataset(root, "test")
    root = _copy(dataset_root, tmp_path / "b")
    ds = BopDataset(root, "test")
    frame = ds.frames[1]  # not the scene's first image: found when it is read
    cv2.imwrite(str(frame.rgb_path), np.zeros((H, W - 1, 3), np.uint8))
    with pytest.raises(DatasetError, match=rf"000003\.png is {W - 1}x{H} pixels but camera"):
        ds.load_rgb(frame)


def test_a_huge_image_is_refused_before_decoding(tmp_path, dataset_root, monkeypatch):
    root = _copy(dataset_root, tmp_path / "a")
    ds = BopDataset(root, "test")
    frame = ds.frames[1]
    png = bytearray(frame.rgb_path.read_bytes())
    png[16:24] = (100_000).to_bytes(4, "big") * 2  # IHDR: 100000 x 100000
    frame.rgb_path.write_bytes(bytes(png))
    monkeypatch.setattr(cv2, "imread", lambda *a: pytest.fail("decoded"))
    with pytest.raises(DatasetError, match=r"000003\.png is 100000x100000 pixels, more than"):
        ds.load_rgb(frame)


def test_a_jpeg_header_gives_its_size(tmp_path):
    from prgcn_modules.data.images import header_size as _header_size

    path = tmp_path / "a.jpg"
    cv2.imwrite(str(path), np.zeros((17, 29, 3), np.uint8))
    assert _header_size(path) == (29, 17)


@pytest.mark.parametrize(
    ("values", "pattern"),
    [
        ((0, 1), r"must be binary, 0 and 255; \d+ pixels hold other values \(\[1\]\): a 0/1"),
        ((0, 128, 255), r"must be binary, 0 and 255; \d+ pixels .*\[128\]\): an anti-aliased"),
    ],
)
def test_masks_must_be_0_and_255(tmp_path, dataset_root, values, pattern):
    root = _copy(dataset_root, tmp_path / "a")
    ds = BopDataset(root, "test")
    frame, instance = ds.frames[0], ds.frames[0].instances[0]
    path = ds.mask_path(frame, instance)
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    out = np.where(mask > 0, values[-1], 0).astype(np.uint8)
    if len(values) == 3:
        out[np.nonzero(mask)[0][0], np.nonzero(mask)[1][0]] = values[1]
    cv2.imwrite(str(path), out)
    with pytest.raises(
        DatasetError, match=r"000000_000000\.png \(image 0, instance 0\) " + pattern
    ):
        ds.load_mask(frame, instance)


def test_an_inverted_mask_fails_the_pixel_count(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")
    ds = BopDataset(root, "test")
    frame, instance = ds.frames[0], ds.frames[0].instances[0]
    path = ds.mask_path(frame, instance)
    cv2.imwrite(str(path), 255 - cv2.imread(str(path), cv2.IMREAD_UNCHANGED))
    count = frame.gt_info[0].px_count_visib
    with pytest.raises(
        DatasetError,
        match=rf"000000_000000\.png has {H * W - count} object pixels but .*scene_gt_info\.json "
        rf"gives image 0 instance 0 \(obj_id 1\) px_count_visib = {count}, px_count_all = "
        rf"{frame.gt_info[0].px_count_all} \(a visible mask .* tolerance 2% \+ 10",
    ):
        ds.load_mask(frame, instance)
    ds.load_mask(frame, instance, visible=False)  # the full mask is unchanged: it loads


def test_the_depth_inside_a_mask_agrees_with_t_z(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")
    ds = BopDataset(root, "test")
    for frame in ds.frames:  # the written dataset passes
        ds.load_masks(frame)
    frame, instance = ds.frames[0], ds.frames[0].instances[0]
    # a depth PNG in another unit (2 x the stored values)
    raw = cv2.imread(str(frame.depth_path), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(
        str(frame.depth_path), np.minimum(raw.astype(np.int64) * 2, UINT16_MAX).astype(np.uint16)
    )
    ds = BopDataset(root, "test")
    with pytest.raises(
        DatasetError,
        match=r"000000\.png: the median depth inside 000000_000000\.png is 14\d\d\.?\d* mm but "
        r"image 0 instance 0 \(obj_id 1\) has cam_t_m2c z = 710 mm; they must agree within the "
        r"object's diameter 74\.83 mm",
    ):
        ds.load_mask(frame, instance)


def test_a_dataset_in_metres_mesh_and_models_info_together_is_refused(tmp_path, dataset_root):
    root = _copy(dataset_root, tmp_path / "a")

    def to_metres(info):
        for entry in info.values():
            for key in ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"):
                entry[key] /= 1000.0

    _edit_json(root / "models" / "models_info.json", to_metres)
    with pytest.raises(
        DatasetError, match=r"models_info\.json: object 1 diameter 0\.0748.* mm lies outside 1"
    ):
        BopDataset(root, "test")


def test_the_real_lmo_and_generated_data_pass_the_cross_checks(lmo_root, tmp_path):
    from prgcn_modules.data.synth import generate_dataset

    BopDataset(lmo_root, "test", preset="lmo")
    root = generate_dataset(
        tmp_path / "synth",
        num_scenes=1,
        frames_per_scene=2,
        seed=5,
        width=96,
        height=72,
        objects_per_frame=3,
        test_scenes=1,
        progress=False,
    )
    ds = BopDataset(root, "test")
    for frame in ds.frames:
        ds.load_rgb(frame)
        assert len(ds.load_masks(frame)) == len(frame.instances)
