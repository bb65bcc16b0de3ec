"""The pressure from the lens inside the contact, and the normal–tangential coupling of a finite
layer or a compressible rubber (the pressure's lateral displacement, the shear's normal one)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft
from scipy.sparse.linalg import LinearOperator, cg

from pipeline.errors import InputError
from pipeline.inversion.operators import surface_kernel
from pipeline.mechanics.greens import fourier_tensor


@dataclass(frozen=True)
class PressureSolution:
    """Result of :func:`pressure_from_lens`.

    Attributes
    ----------
    pressure_Pa
        Pressure on the grid, 2-D [y, x], Pa (zero outside the contact).
    indentation_m
        Rigid approach δ of the lens, m.
    iterations
        CG iterations (two solves).
    min_pressure_Pa
        Smallest pressure inside the contact: negative means the contact given is larger
        than the lens can press (tension at its edge).
    """

    pressure_Pa: NDArray
    indentation_m: float
    iterations: int
    min_pressure_Pa: float


def pressure_from_lens(x_m: NDArray, y_m: NDArray, contact: NDArray[np.bool_],
                       lens_radius_m: float, normal_force_N: float, youngs_modulus_Pa: float,
                       poisson_ratio: float, center_m: tuple[float, float] = (0.0, 0.0),
                       tol: float = 1e-10, thickness_m: float | None = None,
                       uz_other_m: NDArray | None = None) -> PressureSolution:
    """Contact pressure from the lens geometry inside a measured contact region.

    Inside the contact the rubber surface follows the rigid lens, u_z = δ − r²/2R; outside it
    is free.  With the half-space's normal compliance K_zz (exact cell integrals) the pressure
    on the contact cells solves K p − δ = −r²/2R with Σ p dA = F_N.  Two CG solves
    (K p₁ = 1, K p₂ = −r²/2R) and p = p₂ + δ p₁ with δ from the load.  For a circular contact
    of the Hertz radius this is the Hertz pressure; a contact region measured larger or
    smaller than the lens can make shows as negative pressure at the edge (``min_pressure_Pa``)
    or a pressure that does not vanish there.

    ``uz_other_m`` (2-D, m), when given, is a normal displacement caused by other loads (the
    shear on a finite layer), which the pressure need not produce.

    Raises
    ------
    InputError
        An empty contact region or a non-positive load.
    """
    n = int(contact.sum())
    if n == 0:
        raise InputError("the contact region is empty")
    if normal_force_N <= 0:
        raise InputError(f"the normal force must be > 0, got {normal_force_N:g} N")
    d = float(x_m[1] - x_m[0])
    ny, nx = contact.shape
    kzz = surface_kernel((ny, nx), d, youngs_modulus_Pa, poisson_ratio, thickness_m)[2, 2]
    # sources and targets both lie in the contact's bounding box: offsets within ±(s − 1)
    rows, cols = np.nonzero(contact.any(axis=1))[0], np.nonzero(contact.any(axis=0))[0]
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    inside = contact[box]
    sy, sx = inside.shape
    ks = kzz[ny - sy:ny + sy - 1, nx - sx:nx + sx - 1]
    fshape = (sfft.next_fast_len(2 * sy - 1, real=True), sfft.next_fast_len(2 * sx - 1, real=True))
    K = sfft.rfft2(ks, fshape)

    def apply(p):
        f = np.zeros((sy, sx))
        f[inside] = p
        full = sfft.irfft2(K * sfft.rfft2(f, fshape), fshape)
        return full[sy - 1:2 * sy - 1, sx - 1:2 * sx - 1][inside]

    A = LinearOperator((n, n), matvec=apply, dtype=float)
    X, Y = np.meshgrid(x_m, y_m)
    r2 = ((X - center_m[0]) ** 2 + (Y - center_m[1]) ** 2)[contact]
    count = [0]

    def cb(_):
        count[0] += 1

    p1, _ = cg(A, np.ones(n), rtol=tol, maxiter=5000, callback=cb)
    shape_rhs = -r2 / (2.0 * lens_radius_m)
    if uz_other_m is not None:  # what the shear already indents: the pressure makes the rest
        shape_rhs = shape_rhs - uz_other_m[contact]
    p2, _ = cg(A, shape_rhs, rtol=tol, maxiter=5000, callback=cb)
    dA = d * d
    delta = (normal_force_N / dA - p2.sum()) / p1.sum()
    p = p2 + delta * p1
    out = np.zeros((ny, nx))
    out[contact] = p
    return PressureSolution(pressure_Pa=out, indentation_m=float(delta), iterations=count[0],
                            min_pressure_Pa=float(p.min()))


def _uz_from_shear(x_m, y_m, tx, ty, E, nu, h):
    """Normal displacement (into the rubber) of shear maps on the traction grid, aperiodic."""
    ny, nx = tx.shape
    K = surface_kernel((ny, nx), float(x_m[1] - x_m[0]), E, nu, h)
    L = (sfft.next_fast_len(3 * ny - 2, real=True), sfft.next_fast_len(3 * nx - 2, real=True))
    acc = sfft.rfft2(K[2, 0], L) * sfft.rfft2(tx, L) + sfft.rfft2(K[2, 1], L) * sfft.rfft2(ty, L)
    return sfft.irfft2(acc, L)[ny - 1:2 * ny - 1, nx - 1:2 * nx - 1]


def _fourier_coupling(x_m, y_m, p, E, nu, h, lateral=None):
    """Lateral displacement of a pressure map on the traction grid, Fourier (draft path):
    through the substrate's normal–tangential coupling and, with ``lateral`` (2, ny, nx),
    Pa, through that lateral part of the pressure's traction (a lens pressing along its
    normal)."""
    ny, nx = p.shape
    D = float(x_m[1] - x_m[0])
    KX, KY = np.meshgrid(2 * np.pi * sfft.rfftfreq(2 * nx, D),
                         2 * np.pi * sfft.fftfreq(2 * ny, D))
    G = fourier_tensor(KX, KY, E, nu, h)
    P = sfft.rfft2(p, (2 * ny, 2 * nx))
    Q = [0.0, 0.0] if lateral is None else [sfft.rfft2(q, (2 * ny, 2 * nx)) for q in lateral]
    return [sfft.irfft2(G[c, 2] * P + G[c, 0] * Q[0] + G[c, 1] * Q[1],
                        (2 * ny, 2 * nx))[:ny, :nx] for c in range(2)]
