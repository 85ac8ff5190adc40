"""Mutations of a BOP dataset and the oracle that judges what the library made of them.

A mutation changes one field of one JSON file, one image or one mesh of a dataset; it is
applied to a *shadow* of the dataset (folders and files symlinked, the mutated file written
for real), so the source is never touched and a mutation costs milliseconds.

:func:`run_pipeline` opens the shadow as training and evaluation do (``BopDataset``, every
mesh, ``ObjectSampleDataset``, every sample through ``SafeDataset`` catching only the
library's own errors) and returns an :class:`Outcome`:

- ``refused``: a :class:`~prgcn_modules.errors.PrgcnError` at open; the tests check that the
  message names the file (and the key);
- ``skipped``: it opened, and more instances than in the untouched dataset were skipped and
  counted (at indexing, with a reason, or at sample time as a ``BadSample`` whose reason
  names the file);
- ``accepted``: it opened and made as many samples as before.

Any other exception escapes (a raw exception: the test fails). :func:`check_invariants`
then checks an opened dataset and its samples against the physical limits and against
the files (no NaN, no impossible value, every value as the file says): a violation is a
*silent* bad input, the failure this suite exists to catch.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from prgcn_modules.data.bop import ROTATION_TOLERANCE, BopDataset
from prgcn_modules.data.samples import ObjectSampleDataset
from prgcn_modules.engine.data import BadSample, SafeDataset
from prgcn_modules.errors import PrgcnError

MM = 1000.0

# --------------------------------------------------------------------------------------------
# shadows


def shadow(source: Path, target: Path, replace: dict[str, bytes | None]) -> Path:
    """A copy of ``source`` at ``target`` whose entries are symlinks, except the files in
    ``replace`` (relative paths): written with the given bytes, or left out when None."""
    wanted = {Path(p) for p in replace}
    parents = {parent for p in wanted for parent in p.parents if parent != Path(".")}

    def walk(relative: Path) -> None:
        folder = target / relative
        folder.mkdir(parents=True, exist_ok=True)
        for entry in sorted((source / relative).iterdir()):
            rel = relative / entry.name
            if rel in wanted:
                data = replace[str(rel)]
                if data is not None:
                    (target / rel).write_bytes(data)
            elif rel in parents:
                walk(rel)
            else:
                os.symlink(entry.resolve(), target / rel)
        for rel in wanted:  # new files (e.g. an extra image)
            if rel.parent == relative and not (target / rel).exists() and replace[str(rel)]:
                (target / rel).write_bytes(replace[str(rel)])

    walk(Path("."))
    return target


# --------------------------------------------------------------------------------------------
# the pipeline and its outcome


@dataclass
class Outcome:
    kind: str  # "refused", "skipped" or "accepted"
    error: str = ""
    produced: int = 0
    skipped: int = 0
    reasons: list[str] = field(default_factory=list)
    bop: BopDataset | None = None
    samples: list[Any] = field(default_factory=list)


SAMPLE_OPTIONS = {
    "num_points": 32,
    "min_points": 8,
    "num_model_points": 32,
    "num_gt_points": 32,
    "surface_pool_size": 256,
}


def run_pipeline(
    root: Path,
    *,
    split: str = "test",
    preset: str | None = None,
    samples: bool = True,
    meshes: bool = True,
) -> Outcome:
    """Open ``root`` as train/eval do and make every sample (module docstring); with
    ``samples=False`` only open it (and load the meshes unless ``meshes=False``)."""
    try:
        bop = BopDataset(root, split, preset=preset)
        for model in bop.models.values() if meshes else ():
            model.mesh  # noqa: B018 - loads and checks the mesh
        if not samples:
            return Outcome("accepted", bop=bop)
        dataset = ObjectSampleDataset(bop, **SAMPLE_OPTIONS)
    except PrgcnError as error:
        return Outcome("refused", error=str(error))
    safe = SafeDataset(dataset, catch=(PrgcnError,))
    made, bad = [], []
    for index in range(len(dataset)):
        item = safe[index]
        (bad if isinstance(item, BadSample) else made).append(item)
    # an instance that fails at sample time is counted in runtime_stats (and replaced by the
    # next one) or returned as a BadSample with the library's error as its reason
    counted = dataset.index_stats.skipped + dataset.runtime_stats.skipped
    reasons = [f"{reason} x{count}" for reason, count in sorted(counted.items())]
    reasons += [item.reason for item in bad]
    return Outcome(
        "accepted",
        produced=len(made),
        skipped=sum(counted.values()) + len(bad),
        reasons=reasons,
        bop=bop,
        samples=made,
    )


def judge(outcome: Outcome, baseline: Outcome) -> Outcome:
    """``accepted`` becomes ``skipped`` when more instances were skipped than in the baseline."""
    if outcome.kind == "accepted" and outcome.skipped > baseline.skipped:
        outcome.kind = "skipped"
    return outcome


# --------------------------------------------------------------------------------------------
# invariants: physical limits and fidelity to the files


def _rotation_ok(R: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> bool:
    R = np.asarray(R, dtype=np.float64)
    return (
        bool(np.isfinite(R).all())
        and float(np.abs(R @ R.T - np.eye(3)).max()) <= tolerance
        and float(np.linalg.det(R)) > 0
    )


def check_invariants(outcome: Outcome, root: Path) -> list[str]:
    """Every violation of a physical limit or of the files' content (empty: none)."""
    bop = outcome.bop
    problems: list[str] = []
    if bop is None:
        return problems
    camera = json.loads((root / "camera.json").read_text())
    K = bop.camera.K
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.isfinite(K).all()):
        problems.append(f"camera K {K.tolist()}")
    if not (bop.camera.depth_scale > 0 and math.isfinite(bop.camera.depth_scale)):
        problems.append(f"camera depth_scale {bop.camera.depth_scale}")
    for key, value in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2])):
        if float(camera[key]) != value:
            problems.append(f"camera {key} read as {value}, file {camera[key]!r}")
    problems += _implausible_camera("camera", K, bop.camera.depth_scale, bop.camera)
    cache: dict[Path, dict] = {}

    def scene_file(frame, name):
        path = frame.scene_dir / name
        if path not in cache:
            cache[path] = json.loads(path.read_text())
        return cache[path]

    for frame in bop.frames:
        if not (frame.K[0, 0] > 0 and frame.K[1, 1] > 0 and np.isfinite(frame.K).all()):
            problems.append(f"frame {frame.im_id} K {frame.K.tolist()}")
        if not np.array_equal(frame.K[2], [0, 0, 1]):
            problems.append(f"frame {frame.im_id} K last row {frame.K[2].tolist()}")
        if not (frame.depth_scale > 0 and math.isfinite(frame.depth_scale)):
            problems.append(f"frame {frame.im_id} depth_scale {frame.depth_scale}")
        problems += _implausible_camera(
            f"frame {frame.im_id}", frame.K, frame.depth_scale, bop.camera
        )
        cam = scene_file(frame, "scene_camera.json")[str(frame.im_id)]
        if "cam_K" in cam and not np.array_equal(np.reshape(cam["cam_K"], (3, 3)), frame.K):
            problems.append(f"frame {frame.im_id} K differs from the file")
        expected_scale = cam.get("depth_scale", bop.camera.depth_scale)
        if float(expected_scale) != frame.depth_scale:
            problems.append(f"frame {frame.im_id} depth_scale differs from the file")
        gts = scene_file(frame, "scene_gt.json")[str(frame.im_id)]
        for instance in frame.instances:
            entry = gts[instance.gt_index]
            if not _rotation_ok(instance.R):
                problems.append(f"frame {frame.im_id} gt {instance.gt_index} R not a rotation")
            if not (np.isfinite(instance.t).all() and instance.t[2] > 0):
                problems.append(f"frame {frame.im_id} instance {instance.gt_index} t {instance.t}")
            if not PLAUSIBLE["t_z_m"][0] <= instance.t[2] <= PLAUSIBLE["t_z_m"][1]:
                problems.append(f"frame {frame.im_id} t_z {instance.t[2]} m: a unit error")
            if not np.array_equal(np.reshape(entry["cam_R_m2c"], (3, 3)), instance.R):
                problems.append(f"frame {frame.im_id} R differs from the file")
            if not np.allclose(np.asarray(entry["cam_t_m2c"]) / MM, instance.t, rtol=1e-12):
                problems.append(f"frame {frame.im_id} t differs from the file")
            if entry["obj_id"] != instance.obj_id:
                problems.append(f"frame {frame.im_id} obj_id differs from the file")
        for info in frame.gt_info or ():
            counts = (info.px_count_all, info.px_count_valid, info.px_count_visib)
            if min(counts) < 0 or max(info.px_count_valid, info.px_count_visib) > counts[0]:
                problems.append(f"frame {frame.im_id} gt_info counts {counts}")
            if not 0 <= info.visib_fract <= 1:
                problems.append(f"frame {frame.im_id} visib_fract {info.visib_fract}")
    models_info = json.loads((bop.models_dir / "models_info.json").read_text())
    for obj_id, model in bop.models.items():
        entry = models_info[str(obj_id)]
        sizes = np.array([entry[f"size_{a}"] for a in "xyz"], dtype=float) / MM
        if not (model.diameter > 0 and math.isfinite(model.diameter)):
            problems.append(f"object {obj_id} diameter {model.diameter}")
        if not PLAUSIBLE["diameter_m"][0] <= model.diameter <= PLAUSIBLE["diameter_m"][1]:
            problems.append(f"object {obj_id} diameter {model.diameter} m: a unit error")
        if not sizes.max() * (1 - 1e-3) - 1e-9 <= model.diameter <= np.linalg.norm(sizes) * 1.001:
            problems.append(f"object {obj_id} diameter {model.diameter} vs box {sizes}")
        if model.diameter != float(entry["diameter"]) / MM:
            problems.append(f"object {obj_id} diameter differs from the file")
        if not np.allclose(model.extents, sizes, rtol=1e-12) or (model.extents < 0).any():
            problems.append(f"object {obj_id} extents {model.extents}")
        for transform in model.symmetries_discrete:
            if not (_rotation_ok(transform[:3, :3]) and np.isfinite(transform).all()):
                problems.append(f"object {obj_id} symmetry {transform.tolist()}")
        for sym in model.symmetries_continuous:
            if abs(float(np.linalg.norm(sym["axis"])) - 1) > 1e-2:
                problems.append(f"object {obj_id} symmetry axis {sym['axis']}")
        mesh = model.__dict__.get("mesh")  # only when loaded
        if mesh is not None:
            vertices = np.asarray(mesh.vertices)
            if not np.isfinite(vertices).all() or not mesh.area > 0:
                problems.append(f"object {obj_id} mesh not finite or without area")
            low, high = vertices.min(0), vertices.max(0)
            tolerance = 0.02 * model.diameter + 0.5 / MM
            if np.abs(high - low - model.extents).max() > tolerance:
                problems.append(f"object {obj_id} mesh box differs from models_info")
    for sample in outcome.samples:
        for name, value in sample._asdict().items():
            if isinstance(value, np.ndarray) and value.dtype.kind == "f":
                if not np.isfinite(value).all():
                    problems.append(f"sample {sample.obj_id}/{sample.im_id} {name} not finite")
        if not (sample.diameter > 0 and _rotation_ok(sample.rotation, ROTATION_TOLERANCE + 1e-6)):
            problems.append(f"sample {sample.obj_id}/{sample.im_id} diameter or rotation")
        if not (sample.points[:, 2] > 0).all():
            problems.append(f"sample {sample.obj_id}/{sample.im_id} points behind the camera")
        if not (0 <= sample.rgb_crop.min() and sample.rgb_crop.max() <= 1):
            problems.append(f"sample {sample.obj_id}/{sample.im_id} rgb outside [0, 1]")
        # the observed surface lies around the object's centre: within its diameter
        gap = abs(float(np.median(sample.points[:, 2])) - float(sample.translation[2]))
        if gap > sample.diameter * 1.5:
            problems.append(
                f"sample {sample.obj_id}/{sample.im_id} points' median z is {gap:.3g} m from t_z"
            )
    return problems


#: physically possible values, independent of the reader's own limits (a value in the
#: wrong unit, × or ÷ 1000, lands outside): mm per depth unit, focal length per image side,
#: object distance and diameter in metres
PLAUSIBLE = {
    "depth_scale": (0.005, 20.0),
    "focal_per_side": (0.03, 100.0),
    "t_z_m": (0.02, 50.0),
    "diameter_m": (0.0005, 10.0),
}


def _implausible_camera(where: str, K: np.ndarray, depth_scale: float, camera) -> list[str]:
    problems = []
    side = max(camera.width, camera.height)
    low, high = PLAUSIBLE["focal_per_side"]
    if not (low * side <= K[0, 0] <= high * side and low * side <= K[1, 1] <= high * side):
        problems.append(f"{where} focal lengths {K[0, 0]}, {K[1, 1]} for a {side} px side")
    if not (0 <= K[0, 2] <= camera.width and 0 <= K[1, 2] <= camera.height):
        problems.append(f"{where} principal point ({K[0, 2]}, {K[1, 2]}) outside the image")
    if not PLAUSIBLE["depth_scale"][0] <= depth_scale <= PLAUSIBLE["depth_scale"][1]:
        problems.append(f"{where} depth_scale {depth_scale}: a unit error")
    return problems


# --------------------------------------------------------------------------------------------
# JSON field mutations


@dataclass(frozen=True)
class FieldMutation:
    """Set (or delete) one value of one JSON file; ``path`` is the chain of keys/indices."""

    file: str  # relative to the dataset root
    path: tuple[Any, ...]
    kind: str
    element: int = 0  # which element of a list value a scalar mutation hits

    def describe(self) -> str:
        where = "/".join(str(p) for p in self.path)
        return f"{self.file}:{where}:{self.kind}[{self.element}]"


#: kinds that can never be a valid value of a BOP field
INVALID_KINDS = (
    "nan",
    "inf",
    "-inf",
    "string",
    "null",
    "bool",
    "dict",
    "list_shorter",
    "list_longer",
    "nested_string",
)
#: kinds whose validity depends on the field (a negative cx is legal, a negative fx is not)
VALUE_KINDS = ("zero", "negative", "huge", "tiny", "times_1000", "divided_1000")
#: structural kinds
STRUCTURE_KINDS = ("missing", "extra_key", "not_an_object")
KINDS = INVALID_KINDS + VALUE_KINDS + STRUCTURE_KINDS

#: keys that may be absent (the reader documents a default)
OPTIONAL_KEYS = {
    "depth_scale",  # camera.json: 1.0; scene_camera.json: camera.json's
    "cam_K",  # scene_camera.json: camera.json's K
    "cam_R_w2c",
    "cam_t_w2c",
    "symmetries_discrete",
    "symmetries_continuous",
    "elev",
    "mode",
}


def _scalar(value: Any, kind: str) -> Any:
    if kind == "nan":
        return float("nan")
    if kind == "inf":
        return float("inf")
    if kind == "-inf":
        return float("-inf")
    if kind == "string":
        return str(value)
    if kind == "null":
        return None
    if kind == "bool":
        return True
    if kind == "dict":
        return {"value": value}
    if kind == "zero":
        return 0
    if kind == "negative":
        return -abs(value) if value else -1
    if kind == "huge":
        return 1e30
    if kind == "tiny":
        return 1e-30
    if kind == "times_1000":
        return value * 1000
    if kind == "divided_1000":
        return value / 1000
    raise ValueError(kind)


def mutate_value(value: Any, kind: str, element: int) -> Any:
    """The mutated form of a field's value (a number or a list of numbers)."""
    if isinstance(value, list):
        if kind == "list_shorter":
            return value[:-1]
        if kind == "list_longer":
            return value + [value[-1] if value else 0]
        if kind == "nested_string":
            return [str(v) for v in value]
        if kind in ("string", "null", "bool", "dict"):
            return _scalar(value, kind)
        out = json.loads(json.dumps(value))
        flat = out
        while flat and isinstance(flat[0], list):  # symmetries_discrete: a list of lists
            flat = flat[0]
        if not flat:
            return out
        flat[element % len(flat)] = _scalar(flat[element % len(flat)], kind)
        return out
    if kind == "list_shorter":
        return []
    if kind in ("list_longer", "nested_string"):
        return [value, value] if kind == "list_longer" else [str(value)]
    return _scalar(value, kind)


def apply_field_mutation(data: Any, mutation: FieldMutation) -> Any:
    data = json.loads(json.dumps(data))
    *parents, last = mutation.path
    node = data
    for key in parents:
        node = node[key]
    if mutation.kind == "missing":
        del node[last]
    elif mutation.kind == "extra_key":
        target = node[last]
        if isinstance(target, dict):
            target["zz_unknown_key"] = 1
        else:
            node["zz_unknown_key"] = [1, 2, 3]
    elif mutation.kind == "not_an_object":
        node[last] = 17
    else:
        node[last] = mutate_value(node[last], mutation.kind, mutation.element)
    return data


#: keys the reader does not use (BOP's world-to-camera pose, elevation, ...)
IGNORED_KEYS = {"cam_R_w2c", "cam_t_w2c", "elev", "mode"}


def _is_numbers(value: Any) -> bool:
    """A number or a fixed-length list of numbers (a vector/matrix field)."""
    if isinstance(value, list):
        return bool(value) and all(_is_numbers(v) for v in value)
    return isinstance(value, int | float) and not isinstance(value, bool)


def kinds_for(value: Any) -> tuple[str, ...]:
    """The mutation kinds that make sense for a value: every kind for numbers and numeric
    lists; type and structure kinds for an object or a list of objects."""
    if _is_numbers(value):
        return tuple(k for k in KINDS if k != "not_an_object")
    return ("string", "null", "bool", "missing", "extra_key", "not_an_object") + (
        ("list_shorter", "list_longer") if isinstance(value, list) else ()
    )


def must_refuse(mutation: FieldMutation) -> bool:
    """Whether the mutation can only be refused (an invalid kind, or a required key gone)."""
    last = mutation.path[-1]
    if last in IGNORED_KEYS:
        return False
    if isinstance(last, str) and last.isdigit():
        # a whole image entry: a frame missing from scene_gt.json is not annotated (left
        # out), one missing from scene_gt_info.json has gt_info None (documented)
        return mutation.kind == "not_an_object" or (
            mutation.kind == "missing" and mutation.file.endswith("scene_camera.json")
        )
    if isinstance(last, int):  # a whole instance: the lists' lengths must agree
        return mutation.kind != "extra_key"
    if mutation.kind == "missing":
        return last not in OPTIONAL_KEYS
    if mutation.kind in ("list_shorter", "list_longer"):
        return last not in ("symmetries_discrete", "symmetries_continuous")
    return mutation.kind in INVALID_KINDS or mutation.kind == "not_an_object"


def field_paths(file: str, data: Any) -> list[tuple[Any, ...]]:
    """The fields a mutation may hit: every key of camera.json, and of the first image's
    (first instance's) entry of the scene files and of each object of models_info.json."""
    if file.endswith("camera.json") and "/" not in file:
        return [(key,) for key in sorted(data)]
    first = sorted(data, key=lambda k: int(k))[0]
    entry = data[first]
    if file.endswith("scene_camera.json"):
        return [(first, key) for key in sorted(entry)] + [(first,)]
    if file.endswith(("scene_gt.json", "scene_gt_info.json")):
        return [(first, 0, key) for key in sorted(entry[0])] + [(first, 0), (first,)]
    if file.endswith("models_info.json"):
        paths = []
        for obj in sorted(data, key=int):
            paths += [(obj, key) for key in sorted(data[obj])]
        return paths + [(first,)]
    raise ValueError(file)


def scene_files(root: Path, split: str = "test") -> dict[str, str]:
    """The JSON files of the first scene of ``split`` (relative paths) and the others."""
    scene = sorted(p.name for p in (root / split).iterdir())[0]
    return {
        "camera.json": "camera.json",
        "scene_camera.json": f"{split}/{scene}/scene_camera.json",
        "scene_gt.json": f"{split}/{scene}/scene_gt.json",
        "scene_gt_info.json": f"{split}/{scene}/scene_gt_info.json",
        "models_info.json": "models/models_info.json",
    }


def mutation_bytes(root: Path, mutation: FieldMutation) -> bytes:
    data = json.loads((root / mutation.file).read_text())
    return json.dumps(apply_field_mutation(data, mutation)).encode()


def names_file_and_key(message: str, mutation: FieldMutation) -> bool:
    """A refusal names the file, and the key (when a key was mutated)."""
    name = Path(mutation.file).name
    if name not in message:
        return False
    last = mutation.path[-1]
    if mutation.kind in ("extra_key", "not_an_object") or isinstance(last, int):
        return True
    if not isinstance(last, str) or not last.isidentifier():  # an image id
        return True
    return last in message


# --------------------------------------------------------------------------------------------
# image and mesh mutations


IMAGE_KINDS = (
    "missing",
    "empty",
    "truncated",
    "garbage",
    "half_size",
    "transposed",
    "uint8",
    "uint16",
    "one_channel",
    "three_channels",
    "four_channels",
    "all_zero",
)


def mutate_image(path: Path, kind: str) -> bytes | None:
    """The bytes of the mutated image file (None: delete it)."""
    raw = path.read_bytes()
    if kind == "missing":
        return None
    if kind == "empty":
        return b""
    if kind == "truncated":
        return raw[: len(raw) // 2]
    if kind == "garbage":
        return b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if kind == "half_size":
        image = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=0)
    elif kind == "transposed":
        image = np.ascontiguousarray(np.swapaxes(image, 0, 1))
    elif kind == "uint8":
        image = (image // 257).astype(np.uint8) if image.dtype == np.uint16 else image
    elif kind == "uint16":
        image = image.astype(np.uint16) * 257 if image.dtype == np.uint8 else image
    elif kind == "one_channel":
        image = image[..., 0] if image.ndim == 3 else image
    elif kind == "three_channels":
        image = cv2.merge([image] * 3) if image.ndim == 2 else image
    elif kind == "four_channels":
        base = cv2.merge([image] * 3) if image.ndim == 2 else image
        image = cv2.merge([*cv2.split(base), np.full(base.shape[:2], 255, base.dtype)])
    elif kind == "all_zero":
        image = np.zeros_like(image)
    ok, buffer = cv2.imencode(".png", image)
    assert ok
    return buffer.tobytes()


MESH_KINDS = (
    "missing",
    "empty",
    "truncated",
    "garbage",
    "no_faces",
    "nan_vertex",
    "face_out_of_range",
    "in_metres",
    "collapsed",
)


def mutate_mesh(path: Path, kind: str) -> bytes | None:
    """The bytes of the mutated PLY file (None: delete it); ASCII PLY where it is built."""
    raw = path.read_bytes()
    if kind == "missing":
        return None
    if kind == "empty":
        return b""
    if kind == "truncated":
        return raw[: len(raw) // 2]
    if kind == "garbage":
        return b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\nx y z\n"
    import trimesh

    mesh = trimesh.load(path, process=False, force="mesh")
    vertices = np.asarray(mesh.vertices, dtype=np.float64).copy()
    faces = np.asarray(mesh.faces).copy()
    if kind == "no_faces":
        faces = faces[:0]
    elif kind == "nan_vertex":
        vertices[0, 1] = np.nan
    elif kind == "face_out_of_range":
        faces[0, 0] = len(vertices) + 5
    elif kind == "in_metres":
        vertices /= MM
    elif kind == "collapsed":
        vertices[:] = vertices[0]
    return _ascii_ply(vertices, faces)


def _ascii_ply(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    lines = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(vertices)}",
        "property float x",
        "property float y",
        "property float z",
        f"element face {len(faces)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    lines += [" ".join(repr(float(c)) for c in v) for v in vertices]
    lines += ["3 " + " ".join(str(int(i)) for i in f) for f in faces]
    return ("\n".join(lines) + "\n").encode()


Classifier = Callable[[Path], Outcome]


#: The BOP JSON files whose every field the fuzzers and benchmarks/bad_inputs.py mutate.
JSON_FILES = (
    "camera.json",
    "scene_camera.json",
    "scene_gt.json",
    "scene_gt_info.json",
    "models_info.json",
)


def generate_fuzz_dataset(path):
    """1 test scene of 2 frames, 3 built-in objects, 160x120 (every BOP file kind) at ``path``."""
    from prgcn_modules.data.synth import generate_dataset

    return generate_dataset(
        path,
        num_scenes=1,
        frames_per_scene=2,
        seed=3,
        width=160,
        height=120,
        objects_per_frame=3,
        test_scenes=1,
        progress=False,
    )


# --------------------------------------------------------------------------------------------
# the inputs of `prgcn infer`: files and strings read before any model is loaded


def infer_input_outcome(reader: str, value: Any, name: str) -> str:
    """What ``prgcn infer``'s reader ``reader`` (``rgb``, ``depth``, ``mask`` or ``camera``)
    made of ``value`` (a path, or a camera string): ``refused`` (the library's error naming
    ``name``), ``accepted`` (the documented array: uint8 (H, W, 3) RGB, float32 (H, W) finite
    non-negative metres, bool (H, W) mask, or a (3, 3) K with finite positive focal lengths),
    ``silent`` (anything else returned), ``unnamed`` (refused without naming it) or ``raw``
    (another exception)."""
    from prgcn_modules.engine.infer import read_depth, read_intrinsics, read_mask, read_rgb

    readers = {"rgb": read_rgb, "depth": read_depth, "mask": read_mask, "camera": read_intrinsics}
    try:
        with np.errstate(invalid="ignore"):
            array = readers[reader](str(value) if reader == "camera" else value)
    except PrgcnError as error:
        return "refused" if name in str(error) else "unnamed"
    except Exception:  # noqa: BLE001 - a raw exception is an outcome here
        return "raw"
    array = np.asarray(array)
    if reader == "rgb":
        ok = array.dtype == np.uint8 and array.ndim == 3 and array.shape[2] == 3
    elif reader == "depth":
        ok = array.dtype == np.float32 and array.ndim == 2 and array.size > 0
        ok = ok and bool(np.isfinite(array).all() and (array >= 0).all())
    elif reader == "mask":
        ok = array.dtype == np.bool_ and array.ndim == 2
    else:
        ok = array.shape == (3, 3) and bool(np.isfinite(array).all())
        ok = ok and array[0, 0] > 0 and array[1, 1] > 0 and array[2].tolist() == [0, 0, 1]
    return "accepted" if ok else "silent"


#: Camera strings and camera-file contents for ``--camera``: (text, valid).
CAMERA_STRINGS = (
    ("572.4,573.5,325.2,242.0", True),
    ("572.4, 573.5, 325.2, 242.0", True),
    ("1e-3,1e-3,0,0", True),
    ("0,573.5,325.2,242.0", False),
    ("-572.4,573.5,325.2,242.0", False),
    ("572.4,0,325.2,242.0", False),
    ("nan,573.5,325.2,242.0", False),
    ("572.4,inf,325.2,242.0", False),
    ("572.4,573.5,nan,242.0", False),
    ("572.4,573.5,325.2", False),
    ("572.4,573.5,325.2,242.0,1", False),
    ("572.4;573.5;325.2;242.0", False),
    ("", False),
    ("x,573.5,325.2,242.0", False),
    ("1e400,573.5,325.2,242.0", False),
)
CAMERA_FILES = (
    "{",
    "[]",
    '{"fx": 1, "fy": 1, "cx": 1}',
    '{"fx": "500", "fy": 1, "cx": 1, "cy": 1}',
    '{"fx": 0, "fy": 1, "cx": 1, "cy": 1}',
    '{"fx": 500, "fy": -1, "cx": 1, "cy": 1}',
    '{"fx": NaN, "fy": 1, "cx": 1, "cy": 1}',
    '{"fx": 500, "fy": 500, "cx": Infinity, "cy": 1}',
    '{"fx": true, "fy": 1, "cx": 1, "cy": 1}',
    "\udcff",
)
"""Each must be refused naming the file."""

DEPTH_ARRAY_SHAPES = ((4, 5), (3,), (2, 3, 4), (0, 4))
DEPTH_ARRAY_DTYPES = ("float32", "float64", "int16", "uint16", "bool", "complex64")
DEPTH_ARRAY_FILLS = (0.0, 0.5, -1.0, float("nan"), float("inf"), 1e30)


def depth_array(shape: tuple[int, ...], dtype: str, fill: float) -> np.ndarray:
    """A ``.npy`` depth candidate: ``shape`` filled with ``fill`` cast to ``dtype``."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # NaN or inf cast to an integer dtype
        return np.full(shape, fill).astype(dtype)
