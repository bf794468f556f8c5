"""Spectral Angle Mapper properties and the cloud-vs-cloud table."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from prospect_flow.spectral.sam import compare_clouds, sam

spectra = arrays(np.float64, 16, elements=st.floats(0.0, 10.0)).filter(lambda v: np.linalg.norm(v) > 1e-3)


@settings(max_examples=80, deadline=None)
@given(a=spectra, b=spectra, scale=st.floats(1e-3, 1e3))
def test_scale_invariance_symmetry_and_range(a, b, scale):
    angle = sam(a, b)
    assert 0.0 <= angle <= math.pi
    assert sam(b, a) == pytest.approx(angle, abs=1e-12)
    assert sam(scale * a, b) == pytest.approx(angle, abs=1e-9)
    assert sam(a, a) == 0.0
    assert sam(a, scale * a) == pytest.approx(0.0, abs=1e-7)


def test_known_angles():
    assert sam([1.0, 0.0], [0.0, 2.0]) == pytest.approx(math.pi / 2)
    assert sam([1.0, 0.0], [-3.0, 0.0]) == pytest.approx(math.pi)
    assert sam([1.0, 0.0], [1.0, 1.0]) == pytest.approx(math.pi / 4)
    # nearly parallel: the arccos form would round to 0 here
    assert sam([1.0, 0.0], [1.0, 1e-9]) == pytest.approx(1e-9, rel=1e-6)


def test_zero_vectors_and_nan():
    assert sam([0.0, 0.0], [0.0, 0.0]) == 0.0
    assert sam([0.0, 0.0], [1.0, 2.0]) == pytest.approx(math.pi / 2)
    assert sam([1.0, 2.0], [0.0, 0.0]) == pytest.approx(math.pi / 2)
    assert math.isnan(sam([np.nan, 1.0], [1.0, 1.0]))
    assert math.isnan(sam([np.inf, 1.0], [1.0, 1.0]))


def test_broadcasting():
    rng = np.random.default_rng(0)
    a = rng.uniform(size=(4, 1, 16))
    b = rng.uniform(size=(3, 16))
    out = sam(a, b)
    assert out.shape == (4, 3)
    assert out[2, 1] == pytest.approx(sam(a[2, 0], b[1]))
    with pytest.raises(ValueError, match="band axis"):
        sam(np.ones(3), np.ones(4))


def test_compare_clouds_table():
    angles = np.array([0.1, 0.3, 0.5, 0.7])
    ref = np.tile([1.0, 0.0], (6, 1))
    other = np.column_stack([np.cos(np.r_[angles, 0, 0]), np.sin(np.r_[angles, 0, 0])]) * 2.5
    other[4] = np.nan  # unobserved in the ablation cloud
    ref[5] = np.nan  # unobserved in the reference cloud
    summary = compare_clouds(ref, other)
    assert summary.n_points == 4
    assert summary.mean == pytest.approx(angles.mean())
    assert summary.std == pytest.approx(angles.std())
    assert summary.range == pytest.approx(0.6)
    assert (summary.min, summary.max) == (pytest.approx(0.1), pytest.approx(0.7))
    assert np.isnan(summary.per_point[4:]).all()
    assert summary.row("3-axis") == "3-axis & 0.400 & 0.224 & 0.600"
    empty = compare_clouds(np.full((2, 3), np.nan), np.ones((2, 3)))
    assert empty.n_points == 0 and math.isnan(empty.mean)
    with pytest.raises(ValueError):
        compare_clouds(np.ones((2, 3)), np.ones((3, 3)))
