"""Complete a BOP dataset that has RGB, poses and meshes but no depth and no masks
(``prgcn render-depth INPUT OUTPUT``), e.g. the real LM-O subset in ``../shared/data``.

:func:`complete_dataset` writes a completed copy to a NEW folder, never into the input:

- every input file is copied byte for byte (``rgb/``, the scene JSON files including the
  real ``scene_gt_info.json``, ``camera.json``, ``models/``, ``models_eval/``, targets, ...);
- for every annotated image it adds ``depth/{im_id:06d}.png`` (the depth rendered from the
  ground-truth poses and the full meshes of ``models/``, with the sensor-noise model unless
  ``noise=False``), ``mask/{im_id:06d}_{gt:06d}.png`` (the full silhouette of each instance)
  and ``mask_visib/...`` (its visible part, a z-buffer over all the frame's instances, so
  their occlusion of one another is real). Rendered files replace any the input had.

Only the annotated objects are rendered: where the real scene has other things (LM-O: the
benchvise and the clutter around it, the table) the depth is 0 (missing) and nothing
occludes the objects. So a rendered visible pixel count can only be larger than the real
``px_count_visib`` (which was measured against the real depth), and the summary reports that
comparison rather than asserting equality. The full silhouettes are comparable: the summary
gives the relative difference of the rendered pixel count to the real ``px_count_all`` and
the largest difference of the ``bbox_obj`` corners (see :mod:`prgcn_modules.data.render` for
the pixel-centre convention, which decides that agreement).

Depth is deterministic: image ``(scene_id, im_id)`` draws its noise from
``numpy.random.default_rng([seed, scene_id, im_id])``.

Durability: every file is written atomically (a reader never sees a part of one) without an
``fsync`` each; when :func:`complete_dataset` returns, all of them have been synced
together (:func:`prgcn_modules.io.sync_files`), so the completed copy is on disk.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from ..errors import DatasetError, InputError
from ..io import atomic_write_bytes, atomic_write_text, sync_files
from .bop import BopDataset, depth_to_uint16, encode_mask_png, encode_png
from .noise import DepthNoiseConfig, add_depth_noise, snap_to_depth_grid
from .render import PIXEL_CENTER_OFFSET, RayCastRenderer

__all__ = ["InstanceCheck", "CompletionSummary", "complete_dataset", "find_splits"]

MARKER_FILE = ".prgcn_render_depth.json"
_RENDERED_FOLDERS = ("depth", "mask", "mask_visib")


class InstanceCheck(NamedTuple):
    """The rendered full and visible silhouette of one instance next to its real annotation.

    ``real_*`` come from the input's ``scene_gt_info.json``; boxes are BOP ``[x, y, w, h]``.
    """

    split: str
    scene_id: int
    im_id: int
    gt_index: int
    obj_id: int
    real_px_count_all: int
    rendered_px_count_all: int
    real_bbox_obj: tuple[int, int, int, int]
    rendered_bbox_obj: tuple[int, int, int, int]
    real_px_count_visib: int
    rendered_px_count_visib: int

    @property
    def comparable(self) -> bool:
        """Whether the annotation has a silhouette to compare (a box and pixels)."""
        return self.real_px_count_all > 0 and self.real_bbox_obj[0] != -1

    @property
    def px_count_all_rel_diff(self) -> float:
        """(rendered − real) / real full-silhouette pixel count."""
        return (self.rendered_px_count_all - self.real_px_count_all) / self.real_px_count_all

    @property
    def bbox_obj_diff(self) -> int:
        """Largest absolute difference of the two boxes' x, y, w, h, pixels."""
        return int(np.abs(np.subtract(self.rendered_bbox_obj, self.real_bbox_obj)).max())


class CompletionSummary(NamedTuple):
    """What :func:`complete_dataset` did, and how the rendering agrees with the annotation.

    Attributes:
        output_dir: the completed dataset.
        splits: the completed split folders.
        frames: number of images given depth and masks.
        checks: one :class:`InstanceCheck` per instance that has a real ``scene_gt_info``.
        seconds: wall time.
        pixel_offset: the pixel-centre offset the rays used.
    """

    output_dir: Path
    splits: tuple[str, ...]
    frames: int
    checks: tuple[InstanceCheck, ...]
    seconds: float
    pixel_offset: float

    def comparable(self) -> list[InstanceCheck]:
        return [c for c in self.checks if c.comparable]

    def px_count_all_median_rel_diff(self) -> float:
        """Median of |rendered − real| / real ``px_count_all`` over the comparable instances."""
        values = [abs(c.px_count_all_rel_diff) for c in self.comparable()]
        return float(np.median(values)) if values else float("nan")

    def bbox_obj_max_diff(self) -> int:
        """Largest ``bbox_obj`` difference (pixels) over the comparable instances."""
        values = [c.bbox_obj_diff for c in self.comparable()]
        return max(values) if values else -1

    def format(self) -> str:
        """A human-readable summary (the CLI prints it)."""
        lines = [
            f"completed {self.frames} images of split(s) {', '.join(self.splits)} into "
            f"{self.output_dir} in {self.seconds:.1f} s (pixel offset {self.pixel_offset})"
        ]
        usable = self.comparable()
        if not usable:
            lines.append("no instance has a real scene_gt_info.json entry to compare with")
            return "\n".join(lines)
        rel = np.array([abs(c.px_count_all_rel_diff) for c in usable])
        boxes = np.array([c.bbox_obj_diff for c in usable])
        visib = [c for c in usable if c.real_px_count_visib > 0]
        skipped = len(self.checks) - len(usable)
        lines.append(
            f"px_count_all (full silhouette) vs the real annotation over {len(usable)} "
            f"instances: median |rendered - real| / real = {100 * np.median(rel):.2f} %, "
            f"90th percentile {100 * np.percentile(rel, 90):.2f} %"
            + (f" ({skipped} instance(s) without a real silhouette skipped)" if skipped else "")
        )
        lines.append(
            f"bbox_obj: max corner difference {int(boxes.max())} px; "
            f"{100 * np.mean(boxes == 0):.0f} % identical, {100 * np.mean(boxes <= 1):.0f} % "
            "within 1 px"
        )
        if visib:
            ratio = np.array([c.rendered_px_count_visib / c.real_px_count_visib for c in visib])
            larger = np.mean([c.rendered_px_count_visib >= c.real_px_count_visib for c in visib])
            lines.append(
                f"px_count_visib: rendered >= real for {100 * larger:.0f} % of {len(visib)} "
                f"visible instances, median rendered / real = {np.median(ratio):.3f} (the real "
                "count also removes occlusion by unmodelled objects and clutter)"
            )
        return "\n".join(lines)


def find_splits(root: Path) -> list[str]:
    """The split folders of a BOP dataset: folders holding a ``<digits>/scene_gt.json``."""
    splits = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        if any(
            scene.is_dir() and scene.name.isdigit() and (scene / "scene_gt.json").is_file()
            for scene in folder.iterdir()
        ):
            splits.append(folder.name)
    return splits


def _check_folders(input_dir: Path, output_dir: Path) -> None:
    if not input_dir.is_dir():
        raise DatasetError(f"INPUT_DIR {input_dir} does not exist or is not a folder")
    if output_dir == input_dir:
        raise InputError(
            f"OUTPUT_DIR {output_dir} is INPUT_DIR; render-depth writes a completed copy to a "
            "new folder and never into its input"
        )
    if output_dir.is_relative_to(input_dir):
        raise InputError(
            f"OUTPUT_DIR {output_dir} is inside INPUT_DIR {input_dir}; choose a folder outside it"
        )
    if output_dir.exists():
        if not output_dir.is_dir():
            raise DatasetError(f"OUTPUT_DIR {output_dir} exists and is not a folder")
        if any(output_dir.iterdir()) and not (output_dir / MARKER_FILE).is_file():
            raise DatasetError(
                f"OUTPUT_DIR {output_dir} already holds files that render-depth did not write; "
                "choose an empty or new folder"
            )


def _copy_tree(source: Path, target: Path) -> list[Path]:
    """Copy every file of ``source`` into ``target`` (atomically, bytes unchanged, not yet
    synced), except the rendered folders of scenes (they are written afterwards). Returns
    the files written and the folders created."""
    written = []
    for folder, dirs, files in os.walk(source):
        folder_path = Path(folder)
        relative = folder_path.relative_to(source)
        dirs[:] = sorted(
            d
            for d in dirs
            if not (d in _RENDERED_FOLDERS and (folder_path / "scene_gt.json").is_file())
        )
        (target / relative).mkdir(parents=True, exist_ok=True)
        written.append(target / relative)
        for name in sorted(files):
            if name == MARKER_FILE:
                continue
            path = target / relative / name
            atomic_write_bytes(path, (folder_path / name).read_bytes(), fsync=False)
            written.append(path)
    return written


def complete_dataset(
    input_dir: str | os.PathLike[str],
    output_dir: str | os.PathLike[str],
    *,
    seed: int = 0,
    noise: bool = True,
    noise_config: DepthNoiseConfig | None = None,
    pixel_offset: float = PIXEL_CENTER_OFFSET,
    progress: bool = False,
    frame_filter: Callable[[str, int, int], bool] | None = None,
) -> CompletionSummary:
    """Write a copy of ``input_dir`` completed with rendered depth, masks and visible masks.

    Args:
        input_dir: a BOP dataset (``camera.json``, ``models/``, split folders with scenes).
        output_dir: a new or empty folder (or one an earlier run of this function wrote);
            refused when it is ``input_dir`` or inside it.
        seed: seeds the depth noise (module docstring).
        noise: apply the sensor-noise model; else the clean rendered depth, quantised.
        noise_config: noise parameters (default :class:`DepthNoiseConfig`; its depth_scale
            is replaced by each image's ``depth_scale``).
        pixel_offset: rays through ``(u + o, v + o)``; see :mod:`prgcn_modules.data.render`.
        progress: show a tqdm progress bar over images.
        frame_filter: ``(split, scene_id, im_id) -> bool``; only images it accepts are
            rendered (the others are copied without depth and masks). Default: all.

    Returns:
        a :class:`CompletionSummary` (``.format()`` gives the text the CLI prints).

    Raises:
        InputError: ``output_dir`` is ``input_dir`` or inside it.
        DatasetError: the input is not a readable BOP dataset, or ``output_dir`` holds
            other files.
    """
    started = time.perf_counter()
    source = Path(input_dir).resolve()
    target = Path(output_dir).resolve()
    _check_folders(source, target)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be an integer >= 0; got {seed!r}")
    splits = find_splits(source)
    if not splits:
        raise DatasetError(
            f"INPUT_DIR {source} holds no split folder with scenes (<split>/<scene_id>/"
            "scene_gt.json); is it a BOP dataset?"
        )
    datasets = {split: BopDataset(source, split=split, keep_empty_frames=True) for split in splits}
    base_config = noise_config or DepthNoiseConfig()

    target.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        target / MARKER_FILE,
        json.dumps({"writer": "prgcn render-depth", "input": str(source)}, indent=2) + "\n",
    )
    written = _copy_tree(source, target)
    folders = {path for path in written if path.is_dir()}
    files = [path for path in written if path not in folders]

    first = next(iter(datasets.values()))
    renderer = RayCastRenderer({obj_id: model.mesh for obj_id, model in first.models.items()})
    width, height = first.camera.width, first.camera.height
    jobs = [
        (split, frame)
        for split, dataset in datasets.items()
        for frame in dataset.frames
        if frame_filter is None or frame_filter(split, frame.scene_id, frame.im_id)
    ]
    checks: list[InstanceCheck] = []
    for split, frame in tqdm(jobs, disable=not progress, unit="image", desc="render-depth"):
        instances = [(inst.obj_id, inst.R, inst.t) for inst in frame.instances]
        rendered = renderer.render(
            instances, frame.K, width, height, rgb=False, pixel_offset=pixel_offset
        )
        if noise:
            config = replace(base_config, depth_scale=float(frame.depth_scale))
            rng = np.random.default_rng([seed, frame.scene_id, frame.im_id])
            depth = add_depth_noise(rendered.depth, rng, config)
        else:
            depth = snap_to_depth_grid(rendered.depth, frame.depth_scale)
        scene_out = target / split / frame.scene_dir.name
        for folder in _RENDERED_FOLDERS:
            (scene_out / folder).mkdir(parents=True, exist_ok=True)
            folders.add(scene_out / folder)
        depth_path = scene_out / "depth" / f"{frame.im_id:06d}.png"
        atomic_write_bytes(
            depth_path,
            encode_png(depth_to_uint16(depth, frame.depth_scale), depth_path),
            fsync=False,
        )
        files.append(depth_path)
        for index, inst in enumerate(frame.instances):
            name = f"{frame.im_id:06d}_{inst.gt_index:06d}.png"
            for folder, masks in (("mask", rendered.masks), ("mask_visib", rendered.masks_visib)):
                path = scene_out / folder / name
                atomic_write_bytes(path, encode_mask_png(masks[index], path), fsync=False)
                files.append(path)
            if frame.gt_info is not None:
                real = frame.gt_info[index]
                checks.append(
                    InstanceCheck(
                        split=split,
                        scene_id=frame.scene_id,
                        im_id=frame.im_id,
                        gt_index=inst.gt_index,
                        obj_id=inst.obj_id,
                        real_px_count_all=real.px_count_all,
                        rendered_px_count_all=int(rendered.px_count_all[index]),
                        real_bbox_obj=tuple(real.bbox_obj),
                        rendered_bbox_obj=tuple(int(v) for v in rendered.bbox_obj[index]),
                        real_px_count_visib=real.px_count_visib,
                        rendered_px_count_visib=int(rendered.masks_visib[index].sum()),
                    )
                )
    # every folder created, and the parent of the output, hold entries to make durable too
    sync_files(files, folders=sorted(folders | {target, target.parent}))
    return CompletionSummary(
        output_dir=target,
        splits=tuple(splits),
        frames=len(jobs),
        checks=tuple(checks),
        seconds=time.perf_counter() - started,
        pixel_offset=float(pixel_offset),
    )
