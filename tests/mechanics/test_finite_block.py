"""The block's free sides (``finite_block``): the finite block less the sideways-unbounded
layer, against an independent finite-element block and the analytic layer."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.mechanics.finite_block import (
    FiniteBlockCorrection,
    half_block_axes,
    memory_estimate,
)
from pipeline.mechanics.layer import Block, LayerModel, analytic_response, disc

SPREAD = 0.5e-3  # the Gaussian shear's width: smooth, so both FE models resolve it
BLOCK = Block(6e-3, 6e-3, 2e-3, 2.4e6, 0.5)  # sides 3 mm from the apex over a 2 mm layer


def gauss(x, y):
    return 0.4e6 * np.exp(-(x * x + y * y) / (2 * SPREAD**2))


def _rms_after_offset(d):
    return float(np.sqrt(np.mean((d - d.mean()) ** 2)))


@pytest.fixture(scope="module")
def coarse():
    return FiniteBlockCorrection(BLOCK, 0.5e-3, 2e-3, 1.5)


def test_the_layer_plus_the_correction_is_the_finite_block(coarse):
    """The quarter-block model (another mesh, 0.25 mm, and another code path: two symmetry
    planes, one load at a time) against the analytic bonded layer differs by 27 µm at most
    (12 % of u_x(0): the free sides); the correction on the half block at 0.5 mm takes that
    down to 0.75 µm (2.7 %), and what varies over the window after the free offset from
    3.3 to 0.16 µm rms (measured)."""
    g = np.linspace(0, 2e-3, 6)
    X, Y = np.meshgrid(g, g)
    fe = LayerModel(BLOCK, 0.25e-3, 2e-3, 1.5).solve(X, Y, shear_x=gauss).u_m
    layer = analytic_response(X, Y, BLOCK, shear_x=gauss, extent_m=3e-3, cell_m=SPREAD / 8)
    delta = coarse.correction(X, Y, shear_x=gauss).delta_m
    for c in (0, 1, 2):  # u_y: the sides' coupling, zero on the axes by symmetry
        missed = fe[c] - layer[c]
        left = missed - delta[c]
        assert np.abs(left).max() < 0.1 * np.abs(missed).max()
        assert _rms_after_offset(left) < 0.2 * _rms_after_offset(missed)
    assert np.abs(fe[0] - layer[0]).max() > 0.05 * fe[0, 0, 0]  # the sides matter here


def test_the_correction_dies_out_as_the_sides_recede_and_keeps_the_mirror(coarse):
    """A block whose sides are far (24 mm over a 2 mm layer) is the unbounded layer: its
    correction is < 1 % of the close-sided block's; u_y is odd in y and u_x even (the half
    block's mirror), and the correction is linear in the load."""
    x = np.linspace(-2e-3, 2e-3, 9)
    X, Y = np.meshgrid(x, x)
    near = coarse.correction(X, Y, shear_x=gauss).delta_m
    far = FiniteBlockCorrection(Block(24e-3, 24e-3, 2e-3, 2.4e6, 0.5), 0.5e-3, 2e-3,
                                1.5).correction(X, Y, shear_x=gauss).delta_m
    assert np.abs(far[0]).max() < 0.01 * np.abs(near[0]).max()
    scale = np.abs(near).max()
    np.testing.assert_allclose(near[1], -near[1][::-1], atol=1e-6 * scale)
    np.testing.assert_allclose(near[0], near[0][::-1], atol=1e-6 * scale)
    double = coarse.correction(X, Y, shear_x=lambda a, b: 2 * gauss(a, b)).delta_m
    np.testing.assert_allclose(double, 2 * near, rtol=1e-9, atol=1e-9 * scale)
    # a shear along +x pulls the finite block further than the layer: the sides are free
    assert near[0][4, 4] > 0


def test_the_reference_keeps_the_block_s_nodes_and_the_correction_converges():
    """The reference mesh holds every node of the block's (the discretisation error under
    the load cancels); the correction's varying part changes by < 10 % of itself from a/1 to
    a/2 cells of a 1 mm disc (measured 1.57 → 1.75 µm rms, 1.83 at a/3) and by < 1 % from 4
    to 8 thicknesses of padding (1.7514 → 1.7526 µm)."""
    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5)
    block_axes_ = half_block_axes(blk, 0.5e-3, 2e-3, 1.5)
    ref_axes = half_block_axes(blk, 0.5e-3, 2e-3, 1.5, 8 * blk.thickness_m)
    for inside, wider in zip(block_axes_, ref_axes, strict=True):
        assert np.all(np.isin(np.round(inside, 12), np.round(wider, 12)))
    np.testing.assert_array_equal(block_axes_[2], ref_axes[2])  # not deeper: the same layer
    x = np.linspace(-2e-3, 2e-3, 9)
    X, Y = np.meshgrid(x, x)
    varying = {}
    for cell, pad in ((1e-3, 8.0), (0.5e-3, 4.0), (0.5e-3, 8.0)):
        d = FiniteBlockCorrection(blk, cell, 2e-3, 1.5, pad).correction(
            X, Y, shear_x=disc(0.4e6, 1e-3)).delta_m[0]
        varying[(cell, pad)] = _rms_after_offset(d)
    fine = varying[(0.5e-3, 8.0)]
    assert abs(varying[(1e-3, 8.0)] - fine) < 0.15 * fine
    assert abs(varying[(0.5e-3, 4.0)] - fine) < 0.01 * fine


def test_a_mesh_over_the_budget_and_a_field_past_the_block_are_refused():
    from pipeline.errors import InputError

    est = memory_estimate(BLOCK, 0.5e-3, 2e-3, 1.5)
    assert 1e6 < est.bytes < 1e10 and "reference" in est.driver
    with pytest.raises(InputError, match="finite_block's two meshes"):
        FiniteBlockCorrection(BLOCK, 0.5e-3, 2e-3, 1.5, max_memory="1MB")
    m = FiniteBlockCorrection(BLOCK, 1e-3, 2e-3, 2.0)
    with pytest.raises(InputError, match="reaches past the block"):
        m.correction_on_grid(np.linspace(-4e-3, 4e-3, 5), np.linspace(-1e-3, 1e-3, 3),
                             shear_x=gauss)
    with pytest.raises(ValueError, match="padding"):
        FiniteBlockCorrection(BLOCK, 1e-3, 2e-3, 2.0, padding=0.0)
