"""The displacement field's noise level, read from the field itself.

The inversion weighs each cell by its stated σ; where the misfit shows the data noisier than
that (the discrepancy principle cannot be met), the λ rule needs the true level.  A measured
field is smooth on the scale of a cell (the layer's displacement varies over the contact
radius), so its second differences between neighbouring cells are noise: for independent
errors, d = u₋ − 2u₀ + u₊ has variance σ₋² + 4σ₀² + σ₊².  The robust spread of
d / √(σ₋² + 4σ₀² + σ₊²) over the field — along x and along y, both components — is the factor
by which the stated σ is too small or too large.  A median, so the few cells where the field
bends sharply (the contact edge) do not count.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Fewer second differences than this: no estimate (NaN).
MIN_DIFFERENCES = 50


def second_difference_scale(ux_m: NDArray, uy_m: NDArray, sigma_m: NDArray) -> float:
    """Ratio of the field's noise to its stated σ, from second differences between cells.

    Parameters
    ----------
    ux_m, uy_m, sigma_m
        The displacement field and its stated standard error per cell, 2-D [y, x], m; NaN
        where a cell has no data.

    Returns
    -------
    float
        1.4826 · median |z| over every second difference z (normalised by its stated sd)
        with three data cells in a row, along x and along y; NaN when fewer than
        :data:`MIN_DIFFERENCES`.
    """
    ok = np.isfinite(ux_m) & np.isfinite(uy_m) & np.isfinite(sigma_m) & (sigma_m > 0)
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
        var = sigma_m[sl(0, n)] ** 2 + 4 * sigma_m[sl(1, n)] ** 2 + sigma_m[sl(2, n)] ** 2
        for u in (ux_m, uy_m):
            d = u[sl(0, n)] - 2 * u[sl(1, n)] + u[sl(2, n)]
            z.append((d / np.sqrt(np.where(both, var, 1.0)))[both])
    z = np.concatenate(z) if z else np.zeros(0)
    if z.size < MIN_DIFFERENCES:
        return float("nan")
    return float(1.4826 * np.median(np.abs(z)))
