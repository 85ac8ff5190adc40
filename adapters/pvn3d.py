"""A PVN3D-style host (He et al., CVPR 2020) built from our parts, and MMF-GCN injected into it.

:class:`PVN3DNet` follows PVN3D's network with pure-torch operations (no CUDA extension)::

    rgb (B, 3, H, W) ─ TextureEncoder(128) gathered at choose ───────── rgb_emb (B, N, 128)
    points (B, N, 3) + point_features (B, N, C_in) ─ PointNet++ MSG ── cld_emb (B, N, 128)
    DenseFusion block: [rgb_emb, cld_emb] 256 ‖ [relu(W rgb_emb), relu(W cld_emb)] 512
                       ‖ mean over points of relu(W relu(W [rgb_emb, cld_emb])) 1024 = 1792
    heads (1×1 conv + BN + ReLU): 1792→1024→512→128→O+1 segmentation logits,
                                  1792→1024→512→256→3K keypoint offsets,
                                  1792→1024→512→128→3 centre offsets

PointNet++ (PVN3D's ``Pointnet2MSG``): four multi-scale set-abstraction levels (FPS centres,
ball queries of two radii with 16 and 32 samples, shared MLPs, max-pool) and four feature
propagation levels (three-NN inverse-distance interpolation, unit MLPs), on
:mod:`prgcn_modules.ops` (:func:`~prgcn_modules.ops.farthest_point_sample`,
:func:`~prgcn_modules.ops.ball_query`, :func:`~prgcn_modules.ops.group_points`,
:func:`~prgcn_modules.ops.three_nn`, :func:`~prgcn_modules.ops.three_interpolate`).
Differences from PVN3D, on purpose: the RGB branch is our PSPNet-ResNet18 ``TextureEncoder``
(PVN3D: ResNet-34) sampled at the chosen pixels; the point features are the colours (PVN3D
adds normals: pass ``point_feature_channels=6`` and your own features to use them).

Conventions: tensors points-last (class 0 is background, class ``c + 1`` the object of
``obj_index = c``); offsets point FROM each point TO its target (``vote = point + offset``;
PVN3D stores ``point − keypoint``); metres, camera frame; ``p_cam = R @ p_obj + t``.

Training: :class:`PVN3DLoss` = 2 · focal loss (γ = 2) + 1 · keypoint L1 + 1 · centre L1, the
L1 terms masked to object points and normalised per keypoint by their count (PVN3D's weights
and ``of_l1_loss``). Inference: :func:`estimate_poses` — for every object class predicted in a
frame, MeanShift (Gaussian kernel, bandwidth 8 cm, as PVN3D's evaluation) over the centre votes
selects the inlier points; MeanShift over their votes gives each keypoint; a least-squares
rigid fit (:func:`~prgcn_modules.ops.rigid_fit`, reflection-safe) of the object-frame
keypoints and centre to the voted ones gives the pose. One instance per class per frame, as in
PVN3D.

Adapters: :func:`attach` swaps the DenseFusion block for MMF-GCN (its kNN graph over the whole
scene cloud is :func:`~prgcn_modules.ops.knn_graph`'s: a k-d tree per cloud on CPU, chunked
brute force elsewhere, never an ``N × N`` matrix); PRN does not apply to this host and asking
for it raises :class:`~prgcn_modules.errors.HostIncompatibleError`. The segmentation head
doubles as a segmenter (:func:`labels_to_masks`, :func:`segment_frame`): instance masks for the
object-sample path (``make_object_sample(..., mask=...)``) instead of ground-truth masks.
"""

from __future__ import annotations

from ..nn.pointnet2 import (
    FeaturePropagation,
    PointNet2MSG,
    SetAbstractionMSG,
)
from ._pvn3d_attach import (
    attach,
)
from ._pvn3d_host import (
    CPU_HEAD_CHANNELS,
    CPU_POINT_UNIT,
    CPU_RADIUS_SCALE,
    CPU_SA_NPOINTS,
    CPU_TEXTURE_STRIDE,
    FUSION_CHANNELS,
    HEAD_CHANNELS,
    PVN3D_SA_NPOINTS,
    SA_RADII,
    DenseFusionBlock,
    MMFGCNFusion,
    PVN3DLosses,
    PVN3DNet,
    PVN3DOutput,
    PVN3DWithMMFGCN,
    VotedPoses,
)
from ._pvn3d_loss import (
    CLASS_WEIGHTINGS,
    PVN3DLoss,
    focal_loss,
    masked_offset_l1,
)
from ._pvn3d_model import (
    VARIANTS,
    InstancePoses,
    PVN3DPoseConfig,
    PVN3DPoseLosses,
    PVN3DPoseModel,
)
from ._pvn3d_segment import (
    labels_to_masks,
    segment_frame,
)
from ._pvn3d_voting import (
    estimate_poses,
    keypoint_table,
    mean_shift,
    vote_pose,
)

__all__ = [
    "FUSION_CHANNELS",
    "PVN3D_SA_NPOINTS",
    "CPU_SA_NPOINTS",
    "SA_RADII",
    "CPU_RADIUS_SCALE",
    "HEAD_CHANNELS",
    "CPU_HEAD_CHANNELS",
    "CPU_TEXTURE_STRIDE",
    "CPU_POINT_UNIT",
    "CLASS_WEIGHTINGS",
    "PVN3DOutput",
    "PVN3DLosses",
    "VotedPoses",
    "SetAbstractionMSG",
    "FeaturePropagation",
    "PointNet2MSG",
    "DenseFusionBlock",
    "MMFGCNFusion",
    "PVN3DNet",
    "PVN3DWithMMFGCN",
    "PVN3DLoss",
    "focal_loss",
    "masked_offset_l1",
    "mean_shift",
    "vote_pose",
    "estimate_poses",
    "keypoint_table",
    "labels_to_masks",
    "segment_frame",
    "attach",
    "VARIANTS",
    "PVN3DPoseConfig",
    "PVN3DPoseLosses",
    "InstancePoses",
    "PVN3DPoseModel",
]
