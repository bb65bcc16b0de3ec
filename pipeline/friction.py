"""Friction: the average frictional shear stress τ̄ = F_T/A, and the local law τ(p).

:func:`average_friction` takes the steady plateau of the force log (the start-up transient
excluded by the same plateau finder as the displacement stage, the window reported) and a
contact area: measured in the images when the contact is visible there, else the Hertz area at
the measured load; the pressure map's support and Hertz are reported beside it as checks.

The paper's central claim is that the local frictional shear stress does not depend on the
local contact pressure.  :func:`shear_pressure_law` fits τ = τ0 + α p over the inner part of
the contact and gives the covariance of (τ0, α) from the inversion's posterior, so that the
fit can exclude a model: ``uniform`` (α = 0) or ``amontons`` (τ0 = 0).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from pipeline.records import StageSummary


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
    tau0_noise_sd_Pa, slope_noise_sd
        The sds over the measurement noise alone — the scatter a repeated measurement would
        show, without the prior's allowance for the regularisation's bias (the posterior's
        part beyond it); ``None`` where not computed.  Right where the fit has no bias (a
        truth the prior's trend holds), too narrow where it has; the posterior sds are the
        error bars.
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
    tau0_noise_sd_Pa: float | None = None
    slope_noise_sd: float | None = None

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
                       center_m: tuple[float, float] = (0.0, 0.0),
                       noise_covariance: Callable[[NDArray], NDArray] | None = None,
                       positions_m: tuple[NDArray, NDArray] | None = None,
                       area_weights: NDArray | None = None
                       ) -> LocalFrictionLaw:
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
    noise_covariance
        The same for the noise-only covariance (``ShearInversion.covariance_functions``):
        gives ``tau0_noise_sd_Pa`` and ``slope_noise_sd``.
    positions_m
        Where each cell is (X, Y maps, m) when not at the grid's nodes — the lens-frame
        positions of material cells (:func:`lens_frame_positions`); the region is chosen
        there.
    area_weights
        Each cell's area where it is (the material cells' J_s in the lens frame): the fit
        weighs the cells by it, as one over an even grid there would; equal by default.
    """
    X, Y = np.meshgrid(x_m, y_m) if positions_m is None else positions_m
    sel = np.hypot(X - center_m[0], Y - center_m[1]) <= region * contact_radius_m
    sel &= pressure_Pa > 0
    (tau0, slope), C, source, n = _linear_law(sel, pressure_Pa, shear_x_Pa, region, covariance,
                                              support_mask, shear_sd_Pa, area_weights)
    sd0, sda = float(np.sqrt(C[0, 0])), float(np.sqrt(C[1, 1]))
    noise0 = noisea = None
    if noise_covariance is not None and covariance is not None:
        Cn = _linear_law(sel, pressure_Pa, shear_x_Pa, region, noise_covariance,
                         support_mask, None, area_weights)[1]
        noise0, noisea = float(np.sqrt(Cn[0, 0])), float(np.sqrt(Cn[1, 1]))
    return LocalFrictionLaw(tau0_Pa=float(tau0), slope=float(slope), tau0_sd_Pa=sd0,
                            slope_sd=sda, correlation=float(C[0, 1] / (sd0 * sda)),
                            z_uniform=float(slope / sda), z_amontons=float(tau0 / sd0),
                            n_cells=n, region_radius_m=region * contact_radius_m,
                            covariance_source=source, tau0_noise_sd_Pa=noise0,
                            slope_noise_sd=noisea)


def _linear_law(sel: NDArray[np.bool_], regressor: NDArray, shear_x_Pa: NDArray, region: float,
                covariance: Callable[[NDArray], NDArray] | None,
                support_mask: NDArray[np.bool_] | None,
                shear_sd_Pa: NDArray | None,
                area_weights: NDArray | None = None) -> tuple[NDArray, NDArray, str, int]:
    """Least squares τ = c0 + c1 r over the cells ``sel`` (τ = −shear_x, r the regressor),
    each cell weighed by its area (``area_weights``; equal by default): the coefficients,
    their covariance from the maps' posterior (or independent cells), its source and the
    number of cells."""
    n = int(sel.sum())
    if n < 3:
        raise ValueError(f"only {n} cells inside {region} × the contact radius: no fit")
    A = np.column_stack([np.ones(n), regressor[sel]])
    Aw = A if area_weights is None else A * area_weights[sel][:, None]
    M = np.linalg.solve(Aw.T @ A, Aw.T)  # (2, n): [c0, c1] = M τ
    coef = M @ (-shear_x_Pa[sel])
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
    return coef, C, source, n


@dataclass(frozen=True)
class SlidingGradient:
    """Fit τ = τ0 (1 + g x/a) of the shear opposing sliding along the sliding direction x.

    Attributes
    ----------
    gradient, gradient_sd
        g (dimensionless: the relative change of τ over one contact radius) and its sd from
        the maps' posterior (first order in the fit's two coefficients).
    gradient_noise_sd
        Its sd over the measurement noise alone (``None`` where not computed).
    tau0_Pa
        τ at the contact's centre, Pa.
    n_cells, region_radius_m, covariance_source
        As :class:`LocalFrictionLaw`.
    """

    gradient: float
    gradient_sd: float
    tau0_Pa: float
    n_cells: int
    region_radius_m: float
    covariance_source: str
    gradient_noise_sd: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def sliding_gradient(x_m: NDArray, y_m: NDArray, shear_x_Pa: NDArray, contact_radius_m: float,
                     *, region: float = 0.8,
                     covariance: Callable[[NDArray], NDArray] | None = None,
                     support_mask: NDArray[np.bool_] | None = None,
                     shear_sd_Pa: NDArray | None = None,
                     noise_covariance: Callable[[NDArray], NDArray] | None = None,
                     positions_m: tuple[NDArray, NDArray] | None = None,
                     area_weights: NDArray | None = None
                     ) -> SlidingGradient:
    """Least-squares τ = c0 + c1 x over the cells within ``region`` × a of the centre (the
    regularised map rolls off at the rim), g = c1 a / c0, with its sd by first-order
    propagation of the coefficients' covariance (as :func:`shear_pressure_law`; x and the
    region at ``positions_m``, the cells weighed by ``area_weights``, when given)."""
    X, Y = np.meshgrid(x_m, y_m) if positions_m is None else positions_m
    sel = np.hypot(X, Y) < region * contact_radius_m
    (c0, c1), C, source, n = _linear_law(sel, X, shear_x_Pa, region, covariance,
                                         support_mask, shear_sd_Pa, area_weights)
    a = contact_radius_m
    J = np.array([-c1 * a / c0**2, a / c0])  # ∂g/∂(c0, c1)
    noise = None
    if noise_covariance is not None and covariance is not None:
        Cn = _linear_law(sel, X, shear_x_Pa, region, noise_covariance, support_mask, None,
                         area_weights)[1]
        noise = float(np.sqrt(J @ Cn @ J))
    return SlidingGradient(gradient=float(c1 * a / c0), gradient_sd=float(np.sqrt(J @ C @ J)),
                           tau0_Pa=float(c0), n_cells=n, region_radius_m=region * a,
                           covariance_source=source, gradient_noise_sd=noise)


def lens_frame_positions(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray,
                         gauge_m: tuple[float, float]) -> tuple[NDArray, NDArray]:
    """Where the material cells at reference positions (x_m, y_m) are now, in the lens frame
    of the apex: ξ = X + u(X) − g, m, with ``gauge_m`` g the lens-frame position of the
    grid's origin less its displacement (the field's absolute rigid offset is not measured;
    :func:`~pipeline.inversion.maps.invert_displacement` takes g from the contact's edge).
    """
    X, Y = np.meshgrid(x_m, y_m)
    return X + ux_m - gauge_m[0], Y + uy_m - gauge_m[1]


def per_current_area(covariance: Callable[[NDArray], NDArray] | None, stretch: NDArray,
                     support_mask: NDArray[np.bool_]) -> Callable[[NDArray], NDArray] | None:
    """The covariance of the tractions per current area, t / J_s, from that of the tractions
    per reference area (``L ↦ L C Lᵀ`` over the support's cells; the stretch taken as
    known)."""
    if covariance is None:
        return None
    scale = 1.0 / stretch[support_mask]
    return lambda L: covariance(np.asarray(L) * scale[None, :])


def surface_stretch(x_m: NDArray, y_m: NDArray, ux_m: NDArray, uy_m: NDArray) -> NDArray:
    """The rubber surface's in-plane area stretch J_s = det(I + ∂u/∂X) of a dense lateral
    displacement field on a uniform grid (central differences; one-sided at the edges).

    u is the displacement of the material point whose reference position is X (the field
    is stationary in the lens frame in steady sliding, so ∂/∂X is the lens-frame gradient).
    J_s > 1: the surface is stretched; the out-of-plane tilt (∂u_z/∂X, a few 10⁻² under a
    lens) changes the area by its square and is left out.
    """
    d = float(x_m[1] - x_m[0])
    dux_dy, dux_dx = np.gradient(ux_m, d)
    duy_dy, duy_dx = np.gradient(uy_m, d)
    return (1 + dux_dx) * (1 + duy_dy) - dux_dy * duy_dx


@dataclass(frozen=True)
class StretchFrictionLaw:
    """Fit τ = τ1 + β (J_s − 1) of the shear stress opposing sliding against the surface's
    local area stretch (the explanation later offered for the gradient along sliding: the
    shear follows the rubber's stretch, not the pressure).

    Attributes
    ----------
    tau1_Pa, slope_Pa
        τ at J_s = 1 and β = dτ/dJ_s, Pa.
    tau1_sd_Pa, slope_sd_Pa
        Their sds (the maps' posterior; the stretch, a smooth functional of the fitted
        field, is taken as known).
    correlation
        Correlation of τ1 and β.
    z_slope
        β / sd(β): how many sds the data are from a stretch-independent shear.
    stretch_min, stretch_max
        The range of J_s over the cells fitted.
    n_cells, region_radius_m, covariance_source
        As :class:`LocalFrictionLaw`.
    """

    tau1_Pa: float
    slope_Pa: float
    tau1_sd_Pa: float
    slope_sd_Pa: float
    correlation: float
    z_slope: float
    stretch_min: float
    stretch_max: float
    n_cells: int
    region_radius_m: float
    covariance_source: str

    def to_dict(self) -> dict:
        return asdict(self)


def shear_stretch_law(x_m: NDArray, y_m: NDArray, shear_x_Pa: NDArray, stretch: NDArray,
                      contact_radius_m: float, *, region: float = 0.7,
                      covariance: Callable[[NDArray], NDArray] | None = None,
                      support_mask: NDArray[np.bool_] | None = None,
                      shear_sd_Pa: NDArray | None = None,
                      center_m: tuple[float, float] = (0.0, 0.0)) -> StretchFrictionLaw:
    """Least-squares τ = τ1 + β (J_s − 1) over the cells within ``region`` × the contact
    radius, as :func:`shear_pressure_law` with the surface stretch (:func:`surface_stretch`)
    in place of the pressure."""
    X, Y = np.meshgrid(x_m, y_m)
    sel = np.hypot(X - center_m[0], Y - center_m[1]) <= region * contact_radius_m
    sel &= np.isfinite(stretch)
    (tau1, slope), C, source, n = _linear_law(sel, stretch - 1.0, shear_x_Pa, region,
                                              covariance, support_mask, shear_sd_Pa)
    sd1, sds = float(np.sqrt(C[0, 0])), float(np.sqrt(C[1, 1]))
    return StretchFrictionLaw(tau1_Pa=float(tau1), slope_Pa=float(slope), tau1_sd_Pa=sd1,
                              slope_sd_Pa=sds, correlation=float(C[0, 1] / (sd1 * sds)),
                              z_slope=float(slope / sds),
                              stretch_min=float(stretch[sel].min()),
                              stretch_max=float(stretch[sel].max()), n_cells=n,
                              region_radius_m=region * contact_radius_m,
                              covariance_source=source)


@dataclass(frozen=True)
class AverageFriction:
    """τ̄ = F_T / A of one experiment, with its pieces and their uncertainties (SI).

    Attributes
    ----------
    tangential_force_N, tangential_force_sd_N
        Friction force over the steady plateau and the uncertainty of its mean (standard
        error ⊕ calibration).
    tangential_force_spread_N
        Standard deviation of the force over the plateau (stick-slip shows here).
    normal_force_N
        Mean normal force over the plateau.
    window_s
        The steady window used.
    area_m2, area_sd_m2, area_source
        The contact area, its uncertainty and where it comes from.
    tau_mean_Pa, tau_mean_sd_Pa
        τ̄ and its uncertainty.
    tau_mean_independent_sd_Pa
        The part of ``tau_mean_sd_Pa`` independent between experiments on one rubber and
        sensor: the friction force's standard error, and the area's error — measured in the
        images, or for a Hertz area the error of the measured load it is computed at.  The
        rest — the sensor's calibration and, for a Hertz area, the modulus — is common to
        them: it cancels in a ratio of two such experiments at one load and scales a series
        as a whole.
    checks
        Other estimates of the area (m²): ``images``, ``hertz``, ``pressure_map``; and τ̄ from
        the shear map (mean of −shear_x over the contact), Pa.
    warnings
        The plateau's doubts and disagreements between the areas.
    """

    tangential_force_N: float
    tangential_force_sd_N: float
    tangential_force_spread_N: float
    normal_force_N: float
    window_s: tuple[float, float]
    area_m2: float
    area_sd_m2: float
    area_source: str
    tau_mean_Pa: float
    tau_mean_sd_Pa: float
    checks: dict
    warnings: list
    tau_mean_independent_sd_Pa: float = float("nan")

    def to_dict(self) -> dict:
        return asdict(self)


def average_friction(force_log, *, lens_radius_m: float, youngs_modulus_Pa: float,
                     poisson_ratio: float, steady_tolerance: float = 0.002,
                     force_relative_sd: float = 0.005, image_area=None,
                     stress=None) -> AverageFriction:
    """τ̄ = F_T/A over steady sliding.

    Parameters
    ----------
    force_log : pipeline.forcelog.ForceLog
        The force log.
    lens_radius_m, youngs_modulus_Pa, poisson_ratio
        For the Hertz area at the measured load.
    steady_tolerance
        Band around the friction plateau that counts as steady.
    force_relative_sd
        Calibration uncertainty of the force sensor, relative.
    image_area : pipeline.imaging.contact_area.ContactArea, optional
        The contact measured in the images; used when visible.
    stress : pipeline.inversion.StressMap, optional
        The stress maps: their contact mask's area and mean shear are reported as checks.
    """
    from pipeline.forcelog import steady_forces
    from pipeline.mechanics.hertz import hertz_sphere

    sf = steady_forces(force_log, steady_tolerance, force_relative_sd)
    F, F_sd, N = sf.tangential_force_N, sf.tangential_force_sd_N, sf.normal_force_N
    warnings = [sf.warning] if sf.warning else []
    hz = hertz_sphere(N, lens_radius_m, youngs_modulus_Pa, poisson_ratio)
    a_hz = float(np.pi * hz.radius_m**2)
    checks: dict = {"hertz_m2": a_hz, "hertz_radius_m": hz.radius_m}
    if image_area is not None:
        checks["images_m2"] = image_area.area_m2 if image_area.visible else None
        checks["images_contrast"] = image_area.contrast
    if stress is not None:
        d = float(stress.x_m[1] - stress.x_m[0])
        checks["pressure_map_m2"] = float(stress.contact_mask.sum() * d * d)
        checks["shear_map_tau_Pa"] = float(np.mean(-stress.shear_x_Pa[stress.contact_mask]))
    if image_area is not None and image_area.visible:
        A = image_area.area_m2
        A_sd = float(2 * np.pi * image_area.radius_m * image_area.radius_sd_m)
        source = "images (contact shading)"
        if abs(A / a_hz - 1) > 0.1:
            warnings.append(f"the contact area in the images ({A:.4g} m²) differs from "
                            f"Hertz's at the measured load ({a_hz:.4g} m²) by "
                            f"{100 * (A / a_hz - 1):+.0f} %")
    else:
        A = a_hz
        # Hertz: A ∝ (F R / E*)^(2/3); E is the weakest link: 5 % on E gives 3.3 % on A
        A_sd = 0.033 * A
        source = ("Hertz at the measured load (the contact is not visible in the images; "
                  "E taken as 5 % uncertain)")
    tau = F / A
    # a measured area's error is this experiment's own; Hertz's modulus error is shared with
    # the series, but its load is this run's measured mean, whose noise is its own
    # (A ∝ N^(2/3))
    if image_area is not None and image_area.visible:
        load_term, own_area = 0.0, A_sd / A
    else:
        se_n = sf.normal_force_se_N if np.isfinite(sf.normal_force_se_N) else 0.0
        load_term = own_area = (2 / 3) * se_n / N
    rel = np.sqrt((F_sd / F) ** 2 + (A_sd / A) ** 2 + load_term**2) if F else np.nan
    tau_sd = float(abs(tau) * rel)
    tau_ind = (float(abs(tau) * np.hypot(sf.tangential_force_se_N / F, own_area)) if F
               else float("nan"))
    return AverageFriction(F, F_sd, sf.tangential_force_spread_N, N, sf.window_s, float(A),
                           float(A_sd), source, float(tau), tau_sd, checks, warnings, tau_ind)


def series_errors(friction_records: list[dict]) -> tuple[np.ndarray, float]:
    """Split the sds of a series of τ̄ into each run's own part and the part common to all.

    Parameters
    ----------
    friction_records
        Each run's friction record (``friction.json`` or its summary): ``tau_mean_Pa``,
        ``tau_mean_sd_Pa``, ``tau_mean_independent_sd_Pa``, ``area_source``.

    Returns
    -------
    tau : ndarray (n, 3)
        τ̄, its sd and its independent sd, Pa, per run.
    common_relative_sd : float
        The relative sd common to the runs (calibration, the modulus behind a Hertz area): it
        scales the series as a whole, so it adds to a fitted slope as ``common × slope`` and
        cancels in a ratio.  0 where nothing can be taken as shared — the runs' areas have
        different sources, or a run lacks its independent part (made before it was recorded)
        —, and then each run's whole sd is its own.
    """
    tau = np.array([(float(f["tau_mean_Pa"]), float(f["tau_mean_sd_Pa"]),
                     float(f.get("tau_mean_independent_sd_Pa", np.nan)))
                    for f in friction_records])
    sources = {f.get("area_source") for f in friction_records}
    if len(sources) != 1 or not np.all(np.isfinite(tau[:, 2])):
        tau[:, 2] = tau[:, 1]
        return tau, 0.0
    common = np.sqrt(np.maximum(tau[:, 1] ** 2 - tau[:, 2] ** 2, 0.0)) / np.abs(tau[:, 0])
    return tau, float(np.max(common))


# --- the friction stage: its adapter for pipeline.run (settings, inputs, run) ---------------------


@dataclass(frozen=True, kw_only=True)
class FrictionSummary(StageSummary):
    """The friction stage's record: τ̄ = F_T/A with its sd, the force, the area and checks."""

    stage: ClassVar[str] = "friction"
    tau_mean_Pa: float
    tau_mean_sd_Pa: float
    tangential_force_N: float
    tangential_force_sd_N: float
    window_s: list
    area_m2: float
    area_source: str
    checks: dict
    # runs made before it was recorded lack it: NaN, not a claim of zero
    tau_mean_independent_sd_Pa: float = float("nan")

    @property
    def error(self) -> Any:
        return {"tau_mean_sd_Pa": self.tau_mean_sd_Pa}


SUMMARY = FrictionSummary


def stage_settings(scene) -> dict:
    """What τ̄ depends on: the lens, the block, the camera, the markers, the plateau's
    tolerance and the force's relative sd."""
    d = scene.section_dict("lens", "substrate", "camera", "markers")
    d["steady_tolerance"] = scene.displacement.steady_tolerance
    d["force_relative_sd"] = scene.inversion.force_relative_sd
    return d


def stage_inputs(scene, run_dir) -> dict:
    """The recording (stack, reference, force log) and the stress maps."""
    from pipeline.layout import RunLayout

    lay = RunLayout(run_dir)
    return {**lay.experiment_inputs(scene), "stress": lay.file("invert", "stress.npz")}


def _apex_check(area, inversion_json: Path) -> dict | None:
    """The contact zone's centre in the images against the apex the invert stage located
    from the field: two independent measurements of one point (``None`` when the zone is not
    visible or the apex was not located)."""
    import json

    if not area.visible or not inversion_json.exists():
        return None
    info = json.loads(inversion_json.read_text(encoding="utf-8"))
    field, field_sd = info.get("contact_center_m"), info.get("contact_center_sd_m")
    if field is None or field_sd is None:
        return None
    diff = np.subtract(area.center_m, field)
    sd = np.hypot(area.center_sd_m, field_sd)
    return {"images_m": list(area.center_m), "field_m": list(field),
            "difference_m": diff.tolist(), "z": (diff / sd).tolist()}


def run_stage(scene, out, inputs: dict, progress: bool) -> FrictionSummary:
    """τ̄ = F_T/A with the contact area from the images; ``friction.json``."""
    from pipeline.errors import InputError
    from pipeline.forcelog import read_checked_log
    from pipeline.imaging.camera import CameraGeometry
    from pipeline.imaging.contact_area import measure_contact_area
    from pipeline.imaging.stack import open_stack
    from pipeline.inversion import StressMap
    from pipeline.io import AtomicDir, dumps_json

    if "force_log" not in inputs:
        raise InputError(f"{scene.path}: the friction stage needs a force log ([inputs] "
                         "force_log): τ̄ = F_T/A is the measured force over the area")
    cam = CameraGeometry.from_scene(scene)
    stress = StressMap.load(inputs["stress"])
    log = read_checked_log(scene, inputs["force_log"])[0]
    ref = open_stack(inputs["reference"]).first()
    cx, cy = (float(v) for v in cam.to_px(np.zeros(2)))  # the lens-frame origin, px
    stack = open_stack(inputs["stack"])
    area = measure_contact_area(iter(stack), ref, cam.pixel_size_m,
                                (cx, cy), scene.markers.diameter_m / cam.pixel_size_m,
                                guess_radius_m=float(np.sqrt(stress.contact_mask.sum() / np.pi)
                                                     * (stress.x_m[1] - stress.x_m[0])),
                                n_frames=stack.n_frames)
    res = average_friction(log, lens_radius_m=scene.lens.radius_m,
                           youngs_modulus_Pa=scene.substrate.youngs_modulus_Pa,
                           poisson_ratio=scene.substrate.poisson_ratio,
                           steady_tolerance=scene.displacement.steady_tolerance,
                           force_relative_sd=scene.inversion.force_relative_sd,
                           image_area=area, stress=stress)
    summary = {**res.to_dict(), "image_contact": area.to_dict(),
               "apex_check": _apex_check(area, Path(inputs["stress"]).with_name("inversion.json"))}
    with AtomicDir(out) as tmp:
        with open(tmp.path("friction.json"), "w", encoding="utf-8") as f:
            f.write(dumps_json({**summary, "effects": scene.resolved_effects()}))
    return FrictionSummary.produced(summary)


__all__ = ["AverageFriction", "LocalFrictionLaw", "SlidingGradient", "StretchFrictionLaw",
           "average_friction",
           "series_errors", "shear_pressure_law", "shear_stretch_law", "sliding_gradient",
           "surface_stretch"]
