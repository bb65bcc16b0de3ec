"""The contact stage and command: scene → contact.json / contact.npz, errors exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.io import load_npz
from pipeline.run import run_scene
from pipeline.scene import load_scene
from tests.conftest import SAMPLES, write_toml

SINUS = {
    "scene": {"name": "sinus", "seed": 0, "effects": ["viscoelastic"], "preset": "draft"},
    "sliding": {"velocity_m_s": 1.0},
    "substrate": {"youngs_modulus_Pa": 3e6, "poisson_ratio": 0.5},
    "material": {"equilibrium_shear_modulus_Pa": 1e6, "shear_moduli_Pa": [9e6],
                 "relaxation_times_s": [1e-3]},
    "surface": {"kind": "sinusoid", "amplitude_m": 2e-6, "wavelength_m": 1e-3,
                "dimension": 1},
    "contact": {"mean_pressure_Pa": 1e6, "window_m": 1e-3},  # above p* = π|E*|Δ/λ: full
}


def test_contact_stage_is_the_exact_sinusoid(tmp_path):
    rec = run_scene(load_scene(write_toml(tmp_path / "s.toml", SINUS)), tmp_path / "run")
    assert [s["stage"] for s in rec.stages] == ["contact"]
    out = json.loads((tmp_path / "run" / "contact" / "contact.json").read_text())
    k, v = 2 * np.pi / 1e-3, 1.0
    w = k * v
    G = 1e6 + 9e6 * 1j * w * 1e-3 / (1 + 1j * w * 1e-3)
    exact = 0.25 * (2e-6) ** 2 * k**2 * (4 * G).imag
    assert out["tau_v_Pa"] == pytest.approx(exact, rel=1e-6)
    assert out["contact_fraction"] == 1.0 and out["converged"]
    assert {"tau_v_Pa", "mean_pressure_Pa", "contact_fraction", "converged", "iterations",
            "wall_time_s", "error_estimate", "effects"} <= set(out)
    assert out["error_estimate"]["tau_v_relative"] < 1e-6
    npz = load_npz(tmp_path / "run" / "contact" / "contact.npz")
    assert npz["pressure_Pa"].shape == (128,) and np.all(npz["pressure_Pa"] > 0)


def test_without_viscoelastic_nothing_dissipates(tmp_path):
    d = json.loads(json.dumps(SINUS))
    d["scene"]["effects"] = []
    d.pop("material")
    run_scene(load_scene(write_toml(tmp_path / "e.toml", d)), tmp_path / "run")
    out = json.loads((tmp_path / "run" / "contact" / "contact.json").read_text())
    assert abs(out["tau_v_Pa"]) < 1e-9 and out["solver"] == "polonsky-keer"


def test_shipped_asperity_scene_and_command(tmp_path, capsys):
    assert main(["contact", str(SAMPLES / "contact_asperities.toml"), "--out",
                 str(tmp_path / "c")]) == 0
    out = json.loads((tmp_path / "c" / "contact.json").read_text())
    assert out["converged"] and out["tau_v_Pa"] > 0
    assert 0 < out["contact_fraction"] < 0.2  # on the caps only
    assert out["surface"]["count"] == 30
    err = capsys.readouterr().err
    assert "tau_v" in err and "grid cells" in err  # the resolution warning at draft


def test_contact_scene_errors(tmp_path, capsys):
    d = json.loads(json.dumps(SINUS))
    d["surface"] = {"kind": "asperities", "density_per_m2": 3e13, "cap_radius_m": 4e-8,
                    "height_m": 3e-8}
    d["contact"]["window_m"] = 1e-6
    assert main(["contact", str(write_toml(tmp_path / "a.toml", d)), "--out",
                 str(tmp_path / "o")]) == 2
    assert "asperity_interaction" in capsys.readouterr().err
    d = json.loads(json.dumps(SINUS))
    d["surface"] = {"kind": "sinusoid", "amplitude_m": 1e-6}
    assert main(["contact", str(write_toml(tmp_path / "b.toml", d)), "--out",
                 str(tmp_path / "o")]) == 2
    assert "needs wavelength_m" in capsys.readouterr().err
    assert not (tmp_path / "o" / "contact.json").exists()


CAPS = {
    "scene": {"name": "caps", "seed": 1, "effects": ["viscoelastic", "asperity_interaction"],
              "preset": "draft"},
    "sliding": {"velocity_m_s": 1e-3},
    "substrate": {"youngs_modulus_Pa": 2.4e6, "poisson_ratio": 0.5},
    "surface": {"kind": "asperities", "density_per_m2": 29.5e12, "cap_radius_m": 38.5e-9,
                "height_m": 30e-9, "height_sd_m": 5e-9},
    "contact": {"mean_pressure_Pa": 0.3e6, "window_m": 1e-6},
}


def _caps(tmp_path, **changes):
    d = json.loads(json.dumps(CAPS))
    for k, v in changes.items():
        d[k] = {**d.get(k, {}), **v}
    run_scene(load_scene(write_toml(tmp_path / "c.toml", d)), tmp_path / "run")
    return json.loads((tmp_path / "run" / "contact" / "contact.json").read_text())


def test_a_slow_only_rubber_drags_a_little_and_never_pushes(tmp_path):
    """Relaxation times of 100 and 1000 s: glassy at the caps' frequencies (ωτ ~ 1e7), so
    G'' ≈ ΣG_i/(ωτ_i) and τ_v is a small positive number.  The slope route's sampling error
    (−806 Pa here before it was centred and demoted to a check) must not be the result."""
    out = _caps(tmp_path, material={"equilibrium_shear_modulus_Pa": 0.8e6,
                                    "shear_moduli_Pa": [1e6, 2e6],
                                    "relaxation_times_s": [1e2, 1e3]})
    assert 0 < out["tau_v_Pa"] < 1.0  # measured 0.0113 Pa
    assert out["error_estimate"]["tau_v_Pa"] < 0.1 * out["tau_v_Pa"]
    assert out["converged"] and out["error_estimate"]["friction_routes_agree"]


def test_full_contact_at_a_gigapascal_keeps_the_routes_together(tmp_path):
    """Caps pressed into the base plane at 1 GPa: full contact.  The sampled slope's non-zero
    mean times p̄ once read 2.4 MPa; the dissipation (24 kPa) is the number, and the slope
    route agrees with it within both routes' grid changes."""
    out = _caps(tmp_path, scene={"effects": ["viscoelastic", "asperity_interaction",
                                             "base_plane_contact"]},
                contact={"mean_pressure_Pa": 1e9})
    fr = out["friction"]
    assert out["contact_fraction"] == 1.0
    assert fr["tau_v_Pa"] == pytest.approx(fr["tau_displacement_Pa"], rel=1e-9)
    assert 1e4 < out["tau_v_Pa"] < 1e5  # measured 24 kPa on 128² (32 kPa on 512²)
    assert out["error_estimate"]["friction_routes_agree"]


def test_routes_that_disagree_beyond_their_grid_changes_are_not_converged():
    from pipeline.contact.dissipation import Friction, check_routes

    coarse = Friction(100.0, 101.0, 101.0, 0.01)
    assert check_routes(Friction(104.0, 103.0, 103.0, 0.01), coarse, 1e6).agree
    wrong = check_routes(Friction(150.0, 103.0, 103.0, 0.3), Friction(149.0, 101.0, 101.0, 0.3),
                         1e6)
    assert not wrong.agree and wrong.gap_Pa == pytest.approx(47.0)
    assert wrong.allowed_Pa == pytest.approx(2 * (2.0 + 1.0) + 1e-3)


def test_every_surface_kind_builds_from_its_own_keys(tmp_path):
    """The scene's required keys and the stage's builder come from one table (KINDS): each
    kind loads with its keys, is refused without each one, and builds a surface whose
    dimension the memory estimate counts (a 1-D sphere is n points, not n²)."""
    from pipeline.contact import model
    from pipeline.contact.surfaces import KINDS

    np.save(tmp_path / "h.npy", np.zeros((16, 16)))
    values = {"radius_m": 5e-3, "amplitude_m": 1e-6, "wavelength_m": 1e-3,
              "density_per_m2": 3e13, "cap_radius_m": 4e-8, "height_m": 3e-8,
              "base_radius_m": 3.5e-8, "path": "h.npy"}
    for name, kind in KINDS.items():
        d = json.loads(json.dumps(SINUS))
        d["scene"]["effects"] = ["viscoelastic", "asperity_interaction"]
        d["surface"] = {"kind": name, **{k: values[k] for k in kind.keys},
                        **{group[0]: values[group[0]] for group in kind.one_of}}
        if name == "asperities":
            d["contact"]["window_m"] = 1e-6
        scene = load_scene(write_toml(tmp_path / f"{name}.toml", d))
        surf = model.scene_surface(scene, 16)
        assert surf.height_m.size == (16 if kind.profile(scene.surface) else 256), name
        for key in kind.keys + tuple(group[0] for group in kind.one_of):
            bad = json.loads(json.dumps(d))
            del bad["surface"][key]
            assert main(["contact", str(write_toml(tmp_path / "bad.toml", bad)), "--out",
                         str(tmp_path / "o")]) == 2
        for group in kind.one_of:  # both of an either-or pair is refused too
            bad = json.loads(json.dumps(d))
            bad["surface"].update({k: values[k] for k in group})
            assert main(["contact", str(write_toml(tmp_path / "bad.toml", bad)), "--out",
                         str(tmp_path / "o")]) == 2
    d = json.loads(json.dumps(SINUS))
    d["surface"] = {"kind": "sphere", "radius_m": 5e-3, "dimension": 1}
    profile = model.memory_estimate(load_scene(write_toml(tmp_path / "s1.toml", d))).bytes
    d["surface"]["dimension"] = 2
    disc = model.memory_estimate(load_scene(write_toml(tmp_path / "s2.toml", d))).bytes
    assert disc - profile == model.POINT_BYTES * (128**2 - 128)


def test_a_viscoelastic_model_that_is_another_rubber_is_said(tmp_path):
    """The contact model uses the Prony set; a scene E its relaxed modulus 2(1+ν)G∞ misses by
    more than 10 % is another rubber's (the shipped default PDMS: 1.8 MPa against 2.4 MPa)."""
    from pipeline.contact.model import material_mismatch
    from pipeline.materials import Prony

    m = Prony(1e6, (9e6,), (1e-3,))
    assert material_mismatch(m, 3e6) is None and material_mismatch(m, 3.2e6) is None
    msg = material_mismatch(m, 2.4e6)
    assert "+25 %" in msg and "youngs_modulus_Pa" in msg
    d = json.loads(json.dumps(SINUS))
    run_scene(load_scene(write_toml(tmp_path / "s.toml", d)), tmp_path / "a")
    out = json.loads((tmp_path / "a" / "contact" / "contact.json").read_text())
    assert not any("relaxed Young's modulus" in w for w in out["warnings"])
    d["substrate"]["youngs_modulus_Pa"] = 2.0e6
    run_scene(load_scene(write_toml(tmp_path / "t.toml", d)), tmp_path / "b")
    out = json.loads((tmp_path / "b" / "contact" / "contact.json").read_text())
    assert any("relaxed Young's modulus" in w for w in out["warnings"])
