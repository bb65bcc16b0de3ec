"""The lab's recording end to end: every artefact of data_samples/lab_rough_gradient.toml at
once (dot sizes, focus map, fixed pattern, 12 bits, shading, reflection, dust on optics and
rubber, a force log at 50 Hz whose clock starts 0.37 s before the camera), on a smaller crop
of the camera so the suite stays fast.  Bounds are looser than the issue's targets (measured
with analyses/bench_artefacts.py on the full 512² crop: rms z 1.11, L2 0.062, g 0.249,
force −0.02 %, the first steady frame the truth's)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.displacement import DisplacementField
from pipeline.inversion import StressMap
from pipeline.io import load_npz
from pipeline.run import run_scene
from pipeline.scene import load_scene, scene_from_dict
from tests.conftest import SAMPLES


@pytest.fixture(scope="module")
def lab_run(tmp_path_factory):
    d = load_scene(SAMPLES / "lab_rough_gradient.toml").to_dict()
    d.pop("path")
    d["camera"].update({"width_px": 384, "height_px": 384})
    d["synth"]["n_frames"] = 30
    run = tmp_path_factory.mktemp("lab") / "run"
    run_scene(scene_from_dict(d), run, progress=False, report=False)
    return run


def test_the_lab_s_field_is_calibrated_and_its_steady_window_right(lab_run):
    truth = load_npz(lab_run / "synth" / "truth.npz")
    synth = json.loads((lab_run / "synth" / "synth.json").read_text())
    fld = DisplacementField.load(lab_run / "displacement" / "displacement.npz")
    m = fld.mask
    z = []
    for c in ("ux_m", "uy_m"):
        e = (getattr(fld, c) - truth[c])[m]
        z.append((e - np.median(e)) / fld.sigma_m[m])  # the free rigid offset removed
    z = np.concatenate(z)
    assert 0.8 < np.sqrt(np.mean(z**2)) < 1.25
    assert np.mean(np.abs(z) > 4) < 0.01
    first_true = int(np.flatnonzero(truth["frame_time_s"] >= synth["steady_from_log_s"])[0])
    first = int(np.flatnonzero(fld.steady)[0])
    assert abs(first - first_true) <= 1
    assert synth["first_frame_time_s"] == pytest.approx(0.37)


def test_no_grossly_misread_sample_survives_the_screen(lab_run):
    """Every sample the field accumulates is within 20 µm of its marker's truth (the field's σ
    is ~0.6 µm).  On this recording one marker is misread by 51 and 83 µm in two consecutive
    frames near the field's border; with least-squares planes every plane around it leaned on
    it, its neighbours' residuals grew to 15–30 µm, and it passed the spike test at z 3.5 and
    4.2 (bound 4.7) — and, fitted where the samples lie, pushed the λ rule to the likelihood's.
    The planes are robust fits now."""
    import pandas as pd
    from scipy.spatial import cKDTree

    truth = load_npz(lab_run / "synth" / "truth.npz")
    fld = DisplacementField.load(lab_run / "displacement" / "displacement.npz")
    s = pd.read_csv(lab_run / "displacement" / "samples.csv")
    s = s[s["used"]]
    worst = 0.0
    for f in np.unique(s["frame"]):
        m = truth["marker_frame"] == f
        rows = s[s["frame"] == f]
        _, k = cKDTree(np.column_stack([truth["marker_ref_x_m"][m], truth["marker_ref_y_m"][m]])
                       ).query(rows[["x_m", "y_m"]].to_numpy())
        err = rows["ux_m"].to_numpy() - fld.frame_offsets_m[f, 0] - truth["marker_ux_m"][m][k]
        worst = max(worst, float(np.max(np.abs(err - np.median(err)))))
    assert worst < 20e-6


def test_the_lab_s_maps_meet_the_targets_loosely(lab_run):
    truth = load_npz(lab_run / "synth" / "truth.npz")
    inv = json.loads((lab_run / "invert" / "inversion.json").read_text())
    assert inv["lambda_rule"] in ("discrepancy", "scaled_discrepancy") and inv["converged"]
    st = StressMap.load(lab_run / "invert" / "stress.npz")
    a = float(truth["contact_radius_m"])
    f = round(float(st.x_m[1] - st.x_m[0]) / float(truth["x_m"][1] - truth["x_m"][0]))
    ny, nx = truth["shear_x_Pa"].shape[0] // f, truth["shear_x_Pa"].shape[1] // f
    tr = truth["shear_x_Pa"][:ny * f, :nx * f].reshape(ny, f, nx, f).mean(axis=(1, 3))
    p = truth["pressure_Pa"][:ny * f, :nx * f].reshape(ny, f, nx, f).mean(axis=(1, 3))
    sx = st.shear_x_Pa[:ny, :nx]
    inside = p[:sx.shape[0], :sx.shape[1]] > 0
    tr = tr[:sx.shape[0], :sx.shape[1]]
    assert np.linalg.norm((sx - tr)[inside]) / np.linalg.norm(tr[inside]) < 0.2
    X, Y = np.meshgrid(st.x_m[:sx.shape[1]], st.y_m[:sx.shape[0]])
    core = np.hypot(X, Y) < 0.7 * a
    c = np.linalg.lstsq(np.column_stack([np.ones(core.sum()), X[core] / a]), -sx[core],
                        rcond=None)[0]
    assert c[1] / c[0] == pytest.approx(0.25, abs=0.08)  # the gradient along sliding
    synth = json.loads((lab_run / "synth" / "synth.json").read_text())
    assert -inv["friction_force_N"][0] == pytest.approx(synth["friction_force_N"], rel=0.02)
