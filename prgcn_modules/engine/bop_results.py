"""Pose estimates in the BOP19 results format (``scene_id,im_id,obj_id,score,R,t,time``), the
CSV the official BOP toolkit scores: :class:`PoseEstimate`, :func:`write_bop_results`,
:func:`read_bop_results`.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from ..io import atomic_open

BOP_CSV_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


class PoseEstimate(NamedTuple):
    """One estimated pose: ``p_cam = rotation @ p_obj + translation`` (metres).

    ``time_s`` is the image's estimation time in seconds (BOP19: the same for every estimate of
    an image; -1 when unknown).
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,) metres
    time_s: float = -1.0




def _format_floats(values: Iterable[float]) -> str:
    return " ".join(f"{float(v):.6f}" for v in values)


def write_bop_results(path: str | os.PathLike[str], estimates: Sequence[PoseEstimate]) -> Path:
    """Write estimates as a BOP19 results CSV (atomically).

    Format (BOP toolkit ``docs/bop_challenge_2019.md``): header
    ``scene_id,im_id,obj_id,score,R,t,time``; ``R`` the 9 values of the rotation row-major and
    ``t`` the translation in millimetres, space-separated; ``time`` seconds per image.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(BOP_CSV_HEADER)
        for estimate in estimates:
            writer.writerow(
                [
                    int(estimate.scene_id),
                    int(estimate.im_id),
                    int(estimate.obj_id),
                    f"{float(estimate.score):.6f}",
                    _format_floats(np.asarray(estimate.rotation, dtype=np.float64).reshape(9)),
                    _format_floats(np.asarray(estimate.translation, dtype=np.float64) * 1000.0),
                    f"{float(estimate.time_s):.6f}",
                ]
            )
    return path


def read_bop_results(path: str | os.PathLike[str]) -> list[PoseEstimate]:
    """Read a BOP19 results CSV back (translation converted to metres)."""
    path = Path(path)
    estimates = []
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or tuple(header) != BOP_CSV_HEADER:
            raise InputError(f"{path} must start with the header {','.join(BOP_CSV_HEADER)}")
        for number, row in enumerate(reader, start=2):
            if len(row) != len(BOP_CSV_HEADER):
                raise InputError(f"{path} line {number}: expected 7 fields; got {len(row)}")
            rotation = np.array([float(v) for v in row[4].split()]).reshape(3, 3)
            translation = np.array([float(v) for v in row[5].split()]) / 1000.0
            estimates.append(
                PoseEstimate(
                    int(row[0]),
                    int(row[1]),
                    int(row[2]),
                    float(row[3]),
                    rotation,
                    translation,
                    float(row[6]),
                )
            )
    return estimates
