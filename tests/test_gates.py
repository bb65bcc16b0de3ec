"""Garbage in never gives confident numbers out: each plausibility gate, through the CLI.

Every case asserts the exit code (2: the user's mistake), a one-line message that names the
culprit, and that the failing stage left nothing half-written.  The stacks are variants of one
small synthetic recording (220 × 200 px, 14 frames), synthesised once for the module.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import time

import cv2
import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.errors import InputError
from pipeline.imaging.stack import open_stack, write_tiff_stack
from pipeline.io import TMP_PREFIX, FolderLock, load_npz, save_npz
from pipeline.run import run_scene
from pipeline.scene import load_scene
from tests.conftest import scene_dict, write_toml

TINY = {"scene": {"effects": ["read_noise"]}, "camera": {"width_px": 220, "height_px": 200},
        "synth": {"n_frames": 14}}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A synthetic run of the tiny scene: its synth folder is the 'recording'."""
    root = tmp_path_factory.mktemp("rec")
    scene = write_toml(root / "tiny.toml", scene_dict(**TINY))
    run_scene(load_scene(scene), root / "run", report=False)
    return root / "run"


def experiment(tmp_path, recording, stack=None, log=None, **changes):
    """An experiment scene reading the recording's files (or the replacements given)."""
    syn = recording / "synth"
    d = scene_dict(**{**TINY, **changes, "synth": None})
    d["inputs"] = {"stack": str(stack or syn / "stack.tif"),
                   "reference": str(syn / "reference.tif"),
                   "force_log": str(log or syn / "force_log.csv")}
    d["scene"]["effects"] = []
    return write_toml(tmp_path / "exp.toml", d)


def one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    for n in needles:
        assert n in err, err
    return err


def nothing_half_written(folder):
    """The stage that failed published nothing and left no temporary."""
    if folder.exists():
        assert not any(p.name.startswith(TMP_PREFIX) for p in folder.rglob("*"))
        assert not (folder / "stage.json").exists()


# --- images ---------------------------------------------------------------------------------


def _frames(recording):
    return list(open_stack(recording / "synth" / "stack.tif"))


def test_a_dotless_stack_is_no_marker_lattice(tmp_path, recording, capsys):
    frames = [cv2.medianBlur(f, 9) for f in _frames(recording)]  # the dots filtered away
    write_tiff_stack(tmp_path / "dotless.tif", frames)
    scene = experiment(tmp_path, recording, stack=tmp_path / "dotless.tif")
    assert main(["run", str(scene), "--out", str(tmp_path / "r"), "-q"]) == 2
    one_line_error(capsys, "dotless.tif", "no marker lattice found in frame 0")
    nothing_half_written(tmp_path / "r" / "displacement")
    assert not (tmp_path / "r" / "invert").exists()


def test_a_noise_stack_is_no_marker_lattice(tmp_path, recording, capsys):
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (200, 220), dtype=np.uint8) for _ in range(14)]
    write_tiff_stack(tmp_path / "noise.tif", frames)
    scene = experiment(tmp_path, recording, stack=tmp_path / "noise.tif")
    assert main(["run", str(scene), "--out", str(tmp_path / "r"), "-q"]) == 2
    err = one_line_error(capsys, "noise.tif")
    assert "no marker lattice found in frame" in err or "no marker dot found" in err
    nothing_half_written(tmp_path / "r" / "displacement")


def test_a_lossy_video_is_flagged(tmp_path, recording, capsys):
    frames = _frames(recording)
    h, w = frames[0].shape
    vw = cv2.VideoWriter(str(tmp_path / "rec.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10,
                         (w, h), isColor=False)
    for f in frames:
        vw.write(f)
    vw.release()
    assert open_stack(tmp_path / "rec.avi").lossy
    assert not open_stack(recording / "synth" / "stack.tif").lossy
    assert main(["detect", str(tmp_path / "rec.avi"), "--out", str(tmp_path / "m.csv"),
                 "--diameter-px", "2", "-q"]) == 0
    assert "warning: " in capsys.readouterr().err and "MJPG is lossy" in \
        open_stack(tmp_path / "rec.avi").lossy_warning()


def test_run_reads_a_folder_of_png_frames_like_the_tiff(tmp_path, recording):
    folder = tmp_path / "frames"
    folder.mkdir()
    for k, f in enumerate(_frames(recording)):
        cv2.imwrite(str(folder / f"frame_{k}.png"), f)  # natural order: 0, 1, ..., 10, ...
    tif = run_scene(load_scene(experiment(tmp_path, recording)), tmp_path / "a", report=False)
    png = run_scene(load_scene(experiment(tmp_path, recording, stack=folder)), tmp_path / "b",
                    report=False)
    ta, tb = (pd.read_csv(d / "detect" / "markers.csv") for d in (tmp_path / "a", tmp_path / "b"))
    pd.testing.assert_frame_equal(ta, tb)
    assert [s["stage"] for s in png.stages] == [s["stage"] for s in tif.stages]


# --- force logs -----------------------------------------------------------------------------


def _log(recording):
    return pd.read_csv(recording / "synth" / "force_log.csv")


@pytest.mark.parametrize("case, needles", [
    ("mN", ("normal_force_N", "1000", "unit error")),
    ("negative", ("tangential_force_N", "must be positive")),
    ("ramp", ("no steady sliding plateau", "accept_transient")),
    ("stage_mm", ("stage_position_m", "1000", "unit error")),
    ("time_ms", ("stage moves at", "10^-3", "time_s and stage_position_m")),
    ("stage_10pc", ("stage_position_m disagrees with the markers", "% of [sliding]")),
])
def test_implausible_force_logs_are_refused(tmp_path, recording, capsys, case, needles):
    log = _log(recording)
    if case == "mN":
        log["normal_force_N"] *= 1e3
        log["tangential_force_N"] *= 1e3
    elif case == "negative":
        log["tangential_force_N"] *= -1
    elif case == "ramp":
        t = log["time_s"]
        log["tangential_force_N"] = 3.0 * t / t.iloc[-1]
    elif case == "stage_mm":
        log["stage_position_m"] *= 1e3
    elif case == "time_ms":
        log["time_s"] *= 1e3
    else:  # a sensor 10 % off: within the scene's speed band, but not the markers' motion
        log["stage_position_m"] *= 1.1
    log.to_csv(tmp_path / "log.csv", index=False)
    scene = experiment(tmp_path, recording, log=tmp_path / "log.csv")
    assert main(["run", str(scene), "--out", str(tmp_path / "r"), "-q"]) == 2
    err = one_line_error(capsys, "log.csv", *needles)
    nothing_half_written(tmp_path / "r" / "displacement")
    if case == "stage_10pc":  # the markers move at 1/1.1 of the sensor's speed: −9 %
        pc = float(re.search(r"\(([-+0-9.]+) % of", err).group(1))
        assert -13 < pc < -7


def test_a_transient_is_analysed_only_when_accepted_and_then_loudly(tmp_path, recording):
    log = _log(recording)
    t = log["time_s"]
    log["tangential_force_N"] = 3.0 * t / t.iloc[-1]
    log.to_csv(tmp_path / "log.csv", index=False)
    scene = experiment(tmp_path, recording, log=tmp_path / "log.csv",
                       displacement={"accept_transient": True})
    from pipeline.forcelog import read_checked_log

    _, warnings = read_checked_log(load_scene(scene), tmp_path / "log.csv")
    assert len(warnings) == 1 and warnings[0].startswith("accepted a transient")


def test_a_load_within_a_factor_two_is_a_warning_not_an_error(tmp_path, recording):
    log = _log(recording)
    log["normal_force_N"] *= 1.5
    log.to_csv(tmp_path / "log.csv", index=False)
    from pipeline.forcelog import read_checked_log

    _, warnings = read_checked_log(load_scene(experiment(tmp_path, recording)),
                                   tmp_path / "log.csv")
    assert len(warnings) == 1 and "+50 %" in warnings[0]


# --- displacement fields --------------------------------------------------------------------


def _field(recording):
    return dict(load_npz(recording / "displacement" / "displacement.npz"))


@pytest.mark.parametrize("case, needles", [
    ("micrometres", ("median lateral displacement", "µm")),
    ("complex", ("dtype complex",)),
    ("empty", ("not a readable .npz",)),
    ("zero_sigma", ("sigma_m is zero or negative",)),
])
def test_implausible_displacement_fields_are_refused(tmp_path, recording, capsys, case,
                                                     needles):
    d = _field(recording)
    path = tmp_path / "d.npz"
    if case == "micrometres":
        for k in ("ux_m", "uy_m", "sigma_m"):
            d[k] = d[k] * 1e6
    elif case == "complex":
        d["ux_m"] = d["ux_m"].astype(complex)
    elif case == "zero_sigma":
        d["sigma_m"] = np.where(d["count"] > 0, 0.0, d["sigma_m"])
    if case == "empty":
        path.write_bytes(b"")
    else:
        save_npz(path, d)
    scene = write_toml(tmp_path / "s.toml", scene_dict(**TINY))
    out = tmp_path / "inv"
    assert main(["invert", str(scene), "--displacement", str(path), "--out", str(out)]) == 2
    one_line_error(capsys, "d.npz", *needles)
    assert not out.exists() or not any(out.iterdir())


def test_a_force_of_the_wrong_sign_names_the_apex_as_well_as_the_field():
    """The maps' net shear against the log's: opposite signs come from a flipped field or from
    a contact placed where it is not (an apex the scene puts millimetres off) — the message
    names both, with the apex and radius used and where they came from."""
    from pipeline.inversion.stage import MeasuredLoad, _check_force_balance

    info = {"friction_force_N": [0.30, 0.0], "warnings": [], "contact_radius_m": 1.456e-3,
            "contact_radius_source": "Hertz radius at 1.4 N (force log)",
            "contact_center_m": [2.4e-3, 0.0],
            "contact_center_source": "[inversion] contact_center_m"}
    load = MeasuredLoad(normal_force_N=1.4, friction_force_N=-2.66, friction_force_sd_N=0.013,
                        source="force log", window_s=(1.0, 2.0), warning=None)
    with pytest.raises(InputError) as e:
        _check_force_balance(info, load, "field.npz")
    msg = str(e.value)
    assert "sign is flipped" in msg and "contact is not where" in msg
    assert "(0.0024, 0) m: [inversion] contact_center_m" in msg
    assert "radius 0.001456 m: Hertz radius" in msg


def test_a_correlation_length_the_run_does_not_use_is_a_warning(tmp_path, recording):
    d = scene_dict(**TINY)
    d["inversion"] = {"prior": "identity", "correlation_length_m": 100e-6}
    scene = write_toml(tmp_path / "s.toml", d)
    assert main(["invert", str(scene), "--displacement",
                 str(recording / "displacement" / "displacement.npz"), "-q",
                 "--out", str(tmp_path / "inv")]) == 0
    info = json.loads((tmp_path / "inv" / "inversion.json").read_text())
    assert any("correlation_length_m is ignored" in w and "'identity'" in w
               for w in info["warnings"])


def test_a_sign_flipped_field_is_refused_by_the_force_log(tmp_path, recording, capsys):
    """The field's net shear must push the rubber the way the force log says."""
    d = _field(recording)
    for k in ("ux_m", "uy_m"):
        d[k] = -d[k]
    save_npz(tmp_path / "flip.npz", d)
    scene = write_toml(tmp_path / "s.toml", scene_dict(**TINY))
    assert main(["invert", str(scene), "--displacement", str(tmp_path / "flip.npz"),
                 "--force-log", str(recording / "synth" / "force_log.csv"),
                 "--out", str(tmp_path / "inv")]) == 2
    one_line_error(capsys, "flip.npz", "sign is flipped")
    assert not (tmp_path / "inv").exists()


# --- scene keys with the wrong units --------------------------------------------------------


@pytest.mark.parametrize("changes, needles", [
    ({"substrate": {"youngs_modulus_Pa": 2.4}}, ("[substrate] youngs_modulus_Pa", "2.4e6")),
    ({"lens": {"normal_force_N": 1400.0}}, ("[lens] normal_force_N", "Hertz contact radius")),
    ({"markers": {"pitch_m": 200.0}}, ("[markers] pitch_m", "not even 2 × 2 markers")),
    ({"sliding": {"velocity_m_s": 1.0}}, ("[sliding] velocity_m_s", "no marker is seen in two")),
    ({"synth": {"n_frames": 1}}, ("[synth] n_frames = 1", "n_frames >= 13")),
    ({"lens": {"normal_force_N": 0.0014}}, ("[lens] normal_force_N", "under one [markers]")),
    ({"lens": {"radius_m": 9.4}}, ("[lens] radius_m", "× the camera's field")),
    ({"scene": {"effects": ["finite_thickness"]}, "substrate": {"thickness_m": 1.5e7}},
     ("[substrate] thickness_m", "no rubber block")),
    ({"camera": {"pixel_size_m": 10.0}}, ("pixel_size_m", "check the units of both keys")),
    ({"inversion": {"contact_center_m": [30.0, 0.0]}},
     ("[inversion] contact_center_m", "outside the image")),
    ({"inversion": {"correlation_length_m": 0.1}},
     ("[inversion] correlation_length_m", "longer than half the image")),
    ({"inversion": {"correlation_length_m": 1e-9}},
     ("[inversion] correlation_length_m", "finer than a pixel")),
])
def test_unit_typos_in_the_scene_are_refused_at_once(tmp_path, capsys, changes, needles):
    d = scene_dict(**TINY)
    for table, values in changes.items():
        d.setdefault(table, {}).update(values)
    scene = write_toml(tmp_path / "s.toml", d)
    t0 = time.perf_counter()
    assert main(["run", str(scene), "--out", str(tmp_path / "r"), "-q"]) == 2
    assert time.perf_counter() - t0 < 30  # refused from the scene, nothing simulated
    one_line_error(capsys, *needles)
    assert not (tmp_path / "r").exists() or not (tmp_path / "r" / "synth" / "stage.json").exists()
    nothing_half_written(tmp_path / "r" / "synth")


def test_a_nanometre_layer_stops_on_the_memory_budget_before_allocating(tmp_path, capsys):
    scene = write_toml(tmp_path / "s.toml", scene_dict(
        **{**TINY, "scene": {"effects": ["finite_thickness"]}},
        substrate={"thickness_m": 15e-9}))
    t0 = time.perf_counter()
    assert main(["run", str(scene), "--out", str(tmp_path / "r"), "-q",
                 "--max-memory", "8GB"]) == 2
    assert time.perf_counter() - t0 < 30
    one_line_error(capsys, "[substrate] thickness_m = 1.5e-08", "synth stage", "8 GB")
    assert not (tmp_path / "r" / "synth").exists()


CONTACT = {
    "scene": {"name": "c", "seed": 0, "effects": [], "preset": "draft"},
    "sliding": {"velocity_m_s": 1e-3},
    "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5},
    "surface": {"kind": "sphere", "radius_m": 1e-3},
    "contact": {"mean_pressure_Pa": 1e5, "window_m": 2e-4},
}


def test_a_contact_scene_checks_its_modulus_and_flags_an_unresolved_contact(tmp_path, capsys):
    bad = write_toml(tmp_path / "e.toml", {**CONTACT, "substrate": {
        "youngs_modulus_Pa": 2.4, "poisson_ratio": 0.5}})
    assert main(["run", str(bad), "--out", str(tmp_path / "r")]) == 2
    one_line_error(capsys, "[substrate] youngs_modulus_Pa", "2.4e6")
    # a load of 0.1 Pa (in MPa?) touches a handful of points: never "converged"
    tiny = write_toml(tmp_path / "p.toml", {**CONTACT, "contact": {**CONTACT["contact"],
                                                                 "mean_pressure_Pa": 0.1}})
    run_scene(load_scene(tiny), tmp_path / "p")
    out = json.loads((tmp_path / "p" / "contact" / "contact.json").read_text())
    assert out["contact_points"] < 16 and not out["converged"]
    assert any("not resolved" in w for w in out["warnings"])


def test_a_contact_grid_of_8192_stops_on_the_memory_budget(tmp_path, capsys):
    from pipeline.contact.model import memory_estimate

    scene = write_toml(tmp_path / "c.toml", {**CONTACT, "contact": {**CONTACT["contact"],
                                                                  "grid": 8192}})
    est = memory_estimate(load_scene(scene))
    assert 30e9 < est.bytes < 60e9  # 600 B a point: ~40 GB
    t0 = time.perf_counter()
    assert main(["run", str(scene), "--out", str(tmp_path / "r"), "--max-memory", "8GB"]) == 2
    assert time.perf_counter() - t0 < 30
    one_line_error(capsys, "[contact] grid = 8192 needs ~40.5 GB", "contact stage")
    assert not (tmp_path / "r" / "contact").exists()
    # the budget is the user's to raise: the same scene passes the check under 64 GB
    from pipeline.run import check_memory

    check_memory(load_scene(scene), "64GB")


# --- run folders ----------------------------------------------------------------------------


def test_a_folder_in_use_is_refused_and_a_dead_holders_lock_taken_over(tmp_path, capsys):
    scene = write_toml(tmp_path / "c.toml", CONTACT)
    out = tmp_path / "r"
    with FolderLock(out, "run"):
        assert main(["run", str(scene), "--out", str(out)]) == 2
        one_line_error(capsys, "in use by another run", f"pid {os.getpid()}")
    assert not (out / "contact").exists()
    # a lock file left behind by a killed run holds nothing: the next run goes ahead
    (out / ".lock").write_text("pid 999999 on elsewhere since long ago\n")
    assert main(["run", str(scene), "--out", str(out)]) == 0
    assert (out / "contact" / "contact.json").is_file()


def test_a_second_scene_does_not_overwrite_the_first_ones_run(tmp_path, capsys):
    a = write_toml(tmp_path / "a.toml", CONTACT)
    b = write_toml(tmp_path / "b.toml", {**CONTACT, "contact": {**CONTACT["contact"],
                                                                "mean_pressure_Pa": 2e5}})
    out = tmp_path / "r"
    assert main(["run", str(a), "--out", str(out)]) == 0
    before = (out / "contact" / "contact.json").read_bytes()
    capsys.readouterr()
    assert main(["run", str(b), "--out", str(out)]) == 2
    one_line_error(capsys, "holds the run of another scene", "a.toml", "--force")
    assert (out / "contact" / "contact.json").read_bytes() == before
    assert main(["run", str(b), "--out", str(out), "--force"]) == 0


def test_outputs_are_ordinary_files_under_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        run_scene(load_scene(write_toml(tmp_path / "c.toml", CONTACT)), tmp_path / "r")
    finally:
        os.umask(old)
    files = [p for p in (tmp_path / "r").rglob("*") if p.is_file() and p.name != ".lock"]
    assert files and all(stat.S_IMODE(p.stat().st_mode) == 0o644 for p in files), \
        {str(p): oct(stat.S_IMODE(p.stat().st_mode)) for p in files}


# --- sweeps ---------------------------------------------------------------------------------


def _sweep(tmp_path, pressures=(1e5, 2e5)):
    write_toml(tmp_path / "base.toml", CONTACT)
    (tmp_path / "s.toml").write_text(
        '[sweep]\nbase = "base.toml"\noutputs = ["tau_v_Pa", "contact_fraction"]\n'
        f'[sweep.grid]\n"contact.mean_pressure_Pa" = {list(pressures)}\n'
        '"surface.radius_m" = [1e-3]\n')
    return tmp_path / "s.toml"


def test_a_sweep_reruns_the_points_whose_base_scene_changed(tmp_path):
    from pipeline.sweep import run_sweep

    path = _sweep(tmp_path)
    first = run_sweep(path, tmp_path / "out", workers=1, processes=False)
    again = run_sweep(path, tmp_path / "out", workers=1, processes=False)
    assert [r["cached"] for r in again] == [True, True]
    base = tmp_path / "base.toml"
    base.write_text(base.read_text().replace("radius_m = 0.001", "radius_m = 0.002"))
    # the grid sets radius_m again, so the points are the same scenes: still cached
    assert all(r["cached"] for r in run_sweep(path, tmp_path / "out", workers=1,
                                              processes=False))
    base.write_text(base.read_text().replace("window_m = 0.0002", "window_m = 0.0003"))
    changed = run_sweep(path, tmp_path / "out", workers=1, processes=False)
    assert not any(r["cached"] for r in changed)
    table = pd.read_csv(tmp_path / "out" / "results.csv")
    assert list(table["contact_fraction"]) == pytest.approx(
        [r["contact_fraction"] for r in changed])
    assert all(abs(a["contact_fraction"] - b["contact_fraction"]) > 1e-3
               for a, b in zip(first, changed, strict=True))


def test_a_memory_budget_in_the_environment_that_is_no_size_is_named(tmp_path, capsys,
                                                                     monkeypatch):
    """$FRICTION_PIPELINE_MAX_MEMORY is in no file: its error names the variable (exit 2,
    nothing run)."""
    scene = write_toml(tmp_path / "c.toml", CONTACT)
    monkeypatch.setenv("FRICTION_PIPELINE_MAX_MEMORY", "lots")
    assert main(["run", str(scene), "--out", str(tmp_path / "r")]) == 2
    one_line_error(capsys, "$FRICTION_PIPELINE_MAX_MEMORY", "'lots'", "e.g. 8GB")
    assert not (tmp_path / "r" / "contact").exists()


def test_a_failed_point_fails_the_sweep_and_is_retried(tmp_path, monkeypatch, capsys):
    """A point over the memory budget fails the sweep (exit 1, its traceback kept); with the
    budget raised, the next run retries it and keeps the point that had succeeded."""
    write_toml(tmp_path / "base.toml", CONTACT)
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nbase = "base.toml"\noutputs = ["tau_v_Pa"]\n'
                    '[sweep.grid]\n"contact.grid" = [32, 128]\n')
    # 600 B a point + 200 MB of Krylov bases: 32² (200.6 MB) fits, 128² (209.8 MB) does not
    monkeypatch.setenv("FRICTION_PIPELINE_MAX_MEMORY", "205 MB")
    args = ["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1", "--in-process"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "1 failed" in err and "over the memory budget" in err
    rec = [json.loads(p.read_text()) for p in (tmp_path / "out" / "points").glob("*/point.json")]
    failed = [r for r in rec if r["status"] == "failed"]
    assert len(failed) == 1 and "Traceback" in failed[0]["traceback"]
    assert failed[0]["contact.grid"] == 128
    monkeypatch.setenv("FRICTION_PIPELINE_MAX_MEMORY", "1 GB")
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "2 ok (1 from an earlier run), 0 failed" in err


def test_a_misspelt_sweep_output_is_named_with_its_likely_key(tmp_path, capsys):
    path = _sweep(tmp_path, pressures=(1e5,))
    path.write_text(path.read_text().replace('"tau_v_Pa"', '"tau_v_pa"'))
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1",
                 "--in-process"]) == 2
    one_line_error(capsys, "'tau_v_pa' in no point's summary", "did you mean 'tau_v_Pa'")
    assert not (tmp_path / "out" / "results.csv").exists()


def test_a_base_scene_with_a_toml_error_is_exit_2(tmp_path, capsys):
    path = _sweep(tmp_path)
    (tmp_path / "base.toml").write_text("[scene\nname = 1\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    one_line_error(capsys, "base.toml", "not valid TOML")
    assert not (tmp_path / "out" / "results.csv").exists()


def test_the_recording_itself_passes_every_gate(recording):
    """The valid input still runs: the gates refuse garbage, not the synthetic recording."""
    rec = json.loads((recording / "run.json").read_text())
    disp = next(s for s in rec["stages"] if s["stage"] == "displacement")["summary"]
    assert disp["force_log_warnings"] == [] and disp["steady_frames"] >= 3
    shutil.rmtree(recording / "report", ignore_errors=True)


# --- found by an adversarial review (2026-12-17) --------------------------------------------


def test_an_effect_no_stage_of_the_scene_applies_is_refused(tmp_path, capsys):
    """A contact scene naming blur, or an experiment naming shot noise, would record an
    effect nothing simulated."""
    d = json.loads(json.dumps(CONTACT))
    d["scene"]["effects"] = ["blur"]
    assert main(["validate", str(write_toml(tmp_path / "c.toml", d))]) == 2
    one_line_error(capsys, "'blur'", "does not run")


def test_contact_surfaces_that_cannot_be_what_they_say(tmp_path, capsys):
    """A height map at a grid it cannot be averaged to; a cap wider than the window; caps
    drawn below the plane (a warning with the realised density)."""
    from pipeline.contact.surfaces import asperities, from_file

    np.save(tmp_path / "h.npy", np.random.default_rng(0).normal(0, 1e-9, (64, 64)))
    assert from_file(tmp_path / "h.npy", 1e-6, 32).height_m.shape == (32, 32)  # half grid
    with pytest.raises(InputError, match="multiple of the grid"):
        from_file(tmp_path / "h.npy", 1e-6, 48)
    with pytest.raises(InputError, match="reaches across"):
        asperities(1e-6, 64, 1e12, None, 0.5e-6, base_radius_m=0.6e-6)
    s = asperities(1e-6, 64, 30e12, 38.5e-9, 10e-9, 20e-9, seed=1)
    assert s.info["below_plane"] > 0 and s.info["count"] + s.info["below_plane"] == 30


def test_result_files_with_values_no_measurement_gives(tmp_path, recording):
    """A calibration that is not a list of scale tables; a stress map with NaN where it was
    solved."""
    from pipeline.displacement import DisplacementField
    from pipeline.inversion import StressMap

    d = _field(recording)
    d["calibration"] = np.array("42")
    save_npz(tmp_path / "d.npz", d)
    with pytest.raises(InputError, match="calibration must be a list"):
        DisplacementField.load(tmp_path / "d.npz")
    st = dict(load_npz(recording / "invert" / "stress.npz"))
    st["pressure_Pa"] = np.full_like(st["pressure_Pa"], np.nan)
    save_npz(tmp_path / "s.npz", st)
    with pytest.raises(InputError, match="pressure_Pa is not finite"):
        StressMap.load(tmp_path / "s.npz")


@pytest.mark.parametrize("text, needle", [
    ('smooth = "s"\nrough = ["r"]\ndensities_per_m2 = ["lots"]\ncontact = "c.toml"\n',
     "positive numbers"),
    ('smooth = "s"\nrough = "r"\ndensities_per_m2 = [1e12]\ncontact = "c.toml"\n',
     "list of run folders"),
    ('smooth = "s"\nrough = ["r"\n', "not valid TOML"),
])
def test_a_bad_comparison_file_is_one_line(tmp_path, capsys, text, needle):
    (tmp_path / "cmp.toml").write_text("[compare]\n" + text)
    assert main(["compare", str(tmp_path / "cmp.toml"), "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, needle)


@pytest.mark.parametrize("edit, needle", [
    (lambda r: r.pop("stages"), "lacks 'stages'"),
    (lambda r: r["stages"].append({"stage": "bogus", "summary": {}, "cached": False,
                                    "wall_time_s": 0}), "unknown stage 'bogus'"),
    (lambda r: r["stages"].__setitem__(0, "x"), "not a list of stage records"),
])
def test_an_edited_run_record_is_one_line_for_the_report(tmp_path, recording, capsys, edit,
                                                         needle):
    run = tmp_path / "run"
    shutil.copytree(recording, run)
    rec = json.loads((run / "run.json").read_text())
    edit(rec)
    (run / "run.json").write_text(json.dumps(rec))
    assert main(["report", str(run)]) == 2
    one_line_error(capsys, needle)


def test_surface_keys_that_do_not_belong_to_the_kind_and_jammed_caps(tmp_path, capsys):
    """A key the kind does not take (a profile of asperities, a cap radius on a sphere) is
    refused, not ignored; caps covering more than random placement can reach are refused at
    once instead of after minutes of search."""
    from pipeline.contact.surfaces import asperities

    d = json.loads(json.dumps(CONTACT))
    d["surface"] = {"kind": "sphere", "radius_m": 1e-3, "cap_radius_m": 1e-8}
    assert main(["validate", str(write_toml(tmp_path / "a.toml", d))]) == 2
    one_line_error(capsys, "does not take cap_radius_m")
    t0 = time.perf_counter()
    with pytest.raises(InputError, match="jams near"):
        asperities(1e-6, 64, 400e12, None, 20e-9, base_radius_m=25e-9)
    assert time.perf_counter() - t0 < 5
