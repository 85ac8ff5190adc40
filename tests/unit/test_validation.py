"""The shared input checks: each error names the argument, the expectation and what came."""

from __future__ import annotations

import pytest
import torch

from prgcn_modules import _validation as v
from prgcn_modules.errors import DeviceError, DTypeError, InputError, ShapeError


def test_check_points_accepts_points_last():
    points = torch.zeros(2, 5, 3)
    assert v.check_points(points) is points
    assert v.check_points(torch.zeros(5, 3), batched=False).shape == (5, 3)


def test_check_points_hints_channels_first():
    with pytest.raises(ShapeError, match=r"points must have shape \(B, N, 3\); got \(2, 3, 500\)"
                       r": looks channels-first"):
        v.check_points(torch.zeros(2, 3, 500))


def test_check_points_hints_missing_batch():
    with pytest.raises(ShapeError, match="missing the batch dimension"):
        v.check_points(torch.zeros(7, 3), "query")


def test_check_points_rejects_integers_and_non_tensors():
    with pytest.raises(DTypeError, match="points must be a floating-point tensor"):
        v.check_points(torch.zeros(1, 4, 3, dtype=torch.int64))
    with pytest.raises(DTypeError, match="points must be a torch.Tensor; got list"):
        v.check_points([[0.0, 0.0, 0.0]])


def test_check_features_matches_cloud():
    v.check_features(torch.zeros(2, 5, 7), "rgb_features", batch=2, count=5)
    with pytest.raises(ShapeError, match=r"rgb_features must have shape \(2, 5, C\); got "
                       r"\(2, 7, 5\): looks channels-first"):
        v.check_features(torch.zeros(2, 7, 5), "rgb_features", batch=2, count=5)


def test_check_features_checks_channels_when_asked():
    v.check_features(torch.zeros(2, 5, 7), "rgb_features", batch=2, count=5, channels=7)
    with pytest.raises(ShapeError, match=r"rgb_features must have shape \(2, 5, 32\); got "
                       r"\(2, 5, 7\)"):
        v.check_features(torch.zeros(2, 5, 7), "rgb_features", batch=2, count=5, channels=32)


def test_check_lengths():
    cpu = torch.device("cpu")
    assert v.check_lengths(None, "lengths", batch=2, max_len=5, device=cpu) is None
    out = v.check_lengths(torch.tensor([1, 5], dtype=torch.int32), "lengths", batch=2,
                          max_len=5, device=cpu)
    assert out.dtype == torch.int64 and out.tolist() == [1, 5]
    with pytest.raises(ShapeError, match=r"lengths must have shape \(2,\); got \(3,\)"):
        v.check_lengths(torch.tensor([1, 2, 3]), "lengths", batch=2, max_len=5, device=cpu)
    with pytest.raises(DTypeError, match="lengths must be an integer tensor; got torch.float32"):
        v.check_lengths(torch.tensor([1.0, 2.0]), "lengths", batch=2, max_len=5, device=cpu)
    with pytest.raises(InputError, match=r"lengths must lie in \[0, 5\]; got values in \[1, 6\]"):
        v.check_lengths(torch.tensor([1, 6]), "lengths", batch=2, max_len=5, device=cpu)


def test_check_same_device_passes_on_one_device():
    v.check_same_device(a=torch.zeros(1), b=torch.zeros(2), c=None)


def test_check_same_device_names_both(monkeypatch):
    class FakeTensor:
        def __init__(self, device):
            self.device = torch.device(device)

    with pytest.raises(DeviceError, match="points is on meta but query is on cpu"):
        v.check_same_device(query=FakeTensor("cpu"), points=FakeTensor("meta"))


def test_check_finite():
    v.check_finite(torch.zeros(3), "points")
    with pytest.raises(InputError, match=r"points contains 2 non-finite value\(s\)"):
        v.check_finite(torch.tensor([0.0, float("nan"), float("inf")]), "points")


def test_check_choice_and_positive_int():
    assert v.check_choice("voc", "method", ("voc", "exact")) == "voc"
    with pytest.raises(InputError, match=r"method must be one of \['voc', 'exact'\]; got 'x'"):
        v.check_choice("x", "method", ("voc", "exact"))
    assert v.check_positive_int(3, "k") == 3
    with pytest.raises(InputError, match="k must be >= 1; got 0"):
        v.check_positive_int(0, "k")
    with pytest.raises(InputError, match="k must be an integer"):
        v.check_positive_int(True, "k")
    with pytest.raises(InputError, match="k must be an integer"):
        v.check_positive_int(2.0, "k")


# -- one home: clouds, indices, classes, pixels, padding; value checks and graph capture ------


def test_the_ops_helpers_are_the_same_objects_as_the_home_ones():
    from prgcn_modules.nn import heads
    from prgcn_modules.ops import _common

    for name in _common.__all__:
        assert getattr(_common, name) is getattr(v, name)
    assert heads.check_obj_index is v.check_obj_index


def test_check_obj_index_and_pixel_index_messages():
    cpu = torch.device("cpu")
    assert v.check_obj_index(torch.tensor([0, 2], dtype=torch.int32), batch=2, num_objects=3,
                             device=cpu).dtype == torch.int64
    with pytest.raises(InputError, match=r"obj_index must lie in \[0, 3\) \(0-based classes\); "
                       r"got values in \[0, 3\]"):
        v.check_obj_index(torch.tensor([0, 3]), batch=2, num_objects=3, device=cpu)
    with pytest.raises(ShapeError, match=r"got \(2, 1\): flatten it"):
        v.check_obj_index(torch.zeros(2, 1, dtype=torch.int64), batch=2, num_objects=3,
                          device=cpu)
    v.check_pixel_index(torch.tensor([[0, 11]]), 3, 4)
    with pytest.raises(InputError, match=r"choose must index the flattened 3×4 crop, i.e. lie in "
                       r"\[0, 11\]; got values in \[0, 12\]"):
        v.check_pixel_index(torch.tensor([[0, 12]]), 3, 4)


def test_finite_valid_ignores_padding_and_masks():
    points = torch.zeros(2, 3, 3)
    points[1, 2] = float("nan")
    valid = v.valid_mask(torch.tensor([3, 2]), 2, 3, "cpu")
    assert valid.tolist() == [[True, True, True], [True, True, False]]
    v.check_finite_valid(points, valid, "points")  # the NaN is padding
    with pytest.raises(InputError, match=r"points contains 1 point\(s\) with non-finite"):
        v.check_finite_valid(points, None, "points")
    assert v.zero_padding(points, valid)[1, 2].tolist() == [0.0, 0.0, 0.0]


def value_checks_that_fail():
    """Each value check once, on a value it refuses."""
    cpu = torch.device("cpu")
    nan = torch.tensor([[[float("nan"), 0.0, 0.0]]])
    return [
        lambda: v.check_finite(nan, "points"),
        lambda: v.check_finite_valid(nan, None, "points"),
        lambda: v.check_lengths(torch.tensor([9]), "lengths", batch=1, max_len=5, device=cpu),
        lambda: v.check_obj_index(torch.tensor([7]), batch=1, num_objects=3, device=cpu),
        lambda: v.check_pixel_index(torch.tensor([[99]]), 3, 3),
        lambda: v.check_index_range(torch.tensor([[5]]), "idx", 3, "the points"),
    ]


def test_value_checks_are_skipped_inside_inputs_checked_and_nest():
    assert v.checking_values()
    with v.inputs_checked():
        assert not v.checking_values()
        with v.inputs_checked():
            for check in value_checks_that_fail():
                check()  # skipped: the caller checked them
        assert not v.checking_values()
        with pytest.raises(ShapeError):  # metadata checks still run
            v.check_points(torch.zeros(2, 3, 500))
    assert v.checking_values()
    for check in value_checks_that_fail():
        with pytest.raises(InputError):
            check()


def test_inputs_checked_is_left_on_an_exception_and_is_per_thread():
    import threading

    with pytest.raises(RuntimeError), v.inputs_checked():
        raise RuntimeError("boom")
    assert v.checking_values()
    seen = []
    with v.inputs_checked():
        thread = threading.Thread(target=lambda: seen.append(v.checking_values()))
        thread.start()
        thread.join()
    assert seen == [True]  # another thread still checks its own inputs


def test_capturing_graph_under_trace_and_export():
    seen = {}

    class Probe(torch.nn.Module):
        def forward(self, x):
            seen.setdefault(torch.jit.is_tracing(), (v.capturing_graph(), v.checking_values()))
            return x + 1

    assert not v.capturing_graph()
    torch.jit.trace(Probe(), (torch.zeros(2),))
    assert seen[True] == (True, False)
    seen.clear()
    torch.export.export(Probe(), (torch.zeros(2),))
    assert seen[False] == (True, False)


def test_prgcn_checks_each_input_value_once():
    """PRGCN.forward validates at its entry; its layers skip re-checking the same tensors
    (before: 14 finite checks and 13 index-range reductions per call, now 2 and 2)."""
    from prgcn_modules.nn import PRGCN

    torch.manual_seed(0)
    model = PRGCN(3, num_points=40, num_refined=128, num_refined_samples=32, k=8).eval()
    gen = torch.Generator().manual_seed(0)
    inputs = (
        torch.rand(2, 3, 32, 32, generator=gen),
        torch.randint(0, 1024, (2, 40), generator=gen),
        torch.randn(2, 40, 3, generator=gen) * 0.05 + torch.tensor([0.0, 0.0, 0.7]),
        torch.tensor([0, 2]),
    )
    counts = {"isfinite": 0, "aminmax": 0}
    real = {name: getattr(torch, name) for name in counts}

    def counting(name):
        def call(*args, **kwargs):
            counts[name] += 1
            return real[name](*args, **kwargs)

        return call

    try:
        for name in counts:
            setattr(torch, name, counting(name))
        with torch.no_grad():
            model(*inputs, lengths=torch.tensor([40, 30]))
    finally:
        for name, fn in real.items():
            setattr(torch, name, fn)
    assert counts == {"isfinite": 2, "aminmax": 2}  # points + rgb_features; choose + obj_index
    bad = inputs[2].clone()
    bad[1, 3, 0] = float("nan")
    with pytest.raises(InputError, match="points contains 1 point"):
        model(inputs[0], inputs[1], bad, inputs[3])
    bad_rgb = inputs[0].clone()
    bad_rgb[0, :, :, :] = float("nan")
    with pytest.raises(InputError, match="rgb_features contains"):
        model(bad_rgb, *inputs[1:])
