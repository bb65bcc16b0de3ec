"""Sweeps on Dask: every point, a failing point isolated, resume after an interruption."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.errors import InputError
from pipeline.sweep import load_sweep, run_sweep
from tests.conftest import write_toml

BASE = {
    "scene": {"name": "sinus", "seed": 0, "effects": ["viscoelastic"], "preset": "draft"},
    "sliding": {"velocity_m_s": 1.0},
    "substrate": {"youngs_modulus_Pa": 3e6, "poisson_ratio": 0.5},
    "material": {"equilibrium_shear_modulus_Pa": 1e6, "shear_moduli_Pa": [9e6],
                 "relaxation_times_s": [1e-3]},
    "surface": {"kind": "sinusoid", "amplitude_m": 2e-6, "wavelength_m": 1e-3, "dimension": 1},
    "contact": {"mean_pressure_Pa": 2e6, "window_m": 1e-3, "grid": 64},
}


def _sweep(tmp_path, speeds, amplitudes=(2e-6,)):
    write_toml(tmp_path / "base.toml", BASE)
    (tmp_path / "s.toml").write_text(
        '[sweep]\nname = "speed"\nbase = "base.toml"\noutputs = ["tau_v_Pa", "converged"]\n'
        f'[sweep.grid]\n"sliding.velocity_m_s" = {list(speeds)}\n'
        f'"surface.amplitude_m" = {list(amplitudes)}\n')
    return tmp_path / "s.toml"


def _exact(v, delta=2e-6):
    k = 2 * np.pi / 1e-3
    w = k * v
    G = 1e6 + 9e6 * 1j * w * 1e-3 / (1 + 1j * w * 1e-3)
    return 0.25 * delta**2 * k**2 * (4 * G).imag


def test_sweep_runs_every_point_and_resumes(tmp_path):
    path = _sweep(tmp_path, [0.1, 1.0])
    rows = run_sweep(path, tmp_path / "out", workers=1, processes=False)
    assert [r["status"] for r in rows] == ["ok", "ok"] and not any(r["cached"] for r in rows)
    table = pd.read_csv(tmp_path / "out" / "results.csv")
    for _, r in table.iterrows():
        assert r["tau_v_Pa"] == pytest.approx(_exact(r["sliding.velocity_m_s"]), rel=1e-6)
    assert (tmp_path / "out" / "sweep.png").is_file()
    # "interrupted" after those two: a larger sweep reruns only the new point
    rows = run_sweep(_sweep(tmp_path, [0.1, 1.0, 10.0]), tmp_path / "out", workers=1,
                     processes=False)
    assert [r["cached"] for r in rows] == [True, True, False]
    assert len(pd.read_csv(tmp_path / "out" / "results.csv")) == 3


def test_a_failing_point_is_recorded_and_the_rest_go_on(tmp_path, monkeypatch):
    import pipeline.contact.model as model

    real = model.run_contact

    def flaky(scene):
        if scene.sliding.velocity_m_s == 1.0:
            raise RuntimeError("solver exploded")
        return real(scene)

    monkeypatch.setattr(model, "run_contact", flaky)
    rows = run_sweep(_sweep(tmp_path, [0.1, 1.0, 10.0]), tmp_path / "out", workers=1,
                     processes=False)
    status = {r["sliding.velocity_m_s"]: r for r in rows}
    assert status[1.0]["status"] == "failed" and "solver exploded" in status[1.0]["error"]
    assert status[0.1]["status"] == status[10.0]["status"] == "ok"
    rec = json.loads(next((tmp_path / "out" / "points").glob("*/point.json")).read_text())
    assert "status" in rec


def test_bad_sweeps_are_input_errors(tmp_path, capsys):
    path = _sweep(tmp_path, [0.1])
    path.write_text(path.read_text().replace('"surface.amplitude_m"', '"amplitude_m"'))
    with pytest.raises(InputError, match="TABLE.KEY"):
        load_sweep(path)
    # a point that is not a valid scene is refused before anything runs
    path = _sweep(tmp_path, [0.1], amplitudes=[-1.0])
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "is not a valid scene" in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.csv").exists()
