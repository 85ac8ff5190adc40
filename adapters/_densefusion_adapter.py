"""The DenseFusion adapter: the host's attribute contract (:func:`check_host`) and :func:`attach`,
which puts PRN and MMF-GCN into a host without editing it
(:mod:`prgcn_modules.adapters.densefusion`).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import nn

from prgcn_modules._validation import (
    check_positive_int,
)
from prgcn_modules.errors import (
    HostIncompatibleError,
    InputError,
)
from prgcn_modules.losses import (
    PRNLoss,
    adversarial_losses,
)
from prgcn_modules.losses import prn_loss as _prn_loss
from prgcn_modules.nn.heads import chosen_colours
from prgcn_modules.nn.mmfgcn import MMFGCN, PointMLP
from prgcn_modules.nn.prn import PRN, PointDiscriminator, PRNOutput

from ._densefusion_host import (
    HEAD_OUT,
    DenseFusionOutput,
    check_host_inputs,
    gather_embedding,
    host_geometry,
    run_heads,
    strip_module_prefix,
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
    for branch, out in HEAD_OUT.items():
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
            ``F`` (1408) and ``project`` is on, else None.
        point_colour: MMF-GCN's node features get each point's own pixel colour (centred,
            :func:`~prgcn_modules.nn.heads.chosen_colours`) beside the host's embedding.
        feature_channels: the width of :meth:`features` (1408, or MMF-GCN's ``d`` unprojected).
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
        point_colour: bool = False,
        project: bool = True,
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
        for name, flag in (("point_colour", point_colour), ("project", project)):
            if not isinstance(flag, bool):
                raise InputError(f"{name} must be true or false; got {flag!r}")
        if point_colour and mmfgcn is None:
            raise InputError(
                "point_colour gives MMF-GCN each point's colour: it needs mmfgcn=... (the host's "
                "own feat reads its 32-channel embedding only)"
            )
        if mmfgcn is not None:
            width = spec.emb_channels + (3 if point_colour else 0)
            if mmfgcn.rgb_channels != width:
                colour = " + 3 (point_colour: each point's colour)" if point_colour else ""
                raise InputError(
                    f"mmfgcn.rgb_channels must equal the host's embedding width "
                    f"{spec.emb_channels} (host.feat.e_conv1.in_channels){colour} = {width}; "
                    f"got {mmfgcn.rgb_channels}"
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
        self.point_colour = point_colour
        self.projection = (
            nn.Linear(mmfgcn.out_channels, spec.feature_channels)
            if project and mmfgcn is not None and mmfgcn.out_channels != spec.feature_channels
            else None
        )
        self.feature_channels = (
            mmfgcn.out_channels
            if mmfgcn is not None and self.projection is None
            else spec.feature_channels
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
        self,
        points: torch.Tensor,
        emb: torch.Tensor,
        refined: PRNOutput | None,
        colours: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``(B, F, N)`` per-point features for the host's heads (checked inputs;
        ``F`` = :attr:`feature_channels`). ``colours`` ``(B, N, 3)``: each point's centred
        colour (:func:`~prgcn_modules.nn.heads.chosen_colours`), needed with ``point_colour``."""
        if self.mmfgcn is not None:
            nodes = emb.transpose(1, 2)  # (B, N, C)
            if self.point_colour:
                if colours is None:
                    raise InputError(
                        "features needs colours=chosen_colours(img, choose, dtype) when the "
                        "adapter was built with point_colour=True"
                    )
                nodes = torch.cat([nodes, colours.to(nodes.dtype)], dim=-1)
            fused = self.mmfgcn(
                points, nodes, None if refined is None else refined.fine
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
        if self.feature_channels != self.spec.feature_channels:
            raise InputError(
                f"this adapter's features are MMF-GCN's {self.feature_channels} channels "
                f"(attach(project=False)); the host's heads read {self.spec.feature_channels}: "
                "call features() with a head of your own, or attach with project=True"
            )
        img, points, choose, obj, crop_sizes = check_host_inputs(
            self.host, img, points, choose, obj, crop_sizes
        )
        size = getattr(self.host, "texture_size", None)  # a user's host may lack it
        emb = gather_embedding(self.host.cnn, img, choose, crop_sizes, texture_size=size)
        emb = emb.to(points.dtype)
        refined = self.prn(points) if self.prn is not None else None
        colours = chosen_colours(img, choose, points.dtype) if self.point_colour else None
        features = self.features(points, emb, refined, colours)
        pred_r, pred_t, pred_c = run_heads(self.host, features, obj)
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
    point_colour: bool = False,
    project: bool = True,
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
        point_colour: MMF-GCN's node features also get each point's own pixel colour (then
            ``mmfgcn.rgb_channels`` = the embedding width + 3), as PR-GCN's ``point_colour``.
        project: map MMF-GCN's ``d`` channels to the host's 1408 (its heads' width) by a
            Linear layer; False keeps ``d`` for a head of your own (``features()``; the host's
            own heads are then refused).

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
        point_colour=point_colour,
        project=project,
    )
