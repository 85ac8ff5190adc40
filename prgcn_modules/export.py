"""Deployment beyond eager PyTorch: ``torch.export`` programs (``.pt2``) and ONNX files.

:func:`export_program` records a module's eval-mode forward as a
:class:`torch.export.ExportedProgram`; :func:`export_onnx` converts one to ONNX
(``torch.onnx.export(..., dynamo=True)``); :func:`save_export` writes either file atomically
and returns its :class:`ExportSignature`; :func:`load_export` runs a written file again
(``torch.export.load`` or an ``onnxruntime`` session) on named inputs. Exporting a trained
run (``prgcn export RUN --format pt2|onnx``) is :func:`prgcn_modules.engine.export.export_run`.

What is recorded:

- the forward of :class:`~prgcn_modules.nn.PRN`, :class:`~prgcn_modules.nn.MMFGCN` and
  :class:`~prgcn_modules.nn.PRGCN` (and any module whose forward takes tensors positionally
  and returns a tensor or a NamedTuple of them), in eval mode, on full clouds (no
  ``lengths``) and, for PR-GCN, without ``crop_sizes`` (every crop fills the ``H × W``
  tensor: the grouping by crop size is read from values and cannot be recorded);
- inputs by their names in the forward's signature (``rgb_crop, choose, points, obj_index``);
  outputs flattened to named tensors: a NamedTuple's fields, a nested NamedTuple's fields
  joined by ``_`` (``refined_fine``), a plain tensor as ``output``;
- the batch dimension ``B`` is dynamic (``dynamic_batch=True``, the default); every other
  dimension is static, as in the example inputs: ``N`` (the model's ``num_points``), the crop's
  ``H × W``, the channel widths. A different crop size needs another export (resize the crop);
- the dtype and device of the example inputs (float32 on the CPU by default).

The input checks that read values (finite points, index ranges; see
:mod:`prgcn_modules._validation`) step aside while the graph is recorded, so an exported
program trusts its inputs: finite points, ``choose`` inside the crop, ``obj_index`` in
``[0, num_objects)``. The metadata checks (shapes, dtypes) ran at export time and the
program's own shape guards hold them at run time.

Convention: the outputs of the program equal eager ``model.eval()`` outputs on new inputs up to
float rounding (tested with ``atol=1e-5``, onnxruntime included); the same inputs give the
same selected hypothesis.
"""

from __future__ import annotations

import inspect
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import nn

from ._validation import check_choice, check_tensor
from .errors import InputError
from .io import atomic_open, atomic_write_bytes

__all__ = [
    "EXPORT_FORMATS",
    "TensorSpec",
    "ExportSignature",
    "ExportResult",
    "example_inputs",
    "input_names",
    "flatten_outputs",
    "export_program",
    "export_onnx",
    "save_export",
    "load_export",
]

#: File formats of :func:`save_export`: ``pt2`` (``torch.export.save``) and ``onnx``.
EXPORT_FORMATS = ("pt2", "onnx")
"""The file formats of :func:`save_export` and ``prgcn export --format``."""
ONNX_OPSET = 18  # the dynamo exporter's default in torch 2.13
SIGNATURE_FILE = "prgcn_signature.json"  # input and output names, stored inside a .pt2


class TensorSpec(NamedTuple):
    """One named input or output: ``shape`` holds ints and ``"B"`` for the dynamic batch."""

    name: str
    shape: tuple[int | str, ...]
    dtype: str

    def format(self) -> str:
        dims = ", ".join(str(d) for d in self.shape)
        return f"{self.name}: {self.dtype}[{dims}]"


class ExportSignature(NamedTuple):
    """The named inputs and outputs of an exported model, in call order."""

    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]

    def format(self) -> str:
        """Two blocks, ``inputs:`` and ``outputs:``, one ``name: dtype[dims]`` line each."""
        lines = ["inputs:"] + [f"  {spec.format()}" for spec in self.inputs]
        lines += ["outputs:"] + [f"  {spec.format()}" for spec in self.outputs]
        return "\n".join(lines)


class ExportResult(NamedTuple):
    """What :func:`save_export` wrote: the file, its format, signature and the seconds the
    export took (recording, plus the ONNX conversion for ``onnx``)."""

    path: Path
    format: str
    signature: ExportSignature
    seconds: float


# -- inputs and outputs ---------------------------------------------------------------------------


def input_names(model: nn.Module) -> tuple[str, ...]:
    """The positional tensor inputs of ``model.forward``: its parameters without defaults
    (``PRGCN``: ``rgb_crop, choose, points, obj_index``), plus ``refined`` for an
    :class:`~prgcn_modules.nn.MMFGCN` built with ``use_refined=True``."""
    signature = inspect.signature(model.forward)
    names = [
        p.name
        for p in signature.parameters.values()
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty
    ]
    if getattr(model, "use_refined", False) and "refined" in signature.parameters:
        names.append("refined")
    return tuple(names)


def example_inputs(
    model: nn.Module,
    batch: int = 2,
    *,
    seed: int = 0,
    crop_size: tuple[int, int] = (64, 64),
    dtype: torch.dtype = torch.float32,
) -> dict[str, torch.Tensor]:
    """Random inputs in the shapes :class:`~prgcn_modules.nn.PRN`,
    :class:`~prgcn_modules.nn.MMFGCN` or :class:`~prgcn_modules.nn.PRGCN` take, by name.

    Points are an object-sized cloud (5 cm spread) 0.7 m in front of the camera; ``choose``
    indexes the ``crop_size`` crop; ``obj_index`` cycles through the classes. Seeded: the same
    ``seed`` gives the same tensors.

    Raises:
        InputError: ``model`` is none of the three (pass your own inputs to the exporters).
    """
    from .nn import MMFGCN, PRGCN, PRN

    gen = torch.Generator().manual_seed(seed)

    def cloud(count: int) -> torch.Tensor:
        spread = torch.randn(batch, count, 3, generator=gen, dtype=dtype) * 0.05
        return spread + torch.tensor([0.0, 0.0, 0.7], dtype=dtype)

    if isinstance(model, PRGCN):
        height, width = (int(s) for s in crop_size)
        n = model.num_points
        return {
            "rgb_crop": torch.rand(batch, 3, height, width, generator=gen, dtype=dtype),
            "choose": torch.randint(0, height * width, (batch, n), generator=gen),
            "points": cloud(n),
            "obj_index": torch.arange(batch) % model.num_objects,
        }
    if isinstance(model, PRN):
        return {"points": cloud(model.num_points)}
    if isinstance(model, MMFGCN):
        n = max(64, model.k + 1)
        inputs = {
            "points": cloud(n),
            "rgb_features": torch.randn(batch, n, model.rgb_channels, generator=gen, dtype=dtype),
        }
        if model.use_refined:
            inputs["refined"] = cloud(max(2 * n, model.num_refined_samples))
        return inputs
    raise InputError(
        f"example_inputs knows PRN, MMFGCN and PRGCN; got {type(model).__name__} "
        "(pass inputs=... to the exporter)"
    )


def flatten_outputs(output: Any, prefix: str = "") -> dict[str, torch.Tensor]:
    """Named tensors of a module output: a tensor is ``output``; a NamedTuple's fields by
    name, nested ones joined with ``_`` (``refined_fine``); ``None`` fields are left out."""
    if isinstance(output, torch.Tensor):
        return {prefix or "output": output}
    if isinstance(output, tuple) and hasattr(output, "_fields"):
        flat: dict[str, torch.Tensor] = {}
        for field, value in zip(output._fields, output, strict=True):
            if value is not None:
                flat.update(flatten_outputs(value, f"{prefix}_{field}" if prefix else field))
        return flat
    raise InputError(
        f"an exported module must return a tensor or a NamedTuple of tensors; got "
        f"{type(output).__name__}{' at ' + prefix if prefix else ''}"
    )


class _Flat(nn.Module):
    """``model`` called with positional tensors, returning its outputs as a flat tuple."""

    def __init__(self, model: nn.Module, names: Sequence[str]) -> None:
        super().__init__()
        self.model = model
        self.names = tuple(names)

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(flatten_outputs(self.model(*inputs)).values())


def _check_inputs(model: nn.Module, inputs) -> dict[str, torch.Tensor]:
    if inputs is None:
        return example_inputs(model)
    if not isinstance(inputs, Mapping):
        inputs = tuple(inputs)
        names = input_names(model)
        variadic = any(
            p.kind == p.VAR_POSITIONAL for p in inspect.signature(model.forward).parameters.values()
        )
        if variadic and not names:
            names = tuple(f"input_{i}" for i in range(len(inputs)))
        if len(inputs) != len(names):
            raise InputError(
                f"inputs must hold {len(names)} tensor(s) ({', '.join(names)}) for "
                f"{type(model).__name__}; got {len(inputs)}"
            )
        inputs = dict(zip(names, inputs, strict=True))
    for name, value in inputs.items():
        check_tensor(value, name)
    return dict(inputs)


class _EvalMode:
    """``model.eval()`` inside, the previous training flags of every submodule restored after."""

    def __init__(self, model: nn.Module) -> None:
        self.model = model

    def __enter__(self) -> nn.Module:
        self.modes = [(m, m.training) for m in self.model.modules()]
        return self.model.eval()

    def __exit__(self, *exc) -> None:
        for module, training in self.modes:
            module.training = training


# -- export ---------------------------------------------------------------------------------------


def export_program(
    model: nn.Module,
    inputs: Mapping[str, torch.Tensor] | Sequence[torch.Tensor] | None = None,
    *,
    dynamic_batch: bool = True,
) -> torch.export.ExportedProgram:
    """``torch.export.export`` of ``model``'s eval-mode forward, with flat named outputs.

    Args:
        model: the module (its training flag is restored afterwards).
        inputs: example inputs by name (or positional, in :func:`input_names` order);
            default :func:`example_inputs`. Their shapes fix every static dimension.
        dynamic_batch: record dimension 0 of every input as one dynamic size ``B >= 1``.

    Returns:
        The program; ``program.module()(*tensors)`` returns the tuple of
        :func:`flatten_outputs` values, in that order.
    """
    inputs = _check_inputs(model, inputs)
    dynamic = None
    if dynamic_batch:
        batch = torch.export.Dim("B", min=1, max=4096)
        dynamic = (tuple({0: batch} for _ in inputs),)  # one entry: _Flat's *inputs
    with _EvalMode(model), torch.no_grad():
        return torch.export.export(
            _Flat(model, tuple(inputs)), tuple(inputs.values()), dynamic_shapes=dynamic
        )


def _output_names(model: nn.Module, inputs: Mapping[str, torch.Tensor]) -> tuple[str, ...]:
    with _EvalMode(model), torch.no_grad():
        return tuple(flatten_outputs(model(*inputs.values())))


def _require(*modules: str) -> None:
    import importlib.util

    missing = [name for name in modules if importlib.util.find_spec(name) is None]
    if missing:
        raise InputError(
            f"ONNX export needs the packages {', '.join(modules)}; missing {', '.join(missing)}: "
            "pip install 'prgcn-modules[export]'"
        )


def export_onnx(
    model: nn.Module,
    inputs: Mapping[str, torch.Tensor] | Sequence[torch.Tensor] | None = None,
    *,
    dynamic_batch: bool = True,
    program: torch.export.ExportedProgram | None = None,
):
    """``torch.onnx.export(..., dynamo=True)`` of :func:`export_program`'s program: a
    :class:`torch.onnx.ONNXProgram` with the inputs and outputs named as there (opset 18).

    ``program``: an :func:`export_program` of the same model and inputs to convert, instead
    of recording it again (recording is most of the time of an export).
    """
    _require("onnx", "onnxscript")
    inputs = _check_inputs(model, inputs)
    if program is None:
        program = export_program(model, inputs, dynamic_batch=dynamic_batch)
    return torch.onnx.export(
        program,
        tuple(inputs.values()),
        input_names=list(inputs),
        output_names=list(_output_names(model, inputs)),
        dynamo=True,
        opset_version=ONNX_OPSET,
        optimize=True,
        verbose=False,
    )


def _signature(
    inputs: Mapping[str, torch.Tensor], outputs: Mapping[str, torch.Tensor], dynamic_batch: bool
) -> ExportSignature:
    def spec(name: str, tensor: torch.Tensor) -> TensorSpec:
        shape: list[int | str] = [int(s) for s in tensor.shape]
        if dynamic_batch and shape:
            shape[0] = "B"
        return TensorSpec(name, tuple(shape), str(tensor.dtype).removeprefix("torch."))

    return ExportSignature(
        tuple(spec(n, t) for n, t in inputs.items()),
        tuple(spec(n, t) for n, t in outputs.items()),
    )


def _format_of(path: Path, format: str | None) -> str:
    if format is None:
        suffix = path.suffix.lstrip(".").lower()
        if suffix not in EXPORT_FORMATS:
            raise InputError(
                f"cannot tell the export format of {path}: give format= (one of "
                f"{list(EXPORT_FORMATS)}) or a .pt2 / .onnx file name"
            )
        return suffix
    return check_choice(format, "format", EXPORT_FORMATS)


def save_export(
    model: nn.Module,
    path: str | os.PathLike[str],
    *,
    format: str | None = None,
    inputs: Mapping[str, torch.Tensor] | Sequence[torch.Tensor] | None = None,
    dynamic_batch: bool = True,
    program: torch.export.ExportedProgram | None = None,
) -> ExportResult:
    """Export ``model`` and write it to ``path`` atomically (a reader never sees half a file).

    Args:
        path: the file; its folder is created. ``format`` defaults to its suffix.
        format: ``"pt2"`` (``torch.export.save``) or ``"onnx"`` (weights inside the file).
        inputs, dynamic_batch: as in :func:`export_program`.
        program: an :func:`export_program` of the same model, inputs and ``dynamic_batch`` to
            write instead of recording again (one recording for both formats).

    Returns:
        :class:`ExportResult` ``(path, format, signature, seconds)``.
    """
    path = Path(path)
    format = _format_of(path, format)
    inputs = _check_inputs(model, inputs)
    with _EvalMode(model), torch.no_grad():
        outputs = flatten_outputs(model(*inputs.values()))
    signature = _signature(inputs, outputs, dynamic_batch)
    path.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    if format == "pt2":
        if program is None:
            program = export_program(model, inputs, dynamic_batch=dynamic_batch)
        seconds = time.perf_counter() - start
        names = {"inputs": list(inputs), "outputs": list(outputs)}
        with atomic_open(path, "wb") as handle:
            torch.export.save(program, handle, extra_files={SIGNATURE_FILE: json.dumps(names)})
    else:
        onnx_program = export_onnx(
            model, inputs, dynamic_batch=dynamic_batch, program=program
        )
        seconds = time.perf_counter() - start
        atomic_write_bytes(path, onnx_program.model_proto.SerializeToString())
    return ExportResult(path, format, signature, seconds)


def load_export(path: str | os.PathLike[str]) -> Callable[..., dict[str, torch.Tensor]]:
    """A callable that runs a written export: ``run(**inputs) -> {output name: tensor}``.

    ``.pt2`` runs through ``torch.export.load(path).module()``; ``.onnx`` through an
    ``onnxruntime.InferenceSession`` on the CPU (inputs converted to numpy, outputs back to
    tensors). Input names are those of the signature; every one is required.
    """
    path = Path(path)
    format = _format_of(path, None)
    if not path.is_file():
        raise InputError(f"no exported model at {path}")
    if format == "pt2":
        extra = {SIGNATURE_FILE: ""}
        program = torch.export.load(path, extra_files=extra)
        if not extra[SIGNATURE_FILE]:
            raise InputError(f"{path} was not written by save_export (no {SIGNATURE_FILE})")
        names = json.loads(extra[SIGNATURE_FILE])
        module = program.module()

        def run_pt2(**inputs: torch.Tensor) -> dict[str, torch.Tensor]:
            _check_names(inputs, names["inputs"], path)
            with torch.no_grad():
                values = module(*(inputs[n] for n in names["inputs"]))
            return dict(zip(names["outputs"], values, strict=True))

        return run_pt2
    _require("onnxruntime")
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    onnx_inputs = [i.name for i in session.get_inputs()]
    onnx_outputs = [o.name for o in session.get_outputs()]

    def run_onnx(**inputs: torch.Tensor) -> dict[str, torch.Tensor]:
        _check_names(inputs, onnx_inputs, path)
        feed = {n: inputs[n].detach().cpu().contiguous().numpy() for n in onnx_inputs}
        values = session.run(onnx_outputs, feed)
        return {n: torch.from_numpy(v) for n, v in zip(onnx_outputs, values, strict=True)}

    return run_onnx


def _check_names(inputs: Mapping[str, torch.Tensor], names: Sequence[str], path: Path) -> None:
    if set(inputs) != set(names):
        raise InputError(
            f"the model in {path} takes the inputs {list(names)}; got {sorted(inputs)}"
        )
    for name in names:
        check_tensor(inputs[name], name)
