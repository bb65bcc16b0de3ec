"""Friction from the stress maps: the local friction law τ(p).

The paper's central claim is that the local frictional shear stress does not depend on the
local contact pressure.  :func:`shear_pressure_law` fits τ = τ0 + α p over the inner part of
the contact and gives the covariance of (τ0, α) from the inversion's posterior, so that the
fit can exclude a model: ``uniform`` (α = 0) or ``amontons`` (τ0 = 0).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class LocalFrictionLaw:
    """Fit τ = τ0 + α p of the shear stress opposing sliding against the pressure.

    Attributes
    ----------
    tau0_Pa, slope
        τ0 (Pa) and α = dτ/dp (dimensionless).
    tau0_sd_Pa, slope_sd
        Their standard deviations (from the posterior covariance of the maps).
    correlation
        Correlation of τ0 and α.
    z_uniform, z_amontons
        α / sd(α) and τ0 / sd(τ0): how many standard deviations the data are from a
        pressure-independent shear (α = 0) and from Amontons' law (τ0 = 0).
    n_cells, region_radius_m
        Cells used: those within ``region_radius_m`` of the contact centre.
    covariance_source
        ``posterior`` (the inversion's full covariance) or ``independent cells``
        (the per-cell sd only, which ignores correlations: approximate).
    """

    tau0_Pa: float
    slope: float
    tau0_sd_Pa: float
    slope_sd: float
    correlation: float
    z_uniform: float
    z_amontons: float
    n_cells: int
    region_radius_m: float
    covariance_source: str

    def excludes(self, model: str, z: float = 3.0) -> bool:
        """Whether the fit lies more than ``z`` sd from ``"uniform"`` or ``"amontons"``."""
        if model not in ("uniform", "amontons"):
            raise ValueError(f"model must be 'uniform' or 'amontons', got {model!r}")
        return abs(self.z_uniform if model == "uniform" else self.z_amontons) > z

    def to_dict(self) -> dict:
        return asdict(self)


def shear_pressure_law(x_m: NDArray, y_m: NDArray, shear_x_Pa: NDArray, pressure_Pa: NDArray,
                       contact_radius_m: float, *, region: float = 0.7,
                       covariance: Callable[[NDArray], NDArray] | None = None,
                       support_mask: NDArray[np.bool_] | None = None,
                       shear_sd_Pa: NDArray | None = None,
                       center_m: tuple[float, float] = (0.0, 0.0)) -> LocalFrictionLaw:
    """Least-squares τ = τ0 + α p over the cells within ``region`` × the contact radius.

    τ = −shear_x: the shear opposing the rubber's motion towards +x.  The edge of the contact is
    left out because the regularised maps smear the shear's step there, which would mimic a
    pressure dependence.

    Parameters
    ----------
    x_m, y_m, shear_x_Pa, pressure_Pa
        The stress maps (traction grid), m and Pa.
    contact_radius_m
        Contact radius, m.
    region
        Fraction of the contact radius used.
    covariance
        ``L ↦ L C Lᵀ`` for rows L over the support cells (``ShearInversion.covariance``);
        with ``support_mask`` giving their order.  Without it, ``shear_sd_Pa`` is used as if
        the cells were independent.
    """
    X, Y = np.meshgrid(x_m, y_m)
    sel = np.hypot(X - center_m[0], Y - center_m[1]) <= region * contact_radius_m
    sel &= pressure_Pa > 0
    n = int(sel.sum())
    if n < 3:
        raise ValueError(f"only {n} cells inside {region} × the contact radius: no fit")
    p = pressure_Pa[sel]
    tau = -shear_x_Pa[sel]
    A = np.column_stack([np.ones(n), p])
    M = np.linalg.solve(A.T @ A, A.T)  # (2, n): [τ0, α] = M τ
    tau0, slope = M @ tau
    if covariance is not None:
        if support_mask is None:
            raise ValueError("covariance needs support_mask (the order of its cells)")
        if np.any(sel & ~support_mask):
            raise ValueError("the fit region extends beyond the traction support")
        L = np.zeros((2, int(support_mask.sum())))
        # τ = −t_x: the fit's rows over the support cells, in the support's order
        L[:, sel[support_mask]] = -M
        C = covariance(L)
        source = "posterior"
    else:
        if shear_sd_Pa is None:
            raise ValueError("give covariance or shear_sd_Pa")
        C = M @ np.diag(shear_sd_Pa[sel] ** 2) @ M.T
        source = "independent cells"
    sd0, sda = float(np.sqrt(C[0, 0])), float(np.sqrt(C[1, 1]))
    return LocalFrictionLaw(tau0_Pa=float(tau0), slope=float(slope), tau0_sd_Pa=sd0,
                            slope_sd=sda, correlation=float(C[0, 1] / (sd0 * sda)),
                            z_uniform=float(slope / sda), z_amontons=float(tau0 / sd0),
                            n_cells=n, region_radius_m=region * contact_radius_m,
                            covariance_source=source)


__all__ = ["LocalFrictionLaw", "shear_pressure_law"]
