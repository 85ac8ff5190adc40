"""DenseFusion-style host: a faithful, batched PoseNet, its loss and refiner, and ``attach``.

DenseFusion (Wang et al., CVPR 2019) estimates a 6D pose per raw object point from a dense
fusion of colour and geometry. :class:`DenseFusionNet` rebuilds its PoseNet from this package's
parts, layer for layer, with DenseFusion's attribute names and tensor layout::

    emb   = cnn(img) gathered at choose                        (B, 32, N)   PSPNet-ResNet18
    x     = points.transpose(1, 2)                             (B, 3, N)    raw camera frame
    feat  : conv1 3→64, conv2 64→128         (geometry)
            e_conv1 32→64, e_conv2 64→128    (colour)          1×1 Conv1d, ReLU
            pointfeat_1 = [64 | 64] (128), pointfeat_2 = [128 | 128] (256)
            conv5 256→512, conv6 512→1024, ap1 = AvgPool1d(N), repeated over N
            → [pointfeat_1 | pointfeat_2 | global] = 128 + 256 + 1024 = 1408 per point
    heads : conv1_{r,t,c} 1408→640, conv2_* 640→256, conv3_* 256→128 (ReLU),
            conv4_r 128→4·O, conv4_t 128→3·O, conv4_c 128→1·O (sigmoid)
            → each element's class ``obj[b]`` selects its 4 / 3 / 1 channels

``forward(img, points, choose, obj) → (pred_r, pred_t, pred_c, emb)`` in DenseFusion's layout:
``pred_r (B, N, 4)`` raw (unnormalised) quaternions ``(w, x, y, z)``, ``pred_t (B, N, 3)``
translation *offsets* from each raw point (the hypothesis is ``R x + points + pred_t``),
``pred_c (B, N, 1)`` sigmoid confidence, ``emb (B, 32, N)`` detached. Unlike the released
code, which reads batch element 0 only (``rx[0]``, ``obj[0]``), every element is handled and
selects its own class. ``img`` is a float crop in ``[0, 1]`` (ImageNet normalisation happens
inside :class:`~prgcn_modules.nn.texture.TextureEncoder`); ``crop_sizes`` (the collate's
``crop_size``) makes each crop's embedding independent of its batch-mates' padding.

Differences from the released code, all deliberate: the PSPNet is
:meth:`TextureEncoder.densefusion` (DenseFusion's head widths, without the final LogSoftmax the
released PSPNet keeps from segmentation); the loss's symmetric matching uses
:func:`prgcn_modules.ops.knn_points` instead of the CUDA ``lib.knn`` extension; batches of any
size.

Adapters (the paper's Table 6 generalization study): :func:`attach` wraps a host without
editing it:

- ``mmfgcn=``: :class:`~prgcn_modules.nn.mmfgcn.MMFGCN` replaces ``host.feat``: it receives the
  raw points and the colour embedding (and PRN's refined cloud when ``prn`` is given); its
  ``(B, N, d)`` output goes through a point-wise linear layer ``d → 1408`` when ``d`` differs
  from the heads' input width;
- ``prn=`` alone: ``host.feat``'s output plus a code of the refined cloud
  (:class:`RefinedCloudCode`) whose last layer is zero-initialised, so the wrapped host computes
  exactly what the host computed until it is trained;
- in every case the translation offsets stay anchored to the raw points (refined points never
  replace them).

The wrapper reads only DenseFusion's attribute contract (:func:`check_host`), so it works on a
foreign PoseNet object as well as on :class:`DenseFusionNet`; a host checkpoint (DataParallel
``module.`` prefixes included) loads with :meth:`AdaptedDenseFusion.load_host_state_dict`.

:class:`DenseFusionPoseModel` is the same network as an engine model (``model.type`` values
``densefusion``, ``densefusion+prn``, ``densefusion+mmfgcn``, ``densefusion+both``): the
collated batch in, PRGCN-like outputs and losses out (see
:class:`prgcn_modules.engine.train.TrainableModel`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from prgcn_modules._validation import (
    check_choice,
    check_obj_index,
    check_pixel_index,
    check_points,
    check_positive_int,
    check_same_device,
    check_tensor,
    format_shape,
)
from prgcn_modules.errors import (
    ConfigError,
    DTypeError,
    HostIncompatibleError,
    InputError,
    ShapeError,
)
from prgcn_modules.losses import (
    FORM_MATCHING,
    POSE_FORMS,
    PoseLoss,
    PRNLoss,
    adversarial_losses,
    coordinate_loss,
    pose_distances,
    pose_loss,
    vote_loss,
)
from prgcn_modules.losses import prn_loss as _prn_loss
from prgcn_modules.nn.heads import CoordinateHead, select_best
from prgcn_modules.nn.mmfgcn import MMFGCN, PointMLP
from prgcn_modules.nn.prgcn import (
    HEADS,
    cast_floats,
    check_crop_sizes,
    full_precision,
    loss_dtype,
)
from prgcn_modules.nn.prn import PRN, PointDiscriminator, PRNOutput
from prgcn_modules.nn.texture import (
    TextureEncoder,
    features_per_crop_size,
    resized_crop_features,
)
from prgcn_modules.ops import matrix_to_quaternion, quaternion_to_matrix

__all__ = [
    "DenseFusionFeat",
    "DenseFusionNet",
    "DenseFusionOutput",
    "DenseFusionLoss",
    "DenseFusionLossOutput",
    "DenseFusionRefiner",
    "RefinerOutput",
    "RefinedCloudCode",
    "HostSpec",
    "check_host",
    "gather_embedding",
    "host_geometry",
    "attach",
    "AdaptedDenseFusion",
    "AdaptedOutput",
    "strip_module_prefix",
    "quaternion_multiply",
    "VARIANTS",
    "DenseFusionPoseConfig",
    "DenseFusionPoseModel",
    "DenseFusionPoseOutput",
    "DenseFusionPoseLoss",
]

VARIANTS = ("densefusion", "densefusion+prn", "densefusion+mmfgcn", "densefusion+both")
"""The ``model.type`` values of :class:`DenseFusionPoseModel` (Table 6's four rows)."""

_HEAD_OUT = {"r": 4, "t": 3, "c": 1}  # quaternion, translation, confidence per class


# --------------------------------------------------------------------------------------------
# small helpers


def quaternion_multiply(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 ⊗ q2`` of ``(..., 4)`` ``(w, x, y, z)`` quaternions.

    ``R(q1 ⊗ q2) = R(q1) @ R(q2)``: rotating by ``q2`` first, then by ``q1``.
    """
    w1, x1, y1, z1 = q1.unbind(-1)
    w2, x2, y2, z2 = q2.unbind(-1)
    return torch.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        dim=-1,
    )


def strip_module_prefix(state_dict: Mapping[str, Any]) -> dict[str, Any]:
    """Keys without the leading ``module.`` that ``nn.DataParallel`` / DDP put in front of a
    whole model's state (repeated prefixes too); inner ``.module.`` parts are kept."""
    out = {}
    for key, value in state_dict.items():
        while key.startswith("module."):
            key = key[len("module.") :]
        out[key] = value
    return out


def gather_embedding(
    cnn: nn.Module,
    img: torch.Tensor,
    choose: torch.Tensor,
    crop_sizes: torch.Tensor | None = None,
    *,
    texture_size: int | None = None,
) -> torch.Tensor:
    """``(B, C, N)`` colour embedding of ``cnn`` at the pixels ``choose`` (DenseFusion's
    ``torch.gather(cnn(img).view(B, C, -1), 2, choose)``).

    With ``texture_size`` S, every crop is resized to S × S and ``cnn`` runs once on the batch
    (:func:`~prgcn_modules.nn.texture.resized_crop_features`, as PR-GCN's ``texture_size``).

    A ``cnn`` with ``forward_at(img, choose) → (B, N, C)`` (our
    :class:`~prgcn_modules.nn.texture.TextureEncoder`) is sampled at the chosen pixels only; any
    other module's ``(B, C, H, W)`` map is gathered. With ``crop_sizes`` ``(B, 2)`` (valid
    ``(h, w)`` per crop, the collate's ``crop_size``) the encoder runs once per group of equal
    crop size on the unpadded crops, ``choose`` re-indexed from the padded width ``W`` to the
    crop's ``w`` (the rule of :meth:`prgcn_modules.nn.prgcn.PRGCN.texture_features`).

    Shapes:
        - img: ``(B, 3, H, W)``; choose: ``(B, N)`` int64 into the flattened ``H × W`` crop
        - crop_sizes: ``(B, 2)`` int64 or None
        - output: ``(B, C, N)``
    """
    if texture_size is not None:
        features = resized_crop_features(cnn, img, choose, crop_sizes, texture_size)
        return features.transpose(1, 2).contiguous()

    def encode(crop: torch.Tensor, crop_choose: torch.Tensor) -> torch.Tensor:
        return _embed(cnn, crop, crop_choose).transpose(1, 2)  # (b, N, C)

    return features_per_crop_size(encode, img, choose, crop_sizes).transpose(1, 2).contiguous()


def _embed(cnn: nn.Module, img: torch.Tensor, choose: torch.Tensor) -> torch.Tensor:
    forward_at = getattr(cnn, "forward_at", None)
    if callable(forward_at):
        return forward_at(img, choose).transpose(1, 2).contiguous()  # (B, C, N)
    out_img = cnn(img)  # (B, C, H, W)
    B, C = out_img.shape[:2]
    flat = out_img.reshape(B, C, -1)
    return torch.gather(flat, 2, choose[:, None, :].expand(B, C, choose.shape[1])).contiguous()


def host_geometry(host: nn.Module, points: torch.Tensor) -> torch.Tensor:
    """``points (B, N, 3)`` as the host's ``feat`` takes them, ``(B, 3, N)``: camera-frame
    metres (DenseFusion), or centred on their mean and in units of ``host.xyz_scale`` metres
    when the host sets one (a foreign host without the attribute: metres)."""
    scale = getattr(host, "xyz_scale", None)
    if scale is not None:
        points = (points - points.mean(dim=1, keepdim=True)) / scale
    return points.transpose(1, 2).contiguous()


def _run_heads(host: nn.Module, features: torch.Tensor, obj: torch.Tensor):
    """DenseFusion's three heads on ``features (B, F, N)``, class ``obj (B,)`` selected per
    element: ``pred_r (B, N, 4)``, ``pred_t (B, N, 3)``, ``pred_c (B, N, 1)``."""
    B, _, N = features.shape
    rows = torch.arange(B, device=features.device)
    outputs = []
    for branch, width in _HEAD_OUT.items():
        hidden = features
        for layer in (1, 2, 3):
            hidden = F.relu(getattr(host, f"conv{layer}_{branch}")(hidden))
        out = getattr(host, f"conv4_{branch}")(hidden)
        if branch == "c":
            out = torch.sigmoid(out)
        out = out.view(B, host.num_obj, width, N)[rows, obj]  # (B, width, N)
        outputs.append(out.transpose(1, 2).contiguous())  # (B, N, width)
    return tuple(outputs)


def _check_host_inputs(host, img, points, choose, obj, crop_sizes):
    """DenseFusion-layout inputs checked; returns ``img, points, choose (B, N), obj (B,),
    crop_sizes``."""
    points = check_points(points, "points")
    B, N, _ = points.shape
    if N != host.num_points:
        raise InputError(
            f"points must hold the host's num_points={host.num_points} points per object; got "
            f"{format_shape(points.shape)} (resample to {host.num_points})"
        )
    img = check_tensor(img, "img")
    if img.ndim != 4 or img.shape[0] != B or img.shape[1] != 3:
        hint = (
            ": looks channels-last (use img.permute(0, 3, 1, 2))" if img.shape[-1:] == (3,) else ""
        )
        raise ShapeError(f"img must have shape ({B}, 3, H, W); got {format_shape(img.shape)}{hint}")
    if not img.is_floating_point():
        raise DTypeError(f"img must be a float tensor in [0, 1]; got {img.dtype}")
    choose = check_tensor(choose, "choose")
    if choose.shape == (B, 1, N):
        choose = choose[:, 0]
    if choose.shape != (B, N):
        raise ShapeError(
            f"choose must have shape ({B}, 1, {N}) (DenseFusion's layout) or ({B}, {N}); got "
            f"{format_shape(choose.shape)}"
        )
    if choose.dtype != torch.int64:
        raise DTypeError(f"choose must be an int64 tensor; got {choose.dtype}")
    check_pixel_index(choose, img.shape[-2], img.shape[-1])  # steps aside while exporting
    obj = check_tensor(obj, "obj")
    if obj.shape == (B, 1):
        obj = obj[:, 0]
    if obj.shape != (B,):
        raise ShapeError(
            f"obj must have shape ({B}, 1) (DenseFusion's layout) or ({B},); got "
            f"{format_shape(obj.shape)}"
        )
    check_same_device(points=points, img=img, choose=choose, obj=obj)
    obj = check_obj_index(obj, batch=B, num_objects=host.num_obj, device=points.device, name="obj")
    if crop_sizes is not None:
        crop_sizes = check_crop_sizes(crop_sizes, choose, img.shape[-2:])
    return img, points, choose, obj.long(), crop_sizes


# --------------------------------------------------------------------------------------------
# the host


class DenseFusionOutput(NamedTuple):
    """PoseNet's outputs in DenseFusion's layout.

    - pred_r: ``(B, N, 4)`` raw quaternions ``(w, x, y, z)`` (normalise before use)
    - pred_t: ``(B, N, 3)`` translation offsets from each raw point, metres
    - pred_c: ``(B, N, 1)`` confidence in ``(0, 1)``
    - emb: ``(B, C, N)`` the colour embedding at the chosen pixels, detached
    """

    pred_r: torch.Tensor
    pred_t: torch.Tensor
    pred_c: torch.Tensor
    emb: torch.Tensor


class DenseFusionFeat(nn.Module):
    """DenseFusion's ``PoseNetFeat``: per-point geometry and colour features and an
    average-pooled global feature, ``128 + 256 + 1024 = 1408`` channels per point.

    Shapes:
        - x: ``(B, 3, N)`` raw points, channels-first; emb: ``(B, C_emb, N)``
        - output: ``(B, 1408, N)``
    """

    out_channels = 1408

    def __init__(self, num_points: int, emb_channels: int = 32) -> None:
        super().__init__()
        self.num_points = check_positive_int(num_points, "num_points")
        check_positive_int(emb_channels, "emb_channels")
        self.conv1 = nn.Conv1d(3, 64, 1)
        self.conv2 = nn.Conv1d(64, 128, 1)
        self.e_conv1 = nn.Conv1d(emb_channels, 64, 1)
        self.e_conv2 = nn.Conv1d(64, 128, 1)
        self.conv5 = nn.Conv1d(256, 512, 1)
        self.conv6 = nn.Conv1d(512, 1024, 1)
        self.ap1 = nn.AvgPool1d(num_points)

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.conv1(x))
        emb = F.relu(self.e_conv1(emb))
        pointfeat_1 = torch.cat([x, emb], dim=1)  # (B, 128, N)
        x = F.relu(self.conv2(x))
        emb = F.relu(self.e_conv2(emb))
        pointfeat_2 = torch.cat([x, emb], dim=1)  # (B, 256, N)
        x = F.relu(self.conv6(F.relu(self.conv5(pointfeat_2))))
        global_feature = self.ap1(x)  # (B, 1024, 1)
        repeated = global_feature.expand(-1, -1, self.num_points)
        return torch.cat([pointfeat_1, pointfeat_2, repeated], dim=1)  # (B, 1408, N)


class DenseFusionNet(nn.Module):
    """DenseFusion's PoseNet, batched (see the module docstring for the layer list).

    Args:
        num_points: N raw points per object (DenseFusion: 500 Linemod, 1,000 YCB-Video;
            PR-GCN's setting 100).
        num_objects: O object classes.
        texture_encoder: the ``cnn``: any module mapping ``(B, 3, H, W)`` in [0, 1] to
            ``(B, 32, H, W)`` (``forward_at`` used when present); default
            :meth:`TextureEncoder.densefusion` (DenseFusion's PSPNet-ResNet18 head).
        texture_size: resize every crop to S × S for the ``cnn`` (one call per batch, a
            multiple of 8); None (DenseFusion): each crop as it is.
        xyz_scale: None (DenseFusion): ``feat`` sees the raw points in camera-frame metres; a
            length s: the points centred on their mean and divided by s (0.1: an object's
            radius is about 1), as MMF-GCN sees them (:func:`host_geometry`).

    Attribute contract (what :func:`attach` reads): ``cnn``, ``feat`` (``conv1``, ``conv2``,
    ``e_conv1``, ``e_conv2``, ``conv5``, ``conv6``, ``ap1``), ``conv1_r`` … ``conv4_c``,
    ``num_points``, ``num_obj``.

    Shapes (``forward``):
        - img: ``(B, 3, H, W)`` float in [0, 1]; points: ``(B, N, 3)`` metres, camera frame
        - choose: ``(B, 1, N)`` (or ``(B, N)``) int64 into the flattened ``H × W`` crop
        - obj: ``(B, 1)`` (or ``(B,)``) int64 0-based classes
        - crop_sizes: ``(B, 2)`` int64 valid ``(h, w)`` per crop, optional
        - output: :class:`DenseFusionOutput`
    """

    def __init__(
        self,
        num_points: int,
        num_objects: int,
        *,
        texture_encoder: nn.Module | None = None,
        texture_size: int | None = None,
        xyz_scale: float | None = None,
    ) -> None:
        super().__init__()
        if xyz_scale is not None and (
            isinstance(xyz_scale, bool)
            or not isinstance(xyz_scale, (int, float))
            or not (math.isfinite(xyz_scale) and xyz_scale > 0)
        ):
            raise InputError(
                f"xyz_scale must be a positive length in metres or None; got {xyz_scale!r}"
            )
        self.xyz_scale = None if xyz_scale is None else float(xyz_scale)
        if texture_size is not None and (check_positive_int(texture_size, "texture_size") % 8 != 0):
            raise InputError(
                f"texture_size must be a multiple of 8 (the encoder's stride); got {texture_size}"
            )
        self.texture_size = None if texture_size is None else int(texture_size)
        self.num_points = check_positive_int(num_points, "num_points")
        self.num_obj = check_positive_int(num_objects, "num_objects")
        self.cnn = texture_encoder if texture_encoder is not None else TextureEncoder.densefusion()
        emb_channels = int(getattr(self.cnn, "out_channels", 32))
        self.feat = DenseFusionFeat(num_points, emb_channels)
        width = DenseFusionFeat.out_channels
        for branch, out in _HEAD_OUT.items():
            setattr(self, f"conv1_{branch}", nn.Conv1d(width, 640, 1))
            setattr(self, f"conv2_{branch}", nn.Conv1d(640, 256, 1))
            setattr(self, f"conv3_{branch}", nn.Conv1d(256, 128, 1))
            setattr(self, f"conv4_{branch}", nn.Conv1d(128, out * num_objects, 1))

    @property
    def num_objects(self) -> int:
        return self.num_obj

    def extra_repr(self) -> str:
        scale = "" if self.xyz_scale is None else f", xyz_scale={self.xyz_scale}"
        return f"num_points={self.num_points}, num_objects={self.num_obj}{scale}"

    def forward(
        self,
        img: torch.Tensor,
        points: torch.Tensor,
        choose: torch.Tensor,
        obj: torch.Tensor,
        *,
        crop_sizes: torch.Tensor | None = None,
    ) -> DenseFusionOutput:
        img, points, choose, obj, crop_sizes = _check_host_inputs(
            self, img, points, choose, obj, crop_sizes
        )
        emb = gather_embedding(
            self.cnn, img, choose, crop_sizes, texture_size=self.texture_size
        ).to(points.dtype)  # (B, C, N)
        features = self.feat(host_geometry(self, points), emb)  # (B, 1408, N)
        pred_r, pred_t, pred_c = _run_heads(self, features, obj)
        return DenseFusionOutput(pred_r, pred_t, pred_c, emb.detach())


# --------------------------------------------------------------------------------------------
# loss


class DenseFusionLossOutput(NamedTuple):
    """:class:`DenseFusionLoss`'s result (DenseFusion's ``loss, dis, new_points, new_target``,
    batched).

    - loss: ``()`` ``mean_i (e_i c_i − w log c_i)`` over every element and point
    - distance: ``(B,)`` e_i of each element's most confident hypothesis, detached (``dis``)
    - distances: ``(B, N)`` e_i per hypothesis, metres
    - best_index: ``(B,)`` int64 the most confident point
    - new_points: ``(B, N, 3)`` the raw points in the frame of the most confident pose,
      ``R_bᵀ (p − t_b)``, detached (the refiner's input)
    - new_target: ``(B, P, 3)`` the target in that frame, detached
    """

    loss: torch.Tensor
    distance: torch.Tensor
    distances: torch.Tensor
    best_index: torch.Tensor
    new_points: torch.Tensor
    new_target: torch.Tensor


class DenseFusionLoss(nn.Module):
    """DenseFusion's training loss, batched: ``mean_i (e_i · c_i − w · log c_i)``.

    ``e_i`` is the mean distance between the model points posed by hypothesis ``i``
    (``R(pred_r_i) x + points_i + pred_t_i``) and the GT-posed ones; for symmetric objects each
    posed point is paired with its nearest target point (ADD-S matching, DenseFusion's released
    direction; ``form="paper"`` for the printed one). It is
    :func:`prgcn_modules.losses.pose_loss` on DenseFusion's tensors (the kNN is
    :func:`prgcn_modules.ops.knn_points`, no CUDA extension).

    Args:
        w: weight of the confidence regulariser (DenseFusion: 0.015; its training decays it).
        form: ``"densefusion"`` (released code) or ``"paper"``.

    Shapes (``forward``):
        - pred_r ``(B, N, 4)``, pred_t ``(B, N, 3)`` offsets, pred_c ``(B, N, 1)`` or ``(B, N)``
        - target ``(B, P, 3)`` camera frame, model_points ``(B, P, 3)`` object frame
        - points ``(B, N, 3)`` the raw points the offsets are anchored to
        - symmetric ``(B,)`` bool
    """

    def __init__(self, *, w: float = 0.015, form: str = "densefusion") -> None:
        super().__init__()
        if not float(w) >= 0:
            raise InputError(f"w must be a non-negative weight; got {w}")
        self.w = float(w)
        self.form = check_choice(form, "form", POSE_FORMS)

    def extra_repr(self) -> str:
        return f"w={self.w}, form={self.form!r}"

    def forward(
        self,
        pred_r: torch.Tensor,
        pred_t: torch.Tensor,
        pred_c: torch.Tensor,
        target: torch.Tensor,
        model_points: torch.Tensor,
        points: torch.Tensor,
        symmetric: torch.Tensor,
        *,
        w: float | None = None,
    ) -> DenseFusionLossOutput:
        points = check_points(points, "points")
        pred_t = check_points(pred_t, "pred_t")
        if pred_t.shape != points.shape:
            raise ShapeError(
                f"pred_t must have the shape of points {format_shape(points.shape)}; got "
                f"{format_shape(pred_t.shape)}"
            )
        pred_c = check_tensor(pred_c, "pred_c")
        if pred_c.ndim == 3 and pred_c.shape[-1] == 1:
            pred_c = pred_c[..., 0]
        translations = points + pred_t  # absolute hypotheses, anchored at the raw points
        pose = pose_loss(
            pred_r,
            translations,
            pred_c,
            model_points,
            target,
            symmetric,
            w=self.w if w is None else float(w),
            form=self.form,
        )
        with torch.no_grad():
            best = pred_c.argmax(dim=1)  # (B,)
            rows = torch.arange(points.shape[0], device=points.device)
            rotation = quaternion_to_matrix(pred_r[rows, best])  # (B, 3, 3)
            t_best = translations[rows, best][:, None]  # (B, 1, 3)
            new_points = (points - t_best) @ rotation  # rows of Rᵀ (p − t)
            new_target = (target - t_best) @ rotation
        return DenseFusionLossOutput(
            pose.loss, pose.best_distance, pose.distances, best, new_points, new_target
        )


# --------------------------------------------------------------------------------------------
# refiner


class _RefinerFeat(nn.Module):
    """DenseFusion's ``PoseRefineNetFeat``: ``(B, 3, N)``, ``(B, C, N)`` → ``(B, 1024)``."""

    def __init__(self, num_points: int, emb_channels: int = 32) -> None:
        super().__init__()
        self.num_points = num_points
        self.conv1 = nn.Conv1d(3, 64, 1)
        self.conv2 = nn.Conv1d(64, 128, 1)
        self.e_conv1 = nn.Conv1d(emb_channels, 64, 1)
        self.e_conv2 = nn.Conv1d(64, 128, 1)
        self.conv5 = nn.Conv1d(384, 512, 1)
        self.conv6 = nn.Conv1d(512, 1024, 1)
        self.ap1 = nn.AvgPool1d(num_points)

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.conv1(x))
        emb = F.relu(self.e_conv1(emb))
        pointfeat_1 = torch.cat([x, emb], dim=1)  # (B, 128, N)
        x = F.relu(self.conv2(x))
        emb = F.relu(self.e_conv2(emb))
        pointfeat_2 = torch.cat([x, emb], dim=1)  # (B, 256, N)
        x = torch.cat([pointfeat_1, pointfeat_2], dim=1)  # (B, 384, N)
        x = F.relu(self.conv6(F.relu(self.conv5(x))))
        return self.ap1(x)[..., 0]  # (B, 1024)


class RefinerOutput(NamedTuple):
    """The refined pose and every iteration's estimate.

    - rotation: ``(B, 3, 3)``, translation: ``(B, 3)`` after the last iteration
    - quaternions: ``(B, I, 4)`` unit ``(w, x, y, z)`` after each iteration
    - translations: ``(B, I, 3)`` after each iteration, metres

    Iteration ``i``'s estimate carries the gradient of iteration ``i``'s prediction only (its
    input pose is detached, as in DenseFusion's training loop).
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    quaternions: torch.Tensor
    translations: torch.Tensor


class DenseFusionRefiner(nn.Module):
    """DenseFusion's iterative refinement network (``PoseRefineNet``), batched.

    Each iteration expresses the raw points in the frame of the current estimate
    ``(R, t)``, ``p' = Rᵀ (p − t)``, predicts a residual pose ``(q_Δ, t_Δ)`` from them and the
    colour embedding, and composes ``R ← R R(q_Δ)``, ``t ← R t_Δ + t`` (DenseFusion's
    ``my_mat @ my_mat_2``). Layers: feat as ``PoseRefineNetFeat`` (conv1 3→64, conv2 64→128,
    e_conv1 32→64, e_conv2 64→128, conv5 384→512, conv6 512→1024, average pool), then
    ``conv1_{r,t}`` Linear 1024→512, ``conv2_*`` 512→128, ``conv3_r`` 128→4·O,
    ``conv3_t`` 128→3·O, the element's class selected.

    Args:
        num_points: N raw points; num_objects: O classes.
        emb_channels: width of the colour embedding (32).
        iterations: refinement iterations (2, as the paper's reported DenseFusion).

    Shapes (``forward``):
        - points ``(B, N, 3)`` camera frame; emb ``(B, C, N)`` (detached here);
          obj ``(B,)`` or ``(B, 1)``
        - quaternion ``(B, 4)``, translation ``(B, 3)``: the estimate to refine (detached)
        - output: :class:`RefinerOutput`
    """

    def __init__(
        self,
        num_points: int,
        num_objects: int,
        *,
        emb_channels: int = 32,
        iterations: int = 2,
    ) -> None:
        super().__init__()
        self.num_points = check_positive_int(num_points, "num_points")
        self.num_obj = check_positive_int(num_objects, "num_objects")
        self.iterations = check_positive_int(iterations, "iterations")
        self.feat = _RefinerFeat(num_points, check_positive_int(emb_channels, "emb_channels"))
        self.conv1_r = nn.Linear(1024, 512)
        self.conv1_t = nn.Linear(1024, 512)
        self.conv2_r = nn.Linear(512, 128)
        self.conv2_t = nn.Linear(512, 128)
        self.conv3_r = nn.Linear(128, 4 * num_objects)
        self.conv3_t = nn.Linear(128, 3 * num_objects)

    def extra_repr(self) -> str:
        return (
            f"num_points={self.num_points}, num_objects={self.num_obj}, "
            f"iterations={self.iterations}"
        )

    def step(
        self, local_points: torch.Tensor, emb: torch.Tensor, obj: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One residual prediction: ``local_points (B, N, 3)`` in the estimate's frame →
        ``(q_Δ (B, 4) raw, t_Δ (B, 3))``."""
        B = local_points.shape[0]
        rows = torch.arange(B, device=local_points.device)
        code = self.feat(local_points.transpose(1, 2).contiguous(), emb)  # (B, 1024)
        rx = self.conv3_r(F.relu(self.conv2_r(F.relu(self.conv1_r(code)))))
        tx = self.conv3_t(F.relu(self.conv2_t(F.relu(self.conv1_t(code)))))
        return rx.view(B, self.num_obj, 4)[rows, obj], tx.view(B, self.num_obj, 3)[rows, obj]

    def forward(
        self,
        points: torch.Tensor,
        emb: torch.Tensor,
        obj: torch.Tensor,
        quaternion: torch.Tensor,
        translation: torch.Tensor,
        *,
        iterations: int | None = None,
    ) -> RefinerOutput:
        points = check_points(points, "points")
        B, N, _ = points.shape
        if N != self.num_points:
            raise InputError(
                f"points must hold num_points={self.num_points} points; got "
                f"{format_shape(points.shape)}"
            )
        if obj.ndim == 2:
            obj = obj[:, 0]
        if quaternion.shape != (B, 4) or translation.shape != (B, 3):
            raise ShapeError(
                f"quaternion and translation must have shapes ({B}, 4) and ({B}, 3); got "
                f"{format_shape(quaternion.shape)} and {format_shape(translation.shape)}"
            )
        count = (
            self.iterations if iterations is None else check_positive_int(iterations, "iterations")
        )
        emb = emb.detach()
        q = F.normalize(quaternion.detach(), dim=-1)
        t = translation.detach()
        quaternions, translations = [], []
        for _ in range(count):
            rotation = quaternion_to_matrix(q)  # (B, 3, 3)
            local = (points - t[:, None]) @ rotation  # rows of Rᵀ (p − t)
            dq, dt = self.step(local, emb, obj.long())
            new_q = quaternion_multiply(q, F.normalize(dq, dim=-1))
            new_t = t + (rotation @ dt[..., None])[..., 0]
            quaternions.append(new_q)
            translations.append(new_t)
            q, t = new_q.detach(), new_t.detach()
        quaternions_t = torch.stack(quaternions, dim=1)  # (B, I, 4)
        translations_t = torch.stack(translations, dim=1)  # (B, I, 3)
        return RefinerOutput(
            quaternion_to_matrix(quaternions[-1]), translations[-1], quaternions_t, translations_t
        )

    @staticmethod
    def loss(
        output: RefinerOutput,
        model_points: torch.Tensor,
        target: torch.Tensor,
        symmetric: torch.Tensor,
        *,
        form: str = "densefusion",
    ) -> PoseLoss:
        """DenseFusion's refiner loss, the mean over iterations and elements of the distance
        ``e`` of each iteration's estimate (ADD, or ADD-S matching for symmetric objects).

        It equals DenseFusion's ``dis`` computed in the estimate's frame (distances are
        invariant under the rigid change of frame); DenseFusion sums the iterations' losses,
        this takes their mean. :func:`~prgcn_modules.losses.pose_loss` with ``c = 1``, ``w = 0``.
        """
        quaternions = output.quaternions
        ones = quaternions.new_ones(quaternions.shape[:2])
        return pose_loss(
            quaternions,
            output.translations,
            ones,
            model_points,
            target,
            symmetric,
            w=0.0,
            form=form,
        )


# --------------------------------------------------------------------------------------------
# the attribute contract


class HostSpec(NamedTuple):
    """What :func:`check_host` read from a host.

    - num_points, num_objects: ``host.num_points``, ``host.num_obj``
    - emb_channels: width of the colour embedding (``feat.e_conv1.in_channels``, 32)
    - feature_channels: the heads' input width (``conv1_r.in_channels``, 1408)
    """

    num_points: int
    num_objects: int
    emb_channels: int
    feature_channels: int


_TODO = (
    "attach() needs DenseFusion's PoseNet attribute contract (see "
    "prgcn_modules.adapters.densefusion.check_host); rename or rebuild that layer to match, "
    "or wrap the host in a module that exposes it"
)


def _describe(value: object) -> str:
    if isinstance(value, nn.Conv1d):
        return (
            f"Conv1d({value.in_channels}, {value.out_channels}, kernel_size={value.kernel_size[0]})"
        )
    if isinstance(value, nn.Linear):
        return f"Linear({value.in_features}, {value.out_features}) (points-last)"
    if isinstance(value, nn.AvgPool1d):
        return f"AvgPool1d(kernel_size={value.kernel_size[0]})"
    if isinstance(value, nn.Module):
        return type(value).__name__
    return f"{type(value).__name__} {value!r}"


def _attribute(host: object, path: str, expected: str) -> Any:
    value, walked = host, "host"
    for part in path.split("."):
        if not hasattr(value, part):
            raise HostIncompatibleError(
                f"host.{path} is missing: expected {expected}; {walked} is a "
                f"{type(value).__name__} without {part!r}. {_TODO}"
            )
        value, walked = getattr(value, part), f"{walked}.{part}"
    return value


def _conv(host: object, path: str, in_channels: int | None, out_channels: int | None, why: str):
    expected = (
        f"Conv1d({'C' if in_channels is None else in_channels}, "
        f"{'C' if out_channels is None else out_channels}, kernel_size=1) ({why}, "
        "channels-first)"
    )
    layer = _attribute(host, path, expected)
    ok = (
        isinstance(layer, nn.Conv1d)
        and layer.kernel_size == (1,)
        and (in_channels is None or layer.in_channels == in_channels)
        and (out_channels is None or layer.out_channels == out_channels)
    )
    if not ok:
        hint = ""
        if isinstance(layer, nn.Linear):
            hint = (
                " A points-last Linear is not the contract: use nn.Conv1d(in, out, 1) with "
                "weight = linear.weight[..., None] (same numbers, channels-first)."
            )
        raise HostIncompatibleError(
            f"host.{path} must be {expected}; found {_describe(layer)}.{hint} {_TODO}"
        )
    return layer


def check_host(host: object) -> HostSpec:
    """Check that ``host`` follows DenseFusion's PoseNet attribute contract.

    Read: ``num_points``, ``num_obj`` (positive ints); ``cnn`` (an ``nn.Module`` mapping
    ``(B, 3, H, W)`` to ``(B, C, H, W)``); ``feat`` (an ``nn.Module`` with ``forward(x (B, 3, N),
    emb (B, C, N)) → (B, F, N)``) with ``conv1`` = Conv1d(3, 64, 1), ``e_conv1`` =
    Conv1d(C, 64, 1), ``conv5`` = Conv1d(256, 512, 1), ``ap1`` = AvgPool1d(num_points); the
    heads ``conv1_{r,t,c}`` Conv1d(F, ·, 1) with one ``F``, each ``conv{2,3}_*`` taking the
    previous layer's width, ``conv4_r/t/c`` with ``4 / 3 / 1 · num_obj`` outputs. Every layer
    is a channels-first 1×1 Conv1d.

    Returns:
        :class:`HostSpec`.

    Raises:
        HostIncompatibleError: naming the attribute, the expected and the found value, and what
            to do.
    """
    specs = {}
    for name, what in (("num_points", "N raw points"), ("num_obj", "O object classes")):
        value = _attribute(host, name, f"a positive int ({what})")
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise HostIncompatibleError(
                f"host.{name} must be a positive int ({what}); found {_describe(value)}. {_TODO}"
            )
        specs[name] = value
    num_points, num_obj = specs["num_points"], specs["num_obj"]
    for name in ("cnn", "feat"):
        value = _attribute(host, name, "an nn.Module")
        if not isinstance(value, nn.Module):
            raise HostIncompatibleError(
                f"host.{name} must be an nn.Module; found {_describe(value)}. {_TODO}"
            )
    _conv(host, "feat.conv1", 3, 64, "the geometry layer on the raw points")
    emb = _conv(host, "feat.e_conv1", None, 64, "the colour layer on the embedding")
    _conv(host, "feat.conv5", 256, 512, "the first global layer")
    pool = _attribute(host, "feat.ap1", f"AvgPool1d(kernel_size={num_points})")
    if not isinstance(pool, nn.AvgPool1d) or pool.kernel_size != (num_points,):
        raise HostIncompatibleError(
            f"host.feat.ap1 must be AvgPool1d(kernel_size={num_points}) (the global average over "
            f"host.num_points = {num_points} points); found {_describe(pool)}. {_TODO}"
        )
    feature_channels = None
    for branch, out in _HEAD_OUT.items():
        first = _conv(host, f"conv1_{branch}", feature_channels, None, "the heads' first layer")
        feature_channels = first.in_channels
        width = first.out_channels
        for layer in (2, 3):
            conv = _conv(host, f"conv{layer}_{branch}", width, None, "a head layer")
            width = conv.out_channels
        _conv(
            host,
            f"conv4_{branch}",
            width,
            out * num_obj,
            f"{out} output(s) per class · num_obj = {num_obj}",
        )
    return HostSpec(num_points, num_obj, emb.in_channels, int(feature_channels))


# --------------------------------------------------------------------------------------------
# the adapter


class RefinedCloudCode(nn.Module):
    """A per-cloud code of the refined cloud, added to every point's host feature.

    ``Linear₀(max_j MLP((r_j − c̄) / s))`` with ``c̄`` the centroid of the raw points and ``s``
    a fixed length (0.1 m); ``Linear₀`` is zero-initialised (weight and bias), so the code is
    exactly 0 until trained and a host wrapped with PRN alone computes what it did before.

    Shapes:
        - refined: ``(B, M, 3)``; points: ``(B, N, 3)`` (only their centroid is used)
        - output: ``(B, out_channels)``
    """

    def __init__(
        self,
        out_channels: int,
        *,
        channels: tuple[int, ...] = (64, 128, 256),
        xyz_scale: float = 0.1,
    ) -> None:
        super().__init__()
        self.mlp = PointMLP(3, tuple(channels))
        self.out = nn.Linear(
            self.mlp.out_channels, check_positive_int(out_channels, "out_channels")
        )
        if not float(xyz_scale) > 0:
            raise InputError(f"xyz_scale must be a positive length in metres; got {xyz_scale}")
        self.xyz_scale = float(xyz_scale)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.mlp.reset_parameters()
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, refined: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        centre = points.mean(dim=1, keepdim=True)  # (B, 1, 3)
        hidden = self.mlp((refined - centre) / self.xyz_scale)  # (B, M, C)
        return self.out(hidden.amax(dim=1))  # (B, out_channels)


class AdaptedOutput(DenseFusionOutput):
    """The host's :class:`DenseFusionOutput` (it unpacks as the host's 4-tuple) carrying the
    refined cloud as ``.refined`` (a :class:`~prgcn_modules.nn.prn.PRNOutput`, or None)."""

    def __new__(cls, pred_r, pred_t, pred_c, emb, refined: PRNOutput | None = None):
        self = super().__new__(cls, pred_r, pred_t, pred_c, emb)
        self.refined = refined
        return self


class AdaptedDenseFusion(nn.Module):
    """A DenseFusion-style host with PRN and/or MMF-GCN injected (built by :func:`attach`).

    ``forward`` has the host's signature and outputs (plus the ``crop_sizes`` keyword) and
    returns an :class:`AdaptedOutput`. The host is kept whole as ``self.host`` (its state dict
    under ``host.``); :meth:`load_host_state_dict` loads a host checkpoint.

    Attributes:
        host: the wrapped host; prn, mmfgcn: the injected modules or None.
        projection: ``Linear(d, F)`` after MMF-GCN when its width ``d`` differs from the heads'
            ``F`` (1408), else None.
        refined_code: :class:`RefinedCloudCode` (PRN without MMF-GCN), else None.
        discriminator: PRN's point discriminator (``adversarial=True``), else None.
        spec: the :class:`HostSpec` read at wrap time.
    """

    def __init__(
        self,
        host: nn.Module,
        *,
        prn: PRN | None = None,
        mmfgcn: MMFGCN | None = None,
        adversarial: bool = True,
        lam: float = 0.05,
        beta: float = 0.95,
        code_channels: tuple[int, ...] = (64, 128, 256),
    ) -> None:
        super().__init__()
        spec = check_host(host)
        if not isinstance(host, nn.Module):
            raise HostIncompatibleError(
                f"host must be an nn.Module (its parameters are trained); found "
                f"{type(host).__name__}. {_TODO}"
            )
        if prn is None and mmfgcn is None:
            raise InputError("attach needs prn=..., mmfgcn=... or both; got neither")
        if prn is not None:
            prn_points = getattr(prn, "num_points", None)
            if prn_points != spec.num_points:
                raise InputError(
                    f"prn.num_points must equal host.num_points = {spec.num_points} (PRN refines "
                    f"the host's raw cloud); got {prn_points}: build PRN({spec.num_points}, ...)"
                )
        if mmfgcn is not None:
            if mmfgcn.rgb_channels != spec.emb_channels:
                raise InputError(
                    f"mmfgcn.rgb_channels must equal the host's embedding width "
                    f"{spec.emb_channels} (host.feat.e_conv1.in_channels); got "
                    f"{mmfgcn.rgb_channels}"
                )
            if mmfgcn.use_refined != (prn is not None):
                need = (
                    "use_refined=True (it fuses PRN's cloud)"
                    if prn is not None
                    else ("use_refined=False (no PRN gives it a refined cloud)")
                )
                raise InputError(
                    f"mmfgcn must be built with {need}; got use_refined={mmfgcn.use_refined}"
                )
        self.spec = spec
        self.host = host
        self.prn = prn
        self.mmfgcn = mmfgcn
        self.lam, self.beta = float(lam), float(beta)
        self.projection = (
            nn.Linear(mmfgcn.out_channels, spec.feature_channels)
            if mmfgcn is not None and mmfgcn.out_channels != spec.feature_channels
            else None
        )
        self.refined_code = (
            RefinedCloudCode(spec.feature_channels, channels=tuple(code_channels))
            if prn is not None and mmfgcn is None
            else None
        )
        self.discriminator = PointDiscriminator() if prn is not None and adversarial else None

    @property
    def num_points(self) -> int:
        return self.spec.num_points

    @property
    def num_obj(self) -> int:
        return self.spec.num_objects

    def extra_repr(self) -> str:
        return (
            f"host={type(self.host).__name__}, prn={self.prn is not None}, "
            f"mmfgcn={self.mmfgcn is not None}, feature_channels={self.spec.feature_channels}"
        )

    def adapter_modules(self) -> list[nn.Module]:
        """The modules the adapter added (PRN, MMF-GCN, projection, refined-cloud code)."""
        return [
            m for m in (self.prn, self.mmfgcn, self.projection, self.refined_code) if m is not None
        ]

    def adapter_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters the adapter added (not the host's, not the discriminator's)."""
        for module in self.adapter_modules():
            yield from module.parameters()

    def host_parameters(self) -> Iterator[nn.Parameter]:
        return self.host.parameters()

    def load_host_state_dict(self, state_dict: Mapping[str, Any] | str | Path) -> None:
        """Load a host checkpoint (a state dict or a ``torch.save`` file of one; leading
        ``module.`` prefixes stripped) into ``self.host``, strictly.

        Raises:
            CheckpointError: keys or shapes differ (the message lists them).
        """
        from prgcn_modules.nn.state import load_module_state

        source = "<state dict>"
        if isinstance(state_dict, (str, Path)):
            source = str(state_dict)
            state_dict = torch.load(state_dict, map_location="cpu", weights_only=True)
        load_module_state(self.host, strip_module_prefix(state_dict), name="host", source=source)

    def features(
        self, points: torch.Tensor, emb: torch.Tensor, refined: PRNOutput | None
    ) -> torch.Tensor:
        """``(B, F, N)`` per-point features for the host's heads (checked inputs)."""
        if self.mmfgcn is not None:
            fused = self.mmfgcn(
                points, emb.transpose(1, 2), None if refined is None else refined.fine
            )  # (B, N, d)
            if self.projection is not None:
                fused = self.projection(fused)  # (B, N, F)
            return fused.transpose(1, 2)
        features = self.host.feat(host_geometry(self.host, points), emb)  # (B, F, N)
        if self.refined_code is not None:
            assert refined is not None
            features = features + self.refined_code(refined.fine, points)[:, :, None]
        return features

    def forward(
        self,
        img: torch.Tensor,
        points: torch.Tensor,
        choose: torch.Tensor,
        obj: torch.Tensor,
        *,
        crop_sizes: torch.Tensor | None = None,
    ) -> AdaptedOutput:
        img, points, choose, obj, crop_sizes = _check_host_inputs(
            self.host, img, points, choose, obj, crop_sizes
        )
        size = getattr(self.host, "texture_size", None)  # a user's host may lack it
        emb = gather_embedding(self.host.cnn, img, choose, crop_sizes, texture_size=size)
        emb = emb.to(points.dtype)
        refined = self.prn(points) if self.prn is not None else None
        features = self.features(points, emb, refined)
        pred_r, pred_t, pred_c = _run_heads(self.host, features, obj)
        return AdaptedOutput(pred_r, pred_t, pred_c, emb.detach(), refined)

    def prn_loss(self, prn_output: PRNOutput, gt_points: torch.Tensor) -> PRNLoss:
        """PRN's loss ``λ L_adv + β L_mr`` (:func:`prgcn_modules.losses.prn_loss`) with this
        wrapper's discriminator (the generator's term; None → Chamfer only).

        Args:
            prn_output: ``output.refined`` or ``wrapped.prn(points)``.
            gt_points: ``(B, G, 3)`` complete ground-truth clouds, camera frame.
        """
        if self.prn is None:
            raise InputError("prn_loss needs a host attached with prn=...")
        return _prn_loss(
            self.discriminator,
            prn_output,
            gt_points,
            lam=self.lam,
            beta=self.beta,
            unit=float(getattr(self.prn, "unit", 1.0)),
        )

    def discriminator_loss(self, refined: PRNOutput, gt_points: torch.Tensor) -> torch.Tensor:
        """The discriminator's objective on (ground truth, detached refined) clouds."""
        if self.discriminator is None:
            raise InputError("discriminator_loss needs prn=... and adversarial=True")
        return adversarial_losses(
            self.discriminator, gt_points, refined.fine.detach()
        ).discriminator


def attach(
    host: nn.Module,
    *,
    prn: PRN | None = None,
    mmfgcn: MMFGCN | None = None,
    adversarial: bool = True,
    lam: float = 0.05,
    beta: float = 0.95,
    code_channels: tuple[int, ...] = (64, 128, 256),
) -> AdaptedDenseFusion:
    """Inject PRN and/or MMF-GCN into a DenseFusion-style host without editing it.

    Args:
        host: :class:`DenseFusionNet` or any module following DenseFusion's PoseNet attribute
            contract (checked now: :func:`check_host`).
        prn: a :class:`~prgcn_modules.nn.prn.PRN` built with the host's ``num_points``.
        mmfgcn: a :class:`~prgcn_modules.nn.mmfgcn.MMFGCN` with ``rgb_channels`` = the host's
            embedding width (32) and ``use_refined`` = ``prn is not None``.
        adversarial: give PRN a :class:`~prgcn_modules.nn.prn.PointDiscriminator` (the paper's
            L_adv); False: Chamfer only.
        lam, beta: λ, β of ``L_prn = λ L_adv + β L_mr``.
        code_channels: widths of :class:`RefinedCloudCode`'s point MLP (PRN without MMF-GCN).

    Returns:
        :class:`AdaptedDenseFusion`: the host's forward signature and outputs.

    Raises:
        HostIncompatibleError: the host breaks the contract (the message names the attribute,
            the expected and the found value).
        InputError: ``prn`` / ``mmfgcn`` do not fit the host (or neither is given).
    """
    return AdaptedDenseFusion(
        host,
        prn=prn,
        mmfgcn=mmfgcn,
        adversarial=adversarial,
        lam=lam,
        beta=beta,
        code_channels=code_channels,
    )


# --------------------------------------------------------------------------------------------
# engine model


@dataclasses.dataclass(frozen=True)
class DenseFusionPoseConfig:
    """Saved configuration of :class:`DenseFusionPoseModel`."""

    num_objects: int  # O classes
    num_points: int = 100  # N raw points (PR-GCN's setting; DenseFusion used 500 / 1,000)
    variant: str = "densefusion"  # one of VARIANTS
    refine_iterations: int = 2  # DenseFusion's iterative refiner (paper's reported DF); 0: none
    texture_pyramid_channels: int = 512  # DenseFusion's PSPNet head (TextureEncoder.densefusion)
    texture_psp_channels: int = 1024
    texture_up_channels: tuple[int, ...] = (256, 64, 64)
    texture_precision: str = "fp32"  # "bf16": autocast the texture encoder's convolutions
    texture_size: int | None = None  # resize every crop to S x S for the encoder; None: as is
    num_refined: int = 512  # M refined points (paper: 512 Linemod / LM-O)
    prn_latent_channels: int = 1024  # PRN's latent code v (PCN's global feature width)
    prn_fc_channels: int = 1024  # PRN's decoder FC width (PCN)
    prn_code_channels: int = 512  # PRN's middle / fine per-cloud codes
    k: int = 30  # MMF-GCN's kNN graph neighbours (paper)
    num_refined_samples: int = 100  # FPS samples of the refined cloud inside MMF-GCN (paper)
    fused_channels: tuple[int, ...] = (512, 512)  # MMF-GCN's T; d = last, projected to 1408
    code_channels: tuple[int, ...] = (64, 128, 256)  # RefinedCloudCode's point MLP (PRN alone)
    lam: float = 0.05  # λ adversarial weight in L_prn (paper)
    beta: float = 0.95  # β Chamfer weight in L_prn (paper)
    mu: float = 1.0  # μ weight of L_prn in the total (paper)
    w: float = 0.015  # confidence regulariser (DenseFusion)
    pose_form: str = "densefusion"  # symmetric matching direction of the pose loss
    refine_margin: float = 0.013  # m: the refiner starts (estimator frozen) below this distance
    decay_margin: float = 0.016  # m: lr and w decay by decay_rate (once) below this distance
    decay_rate: float = 0.3  # DenseFusion's lr_rate and w_rate
    distance_momentum: float = 0.9  # EMA factor of the training batches' mean best distance
    head: str = "hypotheses"  # DenseFusion's per-point poses; "coordinates": coordinates + fit
    coordinate_weight: float = 1.0  # weight of the dense coordinate + vote loss (coordinates)
    colour_skip: bool = False  # the pose head also sees each point's own pixel colour
    xyz_scale: float | None = None  # None: feat sees camera-frame metres; s: centred, / s m


class DenseFusionPoseOutput(NamedTuple):
    """Output of :meth:`DenseFusionPoseModel.forward` (PRGCN-like; the engine reads these).

    - rotation ``(B, 3, 3)``, translation ``(B, 3)``: the final pose (after refinement once the
      model's refiner has started, see :class:`DenseFusionPoseModel`; else the most confident
      hypothesis, the same tensors as ``estimate_rotation`` / ``estimate_translation``)
    - point_quaternions ``(B, N, 4)`` unit, point_translations ``(B, N, 3)`` absolute,
      confidence ``(B, N)``: PoseNet's per-point hypotheses
    - refined: :class:`~prgcn_modules.nn.prn.PRNOutput` or None (no PRN)
    - estimate_rotation ``(B, 3, 3)``, estimate_translation ``(B, 3)``: the most confident
      hypothesis before refinement
    - refinement: :class:`RefinerOutput`, or None when the refiner was not applied
      (``refine_iterations=0``, or its start condition not met yet)
    - coordinates: ``(B, N, 3)`` object-frame coordinates per raw point with
      ``head="coordinates"`` (the estimate is their rigid fit, repeated in
      ``point_quaternions``; ``point_translations`` are the points' votes for the origin),
      else None
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    point_quaternions: torch.Tensor
    point_translations: torch.Tensor
    confidence: torch.Tensor
    refined: PRNOutput | None
    estimate_rotation: torch.Tensor
    estimate_translation: torch.Tensor
    refinement: RefinerOutput | None
    coordinates: torch.Tensor | None = None


class DenseFusionPoseLoss(NamedTuple):
    """Parts of ``total = estimator + refine + μ · prn`` (scalars).

    - total: what the generator's optimiser minimises
    - pose: ``estimator + refine``, everything but PRN's term (the engine's pose steps)
    - estimator: PoseNet's loss ``mean_i (e_i c_i − w log c_i)`` (``w · decay_rate`` once
      decayed); with ``head="coordinates"`` the fitted pose's distance plus
      ``coordinate_weight`` × (the dense coordinate loss + the vote loss); without a gradient
      once the refiner has started (the estimator is frozen)
    - refine: the refiner's mean distance over iterations (0 while the refiner is not applied)
    - prn, chamfer, adversarial: L_prn and its parts (0 without PRN)
    - distance: mean e of the most confident hypothesis (the fitted pose with
      ``head="coordinates"``), metres, detached
    """

    total: torch.Tensor
    pose: torch.Tensor
    estimator: torch.Tensor
    refine: torch.Tensor
    prn: torch.Tensor
    chamfer: torch.Tensor
    adversarial: torch.Tensor
    distance: torch.Tensor


_LOSS_KEYS = ("model_points", "target", "symmetric")

#: The refiner schedule's state (buffers of :class:`DenseFusionPoseModel`) and its value before
#: any training step: what a state dict saved without them loads as.
_SCHEDULE_STATE = {
    "distance_ema": lambda: torch.zeros(()),
    "distance_steps": lambda: torch.zeros((), dtype=torch.int64),
    "refining": lambda: torch.zeros((), dtype=torch.bool),
    "decayed": lambda: torch.zeros((), dtype=torch.bool),
}


def _global_mean(value: torch.Tensor) -> torch.Tensor:
    """``value`` averaged over the processes of an initialised process group (else itself), so
    every rank takes the same schedule decision."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        value = value.clone()
        dist.all_reduce(value)
        value = value / dist.get_world_size()
    return value


class DenseFusionPoseModel(nn.Module):
    """DenseFusion (+PRN / +MMF-GCN / +both) with the engine's model contract.

    ``variant`` picks the Table 6 row: ``"densefusion"`` (the host alone),
    ``"densefusion+prn"``, ``"densefusion+mmfgcn"``, ``"densefusion+both"`` (the host wrapped
    by :func:`attach`). Every variant has DenseFusion's iterative refiner
    (``refine_iterations``, 2 by default), started as DenseFusion's ``tools/train.py`` starts it.

    Refiner schedule (the state is in buffers, so checkpoints and resumes keep it):

    - every :meth:`loss` in training mode updates ``distance_ema``, an exponential moving
      average (factor ``distance_momentum``; the first batch sets it) of the batch's mean
      best-hypothesis distance (``DenseFusionPoseLoss.distance``; DenseFusion uses the test
      set's mean, which training does not have). Averaged over the processes of a process group.
    - once it is below ``refine_margin`` (0.013 m), ``refining`` is set, for the next step on
      (it never goes back): from then on the refiner runs on the detached estimate and gives
      the final pose, and the estimator is frozen: it runs without gradient and, in training
      mode, in eval mode (DenseFusion's ``estimator.eval()``: BatchNorm statistics kept, dropout
      off). Before, the refiner is not applied at all: the final pose is the estimator's most
      confident hypothesis, ``refinement`` is None, the refine loss 0 and the refiner gets no
      gradient. A model without a refiner never sets ``refining``.
    - once it is below ``decay_margin`` (0.016 m), ``decayed`` is set (once): the loss's
      confidence weight becomes ``w · decay_rate`` and :attr:`lr_factor` ``decay_rate``, which
      the :class:`~prgcn_modules.engine.train.Trainer` multiplies into the learning rate
      (DenseFusion's ``lr_rate``, ``w_rate`` = 0.3).

    A state dict saved without these buffers loads as "not started" (:meth:`upgrade_state_dict`).

    Args (defaults in :class:`DenseFusionPoseConfig`, one line each):
        num_objects, num_points, variant, refine_iterations, texture_pyramid_channels,
        texture_psp_channels, texture_up_channels, texture_precision, num_refined, k,
        num_refined_samples, prn_latent_channels, prn_fc_channels, prn_code_channels,
        fused_channels, code_channels, lam, beta, mu, w, pose_form, refine_margin,
        decay_margin, decay_rate, distance_momentum, head, coordinate_weight, colour_skip,
        xyz_scale.
        texture_encoder: optional replacement of the PSPNet-ResNet18 ``cnn`` (any module
            ``(B, 3, H, W)`` in [0, 1] → ``(B, 32, H, W)``); not part of the config.

    Contract (:class:`prgcn_modules.engine.train.TrainableModel`):
        ``forward(rgb_crop, choose, points, obj_index, crop_sizes=None)`` on the collated
        batch → :class:`DenseFusionPoseOutput`; ``loss(output, batch)`` →
        :class:`DenseFusionPoseLoss`; ``prn`` / ``discriminator`` (None without PRN),
        ``prn_loss(prn_output, batch)``, ``discriminator_loss(refined, batch)``.

    Shapes (``forward``):
        - rgb_crop ``(B, 3, H, W)`` float in [0, 1]; choose ``(B, N)`` int64;
          points ``(B, N, 3)`` metres; obj_index ``(B,)`` int64; crop_sizes ``(B, 2)`` or None
    """

    def __init__(
        self,
        num_objects: int,
        num_points: int = 100,
        *,
        texture_encoder: nn.Module | None = None,
        **options: Any,
    ) -> None:
        super().__init__()
        fields = {f.name for f in dataclasses.fields(DenseFusionPoseConfig)}
        unknown = sorted(set(options) - fields)
        if unknown:
            raise ConfigError(
                f"DenseFusionPoseModel got unknown option(s) {unknown}; known: {sorted(fields)}"
            )
        for key in ("texture_up_channels", "fused_channels", "code_channels"):
            if key in options:
                options[key] = tuple(int(c) for c in options[key])
        config = DenseFusionPoseConfig(num_objects=num_objects, num_points=num_points, **options)
        check_choice(config.variant, "variant", VARIANTS)
        check_choice(config.pose_form, "pose_form", POSE_FORMS)
        check_choice(config.head, "head", HEADS)
        if not isinstance(config.colour_skip, bool):
            raise InputError(f"colour_skip must be true or false; got {config.colour_skip!r}")
        if config.colour_skip and config.head != "coordinates":
            raise InputError(
                "colour_skip needs head='coordinates' (DenseFusion's own heads take the host's "
                "1408 feature channels only)"
            )
        check_positive_int(config.refine_iterations, "refine_iterations", minimum=0)
        for name in ("lam", "beta", "mu", "w", "coordinate_weight"):
            if not float(getattr(config, name)) >= 0:
                raise InputError(
                    f"{name} must be a non-negative loss weight; got {getattr(config, name)}"
                )
        for name in ("refine_margin", "decay_margin"):
            value = getattr(config, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise InputError(f"{name} must be a positive distance in metres; got {value!r}")
        rate = config.decay_rate
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate <= 1:
            raise InputError(f"decay_rate must be a factor in (0, 1]; got {rate!r}")
        momentum = config.distance_momentum
        if (
            isinstance(momentum, bool)
            or not isinstance(momentum, (int, float))
            or not 0 <= momentum < 1
        ):
            raise InputError(f"distance_momentum must be in [0, 1); got {momentum!r}")
        self.config = config
        if texture_encoder is None:
            texture_encoder = TextureEncoder(
                32,
                pyramid_channels=config.texture_pyramid_channels,
                psp_channels=config.texture_psp_channels,
                up_channels=config.texture_up_channels,
                precision=config.texture_precision,
            )
        host = DenseFusionNet(
            num_points,
            num_objects,
            texture_encoder=texture_encoder,
            texture_size=config.texture_size,
            xyz_scale=config.xyz_scale,
        )
        use_prn = config.variant in ("densefusion+prn", "densefusion+both")
        use_mmfgcn = config.variant in ("densefusion+mmfgcn", "densefusion+both")
        if use_prn and config.num_refined < config.num_refined_samples and use_mmfgcn:
            raise InputError(
                f"num_refined must be >= num_refined_samples; got num_refined="
                f"{config.num_refined}, num_refined_samples={config.num_refined_samples}"
            )
        if use_prn or use_mmfgcn:
            prn = (
                PRN(
                    num_points,
                    config.num_refined,
                    latent_channels=config.prn_latent_channels,
                    fc_channels=config.prn_fc_channels,
                    code_channels=config.prn_code_channels,
                )
                if use_prn
                else None
            )
            mmfgcn = (
                MMFGCN(
                    32,
                    k=config.k,
                    num_refined_samples=config.num_refined_samples,
                    use_refined=use_prn,
                    fc_channels=config.fused_channels,
                )
                if use_mmfgcn
                else None
            )
            self.net: nn.Module = attach(
                host,
                prn=prn,
                mmfgcn=mmfgcn,
                lam=config.lam,
                beta=config.beta,
                code_channels=config.code_channels,
            )
        else:
            self.net = host
        # head="coordinates": the host's per-point features (+ each point's colour) go to a
        # dense coordinate head in place of the host's three pose heads, which stay unused
        self.coordinate_head = (
            CoordinateHead(
                DenseFusionFeat.out_channels + (3 if config.colour_skip else 0), num_objects
            )
            if config.head == "coordinates"
            else None
        )
        self.refiner = (
            DenseFusionRefiner(num_points, num_objects, iterations=config.refine_iterations)
            if config.refine_iterations > 0
            else None
        )
        for name, default in _SCHEDULE_STATE.items():
            self.register_buffer(name, default())

    @classmethod
    def from_config(cls, config: DenseFusionPoseConfig, **overrides: Any) -> DenseFusionPoseModel:
        """Build from a :class:`DenseFusionPoseConfig` (``overrides``: ``texture_encoder=``)."""
        if not isinstance(config, DenseFusionPoseConfig):
            raise ConfigError(
                f"config must be a DenseFusionPoseConfig; got {type(config).__name__}"
            )
        values = dataclasses.asdict(config)
        return cls(values.pop("num_objects"), values.pop("num_points"), **values, **overrides)

    @property
    def host(self) -> DenseFusionNet:
        return self.net.host if isinstance(self.net, AdaptedDenseFusion) else self.net

    @property
    def prn(self) -> PRN | None:
        return getattr(self.net, "prn", None)

    @property
    def discriminator(self) -> PointDiscriminator | None:
        return getattr(self.net, "discriminator", None)

    @property
    def num_objects(self) -> int:
        return self.config.num_objects

    @property
    def num_points(self) -> int:
        return self.config.num_points

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"variant={c.variant!r}, num_objects={c.num_objects}, num_points={c.num_points}, "
            f"refine_iterations={c.refine_iterations}"
        )

    # ------------------------------------------------------------------ refiner schedule
    @property
    def refiner_started(self) -> bool:
        """Whether the refiner is applied (it exists and its start condition was met)."""
        return self.refiner is not None and bool(self.refining)

    @property
    def lr_factor(self) -> float:
        """The learning-rate multiplier of the schedule: 1.0, ``decay_rate`` once decayed (the
        :class:`~prgcn_modules.engine.train.Trainer` reads it before every step)."""
        return float(self.config.decay_rate) if bool(self.decayed) else 1.0

    @property
    def confidence_weight(self) -> float:
        """The ``w`` the next :meth:`loss` uses: ``w``, ``w · decay_rate`` once decayed."""
        c = self.config
        return float(c.w) * float(c.decay_rate) if bool(self.decayed) else float(c.w)

    def estimator_modules(self) -> list[nn.Module]:
        """The modules of the pose estimator (frozen once the refiner has started): the host
        and the adapter's modules, not PRN's discriminator."""
        head = [] if self.coordinate_head is None else [self.coordinate_head]
        if isinstance(self.net, AdaptedDenseFusion):
            return [self.net.host, *self.net.adapter_modules(), *head]
        return [self.net, *head]

    def _freeze_estimator(self) -> None:
        for module in self.estimator_modules():
            module.eval()

    def train(self, mode: bool = True) -> DenseFusionPoseModel:
        """``nn.Module.train``; once the refiner has started the estimator stays in eval mode."""
        super().train(mode)
        if mode and self.refiner_started:
            self._freeze_estimator()
        return self

    @torch.no_grad()
    def _observe_distance(self, distance: torch.Tensor) -> None:
        """One training batch's mean best distance into the EMA and the schedule's flags."""
        c = self.config
        value = _global_mean(distance.detach().to(self.distance_ema))
        if not bool(torch.isfinite(value)):
            return  # a diverged step (the Trainer skips it) does not move the schedule
        if int(self.distance_steps) == 0:
            self.distance_ema.copy_(value)
        else:
            m = float(c.distance_momentum)
            self.distance_ema.copy_(m * self.distance_ema + (1.0 - m) * value)
        self.distance_steps.add_(1)
        ema = float(self.distance_ema)
        if ema < c.decay_margin:
            self.decayed.fill_(True)
        if self.refiner is not None and ema < c.refine_margin:
            self.refining.fill_(True)
            if self.training:
                self._freeze_estimator()

    @staticmethod
    def upgrade_state_dict(state_dict: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
        """``state_dict`` with the refiner schedule's buffers added where it lacks them (a
        checkpoint saved before they existed): not started (``refining`` and ``decayed``
        False, no distance seen)."""
        out = dict(state_dict)
        for name, default in _SCHEDULE_STATE.items():
            out.setdefault(prefix + name, default())
        return out

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        for key, value in self.upgrade_state_dict({}, prefix).items():
            state_dict.setdefault(key, value)  # the same defaults as upgrade_state_dict
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(
        self,
        rgb_crop: torch.Tensor,
        choose: torch.Tensor,
        points: torch.Tensor,
        obj_index: torch.Tensor,
        *,
        crop_sizes: torch.Tensor | None = None,
    ) -> DenseFusionPoseOutput:
        choose = check_tensor(choose, "choose")
        obj_index = check_tensor(obj_index, "obj_index")
        if choose.ndim != 2:
            raise ShapeError(f"choose must have shape (B, N); got {format_shape(choose.shape)}")
        if obj_index.ndim != 1:
            raise ShapeError(f"obj_index must have shape (B,); got {format_shape(obj_index.shape)}")
        refining = self.refiner_started
        if refining and self.training:
            self._freeze_estimator()
        coordinates = None
        with torch.no_grad() if refining else contextlib.nullcontext():  # frozen estimator
            if self.coordinate_head is None:
                out = self.net(
                    rgb_crop, points, choose[:, None, :], obj_index[:, None], crop_sizes=crop_sizes
                )
                quaternions = F.normalize(out.pred_r, dim=-1)  # (B, N, 4)
                translations = points + out.pred_t  # (B, N, 3), anchored at the raw points
                confidence = out.pred_c[..., 0]  # (B, N)
                best = select_best(quaternions, translations, confidence)
                rows = torch.arange(points.shape[0], device=points.device)
                estimate = best.rotation, best.translation, quaternions[rows, best.index]
                emb, refined = out.emb, getattr(out, "refined", None)
            else:
                head, emb, refined = self._coordinate_estimate(
                    rgb_crop, choose, points, obj_index, crop_sizes
                )
                quaternion = matrix_to_quaternion(head.rotation)  # (B, 4) the fit's
                quaternions = quaternion[:, None].expand(*points.shape[:2], 4)
                translations, confidence = head.votes, head.confidence
                coordinates = head.coordinates
                estimate = head.rotation, head.translation, quaternion
        rotation, translation = estimate[0], estimate[1]
        refinement = None
        if refining:
            assert self.refiner is not None
            refinement = self.refiner(points, emb, obj_index, estimate[2], translation)
            rotation, translation = refinement.rotation, refinement.translation
        return DenseFusionPoseOutput(
            rotation,
            translation,
            quaternions,
            translations,
            confidence,
            refined,
            estimate[0],
            estimate[1],
            refinement,
            coordinates,
        )

    def _coordinate_estimate(self, rgb_crop, choose, points, obj_index, crop_sizes):
        """``head="coordinates"``: the host's (or the wrapped host's) per-point features, with
        each point's own pixel colour beside them under ``colour_skip``, through the
        coordinate head → ``(CoordinateHeadOutput, emb (B, C, N) detached, refined or None)``."""
        net = self.net
        host = net.host if isinstance(net, AdaptedDenseFusion) else net
        img, points, choose, obj, crop_sizes = _check_host_inputs(
            host, rgb_crop, points, choose, obj_index, crop_sizes
        )
        size = getattr(host, "texture_size", None)
        emb = gather_embedding(host.cnn, img, choose, crop_sizes, texture_size=size)
        emb = emb.to(points.dtype)  # (B, C, N)
        refined = None
        if isinstance(net, AdaptedDenseFusion):
            refined = net.prn(points) if net.prn is not None else None
            features = net.features(points, emb, refined)  # (B, F, N)
        else:
            features = host.feat(host_geometry(host, points), emb)
        features = features.transpose(1, 2)  # (B, N, F)
        if self.config.colour_skip:  # the chosen pixels' own colours, centred
            B, N = choose.shape
            flat = img.reshape(B, 3, -1)
            colour = flat.gather(2, choose[:, None, :].expand(B, 3, N)).transpose(1, 2)
            features = torch.cat([features, colour.to(features.dtype) - 0.5], dim=-1)
        assert self.coordinate_head is not None
        return self.coordinate_head(features, points, obj), emb.detach(), refined

    # ------------------------------------------------------------------ losses
    def loss(self, output: DenseFusionPoseOutput, batch: Mapping[str, torch.Tensor]):
        """``total = estimator + refine + μ · prn`` (:class:`DenseFusionPoseLoss`).

        Reads ``model_points``, ``target``, ``symmetric`` and, with PRN, ``gt_points`` from the
        collated batch. Outputs of a bf16 autocast forward are cast to float32 (float64 stays)
        and the losses run with autocast off. The refine term is 0 when ``output.refinement``
        is None (the refiner not applied in that forward); the confidence weight is
        :attr:`confidence_weight`. In training mode the batch's distance then updates the
        refiner schedule (class docstring), for the next step.
        """
        needed = (*_LOSS_KEYS, "gt_points") if self.prn is not None else _LOSS_KEYS
        _check_batch(batch, needed, "loss")
        c = self.config
        dtype = loss_dtype(output.point_translations)
        output = cast_floats(output, dtype)
        refinement = output.refinement
        if refinement is not None:
            refinement = cast_floats(refinement, dtype)
        model_points, target = (batch[key].to(dtype) for key in ("model_points", "target"))
        with full_precision(output.point_translations.device):
            if self.coordinate_head is None:
                estimator = pose_loss(
                    output.point_quaternions,
                    output.point_translations,
                    output.confidence,
                    model_points,
                    target,
                    batch["symmetric"],
                    w=self.confidence_weight,
                    form=c.pose_form,
                )
                estimator_loss, best_distance = estimator.loss, estimator.best_distance
            else:
                estimator_loss, best_distance = self._coordinate_loss(
                    output, batch, model_points, target, dtype
                )
            zero = estimator_loss.new_zeros(())
            refine = zero
            if refinement is not None:
                refine = DenseFusionRefiner.loss(
                    refinement, model_points, target, batch["symmetric"], form=c.pose_form
                ).loss
            prn_total = chamfer = adversarial = zero
            if self.prn is not None:
                if output.refined is None:
                    raise InputError("output.refined is None but this model has PRN")
                prn = self.prn_loss(output.refined, batch)
                prn_total, chamfer, adversarial = prn.loss, prn.chamfer, prn.adversarial
            pose = estimator_loss + refine
            total = pose + c.mu * prn_total
        distance = best_distance.mean().detach()
        if self.training:
            self._observe_distance(distance)  # the schedule moves for the next step
        return DenseFusionPoseLoss(
            total,
            pose,
            estimator_loss,
            refine,
            prn_total,
            chamfer,
            adversarial,
            distance,
        )

    def _coordinate_loss(self, output, batch, model_points, target, dtype):
        """``head="coordinates"``: ``(the fitted pose's mean distance + coordinate_weight ×
        (dense coordinate loss + vote loss), the fitted pose's distance (B,))``, the loss of
        :class:`~prgcn_modules.nn.prgcn.PRGCN` with the same head."""
        _check_batch(batch, ("points", "rotation", "translation"), "loss")
        if output.coordinates is None:
            raise InputError("output.coordinates is None but this model has head='coordinates'")
        c = self.config
        distances = pose_distances(
            output.estimate_rotation.to(dtype),
            output.estimate_translation.to(dtype),
            model_points,
            target,
            batch["symmetric"],
            matching=FORM_MATCHING[c.pose_form],
        )
        truth_t = batch["translation"].to(dtype)
        dense = coordinate_loss(
            output.coordinates.to(dtype),
            batch["points"].to(dtype),
            batch["rotation"].to(dtype),
            truth_t,
            batch["symmetric"],
        ) + vote_loss(output.point_translations.to(dtype), truth_t)
        return distances.mean() + c.coordinate_weight * dense, distances

    def prn_loss(self, prn_output: PRNOutput, batch: Mapping[str, torch.Tensor]) -> PRNLoss:
        """L_prn of a refined cloud (``model.prn(points)`` or ``output.refined``) against
        ``batch["gt_points"]``, with the model's λ, β and discriminator (generator term)."""
        if self.prn is None:
            raise InputError(f"prn_loss needs a variant with PRN; this is {self.config.variant!r}")
        _check_batch(batch, ("gt_points",), "prn_loss")
        dtype = loss_dtype(prn_output.fine)
        prn_output = cast_floats(prn_output, dtype)
        with full_precision(prn_output.fine.device):
            return self.net.prn_loss(prn_output, batch["gt_points"].to(dtype))

    def discriminator_loss(self, refined: PRNOutput, batch: Mapping[str, torch.Tensor]):
        """The discriminator's objective (its own optimiser) on detached refined clouds."""
        if isinstance(refined, DenseFusionPoseOutput):
            refined = refined.refined
        if self.discriminator is None or refined is None:
            raise InputError(
                f"discriminator_loss needs a variant with PRN; this is {self.config.variant!r}"
            )
        _check_batch(batch, ("gt_points",), "discriminator_loss")
        fine = refined.fine.detach()
        dtype = loss_dtype(fine)
        with full_precision(fine.device):
            return adversarial_losses(
                self.discriminator, batch["gt_points"].to(dtype), fine.to(dtype)
            ).discriminator


def _check_batch(batch: Mapping[str, torch.Tensor], needed: tuple[str, ...], method: str) -> None:
    if not isinstance(batch, Mapping):
        raise InputError(f"batch must be a mapping of tensors; got {type(batch).__name__}")
    missing = [key for key in needed if key not in batch]
    if missing:
        raise InputError(
            f"batch is missing {missing}; DenseFusionPoseModel.{method} needs {list(needed)} "
            "(the data collate's keys)"
        )
