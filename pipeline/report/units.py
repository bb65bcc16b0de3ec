"""Physical names, display units and number formats: one home for how a quantity reads.

Internally everything is SI (``tau_v_Pa``, ``density_per_m2``); a reader wants "τ_v (MPa)",
"particle density (µm⁻²)" and ``0.400 ± 0.013 MPa``.  The run report, the comparison report
and the sweep report all take their labels from here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

#: Known scene keys and outputs: (what it is, display unit, factor from SI to that unit).
QUANTITIES: dict[str, tuple[str, str, float]] = {
    "tau_v_Pa": ("viscoelastic shear τ_v", "MPa", 1e-6),
    "tau_mean_Pa": ("average shear τ̄ = F_T/A", "MPa", 1e-6),
    "tau_mean_sd_Pa": ("sd of τ̄", "MPa", 1e-6),
    "tau_model_Pa": ("model τ_a + τ_v", "MPa", 1e-6),
    "tau_measured_Pa": ("measured τ̄", "MPa", 1e-6),
    "contact_fraction": ("contact fraction", "", 1.0),
    "true_contact_fraction": ("true (curved) contact fraction", "", 1.0),
    "contact_radius_m": ("contact radius a", "mm", 1e3),
    "converged": ("converged", "", 1.0),
    "surface.density_per_m2": ("particle density", "µm⁻²", 1e-12),
    "lens.particle_density_per_m2": ("particle density", "µm⁻²", 1e-12),
    "density_per_m2": ("particle density", "µm⁻²", 1e-12),
    "sliding.velocity_m_s": ("sliding speed", "m/s", 1.0),
    "velocity_m_s": ("sliding speed", "m/s", 1.0),
    "lens.normal_force_N": ("normal force F_N", "N", 1.0),
    "lens.radius_m": ("lens radius R", "mm", 1e3),
    "contact.mean_pressure_Pa": ("mean pressure", "MPa", 1e-6),
    "surface.amplitude_m": ("amplitude", "µm", 1e6),
    "surface.wavelength_m": ("wavelength", "µm", 1e6),
    "surface.height_m": ("cap height", "nm", 1e9),
    "surface.cap_radius_m": ("cap radius", "nm", 1e9),
    "substrate.youngs_modulus_Pa": ("Young's modulus E", "MPa", 1e-6),
    "scene.seed": ("seed", "", 1.0),
}

# a key's unit from its SI suffix, when it is not listed: (suffix, unit, factor) — the first
# that matches; pressures and lengths pick a prefix from the data's magnitude
_SUFFIXES = (("_per_m2", "µm⁻²", 1e-12), ("_m2", "mm²", 1e6), ("_m_s", "m/s", 1.0),
             ("_Hz", "Hz", 1.0), ("_px", "px", 1.0), ("_rad", "rad", 1.0),
             ("_N", "N", 1.0), ("_s", "s", 1.0))
_PREFIXED = {"_Pa": (("MPa", 1e-6, 1e5), ("kPa", 1e-3, 1e2), ("Pa", 1.0, 0.0)),
             "_m": (("mm", 1e3, 1e-4), ("µm", 1e6, 1e-7), ("nm", 1e9, 0.0))}


def quantity(key: str, values: Iterable[float] = ()) -> tuple[str, str, float]:
    """(name, unit, factor from SI) of a scene key or output, e.g. ``"tau_v_Pa"`` →
    ``("viscoelastic shear τ_v", "MPa", 1e-6)``; an unlisted key is named after itself and
    its unit read from its suffix (``_Pa``, ``_m``, ``_N``, …), the prefix chosen from the
    magnitude of ``values``."""
    if key in QUANTITIES:
        return QUANTITIES[key]
    name = key.split(".")[-1]
    for suffix, choices in _PREFIXED.items():
        if name.endswith(suffix):
            vals = [abs(float(v)) for v in values if v is not None and math.isfinite(float(v))]
            top = max(vals, default=0.0)
            for unit, factor, above in choices:
                if top >= above:
                    return name[: -len(suffix)].replace("_", " "), unit, factor
    for suffix, unit, factor in _SUFFIXES:
        if name.endswith(suffix):
            return name[: -len(suffix)].replace("_", " "), unit, factor
    return name.replace("_", " "), "", 1.0


def value(key: str, v: float | None) -> str:
    """A value with the unit its key implies: ``value("hertz_radius_m", 0.00146)`` →
    ``"1.456 mm"``."""
    if v is None or isinstance(v, bool):
        return "—" if v is None else str(v).lower()
    _, unit, factor = quantity(key, [v])
    return f"{number(v * factor)}{' ' + unit if unit else ''}"


def axis_label(key: str, values: Iterable[float] = ()) -> tuple[str, float]:
    """An axis label with its unit, ``"particle density (µm⁻²)"``, and the factor to apply."""
    name, unit, factor = quantity(key, values)
    return (f"{name} ({unit})" if unit else name), factor


def _decimals(sd: float) -> int:
    """Decimals that show two significant digits of ``sd``."""
    if not (sd > 0 and math.isfinite(sd)):
        return 3
    return max(0, 1 - int(math.floor(math.log10(sd))))


def pm(value: float | None, sd: float | None, unit: str = "", factor: float = 1.0) -> str:
    """``value ± sd unit``, the sd to two significant digits and the value to as many
    decimals (``pm(399956, 13349, "MPa", 1e-6)`` → ``"0.400 ± 0.013 MPa"``); "not estimated"
    for a missing value."""
    if value is None or not math.isfinite(value):
        return "not estimated"
    tail = f" {unit}" if unit else ""
    if sd is None or not math.isfinite(sd):
        return f"{number(value * factor)}{tail}"
    v, s = value * factor, abs(sd * factor)
    d = _decimals(s)
    if abs(v) >= 1e5 or (s > 0 and s < 1e-4 and abs(v) < 1e-3):
        text = f"{v:.3e} ± {s:.2g}{tail}"
    else:
        text = f"{v:.{d}f} ± {s:.{d}f}{tail}"
    return text.replace("-", "−")


def number(value: float | None, digits: int = 4) -> str:
    """A number for people: ``digits`` significant digits, no exponent between 1e-3 and 1e5,
    a minus sign that is a minus."""
    if value is None:
        return "—"
    v = float(value)
    if not math.isfinite(v):
        return "not estimated"
    if v == 0:
        return "0"
    if 1e-3 <= abs(v) < 1e5:
        d = max(0, digits - 1 - int(math.floor(math.log10(abs(v)))))
        s = f"{v:.{d}f}"
        if "." in s:  # 0.8 s, not 0.8000 s
            s = s.rstrip("0").rstrip(".")
    else:
        s = f"{v:.{digits - 1}e}"
    return s.replace("-", "−")


__all__ = ["QUANTITIES", "axis_label", "number", "pm", "quantity", "value"]
