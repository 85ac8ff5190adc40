"""The DenseFusion-style host: helpers, the PoseNet (:class:`DenseFusionNet`), its loss and its
refiner (:mod:`prgcn_modules.adapters.densefusion`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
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
    DTypeError,
    InputError,
    ShapeError,
)
from prgcn_modules.losses import (
    POSE_FORMS,
    PoseLoss,
    pose_loss,
)
from prgcn_modules.nn.prgcn import (
    check_crop_sizes,
)
from prgcn_modules.nn.texture import (
    TextureEncoder,
    features_per_crop_size,
    resized_crop_features,
)
from prgcn_modules.ops import quaternion_to_matrix

HEAD_OUT = {"r": 4, "t": 3, "c": 1}  # quaternion, translation, confidence per class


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


def run_heads(host: nn.Module, features: torch.Tensor, obj: torch.Tensor):
    """DenseFusion's three heads on ``features (B, F, N)``, class ``obj (B,)`` selected per
    element: ``pred_r (B, N, 4)``, ``pred_t (B, N, 3)``, ``pred_c (B, N, 1)``."""
    B, _, N = features.shape
    rows = torch.arange(B, device=features.device)
    outputs = []
    for branch, width in HEAD_OUT.items():
        hidden = features
        for layer in (1, 2, 3):
            hidden = F.relu(getattr(host, f"conv{layer}_{branch}")(hidden))
        out = getattr(host, f"conv4_{branch}")(hidden)
        if branch == "c":
            out = torch.sigmoid(out)
        out = out.view(B, host.num_obj, width, N)[rows, obj]  # (B, width, N)
        outputs.append(out.transpose(1, 2).contiguous())  # (B, N, width)
    return tuple(outputs)


def check_host_inputs(host, img, points, choose, obj, crop_sizes):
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
        for branch, out in HEAD_OUT.items():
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
        img, points, choose, obj, crop_sizes = check_host_inputs(
            self, img, points, choose, obj, crop_sizes
        )
        emb = gather_embedding(
            self.cnn, img, choose, crop_sizes, texture_size=self.texture_size
        ).to(points.dtype)  # (B, C, N)
        features = self.feat(host_geometry(self, points), emb)  # (B, 1408, N)
        pred_r, pred_t, pred_c = run_heads(self, features, obj)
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
