"""Viscoelastic friction of a contact solution, three ways, and the paper's scaling model.

Per nominal area, the drag on the rigid surface along the rubber's motion (+x) is

1. τ_v = ⟨p ∂h/∂x⟩ with the surface's exact slope (not a spectral one), centred on the grid;
2. τ_v = ⟨p ∂u/∂x⟩ with the computed displacement (spectral derivative of a smooth field);
3. τ_v = Σ_q |p̂(q)|² (2 q_x/|q|) (−Im 1/E*(q_x v)) (the same dissipation in Fourier space).

On a converged solution they agree (1 vs 2 tests the contact condition u = h on the contact;
2 vs 3 is Parseval); their spread is reported as part of the error estimate.

The headline τ_v is route 3, the dissipation of the discrete problem: for a passive material
(Im E* ≥ 0) it is non-negative term by term, it is exactly zero for an elastic rubber, and it
converges fastest with the grid (the shipped asperity scene: 24 648, 24 792, 24 863 Pa on 128²,
256², 512²).  Route 1 samples the exact slope at grid points; where the pressure is large and
the loss small its sampling error exceeds τ_v itself (a slow-only material at 0.3 MPa: −806 Pa
on 128², −52 Pa on 512², against +0.011 Pa by route 3), so it is the check, not the number.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sfft
from scipy import stats

from pipeline.contact.operators import Kernel
from pipeline.contact.solution import ContactSolution
from pipeline.contact.surfaces import Surface


@dataclass(frozen=True)
class Friction:
    """τ_v by the three routes (Pa) and their largest relative disagreement."""

    tau_slope_Pa: float
    tau_displacement_Pa: float
    tau_fourier_Pa: float
    spread: float

    @property
    def tau_v_Pa(self) -> float:
        """The dissipation route (3): non-negative for a passive material, the discrete
        problem's exact energy balance (route 2 is the same by Parseval)."""
        return self.tau_fourier_Pa

    def to_dict(self) -> dict:
        return asdict(self) | {"tau_v_Pa": self.tau_v_Pa}


def friction(solution: ContactSolution, surface: Surface, kernel: Kernel) -> Friction:
    """τ_v of a solution by the three routes."""
    p = solution.pressure_Pa
    # A periodic surface's slope has zero mean, but the exact slope sampled at grid points
    # does not (a cap's edge falls between points): its mean times p̄ is a spurious drag, as
    # large as the whole τ_v at high load or for a nearly elastic rubber (1 GPa on caps:
    # 2.4 MPa against 24 kPa; a slow-only material: −88 Pa against +0.01 Pa).  The sampled
    # slope is therefore centred: ⟨p (∂h/∂x − ⟨∂h/∂x⟩)⟩ = ⟨(p − p̄) ∂h/∂x⟩.
    slope = surface.slope_x - np.mean(surface.slope_x)
    t1 = float(np.mean(p * slope))
    P = sfft.rfftn(p, workers=kernel.workers)
    dudx = sfft.irfftn(1j * kernel.qx * kernel.hat * P, p.shape, workers=kernel.workers)
    t2 = float(np.mean(p * dudx))
    N = p.size
    mult = np.full(kernel.qx.shape, 2.0)
    mult[..., 0] = 1.0
    if p.shape[-1] % 2 == 0:
        mult[..., -1] = 1.0
    q = np.where(kernel.q > 0, kernel.q, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        dissip = np.where(kernel.q > 0, 2 * kernel.qx / q * (-np.imag(1.0 / kernel.modulus)), 0.0)
    t3 = float(np.sum(mult * np.abs(P / N) ** 2 * dissip))
    vals = np.array([t1, t2, t3])
    scale = max(np.max(np.abs(vals)), 1e-300)
    return Friction(t1, t2, t3, float((vals.max() - vals.min()) / scale))


@dataclass(frozen=True)
class RouteCheck:
    """Whether the slope route agrees with the dissipation within their discretisation errors.

    Attributes
    ----------
    agree
        ``gap <= allowed``.
    gap_Pa
        |τ_slope − τ_dissipation| on the grid, Pa.
    allowed_Pa
        Twice the sum of both routes' changes from the half grid, plus a floor of 1e-9 p̄.
    """

    agree: bool
    gap_Pa: float
    allowed_Pa: float


def check_routes(fine: Friction, coarse: Friction, mean_pressure_Pa: float) -> RouteCheck:
    """Compare the slope route with the dissipation on a grid and its half grid.

    The two routes share the continuum limit and differ on a grid by their discretisation
    errors, which their changes from the half grid estimate; a gap beyond twice those is no
    discretisation error (a wrong contact condition, a slope inconsistent with the heights).
    """
    gap = abs(fine.tau_slope_Pa - fine.tau_v_Pa)
    allowed = 2.0 * (abs(fine.tau_v_Pa - coarse.tau_v_Pa)
                     + abs(fine.tau_slope_Pa - coarse.tau_slope_Pa)) + 1e-9 * mean_pressure_Pa
    return RouteCheck(bool(gap <= allowed), float(gap), float(allowed))


def scaling_tau_v(loss_modulus_Pa: float, contact_radius_m: float, cap_radius_m: float,
                  density_per_m2: float) -> float:
    """The paper's scaling estimate for non-interacting asperities: τ_v ≈ φ E'' a⁴ / R²."""
    return density_per_m2 * loss_modulus_Pa * contact_radius_m**4 / cap_radius_m**2


@dataclass(frozen=True)
class PowerLaw:
    """y = A x^n fitted in log–log, with the exponent's 95 % confidence interval."""

    exponent: float
    prefactor: float
    exponent_ci95: tuple[float, float]
    n_points: int


def power_law(x: NDArray, y: NDArray) -> PowerLaw:
    """Least squares of log y on log x; the interval from Student's t on the slope."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 3 or np.any(x <= 0) or np.any(y <= 0):
        raise ValueError("a power law needs ≥ 3 positive points")
    r = stats.linregress(np.log(x), np.log(y))
    t = stats.t.ppf(0.975, x.size - 2)
    return PowerLaw(float(r.slope), float(np.exp(r.intercept)),
                    (float(r.slope - t * r.stderr), float(r.slope + t * r.stderr)), int(x.size))


__all__ = ["Friction", "PowerLaw", "RouteCheck", "check_routes", "friction", "power_law",
           "scaling_tau_v"]
