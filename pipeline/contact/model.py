"""The ``contact`` stage: a scene's surface, material and load through the solver, with
τ_v by three routes and an error estimate from a coarser grid.

Presets: ``draft`` 128 points a side and tolerance 1e-6, ``standard`` 256 / 1e-8, ``fine``
512 / 1e-10 (``[contact] grid`` and ``tolerance`` override).  The error estimate is the change
of τ_v and of the contact fraction from the half-resolution grid (same window and seed), plus
the spread of the three friction routes; its cost is reported beside the main solve's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from pipeline.contact.dissipation import check_routes, friction
from pipeline.contact.operators import Kernel
from pipeline.contact.solution import ContactSolution
from pipeline.contact.solver import solve_contact
from pipeline.contact.surfaces import KINDS, Surface
from pipeline.errors import InputError
from pipeline.materials import Prony, default_pdms, elastic, read_prony_csv
from pipeline.presets import PRESETS
from pipeline.records import StageSummary, column, load_record, save_record


def scene_material(scene) -> Prony:
    """The rubber: a Prony model with ``viscoelastic``, else elastic from ``[substrate]``."""
    sub = scene.substrate
    if not scene.has("viscoelastic"):
        return elastic(sub.youngs_modulus_Pa, sub.poisson_ratio)
    m = scene.material
    if m.file is not None:
        return read_prony_csv(scene.path.parent / m.file, sub.poisson_ratio)
    if m.equilibrium_shear_modulus_Pa is not None:
        return Prony(m.equilibrium_shear_modulus_Pa, tuple(m.shear_moduli_Pa),
                     tuple(m.relaxation_times_s), sub.poisson_ratio,
                     source=f"{scene.path} [material]")
    return default_pdms()


# The Prony set's relaxed Young's modulus may differ this much from the scene's E silently
MODULUS_MISMATCH = 0.10


def material_mismatch(material: Prony, youngs_modulus_Pa: float) -> str | None:
    """A warning where the viscoelastic model's relaxed Young's modulus 2(1 + ν)G∞ and the
    scene's ``[substrate] youngs_modulus_Pa`` differ by more than :data:`MODULUS_MISMATCH`
    (the contact model uses the Prony set; the scene's E is then another rubber's)."""
    relaxed = 2 * (1 + material.poisson_ratio) * material.equilibrium_Pa
    rel = relaxed / youngs_modulus_Pa - 1
    if abs(rel) <= MODULUS_MISMATCH:
        return None
    return (f"the rubber's viscoelastic model ({material.source}) has a relaxed Young's "
            f"modulus 2(1+ν)G∞ = {relaxed:.3g} Pa, {100 * rel:+.0f} % from [substrate] "
            f"youngs_modulus_Pa = {youngs_modulus_Pa:.3g} Pa: the contact model uses the "
            "model's; fit it to this rubber or correct the scene's E")


def contact_areas(surface: Surface, solution: ContactSolution) -> dict[str, float]:
    """The contact's areas over the nominal (window) area, and the suspended state's check.

    ``true_contact_fraction`` is the intimate contact: the curved area in contact, each point
    weighted by its ``area_factor`` (1/cos of the inclination; projected = true on a flat);
    with a base plane, ``true_contact_fraction_caps`` and ``_base`` split it, and where the
    rubber may not touch the plane (the suspended state) ``max_base_penetration_m`` is how far
    it sinks below it (0: valid).
    """
    on = solution.contact
    factor = surface.area_factor if surface.area_factor is not None else np.ones(on.shape)
    N = on.size
    out = {"true_contact_fraction": float(np.sum(factor[on])) / N}
    if surface.raised is not None:
        caps = surface.raised
        out["true_contact_fraction_caps"] = float(np.sum(factor[on & caps])) / N
        out["true_contact_fraction_base"] = float(np.sum(factor[on & ~caps])) / N
        plane = ~caps & ~surface.contact_allowed
        if plane.any():
            out["max_base_penetration_m"] = max(0.0, float(-np.min(solution.gap_m[plane])))
    return out


def scaling_estimate(surface: Surface, solution: ContactSolution, material: Prony,
                     velocity_m_s: float) -> dict[str, float] | None:
    """The seed paper's scaling beside the computed τ_v (docs/physics.md §3), for caps.

    Each cap's contact radius a_i = √(A_i/π) from its points in contact; τ_v ≈ Σ_i E″(v/a_i)
    a_i⁴/R_i² over the window's area (E″ = 2(1 + ν)G″ the loss part of Young's modulus at the
    angular frequency v/a_i), and the intimate-contact limit φ G″(v/R) R² (the paper's G″R²
    per asperity).  None for a surface without caps.
    """
    info = surface.info
    if surface.kind != "asperities" or surface.raised is None:
        return None
    L = surface.window_m
    X, Y = np.meshgrid(surface.x_m, surface.y_m)
    dA = surface.dx_m**2
    nu = material.poisson_ratio
    radii = np.asarray(info["radii_m"])
    base = np.asarray(info["base_radii_m"])
    total, a_all, loss_R = 0.0, [], []
    for (cx, cy), R, b in zip(info["centres_m"], radii, base, strict=True):
        ddx = (X - cx + L / 2) % L - L / 2
        ddy = (Y - cy + L / 2) % L - L / 2
        mine = solution.contact & surface.raised & (ddx * ddx + ddy * ddy < b * b)
        a = math.sqrt(np.count_nonzero(mine) * dA / math.pi)
        a_all.append(a)
        w_R = abs(velocity_m_s) / R
        loss_R.append(float(material.shear_modulus(w_R).imag) * R * R)
        if a > 0:
            E2 = 2 * (1 + nu) * float(material.shear_modulus(abs(velocity_m_s) / a).imag)
            total += E2 * a**4 / R**2
    return {"tau_v_Pa": total / L**2, "intimate_limit_tau_v_Pa": float(np.sum(loss_R)) / L**2,
            "mean_contact_radius_m": float(np.mean([a for a in a_all if a > 0]))
            if any(a > 0 for a in a_all) else 0.0,  # over the caps in contact
            "caps_in_contact": int(np.count_nonzero(np.asarray(a_all) > 0)),
            "frequency": "v/a (rad/s) for E'', v/R for the intimate limit's G''"}


def hertz_average(tau_v: Callable[[float], float], mean_pressure_Pa: float,
                  nodes: int = 4) -> tuple[float, list[tuple[float, float]]]:
    """τ_v averaged over a Hertz pressure distribution of mean ``mean_pressure_Pa``.

    A lens contact of radius a carries p(r) = p0 √(1 − r²/a²) with p0 = 3/2 p̄, so the
    area average of a local law is (1/πa²) ∫ τ_v(p(r)) 2πr dr = ∫₀¹ τ_v(p0 s) 2s ds
    (s = p/p0).  Gauss–Legendre in s with the weight 2s: a power law τ_v ∝ p^1.43 is
    integrated to 2e-5 with 4 nodes (3 nodes: 1.4e-4).

    Parameters
    ----------
    tau_v
        The model's τ_v (Pa) at a local pressure (Pa).
    mean_pressure_Pa
        p̄ = F_N/A of the lens contact, Pa.
    nodes
        Quadrature nodes (solves).

    Returns
    -------
    average, points
        The average, Pa, and the (pressure, weight) of every node (weights sum to 1).
    """
    x, w = np.polynomial.legendre.leggauss(nodes)
    s, w = (x + 1) / 2, w / 2
    p0 = 1.5 * mean_pressure_Pa
    weights = 2 * s * w
    points = [(float(p0 * si), float(wi)) for si, wi in zip(s, weights, strict=True)]
    return float(sum(wi * tau_v(p) for p, wi in points)), points


def scene_surface(scene, n: int) -> Surface:
    """The scene's rigid surface on an n-point grid (its kind's builder, :data:`KINDS`)."""
    s = scene.surface
    return KINDS[s.kind].build(s, scene.contact.window_m, n, seed=scene.seed,
                               caps_only=not scene.has("base_plane_contact"),
                               folder=scene.path.parent)


@dataclass(frozen=True)
class ContactResult:
    """What the stage computed: the solution, its surface, τ_v and the error estimate."""

    solution: ContactSolution
    surface: Surface
    record: dict


# Peak bytes per grid point of a contact solve, measured with /usr/bin/time on the shipped
# asperity scene (viscoelastic, draft tolerance): 440 B at 256², 420 B at 512² over the
# interpreter; 600 leaves room for the Newton path's bands.  The Newton GMRES bases are
# bounded apart (solver: restart bounded to ~200 MB).
POINT_BYTES = 600
RESOLVED_POINTS = 16  # grid points in contact below which a contact is not resolved
KRYLOV_BYTES = 200e6


def memory_estimate(scene):
    """Peak working memory of :func:`run_contact`, from the scene alone (an
    :class:`~pipeline.budget.Estimate`): ``POINT_BYTES`` a grid point plus the Krylov bases
    (the half-grid error estimate runs after, on a quarter of the points)."""
    from pipeline.budget import Estimate

    grid = scene.contact.grid or PRESETS[scene.info.preset].contact_grid
    n = grid if KINDS[scene.surface.kind].profile(scene.surface) else grid * grid
    how = "" if scene.contact.grid else f" (the {scene.info.preset} preset's)"
    return Estimate("contact", POINT_BYTES * n + KRYLOV_BYTES,
                    f"[contact] grid = {grid}{how}")


def run_contact(scene) -> ContactResult:
    """Solve the scene's contact at its preset and estimate the error from half the grid."""
    t0 = time.perf_counter()
    preset = PRESETS[scene.info.preset]
    grid = scene.contact.grid or preset.contact_grid
    tol = scene.contact.tolerance or preset.contact_tol
    material = scene_material(scene)
    v = scene.sliding.velocity_m_s if scene.has("viscoelastic") else 0.0
    p_mean = scene.contact.mean_pressure_Pa
    warnings = []
    L = scene.contact.window_m
    modulus_gap = material_mismatch(material, scene.substrate.youngs_modulus_Pa) \
        if scene.has("viscoelastic") else None
    if modulus_gap is not None:
        warnings.append(modulus_gap)
    if v:
        # the window's lowest frequency 2πv/L: relaxation times beyond 1/ω_L dissipate at
        # wavelengths the window cannot hold; warn when they carry > 10 % of G'' at ω_L
        w_L = 2 * math.pi * abs(v) / L
        t = np.asarray(material.times_s)
        g = np.asarray(material.moduli_Pa)
        loss = g * w_L * t / (1 + (w_L * t) ** 2)
        slow = t > 1 / w_L
        share = float(loss[slow].sum() / loss.sum()) if loss.sum() > 0 else 0.0
        if share > 0.1:
            warnings.append(
                f"the window ({L:g} m) is too small for the slowest relaxations: terms with "
                f"τ > L/(2πv) = {1 / w_L:.3g} s carry {100 * share:.0f} % of G'' at the "
                "window's lowest frequency; dissipation at longer wavelengths is missing")

    def solve(n):
        surf = scene_surface(scene, n)
        sol = solve_contact(surf, material, p_mean, v, tol)
        fr = friction(sol, surf, Kernel(surf, material, v))
        return surf, sol, fr

    surf, sol, fr = solve(grid)
    t_main = time.perf_counter() - t0
    t1 = time.perf_counter()
    _, coarse, fr_c = solve(grid // 2)
    t_coarse = time.perf_counter() - t1
    err_tau = abs(fr.tau_v_Pa - fr_c.tau_v_Pa)
    scale = max(abs(fr.tau_v_Pa), 1e-300)
    routes = check_routes(fr, fr_c, p_mean)
    routes_agree, gap, allowed = routes.agree, routes.gap_Pa, routes.allowed_Pa
    error = {"tau_v_Pa": err_tau, "tau_v_relative": err_tau / scale if fr.tau_v_Pa else None,
             "contact_fraction": abs(sol.contact_fraction - coarse.contact_fraction),
             "friction_routes_spread": fr.spread, "friction_routes_gap_Pa": gap,
             "friction_routes_allowed_Pa": allowed, "friction_routes_agree": routes_agree,
             "method": f"difference from the {grid // 2}-point grid; the slope route must "
                       "agree with the dissipation within twice both routes' grid changes",
             "coarse_wall_time_s": t_coarse}
    if surf.kind == "asperities" and surf.info.get("below_plane"):
        drawn = surf.info["below_plane"] + surf.info["count"]
        warnings.append(f"{surf.info['below_plane']} of the {drawn} caps drawn lie at or "
                        "below the base plane (height_m ± height_sd_m) and are absent: the "
                        "realised density is "
                        f"{surf.info['density_per_m2']:.3g} /m², not the requested "
                        f"{surf.info['requested_density_per_m2']:.3g}")
    if surf.kind == "asperities" and surf.info["cap_radius_cells"] < 8:
        warnings.append(f"the caps' base radius spans {surf.info['cap_radius_cells']:.1f} grid "
                        "cells: ≈ 1 % accuracy needs a contact radius of ≥ 16 cells")
    if not sol.converged:
        warnings.append("the solver did not converge: " + "; ".join(sol.warnings))
    n_contact = int(np.count_nonzero(sol.contact))
    resolved = n_contact >= RESOLVED_POINTS
    if not resolved:
        warnings.append(f"only {n_contact} grid points are in contact: the contact is not "
                        "resolved and τ_v means nothing (check [contact] mean_pressure_Pa's "
                        "units, Pa, or refine [contact] grid)")
    if not routes_agree:
        warnings.append(
            f"the friction routes disagree: the slope route gives {fr.tau_slope_Pa:.4g} Pa, "
            f"the dissipation {fr.tau_v_Pa:.4g} Pa, {gap:.3g} Pa apart where their grid "
            f"changes allow {allowed:.3g} Pa; refine [contact] grid (τ_v is not converged)")
    warnings += [w for w in sol.warnings if w not in warnings and sol.converged]
    areas = contact_areas(surf, sol)
    penetration = areas.pop("max_base_penetration_m", None)
    # beyond the solver's own penetration tolerance (tol × the height range), tenfold
    suspended_ok = penetration is None or \
        penetration <= 10 * tol * float(np.ptp(surf.height_m))
    if not suspended_ok:
        warnings.append(
            f"the rubber sinks {penetration:.3g} m through the base plane between the caps: "
            "this is not the suspended state the scene asks for (contact on the caps only); "
            "lower the load, or name 'base_plane_contact' to let the rubber touch the plane")
    rec = {**areas, "max_base_penetration_m": penetration,
           "scaling": scaling_estimate(surf, sol, material, v),
           "suspended_state_valid": None if penetration is None else suspended_ok,
           "tau_v_Pa": fr.tau_v_Pa, "friction": fr.to_dict(),
           "mean_pressure_Pa": sol.mean_pressure_Pa, "contact_fraction": sol.contact_fraction,
           "approach_m": sol.approach_m,
           "converged": sol.converged and routes_agree and resolved,
           "contact_points": n_contact,
           "solver_converged": sol.converged,
           "iterations": sol.iterations, "active_set_updates": sol.outer_iterations,
           "residual": sol.residual, "solver": sol.solver, "wall_time_s": t_main,
           "error_estimate": error, "grid": grid, "tolerance": tol, "window_m": L,
           "preset": scene.info.preset, "velocity_m_s": v, "material": material.to_dict(),
           "surface": {"kind": surf.kind, **{k: val for k, val in surf.info.items()
                                             if k not in ("centres_m", "tops_m", "radii_m",
                                                          "base_radii_m")}},
           "warnings": warnings, "total_wall_time_s": time.perf_counter() - t0}
    if not np.isfinite(fr.tau_v_Pa):
        raise InputError("the contact solve gave a non-finite friction: see the warnings "
                         f"({warnings})")
    return ContactResult(sol, surf, rec)


@dataclass(frozen=True)
class ContactMaps:
    """The maps of a contact solve (the ``contact.npz`` contents), SI.  Maps are [y, x] on a
    2-D window, [x] on a 1-D profile (whose ``y_m`` is empty)."""

    x_m: NDArray = column("m", "grid cell centres along x (sliding)", "x_m")
    y_m: NDArray = column("m", "grid cell centres along y; empty for a 1-D profile", "y_m")
    height_m: NDArray = column("m", "rigid surface height, positive towards the rubber")
    pressure_Pa: NDArray = column("Pa", "contact pressure")
    gap_m: NDArray = column("m", "gap between the rubber and the surface (0 in contact)")
    contact: NDArray = column("", "points in contact (p > 0)", kind="bool")

    @classmethod
    def of(cls, res: ContactResult) -> ContactMaps:
        s = res.surface
        return cls(s.x_m, s.y_m if s.y_m is not None else np.zeros(0), s.height_m,
                   res.solution.pressure_Pa, res.solution.gap_m, res.solution.contact)

    def save(self, path) -> None:
        """Write ``contact.npz`` (deterministic, atomic; each column described in the file)."""
        save_record(self, path)

    @classmethod
    def load(cls, path) -> ContactMaps:
        """Read ``contact.npz``; InputError for a missing column or maps off the grid."""
        d = load_record(cls, path)
        shape = (d["y_m"].size, d["x_m"].size) if d["y_m"].size else (d["x_m"].size,)
        for k in ("height_m", "pressure_Pa", "gap_m", "contact"):
            if d[k].shape != shape:
                raise InputError(f"{path}: {k} has shape {d[k].shape}, expected {shape} (the "
                                 "grid of x_m and y_m)")
        return cls(**d)


def write_contact(res: ContactResult, folder, effects: list) -> list[str]:
    """``contact.json`` and ``contact.npz`` (height, pressure, gap maps, grid), atomically."""
    from pipeline.io import AtomicDir, dumps_json

    with AtomicDir(folder) as tmp:
        ContactMaps.of(res).save(tmp.path("contact.npz"))
        with open(tmp.path("contact.json"), "w", encoding="utf-8") as f:
            f.write(dumps_json({**res.record, "effects": effects}))
    return ["contact.json", "contact.npz"]


# --- the contact stage: its adapter for pipeline.run (settings, inputs, run) ----------------------


@dataclass(frozen=True, kw_only=True)
class ContactSummary(StageSummary):
    """The contact stage's record: τ_v with its error, the contact's areas, convergence."""

    stage: ClassVar[str] = "contact"
    tau_v_Pa: float
    error_estimate: dict
    contact_fraction: float
    true_contact_fraction: float
    converged: bool
    iterations: int
    wall_time_s: float
    max_base_penetration_m: float | None = None

    @property
    def error(self) -> Any:
        return self.error_estimate


SUMMARY = ContactSummary


def stage_settings(scene) -> dict:
    """What the contact depends on: the surface, the load and numerics, the rubber, the
    speed, the preset, the seed (asperity placement) and the effects."""
    d = scene.section_dict("surface", "contact", "material", "substrate", "sliding")
    d["preset"] = scene.info.preset
    d["seed"] = scene.seed
    d["effects"] = list(scene.effects)
    return d


def stage_inputs(scene, run_dir) -> dict:
    """The material CSV and the height map, where the scene names them."""
    out = {}
    if scene.material.file is not None:
        out["material"] = (scene.path.parent / scene.material.file).resolve()
    if scene.surface is not None and scene.surface.path is not None:
        out["surface"] = (scene.path.parent / scene.surface.path).resolve()
    return out


def run_stage(scene, out, inputs: dict, progress: bool) -> ContactSummary:
    """Solve the contact; ``contact.json`` and ``contact.npz``."""
    res = run_contact(scene)
    write_contact(res, out, scene.resolved_effects())
    return ContactSummary.produced(res.record)


__all__ = ["ContactMaps", "ContactResult", "ContactSummary", "POINT_BYTES", "contact_areas",
           "hertz_average", "memory_estimate", "run_contact", "scaling_estimate",
           "scene_material", "scene_surface", "write_contact"]
