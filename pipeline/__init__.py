"""Friction of rubber on surfaces patterned with rigid nano-asperities.

Stages: synthetic scenes (:mod:`pipeline.synth`), and later marker detection, displacement
fields, elastic inversion, contact model and reports.  The public API is listed in
:mod:`pipeline.api`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("pipeline")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
