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

from pipeline import __version__
from pipeline.errors import InputError
from pipeline.io import (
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
from pipeline.records import StageSummary
from pipeline.scene import Scene

PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "opencv-python-headless", "scikit-fem",
            "tifffile", "tqdm")


@dataclass(frozen=True)
class Stage:
    """One stage: its name, the module that owns it, and when it applies.

    The module (imported only when the stage is asked something) holds the stage's adapter
    beside its domain code: ``stage_settings(scene)`` (what its result depends on, hashed
    into its cache key), ``stage_inputs(scene, run_dir)`` (the files it reads, hashed too),
    ``run_stage(scene, folder, inputs, progress)`` (writes :attr:`outputs` into ``folder``
    and returns its ``SUMMARY``, a :class:`~pipeline.records.StageSummary`, for run.json)
    and, where its memory can be large,
    ``memory_estimate(scene)`` (:mod:`pipeline.budget`; nothing allocated).
    """

    name: str
    module: str
    applies: Callable[[Scene], bool]

    @property
    def outputs(self) -> tuple[str, ...]:
        return STAGE_FILES[self.name]

    def _module(self) -> Any:
        return importlib.import_module(self.module)

    def settings(self, scene: Scene) -> dict[str, Any]:
        return self._module().stage_settings(scene)

    def inputs(self, scene: Scene, run_dir: Path) -> dict[str, Path]:
        return self._module().stage_inputs(scene, run_dir)

    def run(self, scene: Scene, folder: Path, inputs: dict[str, Path],
            progress: bool) -> StageSummary:
        return self._module().run_stage(scene, folder, inputs, progress)

    def summary(self, recorded: dict[str, Any], where: str = "run.json") -> StageSummary:
        """The typed summary of a recorded one (InputError naming a missing field)."""
        return self._module().SUMMARY.from_dict(recorded, where)

    def memory(self, scene: Scene) -> Any | None:
        """The stage's :class:`~pipeline.budget.Estimate`, or None where it has none."""
        estimate = getattr(self._module(), "memory_estimate", None)
        return estimate(scene) if estimate is not None else None


def _images(scene: Scene) -> bool:
    """The imaging stages apply to scenes with a camera (not to contact-model scenes)."""
    return scene.camera is not None


# The order of the stages: the one place that knows it.
STAGES: tuple[Stage, ...] = (
    Stage("synth", "pipeline.synth", lambda s: s.synth is not None),
    Stage("detect", "pipeline.imaging.markers", _images),
    Stage("displacement", "pipeline.displacement", _images),
    Stage("invert", "pipeline.inversion.stage", _images),
    Stage("friction", "pipeline.friction", _images),
    Stage("contact", "pipeline.contact.model", lambda s: s.contact is not None),
)


#: What each stage does, for the line printed as it starts.
STAGE_DOES = {
    "synth": "simulating the recording (stack, reference, force log, truth)",
    "detect": "detecting the marker dots",
    "displacement": "indexing the lattice, removing the rigid motion, accumulating the field",
    "invert": "inverting the field into shear and pressure maps",
    "friction": "measuring the average friction τ̄ = F_T/A",
    "contact": "solving the asperity contact model",
}


def check_memory(scene: Scene, max_memory: str | float | None = None,
                 stages: tuple[str, ...] | None = None) -> None:
    """Estimate every applicable stage's peak memory from the scene; refuse one over budget.

    Runs before any stage, so a unit typo fails in milliseconds instead of exhausting the
    machine.  ``max_memory`` (bytes or ``"8GB"``) overrides the default budget
    (:func:`pipeline.budget.budget_bytes`); ``stages`` restricts the check to those names.
    """
    from pipeline.budget import budget_bytes, check

    est = [e for st in STAGES if st.applies(scene) and (stages is None or st.name in stages)
           and (e := st.memory(scene)) is not None]
    check(est, budget_bytes(max_memory), str(scene.path))


@dataclass(frozen=True)
class RunRecord:
    """What :func:`run_scene` did: per-stage records and the path of ``run.json``."""

    out_dir: Path
    stages: list[dict[str, Any]]
    record_path: Path

    def summary(self, name: str) -> StageSummary:
        """The typed summary of stage ``name`` (KeyError where it did not run)."""
        for st in self.stages:
            if st["stage"] == name:
                return stage_named(name).summary(st["summary"], str(self.record_path))
        raise KeyError(f"stage {name!r} did not run")


def stage_named(name: str) -> Stage:
    """The stage called ``name``."""
    for st in STAGES:
        if st.name == name:
            return st
    raise KeyError(f"no stage {name!r} (stages: {', '.join(st.name for st in STAGES)})")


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
    from pipeline.contact.model import stage_inputs as contact_files

    return {**out, **contact_files(scene, Path("."))}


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
              max_memory: str | float | None = None,
              echo: Callable[[str], None] | None = None) -> RunRecord:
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
    echo
        Called with one line as each stage starts and as it ends (its time, or "cached"),
        e.g. ``print``; the command line prints them on stderr.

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
        return _run_locked(scene, out_dir, force, progress, report, echo or (lambda _: None))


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
                report: bool, echo: Callable[[str], None]) -> RunRecord:
    layout = RunLayout(out_dir)
    remove_stale_temporaries(out_dir)
    if progress is None:
        progress = sys.stderr.isatty()
    inputs = input_hashes(scene)
    records = []
    t_total = time.perf_counter()
    todo = [stage for stage in STAGES if stage.applies(scene)]
    for k, stage in enumerate(todo, 1):
        folder = layout.stage(stage.name)
        remove_stale_temporaries(folder)
        files = stage.inputs(scene, out_dir)
        key = stage_key(stage, scene, files)
        t0 = time.perf_counter()
        cached = None if force else _cached(layout.stage_record(stage.name), key)
        if cached is not None:
            try:  # a record of another version, lacking a field its readers need, reruns
                summary = stage.summary(cached["summary"]).to_dict()
                cached_flag = True
            except InputError:
                cached = None
        if cached is None:
            echo(f"[{k}/{len(todo)}] {stage.name}: {STAGE_DOES.get(stage.name, 'running')} …")
            summary = stage.run(scene, folder, files, progress).to_dict()
            files = {n: sha256_file(folder / n) for n in stage.outputs}
            write_text(layout.stage_record(stage.name), dumps_json(
                {"stage": stage.name, "key": key, "files": files, "summary": summary}))
            cached_flag = False
        echo(f"[{k}/{len(todo)}] {stage.name}: "
             + ("cached (inputs and settings unchanged)" if cached_flag else
                f"done in {time.perf_counter() - t0:.2f} s"))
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

        echo("report: writing the lab notebook …")
        write_report(out_dir)
    return RunRecord(out_dir=out_dir, stages=records, record_path=path)
