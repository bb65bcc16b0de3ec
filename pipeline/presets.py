"""The accuracy presets: what ``[scene] preset`` sets in each stage, in one table.

A preset trades time for accuracy in every stage at once; each stage reads its own fields of
the scene's :class:`Preset`.  The costs and errors each buys are measured in the README
("Benchmarks": ``analyses/bench_inversion.py``, ``analyses/contact_accuracy_vs_time.py``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Preset:
    """What one preset sets.

    Attributes
    ----------
    inversion_method
        ``"fourier"``: Fourier division on binned, hole-filled cells (seconds, periodic
        artefacts); ``"krylov"``: the aperiodic Krylov–Tikhonov solve on the data alone.
    traction_factor
        Traction cells per side of displacement cells (2: a traction cell is 2 × 2 of them).
    inversion_tol
        The Krylov iteration stops when the solution changes by less than this, relative.
    contact_grid, contact_tol
        Points per side of the contact model's window, and its solver's relative tolerance
        (``[contact] grid`` and ``tolerance`` override them).
    """

    inversion_method: str
    traction_factor: int
    inversion_tol: float
    contact_grid: int
    contact_tol: float


PRESETS: dict[str, Preset] = {
    "draft": Preset("fourier", 2, 1e-3, 128, 1e-6),
    "standard": Preset("krylov", 2, 1e-3, 256, 1e-8),
    "fine": Preset("krylov", 1, 1e-4, 512, 1e-10),
}

__all__ = ["PRESETS", "Preset"]
