"""The public API, in one explicit list (no star imports elsewhere)."""

from pipeline.displacement import DisplacementField, build_field, grid_field
from pipeline.errors import InputError
from pipeline.forcelog import ForceLog, Plateau, find_plateau, read_force_log
from pipeline.imaging.camera import CameraGeometry
from pipeline.imaging.crlb import crlb_px
from pipeline.imaging.lattice import LatticeFit, fit_lattice, index_stack
from pipeline.imaging.markers import DetectionSettings, detect_frame, detect_stack
from pipeline.imaging.render import SpotModel, render_spots
from pipeline.imaging.stack import Stack, open_stack, write_tiff_stack
from pipeline.inversion import invert_displacement, invert_shear, pressure_from_lens
from pipeline.io import load_npz, save_npz
from pipeline.mechanics.greens import (
    fourier_tensor,
    halfspace_cell_kernel,
    layer_correction_kernel,
    layer_modes,
)
from pipeline.mechanics.hertz import HertzContact, hertz_sphere
from pipeline.run import run_scene
from pipeline.scene import Scene, load_scene, scene_from_dict
from pipeline.synth import Lattice, surface_displacement, synthesize, traction_field

__all__ = [
    "CameraGeometry",
    "DetectionSettings",
    "DisplacementField",
    "ForceLog",
    "HertzContact",
    "InputError",
    "Lattice",
    "LatticeFit",
    "Plateau",
    "Scene",
    "SpotModel",
    "Stack",
    "build_field",
    "crlb_px",
    "detect_frame",
    "detect_stack",
    "find_plateau",
    "fit_lattice",
    "fourier_tensor",
    "grid_field",
    "halfspace_cell_kernel",
    "hertz_sphere",
    "index_stack",
    "invert_displacement",
    "invert_shear",
    "layer_correction_kernel",
    "layer_modes",
    "load_npz",
    "load_scene",
    "open_stack",
    "pressure_from_lens",
    "read_force_log",
    "render_spots",
    "run_scene",
    "save_npz",
    "scene_from_dict",
    "surface_displacement",
    "synthesize",
    "traction_field",
    "write_tiff_stack",
]
