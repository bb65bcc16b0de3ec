"""Priors of the shear inversion: what the tractions are expected to look like before the data.

Every prior is a linear map x = S z from white coefficients z (unit variance, penalised as
λ‖z‖²) to the tractions x on the support, so the Krylov–Tikhonov solve, its λ rule and its
posterior work unchanged for any of them (the *standard form* of Tikhonov regularisation,
Hansen 2010, *Discrete Inverse Problems*, §8.4): the solve minimises ‖A S z − b‖² + λ‖z‖²,
the tractions' prior covariance is S Sᵀ/λ and their posterior S (SᵀAᵀAS + λI)⁻¹ Sᵀ.

- :class:`IdentityPrior` — zeroth-order Tikhonov, S = I: every cell independent.  It puts the
  traction where the data are: on a field sampled along marker tracks the maps stripe at the
  track spacing.
- :class:`SmoothPrior` — a Gaussian-process prior inside the contact: S is a Gaussian filter
  restricted to the contact (scaled so that every cell keeps the prior variance 1/λ), so the
  shear is smooth over ``correlation_length_m`` inside the contact and the cells of the margin
  stay independent.  No correlation crosses the contact's edge, which stays as sharp as the
  traction grid: the shear of a lens on rubber falls to zero where the contact ends.

A prior may also name a *trend*: functions on the support whose coefficients carry no penalty
at all (the null space of the regulariser, Hansen 2010 §8.4, eliminated exactly by the shear
solve like the field's rigid offsets).  The smooth prior's trend inside the contact is
a + b x + c y + d p (``"pressure"``, the default: p the lens's pressure map) or a + b x + c y
(``"linear"``): the mean shear, its gradient and its dependence on the local pressure — both
hypotheses of the friction law, τ independent of p and τ ∝ p — are measured by the data alone,
by least squares, instead of being shrunk toward zero with the rest of the field; the prior
describes only the departures from them, and favours neither hypothesis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

PRIORS = ("identity", "smooth")  # the names [inversion] prior takes
TRENDS = ("pressure", "linear", "none")  # the smooth prior's unpenalised part


class Prior(Protocol):
    """What the shear solve needs of a prior: x = S z, Sᵀ, and diag(S Sᵀ)."""

    n: int
    name: str

    def apply(self, z: NDArray) -> NDArray: ...

    def adjoint(self, x: NDArray) -> NDArray: ...

    def variance(self) -> NDArray: ...

    def trend(self) -> NDArray: ...

    def to_dict(self) -> dict: ...


@dataclass(frozen=True)
class IdentityPrior:
    """S = I: zeroth-order Tikhonov (each traction cell independent, variance 1/λ)."""

    n: int
    name: str = "identity"

    def apply(self, z: NDArray) -> NDArray:
        """x = S z for coefficients (…, n): each row one field of the support."""
        return z

    def adjoint(self, x: NDArray) -> NDArray:
        """Sᵀ x for (…, n)."""
        return x

    def variance(self) -> NDArray:
        """diag(S Sᵀ) per support cell (n,): the prior variance in units of 1/λ."""
        return np.ones(self.n)

    def trend(self) -> NDArray:
        """No unpenalised functions: (0, n)."""
        return np.zeros((0, self.n))

    def to_dict(self) -> dict:
        return {"prior": self.name}


def linear_trend(support: NDArray[np.bool_], region: NDArray[np.bool_]) -> NDArray:
    """1, (x − x̄)/ρ, (y − ȳ)/ρ on the cells of ``region`` (x̄, ȳ its centroid, ρ its rms
    radius, in cells), zero on the rest of the support: (3, support cells); fewer rows when
    the region has too few cells to fix them."""
    iy, ix = np.nonzero(support)
    inside = region[support]
    if inside.sum() < 6:  # a handful of cells: the mean alone, or nothing
        return np.zeros((0, iy.size)) if not inside.any() else inside[None].astype(float)
    xc, yc = ix[inside].mean(), iy[inside].mean()
    rho = float(np.sqrt(np.mean((ix[inside] - xc) ** 2 + (iy[inside] - yc) ** 2)))
    T = np.zeros((3, iy.size))
    T[0, inside] = 1.0
    T[1, inside] = (ix[inside] - xc) / rho
    T[2, inside] = (iy[inside] - yc) / rho
    return T


def _gaussian_weights(sigma_cells: float) -> NDArray:
    """Normalised 1-D Gaussian weights of sd ``sigma_cells``, truncated at 4 sd."""
    r = max(1, int(np.ceil(4.0 * sigma_cells)))
    k = np.arange(-r, r + 1, dtype=float)
    w = np.exp(-0.5 * (k / sigma_cells) ** 2)
    return w / w.sum()


@dataclass(frozen=True)
class SmoothPrior:
    """Gaussian-process prior inside the contact, independent cells in the margin.

    Parameters
    ----------
    support
        Traction cells solved for (2-D bool; the order of the coefficients).
    region
        Cells of the support inside which the shear is correlated (the contact), 2-D bool.
    cell_m
        Traction cell size, m.
    correlation_length_m
        ℓ of the prior covariance exp(−r²/2ℓ²) between two cells of the region, m.
    trend_kind
        ``"linear"``: the mean and gradient of the shear over the region are unpenalised
        (:func:`linear_trend`); ``"pressure"``: those and each map of ``trend_fields``;
        ``"none"``: a zero-mean prior, which shrinks the mean shear toward zero where the data
        are sparse.
    trend_fields
        Maps on the traction grid (2-D, the support's shape) added to the trend by
        ``"pressure"``: the lens's pressure.
    """

    support: NDArray[np.bool_]
    region: NDArray[np.bool_]
    cell_m: float
    correlation_length_m: float
    trend_kind: str = "pressure"
    trend_fields: tuple[NDArray, ...] = ()
    name: str = "smooth"
    _w: NDArray = field(init=False, repr=False)
    _scale: NDArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if any(np.shape(f) != self.support.shape for f in self.trend_fields):
            raise ValueError("every trend field must be a map of the support's shape")
        if self.correlation_length_m <= 0:
            raise ValueError("correlation_length_m must be > 0")
        if (self.region & ~self.support).any():
            raise ValueError("the correlated region must lie inside the support")
        if self.trend_kind not in TRENDS:
            raise ValueError(f"trend must be one of {TRENDS}, got {self.trend_kind!r}")
        # S = D M G M: the filter G of sd ℓ/√2 (so that G Gᵀ has sd ℓ), M the region's mask,
        # D = diag(1/√diag(M G G M)) keeps every cell's prior variance at 1
        w = _gaussian_weights(self.correlation_length_m / np.sqrt(2.0) / self.cell_m)
        object.__setattr__(self, "_w", w)
        var = self._filter(self.region.astype(float), w * w)
        inside = self.region[self.support]
        scale = np.ones(int(self.support.sum()))
        scale[inside] = 1.0 / np.sqrt(var[self.region])
        object.__setattr__(self, "_scale", scale)

    @property
    def n(self) -> int:
        return int(self.support.sum())

    def _filter(self, grid: NDArray, w: NDArray) -> NDArray:
        """The separable filter w ⊗ w over the last two axes (zero outside the grid)."""
        g = ndimage.correlate1d(grid, w, axis=-2, mode="constant")
        return ndimage.correlate1d(g, w, axis=-1, mode="constant")

    def _smooth(self, v: NDArray) -> NDArray:
        """M G M on the region, identity on the margin, for rows v (m, n) on the support
        (a symmetric map)."""
        grid = np.zeros((v.shape[0], *self.support.shape))
        grid[:, self.support] = v
        grid[:, ~self.region] = 0.0
        out = v.copy()
        out[:, self.region[self.support]] = self._filter(grid, self._w)[:, self.region]
        return out

    def apply(self, z: NDArray) -> NDArray:
        """x = S z for coefficients (…, n): each row one field of the support."""
        z = np.asarray(z, float)
        return (self._scale * self._smooth(z.reshape(-1, self.n))).reshape(z.shape)

    def adjoint(self, x: NDArray) -> NDArray:
        """Sᵀ x for (…, n): M G M D."""
        x = np.asarray(x, float)
        return self._smooth(self._scale * x.reshape(-1, self.n)).reshape(x.shape)

    def variance(self) -> NDArray:
        """diag(S Sᵀ) per support cell: 1 everywhere (the scale D sees to it)."""
        return np.ones(self.n)

    def trend(self) -> NDArray:
        """The unpenalised functions on the support, (k, n): linear over the region, or
        none."""
        if self.trend_kind == "none":
            return np.zeros((0, self.n))
        T = linear_trend(self.support, self.region)
        if self.trend_kind == "linear" or T.shape[0] < 3:
            return T
        inside = self.region[self.support]
        rows = [T]
        for f in self.trend_fields:
            v = np.where(inside, np.asarray(f, float)[self.support], 0.0)
            basis = np.linalg.qr(np.vstack(rows).T)[0]
            rest = v - basis @ (basis.T @ v)
            # a field (nearly) in the span of the others adds nothing the data could fix
            if np.linalg.norm(rest) > 1e-3 * np.linalg.norm(v):
                rows.append(v[None] / np.sqrt(np.mean(v[inside] ** 2)))
        return np.vstack(rows)

    def to_dict(self) -> dict:
        used = "linear" if self.trend_kind == "pressure" and not self.trend_fields \
            else self.trend_kind
        return {"prior": self.name, "correlation_length_m": self.correlation_length_m,
                "trend": used}


def make_prior(name: str, support: NDArray[np.bool_], region: NDArray[np.bool_],
               cell_m: float, correlation_length_m: float | None = None,
               trend: str = "pressure", pressure_Pa: NDArray | None = None
               ) -> IdentityPrior | SmoothPrior:
    """The prior ``name`` (one of :data:`PRIORS`) on a support.

    Parameters
    ----------
    name
        ``"identity"`` or ``"smooth"``.
    support, region
        The traction cells solved for, and those inside the contact (2-D bool).
    cell_m
        Traction cell size, m.
    correlation_length_m
        The smooth prior's ℓ, m (required for ``"smooth"``).
    trend
        The smooth prior's unpenalised part, one of :data:`TRENDS`; ``"pressure"`` without a
        ``pressure_Pa`` map is ``"linear"``.
    pressure_Pa
        The lens's pressure on the traction grid (2-D), Pa, for the ``"pressure"`` trend.
    """
    if name == "identity":
        return IdentityPrior(int(support.sum()))
    if name == "smooth":
        if correlation_length_m is None:
            raise ValueError("the smooth prior needs correlation_length_m")
        fields = () if pressure_Pa is None else (np.asarray(pressure_Pa, float),)
        return SmoothPrior(support, region & support, cell_m, correlation_length_m, trend,
                           fields)
    raise ValueError(f"prior must be one of {PRIORS}, got {name!r}")
