"""The block's linear solvers: the multigrid-preconditioned MINRES against SuperLU."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.mechanics.layer import Block, LayerModel, disc, hertz

A = 1e-3


@pytest.mark.parametrize("nu", [0.5, 0.45])
def test_multigrid_minres_gives_the_direct_solution(nu):
    """On an 8 × 8 × 2 mm block (shear and pressure, incompressible and not) the iterative
    solve agrees with SuperLU to 1e-4 of the displacement."""
    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, nu)
    x = np.linspace(0, 1.5e-3, 4)
    y = np.full(4, 0.2e-3)
    for load in ({"shear_x": disc(0.4e6, A)}, {"pressure": hertz(0.3e6, A)}):
        direct = LayerModel(blk, 0.5e-3, 1.5e-3, 2.0, solver="direct").solve(x, y, **load).u_m
        amg = LayerModel(blk, 0.5e-3, 1.5e-3, 2.0, solver="amg").solve(x, y, **load).u_m
        np.testing.assert_allclose(amg, direct, rtol=0, atol=1e-4 * np.abs(direct).max())


def test_the_large_strain_solve_is_the_same_with_either_solver():
    from pipeline.mechanics.hyperelastic import LargeStrainBlock

    blk = Block(8e-3, 8e-3, 2e-3, 2.4e6, 0.5)
    x = np.array([-1e-3, 0.0, 1e-3])
    y = np.full(3, 0.3e-3)
    u = [LargeStrainBlock(blk, 0.7e-3, 1.4e-3, 2.0, method=m).solve(
        x, y, shear_x=disc(0.3 * 0.8e6, A), steps=1).u_m for m in ("direct", "amg")]
    np.testing.assert_allclose(u[1], u[0], rtol=0, atol=1e-4 * np.abs(u[0]).max())


def test_rigid_body_modes_are_null_for_the_unconstrained_stiffness():
    """The six modes the multigrid is built with are rigid motions: the free block's
    elastic stiffness maps each to (numerically) zero force."""
    from pipeline.mechanics.layer import _components
    from pipeline.mechanics.solvers import rigid_body_modes

    m = LayerModel(Block(4e-3, 4e-3, 2e-3, 2.4e6, 0.4), 1e-3, 1e-3, 2.0)
    bu = m.basis_u
    K = m._K[:bu.N][:, :bu.N]
    B = rigid_body_modes(bu.doflocs, _components(bu))
    scale = abs(K).max() * np.abs(B).max()
    assert np.abs(K @ B).max() < 1e-8 * scale
    with pytest.raises(ValueError, match="method"):
        from pipeline.mechanics.solvers import saddle_solver

        saddle_solver(K, bu.N, shear_modulus_Pa=1.0, method="cg")


def test_a_singular_system_is_a_linear_solve_error_not_a_crash():
    """SuperLU's singular factor is the solver's own error, which Newton takes as a failed
    step (a tangent past a stability limit), not a bare RuntimeError out of the solve."""
    from scipy.sparse import csc_matrix

    from pipeline.mechanics.solvers import LinearSolveError, saddle_solver

    K = csc_matrix(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]]))
    with pytest.raises(LinearSolveError, match="singular"):
        saddle_solver(K, 2, shear_modulus_Pa=1.0, method="direct")
