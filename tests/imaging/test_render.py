"""Spot rendering: conservation, no sub-pixel bias, bit depths, noise statistics."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.imaging.render import SpotModel, add_noise, quantize, render_spots
from pipeline.imaging.stack import iter_tiff_stack
from pipeline.io import load_npz
from pipeline.scene import scene_from_dict
from pipeline.synth import synthesize
from tests.conftest import scene_dict


def _centroids(img, bg, xy, w=6):
    out = []
    for x, y in xy:
        ix, iy = int(round(x)), int(round(y))
        win = (bg - img[iy - w:iy + w + 1, ix - w:ix + w + 1]).astype(float)
        yy, xx = np.mgrid[iy - w:iy + w + 1, ix - w:ix + w + 1]
        out.append([(win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()])
    return np.array(out)


def test_absorbed_light_equals_disk_area():
    """∫ P dA = π R² for a normalised PSF: the dot removes contrast·bg·πR² grey-level·px²."""
    m = SpotModel(diameter_px=3.0, sigma_px=0.8, contrast=0.5)
    bg = np.full((40, 40), 100.0)
    img = render_spots(bg, [[20.3, 19.6]], m)
    assert (bg - img).sum() == pytest.approx(100 * 0.5 * np.pi * 1.5**2, rel=1e-4)


@pytest.mark.parametrize(("d", "s"), [(2.0, 0.7), (2.5, 0.5), (4.0, 1.5)])
def test_no_subpixel_bias_float(d, s):
    rng = np.random.default_rng(1)
    m = SpotModel(d, s, 0.6)
    xy = np.array([[20, 20]]) + rng.random((30, 2))
    bg = np.full((44, 44), 180.0)
    errs = np.array([_centroids(render_spots(bg, p[None], m), 180.0, p[None])[0] - p
                     for p in xy])
    assert np.abs(errs).max() < 2e-3


@pytest.mark.parametrize("bits", [8, 16])
def test_synth_frame_positions_against_truth(tmp_path, bits):
    """Noise-free synthetic frames: dot centroids match truth.npz with no bias (< 0.01 px)."""
    s = scene_from_dict(scene_dict(camera={"width_px": 240, "height_px": 200, "bit_depth": bits},
                                   synth={"n_frames": 2}))
    synthesize(s, tmp_path)
    t = load_npz(tmp_path / "truth.npz")
    frame = next(iter_tiff_stack(tmp_path / "stack.tif"))
    assert frame.dtype == (np.uint8 if bits == 8 else np.uint16)
    sel = t["marker_frame"] == 0
    xy = np.stack([t["marker_x_px"][sel], t["marker_y_px"][sel]], axis=1)
    xy = xy[(xy[:, 0] > 8) & (xy[:, 0] < 231) & (xy[:, 1] > 8) & (xy[:, 1] < 191)]
    assert len(xy) >= 15
    bg = s.camera.background_level * (2**bits - 1)
    err = _centroids(frame.astype(float), bg, xy) - xy
    assert np.abs(err.mean(axis=0)).max() < 0.01
    assert np.sqrt((err**2).mean()) < (0.05 if bits == 8 else 0.005)


def test_shot_and_read_noise_statistics():
    rng = np.random.default_rng(2)
    img = np.full((400, 400), 150.0)
    noisy = add_noise(img, rng, 255.0, full_well_electrons=10000.0)
    gain = 10000 / 255
    assert noisy.mean() == pytest.approx(150, rel=1e-3)
    assert noisy.var() == pytest.approx(150 / gain, rel=0.03)
    read = add_noise(img, rng, 255.0, read_noise_DN=3.0)
    assert read.std() == pytest.approx(3.0, rel=0.03)
    assert add_noise(img, rng, 255.0) is img  # no effect named: untouched


def test_quantize_clips_and_rounds():
    q = quantize(np.array([[-3.0, 0.4, 0.6, 300.0]]), 8)
    assert q.dtype == np.uint8 and q.tolist() == [[0, 0, 1, 255]]
    assert quantize(np.array([[70000.0]]), 16).tolist() == [[65535]]
