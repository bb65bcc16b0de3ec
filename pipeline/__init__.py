"""Friction of rubber on surfaces patterned with rigid nano-asperities.

Images of a marker lattice → lateral displacement field → shear and pressure maps → the
average and local friction, against a viscoelastic contact model.  The stages are verbs of
this package, as in trackpy (``tp.locate``, ``tp.batch``)::

    import pipeline as pl
    stack = pl.open_stack("stack.tif")
    dots, per_frame = pl.detect_stack(stack, pl.DetectionSettings(dot_diameter_px=2.8))
    record = pl.run_scene(pl.load_scene("scene.toml"), "run")

Every public name is listed in :mod:`pipeline.api` and importable from here; they are loaded
on first use, so ``import pipeline`` stays light.  (``compare`` is also a submodule's name:
once ``pipeline.compare`` is imported, ``pipeline.compare`` is that module and the verb is
``pipeline.api.compare``.)
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("friction-pipeline")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"


def _api():
    import importlib

    return importlib.import_module("pipeline.api")  # not `from pipeline import api`: that
    # would ask this module's __getattr__ for "api" before the submodule is loaded


def __getattr__(name: str):
    import importlib.util

    # a submodule's name (``from pipeline import io``; the import system asks this first)
    # is the import system's to load: loading the whole API for it would cost every command
    # line half a second
    if name.startswith("_") or (name != "compare"
                                and importlib.util.find_spec(f"pipeline.{name}") is not None):
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
    api = _api()
    if name in api.__all__:
        return getattr(api, name)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_api().__all__})


__all__ = ["__version__"]
