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

import functools
import json
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft
from scipy.sparse.linalg import LinearOperator, cg

from pipeline.errors import InputError
from pipeline.mechanics.greens import halfspace_cell_kernel, layer_correction_kernel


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
    K = halfspace_cell_kernel(OX, OY, cell_m, youngs_modulus_Pa, poisson_ratio)
    if thickness_m is not None:
        K += layer_correction_kernel(OX, OY, youngs_modulus_Pa, poisson_ratio,
                                     thickness_m) * cell_m**2
    K.flags.writeable = False
    return K


class HalfspaceShearOperator:
    """Displacement on a grid from tangential tractions on a support, aperiodic (FFT).

    Parameters
    ----------
    x_m, y_m
        Cell centres of the grid (uniform, same spacing), m.
    support
        Cells that may carry traction, 2-D bool [y, x].
    youngs_modulus_Pa, poisson_ratio
        E (Pa) and ν of the rubber.
    thickness_m
        Bonded layer thickness, m; ``None`` for a half-space.
    """

    def __init__(self, x_m: NDArray, y_m: NDArray, support: NDArray[np.bool_],
                 youngs_modulus_Pa: float, poisson_ratio: float,
                 thickness_m: float | None = None) -> None:
        d = float(x_m[1] - x_m[0])
        self.cell_m = d
        self.shape = (y_m.size, x_m.size)
        self.support = support
        self.n = int(support.sum())
        ny, nx = self.shape
        K = surface_kernel(self.shape, d, youngs_modulus_Pa, poisson_ratio, thickness_m)[:2, :2]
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
    shear_x_sd_Pa, shear_y_sd_Pa
        Posterior standard deviations (NaN when not estimated), Pa.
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
    shear_x_sd_Pa: NDArray | None = None
    shear_y_sd_Pa: NDArray | None = None


def invert_shear(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray, op: HalfspaceShearOperator,
                 friction_force_N: tuple[float, float] | None = None,
                 friction_force_sd_N: float = 0.01, lam: float | None = None,
                 tol: float = 1e-8, max_iterations: int = 2000, n_probes: int = 0,
                 seed: int = 0) -> ShearInversion:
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
    n_probes
        Random probes for the posterior standard deviation (0: none).  The Tikhonov solution
        is the posterior mean under a Gaussian prior of precision λ, whose covariance is
        (KᵀWK + λI)⁻¹; its diagonal is estimated by Hutchinson's method, one CG solve a probe
        (the estimate's relative error is about √(2/n_probes) per cell).
    seed
        Seed of the probes.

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
    sdx, sdy = np.full(op.shape, np.nan), np.full(op.shape, np.nan)
    if n_probes > 0:
        lam_ = lam_used * lam_unit
        A = LinearOperator((2 * n + 2,) * 2, matvec=lambda q: normal(q, lam_), dtype=float)
        dinv = 1.0 / np.concatenate([diag_t + lam_, diag_c])
        M = LinearOperator((2 * n + 2,) * 2, matvec=lambda q: dinv * q, dtype=float)
        rng = np.random.default_rng(seed)
        acc = np.zeros(2 * n + 2)
        for _ in range(n_probes):
            v = rng.choice([-1.0, 1.0], size=2 * n + 2)
            xk, _ = cg(A, v, rtol=1e-6, maxiter=max_iterations, M=M)
            acc += v * xk
        var = np.clip(acc[:2 * n] / n_probes, 0, None).reshape(2, n)
        sdx[op.support], sdy[op.support] = np.sqrt(var[0]), np.sqrt(var[1])
        sdx[~op.support], sdy[~op.support] = 0.0, 0.0
    return ShearInversion(shear_x_Pa=tx, shear_y_Pa=ty, offset_m=z[2 * n:], lam=float(lam_used),
                          chi2=float(chi2), n_data=n_data,
                          friction_force_N=t.sum(axis=1) * dA, iterations=iters,
                          wall_time_s=time.perf_counter() - t0, shear_x_sd_Pa=sdx,
                          shear_y_sd_Pa=sdy)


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
                       tol: float = 1e-10, thickness_m: float | None = None) -> PressureSolution:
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
    kzz = surface_kernel((ny, nx), d, youngs_modulus_Pa, poisson_ratio, thickness_m)[2, 2]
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


STRESS_KEYS = ("x_m", "y_m", "shear_x_Pa", "shear_y_Pa", "pressure_Pa", "shear_x_sd_Pa",
               "shear_y_sd_Pa", "contact_mask")


@dataclass(frozen=True)
class StressMap:
    """Shear and pressure maps on the displacement grid, SI (the ``stress.npz`` contents).

    Shear is the traction the lens exerts on the rubber: negative ``shear_x_Pa`` for rubber
    sliding towards +x.
    """

    x_m: NDArray
    y_m: NDArray
    shear_x_Pa: NDArray
    shear_y_Pa: NDArray
    pressure_Pa: NDArray
    shear_x_sd_Pa: NDArray
    shear_y_sd_Pa: NDArray
    contact_mask: NDArray
    support_mask: NDArray
    info: dict

    def save(self, path, effects: list | None = None) -> None:
        """Write ``stress.npz`` (deterministic, atomic)."""
        from pipeline.io import save_npz

        save_npz(path, {**{k: getattr(self, k) for k in STRESS_KEYS},
                        "support_mask": self.support_mask,
                        "effects": np.array(json.dumps(effects or []))})


def invert_displacement(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray,
                        sigma_m: NDArray, *, lens_radius_m: float, normal_force_N: float,
                        youngs_modulus_Pa: float, poisson_ratio: float,
                        contact_radius_m: float, margin_m: float = 100e-6,
                        thickness_m: float | None = None,
                        friction_force_N: tuple[float, float] | None = None,
                        friction_force_sd_N: float = 0.01, n_probes: int = 8,
                        seed: int = 0) -> StressMap:
    """Pressure from the lens, then shear from the lateral field, on one grid.

    1. The contact (radius ``contact_radius_m`` about the lens apex) is pressed by the lens:
       :func:`pressure_from_lens` with the measured load.
    2. The lateral displacement that pressure causes (zero on an incompressible half-space, not
       on a finite layer or a compressible rubber) is subtracted from the field.
    3. :func:`invert_shear` on the contact plus ``margin_m``, with the friction force as a
       constraint when given, λ by the discrepancy principle, ``n_probes`` for the posterior.

    Raises
    ------
    InputError
        A field of NaNs, an empty contact, a non-positive load.
    """
    t0 = time.perf_counter()
    if not np.isfinite(ux_m).any():
        raise InputError("the displacement field has no cell with data (all NaN)")
    contact = contact_support(x_m, y_m, contact_radius_m, 0.0)
    support = contact_support(x_m, y_m, contact_radius_m, margin_m)
    if not contact.any():
        raise InputError(f"no grid cell lies inside the contact radius {contact_radius_m:g} m")
    warnings = []
    edge = support[0].any() or support[-1].any() or support[:, 0].any() or support[:, -1].any()
    if edge:
        warnings.append("the contact (plus margin) touches the edge of the field: tractions "
                        "there are poorly constrained and the friction force may be biased")
    pres = pressure_from_lens(x_m, y_m, contact, lens_radius_m, normal_force_N,
                              youngs_modulus_Pa, poisson_ratio, thickness_m=thickness_m)
    if pres.min_pressure_Pa < 0:
        warnings.append(f"negative pressure ({pres.min_pressure_Pa:.3g} Pa) at the contact edge:"
                        " the contact radius is larger than the lens can press with this load")
    d = float(x_m[1] - x_m[0])
    K = surface_kernel(tuple(contact.shape), d, youngs_modulus_Pa, poisson_ratio, thickness_m)
    ny, nx = contact.shape
    fshape = (sfft.next_fast_len(3 * ny - 2), sfft.next_fast_len(3 * nx - 2))
    P = sfft.rfft2(pres.pressure_Pa, fshape)
    from_p = [sfft.irfft2(sfft.rfft2(K[c, 2], fshape) * P, fshape)[ny - 1:2 * ny - 1,
                                                                   nx - 1:2 * nx - 1]
              for c in range(2)]
    op = HalfspaceShearOperator(x_m, y_m, support, youngs_modulus_Pa, poisson_ratio,
                                thickness_m)
    sh = invert_shear(ux_m - from_p[0], uy_m - from_p[1], sigma_m, op, friction_force_N,
                      friction_force_sd_N, n_probes=n_probes, seed=seed)
    sdx = sh.shear_x_sd_Pa if sh.shear_x_sd_Pa is not None else np.full(contact.shape, np.nan)
    sdy = sh.shear_y_sd_Pa if sh.shear_y_sd_Pa is not None else np.full(contact.shape, np.nan)
    info = {
        "lambda": sh.lam, "chi2": sh.chi2, "n_data": sh.n_data,
        "chi2_per_datum": sh.chi2 / sh.n_data, "iterations": sh.iterations + pres.iterations,
        "shear_wall_time_s": sh.wall_time_s, "wall_time_s": time.perf_counter() - t0,
        "friction_force_N": sh.friction_force_N.tolist(),
        "friction_force_constraint_N": None if friction_force_N is None
        else list(friction_force_N),
        "rigid_offset_m": sh.offset_m.tolist(), "indentation_m": pres.indentation_m,
        "contact_radius_m": contact_radius_m, "support_margin_m": margin_m,
        "min_pressure_Pa": pres.min_pressure_Pa, "posterior_probes": n_probes,
        "operator": "half-space" if thickness_m is None else f"bonded layer h={thickness_m:g} m",
        "warnings": warnings,
    }
    return StressMap(x_m=x_m, y_m=y_m, shear_x_Pa=sh.shear_x_Pa, shear_y_Pa=sh.shear_y_Pa,
                     pressure_Pa=pres.pressure_Pa, shear_x_sd_Pa=sdx, shear_y_sd_Pa=sdy,
                     contact_mask=contact, support_mask=support, info=info)


def contact_support(x_m: NDArray, y_m: NDArray, radius_m: float, margin_m: float,
                    center_m: tuple[float, float] = (0.0, 0.0)) -> NDArray[np.bool_]:
    """Cells within ``radius_m + margin_m`` of the contact centre."""
    X, Y = np.meshgrid(x_m, y_m)
    return np.hypot(X - center_m[0], Y - center_m[1]) <= radius_m + margin_m


__all__ = ["HalfspaceShearOperator", "PressureSolution", "ShearInversion", "StressMap",
           "contact_support", "invert_displacement", "invert_shear", "pressure_from_lens",
           "surface_kernel"]
