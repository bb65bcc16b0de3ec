"""Regularised, aperiodic inversion of a lateral displacement field into shear tractions.

Status: the half-space paths of issue 4 — tangential tractions from the lateral field, and the
pressure from the lens geometry inside a contact region.  The finite-element layer model, the
normal–tangential coupling of a finite layer, posterior maps and the ``invert`` stage are not
built yet; see the README.

Model: u = K t + c on the cells that hold data, where t are the tractions (t_x, t_y) on the
*support* cells (the contact region and a margin), K is the exact cell-integrated
Boussinesq–Cerruti operator applied by zero-padded FFT convolution (so nothing is periodic and
the net force is not lost), and c is a free rigid offset per component (the field's absolute
zero is unknown).  Minimised:

    χ²(t, c) + λ Σ |t|² dA / (mean σ)² · …   with χ² = Σ_cells ((K t + c − u) / σ)²

solved by conjugate gradients on the normal equations (matrix-free).  The measured friction
force, when given, enters as one more observation with its own uncertainty.  λ is chosen by
the discrepancy principle, χ²(λ) = number of data, by bisection in log λ.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft
from scipy.sparse.linalg import LinearOperator, cg

from pipeline.errors import InputError
from pipeline.mechanics.greens import halfspace_cell_kernel


class HalfspaceShearOperator:
    """Displacement on a grid from tangential tractions on a support, aperiodic (FFT).

    Parameters
    ----------
    x_m, y_m
        Cell centres of the grid (uniform, same spacing), m.
    support
        Cells that may carry traction, 2-D bool [y, x].
    youngs_modulus_Pa, poisson_ratio
        E (Pa) and ν of the half-space.
    """

    def __init__(self, x_m: NDArray, y_m: NDArray, support: NDArray[np.bool_],
                 youngs_modulus_Pa: float, poisson_ratio: float) -> None:
        d = float(x_m[1] - x_m[0])
        self.cell_m = d
        self.shape = (y_m.size, x_m.size)
        self.support = support
        self.n = int(support.sum())
        ny, nx = self.shape
        oy = d * np.arange(-(ny - 1), ny)
        ox = d * np.arange(-(nx - 1), nx)
        OX, OY = np.meshgrid(ox, oy)
        K = halfspace_cell_kernel(OX, OY, d, youngs_modulus_Pa, poisson_ratio)[:2, :2]
        self._fshape = (sfft.next_fast_len(2 * ny - 1 + ny - 1),
                        sfft.next_fast_len(2 * nx - 1 + nx - 1))
        self._K = [[sfft.rfft2(K[i, j], self._fshape) for j in range(2)] for i in range(2)]
        # the adjoint of a convolution with K_ij is a correlation: kernel K_ji(−d)
        self._Kt = [[sfft.rfft2(K[j, i][::-1, ::-1], self._fshape) for j in range(2)]
                    for i in range(2)]
        # for the Jacobi preconditioner: correlations with the squared kernels
        self._K2t = [[sfft.rfft2((K[j, i] ** 2)[::-1, ::-1], self._fshape) for j in range(2)]
                     for i in range(2)]

    def _conv(self, kernels, fields):
        ny, nx = self.shape
        F = [sfft.rfft2(f, self._fshape) for f in fields]
        out = []
        for i in range(2):
            acc = kernels[i][0] * F[0] + kernels[i][1] * F[1]
            full = sfft.irfft2(acc, self._fshape)
            out.append(full[ny - 1:2 * ny - 1, nx - 1:2 * nx - 1])
        return out

    def apply(self, t: NDArray) -> NDArray:
        """u (2, ny, nx), m, from support tractions t (2, n), Pa."""
        fields = []
        for c in range(2):
            f = np.zeros(self.shape)
            f[self.support] = t[c]
            fields.append(f)
        return np.stack(self._conv(self._K, fields))

    def adjoint(self, u: NDArray) -> NDArray:
        """Kᵀ u restricted to the support, (2, n)."""
        out = self._conv(self._Kt, [u[0], u[1]])
        return np.stack([o[self.support] for o in out])

    def normal_diagonal(self, w: NDArray) -> NDArray:
        """diag(Kᵀ W K) on the support for data weights w (ny, nx), (2, n)."""
        out = self._conv(self._K2t, [w, w])
        return np.stack([o[self.support] for o in out])


@dataclass(frozen=True)
class ShearInversion:
    """Result of :func:`invert_shear`.

    Attributes
    ----------
    shear_x_Pa, shear_y_Pa
        Tractions on the grid, 2-D [y, x], Pa (zero off the support).
    offset_m
        Fitted rigid offset (2,), m.
    lam
        Regularisation weight chosen.
    chi2, n_data
        Misfit Σ((Ku + c − u)/σ)² and the number of data it is taken over.
    friction_force_N
        (F_x, F_y) = Σ t dA, N.
    iterations
        CG iterations, summed over the λ search.
    wall_time_s
        Time of the whole inversion, s.
    """

    shear_x_Pa: NDArray
    shear_y_Pa: NDArray
    offset_m: NDArray
    lam: float
    chi2: float
    n_data: int
    friction_force_N: NDArray
    iterations: int
    wall_time_s: float


def invert_shear(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray, op: HalfspaceShearOperator,
                 friction_force_N: tuple[float, float] | None = None,
                 friction_force_sd_N: float = 0.01, lam: float | None = None,
                 tol: float = 1e-8, max_iterations: int = 2000) -> ShearInversion:
    """Tikhonov inversion of a (possibly sparse) displacement field into shear tractions.

    Parameters
    ----------
    ux_m, uy_m, sigma_m
        Displacement field and its standard error, 2-D [y, x], m; NaN cells carry no data.
    op
        The forward operator (grid and support).
    friction_force_N
        Measured (F_x, F_y) acting on the rubber, N, to constrain the net traction; ``None``:
        no constraint.
    friction_force_sd_N
        Its uncertainty, N.
    lam
        Regularisation weight; ``None``: chosen by the discrepancy principle.
    tol, max_iterations
        CG stopping rule.

    Raises
    ------
    InputError
        No data, an empty support, or data that cannot reach the discrepancy target.
    """
    t0 = time.perf_counter()
    data = np.isfinite(ux_m) & np.isfinite(uy_m) & np.isfinite(sigma_m) & (sigma_m > 0)
    n_data = int(2 * data.sum())
    if n_data == 0:
        raise InputError("the displacement field has no cell with data")
    if op.n == 0:
        raise InputError("the traction support is empty (no contact cell)")
    w = np.where(data, 1.0 / np.where(data, sigma_m, 1.0) ** 2, 0.0)
    u = np.stack([np.where(data, ux_m, 0.0), np.where(data, uy_m, 0.0)])
    dA = op.cell_m**2
    n = op.n
    wf = 0.0 if friction_force_N is None else 1.0 / friction_force_sd_N**2
    f_obs = np.zeros(2) if friction_force_N is None else np.asarray(friction_force_N, float)

    def forward(z):
        return op.apply(z[:2 * n].reshape(2, n)) + z[2 * n:, None, None]

    diag_t = op.normal_diagonal(w).ravel() + wf * dA**2
    diag_c = np.full(2, w.sum())
    lam_unit = float(np.mean(diag_t))  # λ is quoted relative to the mean data weight

    def normal(z, lam_):
        r = forward(z) * w
        out = np.concatenate([op.adjoint(r).ravel(), [r[0].sum(), r[1].sum()]])
        out[:2 * n] += lam_ * z[:2 * n]
        if wf:
            f = z[:2 * n].reshape(2, n).sum(axis=1) * dA
            out[:2 * n] += np.repeat(f * wf * dA, n)
        return out

    rhs = np.concatenate([op.adjoint(w * u).ravel(), [(w * u)[0].sum(), (w * u)[1].sum()]])
    if wf:
        rhs[:2 * n] += np.repeat(f_obs * wf * dA, n)
    iters = 0

    def solve(lam_rel, z0):
        nonlocal iters
        lam_ = lam_rel * lam_unit
        A = LinearOperator((2 * n + 2,) * 2, matvec=lambda z: normal(z, lam_), dtype=float)
        dinv = 1.0 / np.concatenate([diag_t + lam_, diag_c])
        M = LinearOperator((2 * n + 2,) * 2, matvec=lambda v: dinv * v, dtype=float)
        count = [0]

        def cb(_):
            count[0] += 1

        z, _ = cg(A, rhs, x0=z0, rtol=tol, maxiter=max_iterations, M=M, callback=cb)
        iters += count[0]
        r = forward(z) - u
        return z, float((w * r * r).sum())

    z = np.zeros(2 * n + 2)
    if lam is not None:
        z, chi2 = solve(lam, z)
        lam_used = lam
    else:
        lo, hi = -6.0, 6.0  # log10 of λ relative to the mean data weight
        z_lo, chi_lo = solve(10**lo, z)
        z_hi, chi_hi = solve(10**hi, z)
        if chi_lo > n_data:  # even a tiny λ cannot reach the noise: keep the closest fit
            lam_used, z, chi2 = 10**lo, z_lo, chi_lo
        elif chi_hi < n_data:
            raise InputError(
                f"the discrepancy principle fails: even λ = 1e{hi:.0f} fits the data within "
                f"the noise (χ² = {chi_hi:.3g} < {n_data}); the reported σ is too large or the "
                "field carries no traction")
        else:
            # χ² grows monotonically with λ: bisection in log λ to 0.1 decade.  No warm
            # start: CG stops on a residual relative to ‖b‖, which the change of λ between
            # neighbouring solves does not reach, so a warm start would return unchanged
            while hi - lo > 0.1:
                mid = 0.5 * (lo + hi)
                zc, chi_mid = solve(10**mid, z)
                if chi_mid > n_data:
                    hi = mid
                else:
                    lo, z_lo, chi_lo = mid, zc, chi_mid
            lam_used, z, chi2 = 10**lo, z_lo, chi_lo
    t = z[:2 * n].reshape(2, n)
    tx, ty = np.zeros(op.shape), np.zeros(op.shape)
    tx[op.support], ty[op.support] = t[0], t[1]
    return ShearInversion(shear_x_Pa=tx, shear_y_Pa=ty, offset_m=z[2 * n:], lam=float(lam_used),
                          chi2=float(chi2), n_data=n_data,
                          friction_force_N=t.sum(axis=1) * dA, iterations=iters,
                          wall_time_s=time.perf_counter() - t0)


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
                       tol: float = 1e-10) -> PressureSolution:
    """Contact pressure from the lens geometry inside a measured contact region.

    Inside the contact the rubber surface follows the rigid lens, u_z = δ − r²/2R; outside it
    is free.  With the half-space's normal compliance K_zz (exact cell integrals) the pressure
    on the contact cells solves K p − δ = −r²/2R with Σ p dA = F_N.  Two CG solves
    (K p₁ = 1, K p₂ = −r²/2R) and p = p₂ + δ p₁ with δ from the load.  For a circular contact
    of the Hertz radius this is the Hertz pressure; a contact region measured larger or
    smaller than the lens can make shows as negative pressure at the edge (``min_pressure_Pa``)
    or a pressure that does not vanish there.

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
    oy = d * np.arange(-(ny - 1), ny)
    ox = d * np.arange(-(nx - 1), nx)
    OX, OY = np.meshgrid(ox, oy)
    kzz = halfspace_cell_kernel(OX, OY, d, youngs_modulus_Pa, poisson_ratio)[2, 2]
    fshape = (sfft.next_fast_len(3 * ny - 2), sfft.next_fast_len(3 * nx - 2))
    K = sfft.rfft2(kzz, fshape)

    def apply(p):
        f = np.zeros((ny, nx))
        f[contact] = p
        full = sfft.irfft2(K * sfft.rfft2(f, fshape), fshape)
        return full[ny - 1:2 * ny - 1, nx - 1:2 * nx - 1][contact]

    A = LinearOperator((n, n), matvec=apply, dtype=float)
    X, Y = np.meshgrid(x_m, y_m)
    r2 = ((X - center_m[0]) ** 2 + (Y - center_m[1]) ** 2)[contact]
    count = [0]

    def cb(_):
        count[0] += 1

    p1, _ = cg(A, np.ones(n), rtol=tol, maxiter=5000, callback=cb)
    p2, _ = cg(A, -r2 / (2.0 * lens_radius_m), rtol=tol, maxiter=5000, callback=cb)
    dA = d * d
    delta = (normal_force_N / dA - p2.sum()) / p1.sum()
    p = p2 + delta * p1
    out = np.zeros((ny, nx))
    out[contact] = p
    return PressureSolution(pressure_Pa=out, indentation_m=float(delta), iterations=count[0],
                            min_pressure_Pa=float(p.min()))


def contact_support(x_m: NDArray, y_m: NDArray, radius_m: float, margin_m: float,
                    center_m: tuple[float, float] = (0.0, 0.0)) -> NDArray[np.bool_]:
    """Cells within ``radius_m + margin_m`` of the contact centre."""
    X, Y = np.meshgrid(x_m, y_m)
    return np.hypot(X - center_m[0], Y - center_m[1]) <= radius_m + margin_m


__all__ = ["HalfspaceShearOperator", "PressureSolution", "ShearInversion", "contact_support",
           "invert_shear", "pressure_from_lens"]
