"""Regularised, aperiodic inversion of a lateral displacement field into shear and pressure.

Model: u = K t + c on the cells of the displacement grid that hold data, where t are the
tractions (t_x, t_y) on the *support* (the contact region and a margin) of a traction grid whose
cells are ``factor`` × ``factor`` displacement cells, K is the exact cell-integrated
Boussinesq–Cerruti operator (plus the bonded-layer correction for a finite block) applied by
zero-padded FFT convolution — nothing is periodic, so the net force is not lost —, and c is a
free rigid offset per component (the field's absolute zero is unknown).  Minimised:

    χ²(t, c) + λ Σ |t|²,    χ² = Σ_cells ((K t + c − u) / σ)²  [+ the force rows]

The offsets are eliminated exactly (a weighted projection), the measured friction force, when
given, enters as two more observations with their own uncertainty.  The solve is a hybrid
Golub–Kahan (LSQR-type) bidiagonalisation with full reorthogonalisation: one Krylov basis
serves every λ, so the regularisation is chosen on the small projected problem — discrepancy
principle χ² = number of data, GCV as the fallback when σ cannot be right — at no extra
operator cost, and the iteration stops when the chosen solution no longer changes.  The same
basis gives the posterior covariance (KᵀWK + λI)⁻¹: exact on the Krylov subspace, the prior's
1/λ outside it (conservative), so standard-deviation maps cost one small matrix product.

A ``draft`` path (:func:`fourier_shear`) bins and fills the field and divides by the Fourier
Green's tensor (periodic, Tikhonov with GCV): a quick look, with the known loss of net force of
periodic inversions corrected by the force log when one is given.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft
from scipy import optimize
from scipy.sparse.linalg import LinearOperator, cg

from pipeline.errors import InputError
from pipeline.friction import shear_pressure_law
from pipeline.mechanics.greens import cell_kernel, fourier_tensor
from pipeline.presets import PRESETS
from pipeline.records import StageSummary, column, columns, load_record, save_record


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


# --- the regularised solve ------------------------------------------------------------------


@dataclass(frozen=True)
class KrylovTikhonov:
    """Result of :func:`krylov_tikhonov`.

    Attributes
    ----------
    x
        Solution at the chosen λ.
    lam
        λ (absolute: the penalty is λ‖x‖²).
    rule
        ``"given"``, ``"discrepancy"`` or ``"gcv"`` (discrepancy unattainable).
    residual2
        ‖A x − b‖².
    iterations
        Golub–Kahan steps (each one A and one Aᵀ product).
    converged
        Whether the relative change of x between two checks fell below the tolerance.
    s_max
        Largest singular value of A seen (λ / s_max² is the scale-free weight).
    posterior_var
        diag((AᵀA + λI)⁻¹) (``None`` unless asked for).
    """

    x: NDArray
    lam: float
    rule: str
    residual2: float
    iterations: int
    converged: bool
    s_max: float
    posterior_var: NDArray | None = None
    basis: tuple[NDArray, NDArray] | None = None  # (W = Qᵀ V_kᵀ, s): for covariance()

    def covariance(self, L: NDArray) -> NDArray:
        """L C Lᵀ for the rows of L (r × n), with C ≈ (AᵀA + λI)⁻¹ from the Krylov basis:
        the posterior covariance of r linear functionals of x."""
        if self.basis is None:
            raise ValueError("no Krylov basis kept")
        W, s = self.basis
        WL = W @ L.T
        d = s * s / (self.lam * (s * s + self.lam))
        return L @ L.T / self.lam - WL.T @ (d[:, None] * WL)


def _projected(B: NDArray, beta0: float):
    P, s, Qt = np.linalg.svd(B, full_matrices=False)
    g = beta0 * P[0]
    floor = max(beta0**2 - float(g @ g), 0.0)  # the part of b outside the Krylov range
    return s, Qt, g, floor


def _residual2(lam: float, s: NDArray, g: NDArray, floor: float) -> float:
    return float(np.sum((lam / (s * s + lam) * g) ** 2) + floor)


def choose_lambda(misfit: Callable[[float], float], gcv: Callable[[float], float],
                  target: float | None, log_lo: float, log_hi: float, *,
                  misfit_hi: float | None = None, grid_points: int = 181,
                  xtol: float = 1e-4) -> tuple[float, str]:
    """The regularisation weight λ: Morozov's discrepancy principle where it can be met,
    else generalised cross-validation — one rule for every inversion path.

    Parameters
    ----------
    misfit, gcv
        The squared data misfit and the GCV function of ln λ.
    target
        The misfit the noise predicts (n σ²); ``None``: GCV.
    log_lo, log_hi
        The range of ln λ searched.
    misfit_hi
        The misfit at the strongest regularisation (default ``misfit(log_hi)``): the
        discrepancy is attainable when misfit(lo) < target < misfit_hi.
    grid_points, xtol
        GCV's coarse grid over the range (then a bounded refinement between the grid
        neighbours of its minimum, to 1e-3 in ln λ), and the discrepancy root's tolerance in
        ln λ.

    Returns
    -------
    lam, rule
        λ and ``"discrepancy"`` or ``"gcv"``.
    """
    hi_value = misfit(log_hi) if misfit_hi is None else misfit_hi
    if target is not None and misfit(log_lo) < target < hi_value:
        root = optimize.brentq(lambda ll: np.log(misfit(ll) / target), log_lo, log_hi,
                               xtol=xtol)
        return float(np.exp(root)), "discrepancy"
    grid = np.linspace(log_lo, log_hi, grid_points)
    i = int(np.argmin([gcv(v) for v in grid]))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = optimize.minimize_scalar(gcv, bounds=(a, b), method="bounded",
                                   options={"xatol": 1e-3})
    return float(np.exp(res.x)), "gcv"


def _choose_lambda(s: NDArray, g: NDArray, floor: float, beta0: float, target: float | None,
                   m: int) -> tuple[float, str]:
    """λ on the projected problem (:func:`choose_lambda`; the misfit at λ → ∞ is β0²)."""
    s2max = float(s[0] ** 2)

    def misfit(ll):
        return _residual2(np.exp(ll), s, g, floor)

    def gcv(ll):
        lam = np.exp(ll)
        dof = m - np.sum(s * s / (s * s + lam))
        return _residual2(lam, s, g, floor) / max(dof, 1e-12) ** 2

    return choose_lambda(misfit, gcv, target, np.log(1e-14 * s2max), np.log(1e4 * s2max),
                         misfit_hi=beta0**2)


def _reorthogonalise(w: NDArray, Q: NDArray) -> NDArray:
    """w minus its components on the orthonormal rows of Q: Gram–Schmidt, repeated once when
    cancellation took more than half the norm ("twice is enough", Kahan–Parlett)."""
    norm0 = np.linalg.norm(w)
    w = w - Q.T @ (Q @ w)
    if np.linalg.norm(w) < 0.7 * norm0:
        w = w - Q.T @ (Q @ w)
    return w


def krylov_tikhonov(matvec: Callable[[NDArray], NDArray], rmatvec: Callable[[NDArray], NDArray],
                    b: NDArray, n: int, *, lam: float | None = None,
                    target: float | None = None, tol: float = 1e-3,
                    max_iterations: int = 600, check_every: int = 10,
                    posterior: bool = False) -> KrylovTikhonov:
    """min ‖A x − b‖² + λ‖x‖² by Golub–Kahan bidiagonalisation (hybrid LSQR).

    Parameters
    ----------
    matvec, rmatvec
        x ↦ A x and y ↦ Aᵀ y.
    b
        Data (already weighted: the noise is unit).
    n
        Number of unknowns.
    lam
        A fixed, scale-free λ / s_max²; ``None`` chooses λ on the projected problem at every
        check.
    target
        Discrepancy target for ‖A x − b‖² (the number of data); ``None``: GCV.
    tol
        Stop when ‖x_k − x_{k−check}‖ ≤ tol ‖x_k‖ (and λ has settled).
    max_iterations, check_every
        Iteration cap and how often the projected problem is solved.
    posterior
        Also return diag((AᵀA + λI)⁻¹) from the Krylov basis.
    """
    m = b.size
    beta0 = float(np.linalg.norm(b))
    if beta0 == 0.0:
        return KrylovTikhonov(np.zeros(n), 0.0, "zero data", 0.0, 0,
                              True, 0.0, np.full(n, np.inf) if posterior else None)
    kmax = int(min(max_iterations, n, m))
    U = np.empty((kmax + 1, m))
    V = np.empty((kmax, n))
    alpha = np.zeros(kmax)
    beta = np.zeros(kmax + 1)
    U[0] = b / beta0
    v = rmatvec(U[0])
    alpha[0] = np.linalg.norm(v)
    V[0] = v / alpha[0]
    def projected(k):
        B = np.zeros((k + 1, k))
        B[np.arange(k), np.arange(k)] = alpha[:k]
        B[np.arange(1, k + 1), np.arange(k)] = beta[1:k + 1]
        s, Qt, g, floor = _projected(B, beta0)
        if lam is None:
            lam_k, rule = _choose_lambda(s, g, floor, beta0, target, m)
        else:  # scale-free: relative to the largest singular value, which settles first
            lam_k, rule = lam * float(s[0]) ** 2, "given"
        y = Qt.T @ (s * g / (s * s + lam_k))
        return V[:k].T @ y, lam_k, rule, _residual2(lam_k, s, g, floor), s, Qt

    x_prev, lam_prev = None, None
    converged = False
    k = 0
    while True:
        k += 1
        u = _reorthogonalise(matvec(V[k - 1]) - alpha[k - 1] * U[k - 1], U[:k])
        beta[k] = np.linalg.norm(u)
        breakdown = beta[k] <= 1e-13 * beta0  # b lies in the Krylov range: exact
        if not breakdown:
            U[k] = u / beta[k]
        if k % check_every == 0 or breakdown or k == kmax:
            result = projected(k)
            x, lam_k = result[0], result[1]
            if x_prev is not None:
                dx = np.linalg.norm(x - x_prev) / max(np.linalg.norm(x), 1e-300)
                settled = abs(np.log(lam_k / lam_prev)) < 0.05
                converged = dx <= tol and settled
            x_prev, lam_prev = x, lam_k
            if converged or breakdown or k == kmax:
                converged = converged or breakdown
                break
        v = _reorthogonalise(rmatvec(U[k]) - beta[k] * V[k - 1], V[:k])
        alpha[k] = np.linalg.norm(v)
        if alpha[k] <= 1e-13 * alpha[0]:  # Aᵀ r vanishes: the Krylov space is exact
            result, converged = projected(k), True
            break
        V[k] = v / alpha[k]
    x, lam_k, rule, r2, s, Qt = result
    var, basis = None, None
    if posterior:
        # C ≈ V Q diag(1/(s²+λ)) Qᵀ Vᵀ + (I − V Vᵀ)/λ
        W = Qt @ V[:k]
        var = 1.0 / lam_k - ((s * s / (lam_k * (s * s + lam_k)))[:, None] * W * W).sum(axis=0)
        var = np.clip(var, 0.0, None)
        basis = (W, s)
    return KrylovTikhonov(x=x, lam=float(lam_k), rule=rule, residual2=float(r2), iterations=k,
                          converged=bool(converged), s_max=float(s[0]), posterior_var=var,
                          basis=basis)


@dataclass(frozen=True)
class ShearInversion:
    """Result of :func:`invert_shear`, on the operator's traction grid.

    Attributes
    ----------
    x_m, y_m
        Traction cell centres, m.
    shear_x_Pa, shear_y_Pa
        Tractions, 2-D [y, x], Pa (zero off the support).
    shear_x_sd_Pa, shear_y_sd_Pa
        Posterior standard deviations, Pa (zero off the support, where no traction is
        allowed; NaN everywhere when not asked for).
    offset_m
        Fitted rigid offset (2,), m.
    lam
        Regularisation weight, scale-free: λ / s_max² (s_max the largest singular value of
        the weighted operator).
    lam_rule
        How λ was chosen: ``given``, ``discrepancy`` or ``gcv``.
    chi2, n_data
        Misfit Σ((K t + c − u)/σ)² over the data and the number of data.
    friction_force_N
        (F_x, F_y) = Σ t dA, N.
    iterations, converged
        Golub–Kahan steps and whether the solution settled within the tolerance.
    wall_time_s
        Time of the whole inversion, s.
    """

    x_m: NDArray
    y_m: NDArray
    shear_x_Pa: NDArray
    shear_y_Pa: NDArray
    shear_x_sd_Pa: NDArray
    shear_y_sd_Pa: NDArray
    offset_m: NDArray
    lam: float
    lam_rule: str
    chi2: float
    n_data: int
    friction_force_N: NDArray
    iterations: int
    converged: bool
    wall_time_s: float
    krylov: KrylovTikhonov | None = None

    def covariance(self, Lx: NDArray, Ly: NDArray | None = None) -> NDArray:
        """Posterior covariance of linear functionals Lx·t_x + Ly·t_y of the tractions, where
        the rows of ``Lx``, ``Ly`` (r × support cells, in the support's order) weight the
        support cells; r × r, Pa²."""
        if self.krylov is None or self.krylov.basis is None:
            raise ValueError("the inversion kept no posterior")
        Ly = np.zeros_like(Lx) if Ly is None else Ly
        return self.krylov.covariance(np.hstack([Lx, Ly]))


def _data_mask(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray) -> NDArray[np.bool_]:
    return np.isfinite(ux_m) & np.isfinite(uy_m) & np.isfinite(sigma_m) & (sigma_m > 0)


def invert_shear(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray, op: ShearOperator,
                 friction_force_N: tuple[float | None, float | None] | None = None,
                 friction_force_sd_N: float = 0.01, lam: float | None = None,
                 tol: float = 1e-3, max_iterations: int = 600,
                 posterior: bool = True) -> ShearInversion:
    """Tikhonov inversion of a (possibly sparse) displacement field into shear tractions.

    Parameters
    ----------
    ux_m, uy_m, sigma_m
        Displacement field and its standard error on the operator's displacement grid,
        2-D [y, x], m; NaN cells carry no data.
    op
        The forward operator (grids and support).
    friction_force_N
        Measured (F_x, F_y) acting on the rubber, N, to constrain the net traction; ``None``
        (or a ``None`` component): not measured.
    friction_force_sd_N
        Its uncertainty, N.
    lam
        Scale-free regularisation weight λ / s_max²; ``None``: the discrepancy principle
        (χ² = number of data − 2 offsets), GCV when that cannot be met.
    tol
        Relative change of the solution between checks at which the Krylov iteration stops.
    max_iterations
        Cap on the Golub–Kahan steps (one forward and one adjoint operator each).
    posterior
        Standard-deviation maps from the Krylov basis (nearly free).

    Raises
    ------
    InputError
        No data, or an empty support.
    """
    t0 = time.perf_counter()
    data = _data_mask(ux_m, uy_m, sigma_m)
    nd = int(data.sum())
    if nd == 0:
        raise InputError("the displacement field has no cell with data")
    if op.n == 0:
        raise InputError("the traction support is empty (no contact cell)")
    if ux_m.shape != op.shape:
        raise ValueError(f"field shape {ux_m.shape} does not match the operator {op.shape}")
    n = op.n
    sw = 1.0 / sigma_m[data]
    q = sw / np.linalg.norm(sw)  # the weighted offset direction, eliminated exactly
    dA = op.traction_cell_m**2
    # rows of the force constraint: the components that were measured
    fc = [] if friction_force_N is None else [c for c in range(2)
                                              if friction_force_N[c] is not None]
    has_force = bool(fc)
    sf = 1.0 / friction_force_sd_N if has_force else 0.0

    def project(r):
        return r - q * (q @ r)

    def matvec(z):
        U = op.apply(z.reshape(2, n))
        out = [project(sw * U[0][data]), project(sw * U[1][data])]
        if has_force:
            out.append(sf * dA * z.reshape(2, n).sum(axis=1)[fc])
        return np.concatenate(out)

    def rmatvec(r):
        G = np.zeros((2, *op.shape))
        G[0][data] = sw * project(r[:nd])
        G[1][data] = sw * project(r[nd:2 * nd])
        out = op.adjoint(G)
        if has_force:
            out[fc] += (sf * dA * r[2 * nd:])[:, None]
        return out.ravel()

    b = [project(sw * ux_m[data]), project(sw * uy_m[data])]
    if has_force:
        b.append(sf * np.array([friction_force_N[c] for c in fc], float))
    b = np.concatenate(b)
    res = krylov_tikhonov(matvec, rmatvec, b, 2 * n, target=float(b.size - 2), lam=lam,
                          tol=tol, max_iterations=max_iterations, posterior=posterior)
    t = res.x.reshape(2, n)
    U = op.apply(t)
    w = sw * sw
    offset = np.array([np.sum(w * (ux_m[data] - U[0][data])),
                       np.sum(w * (uy_m[data] - U[1][data]))]) / w.sum()
    chi2 = float(np.sum(w * (U[0][data] + offset[0] - ux_m[data]) ** 2)
                 + np.sum(w * (U[1][data] + offset[1] - uy_m[data]) ** 2))
    shape = op.support.shape
    tx, ty = np.zeros(shape), np.zeros(shape)
    tx[op.support], ty[op.support] = t[0], t[1]
    sdx, sdy = np.full(shape, np.nan), np.full(shape, np.nan)
    if res.posterior_var is not None:
        sd = np.sqrt(res.posterior_var).reshape(2, n)
        sdx[:], sdy[:] = 0.0, 0.0
        sdx[op.support], sdy[op.support] = sd[0], sd[1]
    return ShearInversion(
        x_m=op.x_m, y_m=op.y_m, shear_x_Pa=tx, shear_y_Pa=ty, shear_x_sd_Pa=sdx,
        shear_y_sd_Pa=sdy, offset_m=offset, lam=res.lam / max(res.s_max, 1e-300) ** 2,
        lam_rule=res.rule,
        chi2=chi2, n_data=2 * nd, friction_force_N=t.sum(axis=1) * dA,
        iterations=res.iterations, converged=res.converged,
        wall_time_s=time.perf_counter() - t0, krylov=res)


# --- the draft path: Fourier ----------------------------------------------------------------


def bin_field(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray, factor: int
              ) -> tuple[NDArray, NDArray, NDArray]:
    """Inverse-variance means of the field over ``factor`` × ``factor`` blocks (NaN where a
    block holds no data), and their standard errors."""
    data = _data_mask(ux_m, uy_m, sigma_m)
    ny, nx = ux_m.shape[0] // factor, ux_m.shape[1] // factor

    def blocks(a):
        return a[:ny * factor, :nx * factor].reshape(ny, factor, nx, factor).sum(axis=(1, 3))

    w = np.where(data, 1.0 / np.where(data, sigma_m, 1.0) ** 2, 0.0)
    ws = blocks(w)
    with np.errstate(invalid="ignore", divide="ignore"):
        bx = np.where(ws > 0, blocks(w * np.where(data, ux_m, 0.0)) / ws, np.nan)
        by = np.where(ws > 0, blocks(w * np.where(data, uy_m, 0.0)) / ws, np.nan)
        bs = np.where(ws > 0, 1.0 / np.sqrt(ws), np.nan)
    return bx, by, bs


def _fill(x_m: NDArray, y_m: NDArray, a: NDArray) -> NDArray:
    """Fill NaN cells by linear interpolation (nearest value outside the data's hull)."""
    from scipy.interpolate import griddata

    good = np.isfinite(a)
    if good.all():
        return a
    X, Y = np.meshgrid(x_m, y_m)
    pts = np.column_stack([X[good], Y[good]])
    out = griddata(pts, a[good], (X, Y), method="linear")
    hole = ~np.isfinite(out)
    if hole.any():
        out[hole] = griddata(pts, a[good], (X[hole], Y[hole]), method="nearest")
    return out


@dataclass(frozen=True)
class FourierShear:
    """Result of :func:`fourier_shear` (the ``draft`` path), on the traction grid.

    ``shear_*_sd_Pa`` is the Bayesian posterior sd of the periodic Tikhonov problem with the
    median block noise — spatially uniform, ignoring the filled holes' lack of data."""

    x_m: NDArray
    y_m: NDArray
    shear_x_Pa: NDArray
    shear_y_Pa: NDArray
    shear_x_sd_Pa: NDArray
    shear_y_sd_Pa: NDArray
    lam: float
    lam_rule: str
    friction_force_N: NDArray
    force_correction_N: NDArray
    filled_fraction: float
    wall_time_s: float


def fourier_shear(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray,
                  support: NDArray[np.bool_], factor: int, youngs_modulus_Pa: float,
                  poisson_ratio: float, thickness_m: float | None = None,
                  friction_force_N: tuple[float | None, float | None] | None = None
                  ) -> FourierShear:
    """Quick-look shear by Fourier division (FTTC-like), λ by GCV.

    The field is binned onto the traction grid, holes are filled by interpolation, and
    t̃ = G u / (G² + λ) per wavevector along and across k (where the Green's tensor is
    diagonal).  Periodic: the mean traction over the field is zero by construction, so the
    tractions kept on the support miss part of the friction force (by about the ratio of
    contact to field area).  With ``friction_force_N`` the missing part is spread uniformly
    over the support and reported as ``force_correction_N``.
    """
    t0 = time.perf_counter()
    if not _data_mask(ux_m, uy_m, sigma_m).any():
        raise InputError("the displacement field has no cell with data")
    xc, yc = traction_grid(x_m, y_m, factor)
    bx, by, bs = bin_field(ux_m, uy_m, sigma_m, factor)
    filled = float(np.mean(~np.isfinite(bx)))
    fx, fy = _fill(xc, yc, bx), _fill(xc, yc, by)
    fx, fy = fx - fx.mean(), fy - fy.mean()
    D = float(xc[1] - xc[0])
    ny, nx = fx.shape
    kx = 2 * np.pi * sfft.rfftfreq(nx, D)
    ky = 2 * np.pi * sfft.fftfreq(ny, D)
    KX, KY = np.meshgrid(kx, ky)
    G = fourier_tensor(KX, KY, youngs_modulus_Pa, poisson_ratio, thickness_m)
    k = np.hypot(KX, KY)
    ks = np.where(k > 0, k, 1.0)
    cx, cy = KX / ks, KY / ks
    g_par = (G[0, 0] * cx * cx + 2 * G[0, 1] * cx * cy + G[1, 1] * cy * cy).real
    g_perp = (G[0, 0] * cy * cy - 2 * G[0, 1] * cx * cy + G[1, 1] * cx * cx).real
    g_par[k == 0], g_perp[k == 0] = 0.0, 0.0  # the mean is the free offset
    Ux, Uy = sfft.rfft2(fx, norm="ortho"), sfft.rfft2(fy, norm="ortho")
    u_par, u_perp = cx * Ux + cy * Uy, -cy * Ux + cx * Uy
    # rfft holds the modes 1 ≤ kx < nx/2 twice over the full spectrum
    mult = np.full(kx.shape, 2.0)
    mult[0] = 1.0
    if nx % 2 == 0:
        mult[-1] = 1.0
    mult = np.broadcast_to(mult, KX.shape).copy()
    mult[k == 0] = 0.0  # the mean is the offset, not a datum (and would make GCV degenerate)
    g2 = np.stack([g_par**2, g_perp**2])
    e2 = np.stack([np.abs(u_par) ** 2, np.abs(u_perp) ** 2]) * mult
    m = 2 * (nx * ny - 1)

    def gcv(ll):
        lam = np.exp(ll)
        f = lam / (g2 + lam)
        return float(np.sum(f * f * e2)) / max(float(np.sum(f * mult)), 1e-300) ** 2 * m

    def misfit(ll):
        f = lam_filter(np.exp(ll))
        return float(np.sum(f * f * e2))

    def lam_filter(lam):
        return lam / (g2 + lam)

    scale = float(np.max(g2))
    s2 = float(np.nanmedian(bs**2))  # noise variance of a traction-grid cell
    # the discrepancy principle as the accurate path; GCV on a coarser grid where unmet
    lam, rule = choose_lambda(misfit, gcv, m * s2, np.log(scale) + np.log(1e-12),
                              np.log(scale), grid_points=97, xtol=1e-3)
    t_par, t_perp = g_par * u_par / (g_par**2 + lam), g_perp * u_perp / (g_perp**2 + lam)
    Tx, Ty = cx * t_par - cy * t_perp, cy * t_par + cx * t_perp
    tx = sfft.irfft2(Tx, (ny, nx), norm="ortho")
    ty = sfft.irfft2(Ty, (ny, nx), norm="ortho")
    # posterior: per mode σ̄²/(g² + λ), uniform in space; per cell the mean over the modes
    v_par, v_perp = s2 / (g_par**2 + lam), s2 / (g_perp**2 + lam)
    n_modes = float(mult.sum()) + 1.0
    var_x = float(np.sum(mult * (cx * cx * v_par + cy * cy * v_perp))) / n_modes
    var_y = float(np.sum(mult * (cy * cy * v_par + cx * cx * v_perp))) / n_modes
    tx, ty = np.where(support, tx, 0.0), np.where(support, ty, 0.0)
    dA = D * D
    F = np.array([tx.sum(), ty.sum()]) * dA
    corr = np.zeros(2)
    if friction_force_N is not None:
        corr = np.array([0.0 if f is None else f - F[c]
                         for c, f in enumerate(friction_force_N)])
        a = support.sum() * dA
        tx = np.where(support, tx + corr[0] / a, 0.0)
        ty = np.where(support, ty + corr[1] / a, 0.0)
        F = F + corr
    return FourierShear(x_m=xc, y_m=yc, shear_x_Pa=tx, shear_y_Pa=ty,
                        shear_x_sd_Pa=np.where(support, np.sqrt(var_x), 0.0),
                        shear_y_sd_Pa=np.where(support, np.sqrt(var_y), 0.0),
                        lam=lam / scale, lam_rule=rule, friction_force_N=F, force_correction_N=corr,
                        filled_fraction=filled, wall_time_s=time.perf_counter() - t0)


# --- pressure -------------------------------------------------------------------------------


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


@dataclass(frozen=True)
class StressMap:
    """Shear and pressure maps on the traction grid, SI (the ``stress.npz`` contents).

    Shear is the traction the lens exerts on the rubber: negative ``shear_x_Pa`` for rubber
    sliding towards +x.  ``info`` holds what run.json records: λ and its rule, χ², iterations,
    convergence, times, forces and warnings (``inversion.json``, not the npz).
    """

    x_m: NDArray = column("m", "traction cell centres along x (sliding)", "x_m")
    y_m: NDArray = column("m", "traction cell centres along y", "y_m")
    shear_x_Pa: NDArray = column("Pa", "shear traction of the lens on the rubber along x",
                                 "y_m,x_m")
    shear_y_Pa: NDArray = column("Pa", "shear traction along y", "y_m,x_m")
    pressure_Pa: NDArray = column("Pa", "contact pressure (compressive positive)", "y_m,x_m")
    shear_x_sd_Pa: NDArray = column("Pa", "posterior standard deviation of shear_x_Pa",
                                    "y_m,x_m")
    shear_y_sd_Pa: NDArray = column("Pa", "posterior standard deviation of shear_y_Pa",
                                    "y_m,x_m")
    contact_mask: NDArray = column("", "cells inside the contact", "y_m,x_m", kind="bool")
    support_mask: NDArray = column("", "cells where traction was solved for (the contact "
                                   "and its margin); the covariance's cell order", "y_m,x_m",
                                   kind="bool")
    info: dict = field(default_factory=dict)

    def save(self, path, effects: list | None = None) -> None:
        """Write ``stress.npz`` (deterministic, atomic; each column described in the file)."""
        save_record(self, path, effects=effects or [])

    def write(self, folder, effects: list | None = None) -> list[str]:
        """Publish ``stress.npz`` and ``inversion.json`` (the info) into ``folder`` together
        (atomic: both or neither); returns their names."""
        from pipeline.io import AtomicDir, dumps_json

        with AtomicDir(folder) as tmp:
            self.save(tmp.path("stress.npz"), effects=effects)
            with open(tmp.path("inversion.json"), "w", encoding="utf-8") as f:
                f.write(dumps_json({**self.info, "effects": effects or []}))
        return ["stress.npz", "inversion.json"]

    @classmethod
    def load(cls, path) -> StressMap:
        """Read ``stress.npz``; InputError for a missing column, a bad array, or a map that
        is not finite where traction was solved for."""
        d = load_record(cls, path)
        for k in ("shear_x_Pa", "shear_y_Pa", "pressure_Pa", "shear_x_sd_Pa", "shear_y_sd_Pa"):
            bad = ~np.isfinite(d[k][d["support_mask"]])
            if bad.any():
                raise InputError(f"{path}: {k} is not finite in {int(bad.sum())} cells of the "
                                 "support (a stress map holds numbers where it was solved)")
        return cls(**d)


def contact_support(x_m: NDArray, y_m: NDArray, radius_m: float, margin_m: float,
                    center_m: tuple[float, float] = (0.0, 0.0)) -> NDArray[np.bool_]:
    """Cells within ``radius_m + margin_m`` of the contact centre."""
    X, Y = np.meshgrid(x_m, y_m)
    return np.hypot(X - center_m[0], Y - center_m[1]) <= radius_m + margin_m


def _uz_from_shear(x_m, y_m, tx, ty, E, nu, h):
    """Normal displacement (into the rubber) of shear maps on the traction grid, aperiodic."""
    ny, nx = tx.shape
    K = surface_kernel((ny, nx), float(x_m[1] - x_m[0]), E, nu, h)
    L = (sfft.next_fast_len(3 * ny - 2, real=True), sfft.next_fast_len(3 * nx - 2, real=True))
    acc = sfft.rfft2(K[2, 0], L) * sfft.rfft2(tx, L) + sfft.rfft2(K[2, 1], L) * sfft.rfft2(ty, L)
    return sfft.irfft2(acc, L)[ny - 1:2 * ny - 1, nx - 1:2 * nx - 1]


def _fourier_coupling(x_m, y_m, p, E, nu, h):
    """Lateral displacement of a pressure map on the traction grid, Fourier (draft path)."""
    ny, nx = p.shape
    D = float(x_m[1] - x_m[0])
    KX, KY = np.meshgrid(2 * np.pi * sfft.rfftfreq(2 * nx, D),
                         2 * np.pi * sfft.fftfreq(2 * ny, D))
    G = fourier_tensor(KX, KY, E, nu, h)
    P = sfft.rfft2(p, (2 * ny, 2 * nx))
    return [sfft.irfft2(G[c, 2] * P, (2 * ny, 2 * nx))[:ny, :nx] for c in range(2)]


def invert_displacement(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray,
                        sigma_m: NDArray, *, lens_radius_m: float, normal_force_N: float,
                        youngs_modulus_Pa: float, poisson_ratio: float,
                        contact_radius_m: float, margin_m: float = 100e-6, factor: int = 2,
                        method: str = "krylov", thickness_m: float | None = None,
                        friction_force_N: tuple[float | None, float | None] | None = None,
                        friction_force_sd_N: float = 0.01, tol: float = 1e-3,
                        max_iterations: int = 600) -> StressMap:
    """Pressure from the lens, then shear from the lateral field: the stress maps.

    1. The contact (radius ``contact_radius_m`` about the lens apex) is pressed by the lens:
       :func:`pressure_from_lens` with the measured load, on the traction grid.
    2. The lateral displacement that pressure causes (zero on an incompressible half-space,
       not on a finite layer or a compressible rubber) is subtracted from the field.
    3. Shear on the contact plus ``margin_m``: :func:`invert_shear` (``method="krylov"``,
       aperiodic, with posterior sd) or :func:`fourier_shear` (``"fourier"``, the draft).

    Parameters
    ----------
    x_m, y_m, ux_m, uy_m, sigma_m
        The displacement field (``displacement.npz``), m.
    lens_radius_m, normal_force_N
        Lens radius (m) and load (N).
    youngs_modulus_Pa, poisson_ratio, thickness_m
        The rubber; ``thickness_m`` for a bonded layer, ``None`` for a half-space.
    contact_radius_m, margin_m
        Contact radius and the margin of the traction support beyond it, m.
    factor
        Traction cell size in displacement cells.
    friction_force_N, friction_force_sd_N
        The force log's (F_x, F_y) on the rubber and its uncertainty, N; ``None``: free.
    tol, max_iterations
        Stopping rule of the Krylov solve.

    Raises
    ------
    InputError
        A field of NaNs, an empty contact, a non-positive load.
    """
    t0 = time.perf_counter()
    if method not in ("krylov", "fourier"):
        raise ValueError(f"method must be 'krylov' or 'fourier', got {method!r}")
    if not _data_mask(ux_m, uy_m, sigma_m).any():
        raise InputError("the displacement field has no cell with data (all NaN)")
    xc, yc = traction_grid(x_m, y_m, factor)
    contact = contact_support(xc, yc, contact_radius_m, 0.0)
    support = contact_support(xc, yc, contact_radius_m, margin_m)
    if not contact.any():
        raise InputError(f"no grid cell lies inside the contact radius {contact_radius_m:g} m")
    warnings = []
    if support[0].any() or support[-1].any() or support[:, 0].any() or support[:, -1].any():
        warnings.append("the contact (plus margin) touches the edge of the field: tractions "
                        "there are poorly constrained and the friction force may be biased")
    pres = pressure_from_lens(xc, yc, contact, lens_radius_m, normal_force_N,
                              youngs_modulus_Pa, poisson_ratio, thickness_m=thickness_m)
    if pres.min_pressure_Pa < 0:
        warnings.append(f"negative pressure ({pres.min_pressure_Pa:.3g} Pa) at the contact edge:"
                        " the contact radius is larger than the lens can press with this load")
    coupled = thickness_m is not None or poisson_ratio < 0.5
    info: dict = {"method": method, "traction_cell_m": float(xc[1] - xc[0]),
                  "operator": "half-space" if thickness_m is None
                  else f"bonded layer h={thickness_m:g} m",
                  "pressure_shear_coupling": coupled}
    if method == "krylov":
        t1 = time.perf_counter()
        op = ShearOperator(x_m, y_m, support, factor, youngs_modulus_Pa, poisson_ratio,
                           thickness_m)
        info["operator_build_s"] = time.perf_counter() - t1
        ux0, uy0 = ux_m, uy_m
        # coupled (finite layer or ν < 0.5): the pressure moves the surface sideways and the
        # shear moves it vertically, so pressure and shear are solved in turn; the coupling is
        # weak (∝ 1 − 2ν, or through the layer's base): on a 3 mm layer at ν = 0.45 the second
        # pass changes the shear by 1e-5 of its norm
        for _ in range(2 if coupled else 1):
            if coupled:
                fp = op.from_pressure(pres.pressure_Pa[support])
                ux_m, uy_m = ux0 - fp[0], uy0 - fp[1]
            sh = invert_shear(ux_m, uy_m, sigma_m, op, friction_force_N, friction_force_sd_N,
                              tol=tol, max_iterations=max_iterations)
            if coupled:
                uz = _uz_from_shear(xc, yc, sh.shear_x_Pa, sh.shear_y_Pa, youngs_modulus_Pa,
                                    poisson_ratio, thickness_m)
                pres = pressure_from_lens(xc, yc, contact, lens_radius_m, normal_force_N,
                                          youngs_modulus_Pa, poisson_ratio,
                                          thickness_m=thickness_m, uz_other_m=uz)
        if not sh.converged:
            warnings.append(f"the Krylov solve did not settle within {sh.iterations} "
                            "iterations: the maps are the last iterate")
        if sh.lam_rule == "gcv":
            warnings.append("the discrepancy principle cannot be met with the reported "
                            "uncertainty (σ too small or too large for this misfit): λ by GCV")
        chi2n = sh.chi2 / sh.n_data
        # only the high side speaks: a small χ² is also what an underdetermined fit gives
        # (fewer data than traction cells: a tiny field), whatever the σ
        if chi2n > CHI2_FAR:
            warnings.append(
                f"χ²/n = {chi2n:.3g} is far above 1: the displacement σ is too small (errors "
                "shared along a marker's track, a lossy codec, fixed-pattern noise) or the "
                "elastic model misses the data (a wrong modulus, finite thickness, large "
                "strains); the maps' error bars and the friction law's z-scores are not to be "
                "trusted")
        info.update({"lambda": sh.lam, "lambda_rule": sh.lam_rule, "chi2": sh.chi2,
                     "n_data": sh.n_data, "chi2_per_datum": chi2n,
                     "iterations": sh.iterations, "converged": sh.converged,
                     "rigid_offset_m": sh.offset_m.tolist(),
                     "shear_wall_time_s": sh.wall_time_s})
        tx, ty, sdx, sdy, F = (sh.shear_x_Pa, sh.shear_y_Pa, sh.shear_x_sd_Pa,
                               sh.shear_y_sd_Pa, sh.friction_force_N)
        law = shear_pressure_law(xc, yc, tx, pres.pressure_Pa, contact_radius_m,
                                 covariance=lambda L: sh.covariance(L), support_mask=support)
    else:
        if coupled:
            cpl = _fourier_coupling(xc, yc, pres.pressure_Pa, youngs_modulus_Pa, poisson_ratio,
                                    thickness_m)
            fine = [np.repeat(np.repeat(c, factor, 0), factor, 1) for c in cpl]
            pad = [np.zeros_like(ux_m) for _ in range(2)]
            for c in range(2):
                pad[c][:fine[c].shape[0], :fine[c].shape[1]] = fine[c]
            ux_m, uy_m = ux_m - pad[0], uy_m - pad[1]
        fs = fourier_shear(x_m, y_m, ux_m, uy_m, sigma_m, support, factor, youngs_modulus_Pa,
                           poisson_ratio, thickness_m, friction_force_N)
        if friction_force_N is None:
            warnings.append("draft (Fourier) shear without a force log: periodic inversions "
                            "lose part of the net friction force")
        info.update({"lambda": fs.lam, "lambda_rule": fs.lam_rule, "iterations": 0,
                     "converged": True, "filled_fraction": fs.filled_fraction,
                     "force_correction_N": fs.force_correction_N.tolist(),
                     "shear_wall_time_s": fs.wall_time_s})
        tx, ty, sdx, sdy, F = (fs.shear_x_Pa, fs.shear_y_Pa, fs.shear_x_sd_Pa,
                               fs.shear_y_sd_Pa, fs.friction_force_N)
        law = shear_pressure_law(xc, yc, tx, pres.pressure_Pa, contact_radius_m,
                                 shear_sd_Pa=sdx)
    info.update({
        "friction_force_N": np.asarray(F).tolist(),
        "friction_force_constraint_N": None if friction_force_N is None
        else list(friction_force_N),
        "indentation_m": pres.indentation_m, "contact_radius_m": contact_radius_m,
        "support_margin_m": margin_m, "min_pressure_Pa": pres.min_pressure_Pa,
        "shear_pressure_law": law.to_dict(),
        "wall_time_s": time.perf_counter() - t0, "warnings": warnings,
    })
    return StressMap(x_m=xc, y_m=yc, shear_x_Pa=tx, shear_y_Pa=ty,
                     pressure_Pa=pres.pressure_Pa, shear_x_sd_Pa=sdx, shear_y_sd_Pa=sdy,
                     contact_mask=contact, support_mask=support, info=info)


# --- the stage: a scene's field into stress maps --------------------------------------------

# χ²/n of the shear maps above this is a loud warning: the discrepancy principle puts it at
# 1 when the σ are right, GCV near 1 when they are roughly right.
CHI2_FAR = 3.0

def memory_estimate(scene):
    """Peak working memory of :func:`invert_scene`, from the scene alone (an
    :class:`~pipeline.budget.Estimate`).

    The traction grid covers the camera field at the preset's cell (``[displacement]
    grid_m`` × factor); the cell kernel holds 9 components per offset of that grid and the
    FFT operator its transforms (counted as in the synthesis, 250 B per offset); with
    ``finite_thickness`` the Hankel table grows as the field over the thickness.
    """
    import math

    from pipeline.budget import Estimate
    from pipeline.synth import HANKEL_BYTES, OFFSET_BYTES

    cam, sub = scene.camera, scene.substrate
    cell = scene.displacement.grid_m * PRESETS[scene.info.preset].traction_factor
    nx = cam.width_px * cam.pixel_size_m / cell
    ny = cam.height_px * cam.pixel_size_m / cell
    parts = {"kernel": (2 * nx) * (2 * ny) * OFFSET_BYTES}
    driver = (f"[displacement] grid_m = {scene.displacement.grid_m:g} over a field of "
              f"{cam.width_px} × {cam.height_px} px")
    if scene.has("finite_thickness"):
        r_max = math.hypot(nx, ny) * cell
        parts["hankel"] = max(2001.0, 200.0 * r_max / sub.thickness_m) * HANKEL_BYTES
        if parts["hankel"] > parts["kernel"]:
            driver = (f"[substrate] thickness_m = {sub.thickness_m:g} with finite_thickness "
                      f"(a field of {r_max:.3g} m over the layer)")
    return Estimate("invert", max(parts.values()), driver)


@dataclass(frozen=True)
class MeasuredLoad:
    """Forces the inversion uses: the normal load and the friction force on the rubber.

    ``source`` says where they come from: ``force log`` (the steady plateau) or ``scene``
    (``[lens] normal_force_N``; no friction force)."""

    normal_force_N: float
    friction_force_N: float | None
    friction_force_sd_N: float | None
    source: str
    window_s: tuple[float, float] | None = None
    warning: str | None = None


def measured_load(force_log, scene_normal_force_N: float, steady_tolerance: float,
                  relative_sd: float) -> MeasuredLoad:
    """The loads of steady sliding from a force log (or the scene's load without one).

    The friction force acting on the rubber is −F_T x̂ (the rubber moves towards +x); its
    uncertainty combines the standard error of the plateau mean and a relative calibration
    uncertainty.
    """
    from pipeline.forcelog import steady_forces

    if force_log is None:
        return MeasuredLoad(scene_normal_force_N, None, None, "scene")
    f = steady_forces(force_log, steady_tolerance, relative_sd)
    if not f.normal_force_N > 0:
        raise InputError(f"{force_log.path}: the normal force over steady sliding is "
                         f"{f.normal_force_N:g} N; expected a positive load")
    return MeasuredLoad(f.normal_force_N, -f.tangential_force_N, f.tangential_force_sd_N,
                        "force log", f.window_s, f.warning)


def invert_scene(scene, field, force_log=None,
                 field_source: str = "displacement field") -> StressMap:
    """The ``invert`` stage: a scene's displacement field into its stress maps.

    Parameters
    ----------
    scene : pipeline.scene.Scene
        Lens, rubber, effects (``finite_thickness`` selects the bonded-layer operator), the
        accuracy preset and the ``[inversion]`` settings.
    field : pipeline.displacement.DisplacementField
        The steady displacement field.
    force_log : pipeline.forcelog.ForceLog, optional
        The measured loads; without one the scene's normal force is used and the net shear
        is left free.
    field_source
        Where the field comes from (its file), named when it is refused as implausible.
    """
    from pipeline.mechanics.hertz import hertz_sphere

    st = scene.inversion
    sub = scene.substrate
    load = measured_load(force_log, scene.lens.normal_force_N,
                         scene.displacement.steady_tolerance, st.force_relative_sd)
    if st.contact_radius_m is not None:
        a, a_src = st.contact_radius_m, "[inversion] contact_radius_m"
    else:
        a = hertz_sphere(load.normal_force_N, scene.lens.radius_m, sub.youngs_modulus_Pa,
                         sub.poisson_ratio).radius_m
        a_src = f"Hertz radius at {load.normal_force_N:.4g} N ({load.source})"
    from pipeline.displacement import check_plausible

    check_plausible(field, pitch_m=scene.markers.pitch_m, contact_radius_m=a,
                    source=field_source)
    if load.friction_force_N is not None:
        _check_field_sign(field, a, load, field_source)
    use_force = st.use_force_log and load.friction_force_N is not None
    cfg = PRESETS[scene.info.preset]
    out = invert_displacement(
        field.x_m, field.y_m, field.ux_m, field.uy_m, field.sigma_m,
        lens_radius_m=scene.lens.radius_m, normal_force_N=load.normal_force_N,
        youngs_modulus_Pa=sub.youngs_modulus_Pa, poisson_ratio=sub.poisson_ratio,
        contact_radius_m=a, margin_m=st.margin_m, factor=cfg.traction_factor,
        method=cfg.inversion_method,
        thickness_m=sub.thickness_m if scene.has("finite_thickness") else None,
        friction_force_N=(load.friction_force_N, None) if use_force else None,
        friction_force_sd_N=load.friction_force_sd_N if use_force else 0.01,
        tol=cfg.inversion_tol)
    info = dict(out.info)
    info.update({"preset": scene.info.preset, "contact_radius_source": a_src,
                 "normal_force_N": load.normal_force_N, "load_source": load.source,
                 "steady_window_s": load.window_s,
                 "measured_friction_force_N": load.friction_force_N,
                 "measured_friction_force_sd_N": load.friction_force_sd_N,
                 "force_constraint": use_force})
    if load.warning:
        info["warnings"] = [*info["warnings"], f"force log: {load.warning}"]
    if load.friction_force_N is not None:
        _check_force_balance(info, load, field_source)
    return StressMap(**{**{k: getattr(out, k) for k in columns(StressMap)},
                        "info": info})


def _check_field_sign(field, contact_radius_m: float, load: MeasuredLoad,
                      source: str) -> None:
    """With a force log the field is measured against the stage (the rigid block), so under
    the lens the rubber's surface is dragged along the friction force: u_x has its sign.  A
    median u_x inside the contact of the other sign, beyond 5 median standard errors, is a
    flipped field (an error: the maps would be the mirror of the truth)."""
    X, Y = np.meshgrid(field.x_m, field.y_m)
    inside = field.mask & (np.hypot(X, Y) < contact_radius_m)
    if inside.sum() < 5:
        return
    ux = float(np.median(field.ux_m[inside]))
    sd = float(np.median(field.sigma_m[inside]))
    if ux * load.friction_force_N < 0 and abs(ux) > 5 * sd:
        raise InputError(
            f"{source}: inside the contact the median u_x is {ux:+.3g} m, against the force "
            f"log's friction force on the rubber ({load.friction_force_N:+.4g} N): the field's "
            "sign is flipped (u is the marker's image position minus its reference, lens "
            "frame, the rubber sliding towards +x)")


def _check_force_balance(info: dict, load: MeasuredLoad, source: str) -> None:
    """The maps' net shear against the force log's friction force.

    The draft path restores the measured force by a uniform correction, so the field's own
    force is the maps' minus that correction.  Opposite signs beyond 5 sd are a flipped field
    (an error: every map would be the mirror of the truth); a disagreement beyond 5 sd and
    10 % is a loud warning (the modulus, the contact or the field's calibration is off).
    """
    F_maps = float(info["friction_force_N"][0])
    F_field = F_maps - float((info.get("force_correction_N") or [0.0])[0])
    F_log, sd = float(load.friction_force_N), float(load.friction_force_sd_N)
    if F_field * F_log < 0 and abs(F_field) > 5 * sd:
        raise InputError(
            f"{source}: the field's shear pushes the rubber with {F_field:+.4g} N where the "
            f"force log's friction force is {F_log:+.4g} ± {sd:.2g} N: the field's sign is "
            "flipped (u is the marker's image position minus its reference, lens frame, the "
            "rubber sliding towards +x)")
    if abs(F_field - F_log) > max(5 * sd, 0.1 * abs(F_log)):
        info["warnings"] = [*info["warnings"], (
            f"the field's net shear ({F_field:+.4g} N) disagrees with the force log's "
            f"friction force ({F_log:+.4g} ± {sd:.2g} N) by "
            f"{100 * (F_field / F_log - 1):+.0f} %: check [substrate] youngs_modulus_Pa, the "
            "contact and the field's calibration")]


# --- the invert stage: its adapter for pipeline.run (settings, inputs, run) -----------------------


@dataclass(frozen=True, kw_only=True)
class InvertSummary(StageSummary):
    """The invert stage's record: the method, the λ rule, the fit, the local law."""

    stage: ClassVar[str] = "invert"
    method: str
    lambda_rule: str
    converged: bool
    iterations: int
    contact_radius_m: float
    chi2_per_datum: float | None = None  # the Krylov path's; the draft Fourier path has none
    shear_pressure_law: dict | None = None

    @property
    def error(self) -> Any:
        if self.chi2_per_datum is None:
            return {"lambda_rule": self.lambda_rule}
        return {"chi2_per_datum": self.chi2_per_datum}


SUMMARY = InvertSummary


def stage_settings(scene) -> dict:
    """What the maps depend on: ``[inversion]``, the lens, the block, the preset, the
    plateau's tolerance and whether the block is a layer."""
    d = scene.section_dict("inversion", "lens", "substrate")
    d["preset"] = scene.info.preset
    d["steady_tolerance"] = scene.displacement.steady_tolerance
    d["finite_thickness"] = scene.has("finite_thickness")
    return d


def stage_inputs(scene, run_dir) -> dict:
    """The displacement field and, where there is one, the force log."""
    from pipeline.layout import RunLayout

    lay = RunLayout(run_dir)
    out = {"displacement": lay.file("displacement", "displacement.npz")}
    log = lay.experiment_inputs(scene).get("force_log")
    if log is not None:
        out["force_log"] = log
    return out


def run_stage(scene, out, inputs: dict, progress: bool) -> InvertSummary:
    """Invert the field into ``stress.npz`` and ``inversion.json``."""
    from pipeline.displacement import DisplacementField
    from pipeline.forcelog import read_checked_log

    field = DisplacementField.load(inputs["displacement"])
    log = read_checked_log(scene, inputs["force_log"])[0] if "force_log" in inputs else None
    stress = invert_scene(scene, field, log, field_source=str(inputs["displacement"]))
    stress.write(out, effects=scene.resolved_effects())
    return InvertSummary.produced(stress.info)


__all__ = ["FourierShear", "KrylovTikhonov", "MeasuredLoad",
           "PressureSolution", "ShearInversion",
           "ShearOperator", "StressMap", "bin_field", "contact_support", "fourier_shear",
           "invert_displacement", "invert_scene", "invert_shear", "krylov_tikhonov",
           "measured_load", "memory_estimate", "pressure_from_lens",
           "surface_kernel", "traction_grid"]
