"""The shear solve: a (possibly sparse) lateral displacement field into shear tractions on the
support, by Krylov–Tikhonov in the standard form of a prior (:mod:`.priors`), with the force
log's friction force as two more observations, and the field's rigid offsets and the prior's
unpenalised trend eliminated exactly.

Elimination: with N the (weighted) data's columns of the nuisance parameters β (two offsets, the
trend's coefficients per component), N = Q R, the penalised part solves
min ‖P (A S z − b)‖² + λ‖z‖² with P = I − Q Qᵀ, and β = R⁻¹ Qᵀ (b − A S z).  The tractions
are t = M z + E b with E = T R⁻¹ Qᵀ (T the trend's map from β to tractions) and M = S − E A S.
Under white noise P b and Qᵀ b are independent, so the posterior covariance is
M (SᵀAᵀPAS + λI)⁻¹ Mᵀ + T R⁻¹R⁻ᵀ Tᵀ: every piece is the Krylov solve's or a small matrix."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from pipeline.inversion.krylov import (
    KrylovTikhonov,
    conjugate_gradients,
    krylov_tikhonov,
    quadratic_forms,
)
from pipeline.inversion.noise import Whitening, second_difference_scale
from pipeline.inversion.operators import ShearOperator
from pipeline.inversion.priors import IdentityPrior, Prior

if TYPE_CHECKING:
    from pipeline.displacement import TrackErrors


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
        Posterior standard deviations per cell from the Krylov basis, Pa: an upper bound
        (the prior's variance stays in the directions the basis has not met).  NaN off the
        support, where nothing is estimated, and everywhere when not asked for.
    offset_m
        Fitted rigid offset (2,), m.
    lam
        Regularisation weight, scale-free: λ / s_max² (s_max the largest singular value of
        the weighted operator).
    lam_rule
        How λ was chosen: ``given``, ``discrepancy``, ``scaled_discrepancy`` (the
        discrepancy could not be met with the stated σ: met with σ × ``noise_scale``, the
        field's own noise level from its second differences), ``ml`` (not met either way:
        λ and the noise scale by maximum likelihood) or ``gcv``.
    noise_scale
        The displacement noise over its stated σ, as the λ rule found it (1 unless
        ``lam_rule`` is ``ml``); the posterior sds and covariances include it.
    chi2, n_data
        Misfit ‖W (K t + c − u)‖² over the data (W the whitening, diag(1/σ) for independent
        cells) and the number of data.
    friction_force_N
        (F_x, F_y) = Σ t dA, N.
    iterations, converged
        Golub–Kahan steps and whether the solution settled within the tolerance.
    wall_time_s
        Time of the whole inversion, s.
    whitening
        The data's weighting (:class:`~pipeline.inversion.noise.Whitening`).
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
    prior: Prior | None = None
    noise_scale: float = 1.0
    normal: Callable[[NDArray], NDArray] | None = field(default=None, repr=False)
    nuisance: _Nuisance | None = field(default=None, repr=False)
    estimator: Callable[..., NDArray] | None = field(default=None, repr=False)
    whitening: Whitening | None = field(default=None, repr=False)

    def estimate(self, ux_m: NDArray, uy_m: NDArray, friction_force_N: NDArray | None = None,
                 rtol: float = 1e-5) -> NDArray:
        """The same estimator — support, prior, λ, weights, data cells, offsets and trend
        eliminated — applied to another field (ux_m, uy_m, m) on the same grid: its
        tractions (2, n) on the support, Pa.

        The regularised normal equations are solved by conjugate gradients preconditioned
        with this solve's Krylov basis (``rtol``: their relative residual).  When this solve
        had the force log's rows, ``friction_force_N`` (F_x, F_y), N, is the other field's
        measured force (the components this solve used).  For the estimator's bias on a
        known traction t: ``estimate(*op.apply(t)[:2], force of t)`` − t.

        Raises
        ------
        ValueError
            No Krylov basis kept, or a force needed and not given.
        RuntimeError
            The conjugate gradients did not converge.
        """
        if self.estimator is None:
            raise ValueError("the inversion kept no estimator")
        return self.estimator(ux_m, uy_m, friction_force_N, rtol)

    def covariance(self, Lx: NDArray, Ly: NDArray | None = None,
                   kind: str = "posterior", rtol: float = 1e-3) -> NDArray:
        """Posterior covariance of linear functionals Lx·t_x + Ly·t_y of the tractions, where
        the rows of ``Lx``, ``Ly`` (r × support cells, in the support's order) weight the
        support cells; r × r, Pa².

        Exact (conjugate gradients on the normal equations,
        :func:`~pipeline.inversion.krylov.quadratic_forms`) when the solve kept its normal
        operator, else the Krylov basis's upper bound.  ``kind="noise"``: the estimate's
        spread over the noise alone (exact only), without the prior's allowance for what the
        data do not fix; ``"both"``: the pair (posterior, noise) from one solve.  ``rtol``:
        the conjugate gradients' relative accuracy on each variance."""
        if self.krylov is None or self.krylov.basis is None:
            raise ValueError("the inversion kept no posterior")
        if kind not in ("posterior", "noise", "both"):
            raise ValueError(f"kind must be 'posterior', 'noise' or 'both', got {kind!r}")
        Lx = np.atleast_2d(np.asarray(Lx, float))
        Ly = np.zeros_like(Lx) if Ly is None else np.atleast_2d(np.asarray(Ly, float))
        # t = M z + E b: a functional L of t is the functional L M = (Mᵀ Lᵀ)ᵀ of the
        # coefficients plus the trend's least-squares part (independent of it)
        prior = self.prior or IdentityPrior(Lx.shape[1])
        if self.nuisance is None:
            G, trend = np.hstack([prior.adjoint(Lx), prior.adjoint(Ly)]), 0.0
        else:
            G, LK = self.nuisance.functionals(np.hstack([Lx, Ly]), prior)
            trend = LK @ LK.T
        s2 = self.krylov.noise_scale**2  # the likelihood's scale (a scaled σ is in the solve)
        if self.normal is None:
            if kind != "posterior":
                raise ValueError(f"kind={kind!r} needs the solve's normal operator")
            return s2 * (self.krylov.covariance(G) + trend)
        q = quadratic_forms(self.normal, self.krylov.lam, G, rtol=rtol,
                            precondition=self.krylov.preconditioner())
        if kind == "both":
            return s2 * (q.posterior + trend), s2 * (q.noise + trend)
        return s2 * ((q.posterior if kind == "posterior" else q.noise) + trend)

    def covariance_functions(self) -> tuple[Callable[[NDArray], NDArray],
                                            Callable[[NDArray], NDArray] | None]:
        """(L ↦ posterior covariance, L ↦ noise-only covariance) of functionals of t_x (rows
        over the support cells), sharing one conjugate-gradient solve per L; the second is
        ``None`` when the solve kept no normal operator."""
        if self.normal is None:
            return (lambda L: self.covariance(L)), None
        last: dict = {}

        def both(L: NDArray) -> tuple[NDArray, NDArray]:
            key = (np.shape(L), np.asarray(L, float).tobytes())
            if last.get("key") != key:
                last.update(key=key, value=self.covariance(L, kind="both"))
            return last["value"]

        return (lambda L: both(L)[0]), (lambda L: both(L)[1])


@dataclass(frozen=True)
class _Nuisance:
    """The exactly eliminated parameters of a solve (the offsets, the prior's trend): the
    orthonormal basis Q of their weighted data columns, K = T R⁻¹ (2n × p: the tractions per
    unit of Qᵀ b) and F = Qᵀ A S (p × 2n coefficients)."""

    Q: NDArray
    K: NDArray
    F: NDArray

    def project(self, r: NDArray) -> NDArray:
        """P r = r − Q Qᵀ r."""
        return r - self.Q @ (self.Q.T @ r)

    def functionals(self, L: NDArray, prior: Prior) -> tuple[NDArray, NDArray]:
        """For rows L (r × 2n) of tractions: the rows of L M on the coefficients (r × 2n),
        and L K (r × p), whose outer product is the trend's covariance."""
        n = prior.n
        LK = L @ self.K
        G = np.hstack([prior.adjoint(L[:, :n]), prior.adjoint(L[:, n:])]) - LK @ self.F
        return G, LK

    def map_rows(self, W: NDArray, prior: Prior) -> NDArray:
        """M applied to coefficient rows W (k × 2n): (k × 2n) tractions."""
        n = prior.n
        SW = prior.apply(W.reshape(-1, n)).reshape(-1, 2 * n)
        return SW - (W @ self.F.T) @ self.K.T

    def prior_variance(self, prior: Prior) -> NDArray:
        """diag(M Mᵀ) (2n,) = diag(S Sᵀ) − 2 diag(K F Sᵀ) + diag(K F Fᵀ Kᵀ)."""
        n, p = prior.n, self.K.shape[1]
        SF = prior.apply(self.F.reshape(p * 2, n)).reshape(p, 2 * n).T  # S Fᵀ: 2n × p
        return (np.tile(prior.variance(), 2) - 2.0 * np.sum(self.K * SF, axis=1)
                + np.sum((self.K @ (self.F @ self.F.T)) * self.K, axis=1))

    def trend_variance(self) -> NDArray:
        """diag(T R⁻¹ R⁻ᵀ Tᵀ) (2n,): the least-squares variance of the trend's part."""
        return np.sum(self.K**2, axis=1)


def _data_mask(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray) -> NDArray[np.bool_]:
    return np.isfinite(ux_m) & np.isfinite(uy_m) & np.isfinite(sigma_m) & (sigma_m > 0)


def invert_shear(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray, op: ShearOperator,
                 friction_force_N: tuple[float | None, float | None] | None = None,
                 friction_force_sd_N: float = 0.01, lam: float | None = None,
                 tol: float = 1e-3, max_iterations: int = 600,
                 posterior: bool = True, prior: Prior | None = None,
                 centred: tuple[NDArray, NDArray, NDArray] | None = None,
                 shared: TrackErrors | None = None) -> ShearInversion:
    """Tikhonov inversion of a (possibly sparse) displacement field into shear tractions.

    Minimises χ²(t, c) + λ‖z‖² over t = S z (S the ``prior``, :mod:`.priors`) and the rigid
    offsets c: the standard form, so λ's rule and the posterior hold for any prior.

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
        (χ² = number of data − 2 offsets), maximum likelihood of λ and a noise scale when
        that cannot be met (:func:`~pipeline.inversion.krylov.choose_lambda`).
    tol
        Relative change of the solution between checks at which the Krylov iteration stops.
    max_iterations
        Cap on the Golub–Kahan steps (one forward and one adjoint operator each).
    posterior
        Standard-deviation maps from the Krylov basis (nearly free).
    prior
        The tractions' prior (:func:`~pipeline.inversion.priors.make_prior`); ``None``: the
        identity (zeroth-order Tikhonov).
    centred
        (u_x, u_y, σ) of the same cells at their centres, m, when the data are stated where
        their samples lie (``op.offsets_m``): the field's own noise level is read off their
        second differences (:func:`~pipeline.inversion.noise.second_difference_scale`),
        which the offsets' changes from cell to cell would otherwise dominate; ``None``: the
        data are at the centres.
    shared
        The errors markers share along their tracks
        (:meth:`~pipeline.displacement.DisplacementField.track_errors`, included in
        ``sigma_m``): the misfit is weighed with their correlation
        (:class:`~pipeline.inversion.noise.Whitening`); ``None``: independent cells.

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
    prior = prior or IdentityPrior(n)
    if prior.n != n:
        raise ValueError(f"the prior has {prior.n} cells, the support {n}")
    dA = op.traction_cell_m**2
    # rows of the force constraint: the components that were measured
    fc = [] if friction_force_N is None else [c for c in range(2)
                                              if friction_force_N[c] is not None]
    has_force = bool(fc)
    sf = 1.0 / friction_force_sd_N if has_force else 0.0

    trend = prior.trend()
    zero_force = np.zeros(len(fc))

    wh = Whitening.of(sigma_m[data], np.flatnonzero(data.ravel()), shared, data.size)

    def solve(sigma_scale: float):
        """The Krylov solve with the field's σ multiplied by ``sigma_scale``."""
        def whiten(v):
            return wh.apply(v) / sigma_scale

        def forward(t):  # tractions (2, n) → the weighted data (and force rows)
            U = op.apply(t)
            out = [whiten(U[0][data]), whiten(U[1][data])]
            if has_force:
                out.append(sf * dA * t.sum(axis=1)[fc])
            return np.concatenate(out)

        def adjoint(r):
            G = np.zeros((2, *op.shape))
            G[0][data] = wh.adjoint(r[:nd]) / sigma_scale
            G[1][data] = wh.adjoint(r[nd:2 * nd]) / sigma_scale
            out = op.adjoint(G)
            if has_force:
                out[fc] += (sf * dA * r[2 * nd:])[:, None]
            return out

        # the nuisance columns: an offset per component (no force), the trend per component
        one = whiten(np.ones(nd))
        cols = [np.concatenate([one, 0 * one, zero_force]),
                np.concatenate([0 * one, one, zero_force])]
        Tmap = [np.zeros(2 * n), np.zeros(2 * n)]  # the tractions each column stands for
        for c in range(2):
            for f in trend:
                tc = np.zeros((2, n))
                tc[c] = f
                cols.append(forward(tc))
                Tmap.append(tc.ravel())
        Q, R = np.linalg.qr(np.stack(cols, axis=1))
        K = np.linalg.solve(R.T, np.stack(Tmap)).T  # T R⁻¹
        F = np.stack([prior.adjoint(adjoint(q)).ravel() for q in Q.T])  # Qᵀ A S
        nu = _Nuisance(Q, K, F)

        def matvec(z):
            return nu.project(forward(prior.apply(z.reshape(2, n))))

        def rmatvec(r):
            return prior.adjoint(adjoint(nu.project(r))).ravel()

        force = ([sf * np.array([friction_force_N[c] for c in fc], float)]
                 if has_force else [])
        b_raw = np.concatenate([whiten(ux_m[data]), whiten(uy_m[data]), *force])
        b = nu.project(b_raw)
        res = krylov_tikhonov(matvec, rmatvec, b, 2 * n, target=float(b.size - Q.shape[1]),
                              lam=lam, tol=tol, max_iterations=max_iterations,
                              posterior=posterior,
                              observe=lambda z: prior.apply(z.reshape(2, n)).ravel())
        def tractions(z, data_raw):
            # the tractions M z + E b = S z + K Qᵀ (b − A S z)
            tS = prior.apply(z.reshape(2, n))
            return (tS.ravel() + K @ (Q.T @ (data_raw - forward(tS)))).reshape(2, n)

        def normal(z):
            return rmatvec(matvec(z))

        def estimator(ux_new, uy_new, force_new, rtol):
            if res.basis is None:
                raise ValueError("the inversion kept no Krylov basis to precondition with")
            rows = [whiten(ux_new[data]), whiten(uy_new[data])]
            if has_force:
                if force_new is None:
                    raise ValueError("this solve used the force log: give the other "
                                     "field's friction_force_N")
                rows.append(sf * np.asarray(force_new, float)[fc])
            new_raw = np.concatenate(rows)
            z, ok = conjugate_gradients(lambda v: normal(v) + res.lam * v,
                                        rmatvec(nu.project(new_raw)),
                                        precondition=res.preconditioner(), rtol=rtol)
            if not ok:
                raise RuntimeError(f"the estimator's normal equations did not reach a "
                                   f"relative residual of {rtol:g} in 3000 steps")
            return tractions(z, new_raw)

        return res, normal, nu, tractions(res.x, b_raw), estimator

    res, normal, nu, t, estimator = solve(1.0)
    rule, noise_scale = res.rule, res.noise_scale
    if res.rule == "ml":
        # the data are noisier than their σ says: read the level off the field's own second
        # differences and hold the discrepancy principle to it; keep the likelihood's λ only
        # where the field does not look noisier (then the model, not σ, misses the data)
        rough = second_difference_scale(*(centred or (ux_m, uy_m, sigma_m)), shared=shared)
        if np.isfinite(rough) and rough > 1.0:
            res2, normal2, nu2, t2, estimator2 = solve(rough)
            if res2.rule == "discrepancy":
                res, normal, nu, t, estimator = res2, normal2, nu2, t2, estimator2
                rule, noise_scale = "scaled_discrepancy", rough
    # the rigid offsets by generalised least squares, and the misfit in the field's σ
    U = op.apply(t)
    one = wh.apply(np.ones(nd))
    misfit = [wh.apply(u[data] - U[c][data]) for c, u in enumerate((ux_m, uy_m))]
    offset = np.array([one @ r for r in misfit]) / (one @ one)
    chi2 = float(sum(np.sum((r - o * one) ** 2) for r, o in zip(misfit, offset, strict=True)))
    shape = op.support.shape
    tx, ty = np.zeros(shape), np.zeros(shape)
    tx[op.support], ty[op.support] = t[0], t[1]
    # NaN off the support: nothing is estimated there (not "known to be zero")
    sdx, sdy = np.full(shape, np.nan), np.full(shape, np.nan)
    if res.posterior_var is not None:
        # the likelihood's noise scale is outside the solve; a scaled σ is inside it
        sd = res.noise_scale * np.sqrt(posterior_variance(res, prior, nu)).reshape(2, n)
        sdx[op.support], sdy[op.support] = sd[0], sd[1]
    return ShearInversion(
        x_m=op.x_m, y_m=op.y_m, shear_x_Pa=tx, shear_y_Pa=ty, shear_x_sd_Pa=sdx,
        shear_y_sd_Pa=sdy, offset_m=offset, lam=res.lam / max(res.s_max, 1e-300) ** 2,
        lam_rule=rule, noise_scale=noise_scale,
        chi2=chi2, n_data=2 * nd, friction_force_N=t.sum(axis=1) * dA,
        iterations=res.iterations, converged=res.converged,
        wall_time_s=time.perf_counter() - t0, krylov=res, prior=prior,
        normal=normal, nuisance=nu, estimator=estimator, whitening=wh)


def posterior_variance(res: KrylovTikhonov, prior: Prior, nuisance: _Nuisance | None = None,
                       chunk: int = 64) -> NDArray:
    """diag of the tractions' posterior covariance (2n,), from the Krylov basis:
    M C_z Mᵀ plus the trend's least-squares variance (M = S without ``nuisance``).

    C_z ≈ I/λ − Wᵀ diag(s²/(λ(s² + λ))) W on the coefficients (exact on the Krylov subspace,
    the prior outside it), so diag(M C_z Mᵀ) = diag(M Mᵀ)/λ − Σ_k d_k (M w_k)²: the prior's
    variance less what the data explain, the rows of W mapped by M in chunks."""
    if res.basis is None:  # zero data: nothing learnt, and no scale for the prior
        return np.full(2 * prior.n, np.inf)
    W, s = res.basis
    lam = res.lam
    d = s * s / (lam * (s * s + lam))
    n = prior.n
    explained = np.zeros(W.shape[1])
    for i in range(0, W.shape[0], chunk):
        if nuisance is None:
            MW = prior.apply(W[i:i + chunk].reshape(-1, n)).reshape(-1, 2 * n)
        else:
            MW = nuisance.map_rows(W[i:i + chunk], prior)
        explained += (d[i:i + chunk, None] * MW * MW).sum(axis=0)
    if nuisance is None:
        return np.clip(np.tile(prior.variance(), 2) / lam - explained, 0.0, None)
    return (np.clip(nuisance.prior_variance(prior) / lam - explained, 0.0, None)
            + nuisance.trend_variance())
