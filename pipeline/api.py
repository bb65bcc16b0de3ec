"""The public API, in one explicit list (no star imports elsewhere)."""

from pipeline.compare import compare
from pipeline.contact.dissipation import friction as contact_friction
from pipeline.contact.model import run_contact
from pipeline.contact.options import DEFAULT_OPTIONS, SolverOptions
from pipeline.contact.solver import solve_contact
from pipeline.displacement import DisplacementField, build_field, grid_field
from pipeline.errors import InputError
from pipeline.forcelog import (
    ForceLog,
    Plateau,
    SteadyForces,
    check_force_log,
    find_plateau,
    read_force_log,
    steady_forces,
)
from pipeline.friction import (
    average_friction,
    shear_pressure_law,
    shear_stretch_law,
    surface_stretch,
)
from pipeline.imaging.camera import CameraGeometry
from pipeline.imaging.crlb import crlb_px
from pipeline.imaging.lattice import LatticeFit, fit_lattice, index_stack
from pipeline.imaging.markers import (
    DetectionSettings,
    batch,
    detect_frame,
    detect_stack,
    from_trackpy,
    locate,
    read_markers,
    to_trackpy,
)
from pipeline.imaging.render import SpotModel, render_spots
from pipeline.imaging.stack import Stack, open_stack, write_tiff_stack
from pipeline.inversion import (
    StressMap,
    fourier_shear,
    invert_displacement,
    invert_scene,
    invert_shear,
    pressure_from_lens,
)
from pipeline.io import load_npz, save_npz
from pipeline.layout import RunLayout
from pipeline.materials import Prony, default_pdms, fit_prony, master_curve
from pipeline.mechanics.greens import (
    fourier_tensor,
    halfspace_cell_kernel,
    layer_correction_kernel,
    layer_modes,
)
from pipeline.mechanics.hertz import HertzContact, hertz_sphere
from pipeline.mechanics.hyperelastic import ConvergenceError, LargeStrainBlock
from pipeline.mechanics.layer import Block, LayerModel
from pipeline.report.notebook import write_report
from pipeline.run import run_scene
from pipeline.scene import Scene, load_scene, scene_from_dict
from pipeline.sweep import run_sweep
from pipeline.synth import Lattice, surface_displacement, synthesize, traction_field

__all__ = [
    "DEFAULT_OPTIONS",
    "RunLayout",
    "SolverOptions",
    "SteadyForces",
    "check_force_log",
    "steady_forces",
    "average_friction",
    "build_field",
    "Block",
    "CameraGeometry",
    "ConvergenceError",
    "compare",
    "contact_friction",
    "crlb_px",
    "default_pdms",
    "detect_frame",
    "detect_stack",
    "from_trackpy",
    "batch",
    "locate",
    "read_markers",
    "to_trackpy",
    "DetectionSettings",
    "DisplacementField",
    "find_plateau",
    "fit_lattice",
    "fit_prony",
    "ForceLog",
    "fourier_shear",
    "fourier_tensor",
    "grid_field",
    "halfspace_cell_kernel",
    "hertz_sphere",
    "HertzContact",
    "index_stack",
    "InputError",
    "invert_displacement",
    "invert_scene",
    "invert_shear",
    "LargeStrainBlock",
    "Lattice",
    "LatticeFit",
    "layer_correction_kernel",
    "layer_modes",
    "LayerModel",
    "load_npz",
    "load_scene",
    "master_curve",
    "open_stack",
    "Plateau",
    "pressure_from_lens",
    "Prony",
    "read_force_log",
    "render_spots",
    "run_contact",
    "run_scene",
    "run_sweep",
    "save_npz",
    "Scene",
    "scene_from_dict",
    "shear_pressure_law",
    "shear_stretch_law",
    "solve_contact",
    "SpotModel",
    "Stack",
    "StressMap",
    "surface_displacement",
    "surface_stretch",
    "synthesize",
    "traction_field",
    "write_report",
    "write_tiff_stack",
]
