"""PR-GCN: texture encoder → PRN → MMF-GCN → pose heads → most confident pose.

The full model of Zhou et al. (ICCV 2021), assembled from this package's modules::

    rgb_features = TextureEncoder(rgb_crop) at the pixels `choose`     (B, N, C_rgb)
    refined      = PRN(points)                 PRNOutput(fine (B, M, 3), mid, coarse)
    fused        = MMFGCN(points, rgb_features, refined.fine)           (B, N, d)
    per_point    = PoseHead(fused, points, obj_index)  quaternions, translations, confidence
    pose         = select_best(per_point)      rotation (B, 3, 3), translation (B, 3)   (eq. 1)

Ablations (the paper's Tables 4 and 5): ``use_prn=False`` drops the refinement (MMF-GCN then
runs GCN_f alone, the "Baseline + MMF-GCN" row); ``use_mmfgcn=False`` replaces MMF-GCN by a
plain DGCNN on the concatenated features (:class:`~prgcn_modules.nn.dgcnn.DGCNN`).

Batches of crops of different sizes: the data collate pads every crop to the batch's largest
and records each crop's valid ``(h, w)`` in ``batch["crop_size"]``. Pass it as
``forward(..., crop_sizes=batch["crop_size"])``: the texture encoder then runs once per group of
equal crop size on the unpadded crops (``choose`` re-indexed from the padded width to the
crop's), so in eval mode a sample's output does not depend on its batch-mates. Without
``crop_sizes`` the whole tensor is taken as valid — ImageNet normalisation, convolutions and
pyramid pooling then see the padding, and a small crop padded to a big batch-mate's size gets
other features (a 40×40 crop padded to 80×40 moved its translation by 1.3 cm).

Training: :meth:`PRGCN.loss` gives ``L = L_pose + μ · L_prn`` (eq. 7) with
``L_prn = λ · L_adv + β · L_mr`` (eqs. 2–4; L_mr counted in PRN's unit, 0.1 m);
:meth:`PRGCN.prn_loss` is ``L_prn`` alone for the PRN-only phase (``model.prn(points)``
scored with the model's own λ, β, PRN-SR switch and discriminator). The discriminator of the
adversarial term lives in ``model.discriminator`` and is trained by its own optimiser on
:meth:`PRGCN.discriminator_loss`; :meth:`PRGCN.generator_parameters` are the rest. The three
losses accept the outputs of a forward run under bf16 autocast: they cast floating inputs to
float32 (float64 stays float64) and compute with autocast disabled.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import NamedTuple

import torch
from torch import nn

from .._validation import (
    check_choice,
    check_finite_valid,
    check_lengths,
    check_obj_index,
    check_pixel_index,
    check_points,
    check_positive_int,
    check_same_device,
    check_tensor,
    format_shape,
    inputs_checked,
    valid_mask,
)
from ..errors import ConfigError, DTypeError, InputError, ShapeError
from ..losses import (
    FORM_MATCHING,
    POSE_FORMS,
    PRNLoss,
    fitted_pose_loss,
    pose_loss,
)
from ..losses import prn_loss as _prn_loss
from ..ops import matrix_to_quaternion
from .dgcnn import DGCNN
from .heads import CoordinateHead, CoordinateHeadOutput, PoseHead, chosen_colours, select_best
from .mmfgcn import FUSIONS, MMFGCN
from .prn import PRN, PointDiscriminator, PRNOutput
from .texture import TextureEncoder, features_per_crop_size, resized_crop_features
from .training import (
    cast_floats,
    check_batch,
    check_prn_output,
    discriminator_training_loss,
    full_precision,
    loss_dtype,
    prn_training_loss,
)

__all__ = ["PRGCN", "PRGCNConfig", "PRGCNOutput", "PRGCNLoss", "BATCH_KEYS", "HEADS"]

#: The pose heads: per-point pose hypotheses (the paper's, DenseFusion's) or per-point object
#: coordinates and their rigid fit (:class:`~prgcn_modules.nn.heads.CoordinateHead`).
HEADS = ("hypotheses", "coordinates")

#: Keys of the data helper's collated batch that :meth:`PRGCN.loss` reads.
BATCH_KEYS = ("model_points", "target", "symmetric", "gt_points")


@dataclasses.dataclass(frozen=True)
class PRGCNConfig:
    """Saved configuration of :class:`PRGCN` (``PRGCN.from_config(cfg)``)."""

    num_objects: int  # O, object classes (Linemod 13, LM-O 8, YCB-Video 21)
    num_points: int = 100  # N raw points per object (paper)
    num_refined: int = 512  # M refined points (paper: 512 Linemod / LM-O, 1,024 YCB-Video)
    rgb_channels: int = 32  # C_rgb per-pixel texture embedding (DenseFusion, paper)
    k: int = 30  # kNN graph neighbours (paper)
    num_refined_samples: int = 100  # FPS samples of the refined cloud inside MMF-GCN (paper)
    use_prn: bool = True  # the refinement branch (Table 5 ablation)
    use_mmfgcn: bool = True  # False: plain DGCNN on concatenated features (Table 5 baseline)
    fusion: str = "both"  # how refined features reach the raw points (see MMFGCN)
    fused_channels: tuple[int, ...] = (512, 512)  # T's widths; the last is d
    global_feature: bool = True  # MMF-GCN gives every point the max-pool of G_f (see MMFGCN)
    translation: str = "offset"  # per-point translation as an offset from the point (DenseFusion);
    # head="coordinates": "offset" = each point votes for the origin, "fit" = the fit's own
    lam: float = 0.05  # λ, adversarial weight in L_prn (paper)
    beta: float = 0.95  # β, multi-resolution Chamfer weight in L_prn (paper)
    mu: float = 1.0  # μ, weight of L_prn in the total loss (paper)
    single_resolution: bool = False  # True: Chamfer at M only, the paper's PRN-SR variant
    w: float = 0.015  # confidence regulariser of the pose loss (DenseFusion)
    pose_form: str = "densefusion"  # "paper": eq. 6 form of the pose loss
    texture_precision: str = "fp32"  # "bf16": autocast the texture encoder's convolutions
    texture_size: int | None = None  # resize every crop to S × S for the encoder; None: as is
    head: str = "hypotheses"  # per-point poses (paper); "coordinates": object coords + fit
    point_colour: bool = False  # also give the fusion each point's own pixel colour (3 channels)
    coordinate_weight: float = 1.0  # weight of the dense coordinate (+ vote) loss (coordinates)
    colour_skip: bool = False  # also give the pose head each point's colour, past the fusion


class PRGCNOutput(NamedTuple):
    """Output of :meth:`PRGCN.forward`.

    - rotation: ``(B, 3, 3)`` of the most confident hypothesis (``p_cam = R p_obj + t``)
    - translation: ``(B, 3)`` metres, camera frame
    - point_quaternions: ``(B, N, 4)`` unit ``(w, x, y, z)`` per raw point
    - point_translations: ``(B, N, 3)`` absolute camera-frame translations per raw point
    - confidence: ``(B, N)`` in ``(0, 1)`` (0 at padded points)
    - refined: :class:`~prgcn_modules.nn.prn.PRNOutput` or ``None`` (``use_prn=False``)
    - coordinates: ``(B, N, 3)`` object-frame coordinates per raw point with
      ``head="coordinates"`` (then the rotation is their rigid fit, repeated in the per-point
      field; the translation the mean of the points' votes, which are ``point_translations``,
      or with ``translation="fit"`` the fit's, repeated; ``confidence`` is the fit's
      weights); ``None`` otherwise
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    point_quaternions: torch.Tensor
    point_translations: torch.Tensor
    confidence: torch.Tensor
    refined: PRNOutput | None
    coordinates: torch.Tensor | None = None


class PRGCNLoss(NamedTuple):
    """Parts of the total loss ``L = L_pose + μ · L_prn`` (scalars).

    - total: what the generator's optimiser minimises
    - pose: L_pose (DenseFusion form ``mean_i(e_i c_i − w log c_i)`` by default)
    - prn: L_prn ``= λ L_adv + β L_mr / unit²`` (PRN's unit; 0 without PRN)
    - chamfer: L_mr in m², the multi-resolution Chamfer term (0 without PRN)
    - adversarial: L_adv, the generator's adversarial term (0 without PRN)
    - distance: mean over the batch of the most confident hypothesis' distance e_i (metres;
      DenseFusion's ``dis``, for logging and refine-margin schedules), detached
    - coordinates: the dense coordinate loss plus, with ``translation="offset"``, the vote
      loss (metres; 0 without ``head="coordinates"``)
    """

    total: torch.Tensor
    pose: torch.Tensor
    prn: torch.Tensor
    chamfer: torch.Tensor
    adversarial: torch.Tensor
    distance: torch.Tensor
    coordinates: torch.Tensor


class PRGCN(nn.Module):
    """The full PR-GCN model (see the module docstring for the data flow).

    Args (defaults from the paper; :class:`PRGCNConfig` documents each):
        num_objects, num_points, num_refined, rgb_channels, k, num_refined_samples, use_prn,
        use_mmfgcn, fusion, fused_channels, global_feature, translation, lam, beta, mu,
        single_resolution, w, pose_form, texture_precision, texture_size, head,
        coordinate_weight, point_colour, colour_skip.
        texture_encoder: optional replacement for the PSPNet-ResNet18 texture encoder — any
            module mapping ``(B, 3, H, W)`` in [0, 1] to ``(B, rgb_channels, H, W)``; if it has
            ``forward_at(rgb, choose) -> (B, N, C)`` that is used. Not part of the config.

    Shapes (``forward``):
        - rgb_crop: ``(B, 3, H, W)`` float in [0, 1] (crops padded at the bottom and right to
          a common ``H × W``, as the data collate does)
        - choose: ``(B, N)`` int64 indices into the flattened ``H × W`` crop, one per point
          (``row · W + col``)
        - points: ``(B, N, 3)`` metres, camera frame, ``N == num_points``
        - obj_index: ``(B,)`` int64 0-based class
        - lengths: ``(B,)`` int64 valid points, optional
        - crop_sizes: ``(B, 2)`` int64 valid ``(h, w)`` of each crop (the collate's
          ``"crop_size"``), optional: None means the whole ``H × W`` is valid
        - output: :class:`PRGCNOutput`
    """

    def __init__(
        self,
        num_objects: int,
        *,
        num_points: int = 100,
        num_refined: int = 512,
        rgb_channels: int = 32,
        k: int = 30,
        num_refined_samples: int = 100,
        use_prn: bool = True,
        use_mmfgcn: bool = True,
        fusion: str = "both",
        fused_channels: tuple[int, ...] = (512, 512),
        global_feature: bool = True,
        translation: str = "offset",
        lam: float = 0.05,
        beta: float = 0.95,
        mu: float = 1.0,
        single_resolution: bool = False,
        w: float = 0.015,
        pose_form: str = "densefusion",
        texture_precision: str = "fp32",
        texture_size: int | None = None,
        head: str = "hypotheses",
        coordinate_weight: float = 1.0,
        point_colour: bool = False,
        colour_skip: bool = False,
        texture_encoder: nn.Module | None = None,
    ) -> None:
        super().__init__()
        check_positive_int(num_objects, "num_objects")
        check_positive_int(num_points, "num_points")
        check_positive_int(num_refined, "num_refined")
        check_choice(fusion, "fusion", FUSIONS)
        check_choice(pose_form, "pose_form", POSE_FORMS)
        check_choice(head, "head", HEADS)
        if texture_size is not None:
            check_positive_int(texture_size, "texture_size")
            if int(texture_size) % 8:
                raise InputError(
                    f"texture_size must be a multiple of 8 (the encoder's stride); got "
                    f"{texture_size}"
                )
        weights = (("lam", lam), ("beta", beta), ("mu", mu), ("w", w))
        for name, value in (*weights, ("coordinate_weight", coordinate_weight)):
            if not float(value) >= 0:
                raise InputError(f"{name} must be a non-negative loss weight; got {value}")
        if use_prn and num_refined < num_refined_samples:
            raise InputError(
                f"num_refined must be >= num_refined_samples; got num_refined={num_refined}, "
                f"num_refined_samples={num_refined_samples}"
            )
        self.config = PRGCNConfig(
            num_objects=num_objects,
            num_points=num_points,
            num_refined=num_refined,
            rgb_channels=rgb_channels,
            k=k,
            num_refined_samples=num_refined_samples,
            use_prn=bool(use_prn),
            use_mmfgcn=bool(use_mmfgcn),
            fusion=fusion,
            fused_channels=tuple(int(c) for c in fused_channels),
            global_feature=bool(global_feature),
            translation=translation,
            lam=float(lam),
            beta=float(beta),
            mu=float(mu),
            single_resolution=bool(single_resolution),
            w=float(w),
            pose_form=pose_form,
            texture_precision=texture_precision,
            texture_size=None if texture_size is None else int(texture_size),
            head=head,
            coordinate_weight=float(coordinate_weight),
            point_colour=bool(point_colour),
            colour_skip=bool(colour_skip),
        )
        if use_prn:
            prn: PRN | None = PRN(num_points, num_refined)
            discriminator: PointDiscriminator | None = PointDiscriminator()
        else:
            prn, discriminator = None, None
        if texture_encoder is None:
            texture_encoder = TextureEncoder(rgb_channels, precision=texture_precision)
        self.texture = texture_encoder
        self.prn = prn
        self.discriminator = discriminator
        fusion_cls = MMFGCN if use_mmfgcn else DGCNN
        fusion_kwargs = dict(
            k=k,
            num_refined_samples=num_refined_samples,
            use_refined=bool(use_prn),
            fc_channels=self.config.fused_channels,
        )
        if use_mmfgcn:
            fusion_kwargs["fusion"] = fusion
            fusion_kwargs["global_feature"] = self.config.global_feature
        self.fusion = fusion_cls(rgb_channels + (3 if point_colour else 0), **fusion_kwargs)
        head_channels = self.fusion.out_channels + (3 if colour_skip else 0)
        if head == "coordinates":
            self.head = CoordinateHead(head_channels, num_objects, translation=translation)
        else:
            self.head = PoseHead(head_channels, num_objects, translation=translation)

    @classmethod
    def from_config(cls, config: PRGCNConfig, **overrides) -> PRGCN:
        """Build from a :class:`PRGCNConfig` (``overrides``: e.g. ``texture_encoder=...``)."""
        if not isinstance(config, PRGCNConfig):
            raise ConfigError(f"config must be a PRGCNConfig; got {type(config).__name__}")
        return cls(**dataclasses.asdict(config), **overrides)

    @property
    def num_points(self) -> int:
        return self.config.num_points

    @property
    def num_objects(self) -> int:
        return self.config.num_objects

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"num_objects={c.num_objects}, num_points={c.num_points}, "
            f"num_refined={c.num_refined}, use_prn={c.use_prn}, use_mmfgcn={c.use_mmfgcn}"
        )

    def generator_parameters(self):
        """Every parameter but the discriminator's (the pose / PRN optimiser's)."""
        skip = (
            set() if self.discriminator is None else set(map(id, self.discriminator.parameters()))
        )
        return (p for p in self.parameters() if id(p) not in skip)

    # ------------------------------------------------------------------ forward
    def texture_features(
        self,
        rgb_crop: torch.Tensor,
        choose: torch.Tensor,
        *,
        crop_sizes: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``(B, N, C_rgb)`` texture embeddings at the chosen pixels (checked inputs).

        With ``crop_sizes`` ``(B, 2)`` (valid ``(h, w)`` per crop), the encoder runs once per
        group of equal crop size on ``rgb_crop[group, :, :h, :w]``, with ``choose``
        re-indexed from the padded width ``W`` to the crop's width ``w``
        (``v = choose // W``, ``u = choose % W``, ``v · w + u``); the features are put back
        in batch order. A batch whose crops all fill the tensor takes one call, as without
        ``crop_sizes``. In eval mode each sample's features are then those of its crop alone;
        in training mode BatchNorm's batch statistics are those of its size group. The groups
        are read from the values of ``crop_sizes`` in Python, so a traced graph
        (``torch.jit.trace``) keeps the grouping of the batch it was traced with.

        With ``texture_size`` S set, every crop's valid window is resized (bilinear,
        antialiased) to S × S and the encoder runs **once** on the whole ``(B, 3, S, S)``
        batch; each point's feature is sampled at its pixel's centre mapped into the resized
        crop (:func:`~prgcn_modules.nn.texture.bilinear_sample_at` with the crop's own
        ``h × w``). One encoder call instead of one per crop size, a fixed cost per object,
        and still no dependence on batch-mates in eval mode (each crop is resized alone).
        """
        if self.config.texture_size is not None:
            return resized_crop_features(
                self.texture, rgb_crop, choose, crop_sizes, self.config.texture_size
            )
        return features_per_crop_size(self._texture_at, rgb_crop, choose, crop_sizes)

    def _texture_at(self, rgb_crop: torch.Tensor, choose: torch.Tensor) -> torch.Tensor:
        if hasattr(self.texture, "forward_at"):
            return self.texture.forward_at(rgb_crop, choose)
        feature_map = self.texture(rgb_crop)  # (B, C_rgb, H, W)
        B, C = feature_map.shape[:2]
        flat = feature_map.reshape(B, C, -1)  # (B, C_rgb, H·W)
        return flat.gather(2, choose[:, None, :].expand(B, C, choose.shape[1])).transpose(1, 2)

    def forward(
        self,
        rgb_crop: torch.Tensor,
        choose: torch.Tensor,
        points: torch.Tensor,
        obj_index: torch.Tensor,
        *,
        lengths: torch.Tensor | None = None,
        crop_sizes: torch.Tensor | None = None,
    ) -> PRGCNOutput:
        rgb_crop, choose, points, obj_index, lengths, crop_sizes = self._check_inputs(
            rgb_crop, choose, points, obj_index, lengths, crop_sizes
        )
        # The values of the inputs were checked once, above: the layers skip their own value
        # checks of the same tensors (see prgcn_modules._validation).
        with inputs_checked():
            rgb_features = self.texture_features(rgb_crop, choose, crop_sizes=crop_sizes).to(
                points.dtype
            )  # (B, N, C_rgb)
        B, N, _ = points.shape
        check_finite_valid(rgb_features, valid_mask(lengths, B, N, points.device), "rgb_features")
        colour = None
        if self.config.point_colour or self.config.colour_skip:
            colour = chosen_colours(rgb_crop, choose, points.dtype)  # (B, N, 3)
        if self.config.point_colour:
            rgb_features = torch.cat([rgb_features, colour], dim=-1)
        with inputs_checked():
            refined = self.prn(points, lengths=lengths) if self.prn is not None else None
            fused = self.fusion(
                points, rgb_features, None if refined is None else refined.fine, lengths=lengths
            )  # (B, N, d)
            if self.config.colour_skip:  # (B, N, d + 3)
                fused = torch.cat([fused, colour.to(fused.dtype)], dim=-1)
            per_point = self.head(fused, points, obj_index, lengths=lengths)
            if isinstance(per_point, CoordinateHeadOutput):
                quaternion = matrix_to_quaternion(per_point.rotation)  # the fit, every point
                return PRGCNOutput(
                    per_point.rotation,
                    per_point.translation,
                    quaternion[:, None].expand(B, N, 4),
                    per_point.translation[:, None].expand(B, N, 3)
                    if per_point.votes is None
                    else per_point.votes,
                    per_point.confidence,
                    refined,
                    per_point.coordinates,
                )
            best = select_best(*per_point, lengths)
        return PRGCNOutput(
            best.rotation,
            best.translation,
            per_point.quaternions,
            per_point.translations,
            per_point.confidence,
            refined,
        )

    def _check_inputs(self, rgb_crop, choose, points, obj_index, lengths, crop_sizes):
        points = check_points(points, "points")
        B, N, _ = points.shape
        if N != self.config.num_points:
            raise InputError(
                f"points must hold the configured num_points={self.config.num_points} points "
                f"per object; got N={N} (resample to {self.config.num_points}, or build "
                f"PRGCN(num_points={N}))"
            )
        rgb_crop = check_tensor(rgb_crop, "rgb_crop")
        if rgb_crop.ndim != 4 or rgb_crop.shape[0] != B or rgb_crop.shape[1] != 3:
            hint = ""
            if rgb_crop.ndim == 4 and rgb_crop.shape[-1] == 3:
                hint = ": looks channels-last (use rgb_crop.permute(0, 3, 1, 2))"
            raise ShapeError(
                f"rgb_crop must have shape ({B}, 3, H, W); got {format_shape(rgb_crop.shape)}{hint}"
            )
        if not rgb_crop.is_floating_point():
            raise DTypeError(f"rgb_crop must be a float tensor in [0, 1]; got {rgb_crop.dtype}")
        choose = check_tensor(choose, "choose")
        if choose.shape != (B, N):
            raise ShapeError(
                f"choose must have shape ({B}, {N}), one pixel per point; got "
                f"{format_shape(choose.shape)}"
            )
        if choose.dtype != torch.int64:
            raise DTypeError(f"choose must be an int64 tensor; got {choose.dtype}")
        check_same_device(points=points, rgb_crop=rgb_crop, choose=choose)
        check_pixel_index(choose, rgb_crop.shape[-2], rgb_crop.shape[-1])
        obj_index = check_obj_index(
            obj_index, batch=B, num_objects=self.config.num_objects, device=points.device
        )
        lengths = check_lengths(lengths, "lengths", batch=B, max_len=N, device=points.device)
        check_finite_valid(points, valid_mask(lengths, B, N, points.device), "points")
        if crop_sizes is not None:
            crop_sizes = check_crop_sizes(crop_sizes, choose, rgb_crop.shape[-2:])
        return rgb_crop, choose, points, obj_index, lengths, crop_sizes

    # ------------------------------------------------------------------ losses
    def loss(self, output: PRGCNOutput, batch: Mapping[str, torch.Tensor]) -> PRGCNLoss:
        """``L = L_pose + μ · L_prn`` and its parts (see :class:`PRGCNLoss`).

        ``batch`` is the data helper's collated dict; this reads ``model_points (B, P, 3)``
        (object frame), ``target (B, P, 3)`` (``R · model + t``), ``symmetric (B,)`` bool,
        with PRN ``gt_points (B, G, 3)`` (the complete GT cloud, camera frame), and
        ``lengths (B,)`` if present (padded hypotheses are left out of L_pose).

        The adversarial part of L_prn is the generator's term, computed with the
        discriminator's parameters detached (:func:`~prgcn_modules.losses.adversarial_losses`):
        ``total.backward()`` reaches :meth:`generator_parameters` only; the discriminator
        learns from :meth:`discriminator_loss`.

        Precision: ``output`` may come from a forward run under bf16 (or fp16) autocast; its
        floating tensors and the batch's are cast to float32 (float64 when the output is
        float64) and the loss runs with autocast disabled, so callers need no special
        handling and the parts are float32 scalars.
        """
        _check_batch(batch, BATCH_KEYS if self.config.use_prn else BATCH_KEYS[:-1])
        c = self.config
        dtype = loss_dtype(output.point_translations)
        output = cast_floats(output, dtype)
        model_points, target = (batch[key].to(dtype) for key in ("model_points", "target"))
        if c.head == "coordinates":
            return self._coordinate_loss(output, batch, model_points, target, dtype)
        with full_precision(output.point_translations.device):
            pose = pose_loss(
                output.point_quaternions,
                output.point_translations,
                output.confidence,
                model_points,
                target,
                batch["symmetric"],
                w=c.w,
                form=c.pose_form,
                lengths=batch.get("lengths"),
            )
            zero = pose.loss.new_zeros(())
            if c.use_prn:
                if output.refined is None:
                    raise InputError("output.refined is None but this PRGCN was built with use_prn")
                prn = self.prn_loss(output.refined, batch)
                prn_total, chamfer, adversarial = prn.loss, prn.chamfer, prn.adversarial
            else:
                prn_total, chamfer, adversarial = zero, zero, zero
            total = pose.loss + c.mu * prn_total
            distance = pose.best_distance.mean()
        return PRGCNLoss(total, pose.loss, prn_total, chamfer, adversarial, distance, zero)

    def _coordinate_loss(self, output, batch, model_points, target, dtype) -> PRGCNLoss:
        """``head="coordinates"``: ADD(-S) of the fitted pose + ``coordinate_weight`` × (the
        dense coordinate loss + the vote loss with ``translation="offset"``)."""
        _check_batch(batch, ("points", "rotation", "translation"))
        if output.coordinates is None:
            raise InputError("output.coordinates is None but this PRGCN has head='coordinates'")
        c = self.config
        with full_precision(output.rotation.device):
            fitted = fitted_pose_loss(
                output.rotation.to(dtype),
                output.translation.to(dtype),
                output.coordinates.to(dtype),
                batch["points"].to(dtype),
                batch["rotation"].to(dtype),
                batch["translation"].to(dtype),
                model_points,
                target,
                batch["symmetric"],
                matching=FORM_MATCHING[c.pose_form],
                coordinate_weight=c.coordinate_weight,
                # the points' votes for the origin (CoordinateHead)
                votes=output.point_translations.to(dtype) if c.translation == "offset" else None,
                lengths=batch.get("lengths"),
            )
            pose, distances, coordinates = fitted
            zero = pose.new_zeros(())
            if c.use_prn:
                if output.refined is None:
                    raise InputError("output.refined is None but this PRGCN was built with use_prn")
                prn = self.prn_loss(output.refined, batch)
                prn_total, chamfer, adversarial = prn.loss, prn.chamfer, prn.adversarial
            else:
                prn_total, chamfer, adversarial = zero, zero, zero
            total = pose + c.mu * prn_total
        return PRGCNLoss(
            total,
            pose,
            prn_total,
            chamfer,
            adversarial,
            distances.detach().mean(),
            coordinates.detach(),
        )

    def prn_loss(self, prn_output: PRNOutput, batch: Mapping[str, torch.Tensor]) -> PRNLoss:
        """``L_prn = λ · L_adv + β · L_mr / unit²`` of a refined cloud (``unit``: PRN's, the
        length its layers see as 1; :func:`~prgcn_modules.losses.prn_loss`), with this model's
        ``lam``, ``beta``, ``single_resolution`` and discriminator (the generator's adversarial
        term, discriminator parameters detached): the PRN-only phase's objective, and the
        ``prn`` part of :meth:`loss`.

        Args:
            prn_output: ``model.prn(points)``, :class:`~prgcn_modules.nn.prn.PRNOutput`
                ``(fine (B, M, 3), mid (B, M/4, 3), coarse (B, M/8, 3))``, metres, camera frame
                (bf16 autocast outputs welcome: cast to float32 here).
            batch: reads ``gt_points (B, G, 3)``, the complete ground-truth cloud.

        Returns:
            :class:`~prgcn_modules.losses.PRNLoss` ``(loss, chamfer, adversarial)``, scalars.
        """
        if self.prn is None:
            raise InputError("prn_loss needs a PRGCN built with use_prn=True")
        prn_output = check_prn_output(prn_output, "prn_output")
        c = self.config

        def objective(refined: PRNOutput, gt_points: torch.Tensor) -> PRNLoss:
            return _prn_loss(
                self.discriminator,
                refined,
                gt_points,
                lam=c.lam,
                beta=c.beta,
                single_resolution=c.single_resolution,
                unit=float(self.prn.unit),
            )

        return prn_training_loss(prn_output, batch, objective, "PRGCN")

    def discriminator_loss(
        self, refined: PRNOutput | PRGCNOutput, batch: Mapping[str, torch.Tensor]
    ) -> torch.Tensor:
        """The discriminator's adversarial loss: its optimiser's objective, over
        ``model.discriminator.parameters()`` only (the refined cloud is detached).

        Args:
            refined: the refined cloud — a :class:`~prgcn_modules.nn.prn.PRNOutput` (from
                ``model.prn(points)`` or ``output.refined``) or a whole :class:`PRGCNOutput`;
                only ``fine (B, M, 3)`` is read (bf16 welcome: cast to float32 here).
            batch: reads ``gt_points (B, G, 3)`` (the "real" point sets).
        """
        if isinstance(refined, PRGCNOutput):
            refined = refined.refined
        if self.discriminator is None or refined is None:
            raise InputError("discriminator_loss needs a PRGCN built with use_prn=True")
        refined = check_prn_output(refined, "refined")
        return discriminator_training_loss(self.discriminator, refined, batch, "PRGCN")


def check_crop_sizes(
    crop_sizes: object, choose: torch.Tensor, padded: tuple[int, int]
) -> torch.Tensor:
    """``crop_sizes`` ``(B, 2)`` integer, each ``(h, w)`` inside the padded ``H × W`` crop,
    every ``choose`` index inside its crop's valid window; returned as int64."""
    crop_sizes = check_tensor(crop_sizes, "crop_sizes")
    B = choose.shape[0]
    H, W = int(padded[0]), int(padded[1])
    if crop_sizes.shape != (B, 2):
        raise ShapeError(
            f"crop_sizes must have shape ({B}, 2), the valid (h, w) of each crop (the "
            f"collate's 'crop_size'); got {format_shape(crop_sizes.shape)}"
        )
    if crop_sizes.is_floating_point() or crop_sizes.is_complex() or crop_sizes.dtype == torch.bool:
        raise DTypeError(f"crop_sizes must be an int64 tensor; got {crop_sizes.dtype}")
    check_same_device(choose=choose, crop_sizes=crop_sizes)
    crop_sizes = crop_sizes.long()
    heights, widths = crop_sizes[:, 0], crop_sizes[:, 1]
    bad = (heights < 1) | (heights > H) | (widths < 1) | (widths > W)
    if bool(bad.any()):
        b = int(bad.nonzero()[0, 0])
        raise InputError(
            f"crop_sizes must lie inside the padded {H}×{W} crop (1 ≤ h ≤ {H}, 1 ≤ w ≤ {W}); "
            f"got (h, w) = {tuple(crop_sizes[b].tolist())} at batch element {b}"
        )
    rows = torch.div(choose, W, rounding_mode="floor")
    outside = (rows >= heights[:, None]) | (choose - rows * W >= widths[:, None])
    if bool(outside.any()):
        b = int(outside.any(dim=1).nonzero()[0, 0])
        h, w = crop_sizes[b].tolist()
        raise InputError(
            f"choose must index pixels inside each crop's valid h×w window (crop_sizes); "
            f"batch element {b} has {int(outside[b].sum())} index(es) outside its {h}×{w} crop "
            f"(choose indexes the padded {H}×{W} crop as row · {W} + col)"
        )
    return crop_sizes


def _check_batch(
    batch: Mapping[str, torch.Tensor], needed: tuple[str, ...], method: str = "loss"
) -> None:
    check_batch(batch, needed, f"PRGCN.{method}")
