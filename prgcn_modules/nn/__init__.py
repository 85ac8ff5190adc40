"""prgcn_modules.nn: the PR-GCN modules.

- :class:`EdgeConv` — DGCNN edge convolution (fast form; ``edge_conv_naive`` is its twin)
- :class:`PRN`, :class:`PRNOutput`, :class:`PointDiscriminator` — point refinement
- :class:`TextureEncoder` (:class:`TextureEncoderConfig`) — PSPNet-ResNet18 per-pixel RGB
  embeddings on :class:`ResNet18Backbone`; :func:`bilinear_sample_at` samples a low-resolution
  map at chosen pixels; :func:`load_resnet18_state_dict` loads a torchvision-layout ResNet-18
  checkpoint
- :class:`MMFGCN` — multi-modal fusion GCN; :class:`DGCNN` — the concatenation baseline
- :class:`PoseHead`, :func:`select_best` — per-point pose hypotheses and eq. 1
- :class:`PRGCN` — the full model (:class:`PRGCNConfig`, :class:`PRGCNOutput`,
  :class:`PRGCNLoss`)
"""

from .dgcnn import DGCNN
from .edgeconv import EdgeConv, edge_conv_naive
from .heads import (
    BestPose,
    CoordinateHead,
    CoordinateHeadOutput,
    PoseHead,
    PoseHeadOutput,
    select_best,
)
from .mmfgcn import MMFGCN
from .prgcn import PRGCN, PRGCNConfig, PRGCNLoss, PRGCNOutput
from .prn import PRN, PointDiscriminator, PRNConfig, PRNOutput
from .resnet import ResNet18Backbone, ResNet18LoadReport, load_resnet18_state_dict
from .texture import TextureEncoder, TextureEncoderConfig, bilinear_sample_at

__all__ = [
    "EdgeConv",
    "edge_conv_naive",
    "PRN",
    "PRNConfig",
    "PRNOutput",
    "PointDiscriminator",
    "TextureEncoder",
    "TextureEncoderConfig",
    "bilinear_sample_at",
    "ResNet18Backbone",
    "ResNet18LoadReport",
    "load_resnet18_state_dict",
    "MMFGCN",
    "DGCNN",
    "PoseHead",
    "PoseHeadOutput",
    "CoordinateHead",
    "CoordinateHeadOutput",
    "BestPose",
    "select_best",
    "PRGCN",
    "PRGCNConfig",
    "PRGCNOutput",
    "PRGCNLoss",
]
