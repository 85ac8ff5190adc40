"""The contract every public module keeps, tested once for all of them (timm-style), through
the helper plugin authors use: :func:`prgcn_modules.testing.assert_module_contract`.

For each module: forward; backward with every parameter receiving a gradient; ``state_dict``
round trip; it follows its inputs' dtype (float64); a sample's output does not depend on its
batch-mates; eval-mode ``torch.export`` matches eager on a second input of the same shape.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable

import pytest
import torch

from prgcn_modules import nn as pnn
from prgcn_modules.testing import CONTRACT_CHECKS, assert_module_contract


@dataclasses.dataclass
class Case:
    name: str
    build: Callable[[], torch.nn.Module]
    inputs: Callable[[int], tuple]  # seed -> inputs (floating ones float32)
    call: Callable[..., object]  # (module, *inputs) -> the module's output
    loss: Callable[..., torch.Tensor] | None = None  # (module, output, inputs) -> scalar


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _cloud(seed, batch, count, scale=0.05):
    return torch.randn(batch, count, 3, generator=_gen(seed)) * scale + torch.tensor([0, 0, 0.7])


def _prgcn_inputs(seed):
    g = _gen(seed)
    return (
        torch.rand(2, 3, 32, 32, generator=g),
        torch.randint(0, 32 * 32, (2, 40), generator=g),
        _cloud(seed, 2, 40),
        torch.tensor([0, 2]),
    )


def _prgcn_call(model, rgb, choose, points, obj_index):
    return model(rgb, choose, points, obj_index)


def _prgcn_loss(model, out, inputs):
    rgb, choose, points, obj_index = inputs
    model_points = torch.randn(2, 30, 3, generator=_gen(7), dtype=points.dtype) * 0.03
    batch = {
        "model_points": model_points,
        "target": model_points + points.mean(dim=1, keepdim=True).detach(),
        "symmetric": torch.tensor([False, True]),
        "gt_points": _cloud(8, 2, 64).to(points.dtype),
    }
    return model.loss(out, batch).total + model.discriminator_loss(out, batch)


SMALL_GCN = {"k": 4, "num_refined_samples": 10}
CASES = [
    Case(
        "EdgeConv",
        lambda: pnn.EdgeConv(5, 8, k=4),
        lambda s: (torch.randn(2, 12, 5, generator=_gen(s)), _cloud(s, 2, 12)),
        lambda m, f, p: m(f, points=p),
    ),
    Case(
        "MMFGCN",
        lambda: pnn.MMFGCN(
            8, geometry_channels=(8, 16), refined_channels=(8,), fc_channels=(16,), **SMALL_GCN
        ),
        lambda s: (
            _cloud(s, 2, 16),
            torch.randn(2, 16, 8, generator=_gen(s)),
            _cloud(s + 1, 2, 24),
        ),
        lambda m, p, f, r: m(p, f, r),
    ),
    Case(
        "DGCNN",
        lambda: pnn.DGCNN(8, channels=(8, 16), global_channels=16, fc_channels=(16,), **SMALL_GCN),
        lambda s: (
            _cloud(s, 2, 16),
            torch.randn(2, 16, 8, generator=_gen(s)),
            _cloud(s + 1, 2, 24),
        ),
        lambda m, p, f, r: m(p, f, r),
    ),
    Case(
        "PoseHead",
        lambda: pnn.PoseHead(8, 3, hidden_channels=(16, 16, 16)),
        lambda s: (
            torch.randn(2, 16, 8, generator=_gen(s)),
            _cloud(s, 2, 16),
            torch.tensor([0, 2]),
        ),
        lambda m, f, p, o: m(f, p, o),
        # both elements' classes are used, so the shared rows of every last layer get gradients
    ),
    Case(
        "CoordinateHead",
        lambda: pnn.CoordinateHead(8, 3, hidden_channels=(16, 16, 16)),
        lambda s: (
            torch.randn(2, 16, 8, generator=_gen(s)),
            _cloud(s, 2, 16),
            torch.tensor([0, 2]),
        ),
        lambda m, f, p, o: m(f, p, o),
    ),
    Case(
        "PRN",
        lambda: pnn.PRN(
            16,
            32,
            encoder_channels=(8, 8, 16, 16, 16, 32),
            latent_channels=32,
            fc_channels=32,
            code_channels=16,
            mid_hidden=(16,),
            fine_hidden=(16, 16),
        ),
        lambda s: (_cloud(s, 2, 16),),
        lambda m, p: m(p),
    ),
    Case(
        "PointDiscriminator",
        lambda: pnn.PointDiscriminator(point_channels=(8, 16), fc_channels=(8,)),
        lambda s: (_cloud(s, 2, 20),),
        lambda m, p: m(p),
    ),
    Case(
        "TextureEncoder",
        lambda: pnn.TextureEncoder(),
        lambda s: (torch.rand(2, 3, 32, 32, generator=_gen(s)),),
        lambda m, rgb: m(rgb),
    ),
    Case(
        "PRGCN",
        lambda: pnn.PRGCN(3, num_points=40, num_refined=128, num_refined_samples=32, k=8),
        _prgcn_inputs,
        _prgcn_call,
        _prgcn_loss,
    ),
]
IDS = [case.name for case in CASES]


def test_every_public_module_is_covered():
    assert {case.name for case in CASES} == {
        name
        for name in pnn.__all__
        if isinstance(getattr(pnn, name), type)
        and issubclass(getattr(pnn, name), torch.nn.Module)
        and name not in {"ResNet18Backbone"}  # the texture encoder's part, covered through it
    }


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_module_keeps_the_contract(case):
    """forward, every parameter's gradient, state_dict round trip, float64, batch
    independence and eval-mode torch.export equal to eager on a second input."""
    report = assert_module_contract(
        case.build, case.inputs, call=case.call, loss=case.loss, seed=0
    )
    assert report.checks == CONTRACT_CHECKS
    assert report.module == case.name


@pytest.mark.parametrize("module_name", ["prgcn_modules", "prgcn_modules.nn"])
def test_every_exported_name_resolves(module_name):
    module = importlib.import_module(module_name)
    missing = [name for name in module.__all__ if not hasattr(module, name)]
    assert missing == []
    assert len(set(module.__all__)) == len(module.__all__)
    namespace: dict[str, object] = {}
    exec(f"from {module_name} import *", namespace)  # noqa: S102 - what a user's star import sees
    assert set(module.__all__) <= set(namespace)


def test_configs_backbone_and_sampler_are_exported_at_the_top():
    import prgcn_modules

    for name in ("PRNConfig", "TextureEncoderConfig", "ResNet18Backbone", "bilinear_sample_at"):
        assert name in prgcn_modules.__all__ and name in pnn.__all__
        assert getattr(prgcn_modules, name) is getattr(pnn, name)
