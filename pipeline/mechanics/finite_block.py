"""The block's free sides (``finite_block``): what a block of finite length and width does
beyond the laterally unbounded layer of its thickness.

The analytic operators model the rubber as a half-space or, with ``finite_thickness``, as a
layer of the block's thickness bonded to a rigid base and unbounded sideways.  A real block
ends: its sides are free, so it is more compliant than the unbounded layer, and more so the
closer the sides are to the contact (docs/physics.md §2, "The block's free sides").  This
module measures that difference with the finite-element block of
:mod:`pipeline.mechanics.layer`, linear and Taylor–Hood, on *two* meshes that are the same
inside the block:

- the block itself (base bonded, sides free), and
- the reference: the same mesh continued sideways by ``padding`` thicknesses, cells growing
  by the same ratio — a layer that is unbounded for the contact (a bonded layer's response
  dies out sideways over a few thicknesses; the padding's convergence is measured in
  ``analyses/finite_block.py``).

The correction is the difference of the two surface displacements under the same loads:
the discretisation error under the load, which is the same on both meshes, cancels, and what
is left is the sides' effect at the mesh's resolution, to be added to the exact analytic
layer (the design of ``large_strain``, :mod:`pipeline.mechanics.hyperelastic`).  It is linear
in the load, smooth over the contact (the sides are millimetres away), and largest in the
rigid shift that the inversion leaves free.

The loads keep the mirror symmetry y → −y (a shear along x and a pressure even in y, a shear
along y odd in y): half of each mesh (y ≥ 0, u_y = 0 on y = 0) is solved, the full length,
since a shear along x is not even in x when it has a gradient along sliding.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipeline.mechanics.layer import (
    Block,
    Load,
    MeshSize,
    _components,
    _continued,
    block_axes,
    check_inside,
    linear_saddle,
    mesh_memory_estimate,
    probe_axes,
    spline_onto,
    surface_load,
)

#: How far the reference continues the block sideways, in block thicknesses: a bonded
#: layer's surface response to a load decays sideways like exp(−k r / h) with k ≈ 2
#: (the correction changes by 1e-3 of itself from 4 to 8: analyses/finite_block.py).
PADDING_THICKNESSES = 5.0

#: Peak memory a tetrahedron costs on the half-block meshes (as
#: :data:`~pipeline.mechanics.layer.LINEAR_BYTES_PER_TET`: the same bases and solvers).
BYTES_PER_TET = 64e3


def half_block_axes(block: Block, fine_cell_m: float, fine_extent_m: float, growth: float,
                    padding_m: float = 0.0) -> tuple[NDArray, NDArray, NDArray]:
    """The half block's axes (x over the full length, y ≥ 0, z from the base to the top),
    graded from ``fine_cell_m`` over ``fine_extent_m`` about the apex; with ``padding_m`` > 0
    continued sideways (x and y, not z) by that much beyond the block's sides, the block's
    own nodes kept."""
    x, y, z = block_axes(block, fine_cell_m, fine_extent_m, growth)
    if padding_m > 0:
        x = _continued(x, x[-1] + padding_m, growth)
        y = _continued(y, y[-1] + padding_m, growth)
    return np.concatenate([-x[:0:-1], x]), y, z


class _HalfBlockSolve:
    """The linear Taylor–Hood half block on tensor axes: base bonded, u_y = 0 on y = 0, the
    other faces free; one factorisation (or multigrid hierarchy) for every load."""

    def __init__(self, axes: tuple[NDArray, NDArray, NDArray], block: Block,
                 method: str) -> None:
        from skfem import Basis, ElementTetP1, ElementTetP2, ElementVector, MeshTet

        from pipeline.mechanics.solvers import saddle_solver

        self.mesh = MeshTet.init_tensor(*axes)
        self.top_z_m = float(axes[2][-1])
        bu = Basis(self.mesh, ElementVector(ElementTetP2()), intorder=4)
        bp = Basis(self.mesh, ElementTetP1(), intorder=4)
        self.basis_u = bu
        K, M, mu = linear_saddle(bu, bp, block.youngs_modulus_Pa, block.poisson_ratio)
        fixed = np.concatenate([bu.get_dofs(lambda p: np.isclose(p[2], 0.0)).all(),
                                bu.get_dofs(lambda p: np.isclose(p[1], 0.0)).all("u^2")])
        self.free = np.setdiff1d(np.arange(bu.N + bp.N), fixed)
        fu, fp = self.free[self.free < bu.N], self.free[self.free >= bu.N] - bu.N
        self._solve = saddle_solver(K[self.free][:, self.free], fu.size, shear_modulus_Pa=mu,
                                    method=method, pressure_mass=M[fp][:, fp],
                                    points=bu.doflocs[:, fu], component=_components(bu)[fu])
        self.n = bu.N + bp.N

    def surface(self, pts: NDArray, shear_x: Load | None, shear_y: Load | None,
                pressure: Load | None) -> NDArray:
        """(3, n) the surface displacement at the top-face points ``pts`` (3, n) with y ≥ 0,
        the project's signs (u_z > 0 into the rubber), m."""
        bu = self.basis_u
        f = np.zeros(self.n)
        f[:bu.N] = surface_load(self.mesh, bu.elem, self.top_z_m, shear_x=shear_x,
                                shear_y=shear_y, pressure=pressure)
        sol = np.zeros(self.n)
        sol[self.free] = self._solve(f[self.free])
        return (bu.probes(pts) @ sol[:bu.N]).reshape(3, -1)


@dataclass(frozen=True)
class FiniteBlockResponse:
    """The finite block's surface displacement less the unbounded layer's, on one mesh.

    Attributes
    ----------
    x_m, y_m
        The points (lens frame, apex at the origin), m.
    delta_m
        (3, *shape) u_block − u_reference, u_z > 0 into the rubber, m.
    block_m
        (3, *shape) the block's own finite-element displacement, m (the scale of Δ).
    solve_s
        Wall time of the two solves (and their set-up on first use), s.
    """

    x_m: NDArray
    y_m: NDArray
    delta_m: NDArray
    block_m: NDArray
    solve_s: float


class FiniteBlockCorrection:
    """The free sides' correction to the bonded layer, for loads on the contact.

    Parameters
    ----------
    block
        The block (its length, width, thickness and elastic constants).
    fine_cell_m, fine_extent_m, growth
        The mesh: cells of ``fine_cell_m`` over |x|, |y| ≤ ``fine_extent_m`` about the apex
        (and as deep), growing by ``growth`` to the block's sides and base.
    padding
        How far the reference continues sideways, in block thicknesses
        (:data:`PADDING_THICKNESSES`).
    method
        The linear solver (:func:`~pipeline.mechanics.solvers.saddle_solver`).
    max_memory
        Memory budget (bytes or a size such as ``"8GB"``; default half the machine's): the two
        meshes together estimated over it are refused before either is built.

    Raises
    ------
    InputError
        The meshes' estimated memory exceeds the budget (the estimate and the mesh named).
    """

    def __init__(self, block: Block, fine_cell_m: float, fine_extent_m: float,
                 growth: float = 1.5, padding: float = PADDING_THICKNESSES,
                 method: str = "auto", max_memory: str | float | None = None) -> None:
        from pipeline.budget import budget_bytes, check

        if padding <= 0:
            raise ValueError(f"padding must be > 0 thicknesses, got {padding}")
        self.block = block
        self.fine_cell_m, self.fine_extent_m, self.growth = fine_cell_m, fine_extent_m, growth
        self.padding = float(padding)
        t0 = time.perf_counter()
        axes = half_block_axes(block, fine_cell_m, fine_extent_m, growth)
        ref_axes = half_block_axes(block, fine_cell_m, fine_extent_m, growth,
                                   padding * block.thickness_m)
        check([memory_estimate(block, fine_cell_m, fine_extent_m, growth, padding)],
              budget_bytes(max_memory), "the finite block's correction")
        self._block = _HalfBlockSolve(axes, block, method)
        self._reference = _HalfBlockSolve(ref_axes, block, method)
        self.dofs = (int(self._block.free.size), int(self._reference.free.size))
        self.build_s = time.perf_counter() - t0

    def correction(self, x_m: NDArray, y_m: NDArray, *, shear_x: Load | None = None,
                   shear_y: Load | None = None,
                   pressure: Load | None = None) -> FiniteBlockResponse:
        """The correction at top-surface points (x_m, y_m) (any sign of y: the other half by
        the mirror) under the given tractions (Pa; ``pressure`` pushes into the rubber)."""
        t0 = time.perf_counter()
        X, Y = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
        pts = np.vstack([X.ravel(), np.abs(Y.ravel()), np.full(X.size, self._block.top_z_m)])
        sign = np.array([1.0, 1.0, -1.0])[:, None] * np.vstack(
            [np.ones(X.size), np.where(Y.ravel() < 0, -1.0, 1.0), np.ones(X.size)])
        u_block = self._block.surface(pts, shear_x, shear_y, pressure) * sign
        u_ref = self._reference.surface(pts, shear_x, shear_y, pressure) * sign
        return FiniteBlockResponse(x_m=X, y_m=Y,
                                   delta_m=(u_block - u_ref).reshape(3, *X.shape),
                                   block_m=u_block.reshape(3, *X.shape),
                                   solve_s=time.perf_counter() - t0)

    def correction_on_grid(self, x_m: NDArray, y_m: NDArray, *, shear_x: Load | None = None,
                           shear_y: Load | None = None, pressure: Load | None = None,
                           what: str = "the field") -> tuple[NDArray, FiniteBlockResponse]:
        """:meth:`correction` on the grid ``x_m`` × ``y_m`` (1-D, m, about the apex): (3, ny,
        nx) Δ, m, probed half a fine cell apart and splined onto the grid (Δ is smooth: the
        mesh's resolution limits it, not the grid's), and the response as probed.

        Raises
        ------
        InputError
            The grid (``what``, for the message) reaches past the block.
        """
        check_inside(self.block, x_m, y_m, "finite_block", what)
        xs, ys = probe_axes(x_m, y_m, self.fine_cell_m / 2)
        X, Y = np.meshgrid(xs, ys)
        r = self.correction(X, Y, shear_x=shear_x, shear_y=shear_y, pressure=pressure)
        return spline_onto(r.delta_m, xs, ys, x_m, y_m), r

    def to_dict(self) -> dict:
        """The meshes (SI), for the run's records."""
        return {"dofs_block": self.dofs[0], "dofs_reference": self.dofs[1],
                "fine_cell_m": self.fine_cell_m, "fine_extent_m": self.fine_extent_m,
                "growth": self.growth, "padding_thicknesses": self.padding,
                "build_s": self.build_s}


def memory_estimate(block: Block, fine_cell_m: float, fine_extent_m: float,
                    growth: float = 1.5, padding: float = PADDING_THICKNESSES):
    """Peak memory of :class:`FiniteBlockCorrection` (both meshes, counted from their axes:
    nothing allocated), an :class:`~pipeline.budget.Estimate`."""
    sizes = [MeshSize.of_axes(*(a.size for a in half_block_axes(
        block, fine_cell_m, fine_extent_m, growth, pad))) for pad in
        (0.0, padding * block.thickness_m)]
    total = MeshSize(*(sum(getattr(s, k) for s in sizes) for k in ("nodes", "tets", "dofs")))
    b = block
    return mesh_memory_estimate(
        total, BYTES_PER_TET,
        f"finite_block's two meshes, fine_cell_m = {fine_cell_m:g} m over "
        f"{fine_extent_m:g} m of a {1e3 * b.length_m:g} × {1e3 * b.width_m:g} × "
        f"{1e3 * b.thickness_m:g} mm block and its reference {padding:g} thicknesses wider")


__all__ = ["FiniteBlockCorrection", "FiniteBlockResponse", "PADDING_THICKNESSES",
           "half_block_axes", "memory_estimate"]
