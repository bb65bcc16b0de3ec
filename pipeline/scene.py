"""Scenes: one experiment or simulation, read from TOML, validated, in SI units.

A scene file has one table per concern.  Keys carry their unit in the name (``radius_m``,
``normal_force_N``); values are SI.  Example (see ``data_samples/`` for complete ones)::

    [scene]
    name = "smooth_uniform"
    seed = 1
    effects = ["shot_noise", "read_noise"]

    [lens]
    radius_m = 9.4e-3
    normal_force_N = 1.4

    [sliding]
    velocity_m_s = 1e-3          # the rubber moves towards +x under the fixed lens

    [substrate]
    youngs_modulus_Pa = 2.4e6
    poisson_ratio = 0.5

    [markers]
    pitch_m = 400e-6
    diameter_m = 20e-6

    [camera]
    pixel_size_m = 10e-6
    width_px = 512
    height_px = 512
    frame_rate_Hz = 10
    bit_depth = 8

    [synth]                      # a synthetic scene; an experiment has [inputs] instead
    shear_model = "uniform"
    shear_stress_Pa = 0.4e6

Paths in ``[inputs]`` are relative to the scene file.  :func:`load_scene` raises
:class:`~pipeline.errors.InputError` naming the file, the line and the key for every mistake.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from pipeline.contact.surfaces import KINDS as SURFACE_KINDS
from pipeline.effects import CATALOGUE, acting_on
from pipeline.errors import InputError
from pipeline.presets import PRESETS
from pipeline.schema import (
    Where,
    between,
    build,
    non_negative,
    one_of,
    positive,
    spec,
    to_dict,
)


@dataclass(frozen=True)
class SceneInfo:
    """``[scene]``: identity, random seed, effects and accuracy preset."""

    name: str = spec("a short name for the scene")
    seed: int = spec("seed of every random draw (same seed, same bytes out)", non_negative)
    effects: tuple[str, ...] = spec("physical and imaging effects to simulate", default=())
    preset: str = spec("accuracy preset", one_of(*PRESETS), default="standard")
    description: str = spec("free text", default="")


@dataclass(frozen=True)
class Lens:
    """``[lens]``: the fixed silica lens."""

    radius_m: float = spec("radius of curvature", positive, "m")
    normal_force_N: float = spec("imposed normal force", positive, "N")
    particle_density_per_m2: float | None = spec(
        "nano-asperities per area on the lens, 0 for a smooth lens: a record of which lens was "
        "used (the image stages do not read it; series and comparisons do)", non_negative,
        "1/m²", default=None)


@dataclass(frozen=True)
class Sliding:
    """``[sliding]``: the rubber slides towards +x relative to the fixed lens."""

    velocity_m_s: float = spec(
        "sliding speed of the rubber towards +x",
        lambda v: None if v > 0 else "must be > 0 (the rubber moves towards +x)",
        "m/s",
    )


@dataclass(frozen=True)
class Substrate:
    """``[substrate]``: the PDMS block.  ``thickness_m`` matters only with ``finite_thickness``."""

    youngs_modulus_Pa: float = spec("Young's modulus (relaxed)", positive, "Pa")
    poisson_ratio: float = spec("Poisson's ratio; 0.5 is incompressible and allowed",
                                between(-1.0, 0.5, lo_open=True))
    thickness_m: float = spec("block thickness", positive, "m", default=15e-3)
    length_m: float = spec("block length along sliding", positive, "m", default=60e-3)
    width_m: float = spec("block width across sliding", positive, "m", default=30e-3)

    @property
    def shear_modulus_Pa(self) -> float:
        """μ = E / (2(1 + ν)), Pa."""
        return self.youngs_modulus_Pa / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def contact_modulus_Pa(self) -> float:
        """E* = E / (1 − ν²) for a rigid indenter, Pa."""
        return self.youngs_modulus_Pa / (1.0 - self.poisson_ratio**2)


@dataclass(frozen=True)
class Markers:
    """``[markers]``: the square network of marker dots on the rubber surface."""

    pitch_m: float = spec("centre-to-centre spacing of the square lattice", positive, "m")
    diameter_m: float = spec("dot diameter", positive, "m")

    def __post_init__(self) -> None:
        if self.diameter_m >= self.pitch_m:
            raise ValueError(
                f"diameter_m ({self.diameter_m:g}) must be smaller than pitch_m ({self.pitch_m:g})"
            )


@dataclass(frozen=True)
class Camera:
    """``[camera]``: the camera filming the contact through the rubber.

    Image axes: x along columns, y along rows, pixel centres at integer coordinates, origin
    at the centre of the top-left pixel.  The image centre sits at ``field_center_m`` in the
    lens frame (origin at the lens apex, x along sliding).
    """

    pixel_size_m: float = spec("size of one pixel on the sample", positive, "m")
    width_px: int = spec("image width", between(16, 65536), "px")
    height_px: int = spec("image height", between(16, 65536), "px")
    frame_rate_Hz: float = spec("frames per second", positive, "Hz")
    bit_depth: int = spec("bits per pixel of the sensor (8–16; 9–16-bit data come in 16-bit "
                          "files, the full scale is 2**bit_depth − 1)",
                          lambda v: None if isinstance(v, int) and 8 <= v <= 16
                          else "must be a whole number from 8 to 16")
    field_center_m: tuple[float, float] = spec("lens-frame position of the image centre",
                                               unit="m", default=(0.0, 0.0))
    psf_sigma_px: float = spec("Gaussian sigma of the in-focus optics PSF", positive, "px",
                               default=0.7)
    background_level: float = spec("bright background as a fraction of full scale",
                                   between(0.05, 0.95), default=0.75)
    marker_contrast: float = spec("relative darkening at the centre of an unblurred dot",
                                  between(0.05, 1.0), default=0.6)


@dataclass(frozen=True)
class Synth:
    """``[synth]``: what the forward simulation of steady sliding should produce.

    Shear models (traction magnitude τ inside the Hertz contact of radius a, directed
    against the rubber's motion):

    - ``uniform``: τ = ``shear_stress_Pa``;
    - ``amontons``: τ = ``friction_coefficient`` · p;
    - ``gradient``: τ = ``shear_stress_Pa`` · (1 + ``shear_gradient`` · x / a).
    """

    shear_model: str = spec("shear stress model", one_of("uniform", "amontons", "gradient"),
                            default="uniform")
    shear_stress_Pa: float = spec("τ0 of the uniform and gradient models", positive, "Pa",
                                  default=0.4e6)
    friction_coefficient: float | None = spec("μ of the amontons model", positive, default=None)
    shear_gradient: float = spec("g of the gradient model", between(-1, 1, True, True),
                                 default=0.0)
    n_frames: int = spec("frames in the stack", between(1, 100000), default=100)
    grid_m: float = spec("cell size of the traction/displacement grid of the simulation",
                         positive, "m", default=10e-6)
    truth_grid_m: float = spec("cell size of the ground-truth maps in truth.npz", positive, "m",
                               default=20e-6)
    lattice_rotation_rad: float = spec("rotation of the marker lattice from the sliding axis",
                                       between(-math.pi / 4, math.pi / 4), "rad", default=0.05)
    lattice_origin_m: tuple[float, float] = spec(
        "lens-frame position of marker (0, 0) at time 0", unit="m", default=(0.0, 0.0))
    transient_length_m: float | None = spec(
        "stage travel to full sliding (Cattaneo–Mindlin build-up 1 − (1 − s/s*)^1.5); "
        "default and minimum: 1.5 × the largest steady lateral displacement", positive, "m",
        default=None)
    force_log_rate_Hz: float = spec("sampling rate of the force log", positive, "Hz",
                                    default=50.0)
    supersampling: int = spec("sub-samples per pixel and axis when rendering dots",
                              between(1, 32), default=8)

    def __post_init__(self) -> None:
        if self.shear_model == "amontons" and self.friction_coefficient is None:
            raise ValueError("shear_model 'amontons' needs friction_coefficient")
        if self.shear_model == "gradient" and self.shear_gradient == 0.0:
            raise ValueError("shear_model 'gradient' needs a non-zero shear_gradient")
        if self.truth_grid_m < self.grid_m:
            raise ValueError("truth_grid_m must be >= grid_m (truth maps are averaged from it)")


@dataclass(frozen=True)
class Inputs:
    """``[inputs]``: files of a real experiment, relative to the scene file."""

    stack: str = spec("image stack of the sliding contact (TIFF, video or folder)")
    reference: str | None = spec("image of the unloaded block", default=None)
    force_log: str | None = spec("CSV force log", default=None)
    first_frame_time_s: float = spec("time of frame 0 on the force log's clock", unit="s",
                                     default=0.0)


@dataclass(frozen=True)
class Detection:
    """``[detection]``: finding and fitting the marker dots."""

    threshold_snr: float = spec("candidate threshold in units of the matched-filtered noise",
                                between(2.0, 50.0), default=5.0)
    width_tolerance: float = spec("accepted relative deviation of a dot's width from the "
                                  "frame's median dot", between(0.05, 2.0), default=0.35)
    contrast_tolerance: float = spec("accepted relative deviation of a dot's contrast",
                                     between(0.05, 5.0), default=0.5)
    polarity: str = spec("'dark' for dots darker than the block (ink printed on it, lit from "
                         "behind the camera), 'bright' for dots brighter (fluorescent or "
                         "back-lit markers; trackpy's invert=False)", one_of("dark", "bright"),
                         default="dark")


@dataclass(frozen=True)
class DisplacementSettings:
    """``[displacement]``: accumulating steady sliding into a field."""

    grid_m: float = spec("cell size of the displacement field", positive, "m", default=20e-6)
    steady_tolerance: float = spec("relative band around the friction plateau that counts as "
                                   "steady sliding", between(1e-4, 0.2), default=0.002)
    accept_transient: bool = spec("analyse a force log with no steady plateau (the numbers "
                                  "are then not steady-state friction; a loud warning)",
                                  default=False)


@dataclass(frozen=True)
class InversionSettings:
    """``[inversion]``: from the displacement field to shear and pressure maps.

    The accuracy preset (``[scene] preset``, :data:`pipeline.presets.PRESETS`) picks the
    method: ``draft`` Fourier division on traction cells of 2 × 2 displacement cells;
    ``standard`` the aperiodic Krylov–Tikhonov solve on the same cells; ``fine`` the same solve
    on the displacement cells themselves with a 10× tighter stopping rule.
    """

    contact_radius_m: float | None = spec(
        "radius of the contact region (measured); default: the Hertz radius of the lens at the "
        "force log's normal force", positive, "m", default=None)
    contact_center_m: tuple[float, float] | None = spec(
        "lens-frame position of the lens apex relative to the field's frame (measured); "
        "default: located from the displacement field's shear edge (standard and fine presets; "
        "draft takes the field's origin)", unit="m", default=None)
    margin_m: float = spec("margin of the traction support beyond the contact radius",
                           non_negative, "m", default=100e-6)
    use_force_log: bool = spec("constrain the net shear by the friction force of the log",
                               default=True)
    force_relative_sd: float = spec("relative uncertainty of the friction force (calibration)",
                                    between(1e-5, 0.5), default=0.005)
    prior: str = spec(
        "the shear's prior inside the contact (Krylov path): 'smooth', correlated over "
        "correlation_length_m (no stripes between marker tracks), or 'identity', each traction "
        "cell independent (zeroth-order Tikhonov)", one_of("identity", "smooth"),
        default="smooth")
    correlation_length_m: float | None = spec(
        "the smooth prior's correlation length (the finest detail the maps resolve inside the "
        "contact); default: a quarter of the marker pitch (tracks lie a pitch apart)",
        positive, "m", default=None)
    trend: str = spec(
        "the smooth prior's unpenalised part inside the contact, measured by least squares "
        "(not shrunk toward zero where the data are sparse): 'pressure', the mean shear, its "
        "gradient and a term proportional to the lens's pressure (both hypotheses of the "
        "friction law, favouring neither), 'linear', the mean and gradient, or 'none', a "
        "zero-mean prior", one_of("pressure", "linear", "none"), default="pressure")
    data_positions: str = spec(
        "where the Krylov path fits each displacement cell: 'samples', at its samples' mean "
        "position, the model moved there by its own exact gradient (a sharp shear edge's "
        "cells are then right: the contact radius within its sd), or 'centres', every "
        "sample moved to its cell's centre with the field's gradient read off neighbours "
        "(wrong by ~1 µm of one sign within ~40 µm of a sharp edge; the maps of earlier "
        "versions)", one_of("centres", "samples"), default="samples")


@dataclass(frozen=True)
class MaterialSettings:
    """``[material]``: the rubber's viscoelasticity (used with the ``viscoelastic`` effect).

    Either a Prony series here, or ``file`` (a Prony CSV: ``relaxation_time_s,
    shear_modulus_Pa``, the equilibrium term on an ``inf`` row), or nothing: the default PDMS
    model of docs/physics.md §5.
    """

    equilibrium_shear_modulus_Pa: float | None = spec(
        "G_∞, the relaxed modulus (> 0: a rubber is a solid)", positive, "Pa", default=None)
    shear_moduli_Pa: tuple[float, ...] = spec("Prony moduli G_i", unit="Pa", default=())
    relaxation_times_s: tuple[float, ...] = spec("Prony times τ_i", unit="s", default=())
    file: str | None = spec("Prony CSV, relative to the scene file", default=None)

    def __post_init__(self) -> None:
        if len(self.shear_moduli_Pa) != len(self.relaxation_times_s):
            raise ValueError(f"{len(self.shear_moduli_Pa)} shear_moduli_Pa but "
                             f"{len(self.relaxation_times_s)} relaxation_times_s")
        if self.file is not None and (self.shear_moduli_Pa or
                                      self.equilibrium_shear_modulus_Pa is not None):
            raise ValueError("give either file or the Prony series, not both")
        if self.shear_moduli_Pa and self.equilibrium_shear_modulus_Pa is None:
            raise ValueError("a Prony series needs equilibrium_shear_modulus_Pa")


@dataclass(frozen=True)
class SurfaceSettings:
    """``[surface]``: the rigid periodic surface of the contact model.

    Kinds and their keys: ``sphere`` (``radius_m``), ``cylinder`` (1-D, ``radius_m``),
    ``sinusoid`` (``amplitude_m``, ``wavelength_m``, ``dimension`` 1 or 2), ``asperities``
    (``density_per_m2``, ``height_m``, ``height_sd_m`` and one of ``cap_radius_m`` or
    ``base_radius_m``; spherical caps on a flat plane — a top above R is a hemisphere on a
    stem — contact on the caps only unless the ``base_plane_contact`` effect is named),
    ``file`` (``path``: a square .npy or .csv height map spanning the window).  The keys each
    kind needs are its entry's in :data:`pipeline.contact.surfaces.KINDS`.
    """

    kind: str = spec("surface kind", one_of(*SURFACE_KINDS))
    radius_m: float | None = spec("sphere or cylinder radius", positive, "m", default=None)
    amplitude_m: float | None = spec("sinusoid amplitude Δ", positive, "m", default=None)
    wavelength_m: float | None = spec("sinusoid wavelength λ", positive, "m", default=None)
    dimension: int = spec("1 (a profile, plane strain) or 2", between(1, 2), default=2)
    density_per_m2: float | None = spec("asperities per area", positive, "1/m²", default=None)
    cap_radius_m: float | None = spec("sphere radius of each cap", positive, "m", default=None)
    base_radius_m: float | None = spec("base radius of each cap (the fixed-base protocol: R "
                                       "follows from each cap's height)", positive, "m",
                                       default=None)
    height_m: float | None = spec("mean cap height above the plane", positive, "m",
                                  default=None)
    height_sd_m: float = spec("sd of the cap heights", non_negative, "m", default=0.0)
    path: str | None = spec("height map (kind file), relative to the scene file", default=None)

    def __post_init__(self) -> None:
        kind = SURFACE_KINDS[self.kind]
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        extra = sorted(k for k, d in defaults.items()
                       if k not in kind.allowed and getattr(self, k) != d)
        if extra:
            raise ValueError(f"kind {self.kind!r} does not take {', '.join(extra)} (its keys: "
                             f"{', '.join(sorted(kind.allowed - {'kind'}))})")
        missing = [k for k in kind.keys if getattr(self, k) is None]
        for group in kind.one_of:
            given = [k for k in group if getattr(self, k) is not None]
            if len(given) > 1:
                raise ValueError(f"kind {self.kind!r} takes one of {' and '.join(group)}, "
                                 "not both")
            if not given:
                missing.append(" or ".join(group))
        if missing:
            raise ValueError(f"kind {self.kind!r} needs {', '.join(missing)}")


@dataclass(frozen=True)
class ContactSettings:
    """``[contact]``: load and numerics of the contact model.  ``grid`` and ``tolerance``
    default to the preset's (:data:`pipeline.presets.PRESETS`: draft 128 / 1e-6, standard
    256 / 1e-8, fine 512 / 1e-10)."""

    mean_pressure_Pa: float = spec("load per nominal area", positive, "Pa")
    window_m: float = spec("side of the periodic window", positive, "m")
    grid: int | None = spec("points per side", between(16, 8192), default=None)
    tolerance: float | None = spec("solver tolerance", between(1e-14, 1e-2), default=None)


SECTIONS: dict[str, type] = {
    "scene": SceneInfo,
    "lens": Lens,
    "sliding": Sliding,
    "substrate": Substrate,
    "markers": Markers,
    "camera": Camera,
    "synth": Synth,
    "inputs": Inputs,
    "detection": Detection,
    "displacement": DisplacementSettings,
    "inversion": InversionSettings,
    "material": MaterialSettings,
    "surface": SurfaceSettings,
    "contact": ContactSettings,
}
REQUIRED = ("scene", "lens", "sliding", "substrate", "markers", "camera")
REQUIRED_CONTACT = ("scene", "sliding", "substrate", "surface", "contact")


@dataclass(frozen=True)
class Scene:
    """A validated scene.  Build with :func:`load_scene` or :func:`scene_from_dict`."""

    path: Path
    info: SceneInfo
    sliding: Sliding
    substrate: Substrate
    lens: Lens | None = None
    markers: Markers | None = None
    camera: Camera | None = None
    synth: Synth | None = None
    inputs: Inputs | None = None
    detection: Detection = field(default_factory=Detection)
    displacement: DisplacementSettings = field(default_factory=DisplacementSettings)
    inversion: InversionSettings = field(default_factory=InversionSettings)
    material: MaterialSettings = field(default_factory=MaterialSettings)
    surface: SurfaceSettings | None = None
    contact: ContactSettings | None = None
    effect_params: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def name(self) -> str:
        return self.info.name

    @property
    def seed(self) -> int:
        return self.info.seed

    @property
    def effects(self) -> tuple[str, ...]:
        """Names of the effects the scene calls for, in the order given."""
        return self.info.effects

    def has(self, effect: str) -> bool:
        """Whether the scene calls for ``effect`` (which must be a catalogue name)."""
        if effect not in CATALOGUE:
            raise KeyError(f"{effect!r} is not an effect of the catalogue")
        return effect in self.info.effects

    def effects_at(self, site: str) -> list[str]:
        """The effects the scene calls for that act on ``site`` (a key of
        :data:`pipeline.effects.SITES`), in the order they act."""
        return acting_on(site, self.info.effects)

    def first_frame_time_s(self) -> float:
        """Time of frame 0 on the force log's clock, s: ``[inputs] first_frame_time_s`` for a
        recording, the ``force_log_clock`` effect's offset for a synthetic scene that names
        it, else 0 (the two clocks start together)."""
        if self.inputs is not None:
            return self.inputs.first_frame_time_s
        if self.has("force_log_clock"):
            return float(self.params("force_log_clock").offset_s)
        return 0.0

    def params(self, effect: str) -> Any:
        """Parameters of an effect the scene calls for."""
        if not self.has(effect):
            raise KeyError(f"the scene does not call for {effect!r}")
        return self.effect_params[effect]

    def input_path(self, key: str) -> Path | None:
        """Absolute path of an ``[inputs]`` file (relative paths are from the scene file)."""
        if self.inputs is None:
            return None
        rel = getattr(self.inputs, key)
        if rel is None:
            return None
        return (self.path.parent / rel).resolve()

    def resolved_effects(self) -> list[dict[str, Any]]:
        """The effects with their resolved parameters, as written into every output."""
        return [
            {
                "name": n,
                "kind": CATALOGUE[n].kind,
                "params": to_dict(self.effect_params[n]),
            }
            for n in self.info.effects
        ]

    def to_dict(self) -> dict[str, Any]:
        """The resolved scene (defaults filled in, SI units) as plain data."""
        out: dict[str, Any] = {"path": str(self.path)}
        for name in SECTIONS:
            sec = self.info if name == "scene" else getattr(self, name)
            if sec is not None:
                out[name] = to_dict(sec)
        out["effect"] = {n: to_dict(p) for n, p in self.effect_params.items()}
        return out

    def section_dict(self, *names: str) -> dict[str, Any]:
        """Plain data of some sections (used for a stage's cache key)."""
        full = self.to_dict()
        return {n: full.get(n) for n in names}


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file.

    Parameters
    ----------
    path
        TOML scene file.

    Returns
    -------
    Scene
        Frozen, validated, SI units; defaults filled in.

    Raises
    ------
    InputError
        For a missing or unreadable file, invalid TOML, or any invalid key or value.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: scene file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read scene file ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML: {exc}") from None
    return scene_from_dict(data, path=path, text=text)


def scene_from_dict(data: Mapping[str, Any], path: str | Path = "<scene>", text: str = "") -> Scene:
    """Validate a scene given as nested dicts (as TOML parses it); see :func:`load_scene`."""
    path = Path(path)
    if path.exists():
        path = path.resolve()
    root = Where(path, text, ())

    allowed = set(SECTIONS) | {"effect"}
    for key in data:
        if key not in allowed:
            close = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.5)
            hint = f"; did you mean [{close[0]}]?" if close else ""
            line = root.child(key).line_of()
            at = f"{path}" + (f":{line}" if line else "")
            raise InputError(
                f"{at}: unknown table [{key}]{hint} (valid tables: {', '.join(sorted(allowed))})"
            )
    for name in REQUIRED_CONTACT if "contact" in data else REQUIRED:
        if name not in data:
            what = "a contact-model scene" if "contact" in data else "an imaging scene"
            raise InputError(f"{path}: missing required table [{name}] ({what})")

    sections = {
        name: build(cls, data[name], root.child(name))
        for name, cls in SECTIONS.items()
        if name in data
    }
    info: SceneInfo = sections.pop("scene")
    effect_params = _resolve_effects(info, data.get("effect", {}), root)
    scene = Scene(
        path=path,
        info=info,
        effect_params=MappingProxyType(effect_params),
        **sections,
    )
    _check_consistency(scene, root)
    return scene


def _resolve_effects(info: SceneInfo, tables: Any, root: Where) -> dict[str, Any]:
    where = root.child("scene")
    seen: set[str] = set()
    for name in info.effects:
        if name not in CATALOGUE:
            close = difflib.get_close_matches(name, list(CATALOGUE), n=1, cutoff=0.5)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise where.error(
                "effects",
                f"unknown effect {name!r}{hint} (known: {', '.join(sorted(CATALOGUE))})",
            )
        if name in seen:
            raise where.error("effects", f"effect {name!r} is listed twice")
        seen.add(name)
        if not CATALOGUE[name].implemented_in:
            raise where.error(
                "effects",
                f"effect {name!r} is known but no stage of this version implements it; "
                "remove it from the list",
            )
    if not isinstance(tables, Mapping):
        raise root.error("effect", "must be a table of tables, e.g. [effect.blur]")
    for name in tables:
        if name not in CATALOGUE:
            close = difflib.get_close_matches(name, list(CATALOGUE), n=1, cutoff=0.5)
            hint = f"; did you mean [effect.{close[0]}]?" if close else ""
            raise root.child("effect").child(name).error(None, f"unknown effect{hint}")
        if name not in info.effects:
            raise root.child("effect").child(name).error(
                None, f"parameters given for effect {name!r}, which [scene] effects does not name"
            )
    return {
        name: build(CATALOGUE[name].params, tables.get(name, {}), root.child("effect").child(name))
        for name in info.effects
    }


HERTZ_MAX_A_OVER_R = 0.3  # beyond, the lens is no paraboloid and strains are not small
RUBBER_MODULUS_PA = (1e4, 1e9)  # soft gels to hard elastomers; outside, a unit error
FIELD_MAX_CONTACT = 2.5  # a contact radius beyond this × the field: the images see no edge
BLOCK_MAX_M = 1.0  # a thicker block is a unit error


def _check_hertz(scene: Scene, root: Where) -> None:
    """The lens model (Hertz, a ≪ R) must hold at the scene's load: a contact radius of a
    good fraction of the lens radius is a unit error (a load in mN or kN, a modulus in MPa),
    and would make the synthesis and inversion grids grow as a²."""
    lens, sub = scene.lens, scene.substrate
    a = (3 * lens.normal_force_N * lens.radius_m / (4 * sub.contact_modulus_Pa)) ** (1 / 3)
    if a > HERTZ_MAX_A_OVER_R * lens.radius_m:
        raise root.child("lens").error(
            "normal_force_N",
            f"{lens.normal_force_N:g} N on a lens of radius_m {lens.radius_m:g} and rubber of "
            f"[substrate] youngs_modulus_Pa {sub.youngs_modulus_Pa:g} gives a Hertz contact "
            f"radius of {a:.3g} m, {a / lens.radius_m:.2g} × the lens radius (the lens model "
            f"needs a < {HERTZ_MAX_A_OVER_R} R); check the units: N, Pa, m")
    pitch = scene.markers.pitch_m
    if a < pitch:
        raise root.child("lens").error(
            "normal_force_N",
            f"{lens.normal_force_N:g} N gives a Hertz contact radius of {a:.3g} m, under one "
            f"[markers] pitch_m ({pitch:g} m): no displacement field can resolve the contact; "
            "check the units (N, Pa, m)")
    cam = scene.camera
    field = max(cam.width_px, cam.height_px) * cam.pixel_size_m
    if a > FIELD_MAX_CONTACT * field:
        raise root.child("lens").error(
            "radius_m",
            f"{lens.radius_m:g} m with [lens] normal_force_N {lens.normal_force_N:g} gives a "
            f"Hertz contact radius of {a:.3g} m, {a / field:.2g} × the camera's field "
            f"({field:.3g} m): the images would hold only the contact's interior; check the "
            "units (m, N, Pa)")


def _check_modulus(scene: Scene, root: Where) -> None:
    """A rubber's modulus, in Pa: 2.4 for 2.4 MPa is a unit error every later number hides."""
    sub = scene.substrate
    if not RUBBER_MODULUS_PA[0] <= sub.youngs_modulus_Pa <= RUBBER_MODULUS_PA[1]:
        raise root.child("substrate").error(
            "youngs_modulus_Pa",
            f"{sub.youngs_modulus_Pa:g} Pa is no rubber's modulus (elastomers: "
            f"{RUBBER_MODULUS_PA[0]:g}–{RUBBER_MODULUS_PA[1]:g} Pa, PDMS about 1e6); the key "
            "is in Pa (2.4 MPa is 2.4e6)")
    if scene.has("finite_thickness") and sub.thickness_m > BLOCK_MAX_M:
        raise root.child("substrate").error(
            "thickness_m", f"{sub.thickness_m:g} m: no rubber block is thicker than "
            f"{BLOCK_MAX_M:g} m; the key is in metres (15 mm is 15e-3)")


def _check_field_of_view(scene: Scene, root: Where) -> None:
    """The camera must see a lattice (2 × 2 markers at least) and each marker in two
    frames: else every later stage fails on a symptom (no dots, no indexed marker) that hides
    the key the user mistyped."""
    cam, pitch = scene.camera, scene.markers.pitch_m
    w, h = cam.width_px * cam.pixel_size_m, cam.height_px * cam.pixel_size_m
    if w < 1.5 * pitch or h < 1.5 * pitch:
        raise root.child("markers").error(
            "pitch_m",
            f"{pitch:g} m: the camera sees {w:.3g} × {h:.3g} m ([camera] width_px, height_px "
            "× pixel_size_m), not even 2 × 2 markers; check the units (metres)")
    step = scene.sliding.velocity_m_s / cam.frame_rate_Hz
    if step > 0.5 * w:
        raise root.child("sliding").error(
            "velocity_m_s",
            f"{scene.sliding.velocity_m_s:g} m/s at [camera] frame_rate_Hz = "
            f"{cam.frame_rate_Hz:g} moves the block {step:.3g} m a frame, more than half the "
            f"field of view ({w:.3g} m): no marker is seen in two frames; check the units "
            "(m/s)")


def _check_inversion_geometry(scene: Scene, root: Where) -> None:
    """A given apex must lie in the image, and the smooth prior's correlation length must be
    finer than the image: a value in mm or µm read as m would centre or smooth the maps on
    nothing the camera saw."""
    cam, inv = scene.camera, scene.inversion
    w, h = cam.width_px * cam.pixel_size_m, cam.height_px * cam.pixel_size_m
    if inv.contact_center_m is not None:
        dx, dy = (inv.contact_center_m[0] - cam.field_center_m[0],
                  inv.contact_center_m[1] - cam.field_center_m[1])
        if abs(dx) > w / 2 or abs(dy) > h / 2:
            raise root.child("inversion").error(
                "contact_center_m", f"({inv.contact_center_m[0]:g}, "
                f"{inv.contact_center_m[1]:g}) m lies outside the image ({w:.3g} × {h:.3g} m "
                f"about [camera] field_center_m); the key is in metres (30 µm is 30e-6)")
    if inv.correlation_length_m is not None and inv.correlation_length_m < cam.pixel_size_m:
        raise root.child("inversion").error(
            "correlation_length_m", f"{inv.correlation_length_m:g} m is finer than a pixel "
            f"([camera] pixel_size_m {cam.pixel_size_m:g} m): no map resolves it; the key is in "
            "metres (100 µm is 100e-6)")
    if inv.correlation_length_m is not None and inv.correlation_length_m > min(w, h) / 2:
        raise root.child("inversion").error(
            "correlation_length_m", f"{inv.correlation_length_m:g} m is longer than half the "
            f"image ({min(w, h):.3g} m): the prior would smooth the contact into one number; "
            "the key is in metres (100 µm is 100e-6)")


def _check_block_meshes(scene: Scene, root: Where) -> None:
    """The block's finite-element effects, checked before anything runs: their meshes against
    the Hertz contact (a cell that does not resolve it, a fine region smaller than it), the
    camera's field inside the block, and a block that is a layer (no wider than thick would
    bend as a column under the friction force, which the layer's correction does not model)."""
    named = [n for n in ("large_strain", "finite_block") if scene.has(n)]
    if not named:
        return
    lens, sub, cam = scene.lens, scene.substrate, scene.camera
    a = (3 * lens.normal_force_N * lens.radius_m / (4 * sub.contact_modulus_Pa)) ** (1 / 3)
    for name in named:
        scene.params(name).mesh(a, "invert", scene.path)  # InputError naming the key
    w, h = cam.width_px * cam.pixel_size_m, cam.height_px * cam.pixel_size_m
    if w > sub.length_m or h > sub.width_m:
        raise root.child("substrate").error(
            "length_m" if w > sub.length_m else "width_m",
            f"the camera sees {w:.3g} × {h:.3g} m but the block is {sub.length_m:g} × "
            f"{sub.width_m:g} m: {' and '.join(named)} model the block about the contact, which "
            "must hold the field; the keys are in metres")
    if scene.has("finite_block") and sub.thickness_m > min(sub.length_m, sub.width_m):
        raise root.child("substrate").error(
            "thickness_m",
            f"{sub.thickness_m:g} m on a {sub.length_m:g} × {sub.width_m:g} m block: a block "
            "thicker than it is wide is a column, not the layer finite_block corrects (it "
            "bends under the friction force); the default is the seed's 15 mm")


def _check_effects_apply(scene: Scene, root: Where) -> None:
    """An effect the scene names must act in a stage the scene runs: a contact scene naming
    ``blur``, or an experiment naming ``shot_noise`` (nothing is simulated), would record an
    effect nothing applied."""
    runs = set()
    if scene.synth is not None:
        runs.add("synth")
    if scene.camera is not None and (scene.synth is not None or scene.inputs is not None):
        runs.add("invert")
    if scene.contact is not None:
        runs.add("contact")
    for name in scene.effects:
        where = CATALOGUE[name].implemented_in
        if runs and not set(where) & runs:
            raise root.child("scene").error(
                "effects", f"effect {name!r} acts in the {' and '.join(where)} stage(s), which "
                f"this scene does not run (it runs {', '.join(sorted(runs))}): remove it")


def _check_consistency(scene: Scene, root: Where) -> None:
    """Checks that involve more than one table."""
    _check_modulus(scene, root)
    _check_effects_apply(scene, root)
    if scene.has("finite_block") and not scene.has("finite_thickness"):
        # the correction is the block's sides against the bonded layer of its thickness:
        # against a half-space the thickness would be left out, not corrected
        raise root.child("scene").error(
            "effects", "'finite_block' corrects the bonded layer of 'finite_thickness' for the "
            "block's free sides: name 'finite_thickness' as well")
    if scene.contact is not None:
        if scene.synth is not None or scene.inputs is not None:
            raise InputError(f"{scene.path}: a contact-model scene ([contact]) has neither "
                             "[synth] nor [inputs]; put the images in a scene of their own")
        if scene.surface.kind == "asperities" and not scene.has("asperity_interaction"):
            raise root.child("scene").error(
                "effects", "an asperity field is solved as one elastic problem, in which the "
                "asperities interact through the half-space: name 'asperity_interaction'")
        if scene.material.file is not None:
            p = (scene.path.parent / scene.material.file)
            if not p.is_file():
                raise root.child("material").error("file", f"file not found: {p}")
        return
    if scene.synth is None and scene.inputs is None:
        raise InputError(
            f"{scene.path}: a scene needs [synth] (a simulation) or [inputs] (an experiment)"
        )
    if scene.synth is not None and scene.inputs is not None:
        raise InputError(
            f"{scene.path}: a scene has either [synth] or [inputs], not both "
            "(a synthetic run writes its own inputs)"
        )
    _check_field_of_view(scene, root)  # first: a pitch the camera cannot see names the pitch
    _check_hertz(scene, root)
    _check_block_meshes(scene, root)
    _check_inversion_geometry(scene, root)
    dot_px = scene.markers.diameter_m / scene.camera.pixel_size_m
    if dot_px < 1.0:
        raise root.child("markers").error(
            "diameter_m",
            f"dots of {scene.markers.diameter_m:g} m are {dot_px:.2f} px with [camera] "
            f"pixel_size_m {scene.camera.pixel_size_m:g}: markers under one pixel cannot be "
            "localised (check the units of both keys: metres)",
        )
    if scene.inputs is not None:
        for key in ("stack", "reference", "force_log"):
            p = scene.input_path(key)
            if p is not None and not p.exists():
                raise root.child("inputs").error(key, f"file not found: {p}")
