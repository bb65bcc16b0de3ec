"""The forward operators of the inversion: the surface kernel over a grid's offsets, the traction
grid (blocks of displacement cells), the support, and the aperiodic shear operator applied by
zero-padded FFT convolution (docs/physics.md §2)."""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft

from pipeline.mechanics.greens import cell_kernel


@functools.lru_cache(maxsize=4)
def surface_kernel(shape: tuple[int, int], cell_m: float, youngs_modulus_Pa: float,
                   poisson_ratio: float, thickness_m: float | None = None) -> NDArray:
    """Cell kernel (3, 3, 2ny − 1, 2nx − 1) over every offset of a grid: the exact half-space
    cell integrals, plus the smooth bonded-layer correction for a finite ``thickness_m``.

    Cached (the pressure, the coupling and the shear operator of one inversion share it) and
    returned read-only."""
    ny, nx = shape
    oy = cell_m * np.arange(-(ny - 1), ny)
    ox = cell_m * np.arange(-(nx - 1), nx)
    OX, OY = np.meshgrid(ox, oy)
    K = cell_kernel(OX, OY, cell_m, youngs_modulus_Pa, poisson_ratio, thickness_m)
    K.flags.writeable = False
    return K


#: Step of the central differences that give the kernel's gradient, in cells: the observer
#: points lie half a cell or more from any source cell's edge, where the cell kernel is
#: smooth, so the difference's relative error is ~(2 × this)² / 6 ≈ 1e-4.
GRADIENT_STEP_CELLS = 0.01


@functools.lru_cache(maxsize=2)
def surface_kernel_gradient(shape: tuple[int, int], cell_m: float, youngs_modulus_Pa: float,
                            poisson_ratio: float, thickness_m: float | None = None) -> NDArray:
    """The lateral rows of :func:`surface_kernel` differentiated in the observer's position:
    (2, 2, 3, 2ny − 1, 2nx − 1) for (∂/∂x, ∂/∂y) of (u_x, u_y) per traction (x, y, z), 1/Pa.

    Central differences of the analytic cell kernel (:data:`GRADIENT_STEP_CELLS`).  Cached and
    returned read-only."""
    ny, nx = shape
    oy = cell_m * np.arange(-(ny - 1), ny)
    ox = cell_m * np.arange(-(nx - 1), nx)
    OX, OY = np.meshgrid(ox, oy)
    h = GRADIENT_STEP_CELLS * cell_m
    out = np.empty((2, 2, 3, *OX.shape))
    for k, (ex, ey) in enumerate(((h, 0.0), (0.0, h))):
        plus = cell_kernel(OX + ex, OY + ey, cell_m, youngs_modulus_Pa, poisson_ratio,
                           thickness_m)[:2]
        minus = cell_kernel(OX - ex, OY - ey, cell_m, youngs_modulus_Pa, poisson_ratio,
                            thickness_m)[:2]
        out[k] = (plus - minus) / (2 * h)
    out.flags.writeable = False
    return out


def traction_grid(x_m: NDArray, y_m: NDArray, factor: int) -> tuple[NDArray, NDArray]:
    """Centres of the traction cells: blocks of ``factor`` × ``factor`` displacement cells
    (a trailing row or column that does not fill a block carries no traction cell)."""
    if factor < 1:
        raise ValueError("factor must be >= 1")
    nx, ny = x_m.size // factor, y_m.size // factor
    xc = x_m[:nx * factor].reshape(nx, factor).mean(axis=1)
    yc = y_m[:ny * factor].reshape(ny, factor).mean(axis=1)
    return xc, yc


class ShearOperator:
    """Lateral displacement on the displacement grid from tractions on a traction support.

    The tractions are uniform on each traction cell (``factor`` × ``factor`` displacement
    cells), so the operator is the displacement grid's exact cell kernel applied to the
    piecewise-constant field: no approximation beyond the cell integrals.  Convolutions are
    zero-padded FFTs over the support's bounding box only (size n + s − 1 per axis).

    Parameters
    ----------
    x_m, y_m
        Cell centres of the displacement grid (uniform, same spacing), m.
    support
        Traction cells that may carry traction, 2-D bool on :func:`traction_grid`'s grid.
    factor
        Traction cell size in displacement cells.
    youngs_modulus_Pa, poisson_ratio
        E (Pa) and ν of the rubber.
    thickness_m
        Bonded layer thickness, m; ``None`` for a half-space.
    offsets_m
        Where in each displacement cell the data are stated, relative to its centre,
        (2, ny, nx), m (:attr:`~pipeline.displacement.DisplacementField.sample_offset_m`;
        NaN, for an empty cell, reads as 0); ``None``: at the centres.  The displacement
        there is the centre's plus the kernel's exact gradient times the offset: to first
        order, which on a shear disc's edge — the field's sharpest bend — leaves 0.1–0.2 µm
        rms at offsets up to 10 µm where the centre's value differs by 3 µm (a disc of
        0.4 MPa on 40 µm traction cells, against the cell kernel evaluated at the offset
        points).  Each product costs two more inverse transforms per component.
    """

    def __init__(self, x_m: NDArray, y_m: NDArray, support: NDArray[np.bool_], factor: int,
                 youngs_modulus_Pa: float, poisson_ratio: float,
                 thickness_m: float | None = None, offsets_m: NDArray | None = None) -> None:
        d = float(x_m[1] - x_m[0])
        self.cell_m = d
        self.factor = f = int(factor)
        self.traction_cell_m = f * d
        self.shape = (y_m.size, x_m.size)
        self.x_m, self.y_m = traction_grid(x_m, y_m, f)
        if support.shape != (self.y_m.size, self.x_m.size):
            raise ValueError(f"support has shape {support.shape}, the traction grid is "
                             f"{(self.y_m.size, self.x_m.size)}")
        self.support = support
        self.n = int(support.sum())
        ny, nx = self.shape
        rows, cols = np.nonzero(support.any(axis=1))[0], np.nonzero(support.any(axis=0))[0]
        if self.n == 0:
            rows = cols = np.array([0])
        self._box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        self._box_support = support[self._box]
        r0, c0 = rows[0] * f, cols[0] * f
        sy, sx = (rows[-1] + 1 - rows[0]) * f, (cols[-1] + 1 - cols[0]) * f
        self._s = (sy, sx)
        self._L = (sfft.next_fast_len(ny + sy - 1, real=True),
                   sfft.next_fast_len(nx + sx - 1, real=True))
        K = surface_kernel(self.shape, d, youngs_modulus_Pa, poisson_ratio, thickness_m)
        # offsets i − j for outputs i of the grid and sources j of the box
        window = (slice(ny - r0 - sy, 2 * ny - 1 - r0), slice(nx - c0 - sx, 2 * nx - 1 - c0))
        ks = K[:2, :, window[0], window[1]]
        self._K = [[sfft.rfft2(ks[i, j], self._L) for j in range(3)] for i in range(2)]
        self.offsets_m: NDArray | None = None
        self._G: list = []
        if offsets_m is not None:
            offsets_m = np.asarray(offsets_m, float)
            if offsets_m.shape != (2, *self.shape):
                raise ValueError(f"offsets_m has shape {offsets_m.shape}, expected "
                                 f"{(2, *self.shape)}")
            self.offsets_m = np.nan_to_num(offsets_m)
            G = surface_kernel_gradient(self.shape, d, youngs_modulus_Pa, poisson_ratio,
                                        thickness_m)
            self._G = [[[sfft.rfft2(G[k, i, j, window[0], window[1]], self._L)
                         for j in range(3)] for i in range(2)] for k in range(2)]

    def _prolong(self, t: NDArray) -> NDArray:
        f = self.factor
        box = np.zeros((t.shape[0], *self._box_support.shape))
        box[:, self._box_support] = t
        return np.repeat(np.repeat(box, f, axis=1), f, axis=2)

    def _restrict(self, fine: NDArray) -> NDArray:
        f = self.factor
        by, bx = self._box_support.shape
        blocks = fine.reshape(fine.shape[0], by, f, bx, f).sum(axis=(2, 4))
        return blocks[:, self._box_support]

    def _convolve(self, sources: list[NDArray], columns: tuple[int, ...],
                  centres: bool = False) -> NDArray:
        ny, nx = self.shape
        sy, sx = self._s
        F = [sfft.rfft2(s, self._L) for s in sources]
        out = np.empty((2, ny, nx))
        crop = (slice(sy - 1, sy - 1 + ny), slice(sx - 1, sx - 1 + nx))
        for i in range(2):
            acc = sum(self._K[i][j] * Fj for j, Fj in zip(columns, F, strict=True))
            out[i] = sfft.irfft2(acc, self._L)[crop]
            for k, G in enumerate([] if centres else self._G):  # u(c + δ) ≈ u(c) + δ·∇u
                acc = sum(G[i][j] * Fj for j, Fj in zip(columns, F, strict=True))
                out[i] += self.offsets_m[k] * sfft.irfft2(acc, self._L)[crop]
        return out

    def apply(self, t: NDArray, centres: bool = False) -> NDArray:
        """u (2, ny, nx), m, from support tractions t (2, n), Pa: where the data are stated
        (``offsets_m``), or at the cells' centres with ``centres``."""
        fine = self._prolong(t)
        return self._convolve([fine[0], fine[1]], (0, 1), centres)

    def adjoint(self, u: NDArray, centres: bool = False) -> NDArray:
        """Kᵀ u on the support, (2, n), for u (2, ny, nx): the adjoint of :meth:`apply` (with
        the same ``centres``)."""
        ny, nx = self.shape
        sy, sx = self._s

        def transform(v: NDArray) -> NDArray:
            pad = np.zeros(self._L)
            pad[sy - 1:sy - 1 + ny, sx - 1:sx - 1 + nx] = v
            return sfft.rfft2(pad)

        U = [transform(u[c]) for c in range(2)]
        # the offsets' part: Σ_k G_kᵀ (δ_k u)
        V = [[transform(self.offsets_m[k] * u[c]) for c in range(2)]
             for k in range(0 if centres else len(self._G))]
        fine = np.empty((2, sy, sx))
        for j in range(2):
            acc = np.conj(self._K[0][j]) * U[0] + np.conj(self._K[1][j]) * U[1]
            for G, Vk in zip(self._G[:len(V)], V, strict=True):
                acc = acc + np.conj(G[0][j]) * Vk[0] + np.conj(G[1][j]) * Vk[1]
            fine[j] = sfft.irfft2(acc, self._L)[:sy, :sx]
        return self._restrict(fine)

    def from_pressure(self, p: NDArray, centres: bool = False) -> NDArray:
        """Lateral displacement (2, ny, nx), m, caused by a pressure p (n,) on the support, Pa
        (the normal–tangential coupling: zero on an incompressible half-space); where the
        data are stated, or at the centres with ``centres``."""
        fine = self._prolong(p[None])
        return self._convolve([fine[0]], (2,), centres)


def contact_support(x_m: NDArray, y_m: NDArray, radius_m: float, margin_m: float,
                    center_m: tuple[float, float] = (0.0, 0.0)) -> NDArray[np.bool_]:
    """Cells within ``radius_m + margin_m`` of the contact centre."""
    X, Y = np.meshgrid(x_m, y_m)
    return np.hypot(X - center_m[0], Y - center_m[1]) <= radius_m + margin_m
