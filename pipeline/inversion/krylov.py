"""Tikhonov regularisation by hybrid Golub–Kahan bidiagonalisation: one Krylov basis serves every
λ, chosen on the small projected problem (the discrepancy principle, GCV where it cannot be met),
and the same basis gives the posterior covariance.  :func:`choose_lambda` is the one λ rule of
every inversion path (Krylov and Fourier)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy import optimize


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
        ``"given"``, ``"discrepancy"``, ``"ml"`` (discrepancy unattainable: λ and the noise
        scale by maximum likelihood) or ``"gcv"`` (no noise level given).
    residual2
        ‖A x − b‖².
    iterations
        Golub–Kahan steps (each one A and one Aᵀ product).
    converged
        Whether the relative change of x between two checks fell below the tolerance.
    s_max
        Largest singular value of A seen (λ / s_max² is the scale-free weight).
    posterior_var
        diag((AᵀA + λI)⁻¹) (``None`` unless asked for), in units of the noise as given: the
        posterior is ``noise_scale²`` times it.
    noise_scale
        The data's noise sd over the one assumed (1 unless ``rule`` is ``"ml"``).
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
    noise_scale: float = 1.0

    def covariance(self, L: NDArray) -> NDArray:
        """L C Lᵀ for the rows of L (r × n), with C ≈ (AᵀA + λI)⁻¹ from the Krylov basis:
        the posterior covariance of r linear functionals of x."""
        if self.basis is None:
            raise ValueError("no Krylov basis kept")
        W, s = self.basis
        WL = W @ L.T
        d = s * s / (self.lam * (s * s + self.lam))
        return L @ L.T / self.lam - WL.T @ (d[:, None] * WL)

    def preconditioner(self) -> Callable[[NDArray], NDArray]:
        """v ↦ M⁻¹ v ≈ (AᵀA + λI)⁻¹ v from the Krylov basis, for :func:`quadratic_forms`:
        exact on the basis's Ritz directions, 1/(λ + s_min²) on the rest (s_min the smallest
        Ritz value: the directions the basis has not met lie below it).  It turns the creep
        of plain CG (hundreds of steps, ~5 % short) into a few tens of steps."""
        if self.basis is None:
            raise ValueError("no Krylov basis kept")
        W, s = self.basis
        lam, rest = self.lam, self.lam + float(s[-1]) ** 2

        def apply(v: NDArray) -> NDArray:
            Wv = W @ v
            return W.T @ (Wv / (s * s + lam)) + (v - W.T @ Wv) / rest

        return apply


def _projected(B: NDArray, beta0: float):
    P, s, Qt = np.linalg.svd(B, full_matrices=False)
    g = beta0 * P[0]
    floor = max(beta0**2 - float(g @ g), 0.0)  # the part of b outside the Krylov range
    return s, Qt, g, floor


def _residual2(lam: float, s: NDArray, g: NDArray, floor: float) -> float:
    return float(np.sum((lam / (s * s + lam) * g) ** 2) + floor)


class QuadraticForms(NamedTuple):
    """Result of :func:`quadratic_forms`: r × r covariances of r functionals."""

    posterior: NDArray  # G H⁻¹ Gᵀ, H = AᵀA + λI: noise and the prior's spread
    noise: NDArray  # G H⁻¹ AᵀA H⁻¹ Gᵀ: the estimate's spread over noise alone
    converged: bool


def quadratic_forms(normal: Callable[[NDArray], NDArray], lam: float, G: NDArray, *,
                    rtol: float = 1e-3, max_iterations: int = 3000,
                    precondition: Callable[[NDArray], NDArray] | None = None
                    ) -> QuadraticForms:
    """G (AᵀA + λI)⁻¹ Gᵀ for a few rows G (r × n), by conjugate gradients: exact posterior
    covariances of r linear functionals.

    The Krylov basis of :func:`krylov_tikhonov` is built from the data and keeps the prior's
    1/λ in every direction it has not met; a functional spread over many cells (a mean, a
    fitted slope) under a correlated prior has most of its prior variance in such directions
    and its posterior sd comes out several times too large.  CG on (AᵀA + λI) y = g started
    from each row converges where that row needs it: gᵀy_k grows monotonically to gᵀ(AᵀA +
    λI)⁻¹g (a lower bound at every step, the Krylov value an upper one).

    Parameters
    ----------
    normal
        x ↦ AᵀA x.
    lam
        λ (absolute, as in :class:`KrylovTikhonov`).
    G
        The functionals' rows (r × n).
    precondition
        v ↦ M⁻¹ v, symmetric positive definite (:meth:`KrylovTikhonov.preconditioner`).
    rtol
        Stop a row when the steps still to come are estimated to add less than ``rtol`` of
        its quadratic form (the last ten steps' geometric decay, summed to infinity: CG on an
        ill-conditioned system creeps, and a bare last-step test stops ~5 % short).
    max_iterations
        Cap on the CG steps of each row (one ``normal`` each).

    Returns
    -------
    QuadraticForms
        The posterior covariance G H⁻¹ Gᵀ; the noise-only covariance G H⁻¹ AᵀA H⁻¹ Gᵀ of
        the regularised estimate (what repeating the measurement would scatter it by: the
        posterior less λ‖H⁻¹Gᵀ‖², the spread the prior allows in what the data do not fix);
        and whether every row met ``rtol``.
    """
    G = np.atleast_2d(np.asarray(G, float))
    Y = np.zeros_like(G)
    ok = True
    for i, g in enumerate(G):
        if not np.any(g):
            continue
        q, settled = 0.0, False
        steps: list[float] = []
        for k, (y, _, step) in enumerate(_cg_steps(lambda v: normal(v) + lam * v, g,
                                                   precondition, max_iterations)):
            Y[i] = y
            steps.append(step)  # gᵀy_k grows by α‖r‖² > 0 a step
            q += step
            if k >= 10:
                rho = min((steps[-1] / steps[-11]) ** 0.1, 0.999)
                if steps[-1] * rho / (1.0 - rho) <= rtol * q:
                    settled = True
                    break
        ok = ok and settled
    C = G @ Y.T
    N = Y @ np.array([normal(y) for y in Y]).T
    return QuadraticForms(0.5 * (C + C.T), 0.5 * (N + N.T), ok)


def _cg_steps(apply: Callable[[NDArray], NDArray], g: NDArray,
              precondition: Callable[[NDArray], NDArray] | None, max_iterations: int):
    """Preconditioned conjugate gradients on apply(y) = g from y = 0: after each step yields
    (y, the residual g − apply(y), α rᵀM⁻¹r — what the step added to gᵀy)."""
    y, r = np.zeros_like(g), g.copy()
    h = r if precondition is None else precondition(r)
    p, rr = h.copy(), float(r @ h)
    for _ in range(max_iterations):
        Ap = apply(p)
        alpha = rr / float(p @ Ap)
        y += alpha * p
        r -= alpha * Ap
        step = alpha * rr
        h = r if precondition is None else precondition(r)
        rr_new = float(r @ h)
        p = h + (rr_new / rr) * p
        rr = rr_new
        yield y, r, step


def conjugate_gradients(apply: Callable[[NDArray], NDArray], g: NDArray, *,
                        precondition: Callable[[NDArray], NDArray] | None = None,
                        rtol: float = 1e-6, max_iterations: int = 3000
                        ) -> tuple[NDArray, bool]:
    """y with apply(y) = g for a symmetric positive definite ``apply``, by (preconditioned)
    conjugate gradients: stops when ‖g − apply(y)‖ ≤ ``rtol`` ‖g‖; returns (y, converged)."""
    stop = rtol * float(np.linalg.norm(g))
    y = np.zeros_like(g)
    if float(np.linalg.norm(g)) <= stop:
        return y, True
    for y, r, _ in _cg_steps(apply, g, precondition, max_iterations):
        if float(np.linalg.norm(r)) <= stop:
            return y, True
    return y, False


class LambdaChoice(NamedTuple):
    """λ, the rule that chose it, and the noise scale it implies (1 where the noise is taken
    as given)."""

    lam: float
    rule: str
    noise_scale: float = 1.0


def choose_lambda(misfit: Callable[[float], float], gcv: Callable[[float], float],
                  target: float | None, log_lo: float, log_hi: float, *,
                  misfit_hi: float | None = None, grid_points: int = 181,
                  xtol: float = 1e-4,
                  likelihood: Callable[[float], tuple[float, float]] | None = None
                  ) -> LambdaChoice:
    """The regularisation weight λ — one rule for every inversion path.

    1. Morozov's discrepancy principle (misfit = the noise's expectation) where it can be
       met.
    2. Where it cannot — the misfit at the weakest regularisation already exceeds the
       target: the data are noisier than their stated σ (errors shared along a marker's
       track, fixed-pattern noise) — λ and a common noise scale s by maximum likelihood
       (the Gaussian prior and noise of Tikhonov's Bayesian reading; Wahba 1985, Hansen
       2010 §5.5).  Unlike GCV, whose minimum runs off to a tiny λ when errors are mildly
       correlated, the likelihood also fits s, so a σ 25 % too small gives s ≈ 1.25 and
       nearly the λ the true σ would; the posterior is then scaled by s².
    3. GCV when no noise level is given (``target`` None) or no likelihood is supplied.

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
        The coarse grid over the range for GCV and the likelihood (then a bounded
        refinement between the grid neighbours of the minimum, to 1e-3 in ln λ), and the
        discrepancy root's tolerance in ln λ.
    likelihood
        ln λ ↦ (negative log-likelihood profiled over the noise scale, the noise variance
        factor s² at that λ).

    Returns
    -------
    LambdaChoice
        ``(lam, rule, noise_scale)``, rule ``"discrepancy"``, ``"ml"`` or ``"gcv"``.
    """
    hi_value = misfit(log_hi) if misfit_hi is None else misfit_hi
    if target is not None and misfit(log_lo) < target < hi_value:
        root = optimize.brentq(lambda ll: np.log(misfit(ll) / target), log_lo, log_hi,
                               xtol=xtol)
        return LambdaChoice(float(np.exp(root)), "discrepancy")
    if target is not None and likelihood is not None:
        ll = _grid_minimum(lambda v: likelihood(v)[0], log_lo, log_hi, grid_points)
        return LambdaChoice(float(np.exp(ll)), "ml", float(np.sqrt(likelihood(ll)[1])))
    return LambdaChoice(float(np.exp(_grid_minimum(gcv, log_lo, log_hi, grid_points))), "gcv")


def _grid_minimum(f: Callable[[float], float], lo: float, hi: float, points: int) -> float:
    """Minimiser of f on [lo, hi]: a coarse grid, then bounded refinement around its best."""
    grid = np.linspace(lo, hi, points)
    i = int(np.argmin([f(v) for v in grid]))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    return float(optimize.minimize_scalar(f, bounds=(a, b), method="bounded",
                                          options={"xatol": 1e-3}).x)


def _choose_lambda(s: NDArray, g: NDArray, floor: float, beta0: float, target: float | None,
                   m: int) -> LambdaChoice:
    """λ on the projected problem (:func:`choose_lambda`; the misfit at λ → ∞ is β0²).

    The likelihood of the weighted data b ~ N(0, s² (I + A Aᵀ/λ)) is evaluated on the
    Krylov projection: along its k left singular vectors the variance is s²(1 + s_i²/λ), on
    the rest of the data space (the part of b outside, ``floor``) s² alone; s² is profiled
    out, s²(λ) = (Σ λ/(s_i² + λ) g_i² + floor) / n with n the data's degrees of freedom.
    """
    s2max = float(s[0] ** 2)
    dof = float(target) if target is not None else float(m)

    def misfit(ll):
        return _residual2(np.exp(ll), s, g, floor)

    def gcv(ll):
        lam = np.exp(ll)
        dof_r = m - np.sum(s * s / (s * s + lam))
        return _residual2(lam, s, g, floor) / max(dof_r, 1e-12) ** 2

    def likelihood(ll):
        lam = np.exp(ll)
        scale2 = float(np.sum(lam / (s * s + lam) * g * g) + floor) / dof
        nll = 0.5 * (dof * np.log(max(scale2, 1e-300)) + float(np.sum(np.log1p(s * s / lam))))
        return nll, scale2

    return choose_lambda(misfit, gcv, target, np.log(1e-14 * s2max), np.log(1e4 * s2max),
                         misfit_hi=beta0**2, likelihood=likelihood)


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
                    posterior: bool = False,
                    observe: Callable[[NDArray], NDArray] | None = None) -> KrylovTikhonov:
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
    observe
        What the stopping rule watches, x ↦ y (default: x itself): in the standard form of a
        prior, t = S x, the tractions — the coefficients x may keep changing along directions
        S all but erases.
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
            lam_k, rule, scale = _choose_lambda(s, g, floor, beta0, target, m)
        else:  # scale-free: relative to the largest singular value, which settles first
            lam_k, rule, scale = lam * float(s[0]) ** 2, "given", 1.0
        y = Qt.T @ (s * g / (s * s + lam_k))
        return V[:k].T @ y, lam_k, rule, _residual2(lam_k, s, g, floor), s, Qt, scale, floor

    x_prev, lam_prev, floor_prev = None, None, None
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
            x, lam_k, floor = result[0], result[1], result[7]
            y = x if observe is None else observe(x)
            if x_prev is not None:
                dx = np.linalg.norm(y - x_prev) / max(np.linalg.norm(y), 1e-300)
                settled = abs(np.log(lam_k / lam_prev)) < 0.05
                # the likelihood reads the data outside the basis as noise: trust it once
                # the basis has stopped taking signal out of that part (it settles)
                if result[2] == "ml":
                    settled = settled and abs(floor - floor_prev) <= 0.01 * floor
                converged = dx <= tol and settled
            x_prev, lam_prev, floor_prev = y, lam_k, floor
            if converged or breakdown or k == kmax:
                converged = converged or breakdown
                break
        v = _reorthogonalise(rmatvec(U[k]) - beta[k] * V[k - 1], V[:k])
        alpha[k] = np.linalg.norm(v)
        if alpha[k] <= 1e-13 * alpha[0]:  # Aᵀ r vanishes: the Krylov space is exact
            result, converged = projected(k), True
            break
        V[k] = v / alpha[k]
    x, lam_k, rule, r2, s, Qt, scale, _ = result
    var, basis = None, None
    if posterior:
        # C ≈ V Q diag(1/(s²+λ)) Qᵀ Vᵀ + (I − V Vᵀ)/λ
        W = Qt @ V[:k]
        var = 1.0 / lam_k - ((s * s / (lam_k * (s * s + lam_k)))[:, None] * W * W).sum(axis=0)
        var = np.clip(var, 0.0, None)
        basis = (W, s)
    return KrylovTikhonov(x=x, lam=float(lam_k), rule=rule, residual2=float(r2), iterations=k,
                          converged=bool(converged), s_max=float(s[0]), posterior_var=var,
                          basis=basis, noise_scale=float(scale))
