"""Per-point pose heads REG_r, REG_t, REG_c and the most-confident-hypothesis selection.

Convention: every point ``i`` predicts a full pose hypothesis ``(q_i, t_i)`` with
``p_cam = R(q_i) @ p_obj + t_i``; quaternions are ``(w, x, y, z)``, real part first, unit norm
(``q ≡ −q``); translations are metres in the camera frame. By default a head predicts the
translation as an *offset* from the point's own coordinate (DenseFusion's anchor), and the
output is always the absolute translation ``t_i = p_i + Δ_i``.

The pose of an object is the hypothesis of highest confidence (PR-GCN eq. 1, DenseFusion):
:func:`select_best`.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from .._validation import (
    capturing_graph,
    check_choice,
    check_features,
    check_lengths,
    check_obj_index,
    check_points,
    check_positive_int,
    check_same_device,
    check_tensor,
    format_shape,
    valid_mask,
    zero_padding,
)
from ..errors import InputError, ShapeError
from ..ops import quaternion_to_matrix, rigid_fit

__all__ = [
    "PoseHead",
    "PoseHeadOutput",
    "BestPose",
    "select_best",
    "check_obj_index",
    "CoordinateHead",
    "CoordinateHeadOutput",
    "chosen_colours",
]

TRANSLATION_MODES = ("offset", "absolute")
#: :class:`CoordinateHead`'s translations: per-point votes for the object's origin (``offset``)
#: or the rigid fit's own translation (``fit``).
COORDINATE_TRANSLATIONS = ("offset", "fit")


class PoseHeadOutput(NamedTuple):
    """Per-point pose hypotheses.

    - quaternions: ``(B, N, 4)`` unit quaternions ``(w, x, y, z)``, object → camera rotation
    - translations: ``(B, N, 3)`` absolute camera-frame translations, metres
    - confidence: ``(B, N)`` in ``(0, 1)`` (exactly 0 at padded points)
    """

    quaternions: torch.Tensor
    translations: torch.Tensor
    confidence: torch.Tensor


class BestPose(NamedTuple):
    """The most confident hypothesis per batch element.

    - rotation: ``(B, 3, 3)``; translation: ``(B, 3)`` metres; index: ``(B,)`` int64 point index
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    index: torch.Tensor


def _head_inputs(head: nn.Module, features, points, obj_index, lengths):
    """The shared input checks of the heads: ``(features (zero at padded rows), points,
    obj_index, mask)``, ``mask`` ``(B, N)`` bool or None without ``lengths``."""
    points = check_points(points, "points")
    B, N, _ = points.shape
    features = check_features(features, "features", batch=B, count=N, channels=head.in_channels)
    check_same_device(features=features, points=points)
    obj_index = check_obj_index(
        obj_index, batch=B, num_objects=head.num_objects, device=points.device
    )
    lengths = check_lengths(lengths, "lengths", batch=B, max_len=N, device=points.device)
    mask = valid_mask(lengths, B, N, points.device)
    return zero_padding(features, mask), points, obj_index, mask


class _ClassHead(nn.Module):
    """Point-wise MLP ``in → hidden… → out·O``, evaluated only for each element's class.

    The last layer is stored like DenseFusion's ``Conv1d(hidden, out·O)`` (class-major rows:
    row ``o·out + c``); only the ``out`` rows of the element's class are multiplied.
    """

    def __init__(self, in_channels: int, hidden: tuple[int, ...], out: int, num_objects: int):
        super().__init__()
        layers: list[nn.Module] = []
        width = in_channels
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.mlp = nn.Sequential(*layers)
        self.last = nn.Linear(width, out * num_objects)
        self.out = out
        self.num_objects = num_objects

    def forward(self, features: torch.Tensor, obj_index: torch.Tensor) -> torch.Tensor:
        hidden = self.mlp(features)  # (B, N, h)
        weight = self.last.weight.view(self.num_objects, self.out, -1)[obj_index]  # (B, out, h)
        bias = self.last.bias.view(self.num_objects, self.out)[obj_index]  # (B, out)
        return torch.baddbmm(bias.unsqueeze(1), hidden, weight.transpose(1, 2))  # (B, N, out)


class PoseHead(nn.Module):
    """REG_r, REG_t, REG_c: four point-wise FC layers each, selected per object class.

    Each branch is ``in → 640 → 256 → 128 → {4, 3, 1}·O`` with ReLU between (DenseFusion's
    ``conv1_r … conv4_c``), and the element's class ``obj_index[b]`` selects its 4 / 3 / 1
    output channels. Outputs: unit quaternion (normalised), translation (``offset``: the point's
    own coordinate plus the predicted offset, DenseFusion's anchor; ``absolute``: predicted
    directly), confidence ``sigmoid(·)``.

    Args:
        in_channels: d, width of the fused per-point features.
        num_objects: O, object classes.
        hidden_channels: the three hidden widths of each branch (DenseFusion: 640, 256, 128).
        translation: ``"offset"`` (default) or ``"absolute"``.

    Shapes:
        - features: ``(B, N, d)``; points: ``(B, N, 3)`` metres, camera frame
        - obj_index: ``(B,)`` int64 0-based class; lengths: ``(B,)`` or None
        - output: :class:`PoseHeadOutput` ``(B, N, 4)``, ``(B, N, 3)``, ``(B, N)``
    """

    def __init__(
        self,
        in_channels: int,
        num_objects: int,
        *,
        hidden_channels: tuple[int, ...] = (640, 256, 128),
        translation: str = "offset",
    ) -> None:
        super().__init__()
        self.in_channels = check_positive_int(in_channels, "in_channels")
        self.num_objects = check_positive_int(num_objects, "num_objects")
        self.hidden_channels = tuple(
            check_positive_int(h, "hidden_channels entry") for h in hidden_channels
        )
        self.translation = check_choice(translation, "translation", TRANSLATION_MODES)
        self.rotation_head = _ClassHead(in_channels, self.hidden_channels, 4, num_objects)
        self.translation_head = _ClassHead(in_channels, self.hidden_channels, 3, num_objects)
        self.confidence_head = _ClassHead(in_channels, self.hidden_channels, 1, num_objects)

    def reset_parameters(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                module.reset_parameters()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.in_channels}, num_objects={self.num_objects}, "
            f"hidden_channels={self.hidden_channels}, translation={self.translation!r})"
        )

    def forward(
        self,
        features: torch.Tensor,
        points: torch.Tensor,
        obj_index: torch.Tensor,
        *,
        lengths: torch.Tensor | None = None,
    ) -> PoseHeadOutput:
        features, points, obj_index, mask = _head_inputs(self, features, points, obj_index, lengths)
        points = zero_padding(points, mask)

        raw_q = self.rotation_head(features, obj_index)  # (B, N, 4)
        quaternions = raw_q / raw_q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        translations = self.translation_head(features, obj_index)  # (B, N, 3)
        if self.translation == "offset":
            translations = points + translations
        confidence = torch.sigmoid(self.confidence_head(features, obj_index).squeeze(-1))
        if mask is not None:
            confidence = confidence.masked_fill(~mask, 0.0)
        return PoseHeadOutput(quaternions, translations, confidence)

    @staticmethod
    def select_best(
        quaternions: torch.Tensor,
        translations: torch.Tensor,
        confidence: torch.Tensor,
        lengths: torch.Tensor | None = None,
    ) -> BestPose:
        """See :func:`select_best`."""
        return select_best(quaternions, translations, confidence, lengths)


def select_best(
    quaternions: torch.Tensor,
    translations: torch.Tensor,
    confidence: torch.Tensor,
    lengths: torch.Tensor | None = None,
) -> BestPose:
    """The most confident hypothesis of each batch element (PR-GCN eq. 1).

    ``index[b] = argmax_i confidence[b, i]`` over the valid points ``i < lengths[b]`` (ties: the
    lowest index); ``rotation[b] = R(quaternions[b, index[b]])``.

    Shapes:
        - quaternions: ``(B, N, 4)`` ``(w, x, y, z)``; translations: ``(B, N, 3)``
        - confidence: ``(B, N)``; lengths: ``(B,)`` int64 with every entry ≥ 1, or None
        - output: :class:`BestPose` ``(B, 3, 3)``, ``(B, 3)``, ``(B,)``
    """
    quaternions = check_tensor(quaternions, "quaternions")
    if quaternions.ndim != 3 or quaternions.shape[-1] != 4:
        raise ShapeError(
            f"quaternions must have shape (B, N, 4); got {format_shape(quaternions.shape)}"
        )
    B, N, _ = quaternions.shape
    translations = check_features(translations, "translations", batch=B, count=N)
    if translations.shape[-1] != 3:
        raise ShapeError(
            f"translations must have shape ({B}, {N}, 3); got {format_shape(translations.shape)}"
        )
    confidence = check_tensor(confidence, "confidence")
    if confidence.shape != (B, N):
        raise ShapeError(
            f"confidence must have shape ({B}, {N}); got {format_shape(confidence.shape)}"
        )
    check_same_device(quaternions=quaternions, translations=translations, confidence=confidence)
    if N == 0:
        raise InputError("select_best needs at least one hypothesis per element; got N = 0")
    lengths = check_lengths(lengths, "lengths", batch=B, max_len=N, device=confidence.device)
    scores = confidence
    if lengths is not None:
        if B and not capturing_graph() and int(lengths.min()) < 1:
            raise InputError(
                f"lengths must be >= 1 for select_best; got a minimum of {int(lengths.min())}"
            )
        valid = torch.arange(N, device=confidence.device)[None, :] < lengths[:, None]
        scores = confidence.masked_fill(~valid, float("-inf"))
    index = scores.argmax(dim=1)  # (B,)
    rows = torch.arange(B, device=confidence.device)
    rotation = quaternion_to_matrix(quaternions[rows, index])
    return BestPose(rotation, translations[rows, index], index)


# ---------------------------------------------------------------------------------------------
# Dense object coordinates + a least-squares fit (``PRGCN(head="coordinates")``)
# ---------------------------------------------------------------------------------------------


class CoordinateHeadOutput(NamedTuple):
    """Per-point object coordinates and the pose fitted to them.

    - coordinates: ``(B, N, 3)`` metres, object frame: where each observed point lies on the
      object (``p_i ≈ R @ x_i + t``)
    - confidence: ``(B, N)`` in ``(0, 1)``, the fit's weights (exactly 0 at padded points)
    - rotation: ``(B, 3, 3)`` — the weighted least-squares rigid fit of the coordinates onto
      the points (:func:`prgcn_modules.ops.rigid_fit`)
    - translation: ``(B, 3)`` metres — the confidence-weighted mean of the votes
      (``translation="offset"``) or the fit's translation (``"fit"``)
    - votes: ``(B, N, 3)`` metres, camera frame: each point's vote for the object's origin
      ``p_i + Δ_i`` (``"offset"``), None with ``"fit"``
    """

    coordinates: torch.Tensor
    confidence: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    votes: torch.Tensor | None = None


class CoordinateHead(nn.Module):
    """REG_x, REG_c: each point regresses its own object-frame coordinate and a confidence;
    the pose is the confidence-weighted rigid fit (Kabsch) of those coordinates onto the
    observed points.

    With ``translation="offset"`` (the default) each point also votes for the object's origin
    in the camera frame, ``p_i + Δ_i`` (REG_t, DenseFusion's offset from the point's own
    coordinate), and the translation is the confidence-weighted mean of the votes; ``"fit"``
    takes the fit's translation instead.

    Each branch is ``in → 640 → 256 → 128 → {3, 1}·O`` (the same per-class point-wise MLP as
    :class:`PoseHead`). Coordinates are predicted in units of ``scale`` metres (0.1 m, about
    an object's radius) and returned in metres.

    Why: a per-point pose hypothesis (:class:`PoseHead`) is supervised by one pose per
    sample through a quaternion normalisation; a coordinate is supervised densely — every
    observed point has its own target ``R_gtᵀ (p_i − t_gt)`` — and the pose follows in closed
    form, translation included. Measured (docs/benchmarks.md, "Learning in a CPU budget"):
    it fits 16 samples in 70 steps, and the budgeted demo and LM-O runs learn with it, where
    the hypotheses head's rotation error was still 127° after 250 steps. The fit is
    differentiable, so a pose loss (ADD, or ADD-S for symmetric objects whose
    coordinates are ambiguous) trains the coordinates and the confidence end to end.

    Why votes: the fit's translation ``t = p̄ − R x̄`` inherits every error of the coordinates'
    centroid, and early in training the coordinates shrink towards the object's centre (an L1
    regression unsure of the rotation), which pulls ``t`` towards the observed surface, as the
    trivial baseline. A vote ``t − p_i`` is the direction and depth from a surface point to
    the object's origin in the camera frame: it needs no rotation (measured in
    docs/benchmarks.md, "Learning in a CPU budget").

    Shapes:
        - features: ``(B, N, d)``; points: ``(B, N, 3)`` metres, camera frame
        - obj_index: ``(B,)`` int64; lengths: ``(B,)`` or None
        - output: :class:`CoordinateHeadOutput`
    """

    def __init__(
        self,
        in_channels: int,
        num_objects: int,
        *,
        hidden_channels: tuple[int, ...] = (640, 256, 128),
        scale: float = 0.1,
        translation: str = "offset",
    ) -> None:
        super().__init__()
        self.in_channels = check_positive_int(in_channels, "in_channels")
        self.num_objects = check_positive_int(num_objects, "num_objects")
        self.hidden_channels = tuple(
            check_positive_int(h, "hidden_channels entry") for h in hidden_channels
        )
        if not float(scale) > 0:
            raise InputError(f"scale must be a positive length in metres; got {scale}")
        self.scale = float(scale)
        self.translation = check_choice(translation, "translation", COORDINATE_TRANSLATIONS)
        self.coordinate_head = _ClassHead(in_channels, self.hidden_channels, 3, num_objects)
        self.confidence_head = _ClassHead(in_channels, self.hidden_channels, 1, num_objects)
        self.translation_head = (
            _ClassHead(in_channels, self.hidden_channels, 3, num_objects)
            if self.translation == "offset"
            else None
        )

    def reset_parameters(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                module.reset_parameters()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.in_channels}, num_objects={self.num_objects}, "
            f"hidden_channels={self.hidden_channels}, scale={self.scale}, "
            f"translation={self.translation!r})"
        )

    def forward(
        self,
        features: torch.Tensor,
        points: torch.Tensor,
        obj_index: torch.Tensor,
        *,
        lengths: torch.Tensor | None = None,
    ) -> CoordinateHeadOutput:
        features, points, obj_index, mask = _head_inputs(self, features, points, obj_index, lengths)
        coordinates = self.coordinate_head(features, obj_index) * self.scale  # (B, N, 3) m
        confidence = torch.sigmoid(self.confidence_head(features, obj_index).squeeze(-1))
        if mask is not None:
            confidence = confidence.masked_fill(~mask, 0.0)
        # the fit in float32 at least (bf16 autocast outputs are cast up; float64 stays); a
        # tiny floor keeps every valid point in it, padded points weigh exactly 0
        fit_dtype = torch.promote_types(coordinates.dtype, torch.float32)
        valid = torch.ones_like(confidence) if mask is None else mask.to(confidence.dtype)
        weights = (confidence + 1e-6 * valid).to(fit_dtype)
        rotation, translation = rigid_fit(
            coordinates.to(fit_dtype), points.to(fit_dtype), weights=weights
        )
        if self.translation_head is None:
            return CoordinateHeadOutput(coordinates, confidence, rotation, translation)
        votes = points + self.translation_head(features, obj_index) * self.scale  # (B, N, 3) m
        share = weights / weights.sum(dim=1, keepdim=True)
        translation = (share[..., None] * votes.to(fit_dtype)).sum(dim=1)
        return CoordinateHeadOutput(coordinates, confidence, rotation, translation, votes)


def chosen_colours(
    rgb_crop: torch.Tensor, choose: torch.Tensor, dtype: torch.dtype
) -> torch.Tensor:
    """The chosen pixels' own colours, centred (``value − 0.5``), as ``dtype``.

    What ``point_colour`` / ``colour_skip`` give a fusion or a pose head beside its features.

    Shapes:
        - rgb_crop: ``(B, 3, H, W)`` float in ``[0, 1]``; choose: ``(B, N)`` int64 in ``[0, H·W)``
        - output: ``(B, N, 3)``
    """
    B, N = choose.shape
    flat = rgb_crop.reshape(B, 3, -1)  # (B, 3, H·W)
    colour = flat.gather(2, choose[:, None, :].expand(B, 3, N)).transpose(1, 2)
    return colour.to(dtype) - 0.5
