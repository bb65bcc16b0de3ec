"""The stress maps and their files: pressure from the lens, then shear from the lateral field
(:func:`invert_displacement`), into a :class:`StressMap` (``stress.npz`` + ``inversion.json``)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from pipeline.friction import (
    lens_frame_positions,
    per_current_area,
    shear_pressure_law,
    shear_stretch_law,
    sliding_gradient,
)
from pipeline.inversion.fourier import fourier_shear
from pipeline.inversion.lens_frame import FittedMotion, circle
from pipeline.inversion.operators import ShearOperator, contact_support, traction_grid
from pipeline.inversion.pressure import _fourier_coupling, _uz_from_shear, pressure_from_lens
from pipeline.inversion.priors import make_prior
from pipeline.inversion.shear import _data_mask, invert_shear
from pipeline.mechanics.hyperelastic import ConvergenceError, squeezed_warning
from pipeline.records import column, load_record, save_record

if TYPE_CHECKING:
    from pipeline.displacement import CellSamples, TrackErrors

# χ²/n of the shear maps above this is a loud warning: the discrepancy principle puts it at
# 1 when the σ are right; the fallbacks (σ scaled, maximum likelihood) say so themselves.
CHI2_FAR = 3.0

#: The smallest under-relaxation of the finite-strain correction in the outer iterations
#: (:func:`invert_displacement`): 1/8 damps an oscillation 8 times as steep as a contraction.
MIN_RELAXATION = 0.125

#: A change of the maps this many times the last one ends the outer loop as diverged: a
#: linear oscillation grows by |1 − θ + θ g| a step, and the halved θ tames any it could
#: start; a correction second order in maps that have gone wrong grows by its square
#: (ε = 0.9 in the stand-in of tests/test_inversion.py: 4.6× and then overflow).
DIVERGED_GROWTH = 4.0


@dataclass(frozen=True)
class StressMap:
    """Shear and pressure maps on the traction grid, SI (the ``stress.npz`` contents).

    Shear is the traction the lens exerts on the rubber: negative ``shear_x_Pa`` for rubber
    sliding towards +x.  ``info`` holds what run.json records: λ and its rule, χ², iterations,
    convergence, times, forces and warnings (``inversion.json``, not the npz).
    """

    x_m: NDArray = column("m", "traction cell centres along x (sliding)", "x_m")
    y_m: NDArray = column("m", "traction cell centres along y", "y_m")
    shear_x_Pa: NDArray = column("Pa", "shear traction of the lens on the rubber along x",
                                 "y_m,x_m")
    shear_y_Pa: NDArray = column("Pa", "shear traction along y", "y_m,x_m")
    pressure_Pa: NDArray = column("Pa", "contact pressure (compressive positive)", "y_m,x_m")
    shear_x_sd_Pa: NDArray = column("Pa", "posterior standard deviation of shear_x_Pa",
                                    "y_m,x_m")
    shear_y_sd_Pa: NDArray = column("Pa", "posterior standard deviation of shear_y_Pa",
                                    "y_m,x_m")
    contact_mask: NDArray = column("", "cells inside the contact", "y_m,x_m", kind="bool")
    support_mask: NDArray = column("", "cells where traction was solved for (the contact "
                                   "and its margin); the covariance's cell order", "y_m,x_m",
                                   kind="bool")
    surface_stretch: NDArray | None = column(
        "", "area stretch J_s = det(I + du/dX) of the rubber surface, from the fitted "
        "displacement field (with large_strain, its finite-strain part included), averaged "
        "over each traction cell; absent from the draft's Fourier maps", "y_m,x_m",
        default=None)
    info: dict = field(default_factory=dict)

    def save(self, path, effects: list | None = None) -> None:
        """Write ``stress.npz`` (deterministic, atomic; each column described in the file)."""
        save_record(self, path, effects=effects or [])

    def write(self, folder, effects: list | None = None) -> list[str]:
        """Publish ``stress.npz`` and ``inversion.json`` (the info) into ``folder`` together
        (atomic: both or neither); returns their names."""
        from pipeline.io import AtomicDir, dumps_json

        with AtomicDir(folder) as tmp:
            self.save(tmp.path("stress.npz"), effects=effects)
            with open(tmp.path("inversion.json"), "w", encoding="utf-8") as f:
                f.write(dumps_json({**self.info, "effects": effects or []}))
        return ["stress.npz", "inversion.json"]

    @classmethod
    def load(cls, path) -> StressMap:
        """Read ``stress.npz`` and, beside it, ``inversion.json`` into ``info`` (λ, χ², the
        laws, warnings — written by :meth:`write`; empty when the file is absent, and
        non-finite numbers read back as ``None``); InputError for a missing column, a bad
        array, a map that is not finite where traction was solved for, or an unreadable
        inversion.json."""
        import json

        d = load_record(cls, path)
        for k in ("shear_x_Pa", "shear_y_Pa", "pressure_Pa", "shear_x_sd_Pa", "shear_y_sd_Pa"):
            bad = ~np.isfinite(d[k][d["support_mask"]])
            if bad.any():
                raise InputError(f"{path}: {k} is not finite in {int(bad.sum())} cells of the "
                                 "support (a stress map holds numbers where it was solved)")
        beside = Path(path).with_name("inversion.json")
        if beside.is_file():
            try:
                info = json.loads(beside.read_text(encoding="utf-8"))
            except (ValueError, UnicodeDecodeError) as exc:
                raise InputError(f"{beside}: not readable JSON ({exc})") from None
            if not isinstance(info, dict):
                raise InputError(f"{beside}: expected a JSON object (the inversion's record)")
            info.pop("effects", None)
            d["info"] = info
        return cls(**d)


def _moved(u: NDArray, offsets_m: NDArray | None, x_m: NDArray, y_m: NDArray) -> NDArray:
    """A field on the cell centres, (2, ny, nx), carried to the cells' ``offsets_m`` by its
    gradient (central differences on the grid); itself without offsets."""
    if offsets_m is None or not np.any(u):
        return u
    gy, gx = np.gradient(u, y_m, x_m, axis=(1, 2))
    return u + offsets_m[0] * gx + offsets_m[1] * gy


def _fitted_field(op: ShearOperator, sh, support: NDArray, delta: NDArray | None,
                  known: NDArray | None) -> NDArray:
    """The fitted (dense, smooth) lateral field on the displacement grid's nodes, m: the
    shear maps' field, plus the ``known`` loads' (the lens's pressure's, on the nodes) and
    the block's correction ``delta``."""
    model = op.apply(np.stack([sh.shear_x_Pa[support], sh.shear_y_Pa[support]]), centres=True)
    if known is not None:
        model = model + known[:2]
    return model if delta is None else model + delta


def _known_loads_field(op: ShearOperator, support: NDArray, pressure_Pa: NDArray,
                       positions_m: tuple[NDArray, NDArray], lens_radius_m: float,
                       coupled: bool, lens_normal: bool) -> tuple[NDArray, NDArray] | None:
    """The lateral field of the lens's pressure on the material cells (``pressure_Pa``, per
    reference area), at the data's positions and on the nodes (m; ``None`` when it has
    none): through the substrate's coupling (a layer, ν < 0.5) and, pressing along the
    lens's normal (``lens_normal_pressure``), through its lateral part p ξ/R at the cells'
    lens-frame ``positions_m`` ξ."""
    if not (coupled or lens_normal):
        return None
    parts = []
    for centres in (False, True):
        u = 0.0
        if coupled:
            u = u + op.from_pressure(pressure_Pa[support], centres=centres)
        if lens_normal:
            q = np.stack([pressure_Pa * positions_m[c] / lens_radius_m for c in range(2)])
            u = u + op.apply(np.stack([q[0][support], q[1][support]]), centres=centres)
        parts.append(u)
    return parts[0], parts[1]


def _pressure_at(xc, yc, pressure_Pa, XI, ETA) -> NDArray:
    """The lens's pressure map (about the apex, on the traction grid) read at (ξ, η), Pa."""
    from scipy import interpolate

    return np.nan_to_num(interpolate.RegularGridInterpolator(
        (yc, xc), pressure_Pa, bounds_error=False, fill_value=0.0)((ETA, XI)))


def _lens_frame_cells(xc: NDArray, yc: NDArray, motion: FittedMotion, u_cells: NDArray,
                      contact_radius_m: float, apex_m: tuple[float, float] | None
                      ) -> tuple[NDArray, NDArray, tuple[float, float], str]:
    """Where each traction cell (its mean displacement ``u_cells``) is now in the lens
    frame of the apex (ξ, η; m), the gauge (the apex's position in X + u, m) and where it
    comes from."""
    if apex_m is None:
        # the lens's apex is the centre of the contact's edge where it now is — the edge
        # (radius a about the origin, material coordinates) moved by the field.  Not the
        # origin's own displacement: u is larger at the contact's centre than at its edge,
        # so the material point under the apex lies ~0.2 mm beyond the edge's centre at the
        # seed's contact
        moved = motion.at(*circle((0.0, 0.0), contact_radius_m))
        gauge = (float(np.mean(moved[0])), float(np.mean(moved[1])))
        source = ("the centre of the contact's edge (radius a about the maps' origin), moved "
                  "by the fitted field")
    else:
        gauge = (float(apex_m[0]), float(apex_m[1]))
        source = "the contact located where the rubber is (its disc fitted at X + u)"
    XI, ETA = lens_frame_positions(xc, yc, u_cells[0], u_cells[1], gauge)
    return XI, ETA, gauge, source


def _pressure_where_the_rubber_is(xc, yc, motion: FittedMotion, factor: int,
                                  pressure_Pa: NDArray, contact_radius_m: float,
                                  apex_m: tuple[float, float] | None
                                  ) -> tuple[NDArray, tuple[NDArray, NDArray]]:
    """The lens's pressure on each material cell per reference area, J_s p(ξ), Pa, and
    the cells' lens-frame positions ξ (m): the load whose lateral displacement a coupled
    substrate (a layer, ν < 0.5) or the lens's normal adds to the field, under
    ``lens_frame_loads``."""
    u_cells, stretch = motion.on_cells((yc.size, xc.size), factor)
    XI, ETA, _, _ = _lens_frame_cells(xc, yc, motion, u_cells, contact_radius_m, apex_m)
    return stretch * _pressure_at(xc, yc, pressure_Pa, XI, ETA), (XI, ETA)


def _block_loads(xc: NDArray, yc: NDArray, sh, pressure_Pa: NDArray, lens_radius_m: float,
                 motion: FittedMotion | None, factor: int, contact_radius_m: float,
                 apex_m: tuple[float, float] | None, lens_normal: bool
                 ) -> tuple[NDArray, NDArray, NDArray]:
    """The material cells' loads per reference area that the block's finite-element models
    take (shear x, shear y, pressure; Pa): the shear maps, plus with ``lens_normal`` the
    pressure's lateral part p ξ/R; the lens's pressure placed where the rubber is, J_s p(ξ),
    by the fitted field ``motion`` (``lens_frame_loads``; ``None``: at X, ξ = X)."""
    if motion is None:
        p, xi = pressure_Pa, np.meshgrid(xc, yc)
    else:
        p, xi = _pressure_where_the_rubber_is(xc, yc, motion, factor, pressure_Pa,
                                              contact_radius_m, apex_m)
    if not lens_normal:
        return sh.shear_x_Pa, sh.shear_y_Pa, p
    return (sh.shear_x_Pa + p * xi[0] / lens_radius_m,
            sh.shear_y_Pa + p * xi[1] / lens_radius_m, p)


def _lens_frame(xc: NDArray, yc: NDArray, motion: FittedMotion, u_cells: NDArray,
                stretch: NDArray, shear_x_Pa: NDArray, pressure_Pa: NDArray,
                support: NDArray, contact_radius_m: float, posterior_cov, noise_cov,
                apex_m: tuple[float, float] | None) -> dict:
    """The friction law and the gradient along sliding in the lens frame (see
    :func:`invert_displacement`'s ``lens_frame_loads``): the fitted field (``motion``;
    ``u_cells`` and ``stretch`` block-averaged onto the traction cells) places each, the
    lens's pressure map (about the apex, on the traction grid) is read there, and the
    tractions are divided by the area stretch."""
    XI, ETA, gauge, source = _lens_frame_cells(xc, yc, motion, u_cells, contact_radius_m,
                                               apex_m)
    # only the support's cells are estimated: the others are nowhere in the lens frame
    XI, ETA = np.where(support, XI, np.nan), np.where(support, ETA, np.nan)
    apex = motion.material_points(np.array(gauge[0]), np.array(gauge[1]))
    p_lens = _pressure_at(xc, yc, pressure_Pa, XI, ETA)
    tau_now = np.where(support, shear_x_Pa / stretch, 0.0)
    cov = per_current_area(posterior_cov, stretch, support)
    ncov = per_current_area(noise_cov, stretch, support)
    # a material cell covers J_s times its reference area in the lens frame: the fits weigh
    # it so (unweighted, the cells crowd where the rubber is compressed, and a curved law —
    # Amontons' — tilts: g +0.012 instead of 0 at the seed's contact)
    law = shear_pressure_law(xc, yc, tau_now, p_lens, contact_radius_m, covariance=cov,
                             support_mask=support, noise_covariance=ncov,
                             positions_m=(XI, ETA), area_weights=stretch)
    grad = sliding_gradient(xc, yc, tau_now, contact_radius_m, covariance=cov,
                            support_mask=support, noise_covariance=ncov, positions_m=(XI, ETA),
                            area_weights=stretch)
    return {"apex_m": list(gauge), "apex_material_position_m": apex.tolist(),
            "shear_pressure_law": law.to_dict(), "sliding_gradient": grad.to_dict(),
            "gauge": f"the apex (X + u(X) = apex_m, u the fitted field) at {source}"}


def _track_errors_record(shared: TrackErrors | None, sh) -> dict:
    """What the inversion made of the errors shared along marker tracks (``sh``: the Krylov
    solve, ``None`` for the draft)."""
    if shared is None or shared.sd_m.size == 0:
        return {"model": "none stated: cells independent"}
    rec = {"markers": int(shared.sd_m.size),
           "median_shared_sd_m": float(np.median(shared.sd_m))}
    if sh is None:
        return {**rec, "model": "ignored: the draft (Fourier) path weighs cells as "
                                "independent, so τ̄'s and the law's error bars are too narrow"}
    return {**rec, "model": "correlated along each marker's track", **sh.whitening.to_dict()}


def invert_displacement(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray,
                        sigma_m: NDArray, *, lens_radius_m: float, normal_force_N: float,
                        youngs_modulus_Pa: float, poisson_ratio: float,
                        contact_radius_m: float, margin_m: float = 100e-6, factor: int = 2,
                        method: str = "krylov", thickness_m: float | None = None,
                        friction_force_N: tuple[float | None, float | None] | None = None,
                        friction_force_sd_N: float = 0.01, tol: float = 1e-3,
                        max_iterations: int = 600, prior: str = "identity",
                        correlation_length_m: float | None = None,
                        trend: str = "pressure", large_strain=None, finite_block=None,
                        large_strain_tol: float = 0.1, max_outer: int = 8,
                        at_samples: CellSamples | None = None,
                        shared: TrackErrors | None = None,
                        lens_frame_loads: bool = False,
                        lens_frame_apex_m: tuple[float, float] | None = None,
                        lens_normal_pressure: bool = False) -> StressMap:
    """Pressure from the lens, then shear from the lateral field: the stress maps.

    1. The contact (radius ``contact_radius_m`` about the lens apex) is pressed by the lens:
       :func:`pressure_from_lens` with the measured load, on the traction grid.
    2. The lateral displacement that pressure causes (zero on an incompressible half-space,
       not on a finite layer or a compressible rubber) is subtracted from the field.
    3. Shear on the contact plus ``margin_m``: :func:`invert_shear` (``method="krylov"``,
       aperiodic, with posterior sd) or :func:`fourier_shear` (``"fourier"``, the draft).

    Parameters
    ----------
    x_m, y_m, ux_m, uy_m, sigma_m
        The displacement field (``displacement.npz``), m.
    lens_radius_m, normal_force_N
        Lens radius (m) and load (N).
    youngs_modulus_Pa, poisson_ratio, thickness_m
        The rubber; ``thickness_m`` for a bonded layer, ``None`` for a half-space.
    contact_radius_m, margin_m
        Contact radius and the margin of the traction support beyond it, m.
    factor
        Traction cell size in displacement cells.
    friction_force_N, friction_force_sd_N
        The force log's (F_x, F_y) on the rubber and its uncertainty, N; ``None``: free.
    tol, max_iterations
        Stopping rule of the Krylov solve.
    prior, correlation_length_m
        The shear's prior on the Krylov path (:func:`~pipeline.inversion.priors.make_prior`):
        ``"identity"`` (each traction cell independent) or ``"smooth"`` (correlated over
        ``correlation_length_m`` inside the contact, m).  The draft path has none.
    trend
        The smooth prior's unpenalised part inside the contact: ``"pressure"`` (the mean,
        the gradient and the lens's pressure map, by least squares), ``"linear"`` (the mean
        and gradient) or ``"none"``.
    large_strain, large_strain_tol, max_outer
        Finite strain (Krylov path): a :class:`~pipeline.inversion.large_strain.
        LargeStrainModel` on the field's nodes.  The shear is solved again on the field less
        Δ(t) of the last maps until the maps change by less than ``large_strain_tol`` of
        their sd (rms over the contact, divided by the step's relaxation), at most
        ``max_outer`` times; Δ is under-relaxed (θ halved, down to
        :data:`MIN_RELAXATION`, each time a change grows).  The record is
        ``info["large_strain"]`` (``relaxation``: θ of each step; ``converged`` false, with
        the last change, when the loop ran out; ``block_loads``: what the block was given).
        With ``lens_frame_loads`` the block is given the lens's pressure on the material
        cells, J_s p(ξ) placed by the step's fitted field; with ``lens_normal_pressure``
        the shear maps plus the pressure's lateral part p ξ/R.
    finite_block
        The block's free sides (Krylov path): a :class:`~pipeline.inversion.finite_block.
        FiniteBlockModel` on the field's nodes, its Δ(t) taken off the field in the same
        outer loop (added to the finite strain's when both are given; the loop's record is
        then in both ``info["finite_block"]`` and ``info["large_strain"]``).
    at_samples
        The same field stated where each cell's samples lie
        (:meth:`~pipeline.displacement.DisplacementField.at_samples`): the Krylov path fits
        it there, its model moved by its own gradient (``info["data_positions"]``), which
        near the contact's edge is exact where the field's own gradient is not; the draft
        path reads the centres.
    shared
        The errors markers share along their tracks
        (:meth:`~pipeline.displacement.DisplacementField.track_errors`): the Krylov path
        weighs the misfit with their correlation (``info["track_errors"]``); the draft path
        weighs cells as independent.
    lens_frame_loads
        The lens acts where the rubber is (Krylov path): the maps stay the material cells'
        tractions per reference area (what the field's markers feel), and the friction law
        and the gradient along sliding are also stated in the lens frame of the apex —
        τ / J_s at ξ = X + u(X) − u_apex against the lens's pressure at ξ, from the fitted
        field (``info["lens_frame"]``).
    lens_frame_apex_m
        Where the lens's apex is, in the field's frame where the rubber is (X + u(X), u the
        fitted field: :func:`~pipeline.inversion.locate.locate_contact` with
        ``lens_frame_loads``), m; ``None``: the centre of the contact's edge (radius
        ``contact_radius_m`` about the origin) where the field has moved it.  The field's
        absolute rigid offset is not measured, the contact's edge is.
    lens_normal_pressure
        The lens presses along its own normal: the lateral part of its pressure, p ξ/R at
        each cell's lens-frame position ξ (radially outward, zero net), is a known load whose
        field is taken off with the pressure's, so the shear maps are the friction
        (tangential to the lens); ``info["lens_normal_pressure"]``.  The draft path places
        it at X (its maps are the material frame's).

    Raises
    ------
    InputError
        A field of NaNs, an empty contact, a non-positive load.
    """
    t0 = time.perf_counter()
    if method not in ("krylov", "fourier"):
        raise ValueError(f"method must be 'krylov' or 'fourier', got {method!r}")
    if not _data_mask(ux_m, uy_m, sigma_m).any():
        raise InputError("the displacement field has no cell with data (all NaN)")
    xc, yc = traction_grid(x_m, y_m, factor)
    contact = contact_support(xc, yc, contact_radius_m, 0.0)
    support = contact_support(xc, yc, contact_radius_m, margin_m)
    if not contact.any():
        raise InputError(f"no grid cell lies inside the contact radius {contact_radius_m:g} m")
    warnings = []
    if support[0].any() or support[-1].any() or support[:, 0].any() or support[:, -1].any():
        warnings.append("the contact (plus margin) touches the edge of the field: tractions "
                        "there are poorly constrained and the friction force may be biased")
    pres = pressure_from_lens(xc, yc, contact, lens_radius_m, normal_force_N,
                              youngs_modulus_Pa, poisson_ratio, thickness_m=thickness_m)
    if pres.min_pressure_Pa < 0:
        warnings.append(f"negative pressure ({pres.min_pressure_Pa:.3g} Pa) at the contact edge:"
                        " the contact radius is larger than the lens can press with this load")
    coupled = thickness_m is not None or poisson_ratio < 0.5
    info: dict = {"method": method, "traction_cell_m": float(xc[1] - xc[0]),
                  "operator": "half-space" if thickness_m is None
                  else f"bonded layer h={thickness_m:g} m",
                  "pressure_shear_coupling": coupled}
    if method == "krylov":
        t1 = time.perf_counter()
        op = ShearOperator(x_m, y_m, support, factor, youngs_modulus_Pa, poisson_ratio,
                           thickness_m,
                           offsets_m=None if at_samples is None else at_samples.offset_m)
        pr = make_prior(prior, support, contact, op.traction_cell_m, correlation_length_m,
                        trend, pres.pressure_Pa)
        info.update(pr.to_dict())
        info["operator_build_s"] = time.perf_counter() - t1
        info["data_positions"] = ("cell centres" if at_samples is None
                                  else "the mean position of each cell's samples")
        centred0 = (ux_m, uy_m, sigma_m)  # the noise scale's field; the fitted one:
        ux0, uy0, sigma_fit = centred0 if at_samples is None else (
            at_samples.ux_m, at_samples.uy_m, at_samples.sigma_m)
        delta = np.zeros((2, *np.shape(ux0)))  # the finite-strain part, from the last maps
        changes: list[float] = []
        last: tuple[NDArray, NDArray] | None = None  # the maps Δ was computed from
        failure: str | None = None
        # Under-relaxation of the fixed point t ← argmin ‖K t + Δ(t) − u‖: the field is
        # corrected by Δ̄ ← θ Δ(t) + (1 − θ) Δ̄ (a Krasnosel'skii–Mann iteration), θ = 1
        # while the maps' changes shrink and halved each time one grows (the map is not
        # contracting: where Δ is steep in t, as at a contact's edge at strains near μ, the
        # plain iteration oscillates)
        theta, thetas = 1.0, []
        # the maps (and pressure) Δ was last computed from, and those whose step changed the
        # maps least: where a diverging loop leaves its maps
        kept = best = None
        passes = 2 if coupled or (lens_normal_pressure and lens_frame_loads) else 1
        models = {k: m for k, m in (("finite_block", finite_block),
                                    ("large_strain", large_strain)) if m is not None}
        names = " + ".join(models)
        for outer in range(1 + (max_outer if models else 0)):
            # coupled (finite layer or ν < 0.5): the pressure moves the surface sideways and
            # the shear moves it vertically, so pressure and shear are solved in turn; the
            # coupling is weak (∝ 1 − 2ν, or through the layer's base): on a 3 mm layer at
            # ν = 0.45 the second pass changes the shear by 1e-5 of its norm.  With the
            # lens's loads where the rubber is, its pressure acts on the material cells as
            # J_s p(ξ), placed by the first pass's fitted field (the first takes p at X,
            # 0.46 mm off at the seed's contact: on a 3 mm layer χ²/n 1.06 and no λ by the
            # discrepancy; the second 1.000; a third changes τ0 by 1e-6 of itself).  ξ, where
            # the cells are in the lens frame, also gives the lateral part of a pressure
            # along the lens's normal (``lens_normal_pressure``), p ξ/R
            p_material, xi = pres.pressure_Pa, np.meshgrid(xc, yc)
            for k in range(passes):
                d_at = _moved(delta, op.offsets_m, x_m, y_m)
                ux_m, uy_m = ux0 - d_at[0], uy0 - d_at[1]
                centred = (centred0[0] - delta[0], centred0[1] - delta[1], centred0[2])
                known = _known_loads_field(op, support, p_material, xi, lens_radius_m,
                                           coupled, lens_normal_pressure)
                if known is not None:
                    ux_m, uy_m = ux_m - known[0][0], uy_m - known[0][1]
                    centred = (centred[0] - known[1][0], centred[1] - known[1][1],
                               centred[2])
                try:
                    trial = invert_shear(ux_m, uy_m, sigma_fit, op, friction_force_N,
                                         friction_force_sd_N, tol=tol,
                                         max_iterations=max_iterations, prior=pr,
                                         centred=None if at_samples is None else centred,
                                         shared=shared)
                    broke = None if np.all(np.isfinite(trial.shear_x_Pa)) else "non-finite maps"
                except np.linalg.LinAlgError as e:
                    if last is None:  # the linear solve itself: not the loop's to handle
                        raise
                    broke = str(e)
                if broke is not None and last is not None:
                    # a correction far steeper in the load than the maps can follow grew
                    # faster than the relaxation could damp it, and the field less it is
                    # no longer one a traction explains
                    failure = (f"the outer loop diverged: the field less the correction of "
                               f"step {len(changes) + 1} broke the regularised solve ({broke}); "
                               "the correction is too steep in the load for the fixed point; "
                               "the maps are those of the step that changed them least")
                    sh, pres = best if best is not None else kept
                    break
                sh = trial
                if coupled:
                    uz = _uz_from_shear(xc, yc, sh.shear_x_Pa, sh.shear_y_Pa,
                                        youngs_modulus_Pa, poisson_ratio, thickness_m)
                    pres = pressure_from_lens(xc, yc, contact, lens_radius_m, normal_force_N,
                                              youngs_modulus_Pa, poisson_ratio,
                                              thickness_m=thickness_m, uz_other_m=uz)
                if k == passes - 1:  # the known loads stay those the last solve took off
                    break
                p_material = pres.pressure_Pa
                if lens_frame_loads and known is not None:
                    p_material, xi = _pressure_where_the_rubber_is(
                        xc, yc, FittedMotion(x_m, y_m, _fitted_field(
                            op, sh, support, delta, known[1])),
                        factor, pres.pressure_Pa, contact_radius_m, lens_frame_apex_m)
            if not models or failure is not None:
                break
            if last is not None:  # how far the maps moved since the last Δ, in their sd
                moved = np.hypot(sh.shear_x_Pa - last[0], sh.shear_y_Pa - last[1])[contact]
                sd = np.hypot(sh.shear_x_sd_Pa, sh.shear_y_sd_Pa)[contact]
                # the change the unrelaxed step would have made: the distance to the fixed
                # point, what the tolerance and the contraction test read
                changes.append(float(np.sqrt(np.mean((moved / sd) ** 2))) / thetas[-1])
                if changes[-1] < large_strain_tol:
                    break
                if changes[-1] == min(changes):  # the change measures the last maps' step
                    best = kept
                if len(changes) > 1 and changes[-1] > DIVERGED_GROWTH * changes[-2]:
                    # growing faster than any damping of a linear oscillation explains: a
                    # correction that grows with the square of maps gone wrong
                    failure = (f"the outer loop diverged: the maps' change grew from "
                               f"{changes[-2]:.3g} to {changes[-1]:.3g} sd in one step; the "
                               "correction is too steep in the load for the fixed point; the "
                               "maps are those of the step that changed them least")
                    sh, pres = best
                    break
                if len(changes) > 1 and changes[-1] > changes[-2]:
                    theta = max(theta / 2, MIN_RELAXATION)
            if outer == max_outer:
                break
            # the block's loads are the material cells': the lens's where the rubber is
            # now, by the fitted field of these maps (Δ included)
            motion = None
            if lens_frame_loads:
                motion = FittedMotion(x_m, y_m, _fitted_field(
                    op, sh, support, delta, None if known is None else known[1]))
            loads = _block_loads(xc, yc, sh, pres.pressure_Pa, lens_radius_m, motion=motion,
                                 factor=factor, contact_radius_m=contact_radius_m,
                                 apex_m=lens_frame_apex_m, lens_normal=lens_normal_pressure)
            try:
                new = sum(m(xc, yc, *loads) for m in models.values())
            except ConvergenceError as e:  # the maps stand with the last Δ that was found
                failure = f"{e}; the maps are those of the last correction found"
                break
            delta = new if last is None else theta * new + (1 - theta) * delta
            thetas.append(theta if last is not None else 1.0)
            last = (sh.shear_x_Pa, sh.shear_y_Pa)
            kept = (sh, pres)  # the maps Δ was computed from, should the next step diverge
        if models:
            done = failure is None and bool(changes) and changes[-1] < large_strain_tol
            loop = {"outer_steps": len(changes), "changes_in_sd": changes,
                    "relaxation": thetas, "tolerance_in_sd": large_strain_tol,
                    "converged": done, "failed": failure,
                    "block_loads": ("the shear maps" + (" plus p ξ/R" if lens_normal_pressure
                                                        else "") + "; the lens's pressure "
                                    + ("where the rubber is, J_s p(ξ) by the fitted field"
                                       if lens_frame_loads else "at X"))}
            for k, m in models.items():
                info[k] = {**m.to_dict(), **loop}
            if failure is not None:
                warnings.append(
                    f"{names}: the block's correction failed after {len(changes)} outer "
                    f"steps: {failure}")
            js = [(c["min_J"], k + 1) for k, c in
                  enumerate(info.get("large_strain", {}).get("solves") or [])
                  if c.get("min_J") is not None]
            if js:
                j, k = min(js)
                squeezed = squeezed_warning(j, poisson_ratio, f" in outer step {k}")
                if squeezed:
                    warnings.append(squeezed)
            if failure is None and not done:
                moved_by = f"{changes[-1]:.3g}" if changes else "an unmeasured amount"
                warnings.append(
                    f"{names}: the maps still moved by {moved_by} of their sd after "
                    f"{len(changes)} outer steps (tolerance {large_strain_tol:g}): the "
                    "block's correction has not settled; the maps are the last step's")
        if not sh.converged:
            warnings.append(f"the Krylov solve did not settle within {sh.iterations} "
                            "iterations: the maps are the last iterate")
        if sh.lam_rule == "scaled_discrepancy":
            warnings.append(
                f"the discrepancy principle cannot be met with the stated displacement σ: the "
                f"field's own second differences say it is {sh.noise_scale:.3g}× too small "
                "(errors shared along a marker's track, fixed-pattern noise, a lossy codec); "
                "λ by the discrepancy with σ scaled by that, the maps' sds too — the field's "
                "error model needs looking at")
        if sh.lam_rule == "ml" and sh.noise_scale <= 1.0:
            # the misfit stays below its target at every λ: not a model that misses the data
            warnings.append(
                f"the discrepancy principle cannot be met from above: what the prior leaves "
                f"unpenalised (its trend, the offsets) explains the field within its noise "
                f"(the likelihood's noise scale {sh.noise_scale:.3g}), so Morozov's λ would "
                "be infinite and the error bars the trend's alone; λ and the noise scale by "
                "maximum likelihood, the maps' sds scaled by it"
                + ("; the field's σ may be stated too large" if sh.noise_scale < 0.9 else ""))
        elif sh.lam_rule == "ml":
            warnings.append(
                f"the discrepancy principle cannot be met, not even with σ scaled to the "
                f"field's own noise: the misfit says σ is {sh.noise_scale:.3g}× too small, "
                "while the field does not look that noisy — the elastic model misses the data "
                "(a wrong modulus, finite thickness, large strains) or the errors are shared "
                "between neighbouring cells; λ and the noise scale by maximum likelihood "
                "(it follows the prior's amplitude: maps rougher than the discrepancy's), "
                "the maps' sds scaled by it")
        chi2n = sh.chi2 / sh.n_data
        # only the high side speaks: a small χ² is also what an underdetermined fit gives
        # (fewer data than traction cells: a tiny field), whatever the σ
        if chi2n > CHI2_FAR:
            warnings.append(
                f"χ²/n = {chi2n:.3g} is far above 1: the displacement σ is too small (errors "
                "shared along a marker's track, a lossy codec, fixed-pattern noise) or the "
                "elastic model misses the data (a wrong modulus, finite thickness, large "
                "strains); the maps' error bars and the friction law's z-scores are not to be "
                "trusted")
        info["track_errors"] = _track_errors_record(shared, sh)
        info.update({"lambda": sh.lam, "lambda_rule": sh.lam_rule,
                     "noise_scale": sh.noise_scale, "chi2": sh.chi2,
                     "n_data": sh.n_data, "chi2_per_datum": chi2n,
                     "iterations": sh.iterations, "converged": sh.converged,
                     "rigid_offset_m": sh.offset_m.tolist(),
                     "shear_wall_time_s": sh.wall_time_s})
        tx, ty, sdx, sdy, F = (sh.shear_x_Pa, sh.shear_y_Pa, sh.shear_x_sd_Pa,
                               sh.shear_y_sd_Pa, sh.friction_force_N)
        posterior_cov, noise_cov = sh.covariance_functions()
        law = shear_pressure_law(xc, yc, tx, pres.pressure_Pa, contact_radius_m,
                                 covariance=posterior_cov, support_mask=support,
                                 noise_covariance=noise_cov)
        gradient = sliding_gradient(xc, yc, tx, contact_radius_m, covariance=posterior_cov,
                                    support_mask=support, noise_covariance=noise_cov)
        # the surface's area stretch from the fitted field (smooth and dense, unlike the
        # measured one), block-averaged onto the traction cells
        motion = FittedMotion(x_m, y_m, _fitted_field(op, sh, support, delta,
                                                      None if known is None else known[1]))
        u_cells, stretch = motion.on_cells(tx.shape, factor)
        if lens_normal_pressure:
            lateral = np.hypot(*xi) * p_material / lens_radius_m
            info["lens_normal_pressure"] = {
                "max_lateral_traction_Pa": float(np.max(np.where(support, lateral, 0.0))),
                "lens_radius_m": lens_radius_m,
                "placed": "where the rubber is (the fitted field)" if lens_frame_loads
                          else "at the cells' reference positions about the apex"}
        stretch_law = shear_stretch_law(xc, yc, tx, stretch, contact_radius_m,
                                        covariance=posterior_cov, support_mask=support)
        if lens_frame_loads:
            info["lens_frame"] = _lens_frame(xc, yc, motion, u_cells, stretch, tx,
                                             pres.pressure_Pa, support, contact_radius_m,
                                             posterior_cov, noise_cov, lens_frame_apex_m)
    else:
        if coupled or lens_normal_pressure:
            X, Y = np.meshgrid(xc, yc)
            cpl = _fourier_coupling(
                xc, yc, pres.pressure_Pa if coupled else np.zeros_like(pres.pressure_Pa),
                youngs_modulus_Pa, poisson_ratio, thickness_m,
                lateral=np.stack([pres.pressure_Pa * X, pres.pressure_Pa * Y]) / lens_radius_m
                if lens_normal_pressure else None)
            fine = [np.repeat(np.repeat(c, factor, 0), factor, 1) for c in cpl]
            pad = [np.zeros_like(ux_m) for _ in range(2)]
            for c in range(2):
                pad[c][:fine[c].shape[0], :fine[c].shape[1]] = fine[c]
            ux_m, uy_m = ux_m - pad[0], uy_m - pad[1]
        fs = fourier_shear(x_m, y_m, ux_m, uy_m, sigma_m, support, factor, youngs_modulus_Pa,
                           poisson_ratio, thickness_m, friction_force_N)
        info["track_errors"] = _track_errors_record(shared, None)
        if lens_normal_pressure:
            lateral = np.hypot(*np.meshgrid(xc, yc)) * pres.pressure_Pa / lens_radius_m
            info["lens_normal_pressure"] = {
                "max_lateral_traction_Pa": float(np.max(lateral)),
                "lens_radius_m": lens_radius_m,
                "placed": "at the cells' reference positions about the apex"}
        if lens_frame_loads:
            warnings.append("lens_frame_loads: the draft (Fourier) path states the friction "
                            "law and the gradient in material coordinates only (per reference "
                            "area); the standard and fine presets add the lens frame's")
        if friction_force_N is None:
            warnings.append("draft (Fourier) shear without a force log: periodic inversions "
                            "lose part of the net friction force")
        if fs.lam_rule == "ml":
            warnings.append(f"the discrepancy principle cannot be met: the displacement σ "
                            f"looks {fs.noise_scale:.3g}× too "
                            + ("small" if fs.noise_scale > 1.0 else
                               "large (even the strongest regularisation fits the field "
                               "within its stated noise)")
                            + "; λ and that noise scale by maximum likelihood, the maps' sds "
                            "scaled by it")
        info.update({"data_positions": "cell centres",
                     "lambda": fs.lam, "lambda_rule": fs.lam_rule,
                     "noise_scale": fs.noise_scale, "iterations": 0,
                     "converged": True, "filled_fraction": fs.filled_fraction,
                     "force_correction_N": fs.force_correction_N.tolist(),
                     "shear_wall_time_s": fs.wall_time_s})
        tx, ty, sdx, sdy, F = (fs.shear_x_Pa, fs.shear_y_Pa, fs.shear_x_sd_Pa,
                               fs.shear_y_sd_Pa, fs.friction_force_N)
        law = shear_pressure_law(xc, yc, tx, pres.pressure_Pa, contact_radius_m,
                                 shear_sd_Pa=sdx)
        gradient = sliding_gradient(xc, yc, tx, contact_radius_m, shear_sd_Pa=sdx)
        stretch, stretch_law = None, None  # no dense fitted field on the periodic bins
    info.update({
        "friction_force_N": np.asarray(F).tolist(),
        "friction_force_constraint_N": None if friction_force_N is None
        else list(friction_force_N),
        "indentation_m": pres.indentation_m, "contact_radius_m": contact_radius_m,
        "support_margin_m": margin_m, "min_pressure_Pa": pres.min_pressure_Pa,
        "shear_pressure_law": law.to_dict(),
        "sliding_gradient": gradient.to_dict(),
        "shear_stretch_law": None if stretch_law is None else stretch_law.to_dict(),
        "stretch_range": None if stretch is None else
        [float(np.min(stretch[contact])), float(np.max(stretch[contact]))],
        "wall_time_s": time.perf_counter() - t0, "warnings": warnings,
    })
    return StressMap(x_m=xc, y_m=yc, shear_x_Pa=tx, shear_y_Pa=ty,
                     pressure_Pa=pres.pressure_Pa, shear_x_sd_Pa=sdx, shear_y_sd_Pa=sdy,
                     contact_mask=contact, support_mask=support, surface_stretch=stretch,
                     info=info)
