"""The local friction law from the stress maps: uniform and Amontons shear told apart."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.friction import shear_pressure_law
from pipeline.run import run_scene
from tests.conftest import SAMPLES, as_experiment


@pytest.mark.xdist_group("misplaced_smooth_run")
@pytest.mark.parametrize("name, right, wrong", [("smooth_uniform", "uniform", "amontons"),
                                                ("hard_low_snr", "amontons", "uniform")])
def test_the_maps_tell_uniform_from_amontons(tmp_path, request, name, right, wrong):
    """Images → markers → field → maps → τ = τ0 + α p: the error bar of the fit (posterior
    covariance, exact by conjugate gradients) excludes the wrong model and not the right one.
    Measured with the default smooth prior (trend with the pressure) on the same fields
    (analyses/bench_friction_law.py): uniform sample α = −0.002 ± 0.008, τ0 174 sd from 0;
    Amontons sample (μ = 1.2) α = 1.203 ± 0.102 (z_uniform 12).  smooth_uniform's is the
    run whose scene misplaces the image centre (shared with tests/test_locate.py): the law,
    read in the frame of the apex located, must not care."""
    if name == "smooth_uniform":
        rec = request.getfixturevalue("misplaced_smooth_run")[1]
    else:
        rec = run_scene(as_experiment(name, tmp_path), tmp_path / "run", report=False)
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
        # two measurements of the apex, the shaded zone in the images and the shear's edge in
        # the field, agree (measured: −8.5 µm in x, 0.8 sd)
        apex = fr["apex_check"]
        assert apex is not None and np.all(np.abs(apex["z"]) < 3)
        assert np.hypot(*apex["field_m"]) < 20e-6
    else:
        assert fr["apex_check"] is None  # no shading to see the zone by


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
    # a covariance function over the cells gives the same sds as independent cells, and the
    # noise-only sds equal the posterior's when the two functions are one
    sd = np.full(p.shape, 1e4)

    def cov(L):
        return (L * sd.ravel() ** 2) @ L.T

    both = shear_pressure_law(x, x, -(2e5 + 0.3 * p), p, 1e-3, covariance=cov,
                              support_mask=np.ones(p.shape, bool), noise_covariance=cov)
    assert both.slope_sd == pytest.approx(law.slope_sd, rel=1e-9)
    assert both.slope_noise_sd == pytest.approx(both.slope_sd, rel=1e-9)
    assert both.tau0_noise_sd_Pa == pytest.approx(both.tau0_sd_Pa, rel=1e-9)


def test_the_gradient_along_sliding_oracle():
    """τ = τ0 (1 + g (x/a)³) fitted by a line over the disc ρ = 0.8 a: the slope of x³ over a
    disc is ρ²/2 (⟨x⁴⟩/⟨x²⟩), so the fitted g is g ρ²/(2a²) = 0.32 g; a linear truth gives g
    itself; the sd scales with the cells' sd."""
    from pipeline.friction import sliding_gradient

    a = 1e-3
    x = (np.arange(128) - 63.5) * 20e-6
    X, _ = np.meshgrid(x, x)
    sd = np.full(X.shape, 1e4)
    cubic = sliding_gradient(x, x, -4e5 * (1 + 0.5 * (X / a) ** 3), a, shear_sd_Pa=sd)
    assert cubic.region_radius_m == pytest.approx(0.8 * a)
    assert cubic.gradient == pytest.approx(0.32 * 0.5, rel=0.02)
    linear = sliding_gradient(x, x, -4e5 * (1 + 0.25 * X / a), a, shear_sd_Pa=sd)
    assert linear.gradient == pytest.approx(0.25, rel=1e-9)
    assert linear.tau0_Pa == pytest.approx(4e5, rel=1e-9)
    half = sliding_gradient(x, x, -4e5 * (1 + 0.25 * X / a), a, shear_sd_Pa=sd / 2)
    assert half.gradient_sd == pytest.approx(linear.gradient_sd / 2, rel=1e-9)


def test_contact_area_from_the_shading():
    """hard_low_snr shades its contact (−6 %): the radius within 2 sd and 0.4 px of the truth
    (measured −1.3 µm; removing the dots by a grey closing, as before, put the edge a pixel
    out: +0.7 %); smooth_uniform does not: "not visible"."""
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
            assert abs(r.radius_m - a) < 4e-6
            assert r.contrast == pytest.approx(-0.06, abs=0.03)
            # the zone's centre is the apex (the image centre here), within its sd
            assert np.all(np.abs(r.center_m) < 3 * np.asarray(r.center_sd_m))
            assert np.all(np.asarray(r.center_sd_m) < 20e-6)


def test_the_part_of_tau_that_is_independent_between_experiments():
    """A plateau of 2 N with 0.01 N of white noise and a load of 1.4 N with 0.02 N over 2000
    samples, 1 % calibration, a Hertz area (E 5 % uncertain): τ̄'s sd holds all of them; its
    independent part only the plateau's standard errors — of F, and of the load the Hertz area
    is computed at (A ∝ N^(2/3)) — which a ratio of two runs carries."""
    from pipeline.forcelog import ForceLog
    from pipeline.friction import average_friction
    from pipeline.mechanics.hertz import hertz_sphere

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 20.0, 4000)
    ft = 2.0 * np.minimum(t / 2.0, 1.0) + rng.normal(0, 0.01, t.size)
    fn = 1.4 + rng.normal(0, 0.02, t.size)
    log = ForceLog(Path("log.csv"), t, fn, ft, 1e-3 * t)
    res = average_friction(log, lens_radius_m=9.4e-3, youngs_modulus_Pa=2.4e6,
                           poisson_ratio=0.5, force_relative_sd=0.01)
    area = np.pi * hertz_sphere(1.4, 9.4e-3, 2.4e6, 0.5).radius_m ** 2
    assert res.tau_mean_Pa == pytest.approx(2.0 / area, rel=2e-3)
    n = np.sum((t >= res.window_s[0]) & (t <= res.window_s[1]))
    expected = res.tau_mean_Pa * np.hypot(0.01 / 2.0, (2 / 3) * 0.02 / 1.4) / np.sqrt(n)
    assert res.tau_mean_independent_sd_Pa == pytest.approx(expected, rel=0.3)
    assert res.tau_mean_sd_Pa == pytest.approx(res.tau_mean_Pa * np.hypot(0.01, 0.033),
                                               rel=0.02)


def test_the_surface_stretch_of_an_affine_field_is_its_determinant():
    """u = G X (a uniform in-plane deformation gradient I + G): J_s = det(I + G) everywhere,
    edges included."""
    from pipeline.friction import surface_stretch

    x = np.linspace(-1e-3, 1e-3, 21)
    X, Y = np.meshgrid(x, x)
    G = np.array([[0.12, -0.3], [0.05, -0.08]])
    js = surface_stretch(x, x, G[0, 0] * X + G[0, 1] * Y, G[1, 0] * X + G[1, 1] * Y)
    np.testing.assert_allclose(js, np.linalg.det(np.eye(2) + G), rtol=1e-12)


@pytest.mark.parametrize("name, slope_truth", [("smooth_uniform", 0.0),
                                               ("rough_gradient", None)])
def test_the_shear_stretch_law_round_trips_through_the_forward_model(name, slope_truth):
    """The shipped truths' fields with 1 µm noise, inverted (identity prior): the law
    τ = τ1 + β (J_s − 1) against the stretch of the *fitted* field matches the one the
    truth's own shear and stretch obey (within 4 sd: β = 0 for a uniform shear; for
    τ0 (1 + 0.25 x/a), whose stretch also runs along x, the same β as the truth's), and J_s
    spans the ±10–15 % a 0.4–0.6 MPa shear gives a 2.4 MPa rubber."""
    from pipeline.displacement import DisplacementField
    from pipeline.forcelog import read_force_log
    from pipeline.friction import shear_stretch_law, surface_stretch
    from pipeline.inversion import invert_scene
    from pipeline.io import load_npz
    from pipeline.scene import load_scene, scene_from_dict
    from tests.conftest import SAMPLES

    t = load_npz(SAMPLES / name / "truth.npz")
    rng = np.random.default_rng(0)
    noise = 1e-6
    shape = t["ux_m"].shape
    fld = DisplacementField(t["x_m"], t["y_m"], t["ux_m"] + rng.normal(0, noise, shape),
                            t["uy_m"] + rng.normal(0, noise, shape), np.full(shape, noise),
                            np.ones(shape, np.int64))
    d = load_scene(SAMPLES / f"{name}.toml").to_dict()
    d.pop("path")
    d["inversion"]["prior"] = "identity"  # the fast prior: the law is the point here
    st = invert_scene(scene_from_dict(d), fld, read_force_log(SAMPLES / name / "force_log.csv"))
    law = st.info["shear_stretch_law"]
    f = 2
    ny, nx = st.y_m.size, st.x_m.size

    def coarse(a):
        return a[:ny * f, :nx * f].reshape(ny, f, nx, f).mean(axis=(1, 3))

    js = coarse(surface_stretch(t["x_m"], t["y_m"], t["ux_m"], t["uy_m"]))
    truth = shear_stretch_law(st.x_m, st.y_m, coarse(t["shear_x_Pa"]), js,
                              float(t["contact_radius_m"]), shear_sd_Pa=np.ones_like(js))
    expected = truth.slope_Pa if slope_truth is None else slope_truth
    assert abs(law["slope_Pa"] - expected) < 4 * law["slope_sd_Pa"] + 1e-3 * abs(expected)
    # the gradient along sliding, τ0 (1 + g x/a), with its sd from the same posterior: the
    # truth's g (0 and 0.25) within 4 sd, the noise-only sd the smaller
    g = st.info["sliding_gradient"]
    g_truth = 0.0 if slope_truth is not None else 0.25
    assert abs(g["gradient"] - g_truth) < 4 * g["gradient_sd"] + 0.01
    assert 0 < g["gradient_noise_sd"] < g["gradient_sd"] < 0.05
    assert abs(law["tau1_Pa"] - truth.tau1_Pa) < 4 * law["tau1_sd_Pa"] + 1e-3 * truth.tau1_Pa
    assert 0.8 < law["stretch_min"] < 0.95 and 1.05 < law["stretch_max"] < 1.2
    # the stretch map written with the stress maps is the truth's over the law's region
    # (measured: rms error 0.005 and 0.007 against an rms J_s − 1 of 0.05 and 0.09,
    # correlation 0.995; the step in the truth's shear at r = a puts J_s − 1 up to 0.4–0.65
    # right at the edge, where the smooth fitted field cannot follow)
    X, Y = np.meshgrid(st.x_m, st.y_m)
    region = st.contact_mask & (np.hypot(X, Y) < 0.7 * float(t["contact_radius_m"]))
    err = (st.surface_stretch - js)[region]
    assert np.sqrt(np.mean(err**2)) < 0.2 * np.sqrt(np.mean((js[region] - 1) ** 2))
    assert np.corrcoef(st.surface_stretch[region], js[region])[0, 1] > 0.98


def test_tractions_per_current_area_carry_their_covariance_through_the_stretch():
    """τ / J_s is a linear map of the tractions per reference area, so its covariance is
    C with the rows divided by J_s: checked on a random C, and a dimensionless gradient's
    sd is unchanged by a uniform stretch (the traction rescales, g does not)."""
    from pipeline.friction import per_current_area, sliding_gradient

    rng = np.random.default_rng(0)
    x = (np.arange(-20, 20) + 0.5) * 50e-6
    X, Y = np.meshgrid(x, x)
    support = np.hypot(X, Y) < 0.9e-3
    n = int(support.sum())
    A = rng.normal(size=(n, n))
    C = 1e6 * (A @ A.T) / n

    def cov(L):
        return L @ C @ L.T

    J = np.where(support, rng.uniform(0.8, 1.2, X.shape), 1.0)
    L = rng.normal(size=(3, n))
    np.testing.assert_allclose(per_current_area(cov, J, support)(L),
                               cov(L / J[support][None, :]), rtol=1e-12)
    tau = np.where(support, -0.4e6 * (1 + 0.1 * X / 1e-3), 0.0)
    ref = sliding_gradient(x, x, tau, 1e-3, covariance=cov, support_mask=support)
    J = np.full(X.shape, 1.25)
    now = sliding_gradient(x, x, tau / J, 1e-3, covariance=per_current_area(cov, J, support),
                           support_mask=support)
    assert now.gradient == pytest.approx(ref.gradient, rel=1e-12)
    assert now.gradient_sd == pytest.approx(ref.gradient_sd, rel=1e-9)
