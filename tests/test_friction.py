"""The local friction law from the stress maps: uniform and Amontons shear told apart."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from pipeline.friction import shear_pressure_law
from pipeline.run import run_scene
from pipeline.scene import scene_from_dict
from tests.conftest import SAMPLES


def _as_experiment(name, tmp_path):
    """A sample's committed stack read as an experiment (no synthesis)."""
    d = tomllib.loads((SAMPLES / f"{name}.toml").read_text())
    d.pop("synth")
    d.pop("effect", None)
    d["scene"]["effects"] = []
    folder = SAMPLES / name
    d["inputs"] = {k: str(folder / f) for k, f in (("stack", "stack.tif"),
                                                   ("reference", "reference.tif"),
                                                   ("force_log", "force_log.csv"))}
    return scene_from_dict(d, tmp_path / f"{name}.toml")


@pytest.mark.parametrize("name, right, wrong", [("smooth_uniform", "uniform", "amontons"),
                                                ("hard_low_snr", "amontons", "uniform")])
def test_the_maps_tell_uniform_from_amontons(tmp_path, name, right, wrong):
    """Images → markers → field → maps → τ = τ0 + α p: the error bar of the fit (posterior
    covariance) excludes the wrong model and not the right one.  Measured: uniform sample
    α = 0.009 ± 0.018, τ0 79 sd from 0; Amontons sample (μ = 1.2) α = 1.18 ± 0.09."""
    rec = run_scene(_as_experiment(name, tmp_path), tmp_path / "run")
    summary = {s["stage"]: s["summary"] for s in rec.stages}
    law = summary["invert"]["shear_pressure_law"]
    # the average friction: τ̄ = F_T/A against the truth's, within its uncertainty
    from pipeline.io import load_npz

    t = load_npz(SAMPLES / name / "truth.npz")
    truth_tau = float(t["friction_force_N"]) / (np.pi * float(t["contact_radius_m"]) ** 2)
    fr = summary["friction"]
    assert abs(fr["tau_mean_Pa"] - truth_tau) < 2 * fr["tau_mean_sd_Pa"]
    assert fr["tau_mean_sd_Pa"] < 0.05 * truth_tau
    z = {"uniform": law["z_uniform"], "amontons": law["z_amontons"]}
    assert abs(z[wrong]) > 5
    assert abs(z[right]) < 3
    if name == "hard_low_snr":
        assert law["slope"] == pytest.approx(1.2, abs=3 * law["slope_sd"])


def test_fit_oracle_and_independent_cells():
    """An exact τ = τ0 + α p map is fitted exactly; independent-cell errors scale as 1/√n."""
    x = (np.arange(64) - 31.5) * 40e-6
    X, Y = np.meshgrid(x, x)
    p = np.clip(1e6 * (1 - (X**2 + Y**2) / 1e-6), 0, None)
    law = shear_pressure_law(x, x, -(2e5 + 0.3 * p), p, 1e-3, shear_sd_Pa=np.full(p.shape, 1e4))
    assert law.tau0_Pa == pytest.approx(2e5) and law.slope == pytest.approx(0.3)
    assert law.excludes("uniform") and law.excludes("amontons")
    assert law.covariance_source == "independent cells"
    with pytest.raises(ValueError, match="no fit"):
        shear_pressure_law(x, x, p, p, 1e-5, shear_sd_Pa=np.ones(p.shape))


def test_contact_area_from_the_shading():
    """hard_low_snr shades its contact (−6 %): the radius within 2 sd of the truth (measured
    +0.7 %, one pixel); smooth_uniform does not: "not visible"."""
    from pipeline.imaging.contact_area import measure_contact_area
    from pipeline.imaging.stack import open_stack
    from pipeline.io import load_npz

    for name, visible in (("hard_low_snr", True), ("smooth_uniform", False)):
        folder = SAMPLES / name
        t = load_npz(folder / "truth.npz")
        a = float(t["contact_radius_m"])
        r = measure_contact_area(iter(open_stack(folder / "stack.tif")),
                                 open_stack(folder / "reference.tif").first(), 10e-6,
                                 (255.5, 255.5), 2.0, guess_radius_m=a)
        assert r.visible is visible
        if visible:
            assert abs(r.radius_m - a) < 2 * r.radius_sd_m
            assert r.contrast == pytest.approx(-0.06, abs=0.03)
