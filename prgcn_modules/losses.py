"""PR-GCN's training losses: multi-resolution Chamfer, adversarial, L_prn, and the pose loss.

Total (the paper's eq. 7, assembled by :meth:`prgcn_modules.nn.prgcn.PRGCN.loss`)::

    L     = L_pose + μ · L_prn                      μ = 1.0
    L_prn = λ · L_adv + β · L_mr                    λ = 0.05, β = 0.95      (eq. 4)
    L_mr  = d_C(P_M, P_gt) + d_C(P_M/4, P_gt) + d_C(P_M/8, P_gt)             (eq. 2)

``d_C`` is the paper's Chamfer distance (:func:`prgcn_modules.ops.chamfer_distance`): mean
squared nearest-neighbour distance in both directions, in m². ``P_gt`` is the complete
ground-truth cloud in the camera frame; each resolution of the refined cloud is compared with
all of it.

Adversarial term (eq. 3)
------------------------
The paper's min-max game ``min_G max_D E[log D(P_gt)] + E[log(1 − D(G(P)))]`` is optimised in
its usual two-player form with ``D = sigmoid(logit)``:

- discriminator: ``−log D(P_gt) − log(1 − D(P_ref))`` = ``softplus(−ℓ_gt) + softplus(ℓ_ref)``,
  on the refined clouds **detached** (no gradient reaches PRN);
- generator (default ``generator_form="non_saturating"``): ``−log D(P_ref)`` =
  ``softplus(−ℓ_ref)``, Goodfellow et al.'s non-saturating form. The literal minimax term
  ``log(1 − D(P_ref))`` (``generator_form="minimax"``, = ``−softplus(ℓ_ref)``) has a vanishing
  gradient exactly when it is needed — early in training, when D rejects the refined clouds
  confidently — while ``−log D`` has the same fixed point and a strong gradient there. The
  generator term is evaluated with the discriminator's parameters **detached**, so it moves
  PRN only.

Because each term reaches only its own player's parameters, ``(L + L_disc).backward()`` with
one optimiser is a correct simultaneous GAN update; separate optimisers work as usual.

Pose loss (eq. 5-6)
-------------------
Per hypothesis ``i`` (one per raw point, from REG_r and REG_t) with rotation ``R_i`` and
absolute translation ``t_i``, and GT-posed model points ``y_j = R x_j + t`` (``target``)::

    e_i = 1/P Σ_j ||(R_i x_j + t_i) − y_j||                       asymmetric objects
    L_pose = mean_i (e_i · c_i − w · log c_i)                      w = 0.015 (DenseFusion)

For symmetric objects the pairing is by nearest neighbour; the two published versions differ in
direction, and both are offered:

- ``form="densefusion"`` (default): DenseFusion's released training code (``lib/loss.py``):
  each hypothesis-posed model point is paired with its nearest target point,
  ``e_i = 1/P Σ_k min_j ||(R_i x_k + t_i) − y_j||``.
- ``form="paper"``: the equation as printed (DenseFusion eq. 2, adopted by PR-GCN): each
  target point is paired with its nearest hypothesis-posed point (the ADD-S direction),
  ``e_i = 1/P Σ_j min_k ||y_j − (R_i x_k + t_i)||``.

``matching=`` overrides the direction of either form. Distances are Euclidean (not squared), in
metres. Nearest neighbours come from :func:`prgcn_modules.ops.knn_points`, batched over every
(batch element, hypothesis) pair of the symmetric elements; only indices are searched, the
distances are recomputed from the gathered points so their gradients are exact.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from ._validation import (
    check_choice,
    check_lengths,
    check_points,
    check_same_device,
    check_tensor,
    format_shape,
    valid_mask,
)
from .errors import DTypeError, InputError, ShapeError
from .ops import chamfer_distance, gather_points, knn_points, quaternion_to_matrix

__all__ = [
    "MultiResChamferLoss",
    "AdversarialLosses",
    "PRNLoss",
    "PoseLoss",
    "multires_chamfer_loss",
    "adversarial_losses",
    "prn_loss",
    "pose_loss",
    "pose_loss_naive",
    "pose_distances",
    "coordinate_loss",
    "vote_loss",
    "FittedPoseLoss",
    "fitted_pose_loss",
    "POSE_FORMS",
    "MATCHINGS",
    "GENERATOR_FORMS",
]

POSE_FORMS = ("densefusion", "paper")
"""The values of :func:`pose_loss`'s ``form``: DenseFusion's released code, the printed equation."""
MATCHINGS = ("hypothesis_to_target", "target_to_hypothesis")
"""The values of :func:`pose_loss`'s ``matching``: the pairing direction for symmetric objects."""
GENERATOR_FORMS = ("non_saturating", "minimax")
"""The values of :func:`adversarial_losses`'s ``generator_form``."""
FORM_MATCHING = {"densefusion": "hypothesis_to_target", "paper": "target_to_hypothesis"}


class MultiResChamferLoss(NamedTuple):
    """L_mr and its terms.

    - loss: ``()`` L_mr, the batch mean of the summed per-resolution Chamfer distances (m²)
    - fine, mid, coarse: ``(B,)`` d_C at M, M/4, M/8 (``mid``/``coarse`` are ``None`` with
      ``single_resolution=True``: they are not part of the loss)
    """

    loss: torch.Tensor
    fine: torch.Tensor
    mid: torch.Tensor | None
    coarse: torch.Tensor | None


class AdversarialLosses(NamedTuple):
    """Both players' objectives (scalars, batch means).

    - generator: reaches the refined points only (discriminator parameters detached)
    - discriminator: reaches the discriminator only (refined points detached)
    """

    generator: torch.Tensor
    discriminator: torch.Tensor


class PRNLoss(NamedTuple):
    """``loss = λ · adversarial + β · chamfer`` (scalars); ``adversarial`` is the generator term."""

    loss: torch.Tensor
    chamfer: torch.Tensor
    adversarial: torch.Tensor


class PoseLoss(NamedTuple):
    """The pose loss and its per-hypothesis distances.

    - loss: ``()`` ``mean_i (e_i c_i − w log c_i)`` over the valid hypotheses
    - distances: ``(B, N)`` e_i in metres (0 at padded hypotheses)
    - best_distance: ``(B,)`` e_i of each element's most confident hypothesis, detached
      (DenseFusion's training signal for refinement and for decaying ``w``)
    """

    loss: torch.Tensor
    distances: torch.Tensor
    best_distance: torch.Tensor


# --------------------------------------------------------------------------------------------
# PRN losses


def _check_prn_output(prn_output: object):
    if not isinstance(prn_output, tuple) or len(prn_output) != 3:
        raise InputError(
            f"prn_output must be a PRNOutput (fine, mid, coarse); got {type(prn_output).__name__}"
        )
    fine, mid, coarse = prn_output
    fine = check_points(fine, "prn_output.fine")
    mid = check_points(mid, "prn_output.mid")
    coarse = check_points(coarse, "prn_output.coarse")
    B = fine.shape[0]
    if mid.shape[0] != B or coarse.shape[0] != B:
        raise ShapeError(
            "prn_output.fine, .mid and .coarse must share the batch size; got "
            f"{format_shape(fine.shape)}, {format_shape(mid.shape)}, {format_shape(coarse.shape)}"
        )
    return fine, mid, coarse


def _check_gt(gt_points: object, batch: int, like: torch.Tensor, name: str = "gt_points"):
    gt_points = check_points(gt_points, name)
    if gt_points.shape[0] != batch:
        raise ShapeError(
            f"{name} must have shape ({batch}, G, 3) matching the refined batch; got "
            f"{format_shape(gt_points.shape)}"
        )
    if gt_points.dtype != like.dtype:
        raise DTypeError(
            f"{name} is {gt_points.dtype} but the refined points are {like.dtype}; convert one"
        )
    check_same_device(refined=like, **{name: gt_points})
    return gt_points


def multires_chamfer_loss(
    prn_output,
    gt_points: torch.Tensor,
    *,
    single_resolution: bool = False,
    gt_lengths: torch.Tensor | None = None,
) -> MultiResChamferLoss:
    """The paper's multi-resolution Chamfer loss L_mr (eq. 2).

    ``L_mr = mean_b [d_C(fine_b, gt_b) + d_C(mid_b, gt_b) + d_C(coarse_b, gt_b)]``; every
    resolution is compared with the whole ground-truth cloud. ``single_resolution=True`` keeps
    the fine term only (the paper's PRN-SR ablation).

    Args:
        prn_output: :class:`~prgcn_modules.nn.prn.PRNOutput` ``fine (B, M, 3)``,
            ``mid (B, M/4, 3)``, ``coarse (B, M/8, 3)``, metres.
        gt_points: ``(B, G, 3)`` the complete ground-truth cloud, camera frame, metres.
        single_resolution: fine term only (PRN-SR).
        gt_lengths: ``(B,)`` valid counts of ``gt_points`` (>= 1) when padded.

    Returns:
        :class:`MultiResChamferLoss` (``loss ()`` in m², per-resolution ``(B,)`` terms).
    """
    fine, mid, coarse = _check_prn_output(prn_output)
    gt_points = _check_gt(gt_points, fine.shape[0], fine)
    fine_d = chamfer_distance(fine, gt_points, q_lengths=gt_lengths)
    if single_resolution:
        return MultiResChamferLoss(fine_d.mean(), fine_d, None, None)
    mid_d = chamfer_distance(mid, gt_points, q_lengths=gt_lengths)
    coarse_d = chamfer_distance(coarse, gt_points, q_lengths=gt_lengths)
    return MultiResChamferLoss((fine_d + mid_d + coarse_d).mean(), fine_d, mid_d, coarse_d)


def _call_discriminator(discriminator, points, lengths, params=None):
    kwargs = {}
    if lengths is not None:
        kwargs["lengths"] = lengths
    if params is not None:
        return torch.func.functional_call(discriminator, params, (points,), kwargs)
    return discriminator(points, **kwargs)


def _accepts_lengths(discriminator) -> bool:
    try:
        return (
            "lengths"
            in inspect.signature(
                discriminator.forward if isinstance(discriminator, nn.Module) else discriminator
            ).parameters
        )
    except (TypeError, ValueError):
        return False


def _check_logits(logits: object, batch: int, name: str) -> torch.Tensor:
    logits = check_tensor(logits, name)
    if logits.shape == (batch, 1):
        logits = logits[:, 0]
    if logits.shape != (batch,):
        raise ShapeError(
            f"the discriminator must return logits of shape ({batch},) (one per cloud); got "
            f"{format_shape(logits.shape)} for {name}"
        )
    return logits


def adversarial_losses(
    discriminator: Callable[..., torch.Tensor],
    gt_points: torch.Tensor,
    refined_points: torch.Tensor,
    *,
    generator_form: str = "non_saturating",
    gt_lengths: torch.Tensor | None = None,
) -> AdversarialLosses:
    """The adversarial term of eq. 3 as a generator loss and a discriminator loss.

    See the module docstring for the exact forms and why the generator's is non-saturating.
    With ``ℓ = discriminator(·)`` the logits (real = ground truth):

    - ``discriminator = mean_b softplus(−ℓ(gt_b)) + softplus(ℓ(sg[ref_b]))``
    - ``generator = mean_b softplus(−ℓ_sg[θ_D](ref_b))`` (non-saturating) or
      ``−mean_b softplus(ℓ_sg[θ_D](ref_b))`` (minimax, ``log(1 − D)``)

    ``sg`` is stop-gradient. For an ``nn.Module`` discriminator the generator term runs through
    :func:`torch.func.functional_call` with detached parameters, so it moves PRN only.

    Args:
        discriminator: module or callable ``points (B, ·, 3) -> logits (B,)``, e.g.
            :class:`~prgcn_modules.nn.prn.PointDiscriminator`.
        gt_points: ``(B, G, 3)`` complete ground-truth clouds ("real").
        refined_points: ``(B, M, 3)`` refined clouds ("fake"), usually ``PRNOutput.fine``.
        generator_form: ``"non_saturating"`` (default) or ``"minimax"``.
        gt_lengths: ``(B,)`` valid counts of ``gt_points``, passed to a discriminator that
            takes ``lengths``.

    Returns:
        :class:`AdversarialLosses` ``(generator, discriminator)``, scalars.
    """
    check_choice(generator_form, "generator_form", GENERATOR_FORMS)
    refined_points = check_points(refined_points, "refined_points")
    gt_points = _check_gt(gt_points, refined_points.shape[0], refined_points)
    B = refined_points.shape[0]
    if gt_lengths is not None and not _accepts_lengths(discriminator):
        raise InputError("gt_lengths was given but the discriminator takes no lengths argument")
    real = _check_logits(_call_discriminator(discriminator, gt_points, gt_lengths), B, "gt_points")
    fake_detached = _check_logits(
        _call_discriminator(discriminator, refined_points.detach(), None), B, "refined_points"
    )
    d_loss = (F.softplus(-real) + F.softplus(fake_detached)).mean()
    params = None
    if isinstance(discriminator, nn.Module):
        params = {
            name: value.detach()
            for name, value in (
                *discriminator.named_parameters(),
                *discriminator.named_buffers(),
            )
        }
    fake = _check_logits(
        _call_discriminator(discriminator, refined_points, None, params), B, "refined_points"
    )
    if generator_form == "non_saturating":
        g_loss = F.softplus(-fake).mean()
    else:
        g_loss = -F.softplus(fake).mean()
    return AdversarialLosses(generator=g_loss, discriminator=d_loss)


def prn_loss(
    discriminator: Callable[..., torch.Tensor] | None,
    prn_output,
    gt_points: torch.Tensor,
    *,
    lam: float = 0.05,
    beta: float = 0.95,
    single_resolution: bool = False,
    generator_form: str = "non_saturating",
    gt_lengths: torch.Tensor | None = None,
    unit: float = 1.0,
) -> PRNLoss:
    """PRN's loss ``L_prn = λ · L_adv + β · L_mr / unit²`` (eq. 4), the generator side.

    ``unit`` is the length in metres in which the Chamfer term is counted (PRN's own ``unit``,
    0.1 m, when a model calls it). In metres, an object's L_mr is a few 1e-3 m² and
    ``β · L_mr`` about a tenth of ``λ · L_adv`` (≈ 0.05 · 0.69): the adversarial term, not the
    Chamfer distance, would then shape the refined cloud. The returned ``chamfer`` stays in m².

    Args:
        discriminator: the point discriminator, or ``None`` for no adversarial term
            (``adversarial`` is then 0).
        prn_output: :class:`~prgcn_modules.nn.prn.PRNOutput`.
        gt_points: ``(B, G, 3)`` complete ground-truth clouds, camera frame, metres.
        lam: λ, the adversarial weight (paper: 0.05).
        beta: β, the Chamfer weight (paper: 0.95).
        single_resolution, gt_lengths: as in :func:`multires_chamfer_loss`.
        generator_form: as in :func:`adversarial_losses`.
        unit: metres per unit of the Chamfer term (> 0; 1: in m², the paper's form as written).

    Returns:
        :class:`PRNLoss` ``(loss, chamfer (m²), adversarial)``, scalars. The discriminator's own
        objective is :func:`adversarial_losses` ``(...).discriminator``.
    """
    unit = float(unit)
    if not unit > 0:
        raise InputError(f"unit must be a positive length in metres; got {unit!r}")
    chamfer = multires_chamfer_loss(
        prn_output, gt_points, single_resolution=single_resolution, gt_lengths=gt_lengths
    ).loss
    if discriminator is None:
        adversarial = chamfer.new_zeros(())
    else:
        adversarial = adversarial_losses(
            discriminator,
            gt_points,
            prn_output[0],
            generator_form=generator_form,
            gt_lengths=gt_lengths,
        ).generator
    return PRNLoss(lam * adversarial + beta * chamfer / unit**2, chamfer, adversarial)


# --------------------------------------------------------------------------------------------
# pose loss


def _check_pose_inputs(
    point_quaternions, point_translations, confidence, model_points, target, symmetric, lengths
):
    q = check_tensor(point_quaternions, "point_quaternions")
    if q.ndim != 3 or q.shape[-1] != 4:
        raise ShapeError(
            f"point_quaternions must have shape (B, N, 4) as (w, x, y, z); got "
            f"{format_shape(q.shape)}"
        )
    if not q.is_floating_point():
        raise DTypeError(f"point_quaternions must be floating point; got {q.dtype}")
    B, N, _ = q.shape
    t = check_points(point_translations, "point_translations")
    if t.shape[:2] != (B, N):
        raise ShapeError(
            f"point_translations must have shape ({B}, {N}, 3) like point_quaternions; got "
            f"{format_shape(t.shape)}"
        )
    c = check_tensor(confidence, "confidence")
    if c.shape != (B, N):
        hint = ": squeeze the last dimension" if c.shape == (B, N, 1) else ""
        raise ShapeError(
            f"confidence must have shape ({B}, {N}); got {format_shape(c.shape)}{hint}"
        )
    if not c.is_floating_point():
        raise DTypeError(f"confidence must be floating point; got {c.dtype}")
    model = check_points(model_points, "model_points")
    tgt = check_points(target, "target")
    if model.shape[0] != B or tgt.shape != model.shape:
        raise ShapeError(
            f"model_points and target must both have shape ({B}, P, 3); got "
            f"{format_shape(model.shape)} and {format_shape(tgt.shape)}"
        )
    if model.shape[1] < 1:
        raise ShapeError("model_points must hold at least one point")
    sym = check_tensor(symmetric, "symmetric")
    if sym.shape != (B,):
        raise ShapeError(f"symmetric must have shape ({B},); got {format_shape(sym.shape)}")
    if sym.is_floating_point() or sym.is_complex():
        raise DTypeError(f"symmetric must be a bool tensor; got {sym.dtype}")
    dtypes = {x.dtype for x in (q, t, c, model, tgt)}
    if len(dtypes) != 1:
        raise DTypeError(
            "point_quaternions, point_translations, confidence, model_points and target must "
            f"share one floating dtype; got {sorted(str(d) for d in dtypes)}"
        )
    check_same_device(
        point_quaternions=q,
        point_translations=t,
        confidence=c,
        model_points=model,
        target=tgt,
        symmetric=sym,
        lengths=lengths if isinstance(lengths, torch.Tensor) else None,
    )
    lengths = check_lengths(lengths, "lengths", batch=B, max_len=N, device=q.device)
    if lengths is not None and B and int(lengths.min()) < 1:
        raise InputError(f"lengths must be >= 1 (a valid hypothesis); got {int(lengths.min())}")
    return q, t, c, model, tgt, sym.to(torch.bool), lengths


def _posed_model_points(q, t, model):
    """``(B, N, P, 3)``: the model points under every hypothesis, ``R_i x + t_i``."""
    rotation = quaternion_to_matrix(q)  # (B, N, 3, 3)
    return torch.einsum("bnij,bpj->bnpi", rotation, model) + t[:, :, None, :]


def _symmetric_distances(posed: torch.Tensor, target: torch.Tensor, matching: str) -> torch.Tensor:
    """Nearest-neighbour mean distances ``(S, N)`` of ``posed (S, N, P, 3)`` to ``target``
    ``(S, P, 3)``, paired in the ``matching`` direction."""
    S, N, P, _ = posed.shape
    if matching == "hypothesis_to_target":
        # Every hypothesis of an element searches the same target: one search per element
        # over all N·P posed points (DenseFusion's trick), not N searches.
        flat = posed.reshape(S, N * P, 3)
        with torch.no_grad():
            idx = knn_points(flat.detach(), target.detach(), 1).idx[..., 0]  # (S, N·P)
        dist = torch.linalg.vector_norm(flat - gather_points(target, idx), dim=-1)
        return dist.view(S, N, P).mean(-1)
    hyp = posed.reshape(S * N, P, 3)  # one cloud per (element, hypothesis)
    tgt = target[:, None].expand(S, N, P, 3).reshape(S * N, P, 3)
    with torch.no_grad():
        idx = knn_points(tgt.detach(), hyp.detach(), 1).idx[..., 0]  # (S·N, P)
    dist = torch.linalg.vector_norm(tgt - gather_points(hyp, idx), dim=-1)
    return dist.mean(-1).view(S, N)


def _combine(distances, c, w, lengths):
    B, N = distances.shape
    c_safe = c.clamp_min(torch.finfo(c.dtype).tiny)
    terms = distances * c - w * torch.log(c_safe)  # (B, N)
    if lengths is None:
        loss = terms.mean()
        masked_c = c
    else:
        valid = torch.arange(N, device=c.device)[None] < lengths[:, None]
        terms = torch.where(valid, terms, terms.new_zeros(()))
        distances = torch.where(valid, distances, distances.new_zeros(()))
        loss = terms.sum() / lengths.sum().to(terms.dtype)
        masked_c = torch.where(valid, c, c.new_full((), -1.0))
    best = masked_c.detach().argmax(dim=1)
    best_distance = distances.detach().gather(1, best[:, None])[:, 0]
    return PoseLoss(loss, distances, best_distance)


def pose_distances(
    rotation: torch.Tensor,
    translation: torch.Tensor,
    model_points: torch.Tensor,
    target: torch.Tensor,
    symmetric: torch.Tensor,
    *,
    matching: str = "hypothesis_to_target",
) -> torch.Tensor:
    """``(B,)`` mean distance between the model points under one pose per element and the
    GT-posed ones: ADD, or the nearest-neighbour (ADD-S) pairing for symmetric objects in the
    ``matching`` direction — :func:`pose_loss`'s ``e_i`` for a single hypothesis, given as a
    rotation matrix (e.g. a rigid fit) rather than a quaternion. Differentiable in ``rotation``
    and ``translation``.

    Args:
        rotation: ``(B, 3, 3)``; translation: ``(B, 3)`` metres (object → camera).
        model_points: ``(B, P, 3)`` object frame; target: ``(B, P, 3)`` camera frame.
        symmetric: ``(B,)`` bool.
    """
    check_choice(matching, "matching", MATCHINGS)
    posed = (model_points @ rotation.transpose(1, 2) + translation[:, None])[:, None]
    distances = torch.linalg.vector_norm(posed - target[:, None], dim=-1).mean(-1)  # (B, 1)
    sym = symmetric.to(torch.bool)
    if bool(sym.any()):
        rows = sym.nonzero()[:, 0]
        sym_d = _symmetric_distances(posed[rows], target[rows], matching)
        distances = distances.index_put((rows,), sym_d)
    return distances[:, 0]


def coordinate_loss(
    coordinates: torch.Tensor,
    points: torch.Tensor,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    symmetric: torch.Tensor,
    *,
    lengths: torch.Tensor | None = None,
) -> torch.Tensor:
    """Dense object-coordinate loss: the mean L1 distance (metres) between each point's
    predicted object coordinate and its ground truth ``Rᵀ (p_i − t)``, over the valid points of
    the **non-symmetric** elements (a symmetric object's coordinates are ambiguous: its pose
    loss trains them through the fit). 0 when every element is symmetric.

    Args:
        coordinates: ``(B, N, 3)`` predicted, object frame; points: ``(B, N, 3)`` camera frame.
        rotation: ``(B, 3, 3)``; translation: ``(B, 3)``: the GT pose.
        symmetric: ``(B,)`` bool; lengths: ``(B,)`` valid points, optional.
    """
    B, N, _ = points.shape
    truth = (points - translation[:, None]) @ rotation  # Rᵀ (p − t), rows: (B, N, 3)
    error = (coordinates - truth).abs().sum(-1)  # (B, N)
    keep = ~symmetric.to(torch.bool)[:, None].expand(B, N)
    valid = valid_mask(lengths, B, N, points.device)
    return _kept_mean(error, keep if valid is None else keep & valid)


def _kept_mean(error: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """The mean of ``error`` (B, N) over the ``keep`` entries; 0 (with a graph) when none."""
    count = keep.sum()
    if int(count) == 0:
        return error.sum() * 0.0
    return torch.where(keep, error, error.new_zeros(())).sum() / count.to(error.dtype)


def vote_loss(
    votes: torch.Tensor, translation: torch.Tensor, *, lengths: torch.Tensor | None = None
) -> torch.Tensor:
    """Dense translation-vote loss: the mean L1 distance (metres) between each point's vote for
    the object's origin and the ground-truth translation, over the valid points of every element
    (symmetric ones included: a symmetry moves no origin).

    Args:
        votes: ``(B, N, 3)`` camera frame, metres; translation: ``(B, 3)`` the GT translation.
        lengths: ``(B,)`` valid points, optional.
    """
    B, N, _ = votes.shape
    error = (votes - translation[:, None]).abs().sum(-1)  # (B, N)
    valid = valid_mask(lengths, B, N, votes.device)
    return error.mean() if valid is None else _kept_mean(error, valid)


class FittedPoseLoss(NamedTuple):
    """:func:`fitted_pose_loss`'s parts.

    - loss: scalar, ``distances.mean() + coordinate_weight · dense``
    - distances: ``(B,)`` the fitted pose's ADD(-S) distance per element (metres)
    - dense: scalar, the dense coordinate loss (plus the vote loss when votes were given)
    """

    loss: torch.Tensor
    distances: torch.Tensor
    dense: torch.Tensor


def fitted_pose_loss(
    rotation: torch.Tensor,
    translation: torch.Tensor,
    coordinates: torch.Tensor,
    points: torch.Tensor,
    rotation_gt: torch.Tensor,
    translation_gt: torch.Tensor,
    model_points: torch.Tensor,
    target: torch.Tensor,
    symmetric: torch.Tensor,
    *,
    matching: str,
    coordinate_weight: float,
    votes: torch.Tensor | None = None,
    lengths: torch.Tensor | None = None,
) -> FittedPoseLoss:
    """The loss of a coordinate head (:class:`~prgcn_modules.nn.heads.CoordinateHead`): the
    fitted pose's ADD(-S) (:func:`pose_distances`) plus ``coordinate_weight`` × (the dense
    coordinate loss (:func:`coordinate_loss`) + the vote loss (:func:`vote_loss`) when
    ``votes`` are given). PR-GCN and the DenseFusion-style model with ``head="coordinates"``
    both train with it.

    Args:
        rotation, translation: ``(B, 3, 3)``, ``(B, 3)`` the fitted pose.
        coordinates: ``(B, N, 3)`` each point's predicted object-frame coordinates.
        points: ``(B, N, 3)`` the raw points (camera frame, metres).
        rotation_gt, translation_gt: ``(B, 3, 3)``, ``(B, 3)`` the ground-truth pose.
        model_points, target: ``(B, P, 3)`` the model points, and posed by the ground truth.
        symmetric: ``(B,)`` bool.
        matching: :data:`MATCHINGS` value (``FORM_MATCHING[pose_form]``).
        coordinate_weight: the weight of the dense terms.
        votes: ``(B, N, 3)`` per-point translation votes, or None for no vote loss.
        lengths: ``(B,)`` valid points, optional.
    """
    distances = pose_distances(
        rotation, translation, model_points, target, symmetric, matching=matching
    )
    dense = coordinate_loss(
        coordinates, points, rotation_gt, translation_gt, symmetric, lengths=lengths
    )
    if votes is not None:
        dense = dense + vote_loss(votes, translation_gt, lengths=lengths)
    return FittedPoseLoss(distances.mean() + coordinate_weight * dense, distances, dense)


def pose_loss(
    point_quaternions: torch.Tensor,
    point_translations: torch.Tensor,
    confidence: torch.Tensor,
    model_points: torch.Tensor,
    target: torch.Tensor,
    symmetric: torch.Tensor,
    *,
    w: float = 0.015,
    form: str = "densefusion",
    matching: str | None = None,
    lengths: torch.Tensor | None = None,
) -> PoseLoss:
    """The confidence-weighted per-point pose loss (DenseFusion; PR-GCN eqs. 5-6).

    ``L_pose = mean_i (e_i · c_i − w · log c_i)`` with ``e_i`` the mean distance between the
    model points posed by hypothesis ``i`` and the GT-posed ones (nearest-neighbour pairing for
    symmetric objects; direction set by ``form``/``matching``, see the module docstring).

    Args:
        point_quaternions: ``(B, N, 4)`` ``(w, x, y, z)`` rotation per hypothesis (normalised
            here; object → camera).
        point_translations: ``(B, N, 3)`` **absolute** camera-frame translations, metres (the
            head adds each point's anchor before this loss).
        confidence: ``(B, N)`` in ``(0, 1]`` (sigmoid output); clamped below at the dtype's
            smallest normal number so ``log`` stays finite.
        model_points: ``(B, P, 3)`` object-frame model points, metres.
        target: ``(B, P, 3)`` ``R · model_points + t`` with the GT pose, camera frame.
        symmetric: ``(B,)`` bool, True for symmetric objects.
        w: weight of the confidence regulariser (DenseFusion: 0.015).
        form: ``"densefusion"`` (released code) or ``"paper"`` (printed equation).
        matching: override the symmetric pairing, ``"hypothesis_to_target"`` or
            ``"target_to_hypothesis"``; ``None`` = the form's.
        lengths: ``(B,)`` valid hypotheses per element (>= 1) when ``N`` is padded; padded
            hypotheses are left out of the mean.

    Returns:
        :class:`PoseLoss` ``(loss (), distances (B, N), best_distance (B,))``.
    """
    check_choice(form, "form", POSE_FORMS)
    if matching is None:
        matching = FORM_MATCHING[form]
    check_choice(matching, "matching", MATCHINGS)
    q, t, c, model, tgt, sym, lengths = _check_pose_inputs(
        point_quaternions,
        point_translations,
        confidence,
        model_points,
        target,
        symmetric,
        lengths,
    )
    posed = _posed_model_points(q, t, model)  # (B, N, P, 3)
    distances = torch.linalg.vector_norm(posed - tgt[:, None], dim=-1).mean(-1)  # (B, N)
    if bool(sym.any()):
        rows = sym.nonzero()[:, 0]
        sym_d = _symmetric_distances(posed[rows], tgt[rows], matching)
        distances = distances.index_put((rows,), sym_d)
    return _combine(distances, c, float(w), lengths)


def pose_loss_naive(
    point_quaternions: torch.Tensor,
    point_translations: torch.Tensor,
    confidence: torch.Tensor,
    model_points: torch.Tensor,
    target: torch.Tensor,
    symmetric: torch.Tensor,
    *,
    w: float = 0.015,
    form: str = "densefusion",
    matching: str | None = None,
    lengths: torch.Tensor | None = None,
) -> PoseLoss:
    """Slow oracle of :func:`pose_loss`: explicit loops over elements and hypotheses, the
    rotation built from the Hamilton product, full distance matrices for the pairing."""
    if matching is None:
        matching = FORM_MATCHING[form]
    B, N, _ = point_quaternions.shape
    dists = torch.zeros(B, N, dtype=point_quaternions.dtype)
    for b in range(B):
        for i in range(N):
            qw, qx, qy, qz = (point_quaternions[b, i] / point_quaternions[b, i].norm()).tolist()
            R = torch.tensor(
                [
                    [1 - 2 * (qy**2 + qz**2), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                    [2 * (qx * qy + qw * qz), 1 - 2 * (qx**2 + qz**2), 2 * (qy * qz - qw * qx)],
                    [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx**2 + qy**2)],
                ],
                dtype=point_quaternions.dtype,
            )
            posed = model_points[b] @ R.T + point_translations[b, i]  # (P, 3)
            if bool(symmetric[b]):
                pair = torch.cdist(posed, target[b])  # (P_posed, P_target)
                if matching == "hypothesis_to_target":
                    dists[b, i] = pair.min(dim=1).values.mean()
                else:
                    dists[b, i] = pair.min(dim=0).values.mean()
            else:
                dists[b, i] = (posed - target[b]).norm(dim=-1).mean()
    count = torch.full((B,), N) if lengths is None else lengths
    total, num = 0.0, 0
    for b in range(B):
        for i in range(int(count[b])):
            c = float(confidence[b, i])
            total += float(dists[b, i]) * c - w * float(torch.log(torch.tensor(c)))
            num += 1
    best = torch.stack([dists[b, int(confidence[b, : int(count[b])].argmax())] for b in range(B)])
    for b in range(B):
        dists[b, int(count[b]) :] = 0
    return PoseLoss(torch.tensor(total / num, dtype=point_quaternions.dtype), dists, best)
