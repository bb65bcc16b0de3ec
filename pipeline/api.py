"""The public API, in one explicit list (no star imports elsewhere)."""

from pipeline.errors import InputError
from pipeline.imaging.render import SpotModel, render_spots
from pipeline.imaging.stack import iter_tiff_stack, write_tiff_stack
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
from pipeline.synth import (
    Lattice,
    surface_displacement,
    synthesize,
    traction_field,
)

__all__ = [
    "HertzContact",
    "InputError",
    "Lattice",
    "Scene",
    "SpotModel",
    "fourier_tensor",
    "halfspace_cell_kernel",
    "hertz_sphere",
    "iter_tiff_stack",
    "layer_correction_kernel",
    "layer_modes",
    "load_npz",
    "load_scene",
    "render_spots",
    "run_scene",
    "save_npz",
    "scene_from_dict",
    "surface_displacement",
    "synthesize",
    "traction_field",
    "write_tiff_stack",
]
