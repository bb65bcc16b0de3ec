"""The block's free sides, for the inversion (``finite_block``).

The analytic bonded-layer operator (``finite_thickness``) stays the model; what the finite
block does beyond it, Δ(t) = u_block(t) − u_layer(t), both linear and solved on one
finite-element mesh (:class:`~pipeline.mechanics.finite_block.FiniteBlockCorrection`), is
computed from the current maps and taken off the measured field, and the regularised solve
repeated — t ← argmin ‖K t + Δ(t_prev) − u‖ — in the outer loop that ``large_strain`` uses
(:func:`~pipeline.inversion.maps.invert_displacement`).  Δ is linear in t and a few per cent
of K t, so the loop contracts by that factor a step: two or three steps settle it, each two
solves with the factorisations kept.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.inversion.large_strain import mirrored_loads


class FiniteBlockModel:
    """Δ(t) on a displacement field's nodes: the finite block's linear surface response less
    the sideways-unbounded layer's, for traction maps on the traction grid.

    Parameters
    ----------
    block
        The block (:class:`~pipeline.mechanics.layer.Block`).
    mesh
        The keywords ``fine_cell_m, fine_extent_m, growth, padding`` of
        :class:`~pipeline.mechanics.finite_block.FiniteBlockCorrection`
        (:meth:`pipeline.effects.FiniteBlock.mesh`).
    x_m, y_m
        The field's nodes, 1-D, apex frame (the meshes are centred on the apex), m.
    max_memory
        The memory budget (the meshes are refused before they are built when over it).

    Raises
    ------
    InputError
        The meshes are over the memory budget, or the field reaches past the block.
    """

    def __init__(self, block, mesh: dict[str, Any], x_m: NDArray, y_m: NDArray,
                 max_memory: str | float | None = None) -> None:
        from pipeline.mechanics.finite_block import FiniteBlockCorrection
        from pipeline.mechanics.layer import check_inside

        self.x_m, self.y_m = np.asarray(x_m, float), np.asarray(y_m, float)
        check_inside(block, self.x_m, self.y_m, "finite_block")  # before the meshes are built
        self.model = FiniteBlockCorrection(block, **mesh, max_memory=max_memory)
        self.calls: list[dict[str, Any]] = []

    def __call__(self, xc: NDArray, yc: NDArray, shear_x_Pa: NDArray, shear_y_Pa: NDArray,
                 pressure_Pa: NDArray) -> NDArray:
        """(2, ny, nx) the lateral Δ on the field's nodes, m, for the maps on (xc, yc)."""
        t0 = time.perf_counter()
        delta, r = self.model.correction_on_grid(
            self.x_m, self.y_m, **mirrored_loads(xc, yc, shear_x_Pa, shear_y_Pa, pressure_Pa))
        lateral = delta[:2]
        # what the field sees of Δ: its uniform part is the free rigid offset's
        varying = lateral - lateral.mean(axis=(1, 2), keepdims=True)
        self.calls.append({"solve_s": time.perf_counter() - t0,
                           "max_abs_delta_m": float(np.abs(lateral).max()),
                           "max_abs_varying_m": float(np.abs(varying).max()),
                           "max_abs_block_m": float(np.abs(r.block_m[:2]).max())})
        return delta[:2]

    def to_dict(self) -> dict[str, Any]:
        """The meshes and each outer step's solve (SI), for ``inversion.json``."""
        return {**self.model.to_dict(), "solves": self.calls}


__all__ = ["FiniteBlockModel"]
