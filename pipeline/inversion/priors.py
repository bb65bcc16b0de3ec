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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

PRIORS = ("identity", "smooth")  # the names [inversion] prior takes


class Prior(Protocol):
    """What the shear solve needs of a prior: x = S z, Sᵀ, and diag(S Sᵀ)."""

    n: int
    name: str

    def apply(self, z: NDArray) -> NDArray: ...

    def adjoint(self, x: NDArray) -> NDArray: ...

    def variance(self) -> NDArray: ...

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

    def to_dict(self) -> dict:
        return {"prior": self.name}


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
    """

    support: NDArray[np.bool_]
    region: NDArray[np.bool_]
    cell_m: float
    correlation_length_m: float
    name: str = "smooth"
    _w: NDArray = field(init=False, repr=False)
    _scale: NDArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.correlation_length_m <= 0:
            raise ValueError("correlation_length_m must be > 0")
        if (self.region & ~self.support).any():
            raise ValueError("the correlated region must lie inside the support")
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

    def to_dict(self) -> dict:
        return {"prior": self.name, "correlation_length_m": self.correlation_length_m}


def make_prior(name: str, support: NDArray[np.bool_], region: NDArray[np.bool_],
               cell_m: float, correlation_length_m: float | None = None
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
    """
    if name == "identity":
        return IdentityPrior(int(support.sum()))
    if name == "smooth":
        if correlation_length_m is None:
            raise ValueError("the smooth prior needs correlation_length_m")
        return SmoothPrior(support, region & support, cell_m, correlation_length_m)
    raise ValueError(f"prior must be one of {PRIORS}, got {name!r}")
