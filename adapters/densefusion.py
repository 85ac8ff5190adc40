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

from ._densefusion_adapter import (
    AdaptedDenseFusion,
    AdaptedOutput,
    HostSpec,
    RefinedCloudCode,
    attach,
    check_host,
)
from ._densefusion_host import (
    DenseFusionFeat,
    DenseFusionLoss,
    DenseFusionLossOutput,
    DenseFusionNet,
    DenseFusionOutput,
    DenseFusionRefiner,
    RefinerOutput,
    gather_embedding,
    host_geometry,
    quaternion_multiply,
    strip_module_prefix,
)
from ._densefusion_model import (
    VARIANTS,
    DenseFusionPoseConfig,
    DenseFusionPoseLoss,
    DenseFusionPoseModel,
    DenseFusionPoseOutput,
)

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

