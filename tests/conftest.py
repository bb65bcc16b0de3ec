"""Shared fixtures: small scenes built in code, with fixed seeds."""

from __future__ import annotations

import copy
import os
from pathlib import Path

# the suite runs on every core (pytest-xdist): one BLAS thread a worker, set before NumPy
# loads its BLAS, or the workers' threads oversubscribe the cores
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples"

BASE: dict = {
    "scene": {"name": "tiny", "seed": 7, "effects": []},
    "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4},
    "sliding": {"velocity_m_s": 1e-3},
    "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5},
    "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
    "camera": {"pixel_size_m": 10e-6, "width_px": 96, "height_px": 80, "frame_rate_Hz": 10.0,
               "bit_depth": 8},
    "synth": {"n_frames": 3, "grid_m": 40e-6, "truth_grid_m": 80e-6},
}


def scene_dict(**changes) -> dict:
    """A copy of the tiny scene with ``section={key: value}`` updates applied."""
    d = copy.deepcopy(BASE)
    for section, values in changes.items():
        if values is None:
            d.pop(section, None)
        else:
            d.setdefault(section, {}).update(values)
    return d


def write_toml(path: Path, d: dict) -> Path:
    """Write a nested dict as TOML (enough for scenes: tables of scalars and lists)."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = []

    def table(prefix, t):
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict)}
        lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {val(v)}" for k, v in scalars.items())
        lines.append("")
        for k, v in t.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}", v)

    for name, t in d.items():
        if all(isinstance(v, dict) for v in t.values()) and t:
            for k, v in t.items():
                table(f"{name}.{k}", v)
        else:
            table(name, t)
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def as_experiment(name: str, folder: Path, preset: str | None = None):
    """A sample's committed stack read as an experiment (no synthesis), at the sample's
    preset or ``preset``; its scene file written into ``folder``."""
    import tomllib

    from pipeline.scene import scene_from_dict

    d = tomllib.loads((SAMPLES / f"{name}.toml").read_text())
    if preset is not None:
        d["scene"]["preset"] = preset
    d.pop("synth")
    d.pop("effect", None)
    d["scene"]["effects"] = []
    src = SAMPLES / name
    d["inputs"] = {k: str(src / f) for k, f in (("stack", "stack.tif"),
                                                ("reference", "reference.tif"),
                                                ("force_log", "force_log.csv"))}
    return scene_from_dict(d, folder / f"{name}.toml")


@pytest.fixture(scope="session")
def smooth_experiment_run(tmp_path_factory):
    """The committed experiment scene ``experiment_smooth_uniform.toml`` run at its preset,
    report included: (run folder, run record).  Shared by the run and the report tests (one
    run of ~35 s); tests read it and must not change it, and are marked
    ``xdist_group("smooth_experiment_run")`` so that one worker makes it."""
    from pipeline.run import run_scene
    from pipeline.scene import load_scene

    out = tmp_path_factory.mktemp("experiment") / "run"
    return out, run_scene(load_scene(SAMPLES / "experiment_smooth_uniform.toml"), out)


#: Where the misplaced-centre run's scene puts the lens apex in the field's frame, m.
MISPLACED_APEX = (30e-6, -20e-6)


@pytest.fixture(scope="session")
def misplaced_smooth_run(tmp_path_factory):
    """smooth_uniform's images analysed with a scene that misplaces the image centre by
    :data:`MISPLACED_APEX` (the apex is then to be located from the field), at ``standard``,
    without the report: (run folder, run record).  Shared by the friction-law and the
    location tests (marked ``xdist_group("misplaced_smooth_run")``): one run of ~40 s."""
    import dataclasses

    from pipeline.run import run_scene

    tmp = tmp_path_factory.mktemp("misplaced")
    sc = as_experiment("smooth_uniform", tmp)
    sc = dataclasses.replace(sc, camera=dataclasses.replace(sc.camera,
                                                            field_center_m=MISPLACED_APEX))
    return tmp / "run", run_scene(sc, tmp / "run", report=False)


@pytest.fixture
def numerics():
    """Floating-point errors raise inside numerical tests."""
    with np.errstate(all="raise"):
        yield
