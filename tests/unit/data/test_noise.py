"""Sensor-noise model: depth-dependent std, edge dropout, missing patches, quantisation to the
BOP uint16 grid, determinism, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from prgcn_modules.data.bop import depth_to_uint16
from prgcn_modules.data.noise import (
    DepthNoiseConfig,
    add_depth_noise,
    depth_edges,
    depth_noise_std,
    snap_to_depth_grid,
    standard_normal,
)
from prgcn_modules.errors import DTypeError, InputError, ShapeError

GAUSS_ONLY = DepthNoiseConfig(edge_dropout=0.0, patches=(0, 0))


def _step(near: float = 0.6, far: float = 1.0, shape=(120, 160)) -> np.ndarray:
    depth = np.full(shape, far, dtype=np.float32)
    depth[:, : shape[1] // 2] = near
    return depth


def test_std_follows_the_quadratic_model_and_grows_with_depth():
    measured = []
    for z in (0.5, 1.0, 1.5, 2.0):
        clean = np.full((200, 200), z, dtype=np.float32)
        noisy = add_depth_noise(clean, 0, GAUSS_ONLY)
        expected = 0.0012 + 0.0019 * (z - 0.4) ** 2
        assert depth_noise_std(np.array([z]))[0] == pytest.approx(expected)
        std = float(np.std(noisy - clean))
        assert std == pytest.approx(np.hypot(expected, 0.001 / np.sqrt(12)), rel=0.05)
        assert abs(float(np.mean(noisy - clean))) < 3 * expected / 200  # unbiased
        measured.append(std)
    assert measured == sorted(measured)


def test_output_is_on_the_uint16_grid_and_round_trips_through_the_writer():
    clean = _step()
    for scale in (1.0, 0.1):
        config = DepthNoiseConfig(depth_scale=scale)
        noisy = add_depth_noise(clean, 1, config)
        assert noisy.dtype == np.float32
        stored = depth_to_uint16(noisy, scale)
        units = noisy.astype(np.float64) * 1000.0 / scale
        np.testing.assert_allclose(units, np.round(units), atol=1e-3)
        # what BopDataset.load_depth computes from the stored PNG values
        reloaded = stored.astype(np.float32) * np.float32(scale / 1000.0)
        np.testing.assert_array_equal(reloaded, noisy)


def test_snap_to_depth_grid_rounds_to_millimetres():
    depth = np.array([[0.0, 0.40049, 0.40051, 1.2344]], dtype=np.float32)
    np.testing.assert_allclose(snap_to_depth_grid(depth), [[0.0, 0.400, 0.401, 1.234]], atol=1e-7)
    np.testing.assert_allclose(
        snap_to_depth_grid(depth, 0.1), [[0, 0.4005, 0.4005, 1.2344]], atol=1e-7
    )
    with pytest.raises(InputError, match="depth_scale must be > 0"):
        snap_to_depth_grid(depth, 0.0)


def test_same_seed_same_output_other_seed_differs():
    clean = _step()
    a = add_depth_noise(clean, 7)
    np.testing.assert_array_equal(a, add_depth_noise(clean, 7))
    np.testing.assert_array_equal(a, add_depth_noise(clean, np.random.default_rng(7)))
    assert not np.array_equal(a, add_depth_noise(clean, 8))


def test_dropout_concentrates_on_depth_edges():
    clean = _step()
    config = DepthNoiseConfig(edge_dropout=0.6, edge_width=2, patches=(0, 0))
    noisy = add_depth_noise(clean, 3, config)
    lost = noisy == 0
    columns = np.arange(clean.shape[1])
    band = np.abs(columns - 79.5) <= 2.5  # columns 77..82: the edge pair ±2 px
    band_rate = lost[:, band].mean()
    assert band_rate == pytest.approx(0.6, abs=0.06)
    assert not lost[:, ~band].any()


def test_edges_include_the_border_of_missing_depth():
    depth = np.ones((10, 10), dtype=np.float32)
    depth[:, 7:] = 0.0
    depth[0:2, 0:3] = 1.01  # a 1 cm step: below the 2 cm threshold
    edges = depth_edges(depth, 0.02)
    assert edges[:, 6].all() and edges[:, 7].all()  # surface | no surface
    assert not edges[:, :6].any() and not edges[:, 8:].any()
    depth[5, 2] = 1.5
    edges = depth_edges(depth, 0.02)
    assert edges[5, 1:4].all() and edges[4:7, 2].all()


def _depth_edges_naive(depth: np.ndarray, threshold: float) -> np.ndarray:
    """Every 4-neighbour pair compared one by one (the definition in depth_edges' docstring)."""
    height, width = depth.shape
    edges = np.zeros(depth.shape, dtype=bool)
    for v in range(height):
        for u in range(width):
            for dv, du in ((0, 1), (1, 0)):
                if v + dv >= height or u + du >= width:
                    continue
                a, b = depth[v, u], depth[v + dv, u + du]
                if (a > 0) != (b > 0) or (a > 0 and b > 0 and abs(a - b) > threshold):
                    edges[v, u] = edges[v + dv, u + du] = True
    return edges


@settings(max_examples=40)
@given(
    depth=hnp.arrays(
        st.sampled_from([np.float32, np.float64]),
        st.tuples(st.integers(1, 9), st.integers(1, 9)),
        # binary fractions, exact in float32 and float64 (hypothesis refuses 0.51 as float32);
        # steps of 1/128 and 1/64 m straddle the 0.015 and 0.02 thresholds
        elements=st.sampled_from([0.0, 0.5, 0.5078125, 0.515625, 0.53125, 0.90625, 1.0]),
    ),
    threshold=st.sampled_from([0.0, 0.015, 0.02, 0.1]),
)
def test_property_depth_edges_match_the_pairwise_definition(depth, threshold):
    np.testing.assert_array_equal(
        depth_edges(depth, threshold), _depth_edges_naive(depth, depth.dtype.type(threshold))
    )


def test_standard_normal_is_a_deterministic_unit_gaussian():
    samples = standard_normal(np.random.default_rng(0), (400, 500))
    assert samples.dtype == np.float32 and samples.shape == (400, 500)
    assert abs(float(samples.mean())) < 0.01
    assert float(samples.std()) == pytest.approx(1.0, abs=0.005)
    # quantiles of N(0, 1): 15.87 % below -1, 2.28 % below -2, 0.135 % below -3
    for z, below in ((-1.0, 0.1587), (-2.0, 0.0228), (-3.0, 0.00135)):
        bound = 4 * np.sqrt(below * (1 - below) / samples.size)  # 4 binomial std
        assert float((samples < z).mean()) == pytest.approx(below, abs=bound)
        assert float((samples > -z).mean()) == pytest.approx(below, abs=bound)
    assert float(np.abs(samples).max()) < 4.33  # the table's truncation
    again = standard_normal(np.random.default_rng(0), (400, 500))
    np.testing.assert_array_equal(samples, again)
    assert not np.array_equal(samples, standard_normal(np.random.default_rng(1), (400, 500)))
    assert standard_normal(np.random.default_rng(0), 7).shape == (7,)


def test_missing_patches_are_blobs_within_the_radius_bound():
    clean = np.full((200, 200), 0.8, dtype=np.float32)
    config = DepthNoiseConfig(edge_dropout=0.0, patches=(3, 3), patch_radius=(5.0, 8.0))
    holes = add_depth_noise(clean, 11, config) == 0
    assert 0 < holes.sum() <= 3 * np.pi * 9.0**2
    none = DepthNoiseConfig(edge_dropout=0.0, patches=(0, 0))
    assert not (add_depth_noise(clean, 11, none) == 0).any()


def test_missing_stays_missing_and_values_stay_positive():
    clean = _step()
    clean[:10] = 0.0
    noisy = add_depth_noise(clean, 5)
    assert (noisy[:10] == 0).all()
    assert (noisy >= 0).all()


@settings(max_examples=20)
@given(
    st.floats(0.2, 4.0),
    st.integers(0, 2**32 - 1),
    st.sampled_from([1.0, 0.1, 0.5]),
)
def test_noise_is_bounded_and_gridded(z, seed, scale):
    clean = np.full((32, 32), z, dtype=np.float32)
    config = DepthNoiseConfig(edge_dropout=0.0, patches=(0, 0), depth_scale=scale)
    noisy = add_depth_noise(clean, seed, config)
    sigma = depth_noise_std(np.array([z]), config)[0]
    valid = noisy > 0
    assert np.all(np.abs(noisy[valid] - z) <= 6 * sigma + scale / 1000.0)
    units = noisy.astype(np.float64) * 1000.0 / scale
    np.testing.assert_allclose(units, np.round(units), atol=1e-3)


@pytest.mark.parametrize(
    ("depth", "error", "match"),
    [
        (np.ones((4, 4), dtype=np.uint16), DTypeError, "floating-point metres"),
        (np.ones((2, 4, 4), dtype=np.float32), ShapeError, r"shape \(H, W\)"),
        (-np.ones((4, 4), dtype=np.float32), InputError, "finite and >= 0"),
        (np.full((4, 4), np.nan, dtype=np.float32), InputError, "finite and >= 0"),
        (np.full((4, 4), np.inf, dtype=np.float32), InputError, "finite and >= 0"),
        ([[1.0]], DTypeError, "must be a numpy array"),
    ],
)
def test_bad_depth_raises(depth, error, match):
    with pytest.raises(error, match=match):
        add_depth_noise(depth, 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sigma_base": -1.0}, "sigma_base must be a finite value >= 0"),
        ({"edge_dropout": 1.5}, r"edge_dropout must lie in \[0, 1\]"),
        ({"edge_width": -1}, "edge_width must be >= 0"),
        ({"patches": (3, 1)}, "patches must be"),
        ({"patch_radius": (0.0, 2.0)}, "patch_radius must be"),
        ({"depth_scale": 0.0}, "depth_scale must be > 0"),
    ],
)
def test_bad_config_raises(kwargs, match):
    with pytest.raises(InputError, match=match):
        DepthNoiseConfig(**kwargs)


def test_bad_rng_raises():
    with pytest.raises(InputError, match="rng must be a numpy Generator"):
        add_depth_noise(_step(), "seed")
