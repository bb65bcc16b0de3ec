"""The surfaces as the seed paper has them: tall caps, the fixed-base protocol, true areas,
and the suspended state's own validity check."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import integrate

from pipeline.contact.model import contact_areas
from pipeline.contact.solver import solve_contact
from pipeline.contact.surfaces import asperities, base_radius, cap_radius, sinusoid
from pipeline.errors import InputError
from pipeline.materials import elastic
from pipeline.run import run_scene
from pipeline.scene import load_scene
from tests.conftest import write_toml

E, NU = 3e6, 0.5
E_STAR = E / (1 - NU**2)


def test_a_cap_taller_than_its_radius_is_a_hemisphere_on_a_vertical_stem():
    """h = 2R: from above, the top at 2R, the hemisphere down to R at its rim, then the wall
    straight down to the plane (the slope diverges at the rim, the height jumps)."""
    R, L, n = 50e-9, 400e-9, 256
    s = asperities(L, n, 1 / L**2, R, 2 * R, seed=3)
    (cx, cy), = s.info["centres_m"]
    assert s.info["base_radius_m"] == pytest.approx(R) and s.info["count"] == 1
    assert s.height_m.max() == pytest.approx(2 * R, rel=1e-3)
    X, Y = np.meshgrid(s.x_m, s.y_m)
    r = np.hypot((X - cx + L / 2) % L - L / 2, (Y - cy + L / 2) % L - L / 2)
    rim = (r > 0.97 * R) & (r < R)
    assert rim.any() and np.all(s.height_m[rim] > R) and np.all(s.height_m[rim] < 1.25 * R)
    assert np.all(s.height_m[r >= R] == 0) and np.all(s.raised == (r < R))
    assert np.max(np.abs(s.slope_x[rim])) > 3  # steeper than 70°: the vertical rim
    assert np.allclose(s.area_factor[r < R], R / np.sqrt(R**2 - r[r < R] ** 2))


def test_a_tall_cap_at_small_load_is_a_hertz_contact():
    """Contact on the top of a cap of height 2R: the sphere's Hertz radius and peak
    pressure, a = (3PR/4E*)^{1/3} and p0 = 2E*a/(πR), within the grid's resolution."""
    R, L, n = 50e-9, 200e-9, 256
    s = asperities(L, n, 1 / L**2, R, 2 * R, seed=3)
    a = 12e-9
    P = 4 * E_STAR * a**3 / (3 * R)
    sol = solve_contact(s, elastic(E, NU), P / L**2, tol=1e-10)
    assert sol.converged
    dx = L / n
    a_model = math.sqrt(np.count_nonzero(sol.contact) * dx * dx / math.pi)
    assert a_model == pytest.approx(a, rel=0.05)
    assert sol.pressure_Pa.max() == pytest.approx(2 * E_STAR * a / (math.pi * R), rel=0.05)


def test_the_fixed_base_protocol_derives_R_from_each_height():
    """R = (b² + h²)/(2h) up to the hemisphere (h = b: R = b), R = b beyond; and the base
    radius of that cap is b again (the two relations invert each other)."""
    b = 40e-9
    h = np.array([5e-9, 20e-9, 40e-9, 60e-9])
    R = cap_radius(b, h)
    assert R == pytest.approx([(b * b + x * x) / (2 * x) for x in h[:2]] + [b, b])
    assert base_radius(R, h) == pytest.approx(np.full(4, b))
    s = asperities(1e-6, 128, 29.5e12, None, 20e-9, 5e-9, seed=2, base_radius_m=b)
    assert s.info["protocol"] == "fixed base" and s.info["base_radius_m"] == pytest.approx(b)
    with pytest.raises(InputError, match="exactly one"):
        asperities(1e-6, 128, 29.5e12, 38.5e-9, 20e-9, base_radius_m=b)


def test_the_true_contact_area_of_a_full_contact_is_the_curved_length():
    """A sinusoid in full contact: the intimate contact fraction is the arc length of a
    wavelength over the wavelength, here by an independent quadrature (≈ 1.10 at kΔ = 0.9)."""
    lam, delta = 1e-3, 0.9e-3 / (2 * np.pi)
    k = 2 * np.pi / lam
    s = sinusoid(lam, 256, delta, lam, ndim=1)
    sol = solve_contact(s, elastic(E, NU), 5 * np.pi * E_STAR * delta / lam, tol=1e-10)
    assert sol.contact.all()
    arc = integrate.quad(lambda x: math.sqrt(1 + (delta * k * math.sin(k * x)) ** 2), 0, lam)[0]
    areas = contact_areas(s, sol)
    assert areas["true_contact_fraction"] == pytest.approx(arc / lam, rel=1e-6)
    assert arc / lam > 1.1


CAPS = {"scene": {"name": "caps", "seed": 1, "effects": ["asperity_interaction"],
                  "preset": "draft"},
        "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5},
        "surface": {"kind": "asperities", "density_per_m2": 29.5e12, "cap_radius_m": 38.5e-9,
                    "height_m": 10e-9},
        "contact": {"mean_pressure_Pa": 1e4, "window_m": 1e-6}}


@pytest.mark.parametrize("pressure_Pa, sinks", [(1e4, False), (1e6, True)])
def test_the_suspended_state_flags_a_rubber_sunk_through_the_plane(tmp_path, pressure_Pa,
                                                                   sinks):
    """10 nm caps 184 nm apart: at 10 kPa the rubber stays above the plane (≈ p·spacing/E*
    = 0.6 nm of sag); at 1 MPa it would sink ~60 nm, through the plane — reported, warned,
    and the state marked invalid."""
    d = json.loads(json.dumps(CAPS))
    d["contact"]["mean_pressure_Pa"] = pressure_Pa
    run_scene(load_scene(write_toml(tmp_path / "c.toml", d)), tmp_path / "run", report=False)
    out = json.loads((tmp_path / "run" / "contact" / "contact.json").read_text())
    assert (out["max_base_penetration_m"] > 10e-9) is sinks
    if not sinks:
        assert out["max_base_penetration_m"] == 0.0
    assert out["suspended_state_valid"] is not sinks
    assert any("through the base plane" in w for w in out["warnings"]) is sinks
    caps, base = out["true_contact_fraction_caps"], out["true_contact_fraction_base"]
    assert base == 0.0 and caps == pytest.approx(out["true_contact_fraction"])
    assert caps > out["contact_fraction"]  # the curved area exceeds the projected one


def test_the_scaling_estimate_counts_each_cap_by_its_own_contact():
    """A contact disc of radius a on one cap of three: the scaling finds that cap alone,
    its radius from the disc's area, and τ_v ≈ φ-weighted E″(v/a) a⁴/R² with E″ = 3G″."""
    from pipeline.contact.model import scaling_estimate
    from pipeline.contact.operators import Kernel
    from pipeline.contact.solution import solution_from_pressure
    from pipeline.materials import Prony

    L, R = 1e-6, 60e-9
    s = asperities(L, 256, 3 / L**2, R, 40e-9, seed=4)
    (cx, cy) = s.info["centres_m"][1]
    X, Y = np.meshgrid(s.x_m, s.y_m)
    r = np.hypot((X - cx + L / 2) % L - L / 2, (Y - cy + L / 2) % L - L / 2)
    a = 20e-9
    m, v = Prony(1e6, (9e6,), (1e-6,)), 1e-2
    sol = solution_from_pressure(Kernel(s, m, v), s, np.where(r < a, 1e5, 0.0),
                                 "test", 0.0, 0, 0, 0.0, True, [])
    est = scaling_estimate(s, sol, m, v)
    a_grid = math.sqrt(np.count_nonzero(r < a) * s.dx_m**2 / math.pi)
    assert est["caps_in_contact"] == 1 and a_grid == pytest.approx(a, rel=0.02)
    assert est["mean_contact_radius_m"] == pytest.approx(a_grid)  # over the caps touching
    loss = 3 * float(m.shear_modulus(v / a_grid).imag)
    assert est["tau_v_Pa"] == pytest.approx(loss * a_grid**4 / R**2 / L**2, rel=1e-12)
    assert est["intimate_limit_tau_v_Pa"] == pytest.approx(
        3 * float(m.shear_modulus(v / R).imag) * R**2 / L**2, rel=1e-12)
    assert scaling_estimate(sinusoid(L, 64, 1e-9, L), sol, m, v) is None


def test_the_hertz_average_is_the_area_average_over_the_lens_contact():
    """(1/πa²)∫ τ_v(p0√(1 − r²/a²)) 2πr dr, p0 = 3/2 p̄, by direct quadrature over r for a
    law that is not a power law; 4 Gauss nodes agree to 1e-4, and a constant law is itself."""
    from pipeline.contact.model import hertz_average

    def law(p):
        return 3.0 * p**1.43 / (1 + p / 2e5)

    p_mean, a = 2.1e5, 1.4e-3
    p0 = 1.5 * p_mean
    direct = integrate.quad(lambda r: law(p0 * math.sqrt(1 - (r / a) ** 2)) * 2 * math.pi * r,
                            0, a, limit=200)[0] / (math.pi * a * a)
    avg, points = hertz_average(law, p_mean)
    assert avg == pytest.approx(direct, rel=1e-4)
    assert sum(w for _, w in points) == pytest.approx(1.0)
    assert sum(w * p for p, w in points) == pytest.approx(p_mean, rel=1e-12)  # the load
    assert hertz_average(lambda p: 7.0, p_mean)[0] == pytest.approx(7.0)


def test_the_most_the_caps_add_to_the_intimate_area_is_the_seeds_15_percent():
    """Hemispheres fully covered add πR² each (2πR² curved over πR² projected): at 30 µm⁻²
    and R = 38.5 nm, +14 % — the seed's "at most 15 %"; a cap of height h adds 2πRh − πb² =
    πh² (a spherical cap's curved area less its base), a stem its wall."""
    R = 38.5e-9
    hemi = asperities(1e-6, 64, 30e12, R, R, seed=1)
    assert hemi.info["intimate_area_increase_max"] == pytest.approx(30 * np.pi * R**2 / 1e-12)
    low = asperities(1e-6, 64, 30e12, R, 20e-9, seed=1)
    assert low.info["intimate_area_increase_max"] == pytest.approx(30 * np.pi * 20e-9**2 / 1e-12)
    tall = asperities(1e-6, 64, 4e12, R, 2 * R, seed=1)
    assert tall.info["intimate_area_increase_max"] == pytest.approx(
        4 * (np.pi * R**2 + 2 * np.pi * R * R) / 1e-12)
