"""Procedural meshes: units, frame, colours, and the symmetries the colours keep or break."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from pykdtree.kdtree import KDTree

from prgcn_modules.data.meshes import (
    BUILTIN_MODEL_NAMES,
    make_box,
    make_builtin_models,
    make_can,
    make_marker,
    make_mug,
    make_soap,
    make_vase,
)
from prgcn_modules.errors import InputError


@pytest.fixture(scope="module")
def builtin():
    return make_builtin_models()


def _rotation(axis: str, degrees: float) -> np.ndarray:
    vector = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}[axis]
    return trimesh.transformations.rotation_matrix(np.deg2rad(degrees), vector)[:3, :3]


def _colour_kept(mesh: trimesh.Trimesh, R: np.ndarray) -> float:
    """The fraction of surface points whose colour a turn R leaves (nearly) as it was."""
    points, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    vertices = KDTree(np.asarray(mesh.vertices))
    _, nearest = vertices.query(points, k=1)
    _, nearest_rot = vertices.query(points @ R.T, k=1)
    colors = mesh.visual.vertex_colors[:, :3].astype(np.int64)
    diff = np.abs(colors[nearest_rot.astype(np.int64)] - colors[nearest.astype(np.int64)])
    return float(np.mean(diff.max(axis=1) < 40))


def _looks_unchanged(mesh: trimesh.Trimesh, R: np.ndarray) -> bool:
    """Whether rotating the mesh by R leaves shape and colour (nearly) as they were.

    Surface points are rotated; the shape is kept when they still lie on the surface (a dense
    surface sample within 2 mm), the colour when the nearest vertices of a point and of its
    rotated copy have the same colour.
    """
    points, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    dense, _ = trimesh.sample.sample_surface(mesh, 80000, seed=1)
    off_surface, _ = KDTree(dense).query(points @ R.T, k=1)
    shape_kept = np.mean(off_surface < 0.002) > 0.99
    return bool(shape_kept and _colour_kept(mesh, R) > 0.97)


def test_builtin_ids_names_and_units(builtin):
    assert sorted(builtin) == [1, 2, 3, 4, 5, 6]
    for obj_id, model in builtin.items():
        assert model.name == BUILTIN_MODEL_NAMES[obj_id]
        mesh = model.mesh
        assert isinstance(mesh, trimesh.Trimesh)
        assert 0.01 < mesh.extents.min() and mesh.extents.max() < 0.3  # metres, object sized
        np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-9)  # bbox-centred
        assert mesh.visual.kind == "vertex"
        colors = mesh.visual.vertex_colors
        assert colors.shape == (len(mesh.vertices), 4) and colors.dtype == np.uint8
        assert len(np.unique(colors[:, :3], axis=0)) >= 2, "a procedural texture has colours"


def test_builtin_is_deterministic(builtin):
    again = make_builtin_models()
    for obj_id, model in builtin.items():
        np.testing.assert_array_equal(model.mesh.vertices, again[obj_id].mesh.vertices)
        np.testing.assert_array_equal(
            model.mesh.visual.vertex_colors, again[obj_id].mesh.visual.vertex_colors
        )


def test_only_the_vase_declares_a_symmetry(builtin):
    symmetric = {obj_id for obj_id, m in builtin.items() if m.symmetries}
    assert symmetric == {6}
    (entry,) = builtin[6].symmetries["symmetries_continuous"]
    assert entry["axis"] == [0.0, 0.0, 1.0] and entry["offset"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("degrees", [37.0, 90.0, 180.0, 251.0])
def test_vase_is_unchanged_by_any_turn_about_z(builtin, degrees):
    assert _looks_unchanged(builtin[6].mesh, _rotation("z", degrees))


@pytest.mark.parametrize("obj_id", [1, 2, 3, 4, 5])
def test_textures_break_every_symmetry_of_the_shape(builtin, obj_id):
    mesh = builtin[obj_id].mesh
    for axis, degrees in (("z", 180), ("x", 180), ("y", 180), ("z", 90), ("x", 90)):
        assert not _looks_unchanged(mesh, _rotation(axis, degrees)), (obj_id, axis, degrees)


# The turns that keep each shape (or nearly: the mug without its handle, the marker without
# its clip): a view must tell them apart from the colours of much of what it sees, not from a
# small mark that most views miss (generator version 1's can: 5 % of its surface changed).
SHAPE_TURNS = {
    1: [("x", 180), ("y", 180), ("z", 180)],
    2: [("z", 45), ("z", 90), ("z", 180), ("x", 180)],
    3: [("z", 45), ("z", 90), ("z", 180)],
    4: [("x", 180), ("y", 180), ("z", 180)],
    5: [("x", 90), ("x", 180), ("z", 180)],
}


@pytest.mark.parametrize("obj_id", sorted(SHAPE_TURNS))
def test_much_of_the_surface_changes_colour_under_each_turn_of_the_shape(builtin, obj_id):
    for axis, degrees in SHAPE_TURNS[obj_id]:
        kept = _colour_kept(builtin[obj_id].mesh, _rotation(axis, degrees))
        assert kept < 0.6, (builtin[obj_id].name, axis, degrees, kept)


def test_the_vase_keeps_its_colours_under_every_turn_about_z(builtin):
    assert _colour_kept(builtin[6].mesh, _rotation("z", 90)) > 0.97


def test_box_extents_and_closed_surface():
    box = make_box((0.1, 0.06, 0.04))
    np.testing.assert_allclose(box.extents, [0.1, 0.06, 0.04], atol=1e-12)
    assert box.is_watertight
    assert np.isclose(box.volume, 0.1 * 0.06 * 0.04)


def test_can_and_vase_are_closed_surfaces_of_revolution():
    can = make_can(radius=0.03, height=0.1)
    np.testing.assert_allclose(can.extents, [0.06, 0.06, 0.1], atol=1e-9)
    assert can.is_watertight
    radius = np.linalg.norm(can.vertices[:, :2], axis=1)
    assert radius.max() == pytest.approx(0.03)
    assert make_vase().is_watertight


def test_mug_has_a_hole_and_a_handle_on_plus_x():
    mug = make_mug(radius=0.04, height=0.09, wall=0.005)
    assert mug.extents[1] == pytest.approx(0.08, abs=1e-3)
    assert mug.extents[0] > 0.08 + 0.01  # the handle sticks out along x
    axis_x = mug.bounds[0, 0] + 0.04  # the body's axis (the mesh is centred on its box)
    # a ray straight down the axis passes the open top and stops at the bottom, not the rim
    origin, down = [[axis_x, 0.0, 1.0]], [[0.0, 0.0, -1.0]]
    hits, _, _ = mug.ray.intersects_location(origin, down, multiple_hits=False)
    assert hits[0, 2] < mug.bounds[0, 2] + 0.006


def test_soap_and_marker_shapes():
    soap = make_soap((0.09, 0.06, 0.035))
    np.testing.assert_allclose(soap.extents, [0.09, 0.06, 0.035], rtol=1e-6)
    marker = make_marker(length=0.15, radius=0.011)
    assert marker.extents[0] == pytest.approx(0.15, abs=1e-6)
    assert marker.extents[0] > 5 * marker.extents[1]  # elongated


@pytest.mark.parametrize(
    ("factory", "kwargs", "match"),
    [
        (make_box, {"extents": (0.1, -0.1, 0.1)}, "extent_y must be a positive length"),
        (make_can, {"radius": 0.0}, "radius must be a positive length"),
        (make_mug, {"wall": 0.05}, "wall must be thinner than the radius"),
        (make_marker, {"length": 0.02, "radius": 0.011}, "length must exceed the diameter"),
        (make_vase, {"height": float("nan")}, "height must be a positive length"),
        (make_soap, {"roundness": -1.0}, "roundness must be a positive length"),
    ],
)
def test_bad_sizes_raise(factory, kwargs, match):
    with pytest.raises(InputError, match=match):
        factory(**kwargs)
