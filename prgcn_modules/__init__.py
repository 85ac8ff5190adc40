"""prgcn_modules: PR-GCN (Zhou et al., ICCV 2021) for RGB-D 6D object pose estimation.

PRN (point refinement) and MMF-GCN (multi-modal fusion over kNN graphs) as drop-in PyTorch
modules, the full PR-GCN model assembled from the same parts, pose metrics this field trusts,
BOP data tools, and adapters into DenseFusion-style and PVN3D-style pipelines.

Conventions (docs/conventions.md): metres, radians; points-last tensors ``(B, N, 3)``;
``p_cam = R @ p_obj + t``; quaternions ``(w, x, y, z)``.
"""

from __future__ import annotations

from . import errors
from ._lazy import lazy_exports
from .errors import PrgcnError

__version__ = "0.1.0"
"""The library's version (PEP 440)."""

# The torch-backed names are imported on first use (``from prgcn_modules import PRN``), so the
# ``prgcn`` command line and spawned data workers start without importing torch.
_EXPORTS = {
    "AdversarialLosses": "losses",
    "MultiResChamferLoss": "losses",
    "PoseLoss": "losses",
    "PRNLoss": "losses",
    "adversarial_losses": "losses",
    "multires_chamfer_loss": "losses",
    "pose_loss": "losses",
    "prn_loss": "losses",
    "DGCNN": "nn",
    "MMFGCN": "nn",
    "PRGCN": "nn",
    "PRN": "nn",
    "EdgeConv": "nn",
    "PointDiscriminator": "nn",
    "PoseHead": "nn",
    "PoseHeadOutput": "nn",
    "CoordinateHead": "nn",
    "CoordinateHeadOutput": "nn",
    "PRGCNConfig": "nn",
    "PRGCNLoss": "nn",
    "PRGCNOutput": "nn",
    "PRNConfig": "nn",
    "PRNOutput": "nn",
    "ResNet18Backbone": "nn",
    "TextureEncoder": "nn",
    "TextureEncoderConfig": "nn",
    "bilinear_sample_at": "nn",
    "load_resnet18_state_dict": "nn",
    "select_best": "nn",
    "hookimpl": "hookspecs",
    "register_module": "plugins",
    "create_module": "plugins",
    "list_modules": "plugins",
}

__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)

__all__ = ["__version__", "errors", "PrgcnError"]
__all__ += [
    "EdgeConv",
    "PRN",
    "PRNConfig",
    "PRNOutput",
    "PointDiscriminator",
    "TextureEncoder",
    "TextureEncoderConfig",
    "ResNet18Backbone",
    "bilinear_sample_at",
    "load_resnet18_state_dict",
    "MMFGCN",
    "DGCNN",
    "PoseHead",
    "PoseHeadOutput",
    "CoordinateHead",
    "CoordinateHeadOutput",
    "select_best",
    "PRGCN",
    "PRGCNConfig",
    "PRGCNOutput",
    "PRGCNLoss",
    "multires_chamfer_loss",
    "adversarial_losses",
    "prn_loss",
    "pose_loss",
    "MultiResChamferLoss",
    "AdversarialLosses",
    "PRNLoss",
    "PoseLoss",
]
__all__ += ["hookimpl", "register_module", "create_module", "list_modules"]
