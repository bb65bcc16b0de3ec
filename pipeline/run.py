"""Run the stages a scene asks for, in order, with a content-addressed cache and a record.

This is the only module that knows the order of the stages.  Each stage writes into its own
folder ``DIR/<stage>/`` through an atomic folder, then a ``stage.json`` holding its cache key
and the hashes of what it wrote.  A stage whose key (its settings, the inputs' hashes and the
package version) is unchanged and whose outputs are intact is not recomputed.  ``DIR/run.json``
records the resolved scene and effects, package versions, input hashes and per-stage timings.
"""

from __future__ import annotations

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
    canonical_json,
    dumps_json,
    remove_stale_temporaries,
    sha256_bytes,
    sha256_file,
    write_text,
)
from pipeline.scene import Scene
from pipeline.synth import OUTPUT_FILES as SYNTH_FILES
from pipeline.synth import synthesize

PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "opencv-python-headless", "scikit-fem",
            "tifffile", "tqdm")


@dataclass(frozen=True)
class Stage:
    """One stage: when it applies, what its result depends on, and how to run it."""

    name: str
    applies: Callable[[Scene], bool]
    settings: Callable[[Scene], dict[str, Any]]
    outputs: tuple[str, ...]
    run: Callable[[Scene, Path, bool], dict[str, Any]]


def _synth_settings(scene: Scene) -> dict[str, Any]:
    d = scene.to_dict()
    d.pop("path")
    d["scene"].pop("description", None)
    d["scene"].pop("preset", None)  # synth has no accuracy preset
    return d


def _run_synth(scene: Scene, out: Path, progress: bool) -> dict[str, Any]:
    return synthesize(scene, out, progress=progress).summary


STAGES: tuple[Stage, ...] = (
    Stage("synth", lambda s: s.synth is not None, _synth_settings, SYNTH_FILES, _run_synth),
)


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
        if p is not None and p.is_file():
            out[key] = sha256_file(p)
    return out


def stage_key(stage: Stage, scene: Scene, inputs: dict[str, str]) -> str:
    """Cache key: hash of the stage name, package version, settings and input hashes."""
    inputs = {k: v for k, v in inputs.items() if k != "scene"}  # settings already cover it
    return sha256_bytes(canonical_json({
        "stage": stage.name, "version": __version__, "settings": stage.settings(scene),
        "inputs": inputs,
    }).encode())


def _cached(folder: Path, key: str) -> dict[str, Any] | None:
    """The stage record if the folder holds intact outputs for ``key``, else ``None``."""
    rec_path = folder / "stage.json"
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
              progress: bool | None = None) -> RunRecord:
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
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out_dir)
    if progress is None:
        progress = sys.stderr.isatty()
    inputs = input_hashes(scene)
    records = []
    t_total = time.perf_counter()
    for stage in STAGES:
        if not stage.applies(scene):
            continue
        folder = out_dir / stage.name
        remove_stale_temporaries(folder)
        key = stage_key(stage, scene, inputs)
        t0 = time.perf_counter()
        cached = None if force else _cached(folder, key)
        if cached is not None:
            summary, cached_flag = cached["summary"], True
        else:
            summary = stage.run(scene, folder, progress)
            files = {n: sha256_file(folder / n) for n in stage.outputs}
            write_text(folder / "stage.json", dumps_json(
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
    if not records:
        record["note"] = ("no stage of this version applies to this scene: experiment inputs are "
                          "processed by the detection stage, which is not implemented yet")
    path = out_dir / "run.json"
    write_text(path, dumps_json(record))
    return RunRecord(out_dir=out_dir, stages=records, record_path=path)
