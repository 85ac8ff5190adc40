"""Procedural object meshes for the synthetic generator.

Every mesh is in **metres**, in an object frame centred on its axis-aligned bounding box
(as BOP models are), with per-vertex colours (``mesh.visual.vertex_colors``, RGBA uint8)
that paint a procedural texture. Like real packaging, the colours tell an object's sides
apart *in every view*, not only through a small mark: each face of the box has its own
colour, the can's label and the mug's body change colour all the way round, the soap is
painted in four quadrants with a lighter top, the marker has a stripe on one side. So no
object except :func:`make_vase` has a symmetry its colours would hide, and most of the
surface changes colour under each turn that keeps the shape (``tests/unit/data/
test_meshes.py``). (Until generator version 2 the can's only cue to its turn about its axis
was a 40° seam mark and the box's top a uniform blue: the rotation was not observable in
most tabletop views, and trained models' rotation errors piled up at 180°.)

The built-in set (:func:`make_builtin_models`), object ids 1..6:

=====  =========  ==================================================  ======================
id     name       shape                                               symmetry
=====  =========  ==================================================  ======================
1      box        a cereal-box cuboid, 14 × 9 × 5 cm                  none (a colour per face)
2      can        a cylinder, r 3.3 cm, h 12 cm, with a label         none (colour-wheel label)
3      mug        a hollow cylinder with a bottom and a handle        none (handle, wheel)
4      soap       a rounded superellipsoid bar, 9 × 6 × 3.5 cm        none (quadrants, top)
5      marker     an elongated capsule, 15 cm, with a cap and clip    none (clip, side stripe)
6      vase       a surface of revolution with colour rings           continuous about z
=====  =========  ==================================================  ======================

Symmetries use the BOP ``models_info.json`` keys with offsets in metres:
``{"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import trimesh

from ..errors import InputError

__all__ = [
    "ProceduralModel",
    "make_box",
    "make_can",
    "make_mug",
    "make_soap",
    "make_marker",
    "make_vase",
    "make_builtin_models",
    "BUILTIN_MODEL_NAMES",
]

BUILTIN_MODEL_NAMES: dict[int, str] = {
    1: "box",
    2: "can",
    3: "mug",
    4: "soap",
    5: "marker",
    6: "vase",
}


class ProceduralModel(NamedTuple):
    """A built-in object model.

    Attributes:
        name: short name (``"box"``, ``"can"``, ...).
        mesh: the mesh in metres, object frame centred on its bounding box, vertex colours.
        symmetries: BOP ``models_info`` symmetry entries (offsets in metres); ``{}`` if none.
    """

    name: str
    mesh: trimesh.Trimesh
    symmetries: dict


ColorFn = Callable[[np.ndarray], np.ndarray]


def _check_sizes(**sizes: float) -> None:
    for name, value in sizes.items():
        if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
            raise InputError(f"{name} must be a positive length in metres; got {value!r}")


def _finish(mesh: trimesh.Trimesh, color_fn: ColorFn) -> trimesh.Trimesh:
    """Centre ``mesh`` on its bounding box and paint it with ``color_fn(vertices) -> (V,3)``."""
    mesh = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=True)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    rgb = np.clip(color_fn(np.asarray(mesh.vertices)), 0.0, 1.0)
    rgba = np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1)
    mesh.visual.vertex_colors = np.round(rgba * 255.0).astype(np.uint8)
    return mesh


def _mix(a: np.ndarray, b: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Per-vertex blend of two RGB colours, ``weight`` (V,) in [0, 1] picks ``b``."""
    weight = np.asarray(weight, dtype=np.float64)[:, None]
    return (1.0 - weight) * np.asarray(a, dtype=np.float64) + weight * np.asarray(b)


def _wheel(angle: np.ndarray, saturation: float = 0.75, value: float = 0.85) -> np.ndarray:
    """A colour for each angle (radians) about an axis: the hue circle, so that every turn
    about the axis changes the colour of every point (a label printed all the way round)."""
    hue = np.mod(np.asarray(angle, dtype=np.float64) / (2.0 * np.pi), 1.0)
    sector = hue * 6.0
    offsets = np.array([0.0, 4.0, 2.0])  # r, g, b: the standard HSV hexcone
    k = np.mod(sector[:, None] + offsets[None, :], 6.0)
    return value * (1.0 - saturation * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0))


def _revolve(profile: np.ndarray, sections: int) -> trimesh.Trimesh:
    """Surface of revolution of ``profile`` (n, 2) = (radius, z) about the z axis."""
    return trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)


def make_box(
    extents: tuple[float, float, float] = (0.14, 0.09, 0.05), *, max_edge: float = 0.004
) -> trimesh.Trimesh:
    """A cuboid ``extents`` (x, y, z) in metres, each face printed in its own colour, with
    stripes and a white logo on the +y face.

    Any view tells the faces it shows apart, so none of the box's 180° turns leaves it
    unchanged: the textured box has no symmetry.
    """
    _check_sizes(extent_x=extents[0], extent_y=extents[1], extent_z=extents[2], max_edge=max_edge)
    box = trimesh.creation.box(extents=extents)
    vertices, faces = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge)
    half = np.asarray(extents) / 2.0

    face_colors = np.array(
        [
            [[0.8, 0.15, 0.1], [0.9, 0.78, 0.15]],  # +x red, -x yellow
            [[0.15, 0.6, 0.2], [0.5, 0.2, 0.6]],  # +y green, -y purple
            [[0.1, 0.3, 0.75], [0.9, 0.9, 0.85]],  # +z blue, -z white
        ]
    )

    def paint(v: np.ndarray) -> np.ndarray:
        relative = v / half
        axis = np.argmax(np.abs(relative), axis=1)  # the face a vertex lies on
        side = (relative[np.arange(len(v)), axis] < 0).astype(np.int64)
        color = face_colors[axis, side].copy()
        stripes = np.sin(2.0 * np.pi * (v[:, 0] + v[:, 1]) / 0.035) > 0.3
        color[stripes] *= 0.8
        logo = (v[:, 0] - 0.3 * half[0]) ** 2 + (v[:, 2] + 0.1 * half[2]) ** 2 < (0.012**2)
        color[logo & (v[:, 1] > half[1] - 1e-6)] = [0.95, 0.95, 0.95]
        return color

    return _finish(trimesh.Trimesh(vertices, faces, process=False), paint)


def make_can(
    radius: float = 0.033, height: float = 0.12, *, sections: int = 64, rings: int = 40
) -> trimesh.Trimesh:
    """A closed cylinder (radius, height in metres) with a printed label and a seam mark.

    The label's colour turns through the hue circle once around the axis (a dark vertical mark
    at +x where it starts), with a light band above mid-height and a red lid on top: every
    turn about the axis and the upside-down turn change the colour of the whole label.
    """
    _check_sizes(radius=radius, height=height)
    z = np.linspace(0.0, height, rings)
    lip = 0.06 * radius
    profile = np.concatenate(
        [
            [[0.0, 0.0], [radius - lip, 0.0]],
            np.stack([np.full_like(z, radius), z], axis=1),
            [[radius - lip, height], [0.0, height]],
        ]
    )

    def paint(v: np.ndarray) -> np.ndarray:
        zn = (v[:, 2] - v[:, 2].min()) / height
        color = np.tile([0.75, 0.75, 0.78], (len(v), 1))
        color[zn >= 0.88] = [0.75, 0.2, 0.15]  # the lid
        angle = np.arctan2(v[:, 1], v[:, 0])
        label = (zn > 0.12) & (zn < 0.88)
        color[label] = _wheel(angle[label])
        band = (zn > 0.55) & (zn < 0.68)
        color[band] = [0.95, 0.9, 0.8]
        mark = label & (np.abs(angle) < 0.1)
        color[mark] = [0.05, 0.05, 0.05]
        return color

    return _finish(_revolve(profile, sections), paint)


def make_mug(
    radius: float = 0.04,
    height: float = 0.095,
    wall: float = 0.005,
    *,
    handle_radius: float = 0.03,
    handle_thickness: float = 0.008,
    sections: int = 64,
) -> trimesh.Trimesh:
    """A mug: hollow cylinder (outer ``radius``, ``height``, ``wall`` thickness), a closed
    bottom and a torus handle on the +x side, in metres. The outside is printed with the hue
    circle around the axis (pale, so the purple rim and red heart stand out), so its turn
    about the axis shows when the handle is hidden; the inside is cream."""
    _check_sizes(
        radius=radius,
        height=height,
        wall=wall,
        handle_radius=handle_radius,
        handle_thickness=handle_thickness,
    )
    if wall >= radius:
        raise InputError(f"wall must be thinner than the radius {radius}; got {wall}")
    inner = radius - wall
    z = np.linspace(0.0, height, 24)
    profile = np.concatenate(
        [
            [[0.0, 0.0]],
            np.stack([np.full_like(z, radius), z], axis=1),
            np.stack([np.full_like(z, inner), z[::-1]], axis=1)[:-1],
            [[inner, wall], [0.0, wall]],
        ]
    )
    body = _revolve(profile, sections)
    handle = trimesh.creation.torus(
        major_radius=handle_radius * 0.8,
        minor_radius=handle_thickness / 2.0,
        major_sections=32,
        minor_sections=12,
    )
    # torus in the x-z plane, centred on the wall at mid height
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([radius + 0.25 * handle_radius, 0.0, height / 2.0])
    keep = handle.vertices[handle.faces].mean(axis=1)[:, 0] > radius - 0.3 * wall
    handle.update_faces(keep)
    handle.remove_unreferenced_vertices()
    mug = trimesh.util.concatenate([body, handle])

    def paint(v: np.ndarray) -> np.ndarray:
        zn = (v[:, 2] - v[:, 2].min()) / height
        color = np.tile([0.9, 0.88, 0.82], (len(v), 1))
        axis_x = v[:, 0].min() + radius  # the body's axis (the mesh is centred on its box)
        outside = np.hypot(v[:, 0] - axis_x, v[:, 1]) > radius - 0.5 * wall
        angle = np.arctan2(v[:, 1], v[:, 0] - axis_x)
        color[outside] = _wheel(angle[outside], saturation=0.55, value=0.9)
        color[zn > 0.85] = [0.55, 0.15, 0.45]
        heart = ((v[:, 0] + 0.3 * radius) ** 2 + (zn * height - 0.45 * height) ** 2) < 0.015**2
        color[heart & (v[:, 1] < 0)] = [0.8, 0.1, 0.2]
        return color

    return _finish(mug, paint)


def make_soap(
    extents: tuple[float, float, float] = (0.09, 0.06, 0.035),
    *,
    roundness: float = 0.35,
    subdivisions: int = 4,
) -> trimesh.Trimesh:
    """A rounded bar: a superellipsoid with semi-axes ``extents / 2`` (metres) and exponent
    ``roundness`` (1 = ellipsoid, → 0 = box), painted in four colours by the quadrant of
    (x, y), with a diagonal gradient and a lighter top (z > 0)."""
    _check_sizes(extent_x=extents[0], extent_y=extents[1], extent_z=extents[2], roundness=roundness)
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    unit = np.asarray(sphere.vertices)
    shaped = np.sign(unit) * np.abs(unit) ** roundness * (np.asarray(extents) / 2.0)
    half = np.asarray(extents) / 2.0

    def paint(v: np.ndarray) -> np.ndarray:
        quadrants = np.array(
            [[[0.15, 0.55, 0.55], [0.3, 0.35, 0.85]], [[0.9, 0.55, 0.15], [0.9, 0.35, 0.65]]]
        )  # [x > 0][y > 0]: teal, blue, orange, pink
        color = quadrants[(v[:, 0] > 0).astype(int), (v[:, 1] > 0).astype(int)]
        diagonal = np.clip((v[:, 0] / half[0] + 0.5 * v[:, 1] / half[1] + 1.5) / 3.0, 0, 1)
        color = color * (0.8 + 0.2 * diagonal)[:, None]
        top = v[:, 2] > 0.0
        color[top] = _mix(color[top], [1.0, 1.0, 1.0], np.full(int(top.sum()), 0.35))
        return color

    return _finish(trimesh.Trimesh(shaped, sphere.faces, process=False), paint)


def make_marker(
    length: float = 0.15, radius: float = 0.011, *, sections: int = 32
) -> trimesh.Trimesh:
    """An elongated pen: a capsule along x (``length`` end to end, ``radius``, metres), a
    coloured cap on +x, a clip strip on the cap's +z side, a red stripe along the +y side and
    the hue circle mixed in around the long axis (its turn about that axis shows from every
    side)."""
    _check_sizes(length=length, radius=radius)
    if length <= 2 * radius:
        raise InputError(f"length must exceed the diameter {2 * radius}; got {length}")
    body = trimesh.creation.capsule(
        height=length - 2 * radius, radius=radius, count=[sections, sections]
    )
    body.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    clip = trimesh.creation.box(extents=(0.35 * length, 0.006, 0.003))
    clip.apply_translation([0.22 * length, 0.0, radius + 0.0015])
    marker = trimesh.util.concatenate([body, clip])

    def paint(v: np.ndarray) -> np.ndarray:
        xn = v[:, 0] / (length / 2.0)
        color = np.tile([0.95, 0.95, 0.92], (len(v), 1))
        color[xn > 0.1] = [0.1, 0.2, 0.75]
        color[(xn > -0.45) & (xn < -0.1)] = [0.85, 0.8, 0.2]
        color = _mix(color, _wheel(np.arctan2(v[:, 2], v[:, 1])), np.full(len(v), 0.45))
        color[v[:, 1] > 0.7 * radius] = [0.8, 0.1, 0.1]
        color[v[:, 2] > radius + 1e-4] = [0.15, 0.15, 0.15]
        return color

    return _finish(marker, paint)


def make_vase(
    height: float = 0.16, max_radius: float = 0.045, *, sections: int = 48, rings: int = 40
) -> trimesh.Trimesh:
    """A closed surface of revolution about z (``height``, widest ``max_radius``, metres)
    coloured in rings that depend on z only: continuously symmetric about its z axis."""
    _check_sizes(height=height, max_radius=max_radius)
    s = np.linspace(0.0, 1.0, rings)
    r = max_radius * (0.55 + 0.45 * np.sin(np.pi * (0.15 + 0.85 * s)) - 0.2 * s**2)
    profile = np.concatenate([[[0.0, 0.0]], np.stack([r, s * height], axis=1), [[0.0, height]]])

    def paint(v: np.ndarray) -> np.ndarray:
        zn = (v[:, 2] - v[:, 2].min()) / height
        rings_on = (np.sin(2 * np.pi * zn * 6.0) > 0.0).astype(np.float64)
        return _mix([0.2, 0.55, 0.55], [0.9, 0.75, 0.5], rings_on)

    return _finish(_revolve(profile, sections), paint)


def make_builtin_models() -> dict[int, ProceduralModel]:
    """The six built-in procedural models keyed by object id (1..6); deterministic."""
    continuous_z = {"symmetries_continuous": [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]}
    return {
        1: ProceduralModel("box", make_box(), {}),
        2: ProceduralModel("can", make_can(), {}),
        3: ProceduralModel("mug", make_mug(), {}),
        4: ProceduralModel("soap", make_soap(), {}),
        5: ProceduralModel("marker", make_marker(), {}),
        6: ProceduralModel("vase", make_vase(), continuous_z),
    }
