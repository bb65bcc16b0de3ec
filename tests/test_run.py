"""Run folders: run.json contents, the content-hash cache, atomic outputs, exit codes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.io import TMP_PREFIX, AtomicDir
from pipeline.run import run_scene
from pipeline.scene import load_scene
from tests.conftest import scene_dict, write_toml


@pytest.fixture
def scene_file(tmp_path):
    # big enough for a lattice (25 markers) and long enough to reach steady sliding
    return write_toml(tmp_path / "tiny.toml", scene_dict(
        scene={"effects": ["read_noise"]}, camera={"width_px": 220, "height_px": 200},
        synth={"n_frames": 14}))


def test_run_json_records_everything(tmp_path, scene_file):
    rec = run_scene(load_scene(scene_file), tmp_path / "run")
    data = json.loads(rec.record_path.read_text())
    assert data["scene"]["lens"]["radius_m"] == 9.4e-3
    assert data["effects"] == [{"name": "read_noise", "kind": "imaging",
                                "params": {"sd_DN": 2.0}}]
    assert {"numpy", "scipy", "python", "pipeline", "tifffile"} <= set(data["versions"])
    assert len(data["inputs"]["scene"]) == 64
    assert [st["stage"] for st in data["stages"]] == ["synth", "detect", "displacement",
                                                     "invert", "friction"]
    for st in data["stages"]:
        assert st["cached"] is False and st["wall_time_s"] > 0
        for out in st["outputs"]:
            assert (tmp_path / "run" / out).is_file()
    disp = data["stages"][2]["summary"]
    assert disp["translation_source"] == "force_log" and disp["steady_frames"] >= 3
    # every output carries the resolved effects
    for f in ("detect/detect.json", "displacement/displacement.json"):
        assert json.loads((tmp_path / "run" / f).read_text())["effects"] == data["effects"]
    import numpy as np

    z = np.load(tmp_path / "run" / "displacement" / "displacement.npz")
    assert json.loads(str(z["effects"])) == data["effects"]
    # strict JSON (RFC 8259 has no NaN or Infinity): every file a user's tools may parse
    def no_constants(name):
        raise AssertionError(f"{name} in a JSON output")

    for f in sorted((tmp_path / "run").rglob("*.json")):
        json.loads(f.read_text(), parse_constant=no_constants)
    # the report of a synthetic scene states its truth beside the measurement
    from tests.report_checks import chromium_loads, open_report
    from tests.test_report import _number

    page = open_report(tmp_path / "run" / "report" / "report.html")
    with np.load(tmp_path / "run" / "synth" / "truth.npz") as t:
        tau = float(t["friction_force_N"]) / (np.pi * float(t["contact_radius_m"]) ** 2)
    assert _number(page.summary["truth"][1]) == pytest.approx(tau / 1e6, rel=1e-3)
    assert {"forces", "stress", "profiles"} <= set(page.figures)
    chromium_loads(tmp_path / "run" / "report" / "report.html", tmp_path, ["tau_mean", "truth"])


def test_json_outputs_write_null_for_what_is_not_estimated():
    from pipeline.io import dumps_json

    doc = {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64("nan"),
           "d": np.array([1.5, np.nan]), "e": (np.int64(3), -np.inf)}
    assert json.loads(dumps_json(doc)) == {"a": None, "b": [1.0, None], "c": None,
                                           "d": [1.5, None], "e": [3, None]}


def test_second_run_is_cached_and_changes_invalidate(tmp_path, scene_file):
    out = tmp_path / "run"
    lines: list[str] = []
    run_scene(load_scene(scene_file), out, echo=lines.append)
    # a line as each stage starts and as it ends, in order
    names = ["synth", "detect", "displacement", "invert", "friction"]
    assert [ln.split(":")[0] for ln in lines[:-1]] == [
        f"[{k}/5] {n}" for k, n in enumerate(names, 1) for _ in (0, 1)]
    assert all("done in" in ln for ln in lines[1:-1:2]) and lines[-1].startswith("report:")
    stack = out / "synth" / "stack.tif"
    mtime = stack.stat().st_mtime_ns
    lines.clear()
    rec = run_scene(load_scene(scene_file), out, echo=lines.append, report=False)
    assert all(st["cached"] for st in rec.stages)
    assert sum("cached" in ln for ln in lines) == 5
    assert stack.stat().st_mtime_ns == mtime  # not rewritten
    # a comment or description does not matter; a physical value does
    scene_file.write_text(scene_file.read_text().replace("name = \"tiny\"",
                                                         "name = \"tiny\"\n# note"))
    assert run_scene(load_scene(scene_file), out, report=False).stages[0]["cached"] is True
    # a detection setting reruns detection, not the synthesis; the displacement stage is
    # keyed by the *content* of the markers it reads, which a slightly higher threshold
    # leaves unchanged here, so it stays cached
    scene_file.write_text(scene_file.read_text() + "\n[detection]\nthreshold_snr = 6.0\n")
    rec = run_scene(load_scene(scene_file), out, report=False)
    assert [st["cached"] for st in rec.stages] == [True, False, True, True, True]
    # an inversion setting reruns the inversion only
    scene_file.write_text(scene_file.read_text() + "\n[inversion]\nmargin_m = 50e-6\n")
    rec = run_scene(load_scene(scene_file), out, report=False)
    # (this tiny field lies inside the contact: the margin leaves stress.npz unchanged, so the
    # friction stage, keyed by content, stays cached)
    assert [st["cached"] for st in rec.stages] == [True, True, True, False, True]
    scene_file.write_text(scene_file.read_text().replace("normal_force_N = 1.4",
                                                         "normal_force_N = 1.5"))
    assert run_scene(load_scene(scene_file), out, report=False).stages[0]["cached"] is False
    # a damaged output is detected and recomputed
    stack.write_bytes(b"damaged")
    assert run_scene(load_scene(scene_file), out, report=False).stages[0]["cached"] is False
    assert stack.stat().st_size > 1000
    rec = run_scene(load_scene(scene_file), out, force=True, report=False)
    assert rec.stages[0]["cached"] is False


def test_stage_summaries_are_typed_and_a_stale_one_reruns_its_stage(tmp_path, scene_file):
    """Each stage's summary is its SUMMARY type: the numbers readers use are fields, checked
    on the way in; a recorded summary lacking one (another version's) reruns the stage
    instead of breaking the report."""
    from pipeline.errors import InputError
    from pipeline.friction import FrictionSummary

    out = tmp_path / "run"
    rec = run_scene(load_scene(scene_file), out, report=False)
    fr = rec.summary("friction")
    assert isinstance(fr, FrictionSummary) and fr.tau_mean_Pa > 0
    assert fr.error == {"tau_mean_sd_Pa": fr.tau_mean_sd_Pa}
    assert rec.summary("detect").dots > 0 and rec.summary("displacement").coverage > 0
    with pytest.raises(InputError, match="lacks tau_mean_Pa"):
        FrictionSummary.from_dict({k: v for k, v in fr.to_dict().items()
                                   if k != "tau_mean_Pa"})
    record = out / "friction" / "stage.json"
    d = json.loads(record.read_text())
    del d["summary"]["area_source"]
    record.write_text(json.dumps(d))
    again = run_scene(load_scene(scene_file), out, report=False)
    assert [st["cached"] for st in again.stages] == [True, True, True, True, False]
    assert again.summary("friction").area_source == fr.area_source


def test_every_preset_runs_an_image_scene_to_the_end(tmp_path, scene_file):
    """draft (the Fourier inversion, which has no χ²) and fine complete every stage, and
    their summaries load; a stage whose summary lacks a field is a bug said as such."""
    from pipeline.errors import InternalError
    from pipeline.inversion import InvertSummary

    for preset in ("draft", "fine"):
        scene_file.write_text(scene_file.read_text().replace(
            'preset = "standard"', f'preset = "{preset}"'))
        if f'preset = "{preset}"' not in scene_file.read_text():
            scene_file.write_text(scene_file.read_text().replace(
                "[scene]\n", f'[scene]\npreset = "{preset}"\n', 1))
        rec = run_scene(load_scene(scene_file), tmp_path / preset, report=False)
        assert [st["stage"] for st in rec.stages][-1] == "friction"
        inv = rec.summary("invert")
        assert inv.method == ("fourier" if preset == "draft" else "krylov")
        assert inv.error
        scene_file.write_text(scene_file.read_text().replace(
            f'preset = "{preset}"', 'preset = "standard"'))
    with pytest.raises(InternalError, match="lacks method"):
        InvertSummary.produced({"lambda_rule": "gcv"})


def test_interrupted_stage_leaves_no_partial_output(tmp_path, scene_file):
    """A write that fails half-way (here the file-size limit, as a full disk or a quota
    would) publishes nothing: neither the part of the stack written before, nor
    temporaries, nor run.json; the message says what happened, and the next run starts
    afresh."""
    import resource

    out = tmp_path / "run"

    def limit():  # the stack (~300 kB) crosses it, the rest of the tiny scene's files not
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", str(scene_file),
                           "--out", str(out), "--quiet"], capture_output=True, text=True,
                          preexec_fn=limit, env=env, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "File too large" in proc.stderr and "nothing half-written" in proc.stderr
    assert "bug" not in proc.stderr
    assert not any((out / "synth").iterdir())
    assert not (out / "run.json").exists()
    rec = run_scene(load_scene(scene_file), out, report=False)
    assert rec.stages[0]["cached"] is False


def test_atomic_dir_keeps_old_outputs_on_failure(tmp_path):
    dest = tmp_path / "d"
    with AtomicDir(dest) as a:
        a.path("x.txt").write_text("old")
    with pytest.raises(RuntimeError), AtomicDir(dest) as a:
        a.path("x.txt").write_text("new, half")
        raise RuntimeError
    assert (dest / "x.txt").read_text() == "old"
    assert not [p for p in dest.iterdir() if p.name.startswith(TMP_PREFIX)]


def test_stale_temporaries_are_cleaned(tmp_path, scene_file):
    out = tmp_path / "run" / "synth"
    out.mkdir(parents=True)
    (out / (TMP_PREFIX + "killed")).mkdir()
    run_scene(load_scene(scene_file), tmp_path / "run", report=False)
    assert not (out / (TMP_PREFIX + "killed")).exists()


def test_cli_run_and_exit_codes(tmp_path, scene_file, capsys):
    assert main(["run", str(scene_file), "--out", str(tmp_path / "r"), "-q"]) == 0
    assert (tmp_path / "r" / "run.json").is_file()
    (tmp_path / "file").write_text("x")
    assert main(["synth", str(scene_file), "--out", str(tmp_path / "file")]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_python_m_pipeline_exit_code_2(tmp_path):
    bad = write_toml(tmp_path / "bad.toml", scene_dict(markers={"pitch_m": -1.0}))
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    r = subprocess.run([sys.executable, "-m", "pipeline", "validate", str(bad)],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and "[markers] pitch_m: must be > 0" in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_detect_writes_one_row_per_dot(tmp_path, capsys):
    from tests.conftest import SAMPLES

    out = tmp_path / "markers.csv"
    assert main(["detect", str(SAMPLES / "smooth_uniform" / "reference.tif"), "--out", str(out),
                 "--diameter-px", "2.0", "-q"]) == 0
    import pandas as pd

    t = pd.read_csv(out)
    assert list(t.columns[:4]) == ["frame", "x_px", "y_px", "sigma_px"]
    assert len(t) == 169 and (t["frame"] == 0).all()
    assert main(["detect", str(tmp_path / "none.tif"), "--out", str(out)]) == 2
    assert "image stack not found" in capsys.readouterr().err


@pytest.mark.xdist_group("smooth_experiment_run")
def test_experiment_scene_runs_detect_and_displacement(smooth_experiment_run):
    """A scene with [inputs] (a recording) goes through the same stages as a synthetic one,
    and gives the same field as the synthetic run of the same stack."""
    from pipeline.displacement import DisplacementField
    from tests.conftest import SAMPLES

    run, rec = smooth_experiment_run
    assert [st["stage"] for st in rec.stages] == ["detect", "displacement", "invert",
                                                  "friction"]
    fld = DisplacementField.load(run / "displacement" / "displacement.npz")
    from pipeline.inversion import StressMap
    from pipeline.io import load_npz
    from pipeline.records import columns

    t = load_npz(SAMPLES / "smooth_uniform" / "truth.npz")
    e = (fld.ux_m - t["ux_m"])[fld.mask]
    assert fld.coverage > 0.05 and np.sqrt(np.mean(e**2)) < 1e-6
    # the stress maps: every column, described in the file; shear against the rubber's
    # motion, the logged force kept
    path = run / "invert" / "stress.npz"
    stored = load_npz(path)
    assert set(columns(StressMap)) <= set(stored)
    described = json.loads(str(stored["columns"]))
    assert described["shear_x_sd_Pa"]["unit"] == "Pa"
    assert described["contact_mask"]["axes"] == "y_m,x_m"
    st = StressMap.load(path)
    inside = st.contact_mask
    assert np.median(st.shear_x_Pa[inside]) == pytest.approx(-0.4e6, rel=0.1)
    # the sd is estimated on the support and NaN off it (not "known to be zero")
    assert np.all(st.shear_x_sd_Pa[inside] > 0)
    assert np.isfinite(st.shear_x_sd_Pa[st.support_mask]).all()
    assert np.isnan(st.shear_x_sd_Pa[~st.support_mask]).all()
    info = rec.stages[2]["summary"]
    assert info["force_constraint"] and info["lambda_rule"] == "discrepancy"
    assert info["friction_force_N"][0] == pytest.approx(-float(t["friction_force_N"]), rel=0.02)
    assert {"lambda", "chi2", "iterations", "wall_time_s"} <= set(info)


def test_bad_reference_is_a_clear_error(tmp_path, capsys):
    """A reference image that is not a marker lattice stops the run with exit code 2."""
    import shutil

    from tests.conftest import SAMPLES

    d = tmp_path / "data"
    shutil.copytree(SAMPLES / "smooth_uniform", d / "smooth_uniform")
    rng = np.random.default_rng(0)
    import tifffile

    from pipeline.imaging.render import SpotModel, quantize, render_spots

    img = render_spots(np.full((512, 512), 190.0), rng.random((150, 2)) * 500,
                       SpotModel(2.0, 0.7, 0.6))
    tifffile.imwrite(d / "smooth_uniform" / "reference.tif", quantize(img, 8))
    scene = d / "exp.toml"
    scene.write_text((SAMPLES / "experiment_smooth_uniform.toml").read_text())
    assert main(["run", str(scene), "--out", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "reference image" in err and "reference_markers.csv" in err
    assert ("square lattice" in err or "scene's pitch" in err) and err.count("\n") == 1
    assert not (tmp_path / "out" / "displacement" / "displacement.npz").exists()


def test_public_api_is_importable():
    import pipeline.api as api

    for name in api.__all__:
        assert getattr(api, name) is not None


def test_the_verbs_are_importable_from_the_package_itself():
    """``import pipeline as pl; pl.detect_stack(...)`` as ``tp.locate`` in trackpy: every
    public name of pipeline.api is an attribute of the package (the same object), listed by
    dir(); an unknown name is an AttributeError."""
    import pkgutil

    import pipeline as pl
    import pipeline.api as api

    # a name that is also a submodule (``compare``) is the submodule once it is imported
    submodules = {m.name for m in pkgutil.iter_modules(pl.__path__)}
    for name in set(api.__all__) - submodules:
        assert getattr(pl, name) is getattr(api, name)
    assert {"detect_stack", "run_scene", "open_stack"} <= set(dir(pl))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = pl.nope
    # a submodule imported by name does not load the whole API (half a second a command)
    code = ("import sys; from pipeline import io, errors; import pipeline.cli; "
            "print('pipeline.api' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "False"


def test_invert_command_and_its_bad_inputs(tmp_path, capsys):
    """``friction-pipeline invert``: stress.npz from a displacement.npz; a field of NaNs and a
    missing file are exit code 2 with one line and nothing written."""
    from pipeline.displacement import DisplacementField
    from pipeline.io import load_npz, save_npz
    from tests.conftest import SAMPLES

    t = load_npz(SAMPLES / "smooth_uniform" / "truth.npz")
    rng = np.random.default_rng(0)
    noise = 1e-6
    sub = np.s_[::2, ::2]  # 40 µm cells: the command, not the inversion's accuracy, is tested
    fld = DisplacementField(t["x_m"][::2], t["y_m"][::2],
                            t["ux_m"][sub] + rng.normal(0, noise, (128, 128)),
                            t["uy_m"][sub] + rng.normal(0, noise, (128, 128)),
                            np.full((128, 128), noise), np.ones((128, 128), np.int64))
    fld.save(tmp_path / "d.npz")
    scene = SAMPLES / "smooth_uniform.toml"
    out = tmp_path / "inv"
    assert main(["invert", str(scene), "--displacement", str(tmp_path / "d.npz"),
                 "--force-log", str(SAMPLES / "smooth_uniform" / "force_log.csv"),
                 "--out", str(out)]) == 0
    s = load_npz(out / "stress.npz")
    assert s["shear_x_Pa"].shape == (64, 64) and (out / "inversion.json").is_file()
    # the maps load with their record (λ, the laws, the warnings) from inversion.json
    from pipeline.errors import InputError
    from pipeline.inversion import StressMap

    recorded = json.loads((out / "inversion.json").read_text())
    st = StressMap.load(out / "stress.npz")
    assert st.info["lambda_rule"] == recorded["lambda_rule"]
    assert st.info["shear_pressure_law"] == recorded["shear_pressure_law"]
    assert "effects" not in st.info
    (out / "inversion.json").write_text("{not json")
    with pytest.raises(InputError, match="inversion.json: not readable JSON"):
        StressMap.load(out / "stress.npz")
    d = dict(load_npz(tmp_path / "d.npz"))
    d["ux_m"] = np.full((128, 128), np.nan)
    save_npz(tmp_path / "nan.npz", d)
    capsys.readouterr()
    assert main(["invert", str(scene), "--displacement", str(tmp_path / "nan.npz"),
                 "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "ux_m is not finite in 16384 cells that hold data" in err and err.count("\n") == 1
    assert not (tmp_path / "bad" / "stress.npz").exists()
    assert main(["invert", str(scene), "--displacement", str(tmp_path / "none.npz"),
                 "--out", str(tmp_path / "bad")]) == 2


def test_stage_by_stage_commands_on_a_recording(tmp_path, capsys):
    """``detect`` → ``displacement`` → ``invert`` → ``friction`` on the shipped experiment
    scene, one command a stage as a user scripting them would: the field matches the truth,
    τ̄ is the truth's (0.4 MPa), every file is where the commands say; a missing input is
    exit code 2 with one line and nothing written."""
    from pipeline.displacement import DisplacementField
    from pipeline.io import load_npz
    from tests.conftest import SAMPLES

    scene = str(SAMPLES / "experiment_smooth_uniform.toml")
    rec = SAMPLES / "smooth_uniform"
    for name in ("stack", "reference"):
        assert main(["detect", str(rec / f"{name}.tif"), "--scene", scene, "-q",
                     "--out", str(tmp_path / f"{name}.csv")]) == 0
    assert main(["displacement", scene, "-q", "--markers", str(tmp_path / "stack.csv"),
                 "--reference-markers", str(tmp_path / "reference.csv"),
                 "--out", str(tmp_path / "disp")]) == 0
    out = capsys.readouterr()
    assert out.out.strip() == str(tmp_path / "disp" / "displacement.npz")
    assert "steady frames" in out.err and "force_log" in out.err
    fld = DisplacementField.load(tmp_path / "disp" / "displacement.npz")
    t = load_npz(rec / "truth.npz")
    e = (fld.ux_m - t["ux_m"])[fld.mask]
    assert np.sqrt(np.mean((e - np.median(e)) ** 2)) < 1e-6
    assert main(["invert", scene, "-q", "--displacement", out.out.strip(),
                 "--out", str(tmp_path / "inv")]) == 0
    assert main(["friction", scene, "-q", "--stress", str(tmp_path / "inv" / "stress.npz"),
                 "--out", str(tmp_path / "fr")]) == 0
    out = capsys.readouterr()
    assert out.out.strip().endswith("friction.json") and "τ̄ = F_T/A" in out.err
    fr = json.loads((tmp_path / "fr" / "friction.json").read_text())
    assert fr["tau_mean_Pa"] == pytest.approx(0.4e6, rel=0.03)
    # a missing input: one line, exit 2, no output folder
    assert main(["displacement", scene, "--markers", str(tmp_path / "none.csv"),
                 "--reference-markers", str(tmp_path / "reference.csv"),
                 "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "none.csv: markers CSV (from detect) not found" in err and err.count("\n") == 1
    assert not (tmp_path / "bad").exists()
    assert main(["friction", scene, "--stress", str(tmp_path / "none.npz"),
                 "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()
    capsys.readouterr()
    # the stack's and the reference's dots swapped; a CSV given as a field; a folder as --out
    assert main(["displacement", scene, "--markers", str(tmp_path / "reference.csv"),
                 "--reference-markers", str(tmp_path / "stack.csv"),
                 "--out", str(tmp_path / "bad")]) == 2
    assert "swapped" in capsys.readouterr().err
    assert main(["invert", scene, "--displacement", str(tmp_path / "stack.csv"),
                 "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "not a readable .npz" in err and "pickle" not in err
    assert main(["detect", str(rec / "reference.tif"), "--scene", scene, "-q",
                 "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_the_program_tunes_glibc_to_keep_freed_memory():
    """The command line keeps freed heap blocks (detection would otherwise fault ~10 MB of
    pages back in every frame); on glibc the tuning must take, elsewhere it is skipped."""
    import platform

    from pipeline.cli import keep_freed_memory

    tuned = keep_freed_memory()
    assert tuned is (sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc")


@pytest.mark.parametrize("lens", [(), ("lens_frame_loads", "lens_normal_pressure")],
                         ids=["loads_at_X", "loads_where_the_rubber_is"])
def test_large_strain_runs_through_every_stage_and_is_recorded(tmp_path, lens):
    """``large_strain`` from the scene file to the report, on a small block and coarse meshes
    (the accuracy at the seed's contact is measured in analyses/): the synthesis adds the
    finite-strain part Δ on its own mesh, finer than the inversion's (no inverse crime); the
    inversion's outer steps take it off until the maps stop moving; every solve is recorded;
    the report says what was done.  The tiny scene's sparse markers leave the recovered maps
    rough (its peak shear, hence its peak Δ, is not the truth's); the Δ the inversion ends
    with is the synthesis's in size, not in detail.  With the lens's loads where the rubber
    is, the synthesis alternates Δ with the placement and the inversion states the lens
    frame (its physics: ``test_synth``, ``test_inversion``)."""
    d = scene_dict(scene={"effects": ["large_strain", "read_noise", *lens]},
                   camera={"width_px": 220, "height_px": 200}, synth={"n_frames": 14},
                   substrate={"length_m": 8e-3, "width_m": 8e-3, "thickness_m": 2e-3})
    # the fine region holds the material contact, 0.3 mm downstream with the lens's loads
    d["effect"] = {"large_strain": {"fine_cell_m": 0.8e-3,
                                    "fine_extent_m": 2.4e-3 if lens else 1.6e-3,
                                    "growth": 2.0, "edge_halvings": 0}}
    if lens:  # the coarse mesh's Δ is rough: the placement settles to 1e-7 m, not 1e-8
        d["effect"]["lens_frame_loads"] = {"tolerance_m": 1e-7}
    scene = write_toml(tmp_path / "ls.toml", d)
    assert main(["run", str(scene), "--out", str(tmp_path / "r"), "-q"]) == 0
    syn = json.loads((tmp_path / "r" / "synth" / "synth.json").read_text())["large_strain"]
    inv = json.loads((tmp_path / "r" / "invert" / "inversion.json").read_text())
    ls = inv["large_strain"]
    assert syn["fine_cell_m"] == pytest.approx(ls["fine_cell_m"] / 1.5)
    assert syn["dofs"] > ls["dofs"]
    assert ls["converged"] is True and ls["failed"] is None
    assert ls["outer_steps"] == len(ls["solves"]) == len(ls["changes_in_sd"]) >= 1
    assert ls["changes_in_sd"][-1] <= ls["tolerance_in_sd"]
    assert all(s["relative_residual"] < 1e-8 and s["min_J"] > 0.5 for s in ls["solves"])
    assert ls["solves"][-1]["max_abs_delta_m"] == pytest.approx(syn["max_abs_delta_m"],
                                                                rel=0.5)
    assert not any("large_strain" in w for w in inv["warnings"])
    md = (tmp_path / "r" / "report" / "report.md").read_text()
    assert "finite strain (large_strain)" in md and f"{ls['dofs']} unknowns" in md
    assert ("under-relaxed" in md) == (min(ls["relaxation"]) < 1)
    if lens:
        lf = json.loads((tmp_path / "r" / "synth" / "synth.json").read_text())[
            "lens_frame_loads"]
        assert lf["block_correction_rounds"] == len(lf["fixed_point_steps_by_round"]) >= 2
        assert np.isfinite(inv["lens_frame"]["sliding_gradient"]["gradient"])
        assert inv["lens_normal_pressure"]["placed"].startswith("where the rubber is")
        assert "in the lens frame" in md


def test_finite_block_runs_through_every_stage_and_is_recorded(tmp_path, monkeypatch):
    """``finite_block`` from the scene file to the report on a 6 × 6 × 2 mm block and coarse
    meshes: the synthesis adds the free sides on its mesh (finer than the inversion's), the
    inversion takes them off in its outer loop until the maps stop moving, both record their
    meshes and the report says what was done; a cached inversion is not reused once the
    scene stops naming the effect (the inversion's settings carry its effects)."""
    d = scene_dict(scene={"effects": ["finite_thickness", "finite_block", "read_noise"]},
                   camera={"width_px": 220, "height_px": 200}, synth={"n_frames": 14},
                   substrate={"length_m": 6e-3, "width_m": 6e-3, "thickness_m": 2e-3})
    d["effect"] = {"finite_block": {"fine_cell_m": 0.8e-3, "fine_extent_m": 1.6e-3,
                                    "growth": 2.0}}
    scene = write_toml(tmp_path / "fb.toml", d)
    assert main(["run", str(scene), "--out", str(tmp_path / "r"), "-q"]) == 0
    syn = json.loads((tmp_path / "r" / "synth" / "synth.json").read_text())["finite_block"]
    inv = json.loads((tmp_path / "r" / "invert" / "inversion.json").read_text())
    fb = inv["finite_block"]
    assert syn["fine_cell_m"] == pytest.approx(fb["fine_cell_m"] / 1.5)
    assert syn["dofs_block"] > fb["dofs_block"]
    assert fb["converged"] is True and "large_strain" not in inv
    assert fb["outer_steps"] == len(fb["solves"]) == len(fb["changes_in_sd"]) >= 1
    assert fb["solves"][-1]["max_abs_delta_m"] == pytest.approx(
        syn["max_abs_delta_from_shear_m"], rel=0.5)
    md = (tmp_path / "r" / "report" / "report.md").read_text()
    assert "free sides (finite_block)" in md and f"{fb['dofs_block']} and" in md
    assert not any("the bonded layer alone would give" in w for w in inv["warnings"])
    # free sides that change the field less than the bound (raised here past them) are said
    # to be negligible
    from pipeline.displacement import DisplacementField
    from pipeline.inversion import stage
    from pipeline.scene import load_scene

    monkeypatch.setattr(stage, "NEGLIGIBLE_SIDES", 1e6)
    field = DisplacementField.load(tmp_path / "r" / "displacement" / "displacement.npz")
    again = stage.invert_scene(load_scene(scene), field, None)
    assert any("the bonded layer alone would give" in w for w in again.info["warnings"])
    from pipeline.inversion.stage import stage_settings
    from pipeline.scene import scene_from_dict

    with_fb = stage_settings(scene_from_dict(d))
    d["scene"]["effects"] = ["finite_thickness", "read_noise"]
    d.pop("effect")
    without = stage_settings(scene_from_dict(d))
    assert [e["name"] for e in with_fb["effects"]] == ["finite_thickness", "finite_block"]
    assert [e["name"] for e in without["effects"]] == ["finite_thickness"]  # not the sensor's


def test_markers_off_their_sites_carry_their_reference_error_through_the_run(tmp_path):
    """``marker_placement`` (1 µm, ten times the localisation noise): the reference lattice
    is irregular, so each marker's reference position is measured; the field states the
    error each marker shares along its track, its cells' σ include it, and the Krylov
    inversion weighs the cells with that correlation (its record, and the report's row).
    The same run names ``lens_frame_loads`` and ``lens_normal_pressure``: the lens-frame law
    and gradient and the pressure's lateral part are recorded and reported (their physics:
    ``test_inversion``, ``test_synth``)."""
    from pipeline.displacement import DisplacementField
    from pipeline.report.notebook import write_report

    path = write_toml(tmp_path / "placed.toml", scene_dict(
        scene={"effects": ["read_noise", "marker_placement", "lens_frame_loads",
                           "lens_normal_pressure"]},
        camera={"width_px": 220, "height_px": 200}, synth={"n_frames": 14},
        effect={"marker_placement": {"sd_m": 1e-6}}))
    run_scene(load_scene(path), tmp_path / "run", report=False)
    disp = json.loads((tmp_path / "run" / "displacement" / "displacement.json").read_text())
    assert disp["lattice"]["reference_positions"] == "measured"
    field = DisplacementField.load(tmp_path / "run" / "displacement" / "displacement.npz")
    te = field.track_errors()
    assert te is not None and te.sd_m.size >= 15
    # a dot's localisation error (~0.1–0.3 µm here), or the lattice's irregularity (the
    # placement's 1 µm) for a marker the reference never saw: it slid into view later
    assert 2e-8 < np.median(te.sd_m) < 2e-6
    unseen = te.sd_m > 0.5e-6
    assert unseen.sum() >= 3
    np.testing.assert_allclose(te.sd_m[unseen], 1e-6, rtol=0.3)
    shared = te.variance(field.count.size).reshape(field.count.shape)
    assert np.all(field.sigma_m[field.mask] ** 2 > shared[field.mask])
    inv = json.loads((tmp_path / "run" / "invert" / "inversion.json").read_text())
    rec = inv["track_errors"]
    assert rec["model"] == "correlated along each marker's track"
    assert rec["markers"] == te.sd_m.size and rec["largest_group_cells"] >= 2
    lens = inv["lens_frame"]
    assert np.isfinite(lens["sliding_gradient"]["gradient"])
    assert np.isfinite(lens["shear_pressure_law"]["slope_sd"])
    synth = json.loads((tmp_path / "run" / "synth" / "synth.json").read_text())
    assert synth["lens_frame_loads"]["steps"] >= 2
    # the lens's lateral pressure: p0 a/(2R) at most, J_s raising it where the rubber is
    ln = synth["lens_normal_pressure"]
    assert ln["lens_radius_m"] == 9.4e-3
    assert ln["max_lateral_traction_Pa"] == pytest.approx(
        synth["peak_pressure_Pa"] * synth["contact_radius_m"] / (2 * 9.4e-3), rel=0.2)
    assert inv["lens_normal_pressure"]["placed"].startswith("where the rubber is")
    # the truth's maps are the material points': its pressure sits downstream, as the
    # rubber under the lens has moved against the sliding
    from pipeline.io import load_npz

    truth = load_npz(tmp_path / "run" / "synth" / "truth.npz")
    p = truth["pressure_Pa"]
    assert float(p.sum(axis=0) @ truth["x_m"] / p.sum()) > 100e-6
    _, md = write_report(tmp_path / "run")
    text = md.read_text()
    assert "errors shared along marker tracks" in text and "in the lens frame" in text
    assert "the lens's pressure along its normal" in text
