"""A lab's artefacts in the synthesis, each checked against its definition (pipeline.effects).

Oracles: a blurred disk's integrated darkness is contrast · πR² (the PSF is normalised) and its
per-axis second moment R²/4 + σ² + 1/12 px² (disk, Gaussian and pixel box convolve); fixed
patterns are the same in every frame; dust on the rubber moves by the block's translation; the
force log's clock puts frame 0 at its offset.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import tifffile

from pipeline.errors import InputError
from pipeline.imaging.camera import CameraGeometry
from pipeline.imaging.markers import DetectionSettings, detect_stack
from pipeline.imaging.render import quantize, render_dots
from pipeline.io import load_npz
from pipeline.scene import scene_from_dict
from pipeline.synth import (
    EFFECTS,
    background_image,
    defocus_sigma_px,
    fixed_pattern,
    rubber_dust_spots,
    synthesize,
)
from tests.conftest import scene_dict


def _scene(effects, **changes):
    return scene_from_dict(scene_dict(scene={"effects": list(effects)}, **changes))


def _moments(img, bg):
    dark = bg - img
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]].astype(float)
    m0 = dark.sum()
    cx, cy = (dark * xx).sum() / m0, (dark * yy).sum() / m0
    return m0, (dark * (xx - cx) ** 2).sum() / m0, cx, cy


@pytest.mark.parametrize(("d", "s"), [(2.0, 0.7), (3.0, 0.7), (2.0, 1.5)])
def test_dots_of_any_size_and_blur_have_the_disk_s_area_and_moments(d, s):
    bg = np.full((41, 41), 1000.0)
    c = 0.01  # faint: the darkness is linear in the PSF fraction
    img = render_dots(bg, [[20.3, 19.6]], [d], [s], c)
    m0, var, cx, cy = _moments(img, bg)
    R = d / 2
    # the node grid of render_dots rounds d and s to 0.05 px: exact here
    assert m0 == pytest.approx(1000 * c * np.pi * R**2, rel=2e-3)
    assert var == pytest.approx(R**2 / 4 + s**2 + 1 / 12, rel=0.02)
    assert (cx, cy) == pytest.approx((20.3, 19.6), abs=1e-3)


def test_dot_size_spread_is_one_draw_per_marker():
    sc = _scene(["dot_size_spread"], effect={"dot_size_spread": {"relative_sd": 0.1}})
    q = sc.params("dot_size_spread")
    cam = CameraGeometry.from_scene(sc)
    i, j = np.meshgrid(np.arange(-30, 30), np.arange(-30, 30))
    i, j = i.ravel(), j.ravel()
    xy = np.zeros((i.size, 2))
    d0 = np.full(i.size, 2.0)
    d1, s1 = EFFECTS["dot_size_spread"](sc, q, i, j, xy, 0.0, cam, d0, np.full(i.size, 0.7))
    f = d1 / 2.0 - 1
    assert np.std(f) == pytest.approx(0.1, rel=0.1) and abs(np.mean(f)) < 0.01
    assert np.max(np.abs(f)) <= 0.3 + 1e-12  # clipped at 3 sd
    assert np.array_equal(s1, np.full(i.size, 0.7))  # the blur is not the size's business
    # the same marker has the same size in a later frame, anywhere in the image
    d2, _ = EFFECTS["dot_size_spread"](sc, q, i[::-1], j[::-1], xy + 50, 3.0, cam, d0, s1)
    assert np.array_equal(d2[::-1], d1)


def test_focus_map_follows_its_definition_in_space_and_time():
    sc = _scene(["focus_map"], effect={"focus_map": {"sigma_center_px": 0.3,
                                                      "sigma_corner_px": 1.2,
                                                      "drift_px_per_s": 0.1}})
    q = sc.params("focus_map")
    cam = CameraGeometry.from_scene(sc)  # 96 × 80 px
    centre = [[47.5, 39.5]]
    corners = [[0, 0], [95, 79], [0, 79], [95, 0]]
    assert defocus_sigma_px(q, cam, centre, 0.0) == pytest.approx([0.3])
    np.testing.assert_allclose(defocus_sigma_px(q, cam, corners, 0.0), 1.2)
    assert defocus_sigma_px(q, cam, centre, 2.0) == pytest.approx([0.5])
    # in the images: a corner dot is wider than a central one by the definition's amount
    d, s = EFFECTS["focus_map"](sc, q, np.zeros(2, int), np.zeros(2, int),
                                np.array([centre[0], corners[0]], float), 0.0, cam,
                                np.full(2, 2.0), np.full(2, 0.7))
    assert s == pytest.approx([np.hypot(0.7, 0.3), np.hypot(0.7, 1.2)])


def test_fixed_pattern_is_the_same_in_every_frame_and_the_reference(tmp_path):
    base = {"camera": {"bit_depth": 16}, "synth": {"n_frames": 3}}
    fp = synthesize(_scene(["fixed_pattern_noise"], **base), tmp_path / "fp")
    synthesize(_scene([], **base), tmp_path / "clean")
    assert fp.summary["effects"][0]["name"] == "fixed_pattern_noise"
    a = tifffile.imread(tmp_path / "fp" / "stack.tif").astype(float)
    b = tifffile.imread(tmp_path / "clean" / "stack.tif").astype(float)
    ra = tifffile.imread(tmp_path / "fp" / "reference.tif").astype(float)
    rb = tifffile.imread(tmp_path / "clean" / "reference.tif").astype(float)
    sc = _scene(["fixed_pattern_noise"], **base)
    gain, offset = fixed_pattern(sc, sc.params("fixed_pattern_noise"), a.shape[1:])
    for frame, clean_frame in [*zip(a, b, strict=True), (ra, rb)]:
        np.testing.assert_allclose(frame, np.rint(clean_frame * gain + offset), atol=1.0)
    assert np.std(gain - 1) == pytest.approx(0.01, rel=0.1)
    assert np.std(offset) == pytest.approx(np.hypot(2.0, 1.0), rel=0.25)


def test_lens_reflection_is_a_ring_about_the_apex_in_loaded_frames_only():
    sc = _scene(["lens_reflection"], camera={"width_px": 500, "height_px": 500},
                effect={"lens_reflection": {"radius_m": 1.7e-3, "width_m": 60e-6,
                                            "contrast": 0.04}})
    cam = CameraGeometry.from_scene(sc)
    plain = background_image(_scene([], camera={"width_px": 500, "height_px": 500}), cam,
                             1.4e-3, True)
    ring = background_image(sc, cam, 1.4e-3, True)
    ratio = ring / plain - 1
    yy, xx = np.mgrid[0:500, 0:500]
    r = np.hypot((xx - 249.5) * 10e-6, (yy - 249.5) * 10e-6)
    np.testing.assert_allclose(ratio, 0.04 * np.exp(-0.5 * ((r - 1.7e-3) / 60e-6) ** 2),
                               atol=1e-12)
    assert np.array_equal(background_image(sc, cam, 1.4e-3, False), plain)


def test_dust_on_the_rubber_moves_with_the_block_and_optics_dust_does_not():
    sc = _scene(["rubber_dust"], camera={"width_px": 400, "height_px": 400},
                synth={"n_frames": 20})
    q = sc.params("rubber_dust")
    cam = CameraGeometry.from_scene(sc)
    xy0, d0, s0, c0 = rubber_dust_spots(sc, q, cam, np.array([0.0, 0.0]))
    xy1, d1, _, _ = rubber_dust_spots(sc, q, cam, np.array([300e-6, 0.0]))
    # the spots seen in both frames are the same spots, 30 px further along x
    moved = {(round(x - 30, 6), round(y, 6)) for x, y in xy1}
    common = [(round(x, 6), round(y, 6)) in moved for x, y in xy0]
    assert sum(common) >= 0.6 * len(xy0) > 0
    # density: per_mm2 spots on the 4 × 4 mm field (Poisson), of the stated sizes
    assert 0.5 * 0.5 * 16 < len(xy0) < 2.0 * 0.5 * 16 + 10
    assert d0.min() >= 20e-6 / 10e-6 - 1e-9 and d0.max() <= 150e-6 / 10e-6 + 1e-9
    optics = _scene(["dust"], camera={"width_px": 400, "height_px": 400})
    a = background_image(optics, cam, 1.4e-3, True)
    assert np.array_equal(a, background_image(optics, cam, 1.4e-3, False))  # fixed in image


def test_bit_depth_12_saturates_at_4095_and_a_wrong_depth_is_refused(tmp_path):
    img = quantize(np.array([[-3.0, 100.4, 4095.6, 9000.0]]), 12)
    assert img.dtype == np.uint16 and img.tolist() == [[0, 100, 4095, 4095]]
    sc = _scene(["read_noise"], camera={"bit_depth": 12, "background_level": 0.95},
                effect={"read_noise": {"sd_DN": 60.0}})
    synthesize(sc, tmp_path / "s")
    stack = tifffile.imread(tmp_path / "s" / "stack.tif")
    assert stack.dtype == np.uint16 and stack.max() == 4095  # clipped at the 12-bit full scale
    settings = DetectionSettings.from_scene(sc)
    assert settings.full_scale_DN == 4095
    _, per_frame = detect_stack(list(stack), settings, source="stack.tif")
    assert sum(r["rejected"].get("saturated", 0) for r in per_frame) > 0
    wrong = stack.astype(np.uint16) * 16  # a 16-bit stack declared 12-bit
    with pytest.raises(InputError, match=r"stack.tif: frame 0: grey level .* 12-bit"):
        detect_stack(list(wrong), settings, source="stack.tif")


def test_force_log_clock_puts_frame_0_at_its_offset(tmp_path):
    sc = _scene(["force_log_clock"], effect={"force_log_clock": {"offset_s": 0.37}},
                synth={"n_frames": 10})
    r = synthesize(sc, tmp_path / "c")
    log = pd.read_csv(tmp_path / "c" / "force_log.csv")
    t = load_npz(tmp_path / "c" / "truth.npz")
    assert sc.first_frame_time_s() == 0.37 and r.summary["first_frame_time_s"] == 0.37
    assert log["time_s"].iloc[0] == 0.0 and log["stage_position_m"].iloc[0] == 0.0
    np.testing.assert_allclose(t["frame_time_s"], 0.37 + np.arange(10) / 10.0)
    # the frames see the stage where the log has it at their time on the log's clock
    stage = np.interp(t["frame_time_s"], log["time_s"], log["stage_position_m"])
    np.testing.assert_allclose(t["translation_m"][:, 0], stage, rtol=1e-7, atol=1e-12)
    assert log["time_s"].iloc[-1] == pytest.approx(0.37 + 0.9, abs=0.02)
