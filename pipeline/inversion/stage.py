"""The ``invert`` stage: a scene's displacement field (and force log) into its stress maps — the
measured load, the plausibility checks, and the adapter :mod:`pipeline.run` calls."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from pipeline.errors import InputError
from pipeline.inversion.locate import edge_visible, locate_contact
from pipeline.inversion.maps import StressMap, invert_displacement
from pipeline.presets import PRESETS
from pipeline.records import StageSummary, columns

#: Below this fraction of the field's typical σ the free sides' varying part changes nothing a
#: reader could see, and the run says the effect could be left out.
NEGLIGIBLE_SIDES = 0.2


def memory_estimate(scene):
    """Peak working memory of :func:`invert_scene`, from the scene alone (an
    :class:`~pipeline.budget.Estimate`).

    The traction grid covers the camera field at the preset's cell (``[displacement]
    grid_m`` × factor); the cell kernel holds 9 components per offset of that grid and the
    FFT operator its transforms (counted as in the synthesis, 250 B per offset); with
    ``finite_thickness`` the Hankel table grows as the field over the thickness.
    """
    import math

    from pipeline.budget import Estimate
    from pipeline.synth import HANKEL_BYTES, OFFSET_BYTES

    cam, sub = scene.camera, scene.substrate
    cell = scene.displacement.grid_m * PRESETS[scene.info.preset].traction_factor
    nx = cam.width_px * cam.pixel_size_m / cell
    ny = cam.height_px * cam.pixel_size_m / cell
    parts = {"kernel": (2 * nx) * (2 * ny) * OFFSET_BYTES}
    driver = (f"[displacement] grid_m = {scene.displacement.grid_m:g} over a field of "
              f"{cam.width_px} × {cam.height_px} px")
    if scene.has("finite_thickness"):
        r_max = math.hypot(nx, ny) * cell
        parts["hankel"] = max(2001.0, 200.0 * r_max / sub.thickness_m) * HANKEL_BYTES
        if parts["hankel"] > parts["kernel"]:
            driver = (f"[substrate] thickness_m = {sub.thickness_m:g} with finite_thickness "
                      f"(a field of {r_max:.3g} m over the layer)")
    if scene.has("large_strain") or scene.has("finite_block"):
        from pipeline.mechanics.finite_block import memory_estimate as fb_estimate
        from pipeline.mechanics.hertz import hertz_sphere
        from pipeline.mechanics.hyperelastic import memory_estimate as fe_estimate
        from pipeline.mechanics.layer import Block

        a = hertz_sphere(scene.lens.normal_force_N, scene.lens.radius_m, sub.youngs_modulus_Pa,
                         sub.poisson_ratio).radius_m
        for name, estimate in (("large_strain", fe_estimate), ("finite_block", fb_estimate)):
            if scene.has(name):
                fe = estimate(Block.of_substrate(sub),
                              **scene.params(name).mesh(a, "invert", scene.path))
                if fe.bytes > max(parts.values()):
                    driver = fe.driver if fe.driver.startswith(name) else \
                        f"{name}'s mesh: {fe.driver}"
                parts[name] = fe.bytes
    return Estimate("invert", max(parts.values()), driver)


@dataclass(frozen=True)
class MeasuredLoad:
    """Forces the inversion uses: the normal load and the friction force on the rubber.

    ``source`` says where they come from: ``force log`` (the steady plateau) or ``scene``
    (``[lens] normal_force_N``; no friction force)."""

    normal_force_N: float
    friction_force_N: float | None
    friction_force_sd_N: float | None
    source: str
    window_s: tuple[float, float] | None = None
    warning: str | None = None


def measured_load(force_log, scene_normal_force_N: float, steady_tolerance: float,
                  relative_sd: float) -> MeasuredLoad:
    """The loads of steady sliding from a force log (or the scene's load without one).

    The friction force acting on the rubber is −F_T x̂ (the rubber moves towards +x); its
    uncertainty combines the standard error of the plateau mean and a relative calibration
    uncertainty.
    """
    from pipeline.forcelog import steady_forces

    if force_log is None:
        return MeasuredLoad(scene_normal_force_N, None, None, "scene")
    f = steady_forces(force_log, steady_tolerance, relative_sd)
    if not f.normal_force_N > 0:
        raise InputError(f"{force_log.path}: the normal force over steady sliding is "
                         f"{f.normal_force_N:g} N; expected a positive load")
    return MeasuredLoad(f.normal_force_N, -f.tangential_force_N, f.tangential_force_sd_N,
                        "force log", f.window_s, f.warning)


def invert_scene(scene, field, force_log=None,
                 field_source: str = "displacement field") -> StressMap:
    """The ``invert`` stage: a scene's displacement field into its stress maps.

    Parameters
    ----------
    scene : pipeline.scene.Scene
        Lens, rubber, effects (``finite_thickness`` selects the bonded-layer operator), the
        accuracy preset and the ``[inversion]`` settings.
    field : pipeline.displacement.DisplacementField
        The steady displacement field.
    force_log : pipeline.forcelog.ForceLog, optional
        The measured loads; without one the scene's normal force is used and the net shear
        is left free.
    field_source
        Where the field comes from (its file), named when it is refused as implausible.
    """
    from pipeline.mechanics.hertz import hertz_sphere

    st = scene.inversion
    sub = scene.substrate
    load = measured_load(force_log, scene.lens.normal_force_N,
                         scene.displacement.steady_tolerance, st.force_relative_sd)
    if st.contact_radius_m is not None:
        a, a_src = st.contact_radius_m, "[inversion] contact_radius_m"
    else:
        a = hertz_sphere(load.normal_force_N, scene.lens.radius_m, sub.youngs_modulus_Pa,
                         sub.poisson_ratio).radius_m
        a_src = f"Hertz radius at {load.normal_force_N:.4g} N ({load.source})"
    from pipeline.displacement import check_plausible

    check_plausible(field, pitch_m=scene.markers.pitch_m, contact_radius_m=a,
                    source=field_source)
    if load.friction_force_N is not None:
        _check_field_sign(field, a, load, field_source)
    use_force = st.use_force_log and load.friction_force_N is not None
    cfg = PRESETS[scene.info.preset]
    thickness = sub.thickness_m if scene.has("finite_thickness") else None
    at_samples = None
    if st.data_positions == "samples" and cfg.inversion_method == "krylov":
        at_samples = field.at_samples()
    location, center, c_src = None, (0.0, 0.0), "the field's origin (draft does not locate)"
    origin: tuple[float, float] | None = None  # the maps' origin, where not the apex
    if st.contact_center_m is not None:
        center, c_src = tuple(st.contact_center_m), "[inversion] contact_center_m"
    elif cfg.inversion_method == "krylov":
        if not edge_visible(field.x_m, field.y_m, field.ux_m, field.uy_m, a):
            c_src = "the field's origin (the field does not show the contact's edge all round)"
        else:
            location = locate_contact(
                field.x_m, field.y_m, field.ux_m, field.uy_m, field.sigma_m, radius_guess_m=a,
                youngs_modulus_Pa=sub.youngs_modulus_Pa, poisson_ratio=sub.poisson_ratio,
                thickness_m=thickness, factor=cfg.traction_factor, margin_m=st.margin_m,
                prior=st.prior, correlation_length_m=correlation_length(scene),
                tol=cfg.inversion_tol, at_samples=at_samples, shared=field.track_errors(),
                lens_frame_loads=scene.has("lens_frame_loads"),
                lens_normal=((scene.lens.radius_m, load.normal_force_N)
                             if scene.has("lens_normal_pressure") else None))
            center, c_src = location.center_m, "located from the shear map's edge"
            if location.lens_frame is not None:
                # the apex is where the lens is; the maps (material points) are centred on
                # the material contact, the disc's edge carried back to the material points
                origin = tuple(location.lens_frame["material_center_m"])
                c_src += " where the rubber is (lens_frame_loads)"
            if location.radius_determined and st.contact_radius_m is None:
                a, a_src = location.radius_m, (f"the shear map's edge (located; {a_src}: "
                                               f"{a:.4g} m)")
    lens_apex = None if origin is None else (center[0] - origin[0], center[1] - origin[1])
    origin = center if origin is None else origin
    # the block's corrections (finite strain, free sides): finite-element models on the
    # field's nodes in the apex's frame, iterated with the maps (the Krylov path's)
    block_models: dict[str, Any] = {}
    if cfg.inversion_method == "krylov":
        from pipeline.inversion.finite_block import FiniteBlockModel
        from pipeline.inversion.large_strain import LargeStrainModel
        from pipeline.mechanics.layer import Block

        for name, model in (("large_strain", LargeStrainModel),
                            ("finite_block", FiniteBlockModel)):
            if not scene.has(name):
                continue
            mesh = scene.params(name).mesh(a, "invert", scene.path)
            try:
                block_models[name] = model(Block.of_substrate(sub), mesh,
                                           field.x_m - origin[0], field.y_m - origin[1])
            except InputError as e:
                raise InputError(f"{scene.path}: {e}") from e
    # every map in the lens frame of the apex (of the material contact's centre when the
    # loads act where the rubber is)
    out = invert_displacement(
        field.x_m - origin[0], field.y_m - origin[1], field.ux_m, field.uy_m, field.sigma_m,
        lens_radius_m=scene.lens.radius_m, normal_force_N=load.normal_force_N,
        youngs_modulus_Pa=sub.youngs_modulus_Pa, poisson_ratio=sub.poisson_ratio,
        contact_radius_m=a, margin_m=st.margin_m, factor=cfg.traction_factor,
        method=cfg.inversion_method,
        thickness_m=thickness,
        friction_force_N=(load.friction_force_N, None) if use_force else None,
        friction_force_sd_N=load.friction_force_sd_N if use_force else 0.01,
        tol=cfg.inversion_tol, prior=st.prior,
        correlation_length_m=correlation_length(scene), trend=st.trend,
        large_strain=block_models.get("large_strain"),
        finite_block=block_models.get("finite_block"), at_samples=at_samples,
        shared=field.track_errors(), lens_frame_loads=scene.has("lens_frame_loads"),
        lens_frame_apex_m=lens_apex, lens_normal_pressure=scene.has("lens_normal_pressure"))
    info = dict(out.info)
    info.update({"preset": scene.info.preset, "contact_radius_source": a_src,
                 "contact_center_m": list(center), "contact_center_source": c_src,
                 "maps_origin_m": list(origin),
                 "contact_center_sd_m": None if location is None
                 else list(location.center_sd_m),
                 "contact_location": None if location is None else location.to_dict(),
                 "normal_force_N": load.normal_force_N, "load_source": load.source,
                 "steady_window_s": load.window_s,
                 "measured_friction_force_N": load.friction_force_N,
                 "measured_friction_force_sd_N": load.friction_force_sd_N,
                 "force_constraint": use_force})
    if load.warning:
        info["warnings"] = [*info["warnings"], f"force log: {load.warning}"]
    if scene.has("large_strain") and "large_strain" not in block_models:
        info["warnings"] = [*info["warnings"], (
            f"large_strain: the {scene.info.preset} preset's Fourier path is linear; the "
            "maps carry the finite-strain model error (the standard and fine presets take it "
            "off)")]
    fb = info.get("finite_block")
    if fb and fb.get("solves"):
        varying = fb["solves"][-1]["max_abs_varying_m"]
        noise = float(np.nanmedian(np.where(np.isfinite(field.sigma_m), field.sigma_m, np.nan)))
        if varying < NEGLIGIBLE_SIDES * noise:
            info["warnings"] = [*info["warnings"], (
                f"finite_block: the block's free sides change the field by at most "
                f"{varying:.3g} m beyond a rigid shift, under {NEGLIGIBLE_SIDES:g} of its typical "
                f"σ ({noise:.3g} m): the bonded layer alone would give the same maps, without "
                f"the {fb['build_s'] + sum(c['solve_s'] for c in fb['solves']):.3g} s of finite "
                "elements")]
    if scene.has("finite_block") and "finite_block" not in block_models:
        info["warnings"] = [*info["warnings"], (
            f"finite_block: the {scene.info.preset} preset's Fourier path has no outer loop; "
            "the maps carry the free sides' model error (the standard and fine presets take "
            "it off)")]
    if st.correlation_length_m is not None and (st.prior != "smooth"
                                                or cfg.inversion_method != "krylov"):
        used = "the draft Fourier path" if cfg.inversion_method != "krylov" \
            else f"prior = {st.prior!r}"
        info["warnings"] = [*info["warnings"], (
            "[inversion] correlation_length_m is ignored: it is the smooth prior's, and this "
            f"run uses {used}")]
    if st.data_positions == "samples" and cfg.inversion_method == "krylov" \
            and at_samples is None:
        info["warnings"] = [*info["warnings"], (
            f"{field_source} does not say where its samples lie (written before "
            "sample_offset_m): the field is fitted at the cell centres, whose values are "
            "~1 µm off within ~40 µm of a sharp shear edge — run the displacement stage again")]
    if load.friction_force_N is not None:
        _check_force_balance(info, load, field_source)
    return StressMap(**{**{k: getattr(out, k) for k in columns(StressMap)},
                        "info": info})


def correlation_length(scene) -> float:
    """The smooth prior's ℓ, m: ``[inversion] correlation_length_m``, or a quarter of the
    marker pitch.  Marker tracks lie a pitch apart and the field has no data between them; at
    pitch/4 the stripes between tracks go (0.7 % spread over r < 0.7a on smooth_uniform's own
    images, 7 % with the identity prior), while at pitch/2 the sample's uniform shear reads
    as a pressure-dependent one at 8 sd (README, "Benchmarks": the priors on the samples)."""
    st = scene.inversion
    return st.correlation_length_m if st.correlation_length_m is not None \
        else 0.25 * scene.markers.pitch_m


def _check_field_sign(field, contact_radius_m: float, load: MeasuredLoad,
                      source: str) -> None:
    """With a force log the field is measured against the stage (the rigid block), so under
    the lens the rubber's surface is dragged along the friction force: u_x has its sign.  A
    median u_x inside the contact of the other sign, beyond 5 median standard errors, is a
    flipped field (an error: the maps would be the mirror of the truth)."""
    X, Y = np.meshgrid(field.x_m, field.y_m)
    inside = field.mask & (np.hypot(X, Y) < contact_radius_m)
    if inside.sum() < 5:
        return
    ux = float(np.median(field.ux_m[inside]))
    sd = float(np.median(field.sigma_m[inside]))
    if ux * load.friction_force_N < 0 and abs(ux) > 5 * sd:
        raise InputError(
            f"{source}: inside the contact the median u_x is {ux:+.3g} m, against the force "
            f"log's friction force on the rubber ({load.friction_force_N:+.4g} N): the field's "
            "sign is flipped (u is the marker's image position minus its reference, lens "
            "frame, the rubber sliding towards +x)")


def _check_force_balance(info: dict, load: MeasuredLoad, source: str) -> None:
    """The maps' net shear against the force log's friction force.

    The draft path restores the measured force by a uniform correction, so the field's own
    force is the maps' minus that correction.  Opposite signs beyond 5 sd are a flipped field
    (an error: every map would be the mirror of the truth); a disagreement beyond 5 sd and
    10 % is a loud warning (the modulus, the contact or the field's calibration is off).
    """
    F_maps = float(info["friction_force_N"][0])
    F_field = F_maps - float((info.get("force_correction_N") or [0.0])[0])
    F_log, sd = float(load.friction_force_N), float(load.friction_force_sd_N)
    if F_field * F_log < 0 and abs(F_field) > 5 * sd:
        c = info.get("contact_center_m") or (0.0, 0.0)
        raise InputError(
            f"{source}: the field's shear pushes the rubber with {F_field:+.4g} N where the "
            f"force log's friction force is {F_log:+.4g} ± {sd:.2g} N: either the field's sign "
            "is flipped (u is the marker's image position minus its reference, lens frame, the "
            "rubber sliding towards +x) or the contact is not where the maps put it (apex "
            f"({c[0]:.3g}, {c[1]:.3g}) m: {info.get('contact_center_source', 'the origin')}; "
            f"radius {info['contact_radius_m']:.4g} m: {info.get('contact_radius_source')})")
    if abs(F_field - F_log) > max(5 * sd, 0.1 * abs(F_log)):
        info["warnings"] = [*info["warnings"], (
            f"the field's net shear ({F_field:+.4g} N) disagrees with the force log's "
            f"friction force ({F_log:+.4g} ± {sd:.2g} N) by "
            f"{100 * (F_field / F_log - 1):+.0f} %: check [substrate] youngs_modulus_Pa, the "
            "contact and the field's calibration")]


# --- the invert stage: its adapter for pipeline.run (settings, inputs, run) -----------------------


@dataclass(frozen=True, kw_only=True)
class InvertSummary(StageSummary):
    """The invert stage's record: the method, the λ rule, the fit, the local law."""

    stage: ClassVar[str] = "invert"
    method: str
    lambda_rule: str
    converged: bool
    iterations: int
    contact_radius_m: float
    chi2_per_datum: float | None = None  # the Krylov path's; the draft Fourier path has none
    shear_pressure_law: dict | None = None
    shear_stretch_law: dict | None = None  # the Krylov path's; τ against the surface stretch
    contact_center_m: list | None = None  # the apex in the field's frame, m
    contact_center_sd_m: list | None = None  # its sd when located from the field, m

    @property
    def error(self) -> Any:
        if self.chi2_per_datum is None:
            return {"lambda_rule": self.lambda_rule}
        return {"chi2_per_datum": self.chi2_per_datum}


SUMMARY = InvertSummary


def stage_settings(scene) -> dict:
    """What the maps depend on: ``[inversion]``, the lens, the block, the preset, the
    plateau's tolerance and the effects the inversion models (the layer, the free sides,
    finite strain) with their parameters."""
    from pipeline.effects import CATALOGUE

    d = scene.section_dict("inversion", "lens", "substrate")
    d["preset"] = scene.info.preset
    d["steady_tolerance"] = scene.displacement.steady_tolerance
    d["finite_thickness"] = scene.has("finite_thickness")
    # an experiment's field does not change when an effect is added to its scene: the
    # effects the inversion models are its settings, or a cached map would stand
    d["effects"] = [e for e in scene.resolved_effects()
                    if "invert" in CATALOGUE[e["name"]].implemented_in]
    return d


def stage_inputs(scene, run_dir) -> dict:
    """The displacement field and, where there is one, the force log."""
    from pipeline.layout import RunLayout

    lay = RunLayout(run_dir)
    out = {"displacement": lay.file("displacement", "displacement.npz")}
    log = lay.experiment_inputs(scene).get("force_log")
    if log is not None:
        out["force_log"] = log
    return out


def run_stage(scene, out, inputs: dict, progress: bool) -> InvertSummary:
    """Invert the field into ``stress.npz`` and ``inversion.json``."""
    from pipeline.displacement import DisplacementField
    from pipeline.forcelog import read_checked_log

    field = DisplacementField.load(inputs["displacement"])
    log = read_checked_log(scene, inputs["force_log"])[0] if "force_log" in inputs else None
    stress = invert_scene(scene, field, log, field_source=str(inputs["displacement"]))
    stress.write(out, effects=scene.resolved_effects())
    return InvertSummary.produced(stress.info)
