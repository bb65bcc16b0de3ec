"""Run the stages a scene asks for, in order, with a content-addressed cache and a record.

This is the only module that knows the order of the stages.  Each stage writes into its own
folder ``DIR/<stage>/`` through an atomic folder, then a ``stage.json`` holding its cache key
and the hashes of what it wrote.  A stage whose key (its settings, the inputs' hashes and the
package version) is unchanged and whose outputs are intact is not recomputed.  ``DIR/run.json``
records the resolved scene and effects, package versions, input hashes and per-stage timings.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import __version__
from pipeline.errors import InputError
from pipeline.io import (
    AtomicDir,
    FolderLock,
    canonical_json,
    dumps_json,
    remove_stale_temporaries,
    sha256_bytes,
    sha256_file,
    sha256_path,
    write_text,
)
from pipeline.layout import STAGE_FILES, RunLayout
from pipeline.scene import Scene
from pipeline.synth import synthesize

PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "opencv-python-headless", "scikit-fem",
            "tifffile", "tqdm")


@dataclass(frozen=True)
class Stage:
    """One stage: when it applies, what it reads, what its result depends on, how to run it.

    ``inputs(scene, run_dir)`` names the files the stage reads (hashed into its cache key);
    ``run(scene, folder, inputs, progress)`` writes ``outputs`` into ``folder`` and returns a
    summary for run.json; ``memory(scene)`` estimates its peak working memory before anything
    runs (:mod:`pipeline.budget`).
    """

    name: str
    applies: Callable[[Scene], bool]
    inputs: Callable[[Scene, Path], dict[str, Path]]
    settings: Callable[[Scene], dict[str, Any]]
    outputs: tuple[str, ...]
    run: Callable[[Scene, Path, dict[str, Path], bool], dict[str, Any]]
    memory: Callable[[Scene], Any] | None = None  # Scene -> budget.Estimate, nothing allocated


def _synth_settings(scene: Scene) -> dict[str, Any]:
    d = scene.to_dict()
    for k in ("path", "detection", "displacement", "inversion", "inputs", "material", "surface",
              "contact"):
        d.pop(k, None)
    d["scene"].pop("description", None)
    d["scene"].pop("preset", None)  # synth has no accuracy preset
    return d


def _run_synth(scene: Scene, out: Path, inputs: dict[str, Path],
               progress: bool) -> dict[str, Any]:
    # the displacement stage needs steady frames: say so before rendering a useless stack
    return synthesize(scene, out, progress=progress, min_steady_frames=3).summary


def _experiment_inputs(scene: Scene, run_dir: Path) -> dict[str, Path]:
    """Stack, reference and force log: the synth stage's outputs or the scene's [inputs]."""
    return RunLayout(run_dir).experiment_inputs(scene)


def _detect_settings(scene: Scene) -> dict[str, Any]:
    return {"detection": scene.section_dict("detection")["detection"],
            "dot_diameter_px": scene.markers.diameter_m / scene.camera.pixel_size_m}


def _run_detect(scene: Scene, out: Path, inputs: dict[str, Path],
                progress: bool) -> dict[str, Any]:
    from pipeline.imaging.markers import DetectionSettings, detect_stack
    from pipeline.imaging.stack import open_stack

    if "reference" not in inputs:
        raise InputError(f"{scene.path}: [inputs] reference is required: the displacement "
                         "field is measured against an image of the unloaded block")
    settings = DetectionSettings.from_scene(scene)
    stack = open_stack(inputs["stack"])
    _check_frame_shape(scene, stack.first(), inputs["stack"])
    table, per_frame = detect_stack(stack, settings, progress, str(inputs["stack"]),
                                    stack.n_frames)
    ref = open_stack(inputs["reference"])
    _check_frame_shape(scene, ref.first(), inputs["reference"])
    ref_table, _ = detect_stack(ref, settings, False, str(inputs["reference"]), ref.n_frames)
    with AtomicDir(out) as tmp:
        table.to_csv(tmp.path("markers.csv"), index=False, float_format="%.6f")
        ref_table[ref_table["frame"] == 0].to_csv(tmp.path("reference_markers.csv"),
                                                  index=False, float_format="%.6f")
        rejected: dict[str, int] = {}
        for rec in per_frame:
            for k, v in rec["rejected"].items():
                rejected[k] = rejected.get(k, 0) + v
        summary = {"frames": len(per_frame), "dots": int(len(table)),
                   "dots_per_frame_median": float(np.median([r["dots"] for r in per_frame])),
                   "reference_dots": int((ref_table["frame"] == 0).sum()),
                   "median_sigma_px": float(table["sigma_px"].median()),
                   "median_width_px": float(table["width_px"].median()),
                   "rejected": rejected,
                   "warnings": [w for w in (stack.lossy_warning(),) if w]}
        with open(tmp.path("detect.json"), "w", encoding="utf-8") as f:
            f.write(dumps_json({"summary": summary, "per_frame": per_frame,
                                "effects": scene.resolved_effects()}))
    return summary


def _check_frame_shape(scene: Scene, frame: np.ndarray, path: Path) -> None:
    want = (scene.camera.height_px, scene.camera.width_px)
    if frame.shape != want:
        raise InputError(f"{path}: frames are {frame.shape[0]} × {frame.shape[1]} px, the "
                         f"scene's [camera] says {want[0]} × {want[1]} (height × width)")


def read_checked_log(scene: Scene, path: Path):
    """Read a force log and check it against the scene (load, sign, speed, plateau).

    Returns the :class:`~pipeline.forcelog.ForceLog` and its warnings; raises InputError for
    a log no analysis can use (see :func:`pipeline.forcelog.check_force_log`).
    """
    from pipeline.forcelog import check_force_log, read_force_log

    log = read_force_log(path)
    warnings = check_force_log(log, normal_force_N=scene.lens.normal_force_N,
                               velocity_m_s=scene.sliding.velocity_m_s,
                               steady_tolerance=scene.displacement.steady_tolerance,
                               accept_transient=scene.displacement.accept_transient)
    return log, warnings


def _displacement_settings(scene: Scene) -> dict[str, Any]:
    d = scene.section_dict("displacement", "camera", "markers", "sliding")
    d["first_frame_time_s"] = scene.inputs.first_frame_time_s if scene.inputs else 0.0
    return d


def _run_displacement(scene: Scene, out: Path, inputs: dict[str, Path],
                      progress: bool) -> dict[str, Any]:
    import pandas as pd

    from pipeline.displacement import build_field
    from pipeline.imaging.camera import CameraGeometry

    markers = pd.read_csv(inputs["markers"])
    reference = pd.read_csv(inputs["reference_markers"])
    n_frames = int(markers["frame"].max()) + 1
    t0 = scene.inputs.first_frame_time_s if scene.inputs else 0.0
    times = t0 + np.arange(n_frames) / scene.camera.frame_rate_Hz
    log, log_warnings = (read_checked_log(scene, inputs["force_log"]) if "force_log" in inputs
                         else (None, []))
    res = build_field(markers, reference, times, CameraGeometry.from_scene(scene),
                      scene.markers.pitch_m, scene.sliding.velocity_m_s, log,
                      scene.displacement.grid_m, scene.displacement.steady_tolerance,
                      reference_source=f"reference image (dots in {inputs['reference_markers']})",
                      stack_source=f"{_experiment_inputs(scene, out.parent).get('stack')} "
                                   f"(dots in {inputs['markers']})")
    res.info["force_log_warnings"] = log_warnings
    with AtomicDir(out) as tmp:
        res.field.save(tmp.path("displacement.npz"), effects=scene.resolved_effects())
        res.samples.table().to_csv(tmp.path("samples.csv"), index=False, float_format="%.9g")
        with open(tmp.path("displacement.json"), "w", encoding="utf-8") as f:
            f.write(dumps_json({**res.info, "effects": scene.resolved_effects()}))
    return res.info


def _displacement_inputs(scene: Scene, run_dir: Path) -> dict[str, Path]:
    lay = RunLayout(run_dir)
    out = {"markers": lay.file("detect", "markers.csv"),
           "reference_markers": lay.file("detect", "reference_markers.csv")}
    log = _experiment_inputs(scene, run_dir).get("force_log")
    if log is not None:
        out["force_log"] = log
    return out


def _invert_settings(scene: Scene) -> dict[str, Any]:
    d = scene.section_dict("inversion", "lens", "substrate")
    d["preset"] = scene.info.preset
    d["steady_tolerance"] = scene.displacement.steady_tolerance
    d["finite_thickness"] = scene.has("finite_thickness")
    return d


def _invert_inputs(scene: Scene, run_dir: Path) -> dict[str, Path]:
    out = {"displacement": RunLayout(run_dir).file("displacement", "displacement.npz")}
    log = _experiment_inputs(scene, run_dir).get("force_log")
    if log is not None:
        out["force_log"] = log
    return out


def _run_invert(scene: Scene, out: Path, inputs: dict[str, Path],
                progress: bool) -> dict[str, Any]:
    from pipeline.displacement import DisplacementField
    from pipeline.inversion import invert_scene

    field = DisplacementField.load(inputs["displacement"])
    log = read_checked_log(scene, inputs["force_log"])[0] if "force_log" in inputs else None
    stress = invert_scene(scene, field, log, field_source=str(inputs["displacement"]))
    stress.write(out, effects=scene.resolved_effects())
    return stress.info


def _friction_inputs(scene: Scene, run_dir: Path) -> dict[str, Path]:
    out = dict(_experiment_inputs(scene, run_dir))
    out["stress"] = RunLayout(run_dir).file("invert", "stress.npz")
    return out


def _friction_settings(scene: Scene) -> dict[str, Any]:
    d = scene.section_dict("lens", "substrate", "camera", "markers")
    d["steady_tolerance"] = scene.displacement.steady_tolerance
    d["force_relative_sd"] = scene.inversion.force_relative_sd
    return d


def _run_friction(scene: Scene, out: Path, inputs: dict[str, Path],
                  progress: bool) -> dict[str, Any]:
    from pipeline.friction import average_friction
    from pipeline.imaging.camera import CameraGeometry
    from pipeline.imaging.contact_area import measure_contact_area
    from pipeline.imaging.stack import open_stack
    from pipeline.inversion import StressMap

    if "force_log" not in inputs:
        raise InputError(f"{scene.path}: the friction stage needs a force log ([inputs] "
                         "force_log): τ̄ = F_T/A is the measured force over the area")
    cam = CameraGeometry.from_scene(scene)
    stress = StressMap.load(inputs["stress"])
    log = read_checked_log(scene, inputs["force_log"])[0]
    ref = open_stack(inputs["reference"]).first()
    cx, cy = (float(v) for v in cam.to_px(np.zeros(2)))  # the lens-frame origin, px
    stack = open_stack(inputs["stack"])
    area = measure_contact_area(iter(stack), ref, cam.pixel_size_m,
                                (cx, cy), scene.markers.diameter_m / cam.pixel_size_m,
                                guess_radius_m=float(np.sqrt(stress.contact_mask.sum() / np.pi)
                                                     * (stress.x_m[1] - stress.x_m[0])),
                                n_frames=stack.n_frames)
    res = average_friction(log, lens_radius_m=scene.lens.radius_m,
                           youngs_modulus_Pa=scene.substrate.youngs_modulus_Pa,
                           poisson_ratio=scene.substrate.poisson_ratio,
                           steady_tolerance=scene.displacement.steady_tolerance,
                           force_relative_sd=scene.inversion.force_relative_sd,
                           image_area=area, stress=stress)
    summary = {**res.to_dict(), "image_contact": area.to_dict()}
    with AtomicDir(out) as tmp:
        with open(tmp.path("friction.json"), "w", encoding="utf-8") as f:
            f.write(dumps_json({**summary, "effects": scene.resolved_effects()}))
    return summary


def _images(scene: Scene) -> bool:
    """The imaging stages apply to scenes with a camera (not to contact-model scenes)."""
    return scene.camera is not None


def _contact_settings(scene: Scene) -> dict[str, Any]:
    d = scene.section_dict("surface", "contact", "material", "substrate", "sliding")
    d["preset"] = scene.info.preset
    d["seed"] = scene.seed
    d["effects"] = list(scene.effects)
    return d


def _contact_inputs(scene: Scene, run_dir: Path) -> dict[str, Path]:
    out = {}
    if scene.material.file is not None:
        out["material"] = (scene.path.parent / scene.material.file).resolve()
    if scene.surface is not None and scene.surface.path is not None:
        out["surface"] = (scene.path.parent / scene.surface.path).resolve()
    return out


def _run_contact(scene: Scene, out: Path, inputs: dict[str, Path],
                 progress: bool) -> dict[str, Any]:
    from pipeline.contact.model import run_contact, write_contact

    res = run_contact(scene)
    write_contact(res, out, scene.resolved_effects())
    return res.record


def _memory_of(module: str) -> Callable[[Scene], Any]:
    """A stage's ``memory_estimate(scene)``, its module imported only when it is asked."""
    def estimate(scene: Scene):
        return importlib.import_module(module).memory_estimate(scene)
    return estimate


_synth_memory = _memory_of("pipeline.synth")
_detect_memory = _memory_of("pipeline.imaging.markers")
_invert_memory = _memory_of("pipeline.inversion")
_contact_memory = _memory_of("pipeline.contact.model")


STAGES: tuple[Stage, ...] = (
    Stage("synth", lambda s: s.synth is not None, lambda s, d: {}, _synth_settings,
          STAGE_FILES["synth"], _run_synth, _synth_memory),
    Stage("detect", _images, _experiment_inputs, _detect_settings,
          STAGE_FILES["detect"], _run_detect,
          _detect_memory),
    Stage("displacement", _images, _displacement_inputs, _displacement_settings,
          STAGE_FILES["displacement"], _run_displacement),
    Stage("invert", _images, _invert_inputs, _invert_settings,
          STAGE_FILES["invert"], _run_invert, _invert_memory),
    Stage("friction", _images, _friction_inputs, _friction_settings, STAGE_FILES["friction"],
          _run_friction),
    Stage("contact", lambda s: s.contact is not None, _contact_inputs, _contact_settings,
          STAGE_FILES["contact"], _run_contact, _contact_memory),
)


def check_memory(scene: Scene, max_memory: str | float | None = None,
                 stages: tuple[str, ...] | None = None) -> None:
    """Estimate every applicable stage's peak memory from the scene; refuse one over budget.

    Runs before any stage, so a unit typo fails in milliseconds instead of exhausting the
    machine.  ``max_memory`` (bytes or ``"8GB"``) overrides the default budget
    (:func:`pipeline.budget.budget_bytes`); ``stages`` restricts the check to those names.
    """
    from pipeline.budget import budget_bytes, check

    est = [st.memory(scene) for st in STAGES
           if st.memory is not None and st.applies(scene)
           and (stages is None or st.name in stages)]
    check(est, budget_bytes(max_memory), str(scene.path))


@dataclass(frozen=True)
class RunRecord:
    """What :func:`run_scene` did: per-stage records and the path of ``run.json``."""

    out_dir: Path
    stages: list[dict[str, Any]]
    record_path: Path


def package_versions() -> dict[str, str]:
    """Versions of Python, this package and its dependencies."""
    out = {"python": platform.python_version(), "pipeline": __version__}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def input_hashes(scene: Scene) -> dict[str, str]:
    """SHA-256 of the scene file and of every ``[inputs]`` file."""
    out = {}
    if scene.path.is_file():
        out["scene"] = sha256_file(scene.path)
    for key in ("stack", "reference", "force_log"):
        p = scene.input_path(key)
        if p is not None and p.exists():
            out[key] = sha256_path(p)
    return out


def scene_files(scene: Scene) -> dict[str, Path]:
    """Every file a scene reads: its [inputs], its material CSV and its surface map."""
    out = {k: p for k in ("stack", "reference", "force_log")
           if (p := scene.input_path(k)) is not None}
    return {**out, **_contact_inputs(scene, Path("."))}


def scene_fingerprint(scene: Scene) -> str:
    """Content hash of a resolved scene, of every file it reads and of the code: two scenes
    with the same fingerprint give the same results (the sweep's key of a point)."""
    d = scene.to_dict()
    d.pop("path", None)
    files = {k: sha256_path(p) if p.exists() else "missing"
             for k, p in scene_files(scene).items()}
    return sha256_bytes(canonical_json({"scene": d, "files": files, "version": __version__,
                                        "code": code_hash()}).encode())


@functools.cache
def code_hash() -> str:
    """Hash of the package's source files: a code change invalidates every cached stage,
    not only a version bump."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def stage_key(stage: Stage, scene: Scene, input_files: dict[str, Path]) -> str:
    """Cache key: hash of the stage name, package version and source, settings and the
    content of its input files."""
    hashes = {}
    for k, p in input_files.items():
        if not p.exists():
            raise InputError(f"stage {stage.name}: input {k} not found: {p}")
        hashes[k] = sha256_path(p)  # a stack may be a folder of frames
    return sha256_bytes(canonical_json({
        "stage": stage.name, "version": __version__, "code": code_hash(),
        "settings": stage.settings(scene),
        "inputs": hashes,
    }).encode())


def _cached(rec_path: Path, key: str) -> dict[str, Any] | None:
    """The stage record ``rec_path`` (``stage.json``) if its folder holds intact outputs for
    ``key``, else ``None``."""
    folder = rec_path.parent
    if not rec_path.is_file():
        return None
    try:
        rec = json.loads(rec_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if rec.get("key") != key:
        return None
    for name, digest in rec.get("files", {}).items():
        p = folder / name
        if not p.is_file() or sha256_file(p) != digest:
            return None
    return rec


def run_scene(scene: Scene, out_dir: str | Path, force: bool = False,
              progress: bool | None = None, report: bool = True,
              max_memory: str | float | None = None) -> RunRecord:
    """Run every stage that applies to ``scene`` into ``out_dir`` and write ``run.json``.

    Parameters
    ----------
    scene
        The validated scene.
    out_dir
        Run folder; created if needed.
    force
        Recompute every stage even when its cache is valid.
    progress
        Progress bars on stderr; default: only when stderr is a terminal.
    report
        Write the lab-notebook report (``DIR/report/``) at the end.
    max_memory
        Memory budget (bytes, or a size such as ``"8GB"``); default a fraction of the
        machine's memory.  A stage estimated over it stops the run before anything runs.

    Raises
    ------
    InputError
        A stage over the memory budget, the folder in use by another run or holding another
        scene's run, or any stage's bad input.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    check_memory(scene, max_memory)
    with FolderLock(out_dir, "run"):
        _check_folder_owner(scene, out_dir, force)
        return _run_locked(scene, out_dir, force, progress, report)


def _check_folder_owner(scene: Scene, out_dir: Path, force: bool) -> None:
    """Refuse to overwrite the run of another scene file (``force`` replaces it)."""
    rec = RunLayout(out_dir).record
    if force or not rec.is_file():
        return
    try:
        old = json.loads(rec.read_text(encoding="utf-8"))["scene"]["path"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # not a readable record: nothing of value to protect
    if str(old) != str(scene.path):
        raise InputError(f"{out_dir}: holds the run of another scene ({old}); choose another "
                         "--out, or pass --force to replace it")


def _run_locked(scene: Scene, out_dir: Path, force: bool, progress: bool | None,
                report: bool) -> RunRecord:
    layout = RunLayout(out_dir)
    remove_stale_temporaries(out_dir)
    if progress is None:
        progress = sys.stderr.isatty()
    inputs = input_hashes(scene)
    records = []
    t_total = time.perf_counter()
    for stage in STAGES:
        if not stage.applies(scene):
            continue
        folder = layout.stage(stage.name)
        remove_stale_temporaries(folder)
        files = stage.inputs(scene, out_dir)
        key = stage_key(stage, scene, files)
        t0 = time.perf_counter()
        cached = None if force else _cached(layout.stage_record(stage.name), key)
        if cached is not None:
            summary, cached_flag = cached["summary"], True
        else:
            summary = stage.run(scene, folder, files, progress)
            files = {n: sha256_file(folder / n) for n in stage.outputs}
            write_text(layout.stage_record(stage.name), dumps_json(
                {"stage": stage.name, "key": key, "files": files, "summary": summary}))
            cached_flag = False
        records.append({
            "stage": stage.name,
            "cached": cached_flag,
            "key": key,
            "wall_time_s": round(time.perf_counter() - t0, 4),
            "outputs": [f"{stage.name}/{n}" for n in stage.outputs],
            "summary": summary,
        })
    record = {
        "scene": scene.to_dict(),
        "effects": scene.resolved_effects(),
        "versions": package_versions(),
        "inputs": inputs,
        "stages": records,
        "total_wall_time_s": round(time.perf_counter() - t_total, 4),
        "platform": {"machine": platform.machine(), "system": platform.system(),
                     "processor": platform.processor()},
    }
    path = layout.record
    write_text(path, dumps_json(record))
    if report and records:
        from pipeline.report.notebook import write_report

        write_report(out_dir)
    return RunRecord(out_dir=out_dir, stages=records, record_path=path)
