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
    """

    def __init__(self, x_m: NDArray, y_m: NDArray, support: NDArray[np.bool_], factor: int,
                 youngs_modulus_Pa: float, poisson_ratio: float,
                 thickness_m: float | None = None) -> None:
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
        ks = K[:2, :, ny - r0 - sy:2 * ny - 1 - r0, nx - c0 - sx:2 * nx - 1 - c0]
        self._K = [[sfft.rfft2(ks[i, j], self._L) for j in range(3)] for i in range(2)]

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

    def _convolve(self, sources: list[NDArray], columns: tuple[int, ...]) -> NDArray:
        ny, nx = self.shape
        sy, sx = self._s
        F = [sfft.rfft2(s, self._L) for s in sources]
        out = np.empty((2, ny, nx))
        for i in range(2):
            acc = sum(self._K[i][j] * Fj for j, Fj in zip(columns, F, strict=True))
            out[i] = sfft.irfft2(acc, self._L)[sy - 1:sy - 1 + ny, sx - 1:sx - 1 + nx]
        return out

    def apply(self, t: NDArray) -> NDArray:
        """u (2, ny, nx), m, from support tractions t (2, n), Pa."""
        fine = self._prolong(t)
        return self._convolve([fine[0], fine[1]], (0, 1))

    def adjoint(self, u: NDArray) -> NDArray:
        """Kᵀ u on the support, (2, n), for u (2, ny, nx)."""
        ny, nx = self.shape
        sy, sx = self._s
        U = []
        for c in range(2):
            pad = np.zeros(self._L)
            pad[sy - 1:sy - 1 + ny, sx - 1:sx - 1 + nx] = u[c]
            U.append(sfft.rfft2(pad))
        fine = np.empty((2, sy, sx))
        for j in range(2):
            acc = np.conj(self._K[0][j]) * U[0] + np.conj(self._K[1][j]) * U[1]
            fine[j] = sfft.irfft2(acc, self._L)[:sy, :sx]
        return self._restrict(fine)

    def from_pressure(self, p: NDArray) -> NDArray:
        """Lateral displacement (2, ny, nx), m, caused by a pressure p (n,) on the support, Pa
        (the normal–tangential coupling: zero on an incompressible half-space)."""
        fine = self._prolong(p[None])
        return self._convolve([fine[0]], (2,))


def contact_support(x_m: NDArray, y_m: NDArray, radius_m: float, margin_m: float,
                    center_m: tuple[float, float] = (0.0, 0.0)) -> NDArray[np.bool_]:
    """Cells within ``radius_m + margin_m`` of the contact centre."""
    X, Y = np.meshgrid(x_m, y_m)
    return np.hypot(X - center_m[0], Y - center_m[1]) <= radius_m + margin_m
