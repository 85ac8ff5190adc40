"""prgcn_modules.export: PRN, MMF-GCN and PR-GCN recorded with torch.export and converted to
ONNX give eager's outputs on new inputs of other batch sizes (onnxruntime included); files are
written atomically with their signature; `prgcn export` on a trained model."""

from __future__ import annotations

import pytest
import torch

from prgcn_modules import export as ex
from prgcn_modules import nn as pnn
from prgcn_modules.errors import InputError

CROP = (16, 16)


def tiny_prgcn(texture=True):
    """The tiny PR-GCN; ``texture=False``: a one-layer stand-in texture encoder (the real
    one is exported in test_module_contracts and docs/export.md; it is most of the graph)."""
    torch.manual_seed(0)
    encoder = None if texture else torch.nn.Conv2d(3, 8, 3, padding=1)
    return pnn.PRGCN(
        3,
        num_points=16,
        num_refined=32,
        num_refined_samples=8,
        k=4,
        fused_channels=(16,),
        rgb_channels=8,
        texture_encoder=encoder,
    )


def tiny_prn():
    torch.manual_seed(0)
    return pnn.PRN(
        16,
        32,
        encoder_channels=(8, 8, 16, 16, 16, 32),
        latent_channels=32,
        fc_channels=32,
        code_channels=16,
        mid_hidden=(16,),
        fine_hidden=(16, 16),
    )


def tiny_mmfgcn():
    torch.manual_seed(0)
    return pnn.MMFGCN(
        8,
        geometry_channels=(8, 16),
        refined_channels=(8,),
        fc_channels=(16,),
        k=4,
        num_refined_samples=10,
    )


def eager(model, inputs):
    with torch.no_grad():
        return ex.flatten_outputs(model.eval()(*inputs.values()))


def assert_same(got, want):
    assert list(got) == list(want)
    for name in want:
        torch.testing.assert_close(got[name], want[name], atol=1e-5, rtol=1e-4, msg=name)


@pytest.fixture(scope="module")
def recorded():
    """``recorded(factory)``: ``(model, inputs, program)``, the eval-mode model's export on its
    default example inputs, recorded once per module (recording is most of an export's time)."""
    cache = {}

    def get(factory):
        if factory not in cache:
            model = factory().eval()
            inputs = ex.example_inputs(model)
            cache[factory] = (model, inputs, ex.export_program(model, inputs))
        return cache[factory]

    return get


@pytest.fixture(scope="module")
def prgcn_files(tmp_path_factory):
    model = tiny_prgcn(texture=False).train()
    folder = tmp_path_factory.mktemp("export")
    inputs = ex.example_inputs(model, crop_size=CROP)
    program = ex.export_program(model, inputs)
    assert model.training  # the training flag is restored
    pt2 = ex.save_export(model, folder / "model.pt2", inputs=inputs, program=program)
    onnx = ex.save_export(model, folder / "model.onnx", inputs=inputs, program=program)
    return model, pt2, onnx


@pytest.fixture(scope="module")
def prgcn_loaded(prgcn_files):
    """``prgcn_loaded(kind)``: the written file of that kind through :func:`load_export`, loaded
    once per module (reloading a ``.pt2`` takes about as long as recording a small model)."""
    _, pt2, onnx = prgcn_files
    runs = {}

    def get(kind):
        if kind not in runs:
            runs[kind] = ex.load_export((pt2 if kind == "pt2" else onnx).path)
        return runs[kind]

    return get


def test_signature_names_every_input_and_output_with_a_dynamic_batch(prgcn_files):
    _, pt2, onnx = prgcn_files
    assert pt2.signature == onnx.signature
    assert [spec.format() for spec in pt2.signature.inputs] == [
        "rgb_crop: float32[B, 3, 16, 16]",
        "choose: int64[B, 16]",
        "points: float32[B, 16, 3]",
        "obj_index: int64[B]",
    ]
    names = [spec.name for spec in pt2.signature.outputs]
    assert names == [
        "rotation",
        "translation",
        "point_quaternions",
        "point_translations",
        "confidence",
        "refined_fine",
        "refined_mid",
        "refined_coarse",
    ]
    assert pt2.signature.outputs[0].shape == ("B", 3, 3)
    text = pt2.signature.format()
    assert text.startswith("inputs:\n  rgb_crop: float32[B, 3, 16, 16]") and "\noutputs:\n" in text
    assert (pt2.format, onnx.format) == ("pt2", "onnx") and pt2.seconds > 0


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pt2", "onnx"])
@pytest.mark.parametrize("batch", [1, 3])
def test_prgcn_export_equals_eager_on_new_inputs(prgcn_files, prgcn_loaded, kind, batch):
    model, _, _ = prgcn_files
    run = prgcn_loaded(kind)
    new = ex.example_inputs(model, batch, seed=10 + batch, crop_size=CROP)
    got = run(**new)
    assert_same(got, eager(model, new))
    assert got["rotation"].shape == (batch, 3, 3)


@pytest.mark.slow
@pytest.mark.parametrize("factory", [tiny_prn, tiny_mmfgcn], ids=["PRN", "MMFGCN"])
def test_prn_and_mmfgcn_export_to_pt2_and_onnx(factory, recorded, tmp_path):
    model, inputs, program = recorded(factory)
    new = ex.example_inputs(model, 3, seed=4)
    want = eager(model, new)
    for name in ("model.pt2", "model.onnx"):
        result = ex.save_export(model, tmp_path / name, inputs=inputs, program=program)
        assert [s.name for s in result.signature.inputs] == list(inputs)
        assert_same(ex.load_export(result.path)(**new), want)


def test_value_checks_step_aside_only_while_recording(recorded):
    model, _, program = recorded(tiny_prn)
    bad = ex.example_inputs(model, 1, seed=3)["points"]
    bad[0, 0, 0] = float("nan")
    with pytest.raises(InputError, match="non-finite"):
        model(bad)  # eager still checks after an export
    assert torch.isnan(program.module()(bad)[0]).any()  # the program trusts its inputs


def test_static_batch_when_asked():
    model = tiny_prn()
    program = ex.export_program(model, dynamic_batch=False)
    with pytest.raises(Exception, match="size|shape|Guard|guard"):
        program.module()(ex.example_inputs(model, 3)["points"])


def test_a_failed_export_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "model.pt2"
    target.write_bytes(b"old")

    def broken(*args, **kwargs):
        raise RuntimeError("export failed")

    monkeypatch.setattr(ex, "export_program", broken)
    with pytest.raises(RuntimeError, match="export failed"):
        ex.save_export(tiny_prn(), target)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt2"]


def test_argument_errors(tmp_path, monkeypatch):
    model = tiny_prn()
    with pytest.raises(InputError, match="cannot tell the export format of .*model.bin"):
        ex.save_export(model, tmp_path / "model.bin")
    with pytest.raises(InputError, match=r"format must be one of \['pt2', 'onnx'\]; got 'tf'"):
        ex.save_export(model, tmp_path / "model.pt2", format="tf")
    with pytest.raises(InputError, match=r"inputs must hold 1 tensor\(s\) \(points\) for PRN"):
        ex.export_program(model, (torch.zeros(1, 16, 3), torch.zeros(1)))
    with pytest.raises(InputError, match="example_inputs knows PRN, MMFGCN and PRGCN; got Linear"):
        ex.example_inputs(torch.nn.Linear(2, 2))
    with pytest.raises(InputError, match="a tensor or a NamedTuple of tensors; got dict"):
        ex.flatten_outputs({"a": torch.zeros(1)})
    with pytest.raises(InputError, match="no exported model at"):
        ex.load_export(tmp_path / "missing.onnx")
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "onnxscript" else real(name)
    )
    with pytest.raises(InputError, match=r"missing onnxscript: pip install 'prgcn-modules\[ex"):
        ex.export_onnx(model)


def test_load_export_names_the_inputs_it_takes(prgcn_loaded):
    run = prgcn_loaded("pt2")
    with pytest.raises(InputError, match=r"takes the inputs \['rgb_crop', 'choose', 'points'"):
        run(points=torch.zeros(1, 16, 3))


def test_input_names_follow_the_forward_signature():
    names = ("rgb_crop", "choose", "points", "obj_index")
    assert ex.input_names(tiny_prgcn(texture=False)) == names
    assert ex.input_names(tiny_mmfgcn()) == ("points", "rgb_features", "refined")
    assert ex.input_names(pnn.MMFGCN(8, k=4, use_refined=False)) == ("points", "rgb_features")


def test_prgcn_export_command_help_and_a_run_without_a_model(tmp_path, capsys):
    from prgcn_modules.cli import main as prgcn

    assert prgcn(["export", "--help"]) == 0
    text = capsys.readouterr().out
    assert "usage: prgcn export" in text and "{pt2,onnx}" in text and "--crop-size" in text
    assert prgcn(["export", str(tmp_path), "--format", "pt2"]) == 2
    assert "prgcn export: error: no model.pt and no sound checkpoint in" in capsys.readouterr().err
