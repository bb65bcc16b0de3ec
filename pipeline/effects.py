"""The catalogue of effects a scene can name, with their parameters.

A scene lists the physical and imaging effects it calls for in ``[scene] effects``; a stage
simulates an effect only when it is in that list, so an effect the scene does not name costs
nothing.  An effect's parameters go in an optional table ``[effect.<name>]`` (defaults below).
The resolved list (names and parameters) is written into every output.

Each effect declares where it acts (:data:`SITES`: the timeline, the marker sites, the
background, the optics, the sensor noise, the force log, the layer model, the contact model);
the stages that implement it follow from that.  A stage applies, at each of its places, the
named effects that act there (:func:`acting_on`); the synthetic stage's functions for them are
registered by name in :data:`pipeline.synth.EFFECTS`.  Names that the project knows but no
stage implements yet are rejected with that explanation rather than silently ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import InputError
from pipeline.schema import between, fraction, non_negative, positive, spec


@dataclass(frozen=True)
class NoParameters:
    """The effect takes no parameters."""


@dataclass(frozen=True)
class FiniteThickness:
    """Bonded layer of ``[substrate] thickness_m`` on a rigid base instead of a half-space."""


@dataclass(frozen=True)
class LensFrameLoads:
    """The lens presses and drags the rubber where the rubber is: a material point at
    reference position X, now at x = X + u(X), carries the lens-frame loads t(x) J_s(X) per
    reference area (J_s = det(I + ∂u/∂X) the surface's area stretch) — not t(X).  At the
    seed's contact the contact sits ~0.46 mm downstream in material coordinates, distorted
    by ~7 µm rms beyond that shift, and a uniform lens-frame shear reads as a gradient
    g ≈ +0.15 per reference area.  The synthesis solves the fixed point u = K t(X + u) J_s
    (with ``large_strain`` or ``finite_block``, u = K t + C(t) with the block's correction C
    at the same placed loads); the inversion states the friction law and the gradient in the
    lens frame, from the fitted field, and gives the block's models the lens's pressure
    where the rubber is."""

    tolerance_m: float = spec("rms change of the synthesis's surface displacement between "
                              "fixed-point steps at which it stops", positive, "m",
                              default=1e-8)
    max_steps: int = spec("the synthesis's fixed point's most steps", positive, default=100)


@dataclass(frozen=True)
class LensNormalPressure:
    """The lens presses along its own normal, not along −z: a frictionless lens's pressure
    p on the rubber has the lateral part p ξ/R, ξ the lateral position from the apex on a
    lens of radius R (the sphere's normal is (ξ, −√(R² − ξ²))/R), radially outward.  In
    linear theory that part is second order; at the seed's contact (a/R = 0.155) it reaches
    0.024 MPa, moves the surface by 7.8 µm, and read as friction it is a gradient along
    sliding of −0.10.  The synthesis adds its displacement to the pressure's; the inversion
    takes it off with the lens's pressure, so the shear maps are the friction (tangential to
    the lens).  The vertical part p √(1 − ξ²/R²) is taken as p (1.2 % at the edge)."""


@dataclass(frozen=True)
class BlockMesh:
    """The finite-element mesh of the block about the contact that an effect's correction is
    solved on (the fields ``large_strain`` and ``finite_block`` share)."""

    fine_cell_m: float | None = spec("the inversion's finite-element cell under the contact; "
                                     "default a/2", positive, "m", default=None)
    fine_extent_m: float | None = spec("half-width of the finely meshed region about the apex; "
                                       "default 2a", positive, "m", default=None)
    growth: float = spec("size ratio of neighbouring cells beyond the fine region",
                         between(1.0, 3.0, lo_open=True), default=2.0)
    synth_refinement: float = spec("how many times finer the synthesis meshes than the "
                                   "inversion (its data are then no inverse crime)",
                                   between(1.0, 4.0), default=1.5)

    #: The coarsest fine cell accepted, over the contact radius: at a/2 the correction is
    #: within 2 % of a mesh 1.4 times finer at the apex (analyses/large_strain_mesh.py);
    #: coarser than a/1.5 the contact spans fewer than three cells and Δ is not resolved.
    COARSEST_CELL = 1 / 1.5

    def _cell_and_extent(self, contact_radius_m: float, stage: str, source: object,
                         effect: str) -> tuple[float, float]:
        """The fine cell (the synthesis's ``synth_refinement`` times finer) and the fine
        region's half-width, m, checked against the contact.

        Raises
        ------
        InputError
            A ``fine_cell_m`` coarser than :attr:`COARSEST_CELL` × the radius (a mesh that
            does not resolve the contact; a value in mm or µm read as m is one), or a
            ``fine_extent_m`` smaller than the radius (the fine region does not cover the
            contact); ``source`` (the scene's file) is named.
        """
        a = contact_radius_m
        if self.fine_cell_m is not None and self.fine_cell_m > self.COARSEST_CELL * a:
            raise InputError(
                f"{source}: [effect.{effect}] fine_cell_m = {self.fine_cell_m:.4g} m does "
                f"not resolve the contact of radius a = {a:.4g} m: at most "
                f"a/1.5 = {self.COARSEST_CELL * a:.4g} m (the default is a/2; the value is in "
                "metres)")
        if self.fine_extent_m is not None and self.fine_extent_m < a:
            raise InputError(
                f"{source}: [effect.{effect}] fine_extent_m = {self.fine_extent_m:.4g} m "
                f"is smaller than the contact radius a = {a:.4g} m: the fine region must "
                "cover the contact (the default is 2a; the value is in metres)")
        cell = self.fine_cell_m if self.fine_cell_m is not None else a / 2
        if stage == "synth":
            cell /= self.synth_refinement
        extent = self.fine_extent_m if self.fine_extent_m is not None else 2 * a
        return cell, extent


@dataclass(frozen=True)
class LargeStrain(BlockMesh):
    """Finite strain in the block: an incompressible neo-Hookean block of ``[substrate]
    length_m × width_m × thickness_m`` (base bonded, sides free) under the contact's dead
    tractions.  What it does beyond the linear block on one finite-element mesh is added to
    the analytic field by the synthesis, and taken off the measured field by the inversion,
    iterated with the maps; the synthesis meshes ``synth_refinement`` times finer."""

    edge_halvings: int = spec("how many times the cell halves about the contact's edge, "
                              "where a shear that steps to zero concentrates Δ's error "
                              "(2: the τ–p slope unbiased at the seed's contact)",
                              between(0, 4), default=2)

    def mesh(self, contact_radius_m: float, stage: str,
             source: object = "the scene") -> dict:
        """The mesh of the ``stage`` ("synth" or "invert") for a contact of radius
        ``contact_radius_m``: the keywords ``fine_cell_m, fine_extent_m, growth,
        edge_radius_m, edge_halvings`` of
        :class:`~pipeline.mechanics.hyperelastic.LargeStrainBlock`.

        Raises
        ------
        InputError
            As :meth:`BlockMesh._cell_and_extent`.
        """
        cell, extent = self._cell_and_extent(contact_radius_m, stage, source, "large_strain")
        return {"fine_cell_m": cell, "fine_extent_m": extent, "growth": self.growth,
                "edge_radius_m": contact_radius_m, "edge_halvings": int(self.edge_halvings)}


@dataclass(frozen=True)
class FiniteBlock(BlockMesh):
    """The block's free sides: a block of ``[substrate] length_m × width_m`` is more
    compliant than the sideways-unbounded layer of its thickness that ``finite_thickness``
    models (name both).  The difference — the linear finite-element block less the same mesh
    continued ``padding_thicknesses`` sideways — is added to the analytic field by the
    synthesis and taken off the measured field by the inversion, iterated with the maps; the
    synthesis meshes ``synth_refinement`` times finer."""

    growth: float = spec("size ratio of neighbouring cells beyond the fine region",
                         between(1.0, 3.0, lo_open=True), default=1.5)
    padding_thicknesses: float = spec("how far the unbounded reference continues the block "
                                      "sideways, in block thicknesses", between(1.0, 50.0),
                                      default=5.0)

    def mesh(self, contact_radius_m: float, stage: str,
             source: object = "the scene") -> dict:
        """The meshes of the ``stage`` ("synth" or "invert") for a contact of radius
        ``contact_radius_m``: the keywords ``fine_cell_m, fine_extent_m, growth, padding``
        of :class:`~pipeline.mechanics.finite_block.FiniteBlockCorrection`.

        Raises
        ------
        InputError
            As :meth:`BlockMesh._cell_and_extent`.
        """
        cell, extent = self._cell_and_extent(contact_radius_m, stage, source, "finite_block")
        return {"fine_cell_m": cell, "fine_extent_m": extent, "growth": self.growth,
                "padding": self.padding_thicknesses}


@dataclass(frozen=True)
class ShotNoise:
    """Poisson photon noise; the full-scale signal corresponds to ``full_well_electrons``."""

    full_well_electrons: float = spec("electrons at the full-scale grey level", positive, "e-",
                                      default=20000.0)


@dataclass(frozen=True)
class ReadNoise:
    """Gaussian read noise of the sensor."""

    sd_DN: float = spec("standard deviation in grey levels of the stack's bit depth", non_negative,
                        "DN", default=2.0)


@dataclass(frozen=True)
class Blur:
    """Defocus: an extra Gaussian blur on top of the camera's own PSF."""

    sigma_px: float = spec("Gaussian sigma of the defocus blur", positive, "px", default=1.0)


@dataclass(frozen=True)
class Illumination:
    """Smooth, uneven illumination: a linear gradient and a radial vignette (multiplicative)."""

    gradient: float = spec("relative change of brightness across the image width", between(0, 0.9),
                           default=0.3)
    angle_deg: float = spec("direction of the gradient from +x", default=30.0)
    vignetting: float = spec("relative darkening at the image corners", between(0, 0.9),
                             default=0.1)


@dataclass(frozen=True)
class MissingMarkers:
    """A random fraction of lattice sites carries no marker (they move with the block)."""

    fraction: float = spec("fraction of sites without a marker", between(0, 0.5), default=0.05)


@dataclass(frozen=True)
class Dust:
    """Spurious dark spots fixed in the image (dust on the optics), of random size."""

    count: int = spec("number of dust spots in the image", non_negative, default=12)
    min_diameter_m: float = spec("smallest spot diameter", positive, "m", default=5e-6)
    max_diameter_m: float = spec("largest spot diameter", positive, "m", default=80e-6)
    contrast: float = spec("relative darkening at a spot's centre", fraction, default=0.35)

    def __post_init__(self) -> None:
        if self.max_diameter_m < self.min_diameter_m:
            raise ValueError("max_diameter_m must be >= min_diameter_m")


@dataclass(frozen=True)
class StageJitter:
    """The block's true translation deviates from the stage sensor reading (white noise)."""

    sd_m: float = spec("standard deviation of the deviation, per frame and axis", non_negative,
                       "m", default=1e-6)


@dataclass(frozen=True)
class ContactShading:
    """The contact zone appears slightly brighter or darker in transmitted light."""

    contrast: float = spec("relative brightness change inside the contact (signed)",
                           between(-0.5, 0.5), default=-0.06)
    edge_width_m: float = spec("width of the smooth edge of the shaded zone", positive, "m",
                               default=40e-6)


@dataclass(frozen=True)
class ForceNoise:
    """Gaussian noise on the force sensor readings in the force log."""

    sd_N: float = spec("standard deviation of each force reading", non_negative, "N",
                       default=0.003)


@dataclass(frozen=True)
class DotSizeSpread:
    """Marker diameters differ from dot to dot (printing or moulding): each marker's diameter is
    ``[markers] diameter_m · (1 + relative_sd · z)``, z a standard normal drawn once per
    marker (the same in every frame and in the reference), clipped to ±3 sd."""

    relative_sd: float = spec("relative standard deviation of the marker diameters",
                              between(0, 0.3), default=0.1)


@dataclass(frozen=True)
class MarkerPlacement:
    """Markers sit off their lattice sites (printing or moulding scatter): each by a fixed
    offset ``sd_m · (z_x, z_y)``, z standard normals drawn once per marker (the same in every
    frame and in the reference), clipped to ±3 sd.  Beyond the localisation noise the
    reference lattice is irregular, so the displacement stage measures each marker's
    reference position in the reference image — and that measurement's error is the marker's
    in every frame: an error shared along its track."""

    sd_m: float = spec("standard deviation of a marker's offset from its site, per axis",
                       non_negative, "m", default=1e-6)


@dataclass(frozen=True)
class FocusMap:
    """Defocus varying across the field and drifting in time: an extra Gaussian blur of sigma
    σ_d = sigma_center_px + (sigma_corner_px − sigma_center_px) ρ² + drift_px_per_s · t
    (ρ: distance from the image centre over the half-diagonal; t: time of the frame on the
    camera's clock; σ_d clipped at 0), added in quadrature to the camera's PSF."""

    sigma_center_px: float = spec("defocus sigma at the image centre, at t = 0", non_negative,
                                  "px", default=0.3)
    sigma_corner_px: float = spec("defocus sigma at the image corners, at t = 0",
                                  non_negative, "px", default=1.2)
    drift_px_per_s: float = spec("change of the defocus sigma per second (focus drift)",
                                 unit="px/s", default=0.05)


@dataclass(frozen=True)
class FixedPatternNoise:
    """The sensor's fixed pattern, the same in every frame: a gain map (photo-response
    non-uniformity), an offset map (dark-signal non-uniformity) and column offsets.  A pixel
    reads ``I (1 + g) + o + c``, g ~ N(0, gain_sd), o ~ N(0, offset_sd_DN) per pixel, c ~
    N(0, column_sd_DN) per column."""

    gain_sd: float = spec("relative standard deviation of the pixel gains", between(0, 0.2),
                          default=0.01)
    offset_sd_DN: float = spec("standard deviation of the pixel offsets", non_negative, "DN",
                               default=2.0)
    column_sd_DN: float = spec("standard deviation of the column offsets", non_negative, "DN",
                               default=1.0)


@dataclass(frozen=True)
class LensReflection:
    """A faint ring reflected by the lens, fixed in the image around the lens apex: the
    background is multiplied by ``1 + contrast · exp(−(r − radius_m)² / (2 width_m²))`` in the
    loaded frames (the reference is filmed without the lens)."""

    radius_m: float = spec("radius of the ring about the lens apex", positive, "m",
                           default=1.7e-3)
    width_m: float = spec("Gaussian half-width of the ring", positive, "m", default=60e-6)
    contrast: float = spec("relative brightness change on the ring (signed)",
                           between(-0.5, 0.5), default=0.04)


@dataclass(frozen=True)
class RubberDust:
    """Dust on the rubber's far surface: dark, out-of-focus spots that move with the block
    (unlike ``dust``, on the optics, fixed in the image), scattered over the stretch of block
    that passes the camera."""

    per_mm2: float = spec("dust spots per mm² of block surface", non_negative, "1/mm²",
                          default=0.5)
    min_diameter_m: float = spec("smallest spot diameter", positive, "m", default=20e-6)
    max_diameter_m: float = spec("largest spot diameter", positive, "m", default=150e-6)
    contrast: float = spec("relative darkening at a spot's centre", fraction, default=0.3)
    blur_px: float = spec("Gaussian sigma of the spots' defocus", positive, "px", default=3.0)

    def __post_init__(self) -> None:
        if self.max_diameter_m < self.min_diameter_m:
            raise ValueError("max_diameter_m must be >= min_diameter_m")


@dataclass(frozen=True)
class ForceLogClock:
    """The force log's clock runs ahead of the camera's: the log (and the sliding) start
    ``offset_s`` before frame 0, so frame 0 is at ``offset_s`` on the log's clock.  The
    displacement stage of a synthetic scene takes the offset from here, as an experiment
    scene takes it from ``[inputs] first_frame_time_s``."""

    offset_s: float = spec("time of frame 0 on the force log's clock", non_negative, "s",
                           default=0.37)


#: Where an effect acts, the stages that own that place, and what it is.  An effect's
#: ``acts_on`` names its places; the stages that implement it follow from them.
SITES: dict[str, tuple[tuple[str, ...], str]] = {
    "timeline": (("synth",), "the block's translation in each frame"),
    "sites": (("synth",), "which lattice sites carry a marker"),
    "placement": (("synth",), "where each marker sits relative to its lattice site"),
    "background": (("synth",), "the image behind the dots"),
    "optics": (("synth",), "the point-spread function of the dots"),
    "dots": (("synth",), "each dot's diameter and blur, by marker, position and time"),
    "moving": (("synth",), "spots that move with the block, other than the markers"),
    "noise": (("synth",), "the sensor's noise on each frame"),
    "force_log": (("synth",), "the force readings"),
    "clock": (("synth", "displacement"), "where the frames fall on the force log's clock"),
    "layer": (("synth", "invert"), "the elastic model of the block (forward and inverse)"),
    "loads": (("synth", "invert"), "where on the rubber the lens's loads act (forward and "
              "inverse)"),
    "strain": (("synth", "invert"), "the block's response at finite strain (forward and "
               "inverse)"),
    "contact": (("contact",), "the contact model"),
}


@dataclass(frozen=True)
class Effect:
    """One entry of the catalogue.

    Attributes
    ----------
    name, kind, description
        ``kind`` is "physical", "imaging" or "measurement".
    params
        The dataclass of its ``[effect.NAME]`` table.
    acts_on
        Keys of :data:`SITES`: where the effect acts.  Empty for an effect the project knows
        but does not implement yet (a scene naming it is rejected).
    """

    name: str
    kind: str
    description: str
    params: type
    acts_on: tuple[str, ...]

    def __post_init__(self) -> None:
        unknown = set(self.acts_on) - set(SITES)
        if unknown:
            raise ValueError(f"effect {self.name!r} acts on unknown places {sorted(unknown)}")

    @property
    def implemented_in(self) -> tuple[str, ...]:
        """The stages that simulate or account for the effect, from where it acts."""
        stages: list[str] = []
        for site in self.acts_on:
            stages += [st for st in SITES[site][0] if st not in stages]
        return tuple(stages)


# In the order the effects act where several share a place (the background: illumination,
# then contact shading, then dust, then the lens's reflection; the noise: shot, then read,
# from one random stream, then the sensor's fixed pattern; the dots: size, then focus).
CATALOGUE: dict[str, Effect] = {
    e.name: e
    for e in (
        Effect("viscoelastic", "physical", "complex modulus in the contact model", NoParameters,
               ("contact",)),
        Effect("finite_thickness", "physical", FiniteThickness.__doc__, FiniteThickness,
               ("layer",)),
        Effect("base_plane_contact", "physical", "contact of the rubber with the base plane "
               "between asperities", NoParameters, ("contact",)),
        Effect("asperity_interaction", "physical", "elastic interaction between asperities",
               NoParameters, ("contact",)),
        Effect("finite_block", "physical", FiniteBlock.__doc__, FiniteBlock, ("layer",)),
        Effect("large_strain", "physical", LargeStrain.__doc__, LargeStrain, ("strain",)),
        Effect("lens_frame_loads", "physical", LensFrameLoads.__doc__, LensFrameLoads,
               ("loads",)),
        Effect("lens_normal_pressure", "physical", LensNormalPressure.__doc__,
               LensNormalPressure, ("loads",)),
        Effect("shot_noise", "imaging", ShotNoise.__doc__, ShotNoise, ("noise",)),
        Effect("read_noise", "imaging", ReadNoise.__doc__, ReadNoise, ("noise",)),
        Effect("blur", "imaging", Blur.__doc__, Blur, ("optics",)),
        Effect("illumination", "imaging", Illumination.__doc__, Illumination, ("background",)),
        Effect("missing_markers", "imaging", MissingMarkers.__doc__, MissingMarkers, ("sites",)),
        Effect("marker_placement", "imaging", MarkerPlacement.__doc__, MarkerPlacement,
               ("placement",)),
        Effect("contact_shading", "imaging", ContactShading.__doc__, ContactShading,
               ("background",)),
        Effect("dust", "imaging", Dust.__doc__, Dust, ("background",)),
        Effect("stage_jitter", "imaging", StageJitter.__doc__, StageJitter, ("timeline",)),
        Effect("dot_size_spread", "imaging", DotSizeSpread.__doc__, DotSizeSpread, ("dots",)),
        Effect("focus_map", "imaging", FocusMap.__doc__, FocusMap, ("dots",)),
        Effect("fixed_pattern_noise", "imaging", FixedPatternNoise.__doc__, FixedPatternNoise,
               ("noise",)),
        Effect("lens_reflection", "imaging", LensReflection.__doc__, LensReflection,
               ("background",)),
        Effect("rubber_dust", "imaging", RubberDust.__doc__, RubberDust, ("moving",)),
        Effect("force_noise", "measurement", ForceNoise.__doc__, ForceNoise, ("force_log",)),
        Effect("force_log_clock", "measurement", ForceLogClock.__doc__, ForceLogClock,
               ("clock",)),
    )
}


def acting_on(site: str, names: tuple[str, ...] | list[str]) -> list[str]:
    """Of the effects ``names``, those that act on ``site``, in catalogue order."""
    if site not in SITES:
        raise KeyError(f"{site!r} is not a place effects act on (known: {', '.join(SITES)})")
    return [n for n in CATALOGUE if n in names and site in CATALOGUE[n].acts_on]
