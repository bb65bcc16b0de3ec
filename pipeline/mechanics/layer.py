"""The finite PDMS block as a finite-element model (scikit-fem): the check of the analytic
surface operators the inversion uses.

Geometry: a block of ``length_m`` (along sliding, x) × ``width_m`` (y) × ``thickness_m`` (z),
its base z = 0 bonded to the rigid stage, its sides free, its top z = h loaded by the contact
tractions about the centre.  The loads the inversion meets are either even in x and y (the
Hertz pressure) or a shear along x that is even in x and y; each is solved on a quarter of the
block with the matching symmetry planes:

- ``pressure``: u_x = 0 on x = 0, u_y = 0 on y = 0;
- ``shear_x``: u_y = u_z = 0 on x = 0 (the response is antisymmetric there), u_y = 0 on y = 0.

Discretisation: Taylor–Hood P2–P1 tetrahedra (displacement and pressure fields), which stays
free of volumetric locking up to and including ν = 0.5 — linear tetrahedra give 10–20 % of
the displacement at ν = 0.4999 (docs/physics.md §2).  The mesh is a tensor product of graded axes:
a uniform ``fine_cell_m`` over the field of view, growing geometrically to the block's sides
and base.  One factorisation (SciPy's SuperLU) or one multigrid hierarchy (PyAMG, for large meshes:
:mod:`pipeline.mechanics.solvers`) serves every load of a symmetry.

Conventions as in :mod:`pipeline.mechanics.greens`: traction (t_x, t_y, p) on the rubber, p > 0
pressing into it; u_z > 0 into the body.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import bmat

Load = Callable[[NDArray, NDArray], NDArray]  # (x, y) ↦ traction component, Pa


@dataclass(frozen=True)
class Block:
    """The rubber block: dimensions (m) and elastic constants (Pa, −)."""

    length_m: float
    width_m: float
    thickness_m: float
    youngs_modulus_Pa: float
    poisson_ratio: float

    def __post_init__(self) -> None:
        if min(self.length_m, self.width_m, self.thickness_m) <= 0:
            raise ValueError("block dimensions must be > 0")
        if not 0.0 < self.poisson_ratio <= 0.5:  # the mixed form needs λ > 0
            raise ValueError("poisson_ratio must be in (0, 0.5]")

    @classmethod
    def of_substrate(cls, substrate) -> Block:
        """The block of a scene's ``[substrate]`` table (its length, width, thickness, E, ν)."""
        return cls(substrate.length_m, substrate.width_m, substrate.thickness_m,
                   substrate.youngs_modulus_Pa, substrate.poisson_ratio)


def graded_axis(extent_m: float, fine_cell_m: float, fine_extent_m: float,
                growth: float = 1.5) -> NDArray[np.float64]:
    """Nodes from 0 to ``extent_m``: cells of ``fine_cell_m`` up to ``fine_extent_m``, then
    each cell ``growth`` times the previous one (the last one stretched to end on the
    extent)."""
    fine_extent_m = min(fine_extent_m, extent_m)
    n_fine = max(1, int(round(fine_extent_m / fine_cell_m)))
    # a whole number of cells rounded past the extent ends on it instead (the block's size
    # is the block's, not the mesh's)
    end = min(n_fine * fine_cell_m, extent_m)
    return _continued(np.linspace(0.0, end, n_fine + 1), extent_m, growth)


def surface_load(mesh, element, top_z_m: float, *, shear_x: Load | None = None,
                 shear_y: Load | None = None, pressure: Load | None = None) -> NDArray:
    """Nodal forces (N) on the displacement dofs of tractions (Pa) on the top face z =
    ``top_z_m``: shears along x and y, and a pressure pushing along −z (into the block)."""
    from skfem import FacetBasis, LinearForm

    top = mesh.facets_satisfying(lambda x: np.isclose(x[2], top_z_m))
    fb = FacetBasis(mesh, element, facets=top, intorder=8)

    @LinearForm
    def traction(v, w):
        X, Y = w.x[0], w.x[1]
        out = 0.0 * X
        if shear_x is not None:
            out = out + shear_x(X, Y) * v[0]
        if shear_y is not None:
            out = out + shear_y(X, Y) * v[1]
        if pressure is not None:
            out = out - pressure(X, Y) * v[2]
        return out

    return traction.assemble(fb)


def _components(basis) -> NDArray[np.int64]:
    """The component (0, 1, 2) of each dof of a vector basis."""
    out = np.zeros(basis.N, np.int64)
    for c, ix in enumerate(basis.split_indices()):
        out[ix] = c
    return out


def block_axes(block: Block, fine_cell_m: float, fine_extent_m: float, growth: float,
               extend: float = 1.0) -> tuple[NDArray, NDArray, NDArray]:
    """The quarter block's mesh axes: x ∈ [0, L/2], y ∈ [0, W/2] and z ∈ [0, h] (the top at
    z = h, fine there), each graded from ``fine_cell_m`` over ``fine_extent_m``; with
    ``extend`` > 1 continued to a block that many times larger (the top at extend × h)."""
    if extend < 1.0:
        raise ValueError(f"extend must be >= 1, got {extend}")
    x, y, depth = (_continued(graded_axis(d, fine_cell_m, fine_extent_m, growth), d * extend,
                              growth)
                   for d in (block.length_m / 2, block.width_m / 2, block.thickness_m))
    z = depth[-1] - depth[::-1]  # fine at the top surface
    z[0] = 0.0
    return x, y, z


def check_inside(block: Block, x_m: NDArray, y_m: NDArray, effect: str,
                 what: str = "the field") -> None:
    """Refuse a grid (1-D axes, m, about the apex) that reaches past the block, for the
    finite-element correction of ``effect``; ``what`` says which grid it is.

    Raises
    ------
    InputError
        The grid's size, the block's and the smallest block that holds the grid named.
    """
    from pipeline.errors import InputError

    half_x = max(abs(x_m[0]), abs(x_m[-1]))
    half_y = max(abs(y_m[0]), abs(y_m[-1]))
    if half_x > block.length_m / 2 or half_y > block.width_m / 2:
        raise InputError(
            f"{effect}: {what} ({1e3 * (x_m[-1] - x_m[0]):.3g} × "
            f"{1e3 * (y_m[-1] - y_m[0]):.3g} mm about the apex) reaches past the block "
            f"([substrate] length_m = {block.length_m:g}, width_m = {block.width_m:g}): the "
            f"block must be at least {2 * half_x:.3g} × {2 * half_y:.3g} m (the values are in "
            "metres)")


def probe_axes(x_m: NDArray, y_m: NDArray, step_m: float) -> tuple[NDArray, NDArray]:
    """Axes spanning the grid ``x_m`` × ``y_m`` (1-D, m) at most ``step_m`` apart: where a
    finite-element surface field is probed before :func:`spline_onto` carries it to the
    grid (the mesh's resolution, not the grid's, limits such a field)."""
    return tuple(np.linspace(v[0], v[-1], max(4, int(np.ceil((v[-1] - v[0]) / step_m)) + 1))
                 for v in (x_m, y_m))


def spline_onto(values: NDArray, xs: NDArray, ys: NDArray, x_m: NDArray,
                y_m: NDArray) -> NDArray:
    """(k, ny, nx) bicubic splines of ``values`` (k, ys.size, xs.size) on the grid."""
    from scipy import interpolate

    return np.stack([interpolate.RectBivariateSpline(ys, xs, v)(y_m, x_m) for v in values])


@dataclass(frozen=True)
class MeshSize:
    """The size of a block's tensor tetrahedral mesh, counted from its axes before it is
    built: nodes, tetrahedra (6 a hexahedron, as ``MeshTet.init_tensor`` splits them), and
    the Taylor–Hood unknowns (P2 displacement on nodes and edges, P1 pressure on nodes)."""

    nodes: int
    tets: int
    dofs: int

    @classmethod
    def of_axes(cls, nx: int, ny: int, nz: int) -> MeshSize:
        hexes = (nx - 1) * (ny - 1) * (nz - 1)
        edges = ((nx - 1) * ny * nz + nx * (ny - 1) * nz + nx * ny * (nz - 1)  # axis-aligned
                 + (nx - 1) * (ny - 1) * nz + (nx - 1) * ny * (nz - 1)
                 + nx * (ny - 1) * (nz - 1)  # a diagonal on every face
                 + hexes)  # and one through every hexahedron
        nodes = nx * ny * nz
        return cls(nodes=nodes, tets=6 * hexes, dofs=3 * (nodes + edges) + nodes)

    @classmethod
    def of_mesh(cls, mesh) -> MeshSize:
        """The size of a built tetrahedral mesh (a refined one included)."""
        nodes = int(mesh.p.shape[1])
        return cls(nodes=nodes, tets=int(mesh.t.shape[1]),
                   dofs=3 * (nodes + int(mesh.edges.shape[1])) + nodes)


def mesh_memory_estimate(size: MeshSize, bytes_per_tet: float, what: str):
    """The peak memory of building and solving a mesh of ``size``
    (:class:`~pipeline.budget.Estimate`), from the bytes a tetrahedron costs (measured)."""
    from pipeline.budget import Estimate

    return Estimate("finite-element", bytes_per_tet * size.tets,
                    f"{what} ({size.tets} tetrahedra, {size.dofs} unknowns)")


#: Peak memory a tetrahedron of :class:`LayerModel` costs (the P2 basis at quadrature order 4,
#: the assembly's local matrices, the factorisation or the multigrid hierarchy): 68 kB at 1.5k
#: tetrahedra (SuperLU), 54 kB at 8.7k (multigrid), above the ~80 MB the imports take; measured
#: on 2026-12-20 from the peak resident size of one build and solve (within 2× is all a guard
#: against a unit typo needs).
LINEAR_BYTES_PER_TET = 64e3


def _mesh_driver(model) -> str:
    b = model.block
    return (f"fine_cell_m = {model.fine_cell_m:g} m over {model.fine_extent_m:g} m of a "
            f"{1e3 * b.length_m:g} × {1e3 * b.width_m:g} × {1e3 * b.thickness_m:g} mm block")


def _continued(nodes: NDArray, extent_m: float, growth: float) -> NDArray[np.float64]:
    """``nodes`` continued to ``extent_m`` with cells growing by ``growth`` (unchanged when the
    extent is already reached)."""
    out = list(nodes)
    h = out[-1] - out[-2]
    while out[-1] < extent_m * (1 - 1e-9):
        h *= growth
        nxt = out[-1] + h
        if extent_m - nxt < 0.5 * h * growth:
            nxt = extent_m
        out.append(min(nxt, extent_m))
    return np.array(out)


@dataclass(frozen=True)
class SurfaceResponse:
    """FE surface displacement (u_x, u_y, u_z) at points of the top surface, m.

    Attributes
    ----------
    x_m, y_m
        The points (any shape, broadcast together), m.
    u_m
        (3, *shape) displacement, u_z > 0 into the rubber, m.
    dofs
        Number of unknowns of the system solved.
    wall_time_s
        Assembly (first use) plus solve, s.
    """

    x_m: NDArray
    y_m: NDArray
    u_m: NDArray
    dofs: int
    wall_time_s: float


def linear_saddle(basis_u, basis_p, youngs_modulus_Pa: float, poisson_ratio: float):
    """The linear elastic block's mixed system on Taylor–Hood bases: (K, M_p, μ).

    σ = 2μ ε(u) + p I with p = λ div u gives [A Bᵀ; B −M_p/λ] [u; p] = [f; 0] (A the
    2μ ε:ε form, B the divergence, M_p the pressure mass; 1/λ = 0 at ν = 0.5, exact
    incompressibility).  Returns K (CSC), M_p (CSR) and μ (Pa), all dofs (none fixed).
    """
    from skfem import BilinearForm
    from skfem.helpers import ddot, div, sym_grad

    E, nu = youngs_modulus_Pa, poisson_ratio
    mu = E / (2 * (1 + nu))
    inv_lam = (1 - 2 * nu) * (1 + nu) / (E * nu)

    @BilinearForm
    def stiffness(u, v, w):
        return 2 * mu * ddot(sym_grad(u), sym_grad(v))

    @BilinearForm
    def divergence(u, q, w):
        return div(u) * q

    @BilinearForm
    def mass(p, q, w):
        return p * q

    A = stiffness.assemble(basis_u)
    B = divergence.assemble(basis_u, basis_p)
    M = mass.assemble(basis_p).tocsr()
    return bmat([[A, B.T], [B, -M * inv_lam]], format="csc"), M, mu


@dataclass
class LayerModel:
    """Quarter-block Taylor–Hood model of a :class:`Block`.

    Parameters
    ----------
    block
        The block.
    fine_cell_m
        Element size over the field of view (top surface, |x|, |y| ≤ ``fine_extent_m``, and
        the same depth into the block).
    fine_extent_m
        Half-width of the finely meshed window, m.
    growth
        Ratio of neighbouring element sizes outside the window.
    extend
        Mesh a block ``extend`` times larger in every direction whose mesh *is* the block's
        inside it, continued by the same growth: a reference that a finite block's response
        can be differenced against, so the discretisation error under the load cancels.
    solver
        ``auto``, ``direct`` or ``amg`` (:func:`pipeline.mechanics.solvers.saddle_solver`).
    max_memory
        Memory budget (bytes or a size such as ``"8GB"``; default half the machine's): a mesh
        estimated over it (:data:`LINEAR_BYTES_PER_TET` a tetrahedron) is refused (an
        InputError naming the estimate) before it is built.
    """

    block: Block
    fine_cell_m: float
    fine_extent_m: float
    growth: float = 1.5
    extend: float = 1.0
    solver: str = "auto"
    max_memory: str | float | None = field(default=None, repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        from skfem import Basis, ElementTetP1, ElementTetP2, ElementVector, MeshTet

        from pipeline.budget import budget_bytes, check

        b = self.block
        t0 = time.perf_counter()
        x, y, z = block_axes(b, self.fine_cell_m, self.fine_extent_m, self.growth, self.extend)
        # refused before anything is allocated: a cell in µm where mm was meant is 10⁹ times
        # the tetrahedra
        check([mesh_memory_estimate(MeshSize.of_axes(x.size, y.size, z.size),
                                    LINEAR_BYTES_PER_TET, _mesh_driver(self))],
              budget_bytes(self.max_memory), "the linear block model")
        self.top_z_m = float(z[-1])
        self.mesh = MeshTet.init_tensor(x, y, z)
        self.basis_u = Basis(self.mesh, ElementVector(ElementTetP2()), intorder=4)
        self.basis_p = Basis(self.mesh, ElementTetP1(), intorder=4)
        self._assemble()
        self.assembly_s = time.perf_counter() - t0

    @property
    def dofs(self) -> int:
        """Unknowns (displacement + pressure)."""
        return self.basis_u.N + self.basis_p.N

    def _assemble(self) -> None:
        self._K, self._M, self._mu = linear_saddle(self.basis_u, self.basis_p,
                                                   self.block.youngs_modulus_Pa,
                                                   self.block.poisson_ratio)

    def _fixed(self, symmetry: str) -> NDArray[np.int64]:
        bu = self.basis_u
        base = bu.get_dofs(lambda x: np.isclose(x[2], 0.0)).all()
        on_x0 = bu.get_dofs(lambda x: np.isclose(x[0], 0.0))
        on_y0 = bu.get_dofs(lambda x: np.isclose(x[1], 0.0))
        if symmetry == "pressure":
            sym = [on_x0.all("u^1"), on_y0.all("u^2")]
        elif symmetry == "shear_x":
            sym = [on_x0.all("u^2"), on_x0.all("u^3"), on_y0.all("u^2")]
        elif symmetry == "shear_y":  # the shear_x case with x and y swapped
            sym = [on_y0.all("u^1"), on_y0.all("u^3"), on_x0.all("u^1")]
        else:
            raise ValueError("symmetry must be 'pressure', 'shear_x' or 'shear_y', got "
                             f"{symmetry!r}")
        return np.unique(np.concatenate([base, *sym]))

    def _factor(self, symmetry: str):
        if symmetry not in self._cache:
            from pipeline.mechanics.solvers import saddle_solver

            fixed = self._fixed(symmetry)
            free = np.setdiff1d(np.arange(self.dofs), fixed)
            K = self._K[free][:, free]
            bu = self.basis_u
            fu = free[free < bu.N]
            self._cache[symmetry] = (free, saddle_solver(
                K, fu.size, shear_modulus_Pa=self._mu, method=self.solver,
                pressure_mass=self._M[free[free >= bu.N] - bu.N][:, free[free >= bu.N] - bu.N],
                points=bu.doflocs[:, fu], component=_components(bu)[fu]))
        return self._cache[symmetry]

    def _load_vector(self, shear_x: Load | None, pressure: Load | None,
                     shear_y: Load | None = None) -> NDArray:
        f = np.zeros(self.dofs)
        f[:self.basis_u.N] = surface_load(self.mesh, self.basis_u.elem, self.top_z_m,
                                          shear_x=shear_x, shear_y=shear_y, pressure=pressure)
        return f

    def solve(self, x_m: NDArray, y_m: NDArray, *, shear_x: Load | None = None,
              pressure: Load | None = None, shear_y: Load | None = None) -> SurfaceResponse:
        """Surface displacement at (x_m, y_m) (x, y ≥ 0: the quarter) under a load even in x and
        y: a shear along x (``shear_x``), along y (``shear_y``) or a pressure (``pressure``),
        one at a time."""
        given = {"shear_x": shear_x, "shear_y": shear_y, "pressure": pressure}
        if sum(v is not None for v in given.values()) != 1:
            raise ValueError("give exactly one of shear_x, shear_y and pressure")
        t0 = time.perf_counter()
        symmetry = next(k for k, v in given.items() if v is not None)
        free, lu = self._factor(symmetry)
        f = self._load_vector(shear_x, pressure, shear_y)
        sol = np.zeros(self.dofs)
        sol[free] = lu(f[free])
        X, Y = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
        pts = np.vstack([X.ravel(), Y.ravel(), np.full(X.size, self.top_z_m)])
        # probes: rows component-major (u_x at every point, then u_y, then u_z)
        u = (self.basis_u.probes(pts) @ sol[:self.basis_u.N]).reshape(3, *X.shape)
        u[2] *= -1.0  # the project's u_z is positive into the rubber
        return SurfaceResponse(x_m=X, y_m=Y, u_m=u, dofs=len(free),
                               wall_time_s=time.perf_counter() - t0)


def analytic_response(x_m: NDArray, y_m: NDArray, block: Block, *, shear_x: Load | None = None,
                      pressure: Load | None = None, extent_m: float, cell_m: float,
                      layer: bool = True) -> NDArray:
    """The analytic surface displacement (3, *shape) at (x_m, y_m) under the same loads: exact
    cell integrals of the half-space kernel over cells of ``cell_m`` covering |x|, |y| ≤
    ``extent_m``, plus the bonded-layer correction of an infinite layer of the block's
    thickness when ``layer``."""
    from pipeline.mechanics.greens import cell_kernel

    n = int(np.ceil(extent_m / cell_m))
    c = (np.arange(-n, n) + 0.5) * cell_m
    CX, CY = np.meshgrid(c, c)
    col = 0 if shear_x is not None else 2
    load = (shear_x if shear_x is not None else pressure)(CX, CY)
    keep = load != 0
    cx, cy, q = CX[keep], CY[keep], load[keep]
    X, Y = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
    E, nu, h = block.youngs_modulus_Pa, block.poisson_ratio, block.thickness_m
    DX = X.ravel()[:, None] - cx[None, :]  # (points, cells): one kernel call for all
    DY = Y.ravel()[:, None] - cy[None, :]
    K = cell_kernel(DX, DY, cell_m, E, nu, h if layer else None)[:, col]
    out = K @ q
    return out.reshape(3, *X.shape)


def disc(value_Pa: float, radius_m: float) -> Load:
    """A uniform traction on a disc about the origin."""
    return lambda x, y: np.where(x * x + y * y <= radius_m**2, value_Pa, 0.0)


def hertz(peak_Pa: float, radius_m: float) -> Load:
    """The Hertz pressure p0 √(1 − r²/a²)."""
    return lambda x, y: peak_Pa * np.sqrt(np.clip(1.0 - (x * x + y * y) / radius_m**2, 0, None))


__all__ = ["Block", "LayerModel", "SurfaceResponse", "analytic_response", "disc", "graded_axis",
           "hertz", "check_inside", "linear_saddle", "probe_axes", "spline_onto"]
