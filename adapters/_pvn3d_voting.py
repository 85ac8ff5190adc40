"""PVN3D-style inference: MeanShift voting over the keypoint and centre offsets and a rigid fit
per object (:mod:`prgcn_modules.adapters.pvn3d`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from .._validation import (
    check_points,
)
from ..errors import InputError
from ..ops import (
    rigid_fit,
)
from ._pvn3d_host import PVN3DOutput, VotedPoses

# ---------------------------------------------------------------------------------------------
# Voting
# ---------------------------------------------------------------------------------------------


def mean_shift(
    votes: torch.Tensor,
    *,
    bandwidth: float = 0.08,
    max_iter: int = 300,
    max_seeds: int = 512,
    chunk: int = 256,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian-kernel MeanShift mode of a vote cloud (PVN3D's ``MeanShiftTorch``).

    Seeds (every vote, or ``max_seeds`` evenly strided votes) move to the kernel-weighted mean
    of all votes until no seed moves more than ``bandwidth · 1e-3`` (or ``max_iter``
    iterations); the mode is the converged seed with the most votes within ``bandwidth`` (PVN3D
    counts around the seed's starting vote instead), the inliers are those votes. Memory is
    ``chunk × V`` at a time.

    Args:
        votes: ``(V, 3)`` float, ``V >= 1``.

    Returns:
        ``(mode (3,), inliers (V,) bool)``; at least one inlier (the vote nearest the mode).
    """
    votes = check_points(votes, "votes", batched=False)
    count = votes.shape[0]
    if count == 0:
        raise InputError("votes must hold at least one vote; got 0")
    votes = votes.detach()
    if count > max_seeds:
        seeds = votes[torch.linspace(0, count - 1, max_seeds, device=votes.device).long()]
    else:
        seeds = votes.clone()
    scale = -0.5 / bandwidth**2
    tol = bandwidth * 1e-3
    for _ in range(max_iter):
        new = torch.empty_like(seeds)
        for start in range(0, seeds.shape[0], chunk):
            part = seeds[start : start + chunk]
            weight = torch.exp(scale * torch.cdist(part, votes).square())  # (c, V)
            total = weight.sum(-1, keepdim=True).clamp_min(torch.finfo(votes.dtype).tiny)
            new[start : start + chunk] = weight @ votes / total
        moved = (new - seeds).norm(dim=-1).max()
        seeds = new
        if bool(moved < tol):
            break
    support = torch.zeros(seeds.shape[0], dtype=torch.int64, device=votes.device)
    for start in range(0, seeds.shape[0], chunk):
        support[start : start + chunk] = (
            torch.cdist(seeds[start : start + chunk], votes) < bandwidth
        ).sum(-1)
    mode = seeds[int(support.argmax())]
    distance = (votes - mode).norm(dim=-1)
    inliers = distance < bandwidth
    if not bool(inliers.any()):
        inliers[int(distance.argmin())] = True
    return mode, inliers


def vote_pose(
    points: torch.Tensor,
    keypoint_offsets: torch.Tensor,
    centre_offsets: torch.Tensor,
    model_keypoints: torch.Tensor,
    model_centre: torch.Tensor,
    *,
    bandwidth: float = 0.08,
    max_seeds: int = 512,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One object's pose from its points' votes (PVN3D's ``eval_one_frame_pose``).

    Args:
        points: ``(V, 3)`` the object's points (camera frame, metres).
        keypoint_offsets: ``(V, K, 3)``; centre_offsets: ``(V, 3)`` (``target − point``).
        model_keypoints: ``(K, 3)``; model_centre: ``(3,)``, object frame.

    Returns:
        ``(R (3, 3), t (3,), voted (K + 1, 3))`` with ``voted ≈ R @ model + t``.
    """
    centre_votes = points + centre_offsets
    centre, inliers = mean_shift(centre_votes, bandwidth=bandwidth, max_seeds=max_seeds)
    voted = []
    for k in range(keypoint_offsets.shape[1]):
        votes = points[inliers] + keypoint_offsets[inliers, k]
        voted.append(mean_shift(votes, bandwidth=bandwidth, max_seeds=max_seeds)[0])
    voted.append(centre)
    dst = torch.stack(voted)  # (K + 1, 3)
    src = torch.cat([model_keypoints, model_centre[None]]).to(dst)
    rotation, translation = rigid_fit(src[None], dst[None])
    return rotation[0], translation[0], dst


def estimate_poses(
    output: PVN3DOutput,
    points: torch.Tensor,
    model_keypoints: torch.Tensor,
    model_centres: torch.Tensor,
    *,
    bandwidth: float = 0.08,
    min_points: int = 1,
    max_seeds: int = 512,
    labels: torch.Tensor | None = None,
) -> VotedPoses:
    """Poses of every object class in each frame of a batch, by voting.

    Args:
        output: :class:`PVN3DOutput` of ``B`` frames.
        points: ``(B, N, 3)`` the scene clouds it was computed on.
        model_keypoints: ``(O, K, 3)``; model_centres: ``(O, 3)`` object frame
            (:func:`keypoint_table`).
        bandwidth: MeanShift bandwidth, metres (PVN3D: 0.08).
        min_points: a class predicted on fewer points is not found.
        labels: optional ``(B, N)`` labels to use instead of the predicted ones (e.g. the
            ground truth, to evaluate the votes alone).

    Returns:
        :class:`VotedPoses` with a leading ``B``.
    """
    points = check_points(points, "points")
    B, N, _ = points.shape
    O, K, _ = model_keypoints.shape
    if labels is None:
        labels = output.segmentation.argmax(dim=-1)
    dtype = points.dtype
    rotation = torch.eye(3, dtype=dtype).repeat(B, O, 1, 1)
    translation = torch.zeros(B, O, 3, dtype=dtype)
    found = torch.zeros(B, O, dtype=torch.bool)
    voted = torch.zeros(B, O, K + 1, 3, dtype=dtype)
    with torch.no_grad():
        for b in range(B):
            for cls in torch.unique(labels[b]).tolist():
                if cls == 0 or cls > O:
                    continue
                mine = labels[b] == cls
                if int(mine.sum()) < min_points:
                    continue
                R, t, dst = vote_pose(
                    points[b, mine].detach(),
                    output.keypoint_offsets[b, mine].detach().to(dtype),
                    output.centre_offsets[b, mine].detach().to(dtype),
                    model_keypoints[cls - 1].to(dtype),
                    model_centres[cls - 1].to(dtype),
                    bandwidth=bandwidth,
                    max_seeds=max_seeds,
                )
                rotation[b, cls - 1], translation[b, cls - 1] = R.cpu(), t.cpu()
                voted[b, cls - 1], found[b, cls - 1] = dst.cpu(), True
    return VotedPoses(rotation, translation, found, voted)


def keypoint_table(
    keypoints: Mapping[int, object], obj_ids: Sequence[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(O, K, 3)`` keypoints and ``(O, 3)`` centres in class-index order, from
    :func:`prgcn_modules.data.scene.object_keypoints`'s ``{obj_id: ObjectKeypoints}``."""
    kps = torch.from_numpy(np.stack([np.asarray(keypoints[o].keypoints) for o in obj_ids]))
    ctrs = torch.from_numpy(np.stack([np.asarray(keypoints[o].centre) for o in obj_ids]))
    return kps.float(), ctrs.float()
