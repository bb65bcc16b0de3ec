"""Lattice fit and indexing, including displacements of more than one pitch."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.imaging.lattice import fit_lattice, index_frame, index_stack

PITCH = 40.0


def _lattice(n=15, angle=0.05, origin=(20.0, 30.0)):
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    i, j = i.ravel(), j.ravel()
    c, s = np.cos(angle), np.sin(angle)
    xy = np.stack([origin[0] + PITCH * (c * i - s * j), origin[1] + PITCH * (s * i + c * j)], 1)
    return i, j, xy


def _bump(ref_xy, centre, amplitude, width):
    """A smooth displacement of the block, towards −x, peaking at ``amplitude`` px."""
    r2 = ((ref_xy - centre) ** 2).sum(axis=1)
    u = np.zeros_like(ref_xy)
    u[:, 0] = -amplitude * np.exp(-r2 / width**2)
    return u


def test_fit_recovers_pitch_angle_and_regularity():
    rng = np.random.default_rng(0)
    i, j, xy = _lattice()
    noisy = xy + rng.normal(0, 0.05, xy.shape)
    lat = fit_lattice(noisy, np.full(len(xy), 0.05), expected_pitch_px=PITCH)
    assert lat.pitch_px == pytest.approx(PITCH, abs=2e-3)
    assert lat.angle_rad == pytest.approx(0.05, abs=1e-4)
    assert lat.residual_px < 0.1 and len(lat.i) == len(xy)
    assert not lat.use_measured  # regular within the noise: use the fitted sites
    # a lattice with real irregularities keeps the measured positions
    irregular = xy + rng.normal(0, 1.0, xy.shape)
    assert fit_lattice(irregular, np.full(len(xy), 0.05)).use_measured


def test_non_lattice_image_is_refused():
    rng = np.random.default_rng(1)
    with pytest.raises(InputError, match="do not form a square lattice"):
        fit_lattice(rng.random((200, 2)) * 600, source="ref.tif")
    _, _, xy = _lattice()
    with pytest.raises(InputError, match="scene's pitch"):
        fit_lattice(xy, expected_pitch_px=25.0)
    with pytest.raises(InputError, match="at least 9"):
        fit_lattice(xy[:5])


@pytest.mark.parametrize("amplitude_pitches", [1.0, 2.0])
def test_indices_survive_displacements_of_pitches(amplitude_pitches):
    """The displacement builds up over frames (start-up) while the block slides: tracking
    and neighbour links keep every index right where nearest sites would be wrong."""
    i, j, ref = _lattice(n=18)
    lat = fit_lattice(ref, np.full(len(ref), 0.02))
    centre = np.array([360.0, 360.0])
    n_frames = 14
    step = np.array([8.0, 0.0])
    frames, truth, shifts = [], [], []
    for f in range(n_frames):
        shift = step * f
        build = min(1.0, f / 8)  # friction builds up over 8 frames
        pos = ref + shift
        xy = pos + _bump(pos, centre, build * amplitude_pitches * PITCH, 3.5 * PITCH)
        inside = (xy > 0).all(axis=1) & (xy < 700).all(axis=1)
        frames.append(xy[inside])
        truth.append(np.stack([i[inside], j[inside]], 1))
        shifts.append(shift)
    six = index_stack(lat, frames, np.array(shifts))
    off = np.array([i[0] - lat.i[0], j[0] - lat.j[0]])  # the fit numbers sites from its centre
    for f in range(n_frames):
        fi, ok = six.frames[f], six.valid[f]
        assert ok.mean() > 0.97
        got = np.stack([fi.i[ok], fi.j[ok]], 1) + off
        assert np.array_equal(got, truth[f][ok]), f"frame {f}"
    # nearest-site indexing alone would have failed on the last frame
    last = frames[-1]
    si, sj = lat.nearest_site(last - shifts[-1])
    assert (np.stack([si, sj], 1) + off != truth[-1]).any(axis=1).sum() > 5


def test_dust_fixed_in_the_image_is_never_a_valid_marker():
    i, j, ref = _lattice(n=10)
    lat = fit_lattice(ref, np.full(len(ref), 0.02))
    dust = np.array([[101.0, 205.0], [250.0, 150.0]])  # fixed in the image
    frames, shifts = [], []
    for f in range(8):
        shift = np.array([13.0 * f, 0.0])
        frames.append(np.vstack([ref + shift, dust]))
        shifts.append(shift)
    six = index_stack(lat, frames, np.array(shifts))
    for f in range(8):
        assert not six.valid[f][-2:].any()
        assert six.valid[f][:-2].mean() > 0.95


def test_single_frame_seeding_through_the_far_field():
    """Without tracking, one frame is indexed from its far field: 0.7 pitch at the centre
    defeats nearest sites (> 0.5 pitch) but not the neighbour links."""
    i, j, ref = _lattice(n=16)
    lat = fit_lattice(ref, np.full(len(ref), 0.02))
    xy = ref + _bump(ref, np.array([300.0, 300.0]), 0.7 * PITCH, 3.5 * PITCH)
    si, sj = lat.nearest_site(xy)
    assert (si + i[0] - lat.i[0] != i).sum() > 3
    fi = index_frame(lat, xy, np.zeros(2), None, np.zeros(2))
    assert fi.indexed.all() and fi.seeded > 0
    assert np.array_equal(fi.i + i[0] - lat.i[0], i) and np.array_equal(fi.j + j[0] - lat.j[0], j)


def test_a_camera_that_starts_during_the_start_up_indexes_its_first_frame():
    """The first frame is already displaced: a pitch at the contact, and the far field 0.2
    pitch at the image's edge (more than a seed's tolerance, 0.15 pitch).  Seeds from far
    from the apex, once the far field's common displacement is removed, index every dot; best
    residuals first anywhere pick the dots displaced by a whole pitch onto the wrong sites."""
    i, j, ref = _lattice(n=16)
    lat = fit_lattice(ref, np.full(len(ref), 0.02))
    apex = np.array([300.0, 300.0])
    xy = ref + _bump(ref, apex, 1.0 * PITCH, 2.5 * PITCH) + np.array([-0.2 * PITCH, 0.0])
    off = np.array([i[0] - lat.i[0], j[0] - lat.j[0]])
    fi = index_frame(lat, xy, np.zeros(2), None, np.zeros(2), seed_from_px=apex)
    assert fi.indexed.mean() > 0.97
    good = np.stack([fi.i, fi.j], 1) + off
    assert np.array_equal(good[fi.indexed], np.stack([i, j], 1)[fi.indexed])
    blind = index_frame(lat, xy, np.zeros(2), None, np.zeros(2))
    got = np.stack([blind.i, blind.j], 1) + off
    wrong = blind.indexed & (got != np.stack([i, j], 1)).any(axis=1)
    assert blind.indexed.sum() < 0.5 * len(i) or wrong.sum() > 3
