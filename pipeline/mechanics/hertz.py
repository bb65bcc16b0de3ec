"""Hertz contact of a rigid sphere on an elastic half-space (reference solution).

Johnson, *Contact Mechanics*, §4.2: a = (3FR/4E*)^(1/3), δ = a²/R, p0 = 3F/(2πa²),
p(r) = p0 √(1 − r²/a²).  E* = E/(1 − ν²) for a rigid indenter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class HertzContact:
    """Hertz contact of a rigid sphere.

    Attributes
    ----------
    radius_m
        Contact radius a, m.
    indentation_m
        Approach δ = a²/R, m.
    peak_pressure_Pa
        p0 = 3F/(2πa²), Pa.
    mean_pressure_Pa
        F/(πa²), Pa.
    """

    radius_m: float
    indentation_m: float
    peak_pressure_Pa: float
    mean_pressure_Pa: float

    def pressure(self, r_m: ArrayLike) -> NDArray[np.float64]:
        """Pressure p(r) = p0 √(1 − r²/a²) inside the contact, 0 outside (Pa)."""
        r = np.asarray(r_m, dtype=float)
        s = 1.0 - (r / self.radius_m) ** 2
        return self.peak_pressure_Pa * np.sqrt(np.clip(s, 0.0, None))


def hertz_sphere(
    normal_force_N: float, sphere_radius_m: float, youngs_modulus_Pa: float, poisson_ratio: float
) -> HertzContact:
    """Hertz solution for a rigid sphere pressed on an elastic half-space.

    Parameters
    ----------
    normal_force_N
        Normal load F, N (> 0).
    sphere_radius_m
        Radius of curvature R, m.
    youngs_modulus_Pa, poisson_ratio
        E (Pa) and ν of the half-space; ν = 0.5 allowed.
    """
    if normal_force_N <= 0 or sphere_radius_m <= 0 or youngs_modulus_Pa <= 0:
        raise ValueError("Hertz needs a positive load, radius and modulus")
    e_star = youngs_modulus_Pa / (1.0 - poisson_ratio**2)
    a = (3.0 * normal_force_N * sphere_radius_m / (4.0 * e_star)) ** (1.0 / 3.0)
    return HertzContact(
        radius_m=a,
        indentation_m=a * a / sphere_radius_m,
        peak_pressure_Pa=3.0 * normal_force_N / (2.0 * np.pi * a * a),
        mean_pressure_Pa=normal_force_N / (np.pi * a * a),
    )
