"""assert_module_contract passes a module that keeps the contract and fails, naming the
check, each deliberately broken one."""

from __future__ import annotations

from typing import NamedTuple

import pytest
import torch
from torch import nn

from prgcn_modules.testing import CONTRACT_CHECKS, ContractReport, assert_module_contract


class Pair(NamedTuple):
    scaled: torch.Tensor
    summed: torch.Tensor


class Good(nn.Module):
    """Per point linear map (B, N, 3) -> (B, N, 4) and a per-sample sum."""

    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(3, 4)

    def forward(self, points):
        scaled = self.lin(points)
        return Pair(scaled, scaled.sum(dim=(1, 2)))


class DeadParameter(Good):
    def __init__(self):
        super().__init__()
        self.unused = nn.Parameter(torch.ones(2))


class BatchMates(Good):
    def forward(self, points):
        out = super().forward(points)
        return Pair(out.scaled - out.scaled.mean(dim=0, keepdim=True), out.summed)


class PlainTuple(Good):
    def forward(self, points):
        return tuple(super().forward(points))


class NotRestored(Good):
    """A random offset kept outside the state_dict: a rebuilt module computes other outputs."""

    def __init__(self):
        super().__init__()
        self.register_buffer("offset", torch.randn(4), persistent=False)

    def forward(self, points):
        out = super().forward(points)
        return Pair(out.scaled + self.offset, out.summed)


class AlwaysFloat32(Good):
    def forward(self, points):
        return super().forward(points).scaled.float()


class ValueBranch(Good):
    """Branches in Python on a value: export cannot record it."""

    def forward(self, points):
        out = super().forward(points)
        if float(points.sum()) > 0:
            return Pair(out.scaled * 2, out.summed)
        return out


class NotFinite(Good):
    def forward(self, points):
        out = super().forward(points)
        return Pair(out.scaled / 0.0, out.summed)


def inputs(seed):
    return (torch.randn(2, 5, 3, generator=torch.Generator().manual_seed(seed)),)


def test_a_module_that_keeps_the_contract_passes_every_check():
    report = assert_module_contract(Good, inputs)
    assert report == ContractReport("Good", ("scaled", "summed"), CONTRACT_CHECKS)


def test_a_fixed_input_tuple_works_and_checks_can_be_chosen():
    report = assert_module_contract(Good, inputs(0), checks=("forward", "export"))
    assert report.checks == ("forward", "export")
    report = assert_module_contract(Good, inputs, batch_independent=False, export=False)
    assert report.checks == ("forward", "gradients", "state_dict", "float64")


@pytest.mark.parametrize(
    ("factory", "check", "message"),
    [
        (DeadParameter, "gradients", r"parameters without a gradient: \['unused'\]"),
        (BatchMates, "batch_independence", "depends on a batch-mate"),
        (PlainTuple, "forward", "plain tuple; return a tensor or a typing.NamedTuple"),
        (NotRestored, "state_dict", "a rebuilt module: output 'scaled' differs"),
        (AlwaysFloat32, "float64", r"outputs of dtype \{'output': 'torch.float32'\}"),
        (ValueBranch, "export", "torch.export failed"),
        (NotFinite, "forward", r"non-finite values in outputs \['scaled'\]"),
    ],
    ids=lambda value: value.__name__ if isinstance(value, type) else None,
)
def test_a_broken_module_fails_the_check_it_breaks(factory, check, message):
    with pytest.raises(AssertionError, match=message) as info:
        assert_module_contract(factory, inputs)
    assert str(info.value).startswith(f"contract {check!r} of {factory.__name__}: ")


def test_an_export_that_freezes_an_input_fails_on_the_second_input():
    class Frozen(Good):
        """Reads its input through Python numbers: the recorded graph keeps the first ones."""

        def forward(self, points):
            out = super().forward(points)
            if torch.compiler.is_compiling():  # what a graph sees: the example's values
                return Pair(out.scaled * 0 + FIRST.mean(), out.summed)
            return Pair(out.scaled * 0 + points.mean(), out.summed)

    FIRST = inputs(0)[0]
    with pytest.raises(AssertionError, match="contract 'export' of Frozen: .*second input"):
        assert_module_contract(Frozen, inputs, checks=("forward", "export"))


def test_a_loss_without_parameters_and_a_factory_without_a_module_are_refused():
    with pytest.raises(AssertionError, match="the loss does not depend on any parameter"):
        assert_module_contract(Good, inputs, loss=lambda m, out, x: x[0].sum())
    with pytest.raises(AssertionError, match="factory must return a torch.nn.Module; got int"):
        assert_module_contract(lambda: 3, inputs)
    with pytest.raises(ValueError, match="checks must be among"):
        assert_module_contract(Good, inputs, checks=("forward", "speed"))


def test_batch_independence_needs_a_batch_of_two():
    with pytest.raises(AssertionError, match="a batch of at least 2"):
        assert_module_contract(lambda: Good(), (torch.randn(1, 5, 3),))
