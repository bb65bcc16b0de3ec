"""Cramér–Rao lower bound of marker localisation for the rendered spot model.

The physical limit of localising a dot: no unbiased estimator of the centre has a smaller
variance than [I⁻¹]_xx, where I is the Fisher information of the pixel grey levels.  With
shot noise (Poisson on electrons, gain g electrons/DN) and Gaussian read noise σ_r, a pixel of
mean μ has variance μ/g + σ_r², and I_jk = Σ_pixels ∂_jμ ∂_kμ / var.  The unknowns are the
centre (x, y), the background level and the contrast, so the bound includes the cost of not
knowing them.  Derivatives are central differences of the exact renderer.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pipeline.imaging.render import SpotModel, render_spots


def crlb_px(
    model: SpotModel,
    background_DN: float,
    full_scale_DN: float,
    full_well_electrons: float | None,
    read_noise_DN: float | None,
    centres: NDArray | None = None,
    supersampling: int = 8,
    half_window: int = 8,
) -> NDArray[np.float64]:
    """Cramér–Rao bound of the x and y position, px, at each sub-pixel centre.

    Parameters
    ----------
    model
        The spot.
    background_DN
        Background grey level, DN.
    full_scale_DN
        Grey level of the full well, DN.
    full_well_electrons, read_noise_DN
        Noise model (``None`` for absent).
    centres
        Sub-pixel offsets (N, 2) in [0, 1); default a 4 × 4 grid.

    Returns
    -------
    ndarray, shape (N, 2)
        Standard-deviation bounds of x and y, px.
    """
    if centres is None:
        g = (np.arange(4) + 0.5) / 4
        centres = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    gain = None if full_well_electrons is None else full_well_electrons / full_scale_DN
    n = 2 * half_window + 1
    bg = np.full((n, n), float(background_DN))
    out = []
    h = 1e-3
    for c in np.asarray(centres, float):
        p = np.array([half_window, half_window]) + c

        def mu(dx=0.0, dy=0.0, contrast=model.contrast, p=p):
            m = SpotModel(model.diameter_px, model.sigma_px, contrast)
            return render_spots(bg, (p + [dx, dy])[None], m, supersampling)

        m0 = mu()
        d = [
            (mu(h, 0) - mu(-h, 0)) / (2 * h),
            (mu(0, h) - mu(0, -h)) / (2 * h),
            m0 / background_DN,  # ∂/∂background: the spot scales with it
            (mu(contrast=model.contrast + 1e-4) - mu(contrast=model.contrast - 1e-4)) / 2e-4,
        ]
        var = np.zeros_like(m0)
        if gain is not None:
            var = var + m0 / gain
        if read_noise_DN:
            var = var + read_noise_DN**2
        if not np.any(var > 0):
            raise ValueError("the CRLB needs some noise (shot or read)")
        D = np.stack([v.ravel() for v in d])
        info = (D / var.ravel()) @ D.T
        cov = np.linalg.inv(info)
        out.append(np.sqrt([cov[0, 0], cov[1, 1]]))
    return np.array(out)
