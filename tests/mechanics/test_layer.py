"""The finite-element block (scikit-fem, Taylor–Hood) against the analytic surface operators."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.mechanics.layer import (
    Block,
    LayerModel,
    analytic_response,
    disc,
    graded_axis,
    hertz,
)

A = 1e-3  # contact radius; the problems are scaled down (linear elasticity: only ratios count)


@pytest.fixture(scope="module")
def thin():
    """A 1 mm layer, 20 mm wide: lateral extent ≫ thickness, the bonded-layer Green's regime."""
    return LayerModel(Block(20e-3, 20e-3, 1e-3, 2.4e6, 0.4999), 0.3e-3, 1.5e-3, 1.8)


def test_thin_block_matches_the_bonded_layer_greens_function(thin):
    x = np.linspace(0, 1.5e-3, 7)
    fe = thin.solve(x, 0 * x, shear_x=disc(0.4e6, A))
    ref = analytic_response(x, 0 * x, thin.block, shear_x=disc(0.4e6, A), extent_m=A,
                            cell_m=A / 40)
    # measured 0.7 % of u_x(0) on this coarse mesh
    assert np.max(np.abs(fe.u_m[0] - ref[0])) < 0.015 * ref[0, 0]
    # the normal–tangential coupling of a thin layer (what the inversion removes), and u_z
    fp = thin.solve(x, 0 * x, pressure=hertz(0.3e6, A))
    rp = analytic_response(x, 0 * x, thin.block, pressure=hertz(0.3e6, A), extent_m=A,
                           cell_m=A / 40)
    assert np.max(np.abs(fp.u_m[0] - rp[0])) < 0.05 * np.max(np.abs(rp[0]))
    assert np.max(np.abs(fp.u_m[2] - rp[2])) < 0.02 * rp[2, 0]
    assert fp.u_m[0][3] > 0  # incompressible layer: pressure pushes the surface outwards


def test_no_locking_up_to_incompressibility(thin):
    """Taylor–Hood at ν = 0.5 exactly and at 0.4999: the same answer (P1 would lock)."""
    x = np.linspace(0, 1.5e-3, 4)
    exact = LayerModel(Block(20e-3, 20e-3, 1e-3, 2.4e6, 0.5), 0.3e-3, 1.5e-3, 1.8)
    u5 = exact.solve(x, 0 * x, shear_x=disc(0.4e6, A)).u_m[0]
    u4 = thin.solve(x, 0 * x, shear_x=disc(0.4e6, A)).u_m[0]
    np.testing.assert_allclose(u4, u5, rtol=2e-3)


def test_thick_block_is_a_half_space_plus_an_offset():
    """40 × 40 × 20 mm under a 1 mm contact: within 2 % of the half-space over the window once
    the rigid offset (which the inversion leaves free) is removed (measured 1.3 % on this mesh,
    0.8 % on a finer one); the block is more compliant than an infinite bonded layer."""
    blk = Block(40e-3, 40e-3, 20e-3, 2.4e6, 0.5)
    m = LayerModel(blk, 0.35e-3, 1.4e-3, 2.0)
    x = np.linspace(0, 1.4e-3, 6)
    fe = m.solve(x, 0 * x, shear_x=disc(0.4e6, A)).u_m[0]
    half = analytic_response(x, 0 * x, blk, shear_x=disc(0.4e6, A), extent_m=A, cell_m=A / 40,
                             layer=False)[0]
    layer = analytic_response(x, 0 * x, blk, shear_x=disc(0.4e6, A), extent_m=A,
                              cell_m=A / 40)[0]
    d = fe - half
    assert np.max(np.abs(d - d.mean())) < 0.02 * half[0]
    assert np.max(np.abs(d)) < 0.05 * half[0]
    assert np.all(fe > layer)


def test_graded_axis_and_bad_blocks():
    x = graded_axis(10e-3, 0.5e-3, 2e-3, 1.5)
    assert x[0] == 0 and x[-1] == pytest.approx(10e-3)
    np.testing.assert_allclose(np.diff(x)[:4], 0.5e-3)
    assert np.all(np.diff(x) > 0) and np.all(np.diff(x)[4:] > 0.5e-3)
    with pytest.raises(ValueError, match="dimensions"):
        Block(0.0, 1e-2, 1e-2, 2.4e6, 0.5)
    with pytest.raises(ValueError, match="poisson_ratio"):
        Block(1e-2, 1e-2, 1e-2, 2.4e6, 0.6)
    with pytest.raises(ValueError, match="exactly one"):
        LayerModel(Block(4e-3, 4e-3, 1e-3, 2.4e6, 0.5), 1e-3, 1e-3, 2.0).solve(0.0, 0.0)


def test_shear_y_is_shear_x_turned_on_a_square_block():
    """On a square block the response to a shear along y is that to a shear along x turned
    by 90°: u_y(0, s) under t_y equals u_x(s, 0) under t_x, and u_x(s, 0) under t_y is
    u_y(0, s) under t_x (zero by symmetry on those axes)."""
    m = LayerModel(Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5), 0.5e-3, 1.5e-3, 2.0)
    s = np.linspace(0, 1.5e-3, 4)
    ux = m.solve(s, 0 * s, shear_x=disc(0.4e6, A)).u_m
    uy = m.solve(0 * s, s, shear_y=disc(0.4e6, A)).u_m
    np.testing.assert_allclose(uy[1], ux[0], rtol=1e-6)
    np.testing.assert_allclose(uy[2], ux[2], rtol=1e-6, atol=1e-6 * ux[0, 0])
    with pytest.raises(ValueError, match="exactly one"):
        m.solve(s, s, shear_x=disc(1.0, A), shear_y=disc(1.0, A))


def test_an_extended_mesh_keeps_the_block_s_nodes_and_its_difference_converges():
    """``extend`` meshes a larger block whose mesh holds the block's own nodes, so the
    difference of the two responses — the finite block's correction to a larger one — cancels
    the discretisation error under the load: on two meshes it changes far less than either
    response does against the analytic half-space."""
    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5)
    x = np.linspace(0, 1.5e-3, 4)
    half = analytic_response(x, 0 * x, blk, shear_x=disc(0.4e6, A), extent_m=A, cell_m=A / 40,
                             layer=False)[0]
    corr, fe = [], []
    for cell in (0.5e-3, 0.375e-3):
        small = LayerModel(blk, cell, 1.5e-3, 2.0)
        big = LayerModel(blk, cell, 1.5e-3, 2.0, extend=3.0)
        assert big.top_z_m == pytest.approx(3 * blk.thickness_m)
        for axis in range(2):
            inside = np.round(np.unique(small.mesh.p[axis]), 12)
            assert np.all(np.isin(inside, np.round(np.unique(big.mesh.p[axis]), 12)))
        us = small.solve(x, 0 * x, shear_x=disc(0.4e6, A)).u_m[0]
        corr.append(us - big.solve(x, 0 * x, shear_x=disc(0.4e6, A)).u_m[0])
        fe.append(us - half)
    change_corr = np.max(np.abs(np.diff([c - c.mean() for c in corr], axis=0)))
    change_fe = np.max(np.abs(np.diff([f - f.mean() for f in fe], axis=0)))
    assert change_corr < 0.2 * change_fe
    with pytest.raises(ValueError, match="extend"):
        LayerModel(blk, 0.5e-3, 1.5e-3, 2.0, extend=0.5)
