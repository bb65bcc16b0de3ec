"""Memory budgets: a stage's largest arrays, estimated from the scene before any is allocated.

A unit typo in a scene (a load in kN, a modulus in MPa, a layer in nm, a contact grid of 8192)
makes some array grow by orders of magnitude; allocated, it exhausts the machine (the kernel
kills the process, or NumPy raises MemoryError deep in a stage).  Each stage therefore gives
an :class:`Estimate` of its peak working memory from the scene alone, and :func:`check`
refuses a run whose estimate exceeds the budget, naming the scene key that drives the size.

The budget is a fraction (:data:`DEFAULT_FRACTION`) of the machine's physical memory; the
command line's ``--max-memory`` (e.g. ``8GB``) or the environment variable
``FRICTION_PIPELINE_MAX_MEMORY`` overrides it.  The estimates are upper-bound models of the
arrays each stage holds at its peak (bytes per grid point measured on the stages themselves,
see each ``memory_estimate``); they are meant to be within a factor of two, which is all a
guard against a factor-1000 typo needs.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

from pipeline.errors import InputError

DEFAULT_FRACTION = 0.5  # of physical memory: leave the rest to the OS and other processes
ENV = "FRICTION_PIPELINE_MAX_MEMORY"
_UNITS = {"": 1, "B": 1, "KB": 1e3, "MB": 1e6, "GB": 1e9, "TB": 1e12,
          "KIB": 2**10, "MIB": 2**20, "GIB": 2**30, "TIB": 2**40}


@dataclass(frozen=True)
class Estimate:
    """Peak working memory of one stage.

    Attributes
    ----------
    stage
        The stage's name.
    bytes
        Estimated peak, bytes.
    driver
        The scene key(s) that set the size, with their values, for the message
        (``"[contact] grid = 8192"``).
    """

    stage: str
    bytes: float
    driver: str


def physical_memory_bytes() -> int:
    """The machine's physical memory, bytes."""
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def parse_size(text: str) -> float:
    """Bytes of a size such as ``"8GB"``, ``"512 MiB"`` or ``"2e9"``.

    Raises
    ------
    InputError
        If the text is not a positive size.
    """
    m = re.fullmatch(r"\s*([0-9.]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", str(text))
    unit = m.group(2).upper() if m else ""
    if m is None or unit not in _UNITS:
        raise InputError(f"memory size {text!r}: expected a number with an optional unit "
                         "(B, KB, MB, GB, TB, KiB, MiB, GiB), e.g. 8GB")
    value = float(m.group(1)) * _UNITS[unit]
    if value <= 0:
        raise InputError(f"memory size {text!r} must be positive")
    return value


def budget_bytes(max_memory: str | float | None = None) -> float:
    """The budget: ``max_memory`` if given, else the environment's, else the default
    fraction of physical memory."""
    if max_memory is None:
        if os.environ.get(ENV) is None:
            return DEFAULT_FRACTION * physical_memory_bytes()
        try:
            return parse_size(os.environ[ENV])
        except InputError as e:  # name where the size came from: it is in no file
            raise InputError(f"${ENV}: {e}") from e
    if isinstance(max_memory, int | float):
        if max_memory <= 0:
            raise InputError(f"max_memory must be positive, got {max_memory}")
        return float(max_memory)
    return parse_size(max_memory)


def human(n: float) -> str:
    """Bytes as a short decimal size (``"40 GB"``)."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def check(estimates: list[Estimate], budget: float, where: str) -> None:
    """Refuse the first estimate over the budget.

    Raises
    ------
    InputError
        ``"SCENE: [contact] grid = 8192 needs ~40 GB in the contact stage, over the memory
        budget of 12 GB ..."``.
    """
    for e in estimates:
        if e.bytes > budget:
            raise InputError(
                f"{where}: {e.driver} needs ~{human(e.bytes)} in the {e.stage} stage, over "
                f"the memory budget of {human(budget)} (check the key's units; "
                f"--max-memory or {ENV} raises the budget)")


__all__ = ["DEFAULT_FRACTION", "Estimate", "budget_bytes", "check", "human", "parse_size",
           "physical_memory_bytes"]
