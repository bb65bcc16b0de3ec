"""The seed's experimental figures from synthetic series: the fits and error bars they draw,
the shipped series, and the command end to end on a small series at draft."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pipeline import seed_experiments as sx
from pipeline.cli import main
from pipeline.errors import InputError
from pipeline.sweep import load_sweep
from tests.conftest import SAMPLES


def test_fit_line_recovers_a_line_and_its_textbook_error():
    x = np.arange(5.0)
    fit = sx.fit_line(x, 2 + 3 * x, np.full(5, 0.1))
    assert fit.slope == pytest.approx(3.0) and fit.intercept == pytest.approx(2.0)
    # σ_slope = σ / √Σ(x − x̄)²
    assert fit.slope_sd == pytest.approx(0.1 / math.sqrt(10.0))
    # no error bars: the residual scatter gives the error
    noisy = sx.fit_line(x, 2 + 3 * x + np.r_[0.1, -0.1, 0, 0.1, -0.1], np.zeros(5))
    assert 0 < noisy.slope_sd < 0.1
    with pytest.raises(ValueError):
        sx.fit_line([1.0, 1.0], [1.0, 2.0], [0.1, 0.1])


def test_the_gradient_along_sliding_of_an_exact_map():
    x = np.linspace(-2e-3, 2e-3, 81)
    X, _ = np.meshgrid(x, x)
    a, g, tau0 = 1.5e-3, 0.25, 0.8e6
    st = SimpleNamespace(x_m=x, y_m=x, shear_x_Pa=-tau0 * (1 + g * X / a))
    assert sx.gradient_along_sliding(st, a) == pytest.approx((g, tau0), rel=1e-9)


def _point(phi, v, tau, sd, ind, truth):
    return {"status": "ok", "values": {}, "folder": "", "error": "", "wall_time_s": 1.0,
            "data": {"lens": {"particle_density_per_m2": phi, "normal_force_N": 1.4},
                     "sliding": {"velocity_m_s": v}, "synth": {"shear_stress_Pa": truth}},
            "summary": {"friction": {"tau_mean_Pa": tau, "tau_mean_sd_Pa": sd,
                                     "area_source": "Hertz",
                                     "tau_mean_independent_sd_Pa": ind}}}


def test_a_series_common_error_cancels_in_its_ratio_and_scales_its_slope():
    """3 % common to the points (calibration, modulus) and 0.1 % of their own: the ratio to
    the smooth lens carries only the own part; the slope carries both."""
    taus = [0.4e6, 0.5e6, 0.8e6]
    pts = [_point(phi, 1e-3, t, t * math.hypot(0.03, 1e-3), t * 1e-3, t)
           for phi, t in zip((0.0, 7.5e12, 30e12), taus, strict=True)]
    den = sx.density_study({"points": pts})
    assert den["slope_N"] == pytest.approx(0.4e6 / 30e12, rel=1e-6)
    assert den["common_relative_sd"] == pytest.approx(0.03, rel=1e-6)
    assert den["ratio_to_smooth"][-1] == pytest.approx(2.0)
    assert den["ratio_sd"][-1] == pytest.approx(2.0 * math.hypot(1e-3, 1e-3), rel=1e-6)
    assert 0.03 < den["slope_sd_N"] / den["slope_N"] < 0.032
    # the velocity series: Δτ's slope in ln v is recovered, and the verdicts read it
    vs = [1e-5, 1e-4, 1e-3]
    smooth = [0.4e6 * (1 + 0.05 * math.log(v / 1e-3)) for v in vs]
    delta = [1e5 * (1 + 0.1 * math.log(v / 1e-3)) for v in vs]
    vel_pts = ([_point(0.0, v, t, 0.03 * t, 1e-3 * t, t) for v, t in zip(vs, smooth,
                                                                           strict=True)]
               + [_point(6.7e12, v, t + d, 0.03 * (t + d), 1e-3 * (t + d), t + d)
                  for v, t, d in zip(vs, smooth, delta, strict=True)])
    vel = sx.velocity_study({"points": vel_pts})
    assert vel["smooth"]["per_ln_v_Pa"] == pytest.approx(0.4e6 * 0.05, rel=1e-6)
    assert vel["difference"]["per_ln_v_Pa"] == pytest.approx(1e4, rel=1e-6)
    rows = sx.verdicts(den, {"loads": []}, vel, model_slope_N=1e-9)
    assert all("not recovered" not in r["verdict"] for r in rows[:-1])
    assert "weaker" in rows[-1]["verdict"]
    # a series with one lens only is refused with what it has
    with pytest.raises(InputError, match="smooth lens"):
        sx.velocity_study({"points": vel_pts[3:]})


@pytest.mark.parametrize("preset", ["draft", "standard", "fine"])
def test_the_shipped_series_are_valid_at_every_preset(preset):
    folder = SAMPLES / "seed_series"
    sizes = {}
    for name in sx.SERIES:
        _, points, _ = load_sweep(folder / f"{name}.toml", {"scene.preset": preset})
        assert all(p.data["scene"]["preset"] == preset for p in points)
        sizes[name] = len(points)
    assert sizes == {"density": 3, "load": 3, "velocity": 10}


def _small_series(tmp_path):
    """The shipped base scene shrunk (0.3 N, a 288 px camera, 16 frames) and three series
    of 2, 1 and 2 points."""
    tmp_path.mkdir()
    base = (SAMPLES / "seed_series" / "base.toml").read_text()
    for old, new in (("normal_force_N = 1.4", "normal_force_N = 0.3"),
                     ("width_px = 512", "width_px = 288"), ("height_px = 512", "height_px = 288"),
                     ("n_frames = 40", "n_frames = 16")):
        assert old in base
        base = base.replace(old, new)
    (tmp_path / "base.toml").write_text(base)
    (tmp_path / "density.toml").write_text(
        '[sweep]\nbase = "base.toml"\n[sweep.zip]\n'
        '"lens.particle_density_per_m2" = [0.0, 29.5e12]\n'
        '"synth.shear_stress_Pa" = [0.4e6, 0.8e6]\n')
    (tmp_path / "load.toml").write_text(
        '[sweep]\nbase = "base.toml"\n[sweep.grid]\n"lens.normal_force_N" = [0.3]\n'
        '[sweep.set]\n"lens.particle_density_per_m2" = 29.5e12\n'
        '"synth.shear_model" = "gradient"\n"synth.shear_stress_Pa" = 0.8e6\n'
        '"synth.shear_gradient" = 0.25\n')
    (tmp_path / "velocity.toml").write_text(
        '[sweep]\nbase = "base.toml"\n[sweep.zip]\n'
        '"lens.particle_density_per_m2" = [0.0, 6.7e12]\n'
        '"synth.shear_stress_Pa" = [0.4e6, 0.49e6]\n')
    return tmp_path


def test_the_experimental_figures_on_a_small_series_at_draft(tmp_path, capsys):
    """Through the whole image pipeline and the model: the figures, the comparison and the
    table are written, τ̄ is recovered to its error bars at every point, the ratio at
    29.5 µm⁻² is the truth's, a rerun reuses every run, and a missing series file is an input
    error."""
    series = _small_series(tmp_path / "series")
    out = tmp_path / "fig"
    argv = ["seed-figures", "--series", str(series), "--out", str(out), "--preset", "draft",
            "--placements", "1"]
    assert main(argv) == 0
    for f in ("seed_exp_density.png", "seed_exp_profiles.png", "seed_exp_velocity.png",
              "seed_partial.png", "seed.json", "seed.md", "compare/compare.json"):
        assert (out / f).stat().st_size > 0, f
    full = json.loads((out / "seed.json").read_text())
    # the model in partial contact against the series: the model's slope is far weaker (the
    # gap the README explains), and the comparison's measured slope is the density series'
    cmp = full["comparison"]
    assert 0 < cmp["ratio_model_to_measured"] < 0.5
    assert cmp["slope_measured_N"] == pytest.approx(full["experiments"]["density"]["slope_N"],
                                                    rel=0.05)
    res = full["experiments"]
    den = res["density"]
    for t, s, truth in zip(den["tau_mean_Pa"], den["tau_mean_sd_Pa"], den["truth_Pa"],
                           strict=True):
        assert abs(t - truth) < 2 * s
    assert den["ratio_to_smooth"][-1] == pytest.approx(2.0, rel=0.01)
    (L,) = res["load"]["loads"]
    assert 0.0 < L["gradient"] < 0.5  # the truth's 0.25, on a coarse draft map
    assert "synthetic" in (out / "seed.md").read_text()
    capsys.readouterr()
    done = {f: f.stat().st_mtime_ns for f in (out / "runs").glob("*/*/points/*/point.json")}
    assert len(done) == 5
    again = [*argv, "--part", "experiments"]
    assert main(again) == 0  # every point reused, none rerun
    assert {f: f.stat().st_mtime_ns for f in done} == done
    (series / "load.toml").unlink()
    assert main(again) == 2
    assert "load series' sweep file is missing" in capsys.readouterr().err


def test_the_comparison_takes_the_density_series_smooth_run_first():
    """compare takes the density slope at its first smooth run's speed: that must be the
    density series' own smooth lens, not the slowest run of the velocity series."""
    den = {"points": [_point(0.0, 1e-3, 4e5, 1e4, 40, 4e5),
                      _point(29.5e12, 1e-3, 8e5, 2e4, 80, 8e5)]}
    vel = {"points": [_point(phi, v, 4e5, 1e4, 40, 4e5) for phi in (0.0, 6.7e12)
                      for v in (1e-5, 1e-3, 1e-4)]}
    smooth, rough = sx.comparison_runs({"density": den, "velocity": vel})
    assert [(sx._lens(p), sx._speed(p)) for p in smooth] == [(0.0, 1e-3), (0.0, 1e-5),
                                                             (0.0, 1e-4)]
    assert smooth[0] is den["points"][0]
    assert [sx._lens(p) for p in rough] == [29.5e12] + [6.7e12] * 3
    with pytest.raises(InputError, match="smooth lens"):
        sx.comparison_runs({"density": {"points": den["points"][1:]}, "velocity": vel})


def test_nothing_cancels_when_the_areas_have_different_sources():
    """A run whose area was measured in the images shares no modulus error with a Hertz run:
    its whole sd is its own, and so is the ratio's."""
    pts = [_point(0.0, 1e-3, 4e5, 4e5 * 0.033, 40, 4e5),
           _point(30e12, 1e-3, 8e5, 8e5 * 0.033, 80, 8e5)]
    pts[1]["summary"]["friction"]["area_source"] = "images (contact shading)"
    den = sx.density_study({"points": pts})
    assert den["common_relative_sd"] == 0.0
    assert den["ratio_sd"][-1] == pytest.approx(2.0 * math.hypot(0.033, 0.033), rel=1e-6)
    assert den["ratio_sd"][0] == 0.0
    # a point that does not state its lens is refused with the series' name
    del pts[0]["data"]["lens"]["particle_density_per_m2"]
    with pytest.raises(InputError, match="density series.*particle_density_per_m2"):
        sx.density_study({"points": pts})
    assert sx._recovered(1.0, 0.0, 1.0).startswith("equal to the truth")
