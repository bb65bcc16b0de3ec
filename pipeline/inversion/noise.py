"""The displacement field's noise level, read from the field itself.

The inversion weighs each cell by its stated σ; where the misfit shows the data noisier than
that (the discrepancy principle cannot be met), the λ rule needs the true level.  A measured
field is smooth on the scale of a cell (the layer's displacement varies over the contact
radius), so its second differences between neighbouring cells are noise: for independent
errors, d = u₋ − 2u₀ + u₊ has variance σ₋² + 4σ₀² + σ₊².  The robust spread of
d / √(σ₋² + 4σ₀² + σ₊²) over the field — along x and along y, both components — is the factor
by which the stated σ is too small or too large.  A median, so the few cells where the field
bends sharply (the contact edge) do not count.

The errors are not all independent from cell to cell: what a marker carries through every
frame (its measured reference position's error) is shared by every cell its track crosses.
:class:`Whitening` is the inversion's weighting with that correlation in it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, sparse
from scipy.sparse import csgraph

from pipeline.errors import InputError

if TYPE_CHECKING:
    from pipeline.displacement import TrackErrors

#: Fewer second differences than this: no estimate (NaN).
MIN_DIFFERENCES = 50


def second_difference_scale(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray,
                            shared: TrackErrors | None = None) -> float:
    """Ratio of the field's noise to its stated σ, from second differences between cells.

    Parameters
    ----------
    ux_m, uy_m, sigma_m
        The displacement field and its stated standard error per cell, 2-D [y, x], m; NaN
        where a cell has no data.
    shared
        The errors markers share along their tracks (included in ``sigma_m``): three cells
        of one marker's track share its error, which their second difference cancels, so
        its variance is Σ c_i² σ_own,i² + Σ_m s_m² (Σ c_i w_im)², c = (1, −2, 1).

    Returns
    -------
    float
        1.4826 · median |z| over every second difference z (normalised by its stated sd)
        with three data cells in a row, along x and along y; NaN when fewer than
        :data:`MIN_DIFFERENCES`.
    """
    ok = np.isfinite(ux_m) & np.isfinite(uy_m) & np.isfinite(sigma_m) & (sigma_m > 0)
    B = None
    if shared is not None and shared.cell.size:
        B = sparse.csr_matrix((shared.weight, (shared.cell, shared.track)),
                              shape=(ok.size, shared.sd_m.size))
        s2 = shared.sd_m**2
        own = np.nan_to_num(sigma_m.ravel() ** 2) - shared.variance(ok.size)
    z = []
    for axis in (0, 1):
        def sl(k, n, axis=axis):
            idx = [slice(None)] * 2
            idx[axis] = slice(k, n - 2 + k)
            return tuple(idx)

        n = ok.shape[axis]
        if n < 3:
            continue
        both = ok[sl(0, n)] & ok[sl(1, n)] & ok[sl(2, n)]
        if B is None:
            var = sigma_m[sl(0, n)] ** 2 + 4 * sigma_m[sl(1, n)] ** 2 + sigma_m[sl(2, n)] ** 2
        else:
            flat = np.arange(ok.size).reshape(ok.shape)
            idx = [flat[sl(k, n)][both] for k in range(3)]
            V = B[idx[0]] - 2 * B[idx[1]] + B[idx[2]]
            var = np.ones(both.shape)
            var[both] = (own[idx[0]] + 4 * own[idx[1]] + own[idx[2]]
                         + np.asarray(V.multiply(V) @ s2).ravel())
        for u in (ux_m, uy_m):
            d = u[sl(0, n)] - 2 * u[sl(1, n)] + u[sl(2, n)]
            z.append((d / np.sqrt(np.where(both, var, 1.0)))[both])
    z = np.concatenate(z) if z else np.zeros(0)
    if z.size < MIN_DIFFERENCES:
        return float("nan")
    return float(1.4826 * np.median(np.abs(z)))


#: The most cells one marker-linked group may hold: its dense factor is this squared.
MAX_GROUP_CELLS = 6000


@dataclass(frozen=True)
class Whitening:
    """The data's whitening W (Wᵀ W = C⁻¹) on the cells with data.

    A cell's error is its own frames' (independent from cell to cell) plus the errors of
    the markers whose samples it holds, which each marker shares with every other cell its
    track crosses (:class:`~pipeline.displacement.TrackErrors`): C = D + B S Bᵀ, D the own
    part, B the markers' shares, S their shared variances.  Cells linked through markers
    form groups (one marker's track, or a few whose tracks cross the same cells); C is
    block-diagonal over them, and W holds the inverse Cholesky factor of each block — exact,
    and cheap because a track crosses tens of cells.  Without shared errors W = diag(1/σ).

    Attributes
    ----------
    matrix
        W, sparse (n, n).
    groups
        Number of groups of more than one cell.
    largest_group
        Cells in the largest group.
    """

    matrix: sparse.csr_matrix
    groups: int
    largest_group: int

    @classmethod
    def of(cls, sigma_m: NDArray, cells: NDArray, shared: TrackErrors | None,
           size: int) -> Whitening:
        """W for the data cells ``cells`` (flat indices into a grid of ``size``) of whole
        sd ``sigma_m`` (each cell's σ, its markers' shares included), m.

        Raises
        ------
        InputError
            A group of linked cells too large to factor densely.
        """
        n = sigma_m.size
        if shared is None or shared.cell.size == 0:
            return cls(sparse.diags(1.0 / sigma_m).tocsr(), 0, 1 if n else 0)
        pos = np.full(size, -1)
        pos[cells] = np.arange(n)
        row = pos[shared.cell]
        keep = row >= 0
        row, trk, w = row[keep], shared.track[keep], shared.weight[keep]
        T = shared.sd_m.size
        B = sparse.csr_matrix((w, (row, trk)), shape=(n, T))
        s2 = shared.sd_m**2
        own = sigma_m**2 - np.asarray(B.multiply(B) @ s2).ravel()
        # the field's load check keeps σ² above its shared part; a float's rounding cannot
        # make the own part vanish
        own = np.maximum(own, 1e-6 * sigma_m**2)
        graph = sparse.bmat([[None, B], [B.T, None]]).tocsr()
        _, label = csgraph.connected_components(graph, directed=False)
        loaded = np.diff(B.indptr) > 0
        alone = np.flatnonzero(~loaded)  # cells no marker's shared error reaches
        rows, cols, vals = [alone], [alone], [1.0 / sigma_m[alone]]
        linked = np.flatnonzero(loaded)
        order = linked[np.argsort(label[linked], kind="stable")]
        bounds = np.flatnonzero(np.diff(label[order])) + 1
        groups, largest = 0, 1
        for idx in np.split(order, bounds) if order.size else []:
            if idx.size > MAX_GROUP_CELLS:
                raise InputError(
                    f"the markers' shared errors link {idx.size} cells of the field into one "
                    f"group (at most {MAX_GROUP_CELLS}): their covariance would take "
                    f"{idx.size**2 * 8 / 2**30:.1f} GiB dense; the tracks overlap more than a "
                    "sliding contact's recording does")
            groups += idx.size > 1
            largest = max(largest, idx.size)
            Bi = B[idx].toarray()
            C = np.diag(own[idx]) + (Bi * s2) @ Bi.T
            Li = linalg.solve_triangular(linalg.cholesky(C, lower=True), np.eye(idx.size),
                                         lower=True)
            r, c = np.tril_indices(idx.size)
            rows.append(idx[r])
            cols.append(idx[c])
            vals.append(Li[r, c])
        W = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                      np.concatenate(cols))), shape=(n, n))
        return cls(W, groups, largest)

    def apply(self, v: NDArray) -> NDArray:
        """W v."""
        return self.matrix @ v

    def adjoint(self, r: NDArray) -> NDArray:
        """Wᵀ r."""
        return self.matrix.T @ r

    def to_dict(self) -> dict[str, int]:
        return {"groups": self.groups, "largest_group_cells": self.largest_group}
