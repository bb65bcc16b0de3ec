"""The catalogue of effects a scene can name, with their parameters.

A scene lists the physical and imaging effects it calls for in ``[scene] effects``; a stage
simulates an effect only when it is in that list, so an effect the scene does not name costs
nothing.  An effect's parameters go in an optional table ``[effect.<name>]`` (defaults below).
The resolved list (names and parameters) is written into every output.

Names that the project knows but no stage implements yet are rejected with that explanation
rather than silently ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.schema import between, fraction, non_negative, positive, spec


@dataclass(frozen=True)
class NoParameters:
    """The effect takes no parameters."""


@dataclass(frozen=True)
class FiniteThickness:
    """Bonded layer of ``[substrate] thickness_m`` on a rigid base instead of a half-space."""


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
class Effect:
    """One entry of the catalogue."""

    name: str
    kind: str  # "physical", "imaging" or "measurement"
    description: str
    params: type
    implemented_in: tuple[str, ...]


CATALOGUE: dict[str, Effect] = {
    e.name: e
    for e in (
        Effect("viscoelastic", "physical", "complex modulus in the contact model", NoParameters,
               ("contact",)),
        Effect("finite_thickness", "physical", FiniteThickness.__doc__, FiniteThickness,
               ("synth", "invert")),
        Effect("base_plane_contact", "physical", "contact of the rubber with the base plane "
               "between asperities", NoParameters, ("contact",)),
        Effect("asperity_interaction", "physical", "elastic interaction between asperities",
               NoParameters, ("contact",)),
        Effect("large_strain", "physical", "geometrically non-linear elasticity", NoParameters,
               ()),
        Effect("shot_noise", "imaging", ShotNoise.__doc__, ShotNoise, ("synth",)),
        Effect("read_noise", "imaging", ReadNoise.__doc__, ReadNoise, ("synth",)),
        Effect("blur", "imaging", Blur.__doc__, Blur, ("synth",)),
        Effect("illumination", "imaging", Illumination.__doc__, Illumination, ("synth",)),
        Effect("missing_markers", "imaging", MissingMarkers.__doc__, MissingMarkers, ("synth",)),
        Effect("dust", "imaging", Dust.__doc__, Dust, ("synth",)),
        Effect("stage_jitter", "imaging", StageJitter.__doc__, StageJitter, ("synth",)),
        Effect("contact_shading", "imaging", ContactShading.__doc__, ContactShading, ("synth",)),
        Effect("force_noise", "measurement", ForceNoise.__doc__, ForceNoise, ("synth",)),
    )
}
