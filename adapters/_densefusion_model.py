"""DenseFusion (+PRN / +MMF-GCN / +both) as an engine model (``model.type`` values
``densefusion``, ``densefusion+prn``, ``densefusion+mmfgcn``, ``densefusion+both``;
:mod:`prgcn_modules.adapters.densefusion`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from prgcn_modules._validation import (
    check_choice,
    check_positive_int,
    check_tensor,
    format_shape,
)
from prgcn_modules.errors import (
    ConfigError,
    InputError,
    ShapeError,
)
from prgcn_modules.losses import (
    FORM_MATCHING,
    POSE_FORMS,
    PRNLoss,
    fitted_pose_loss,
    pose_loss,
)
from prgcn_modules.nn.heads import CoordinateHead, chosen_colours, select_best
from prgcn_modules.nn.mmfgcn import MMFGCN
from prgcn_modules.nn.prgcn import HEADS
from prgcn_modules.nn.prn import PRN, PointDiscriminator, PRNOutput
from prgcn_modules.nn.texture import (
    TextureEncoder,
)
from prgcn_modules.nn.training import (
    cast_floats,
    check_batch,
    discriminator_training_loss,
    full_precision,
    loss_dtype,
    prn_training_loss,
)
from prgcn_modules.ops import matrix_to_quaternion

from ._densefusion_adapter import AdaptedDenseFusion, attach
from ._densefusion_host import (
    DenseFusionFeat,
    DenseFusionNet,
    DenseFusionRefiner,
    RefinerOutput,
    check_host_inputs,
    gather_embedding,
    host_geometry,
)

VARIANTS = ("densefusion", "densefusion+prn", "densefusion+mmfgcn", "densefusion+both")
"""The ``model.type`` values of :class:`DenseFusionPoseModel` (Table 6's four rows)."""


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
    point_colour: bool = False  # MMF-GCN's nodes also get each point's colour (with MMF-GCN)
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
        point_colour, xyz_scale. With ``head="coordinates"`` the coordinate head reads
        MMF-GCN's ``d`` channels as they are (``attach(project=False)``): the projection to
        1408 exists for DenseFusion's own heads.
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
        if not isinstance(config.point_colour, bool):
            raise InputError(f"point_colour must be true or false; got {config.point_colour!r}")
        if config.point_colour and config.variant not in ("densefusion+mmfgcn", "densefusion+both"):
            raise InputError(
                "point_colour gives MMF-GCN each point's colour: it needs variant "
                f"'densefusion+mmfgcn' or 'densefusion+both'; got {config.variant!r}"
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
                    32 + (3 if config.point_colour else 0),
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
                point_colour=config.point_colour,
                project=config.head != "coordinates",
            )
        else:
            self.net = host
        # head="coordinates": the host's per-point features (+ each point's colour) go to a
        # dense coordinate head in place of the host's three pose heads, which stay unused
        self.coordinate_head = (
            CoordinateHead(
                (
                    self.net.feature_channels
                    if isinstance(self.net, AdaptedDenseFusion)
                    else DenseFusionFeat.out_channels
                )
                + (3 if config.colour_skip else 0),
                num_objects,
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
        img, points, choose, obj, crop_sizes = check_host_inputs(
            host, rgb_crop, points, choose, obj_index, crop_sizes
        )
        size = getattr(host, "texture_size", None)
        emb = gather_embedding(host.cnn, img, choose, crop_sizes, texture_size=size)
        emb = emb.to(points.dtype)  # (B, C, N)
        refined = None
        if isinstance(net, AdaptedDenseFusion):
            refined = net.prn(points) if net.prn is not None else None
            colours = chosen_colours(img, choose, points.dtype) if net.point_colour else None
            features = net.features(points, emb, refined, colours)  # (B, F, N)
        else:
            features = host.feat(host_geometry(host, points), emb)
        features = features.transpose(1, 2)  # (B, N, F)
        if self.config.colour_skip:  # the chosen pixels' own colours, centred
            features = torch.cat([features, chosen_colours(img, choose, features.dtype)], dim=-1)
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
        fitted = fitted_pose_loss(
            output.estimate_rotation.to(dtype),
            output.estimate_translation.to(dtype),
            output.coordinates.to(dtype),
            batch["points"].to(dtype),
            batch["rotation"].to(dtype),
            batch["translation"].to(dtype),
            model_points,
            target,
            batch["symmetric"],
            matching=FORM_MATCHING[c.pose_form],
            coordinate_weight=c.coordinate_weight,
            votes=output.point_translations.to(dtype),
        )
        return fitted.loss, fitted.distances

    def prn_loss(self, prn_output: PRNOutput, batch: Mapping[str, torch.Tensor]) -> PRNLoss:
        """L_prn of a refined cloud (``model.prn(points)`` or ``output.refined``) against
        ``batch["gt_points"]``, with the model's λ, β and discriminator (generator term)."""
        if self.prn is None:
            raise InputError(f"prn_loss needs a variant with PRN; this is {self.config.variant!r}")
        return prn_training_loss(prn_output, batch, self.net.prn_loss, "DenseFusionPoseModel")

    def discriminator_loss(self, refined: PRNOutput, batch: Mapping[str, torch.Tensor]):
        """The discriminator's objective (its own optimiser) on detached refined clouds."""
        if isinstance(refined, DenseFusionPoseOutput):
            refined = refined.refined
        if self.discriminator is None or refined is None:
            raise InputError(
                f"discriminator_loss needs a variant with PRN; this is {self.config.variant!r}"
            )
        return discriminator_training_loss(
            self.discriminator, refined, batch, "DenseFusionPoseModel"
        )


def _check_batch(batch: Mapping[str, torch.Tensor], needed: tuple[str, ...], method: str) -> None:
    check_batch(batch, needed, f"DenseFusionPoseModel.{method}")
