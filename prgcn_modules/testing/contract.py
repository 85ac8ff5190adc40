"""The contract every module of the library keeps, as one call plugin authors can reuse.

:func:`assert_module_contract` builds a module from a factory and checks, on tiny inputs:

1. **forward**: the output is a tensor or a public ``typing.NamedTuple`` of tensors (nested
   NamedTuples and ``None`` fields allowed), every value finite;
2. **gradients**: in training mode, one backward pass of a loss reaches *every* parameter with
   a non-zero gradient (a parameter that never gets one is dead weight, or a detached branch);
3. **state_dict round trip**: a second build with other random weights that loads the first
   one's ``state_dict`` computes the same outputs;
4. **float64**: after ``module.double()`` and on float64 inputs, every floating output is
   float64 (the module follows its inputs' dtype);
5. **batch independence** (eval mode): each sample's output is the one it gets alone, so a
   sample never depends on its batch-mates (BatchNorm batch statistics, a mean over the batch,
   a sort across samples all break it);
6. **export**: ``torch.export`` of the eval-mode forward
   (:func:`prgcn_modules.export.export_program`) equals eager on a *second* input, so nothing
   data-dependent was frozen into the graph.

Each failed check raises :class:`AssertionError` whose message names the check, the module and
what went wrong: ``contract 'gradients' of Broken: parameters without a gradient: ['w']``.

Example (a plugin's test)::

    from prgcn_modules.testing import assert_module_contract

    def test_my_module_keeps_the_contract():
        assert_module_contract(
            lambda: MyModule(8, k=4),
            lambda seed: (torch.randn(2, 16, 3, generator=torch.Generator().manual_seed(seed)),),
        )
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import torch
from torch import nn

__all__ = ["CONTRACT_CHECKS", "ContractReport", "assert_module_contract"]

#: The checks of :func:`assert_module_contract`, in the order they run.
CONTRACT_CHECKS = (
    "forward",
    "gradients",
    "state_dict",
    "float64",
    "batch_independence",
    "export",
)
"""The checks of :func:`assert_module_contract`, in the order they run."""

Inputs = tuple[Any, ...]


class ContractReport(NamedTuple):
    """What :func:`assert_module_contract` checked: the module's class name, the flattened
    output names (``refined_fine`` for a nested field) and the checks that ran, in order."""

    module: str
    outputs: tuple[str, ...]
    checks: tuple[str, ...]


def _fail(check: str, module: nn.Module, message: str) -> AssertionError:
    return AssertionError(f"contract {check!r} of {type(module).__name__}: {message}")


def _as_dtype(inputs: Inputs, dtype: torch.dtype) -> Inputs:
    return tuple(
        x.to(dtype) if isinstance(x, torch.Tensor) and x.is_floating_point() else x
        for x in inputs
    )


def _perturbed(inputs: Inputs, seed: int) -> Inputs:
    """A second input of the same shapes: each floating tensor plus 10 % of its spread in
    seeded noise; integer tensors (indices, classes) as they are."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for x in inputs:
        if isinstance(x, torch.Tensor) and x.is_floating_point():
            spread = x.detach().std() if x.numel() > 1 else x.detach().abs().mean()
            scale = float(spread) if float(spread) > 0 else 1.0
            noise = torch.randn(x.shape, generator=gen, dtype=x.dtype).to(x.device)
            x = x + 0.1 * scale * noise
        out.append(x)
    return tuple(out)


def _flatten(check: str, module: nn.Module, output: Any) -> dict[str, torch.Tensor]:
    from ..errors import InputError
    from ..export import flatten_outputs

    if isinstance(output, tuple) and not hasattr(output, "_fields"):
        raise _fail(
            check,
            module,
            f"the output is a plain {type(output).__name__}; return a tensor or a "
            "typing.NamedTuple (outputs unpack like tuples and read by name)",
        )
    try:
        flat = flatten_outputs(output)
    except InputError as error:
        raise _fail(check, module, str(error)) from None
    if not flat:
        raise _fail(check, module, "the output holds no tensor")
    return flat


def _compare(
    check: str,
    module: nn.Module,
    got: dict[str, torch.Tensor],
    want: dict[str, torch.Tensor],
    atol: float,
    rtol: float,
    what: str,
) -> None:
    if list(got) != list(want):
        raise _fail(check, module, f"{what}: outputs {list(got)} instead of {list(want)}")
    for name in want:
        try:
            torch.testing.assert_close(got[name], want[name], atol=atol, rtol=rtol)
        except AssertionError as error:
            raise _fail(check, module, f"{what}: output {name!r} differs: {error}") from None


def assert_module_contract(
    factory: Callable[[], nn.Module],
    inputs: Inputs | Callable[[int], Inputs],
    *,
    call: Callable[..., Any] | None = None,
    loss: Callable[[nn.Module, Any, Inputs], torch.Tensor] | None = None,
    second_inputs: Inputs | None = None,
    batch_independent: bool = True,
    export: bool = True,
    checks: Sequence[str] = CONTRACT_CHECKS,
    seed: int = 0,
    atol: float = 1e-5,
    rtol: float = 1e-4,
) -> ContractReport:
    """Check that the module ``factory()`` builds keeps the library's module contract.

    Args:
        factory: builds the module with no arguments (e.g. ``lambda: PRN(16, 32)``); it is
            called after ``torch.manual_seed(seed)``, and again with ``seed + 1`` for the
            state_dict round trip — the two builds must differ only in their weights.
        inputs: a tuple of forward inputs (tiny: a batch of 2, a few points), or a callable
            ``seed -> tuple`` that makes them; floating tensors in float32, batch first.
        call: ``call(module, *inputs)`` runs the forward (default ``module(*inputs)``): use it
            for keyword arguments (``lambda m, f, p: m(f, points=p)``).
        loss: ``loss(module, output, inputs) -> scalar`` for the gradient check (default: the
            sum of every floating output times fixed random weights). Give one when some
            parameters only learn through a loss of their own (a discriminator).
        second_inputs: the export check's second input (default ``inputs(seed + 1)`` for a
            callable, else the inputs with seeded noise on their floating tensors).
        batch_independent: run the batch-independence check (every input and output carries
            the batch in dimension 0); False for a module that pools across the batch on
            purpose.
        export: run the export check (False for a module that cannot be recorded).
        checks: the subset of :data:`CONTRACT_CHECKS` to run.
        seed: the seed of the builds and of the default loss weights.
        atol, rtol: tolerances of every comparison.

    Returns:
        :class:`ContractReport` of what was checked.

    Raises:
        AssertionError: a check failed (the message names the check and the module).
        ValueError: an unknown check name.
    """
    unknown = [name for name in checks if name not in CONTRACT_CHECKS]
    if unknown:
        raise ValueError(f"checks must be among {list(CONTRACT_CHECKS)}; got {unknown}")
    wanted = [
        name
        for name in CONTRACT_CHECKS
        if name in checks
        and (name != "batch_independence" or batch_independent)
        and (name != "export" or export)
    ]
    make = inputs if callable(inputs) else (lambda _seed: inputs)
    first = tuple(make(seed))
    run = call or (lambda module, *args: module(*args))

    def build(build_seed: int) -> nn.Module:
        torch.manual_seed(build_seed)
        module = factory()
        if not isinstance(module, nn.Module):
            raise AssertionError(
                f"contract 'forward': factory must return a torch.nn.Module; got "
                f"{type(module).__name__}"
            )
        return module

    module = build(seed)
    with torch.no_grad():
        outputs = _flatten("forward", module, run(module.eval(), *first))
    bad = [name for name, value in outputs.items() if not bool(torch.isfinite(value).all())]
    if bad:
        raise _fail("forward", module, f"non-finite values in outputs {bad}")
    done = ["forward"]

    if "gradients" in wanted:
        _check_gradients(build(seed), first, run, loss, seed)
        done.append("gradients")
    if "state_dict" in wanted:
        clone = build(seed + 1).eval()
        clone.load_state_dict(module.state_dict())
        with torch.no_grad():
            got = _flatten("state_dict", clone, run(clone, *first))
        _compare("state_dict", module, got, outputs, atol, rtol, "a rebuilt module")
        done.append("state_dict")
    if "float64" in wanted:
        double = build(seed).double().eval()
        with torch.no_grad():
            flat = _flatten("float64", double, run(double, *_as_dtype(first, torch.float64)))
        wrong = {n: str(v.dtype) for n, v in flat.items() if v.is_floating_point()}
        wrong = {n: d for n, d in wrong.items() if d != "torch.float64"}
        if wrong:
            raise _fail("float64", double, f"float64 inputs gave outputs of dtype {wrong}")
        done.append("float64")
    if "batch_independence" in wanted:
        _check_batch_independence(module, first, outputs, run, atol, rtol)
        done.append("batch_independence")
    if "export" in wanted:
        second = second_inputs
        if second is None:
            second = tuple(make(seed + 1)) if callable(inputs) else _perturbed(first, seed + 1)
        _check_export(module, first, tuple(second), run, atol, rtol)
        done.append("export")
    return ContractReport(type(module).__name__, tuple(outputs), tuple(done))


def _check_gradients(module, inputs, run, loss, seed) -> None:
    module.train()
    output = run(module, *inputs)
    if loss is not None:
        total = loss(module, output, inputs)
    else:
        flat = _flatten("gradients", module, output)
        gen = torch.Generator().manual_seed(seed + 3)
        total = sum(
            (value * torch.randn(value.shape, generator=gen, dtype=value.dtype)).sum()
            for value in flat.values()
            if value.is_floating_point() and value.requires_grad
        )
    if not isinstance(total, torch.Tensor) or not total.requires_grad:
        raise _fail("gradients", module, "the loss does not depend on any parameter")
    module.zero_grad(set_to_none=True)
    total.backward()
    missing = [
        name
        for name, p in module.named_parameters()
        if p.requires_grad and (p.grad is None or not bool(p.grad.abs().sum() > 0))
    ]
    if missing:
        raise _fail("gradients", module, f"parameters without a gradient: {missing}")
    module.zero_grad(set_to_none=True)


def _check_batch_independence(module, inputs, outputs, run, atol, rtol) -> None:
    tensors = [x for x in inputs if isinstance(x, torch.Tensor)]
    if not tensors or any(x.ndim == 0 for x in tensors):
        raise _fail(
            "batch_independence", module, "every input needs a batch dimension (dimension 0)"
        )
    batch = tensors[0].shape[0]
    if batch < 2:
        raise _fail("batch_independence", module, "give inputs with a batch of at least 2")
    module.eval()
    for b in range(batch):
        alone = tuple(
            x[b : b + 1] if isinstance(x, torch.Tensor) and x.ndim and x.shape[0] == batch else x
            for x in inputs
        )
        with torch.no_grad():
            got = _flatten("batch_independence", module, run(module, *alone))
        want = {name: value[b : b + 1] for name, value in outputs.items()}
        _compare(
            "batch_independence",
            module,
            got,
            want,
            atol,
            rtol,
            f"sample {b} alone and in its batch (its output depends on a batch-mate)",
        )


class _Called(nn.Module):
    """``run(module, *inputs)`` as a module's forward, so a custom ``call`` is exported too."""

    def __init__(self, module: nn.Module, run) -> None:
        super().__init__()
        self.module = module
        self.run = run

    def forward(self, *inputs):
        return self.run(self.module, *inputs)


def _check_export(module, first, second, run, atol, rtol) -> None:
    from ..export import export_program, flatten_outputs

    wrapped = _Called(module, run).eval()
    try:
        program = export_program(wrapped, first, dynamic_batch=False)
    except Exception as error:  # noqa: BLE001 - any export failure is the contract's failure
        message = f"torch.export failed: {type(error).__name__}: {error}"
        raise _fail("export", module, message) from None
    with torch.no_grad():
        want = flatten_outputs(run(module.eval(), *second))
        values = program.module()(*second)
    got = dict(zip(want, values, strict=True))
    _compare("export", module, got, want, atol, rtol, "the exported program on a second input")
