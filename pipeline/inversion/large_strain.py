"""The finite-strain part of the block's response, for the inversion (``large_strain``).

The linear operator (the exact half-space or layer kernel) stays the model's linear part;
what the neo-Hookean block does beyond it, Δ(t) = u_NL(t) − u_lin(t), both solved on one
finite-element mesh (:meth:`~pipeline.mechanics.hyperelastic.LargeStrainBlock.correction`),
is computed from the current maps and taken off the measured field, and the regularised solve
repeated — t ← argmin ‖K t + Δ(t_prev) − u‖ — until the shear maps stop changing within
their sd (:func:`~pipeline.inversion.maps.invert_displacement` runs the loop).  Δ is second
order in the load, so the fixed point contracts fast: each outer step needs one warm-started
Newton solve and one linear solve on the mesh (whose set-up is kept).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray


def cell_lookup(xc: NDArray, yc: NDArray, values: NDArray):
    """A load function (X, Y) ↦ the value of the traction cell holding each point (zero
    outside the grid): the maps as the finite-element mesh sees them."""
    d = float(xc[1] - xc[0])

    def load(X: NDArray, Y: NDArray) -> NDArray:
        i = np.floor((Y - yc[0]) / d + 0.5).astype(np.int64)
        j = np.floor((X - xc[0]) / d + 0.5).astype(np.int64)
        inside = (i >= 0) & (i < yc.size) & (j >= 0) & (j < xc.size)
        out = np.zeros(np.shape(X))
        out[inside] = values[i[inside], j[inside]]
        return out

    return load


def mirrored_loads(xc: NDArray, yc: NDArray, shear_x_Pa: NDArray, shear_y_Pa: NDArray,
                   pressure_Pa: NDArray) -> dict:
    """The maps on (xc, yc) as the half block's loads (keywords ``shear_x, shear_y,
    pressure``): their part that keeps the mirror y → −y (shear_x and the pressure even in y,
    shear_y odd), which a half-block mesh carries; what breaks the mirror is left to the
    linear operator."""
    tx, ty, p = (cell_lookup(xc, yc, v) for v in (shear_x_Pa, shear_y_Pa, pressure_Pa))
    return {"shear_x": lambda X, Y: 0.5 * (tx(X, Y) + tx(X, -Y)),
            "shear_y": lambda X, Y: 0.5 * (ty(X, Y) - ty(X, -Y)),
            "pressure": lambda X, Y: 0.5 * (p(X, Y) + p(X, -Y))}


class LargeStrainModel:
    """Δ(t) on a displacement field's nodes: the block's non-linear surface response less its
    linear one, for traction maps on the traction grid.

    Parameters
    ----------
    block
        The block (:class:`~pipeline.mechanics.layer.Block`).
    mesh
        The mesh: the keywords ``fine_cell_m, fine_extent_m, growth`` and optionally
        ``edge_radius_m, edge_halvings`` of
        :class:`~pipeline.mechanics.hyperelastic.LargeStrainBlock`
        (:meth:`pipeline.effects.LargeStrain.mesh`).
    x_m, y_m
        The field's nodes, 1-D, apex frame (the mesh is centred on the apex), m.
    max_memory
        The memory budget (the mesh is refused before it is built when over it).

    Raises
    ------
    InputError
        The mesh is over the memory budget, or the field reaches past the block.
    """

    def __init__(self, block, mesh: dict[str, Any], x_m: NDArray, y_m: NDArray,
                 max_memory: str | float | None = None) -> None:
        from pipeline.mechanics.hyperelastic import LargeStrainBlock

        t0 = time.perf_counter()
        self.block = LargeStrainBlock(block, **mesh, max_memory=max_memory)
        self.build_s = time.perf_counter() - t0
        self.x_m, self.y_m = np.asarray(x_m, float), np.asarray(y_m, float)
        self.block.check_grid(self.x_m, self.y_m)  # before any solve, not after the first
        self.calls: list[dict[str, Any]] = []

    def __call__(self, xc: NDArray, yc: NDArray, shear_x_Pa: NDArray, shear_y_Pa: NDArray,
                 pressure_Pa: NDArray) -> NDArray:
        """(2, ny, nx) the lateral Δ on the field's nodes, m, for the maps on (xc, yc).

        Raises
        ------
        InputError
            The field reaches past the block.
        ConvergenceError
            The non-linear solve did not reach the maps' load.
        """
        delta, c = self.block.correction_on_grid(
            self.x_m, self.y_m, **mirrored_loads(xc, yc, shear_x_Pa, shear_y_Pa, pressure_Pa),
            warm=bool(self.calls))
        self.calls.append(c.to_dict())
        return delta[:2]

    def to_dict(self) -> dict[str, Any]:
        """The mesh and each outer step's solve (SI), for ``inversion.json``."""
        b = self.block
        return {"dofs": b.dofs, "fine_cell_m": b.fine_cell_m, "fine_extent_m": b.fine_extent_m,
                "edge_halvings": b.edge_halvings, "build_s": self.build_s,
                "solves": self.calls}


__all__ = ["LargeStrainModel", "cell_lookup", "mirrored_loads"]
