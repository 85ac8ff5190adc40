"""Pictures of poses: silhouettes from points agree with the rendered mesh, outlines land on
the silhouette's border, green/red follow correctness, bad poses draw nothing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import trimesh

from prgcn_modules.data.meshes_io import sample_surface_points
from prgcn_modules.data.render import RayCastRenderer
from prgcn_modules.engine.pictures import (
    CORRECT,
    TRUTH,
    WRONG,
    SheetPose,
    draw_label,
    draw_outline,
    draw_sheet_frame,
    pick_frames,
    pose_silhouette,
    tile_images,
    write_png,
)
from prgcn_modules.errors import InputError, ShapeError

K = np.array([[400.0, 0, 80], [0, 400.0, 60], [0, 0, 1]])
SHAPE = (120, 160)
# tilted so the torus shows its hole; 0.5 m ahead of the camera
R = cv2.Rodrigues(np.array([0.5, 0.3, 0.0]))[0]
T = np.array([0.01, -0.005, 0.5])


@pytest.fixture(scope="module")
def torus():
    mesh = trimesh.creation.torus(major_radius=0.05, minor_radius=0.015)
    points = sample_surface_points(mesh, 2000, seed=np.random.default_rng(0))
    return mesh, np.asarray(points, dtype=np.float64), RayCastRenderer({7: mesh})


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_the_silhouette_of_points_is_the_rendered_mesh_s_with_its_hole(torus):
    mesh, points, renderer = torus
    rendered = pose_silhouette(R, T, K, SHAPE, renderer=renderer, obj_id=7)
    splat = pose_silhouette(R, T, K, SHAPE, points=points)
    assert rendered.sum() > 1000
    assert iou(rendered, splat) > 0.85
    centre = np.round(K @ T / T[2]).astype(int)[:2]  # the hole: the torus's centre
    assert not rendered[centre[1], centre[0]] and not splat[centre[1], centre[0]]
    # every projected vertex lies in the rendered silhouette (or on its one-pixel border)
    posed = mesh.vertices @ R.T + T
    u = np.round(K[0, 0] * posed[:, 0] / posed[:, 2] + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * posed[:, 1] / posed[:, 2] + K[1, 2]).astype(int)
    grown = cv2.dilate(rendered.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert grown[v, u].all()


def test_the_outline_lands_on_the_silhouette_s_border(torus):
    _, _, renderer = torus
    mask = pose_silhouette(R, T, K, SHAPE, renderer=renderer, obj_id=7)
    canvas = np.zeros((*SHAPE, 3), dtype=np.uint8)
    draw_outline(canvas, mask, (0, 255, 0), thickness=1)
    drawn = canvas.any(axis=2)
    kernel = np.ones((3, 3), np.uint8)
    border = mask & ~(cv2.erode(mask.astype(np.uint8), kernel) > 0)  # inner border pixels
    assert drawn.sum() > 0 and (drawn == border).mean() > 0.99
    assert (canvas[drawn] == (0, 255, 0)).all()
    count, _ = cv2.connectedComponents(drawn.astype(np.uint8))
    assert count - 1 == 2  # the outer contour and the hole's
    with pytest.raises(ShapeError, match=r"mask must have the canvas's shape \(120, 160\)"):
        draw_outline(canvas, mask[:10], (0, 255, 0))


def test_bad_poses_have_no_silhouette_and_bad_arguments_are_named(torus):
    _, points, renderer = torus
    for rotation, translation in (
        (np.full((3, 3), np.nan), T),
        (R, np.array([0.0, np.inf, 0.5])),
        (2 * R, T),  # not a rotation
        (R, np.array([0.0, 0.0, -1.0])),  # behind the camera
    ):
        assert not pose_silhouette(rotation, translation, K, SHAPE, points=points).any()
        assert not pose_silhouette(
            rotation, translation, K, SHAPE, renderer=renderer, obj_id=7
        ).any()
    canvas = np.zeros((*SHAPE, 3), dtype=np.uint8)
    assert draw_outline(canvas, np.zeros(SHAPE, bool), (255, 0, 0)).sum() == 0
    with pytest.raises(InputError, match="either points=.* or renderer= with obj_id="):
        pose_silhouette(R, T, K, SHAPE)
    with pytest.raises(InputError, match="obj_id=None"):
        pose_silhouette(R, T, K, SHAPE, renderer=renderer)
    with pytest.raises(InputError, match=r"shape must be \(H, W\).*got \(120,\)"):
        pose_silhouette(R, T, K, (120,), points=points)
    with pytest.raises(ShapeError, match=r"points must have shape \(P, 3\); got \(3, 2000\)"):
        pose_silhouette(R, T, K, SHAPE, points=points.T)
    with pytest.raises(ShapeError, match=r"K must have shape \(3, 3\)"):
        pose_silhouette(R, T, K[:2], SHAPE, points=points)


def square(top, left, size=20):
    def silhouette(obj_id, rotation, translation, K, shape):
        mask = np.zeros(shape, dtype=bool)
        if np.isfinite(rotation).all():
            mask[top : top + size, left : left + size] = True
        return mask

    return silhouette


def test_a_sheet_tile_colours_each_estimate_by_its_correctness():
    rgb = np.zeros((120, 160, 3), dtype=np.uint8)
    truth_pose = (np.eye(3), np.array([0.0, 0.0, 0.5]))

    def tile(correct, rotation=None):
        rotation = np.eye(3) if rotation is None else rotation
        pose = SheetPose(1, "ape", rotation, np.zeros(3), *truth_pose, correct=correct)
        calls = []

        def silhouette(obj_id, R, t, K, shape):  # the truth on the left, the estimate right
            calls.append(np.asarray(R))
            left = 10 if len(calls) % 2 else 100
            return square(60, left)(obj_id, R, t, K, shape)

        return draw_sheet_frame(rgb, K, [pose], silhouette, width=160)

    for correct, colour, other in ((True, CORRECT, WRONG), (False, WRONG, CORRECT)):
        image = tile(correct)
        estimate = image[55:85, 95:125]
        assert (estimate == colour).all(axis=2).sum() > 40
        assert not (image == other).all(axis=2).any()
        assert (image[55:85, 5:35] == TRUTH).all(axis=2).sum() > 40  # the truth, in white
    missed = tile(False, rotation=np.full((3, 3), np.nan))  # a miss: no estimate outline
    assert not (missed == WRONG).all(axis=2)[55:85, 95:125].any()
    half = draw_sheet_frame(np.zeros((240, 320, 3), np.uint8), K, [], square(0, 0), width=160)
    assert half.shape == (120, 160, 3)


def test_a_real_bad_estimate_does_not_stop_the_tile(torus):
    _, points, _ = torus
    poses = [
        SheetPose(7, "torus", np.full((3, 3), np.nan), np.full(3, np.nan), R, T, False),
        SheetPose(7, "torus", R, T, R, T, True),
    ]

    def silhouette(obj_id, rotation, translation, K, shape):
        return pose_silhouette(rotation, translation, K, shape, points=points)

    image = draw_sheet_frame(np.zeros((120, 160, 3), np.uint8), K, poses, silhouette, width=160)
    assert (image == CORRECT).all(axis=2).sum() > 50


def test_pick_frames_is_evenly_spaced_and_deterministic():
    keys = [(0, i) for i in range(10)] + [(0, 3)]
    assert pick_frames(keys, 4) == [(0, 0), (0, 3), (0, 6), (0, 9)]
    assert pick_frames(keys[::-1], 4) == pick_frames(keys, 4)
    assert pick_frames(keys[:3], 6) == [(0, 0), (0, 1), (0, 2)]
    with pytest.raises(InputError, match="count must be an integer >= 1; got 0"):
        pick_frames(keys, 0)


def test_tiles_and_labels():
    tiles = [np.full((30, 40, 3), v, np.uint8) for v in (50, 100, 150, 200)]
    sheet = tile_images(tiles, columns=3, gap=4, header="legend")
    assert sheet.shape == (26 + 2 * 30 + 3 * 4, 3 * 40 + 4 * 4, 3)
    assert (sheet[26 + 4 + 30 + 4 + 5, 4 + 5] == 200).all()  # the 4th tile starts row 2
    with pytest.raises(InputError, match="at least one tile"):
        tile_images([])
    canvas = np.zeros((20, 60, 3), np.uint8)
    draw_label(canvas, "a long label that does not fit", (55, 0), (255, 0, 0))
    assert (canvas[..., 0] > 128).any() and (canvas[..., 1:] == 0).all()


def test_write_png_round_trips_and_leaves_no_temporary(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[1, 2] = (255, 0, 0)
    write_png(tmp_path / "a" / "rgb.png", rgb)
    back = cv2.cvtColor(cv2.imread(str(tmp_path / "a" / "rgb.png")), cv2.COLOR_BGR2RGB)
    assert np.array_equal(back, rgb)
    mask = np.zeros((4, 5), bool)
    mask[3, 4] = True
    write_png(tmp_path / "a" / "mask.png", mask)
    assert np.array_equal(cv2.imread(str(tmp_path / "a" / "mask.png"), 0) > 0, mask)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["mask.png", "rgb.png"]
    with pytest.raises(ShapeError, match=r"bad\.png: image must be .*got float64 \(4, 5\)"):
        write_png(tmp_path / "bad.png", np.zeros((4, 5)))
