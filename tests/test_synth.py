"""The synthetic forward model: analytic displacement checks, kinematics, determinism, effects."""

from __future__ import annotations

import re

import numpy as np
import pytest
import tifffile

from pipeline.io import load_npz
from pipeline.mechanics.hertz import hertz_sphere
from pipeline.scene import scene_from_dict
from pipeline.synth import (
    Lattice,
    cell_centres,
    surface_displacement,
    synthesize,
    traction_field,
)
from tests.conftest import scene_dict, write_toml


def _tr_scene(nu=0.5, model="uniform", **synth):
    return scene_from_dict(scene_dict(substrate={"poisson_ratio": nu},
                                      synth={"shear_model": model, **synth}))


@pytest.mark.parametrize("nu", [0.5, 0.3, 0.0])
def test_uniform_shear_on_disc_centre_displacement(nu, numerics):
    """u_x(0) = (1+ν)(2−ν)τa/E for uniform τ on a disc (docs/physics.md §2), within 1 %."""
    s = _tr_scene(nu, grid_m=10e-6)
    tr = traction_field(s, 10e-6)
    a, tau, E = tr.contact.radius_m, 0.4e6, s.substrate.youngs_modulus_Pa
    x = cell_centres(-20e-6, 20e-6, 10e-6)
    u = surface_displacement(tr, x, x, E, nu).from_shear
    u0 = u[0][1:3, 1:3].mean()  # the four cells around the origin
    expect = -(1 + nu) * (2 - nu) * tau * a / E  # traction opposes +x sliding
    assert u0 == pytest.approx(expect, rel=0.01)
    assert abs(u[1].sum()) < 1e-9 * abs(expect)  # u_y is odd in x and y: zero mean


def test_pressure_gives_no_lateral_displacement_when_incompressible(numerics):
    s = _tr_scene(0.5)
    tr = traction_field(s, 20e-6)
    x = cell_centres(-3e-3, 3e-3, 20e-6)
    u = surface_displacement(tr, x, x, s.substrate.youngs_modulus_Pa, 0.5).from_pressure
    assert np.abs(u[:2]).max() == 0.0
    # ... but it does when compressible, pointing towards the contact (inwards)
    s3 = _tr_scene(0.3)
    tr3 = traction_field(s3, 20e-6)
    u3 = surface_displacement(tr3, x, x, s3.substrate.youngs_modulus_Pa, 0.3).from_pressure
    j = np.argmin(np.abs(x - 2e-3))
    i = np.argmin(np.abs(x))
    assert u3[0][i, j] < 0 < u3[0][i, -j - 1]
    assert np.abs(u3[:2]).max() > 1e-6


def test_hertz_indentation_profile(numerics):
    """u_z inside a Hertz contact equals δ − r²/(2R) (the lens shape), within 1 % of δ."""
    s = _tr_scene(0.5)
    tr = traction_field(s, 10e-6)
    hz = tr.contact
    x = cell_centres(-0.8 * hz.radius_m, 0.8 * hz.radius_m, 10e-6)
    uz = surface_displacement(tr, x, x, s.substrate.youngs_modulus_Pa, 0.5).from_pressure[2]
    X, Y = np.meshgrid(x, x)
    expect = hz.indentation_m - (X**2 + Y**2) / (2 * s.lens.radius_m)
    inside = np.hypot(X, Y) < 0.95 * hz.radius_m
    assert np.abs(uz - expect)[inside].max() < 0.01 * hz.indentation_m


def test_tractions_balance_and_models():
    s = _tr_scene(0.5)
    tr = traction_field(s, 10e-6)
    a = tr.contact.radius_m
    assert tr.normal_force_N == pytest.approx(1.4, rel=2e-4)
    assert tr.friction_force_N == pytest.approx(0.4e6 * np.pi * a * a, rel=2e-4)
    assert tr.shear_x_Pa.max() <= 0.0  # the lens drags the rubber back
    am = traction_field(_tr_scene(0.5, "amontons", friction_coefficient=0.5), 10e-6)
    assert am.friction_force_N == pytest.approx(0.5 * 1.4, rel=2e-4)
    gr = traction_field(_tr_scene(0.5, "gradient", shear_gradient=0.4), 10e-6)
    assert gr.friction_force_N == pytest.approx(0.4e6 * np.pi * a * a, rel=2e-4)  # odd term
    front = (-gr.shear_x_Pa[:, gr.x_m > 0.5 * a]).max()
    back = (-gr.shear_x_Pa[:, gr.x_m < -0.5 * a]).max()
    assert front > back


def test_finite_thickness_bonded_layer_limit(numerics):
    """A thin bonded layer under uniform shear over a wide disc shears like simple shear:
    u_x(0) → τh/μ, far below the half-space value."""
    h = 0.1e-3
    s = _tr_scene(0.5)
    tr = traction_field(s, 20e-6)  # a = 1.46 mm ≈ 15 h
    x = cell_centres(-20e-6, 20e-6, 20e-6)
    E = s.substrate.youngs_modulus_Pa
    u = surface_displacement(tr, x, x, E, 0.5, thickness_m=h).from_shear[0].mean()
    assert u == pytest.approx(-0.4e6 * h / (E / 3), rel=0.03)


def test_lattice_sites_and_rotation():
    lat = Lattice(400e-6, 0.05, (10e-6, -20e-6))
    i, j = lat.sites_in(-2e-3, 2e-3, -1e-3, 1e-3)
    pos = lat.positions(i, j)
    assert len(i) > 40 and np.all(np.abs(pos[:, 0]) <= 2e-3) and np.all(np.abs(pos[:, 1]) <= 1e-3)
    d = lat.positions(np.array([1]), np.array([0])) - lat.positions(np.array([0]), np.array([0]))
    assert np.hypot(*d[0]) == pytest.approx(400e-6)
    assert np.arctan2(d[0, 1], d[0, 0]) == pytest.approx(0.05)


def _small(tmp_path, name="a", **changes):
    s = scene_from_dict(scene_dict(**changes))
    return s, synthesize(s, tmp_path / name)


def test_determinism_same_bytes(tmp_path):
    changes = {"scene": {"effects": ["shot_noise", "read_noise", "dust", "stage_jitter",
                                     "missing_markers", "force_noise"]}}
    _, r1 = _small(tmp_path, "a", **changes)
    _, r2 = _small(tmp_path, "b", **changes)
    for name in ("stack.tif", "reference.tif", "force_log.csv", "truth.npz", "synth.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    changes["scene"]["seed"] = 8
    _, r3 = _small(tmp_path, "c", **changes)
    assert r3.files["stack.tif"] != r1.files["stack.tif"]


def test_no_effects_no_random_draws(tmp_path):
    """An effect the scene does not name costs nothing: without effects the output does not
    depend on the seed (no noise, no jitter, no missing markers)."""
    _, r1 = _small(tmp_path, "a")
    _, r2 = _small(tmp_path, "b", scene={"seed": 99})
    assert r1.files["stack.tif"] == r2.files["stack.tif"]
    assert r1.files["force_log.csv"] == r2.files["force_log.csv"]
    assert r1.summary["effects"] == []


def test_marker_kinematics_and_truth(tmp_path):
    s, r = _small(tmp_path, synth={"n_frames": 4, "grid_m": 20e-6},
                  camera={"width_px": 200, "height_px": 160})
    t = load_npz(tmp_path / "a" / "truth.npz")
    lat = Lattice(float(t["lattice_pitch_m"]), float(t["lattice_rotation_rad"]),
                  tuple(t["lattice_origin_m"]))
    f = t["marker_frame"]
    ref = lat.positions(t["marker_i"], t["marker_j"]) + t["translation_m"][f]
    np.testing.assert_allclose(ref[:, 0], t["marker_ref_x_m"], atol=1e-12)
    # image position = reference + translation + displacement, in pixels about the centre
    ps = s.camera.pixel_size_m
    x_m = (t["marker_x_px"] - (200 - 1) / 2) * ps
    np.testing.assert_allclose(x_m, t["marker_ref_x_m"] + t["marker_ux_m"], atol=1e-12)
    # frame 0 has no shear yet (start-up transient), later frames do
    assert t["shear_factor"][0] == 0.0
    s0 = r.summary["transient_length_m"]  # default: 1.5 × the largest steady displacement
    assert s0 == pytest.approx(1.5 * np.hypot(t["ux_m"], t["uy_m"]).max(), rel=0.02)
    assert t["shear_factor"][-1] == pytest.approx(1 - (1 - 0.3e-3 / s0) ** 1.5)
    assert float(t["friction_force_N"]) == pytest.approx(0.4e6 * np.pi *
                                                         float(t["contact_radius_m"]) ** 2, 1e-3)
    hz = hertz_sphere(1.4, 9.4e-3, 2.4e6, 0.5)
    assert float(t["contact_radius_m"]) == pytest.approx(hz.radius_m)
    assert t["ux_m"].shape == (t["y_m"].size, t["x_m"].size)
    assert t["ux_m"].min() < -400e-6  # about one pitch at the contact centre
    stack = tifffile.imread(tmp_path / "a" / "stack.tif")
    assert stack.shape == (4, 160, 200) and stack.dtype == np.uint8


def test_force_log_transient_then_plateau(tmp_path):
    s, r = _small(tmp_path, synth={"n_frames": 20, "transient_length_m": 1.0e-3})
    import pandas as pd

    log = pd.read_csv(tmp_path / "a" / "force_log.csv")
    assert list(log.columns) == ["time_s", "normal_force_N", "tangential_force_N",
                                 "stage_position_m"]
    ft = log["tangential_force_N"].to_numpy()
    steady = r.summary["friction_force_N"]
    assert ft[0] == 0.0 and np.all(np.diff(ft) >= 0)
    stage = log["stage_position_m"].to_numpy()
    assert ft[stage < 1e-3][-1] < steady  # still building up before s* = 1 mm
    np.testing.assert_allclose(ft[stage >= 1e-3], steady, rtol=1e-9)  # then exactly steady
    np.testing.assert_allclose(log["stage_position_m"], 1e-3 * log["time_s"], rtol=1e-8)
    assert log["time_s"].iloc[-1] == pytest.approx(19 / 10.0)


def test_effects_change_only_what_they_name(tmp_path):
    _, base = _small(tmp_path, "base")
    _, jit = _small(tmp_path, "jit", scene={"effects": ["stage_jitter"]})
    tb = load_npz(tmp_path / "base" / "truth.npz")
    tj = load_npz(tmp_path / "jit" / "truth.npz")
    assert np.array_equal(tb["ux_m"], tj["ux_m"])  # the field is untouched
    dev = tj["translation_m"] - tb["translation_m"]
    assert 0.2e-6 < np.std(dev) < 3e-6  # default sd 1 µm
    assert base.files["force_log.csv"] == jit.files["force_log.csv"]  # the sensor reads nominal

    _, miss = _small(tmp_path, "miss", scene={"effects": ["missing_markers"]},
                     effect={"missing_markers": {"fraction": 0.3}},
                     camera={"width_px": 400, "height_px": 400})
    _, full = _small(tmp_path, "full", camera={"width_px": 400, "height_px": 400})
    n_miss = miss.summary["markers_per_frame_mean"]
    n_full = full.summary["markers_per_frame_mean"]
    assert 0.55 < n_miss / n_full < 0.85


def test_finite_thickness_effect_changes_field(tmp_path):
    _, hs = _small(tmp_path, "hs")
    _, ly = _small(tmp_path, "ly", scene={"effects": ["finite_thickness"]},
                   substrate={"thickness_m": 3e-3})
    th = load_npz(tmp_path / "hs" / "truth.npz")
    tl = load_npz(tmp_path / "ly" / "truth.npz")
    # a 3 mm layer is stiffer than the half-space: smaller displacement everywhere
    assert np.abs(tl["ux_m"]).max() < np.abs(th["ux_m"]).max()
    assert "finite_thickness" in ly.summary["effects"][0]["name"]


def test_transient_faster_than_the_stage_is_refused(tmp_path):
    from pipeline.errors import InputError

    with pytest.raises(InputError, match="faster than the stage"):
        _small(tmp_path, synth={"transient_length_m": 700e-6})  # 1.5 u_max ≈ 820 µm
    assert not (tmp_path / "a" / "stack.tif").exists()


def _large_strain_scene(**effect):
    """The tiny scene on an 8 × 8 × 2 mm block with ``large_strain`` on a coarse mesh (not
    refined about the edge: what is checked holds on any mesh)."""
    d = scene_dict(scene={"effects": ["large_strain"]},
                   substrate={"length_m": 8e-3, "width_m": 8e-3, "thickness_m": 2e-3})
    d["effect"] = {"large_strain": {"fine_cell_m": 0.8e-3, "fine_extent_m": 1.6e-3,
                                    "growth": 2.0, "synth_refinement": 1.0,
                                    "edge_halvings": 0, **effect}}
    return scene_from_dict(d)


def test_large_strain_adds_a_small_mirror_symmetric_correction_and_records_its_mesh(tmp_path):
    """At the seed's loads (τ = 0.4 MPa ≈ μ/2, p₀ = 0.32 MPa) finite strain changes the surface
    displacement by a few per cent of it — not zero, not the size of the field; the loads are
    even in y, so the correction's u_y is odd and u_x, u_z even (the half block's mirror),
    and the scene without the effect computes none of it."""
    from pipeline.synth import simulate_field

    scene = _large_strain_scene()
    _, field, _, _ = simulate_field(scene)
    d = field.from_large_strain
    lateral = np.hypot(*field.total()[:2])
    assert 0.005 < np.hypot(d[0], d[1]).max() / lateral.max() < 0.1
    # the grid is symmetric about y = 0 (cell centres of the apex-aligned lattice)
    np.testing.assert_allclose(field.y_m, -field.y_m[::-1], atol=1e-12)
    scale = np.abs(d).max()
    np.testing.assert_allclose(d[1], -d[1][::-1], atol=1e-3 * scale)
    np.testing.assert_allclose(d[0], d[0][::-1], atol=1e-3 * scale)
    rec = field.large_strain
    assert rec["fine_cell_m"] == 0.8e-3 and rec["dofs"] > 1000 and rec["min_J"] > 0.5
    assert rec["edge_halvings"] == 0
    assert rec["relative_residual"] < 1e-8
    # no large_strain: nothing computed, nothing recorded
    plain = scene_from_dict(scene_dict(substrate={"length_m": 8e-3, "width_m": 8e-3,
                                                  "thickness_m": 2e-3}))
    _, lin, _, _ = simulate_field(plain)
    assert lin.from_large_strain is None and lin.large_strain is None
    np.testing.assert_allclose(field.total() - d, lin.total(), rtol=0,
                               atol=1e-12)


def test_finite_block_adds_the_free_sides_to_the_layer_and_records_its_meshes():
    """On a 6 × 6 × 2 mm block the free sides make the rubber more compliant than the bonded
    layer: the shear's part pulls the surface further along the shear (a few per cent of
    the field, most of it a rigid shift), the pressure's part is smaller, both keep the
    mirror y → −y; the correction is the whole difference from the layer alone (nothing
    else changes), and a scene without the effect computes none of it."""
    from pipeline.synth import simulate_field

    sub = {"length_m": 6e-3, "width_m": 6e-3, "thickness_m": 2e-3}
    d = scene_dict(scene={"effects": ["finite_thickness", "finite_block"]}, substrate=sub)
    d["effect"] = {"finite_block": {"fine_cell_m": 0.8e-3, "fine_extent_m": 1.6e-3,
                                    "growth": 2.0, "synth_refinement": 1.0}}
    _, field, _, _ = simulate_field(scene_from_dict(d))
    _, layer, _, _ = simulate_field(scene_from_dict(
        scene_dict(scene={"effects": ["finite_thickness"]}, substrate=sub)))
    assert layer.finite_block is None
    shear = field.from_shear - layer.from_shear
    pres = field.from_pressure - layer.from_pressure
    lateral = np.hypot(*layer.total()[:2]).max()
    assert 0.01 < np.hypot(*shear[:2]).max() / lateral < 0.5
    assert np.hypot(*pres[:2]).max() < 0.5 * np.hypot(*shear[:2]).max()
    iy, ix = field.y_m.size // 2, field.x_m.size // 2
    # the rubber is sheared along −x (it slides towards +x under the lens): further along −x
    assert layer.from_shear[0][iy, ix] < 0 and shear[0][iy, ix] < 0
    varying = shear[0] - shear[0].mean()
    assert np.abs(varying).max() < 0.5 * np.abs(shear[0]).max()
    scale = np.abs(shear).max()
    np.testing.assert_allclose(shear[1], -shear[1][::-1], atol=1e-3 * scale)
    np.testing.assert_allclose(shear[0], shear[0][::-1], atol=1e-3 * scale)
    rec = field.finite_block
    assert rec["fine_cell_m"] == 0.8e-3 and rec["dofs_reference"] > rec["dofs_block"] > 500
    assert rec["max_abs_delta_from_shear_m"] == pytest.approx(np.abs(shear[:2]).max(),
                                                              rel=1e-6)


def test_finite_block_scenes_out_of_its_reach_are_refused_before_anything_runs(monkeypatch):
    """Without the layer it corrects; a block thicker than it is wide (a column: the default
    15 mm on a 6 mm block bends by 11 mm under the friction force); a block smaller than the
    camera's field; a fine cell in mm read as m — each refused on loading the scene, the key
    named.  Should the corrections still outgrow the synthesis's margin, that is the scene's
    error, not an internal one."""
    from pipeline import synth
    from pipeline.errors import InputError

    fb = {"effects": ["finite_thickness", "finite_block"]}
    with pytest.raises(InputError, match="name 'finite_thickness' as well"):
        scene_from_dict(scene_dict(scene={"effects": ["finite_block"]}))
    with pytest.raises(InputError, match="thickness_m.*column"):
        scene_from_dict(scene_dict(scene=fb, substrate={"length_m": 6e-3, "width_m": 6e-3}))
    with pytest.raises(InputError, match="length_m.*must hold the field"):
        scene_from_dict(scene_dict(scene=fb, substrate={"length_m": 0.5e-3, "width_m": 6e-3,
                                                        "thickness_m": 0.3e-3}))
    d = scene_dict(scene=fb, substrate={"length_m": 6e-3, "width_m": 6e-3, "thickness_m": 2e-3})
    d["effect"] = {"finite_block": {"fine_cell_m": 0.5}}
    with pytest.raises(InputError, match="fine_cell_m = 0.5 m does not resolve the contact"):
        scene_from_dict(d)
    d["effect"] = {"finite_block": {"fine_cell_m": 0.8e-3, "growth": 2.0}}
    scene = scene_from_dict(d)

    def huge(scene, contact, x_m, y_m, **_):
        big = np.full((3, y_m.size, x_m.size), 5e-3)
        return big, 0 * big, {}, None

    monkeypatch.setattr(synth, "finite_block_correction", huge)
    with pytest.raises(InputError, match="finite_block move the surface.*too slender"):
        synth.simulate_field(scene)


def test_a_squeezed_synthesis_block_is_a_warning_in_synth_json(tmp_path, monkeypatch):
    """A synthesis whose incompressible block reached a J below the trusted floor says so in
    synth.json's warnings (the report and the run print them); above it, nothing."""
    import json

    from pipeline.mechanics import hyperelastic
    from pipeline.synth import synthesize

    scene = _large_strain_scene()
    synthesize(scene, tmp_path / "a")
    rec = json.loads((tmp_path / "a" / "synth.json").read_text())
    assert "warnings" not in rec and 0.5 < rec["large_strain"]["min_J"] < 0.999
    monkeypatch.setattr(hyperelastic, "MIN_J_TRUSTED", 0.999)
    synthesize(scene, tmp_path / "b")
    w = json.loads((tmp_path / "b" / "synth.json").read_text())["warnings"]
    assert len(w) == 1 and "volume ratio J fell to" in w[0] and "in the synthesis" in w[0]


def test_large_strain_that_cannot_converge_is_a_scene_error_naming_the_load(monkeypatch):
    """A Newton solve that cannot reach the full load stops the synthesis with the scene, the
    fraction reached and the loads (exit 2), before anything is written."""
    from pipeline.errors import InputError
    from pipeline.mechanics import hyperelastic
    from pipeline.synth import simulate_field

    def fail(self, *args, **kwargs):
        raise hyperelastic.ConvergenceError("the large-strain solve did not converge beyond "
                                            "37.5 % of the load", 0.375)

    monkeypatch.setattr(hyperelastic.LargeStrainBlock, "correction", fail)
    with pytest.raises(InputError, match=r"large_strain: .*37\.5 % .*normal_force_N = 1\.4"):
        simulate_field(_large_strain_scene())


def test_large_strain_on_a_field_larger_than_the_block_is_refused():
    from pipeline.errors import InputError
    from pipeline.synth import simulate_field

    d = scene_dict(scene={"effects": ["large_strain"]},
                   substrate={"length_m": 1.0e-3, "width_m": 8e-3, "thickness_m": 2e-3})
    with pytest.raises(InputError, match="reaches past the block"):
        simulate_field(scene_from_dict(d))


def test_a_large_strain_mesh_that_does_not_resolve_the_contact_is_refused(tmp_path, capsys):
    """fine_cell_m in mm read as m (1.0), or coarser than a/1.5, and a fine region smaller than
    the contact: exit code 2 naming the scene and the key, before anything is computed."""
    from pipeline.cli import main
    from pipeline.effects import LargeStrain
    from pipeline.errors import InputError

    a = 1.455e-3  # the tiny scene's Hertz radius
    assert LargeStrain(fine_cell_m=0.95e-3).mesh(a, "invert")["fine_cell_m"] == 0.95e-3
    with pytest.raises(InputError, match="does not resolve the contact"):
        LargeStrain(fine_cell_m=1.0e-3).mesh(a, "invert")  # just past a/1.5
    # the defaults: a/2 (a/3 for the synthesis) over 2a, halved twice about the edge r = a
    assert LargeStrain().mesh(a, "synth") == pytest.approx(
        {"fine_cell_m": a / 3, "fine_extent_m": 2 * a, "growth": 2.0, "edge_radius_m": a,
         "edge_halvings": 2})
    with pytest.raises(InputError, match=r"fine_cell_m = 0\.98 m.* a/1\.5 = 0\.00097"):
        LargeStrain(fine_cell_m=0.98).mesh(a, "invert")
    for effect, said in (({"fine_cell_m": 1.0}, "fine_cell_m = 1 m does not resolve"),
                         ({"fine_extent_m": 1.0e-3}, "must cover the contact")):
        d = scene_dict(scene={"effects": ["large_strain"]},
                       substrate={"length_m": 8e-3, "width_m": 8e-3, "thickness_m": 2e-3})
        d["effect"] = {"large_strain": effect}
        f = write_toml(tmp_path / "ls.toml", d)
        assert main(["run", str(f), "--out", str(tmp_path / "run"), "-q"]) == 2
        err = capsys.readouterr().err
        assert f"{f}: [effect.large_strain]" in err and said in err, err
        assert not (tmp_path / "run" / "run.json").exists()
        assert not list((tmp_path / "run").glob("*/*.npz"))


def _lens_frame_scene(effects):
    return scene_from_dict({
        "scene": {"name": "lens_frame", "seed": 1, "effects": effects},
        "lens": {"radius_m": 9.4e-3, "normal_force_N": 1.4}, "sliding": {"velocity_m_s": 1e-3},
        "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5},
        "markers": {"pitch_m": 400e-6, "diameter_m": 20e-6},
        "camera": {"pixel_size_m": 10e-6, "width_px": 512, "height_px": 384,
                   "frame_rate_Hz": 10.0, "bit_depth": 8},
        "synth": {"n_frames": 40, "shear_model": "uniform", "shear_stress_Pa": 0.4e6,
                  "grid_m": 40e-6, "truth_grid_m": 40e-6}})


def test_loads_where_the_rubber_is_keep_the_forces_and_move_the_contact_downstream():
    """``lens_frame_loads``: the material points carry t(X + u) J_s, a change of variables
    of the lens-frame loads, so the net normal and friction forces are the lens frame's
    (within 5e-4); per reference area the uniform shear grows along sliding with the
    stretch (g 0.1–0.2); the contact sits 0.3–0.7 mm downstream in material coordinates (the
    rubber under the lens has moved ~0.5 mm against the sliding), stretched behind and
    compressed ahead; the fixed point is self-consistent (the field is K of the tractions
    it placed, to its tolerance); one held to fewer steps than it needs is a scene error."""
    from pipeline.errors import InputError
    from pipeline.synth import (
        Deformation,
        simulate_field,
        surface_displacement,
        traction_field,
    )

    plain = simulate_field(_lens_frame_scene([]))
    tr, field, cam, _ = simulate_field(_lens_frame_scene(["lens_frame_loads"]))
    # (measured: 1.2e-4 at these 40 µm cells, 1e-6 at 20 µm: the stretch's differences)
    assert tr.friction_force_N == pytest.approx(plain[0].friction_force_N, rel=5e-4)
    assert tr.normal_force_N == pytest.approx(plain[0].normal_force_N, rel=5e-4)
    rec = field.lens_frame_loads
    cx = rec["contact_centre_in_material_coordinates_m"][0]
    assert 300e-6 < cx < 700e-6
    # per reference area the uniform lens-frame shear follows the stretch: it grows along
    # sliding by ~15 % of itself over a contact radius
    X, Y = np.meshgrid(tr.x_m, tr.y_m)
    core = np.hypot(X - cx, Y) < 0.8 * tr.contact.radius_m
    c = np.polyfit((X[core] - cx) / tr.contact.radius_m, -tr.shear_x_Pa[core], 1)
    assert 0.1 < c[0] / c[1] < 0.2
    lo, hi = rec["stretch_range_r<0.8a"]
    assert lo < 0.92 and hi > 1.08
    assert rec["rms_changes_m"][-1] < 1e-8 and rec["steps"] >= 3
    scene = _lens_frame_scene(["lens_frame_loads"])
    again = surface_displacement(
        traction_field(scene, 40e-6,
                       deformation=Deformation.of(field.x_m, field.y_m, field.total()[:2])),
        field.x_m, field.y_m, 2.4e6, 0.5)
    rms = float(np.sqrt(np.mean((again.total()[:2] - field.total()[:2]) ** 2)))
    assert rms < 3e-8  # a few tolerances (the last half step)
    d = scene.to_dict()
    d.pop("path")
    d["effect"] = {"lens_frame_loads": {"max_steps": 2}}
    short = scene_from_dict(d)
    with pytest.raises(InputError, match=r"lens_frame_loads\]: the loads where the rubber "
                                         r"is did not settle in 2 steps"):
        simulate_field(short)


def test_a_lens_pressing_along_its_normal_pushes_the_rubber_outward():
    """``lens_normal_pressure``: the frictionless lens's pressure acts along its normal,
    whose lateral part on a sphere is ξ/R, so the rubber carries p ξ/R radially outward:
    at most p0 a/(2R) (Hertz, at r = a/√2; 24.4 kPa at the seed's contact), zero net force,
    and neither the friction nor the normal load nor the truth's shear maps change.  Its
    field is the pressure's (steady through the start-up), odd in x along the sliding axis
    and outward (measured max 7.8 µm)."""
    from pipeline.synth import simulate_field

    plain = simulate_field(_lens_frame_scene([]))
    tr, field, _, _ = simulate_field(_lens_frame_scene(["lens_normal_pressure"]))
    hz, R = tr.contact, 9.4e-3
    assert tr.friction_force_N == plain[0].friction_force_N
    assert tr.normal_force_N == plain[0].normal_force_N
    np.testing.assert_array_equal(tr.shear_x_Pa, plain[0].shear_x_Pa)
    q = tr.pressure_lateral_Pa
    assert np.max(np.hypot(*q)) == pytest.approx(hz.peak_pressure_Pa * hz.radius_m / (2 * R),
                                                 rel=0.03)
    assert abs(q[0].sum()) < 1e-6 * np.abs(q[0]).sum()
    assert abs(q[1].sum()) < 1e-6 * np.abs(q[1]).sum()
    np.testing.assert_array_equal(field.from_shear, plain[1].from_shear)
    du = field.total()[:2] - plain[1].total()[:2]
    assert 5e-6 < np.max(np.hypot(*du)) < 10e-6
    iy = int(np.argmin(np.abs(field.y_m)))
    ix = [int(np.argmin(np.abs(field.x_m - s * 0.5 * hz.radius_m))) for s in (1, -1)]
    assert du[0][iy, ix[0]] > 2e-6 and du[0][iy, ix[1]] < -2e-6  # outward both ways
    assert du[0][iy, ix[0]] == pytest.approx(-du[0][iy, ix[1]], rel=0.02)


def _lens_frame_block_scene(effects):
    """:func:`_lens_frame_scene` on an 8 × 8 × 2 mm block with ``large_strain`` on a coarse
    mesh, its fine region wide enough for the material contact (0.47 mm downstream)."""
    d = _lens_frame_scene(effects).to_dict()
    d.pop("path")
    d["substrate"].update({"length_m": 8e-3, "width_m": 8e-3, "thickness_m": 2e-3})
    d["effect"] = {"large_strain": {"fine_cell_m": 0.8e-3, "fine_extent_m": 2.4e-3,
                                    "growth": 2.0, "synth_refinement": 1.0,
                                    "edge_halvings": 1}}
    return scene_from_dict(d)


def test_the_block_s_loads_are_the_synthesis_s_cells_where_the_rubber_is():
    """The finite-element meshes integrate the loads as functions of the reference position
    (:func:`~pipeline.synth.analytic_loads`); averaged over a truth cell they are the cell's
    tractions — the friction, the pressure and its lateral part p ξ/R, each at ξ = X + u
    times J_s — so the block's correction and the linear field feel one load (the same
    sub-samples both ways: a check of the formulas, to 1e-3 of the peak)."""
    from pipeline.synth import Deformation, analytic_loads, simulate_field, traction_field

    scene = _lens_frame_scene(["lens_frame_loads", "lens_normal_pressure"])
    _, field, _, _ = simulate_field(scene)
    dfm = Deformation.of(field.x_m, field.y_m, field.total()[:2])
    cell, n = 40e-6, 8
    tr = traction_field(scene, cell, subsamples=n, deformation=dfm)
    shear_x, pressure, lateral = analytic_loads(scene, tr.contact, dfm)
    off = ((np.arange(n) + 0.5) / n - 0.5) * cell
    xs, ys = (np.add.outer(v, off).ravel() for v in (tr.x_m, tr.y_m))
    X, Y = np.meshgrid(xs, ys)

    def cells(f):
        return f(X, Y).reshape(tr.y_m.size, n, tr.x_m.size, n).mean(axis=(1, 3))

    peak = tr.pressure_Pa.max()
    for got, want in ((cells(shear_x), tr.shear_x_Pa), (cells(pressure), tr.pressure_Pa),
                      (cells(lateral[0]), tr.pressure_lateral_Pa[0]),
                      (cells(lateral[1]), tr.pressure_lateral_Pa[1])):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-3 * peak)
    # where the rubber is, not at X: the same loads at X differ by the contact's shift
    at_x = analytic_loads(scene, tr.contact)[1]
    assert np.abs(cells(at_x) - tr.pressure_Pa).max() > 0.3 * peak


def test_loads_where_the_rubber_is_follow_the_block_s_finite_strain():
    """``lens_frame_loads`` with ``large_strain``: the neo-Hookean correction Δ moves the
    rubber too, so the loads are placed by the whole field, u = K t(X + u) J_s + Δ.  The
    alternation of Δ and the linear fixed point settles (Δ changes by 4 µm, then 0.08 µm,
    ...), the block is centred where the linear fixed point put the rubber under the
    contact's edge (0.34 mm downstream, as the inversion centres its maps), and the
    placement is the whole field's: the lens's pressure, carried to where each material
    cell now is (X + u), is centred on the lens (measured 0.3 µm off), where the placement
    by the linear part alone leaves it off by Δ's share, 7.3 µm; and Δ is the block's
    response to the loads so placed."""
    from pipeline.synth import Deformation, large_strain_correction, simulate_field

    scene = _lens_frame_block_scene(["lens_frame_loads", "large_strain"])
    tr, field, _, _ = simulate_field(scene)
    rec, ls = field.lens_frame_loads, field.large_strain
    changes = rec["block_correction_rms_changes_m"]
    # the alternation contracts fast: Δ's placement by Δ itself is a small correction
    assert len(changes) == rec["block_correction_rounds"] >= 2
    assert changes[1] < 0.1 * changes[0] and changes[0] > 1e-6
    centre = rec["edge_centre_in_material_coordinates_m"][0]
    # (the mesh is built in the first round: its Δ moves the edge by ~1 µm)
    assert 250e-6 < centre < 500e-6 and ls["block_centre_x_m"] == pytest.approx(centre,
                                                                                 abs=10e-6)
    assert 0.005 < ls["max_delta_over_max_lateral"] < 0.1
    X, _ = np.meshgrid(tr.x_m, tr.y_m)
    ux = Deformation.of(field.x_m, field.y_m, field.total()[:2]).on_grid(tr.x_m, tr.y_m)[0]
    dx = Deformation.of(field.x_m, field.y_m, field.from_large_strain[:2]).on_grid(
        tr.x_m, tr.y_m)[0]
    p = tr.pressure_Pa / tr.pressure_Pa.sum()
    assert abs(np.sum(p * (X + ux))) < 1.5e-6 < 3e-6 < abs(np.sum(p * dx))
    # and Δ is the block's response to the loads the whole field places (a fixed point to
    # its tolerance): placed by the linear part alone, Δ differs by 7.5e-8 m rms
    again, _, _ = large_strain_correction(
        scene, tr.contact, field.x_m, field.y_m,
        deformation=Deformation.of(field.x_m, field.y_m, field.total()[:2]),
        centre_x_m=ls["block_centre_x_m"])
    assert np.sqrt(np.mean((again[:2] - field.from_large_strain[:2]) ** 2)) < 2e-8


def test_the_free_sides_take_the_loads_where_the_rubber_is(monkeypatch):
    """``finite_block`` with both lens effects: the free sides' correction is given the
    loads the whole field places — its pressure part the lens's pressure and its lateral
    part at X + u times J_s, its shear part the friction there — as the linear part's cells
    carry them, on a block centred on the material contact (the finite elements stood in
    for by a recorder: the placement is what is checked; the correction's physics is
    ``test_finite_block_adds_the_free_sides…``)."""
    from pipeline.mechanics import finite_block
    from pipeline.synth import Deformation, analytic_loads, simulate_field

    seen = []

    class Recorder:
        def __init__(self, *args, **kwargs):
            pass

        def correction_on_grid(self, x_m, y_m, **loads):
            seen.append({**loads, "x_m": x_m})
            return np.zeros((3, y_m.size, x_m.size)), type("R", (), {"solve_s": 0.0})()

        def to_dict(self):
            return {}

    monkeypatch.setattr(finite_block, "FiniteBlockCorrection", Recorder)
    d = _lens_frame_scene(["finite_thickness", "finite_block", "lens_frame_loads",
                           "lens_normal_pressure"]).to_dict()
    d.pop("path")
    d["substrate"].update({"length_m": 8e-3, "width_m": 8e-3, "thickness_m": 2e-3})
    d["camera"].update({"width_px": 256, "height_px": 192})
    d["synth"].update({"grid_m": 70e-6, "truth_grid_m": 70e-6})  # the layer's kernel is slow
    d["effect"] = {"finite_block": {"fine_cell_m": 0.8e-3, "growth": 2.0},
                   "lens_frame_loads": {"tolerance_m": 1e-7}}
    scene = scene_from_dict(d)
    tr, field, _, _ = simulate_field(scene)
    assert len(seen) == 2  # the pressure's part and the shear's, one round (C = 0 settles)
    dfm = Deformation.of(field.x_m, field.y_m, field.total()[:2])
    friction, pressure, lateral = analytic_loads(scene, tr.contact, dfm)
    # inside the contact (within 1 mm of the material contact's centre, 0.35 mm downstream):
    # at its edge J_s is log-singular, and the field the loads were placed by is the last
    # round's, within the fixed point's tolerance of this one
    rng = np.random.default_rng(0)
    r, th = 1e-3 * np.sqrt(rng.uniform(0, 1, 400)), rng.uniform(0, 2 * np.pi, 400)
    X, Y = 0.35e-3 + r * np.cos(th), r * np.sin(th)
    # the block is centred on the material contact (its grid, and its loads' coordinates)
    c = field.x_m[0] - seen[0]["x_m"][0]
    assert c == pytest.approx(field.finite_block["block_centre_x_m"], abs=1e-12)
    assert 150e-6 < c < 400e-6  # 0.24 mm on this layer
    for got, want in ((seen[0]["pressure"], pressure), (seen[0]["shear_x"], lateral[0]),
                      (seen[0]["shear_y"], lateral[1]), (seen[1]["shear_x"], friction)):
        np.testing.assert_allclose(got(X - c, Y), want(X, Y), rtol=0, atol=300.0)  # 1e-3 p0
    at_x = analytic_loads(scene, tr.contact)[1]
    assert np.abs(seen[0]["pressure"](X - c, Y) - at_x(X, Y)).max() > 1e4


def test_a_fine_region_that_misses_the_material_contact_is_a_scene_error():
    """With the loads where the rubber is, the material contact lies downstream of the
    lens, an egg about its centre: a fine region about that centre that does not reach its
    far edge (1.5 mm against 1.52 mm) stops the synthesis with the key and the size it
    needs, before the block is meshed."""
    from pipeline.errors import InputError
    from pipeline.synth import simulate_field

    d = _lens_frame_block_scene(["lens_frame_loads", "large_strain"]).to_dict()
    d.pop("path")
    d["effect"]["large_strain"]["fine_extent_m"] = 1.5e-3  # a = 1.456 mm
    short = scene_from_dict(d)
    with pytest.raises(InputError, match=r"\[effect.large_strain\] fine_extent_m = 0.0015 m "
                                         r"does not cover the material contact") as e:
        simulate_field(short)
    need = float(re.search(r"at least ([0-9.e-]+) m", str(e.value)).group(1))
    assert 1.50e-3 < need < 1.56e-3  # the egg's far side, not a
