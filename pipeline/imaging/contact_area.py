"""The contact zone in the images: its radius from the shading of the loaded frames.

In transmitted light the contact zone can look slightly brighter or darker than the rest of
the field (``contact_shading`` in synthetic scenes).  The markers are masked in every frame
(pixels darker than a grey closing of the frame by more than 5 robust sds of that difference,
grown by the dot's size), the frames' median over the unmasked pixels is divided by the
reference image's (so illumination, vignetting and static dust cancel), and the ratio is
fitted by a smooth disc, b + c · ½ erfc((r − a)/w), r measured from a free centre.  The
closing itself is not used as the background: near the contact's edge it lifts the pixels
around each dot towards the brighter side of the ramp, which moved the fitted edge by a pixel
(+10.6 µm on a shaded contact; masked: 0.04 µm).  The contact is "not
visible" when the contrast c is within 5 of its standard deviations of zero.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, optimize, special


@dataclass(frozen=True)
class ContactArea:
    """The contact radius measured in the images.

    Attributes
    ----------
    visible
        Whether the shading was strong enough to measure.
    radius_m, radius_sd_m
        Fitted radius a and its standard deviation (NaN when not visible), m.
    center_m, center_sd_m
        Fitted centre in the lens frame and its sd (inflated like the radius's), m; NaN when
        not visible.
    contrast, contrast_sd
        Relative brightness change c inside the contact, and its sd.
    edge_width_m
        Width w of the fitted edge, m.
    frames
        Frames used.
    """

    visible: bool
    radius_m: float
    radius_sd_m: float
    center_m: tuple[float, float]
    contrast: float
    contrast_sd: float
    edge_width_m: float
    frames: int
    center_sd_m: tuple[float, float] = (float("nan"), float("nan"))

    @property
    def area_m2(self) -> float:
        return float(np.pi * self.radius_m**2)

    def to_dict(self) -> dict:
        return asdict(self) | {"area_m2": self.area_m2}


def _clean(frame: NDArray, dot_px: float) -> NDArray:
    """The frame with its dots (and anything as dark and small) set to NaN."""
    f = frame.astype(float)
    size = max(3, int(2 * round(dot_px) + 3))
    lift = ndimage.grey_closing(f, size=(size, size)) - f  # > 0 in noise, large on a dot
    mid = float(np.median(lift))
    spread = 1.4826 * float(np.median(np.abs(lift - mid)))
    dots = ndimage.binary_dilation(lift > mid + 5 * max(spread, 1e-12),
                                   iterations=int(round(dot_px)) + 2)
    return np.where(dots, np.nan, f)


def measure_contact_area(frames, reference: NDArray, pixel_size_m: float,
                         center_px: tuple[float, float], dot_diameter_px: float,
                         max_frames: int = 20, guess_radius_m: float | None = None,
                         n_frames: int | None = None) -> ContactArea:
    """Fit the contact zone's radius on the shading ratio (loaded / reference background).

    Parameters
    ----------
    frames
        Iterable of loaded frames, read once and streamed: every k-th frame is kept (k from
        ``n_frames``), at most ``max_frames`` of them, so memory stays bounded.
    reference
        The unloaded block's image.
    pixel_size_m
        Pixel size in the lens frame, m.
    center_px
        (x, y) pixel of the lens-frame origin (the first guess of the centre).
    dot_diameter_px
        Marker size, to size the closing that removes them.
    guess_radius_m
        First guess of a (e.g. Hertz); default a quarter of the field.
    """
    every = max(1, (n_frames or max_frames) // max_frames)
    take = []
    for i, f in enumerate(frames):
        if i % every == 0 and len(take) < max_frames:
            take.append(_clean(f, dot_diameter_px))
    if not take:
        raise ValueError("no frame to measure the contact on")
    with warnings.catch_warnings():  # a pixel masked in every frame stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(np.stack(take), axis=0)
    ref = _clean(reference, dot_diameter_px)
    ratio = med / np.where(ref > 0, ref, np.nan)
    step = 4
    H, W = ratio.shape
    yy, xx = np.mgrid[0:H:step, 0:W:step].astype(float)
    z = ratio[::step, ::step]
    seen = np.isfinite(z)
    z, xx, yy = z[seen], xx[seen], yy[seen]
    X = (xx - center_px[0]) * pixel_size_m
    Y = (yy - center_px[1]) * pixel_size_m
    a0 = guess_radius_m or 0.25 * min(H, W) * pixel_size_m

    def model(q):
        b, c, a, w, x0, y0 = q
        r = np.hypot(X - x0, Y - y0)
        return b * (1 + c * 0.5 * special.erfc((r - a) / max(abs(w), 1e-12)))

    def resid(q):
        return (model(q) - z).ravel()

    q0 = [float(np.median(z)), 0.0, a0, 5 * pixel_size_m, 0.0, 0.0]
    # the sign of the contrast from the inside against the outside
    r0 = np.hypot(X, Y)
    inside, outside = z[r0 < 0.7 * a0], z[r0 > 1.3 * a0]
    if inside.size and outside.size:
        q0[1] = float(np.median(inside) / np.median(outside) - 1)
        q0[0] = float(np.median(outside))
        # no shading to speak of: say so without a fit (which would wander on noise)
        noise = 1.4826 * float(np.median(np.abs(outside - np.median(outside))))
        c_sd = 1.25 * noise / max(q0[0], 1e-300) / np.sqrt(inside.size)
        if abs(q0[1]) <= max(1e-3, 5 * c_sd):
            return ContactArea(False, float("nan"), float("nan"), (float("nan"), float("nan")),
                               q0[1], c_sd, float("nan"), len(take))
    fit = optimize.least_squares(resid, q0, x_scale=[1, 0.01, a0, 10 * pixel_size_m, a0, a0],
                                 max_nfev=300)
    J = fit.jac
    dof = max(z.size - 6, 1)
    s2 = float(np.sum(fit.fun**2) / dof)
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        sd = np.full(6, np.inf)
    b, c, a, w, x0, y0 = fit.x
    visible = bool(abs(c) > 5 * sd[1] and abs(c) > 1e-3 and 0 < a < 0.6 * min(H, W) *
                   pixel_size_m)
    # pixels are not independent after the median and the masks: the sd is inflated by the
    # closing's footprint (its side in samples of the fit grid); and the edge model is only
    # as good as half a pixel, a systematic floor (measured radius errors: −0.13 px on
    # hard_low_snr, +0.05 px on a shaded contact, +0.37 px with the lab's reflection ring and
    # dust, +0.09 px at the seed's camera — analyses/bench_artefacts.py)
    inflate = max(1.0, (2 * round(dot_diameter_px) + 3) / step)
    floor = 0.5 * pixel_size_m
    radius_sd = float(np.hypot(sd[2] * inflate, floor))
    center_sd = tuple(float(np.hypot(v * inflate, floor)) for v in sd[4:6])
    return ContactArea(visible=visible, radius_m=float(a) if visible else float("nan"),
                       radius_sd_m=radius_sd if visible else float("nan"),
                       center_m=(float(x0), float(y0)) if visible else (float("nan"),) * 2,
                       contrast=float(c),
                       contrast_sd=float(sd[1]), edge_width_m=float(abs(w)), frames=len(take),
                       center_sd_m=center_sd if visible else (float("nan"), float("nan")))


__all__ = ["ContactArea", "measure_contact_area"]
