"""Scene validation: every bad case gives one clear InputError naming file, line and key."""

from __future__ import annotations

import pytest

from pipeline.cli import main
from pipeline.errors import InputError
from pipeline.scene import load_scene, scene_from_dict
from tests.conftest import SAMPLES, scene_dict, write_toml


@pytest.mark.parametrize("name", ["smooth_uniform", "rough_gradient", "hard_low_snr"])
def test_samples_load(name):
    s = load_scene(SAMPLES / f"{name}.toml")
    assert s.name == name
    assert s.substrate.poisson_ratio == 0.5
    assert [e["name"] for e in s.resolved_effects()] == list(s.effects)


def test_defaults_and_units():
    s = scene_from_dict(scene_dict())
    assert s.info.preset == "standard"
    assert s.substrate.thickness_m == 15e-3
    assert s.substrate.shear_modulus_Pa == pytest.approx(2.4e6 / 3.0)
    assert s.camera.field_center_m == (0.0, 0.0)
    assert s.effects == ()


def _error(tmp_path, d) -> str:
    path = write_toml(tmp_path / "bad.toml", d)
    with pytest.raises(InputError) as info:
        load_scene(path)
    msg = str(info.value)
    assert str(path.name) in msg and "\n" not in msg
    return msg


def test_unknown_key_suggests_closest(tmp_path):
    msg = _error(tmp_path, scene_dict(lens={"raduis_m": 1e-3}))
    assert "unknown key" in msg and "'radius_m'" in msg and "[lens]" in msg
    assert "bad.toml:" in msg  # a line number follows the file name


def test_unknown_key_line_number(tmp_path):
    path = write_toml(tmp_path / "bad.toml", scene_dict(camera={"bitdepth": 8}))
    line = next(i for i, t in enumerate(path.read_text().splitlines(), 1) if "bitdepth" in t)
    with pytest.raises(InputError, match=rf"bad\.toml:{line}: \[camera\] bitdepth"):
        load_scene(path)


def test_missing_required_key(tmp_path):
    d = scene_dict()
    del d["lens"]["normal_force_N"]
    assert "missing required key 'normal_force_N'" in _error(tmp_path, d)


def test_missing_table(tmp_path):
    assert "missing required table [camera]" in _error(tmp_path, scene_dict(camera=None))


def test_unknown_table(tmp_path):
    d = scene_dict()
    d["lense"] = {"radius_m": 1.0}
    assert "unknown table [lense]" in _error(tmp_path, d) and "[lens]" in _error(tmp_path, d)


@pytest.mark.parametrize(
    ("section", "values", "expect"),
    [
        ("substrate", {"youngs_modulus_Pa": -1e6}, "must be > 0"),
        ("substrate", {"poisson_ratio": 0.51}, "must be in"),
        ("markers", {"pitch_m": 0.0}, "must be > 0"),
        ("markers", {"diameter_m": 500e-6}, "smaller than pitch_m"),
        ("camera", {"bit_depth": 7}, "from 8 to 16"),
        ("camera", {"width_px": 10.5}, "expected an integer"),
        ("lens", {"radius_m": "9.4 mm"}, "expected a number"),
        ("scene", {"seed": -1}, "must be >= 0"),
        ("scene", {"preset": "quick"}, "must be one of"),
        ("synth", {"shear_model": "amontons"}, "needs friction_coefficient"),
        ("synth", {"shear_model": "unifrom"}, "did you mean 'uniform'"),
        ("synth", {"lattice_origin_m": [0.0]}, "expected a list of 2 numbers"),
        ("sliding", {"velocity_m_s": -1e-3}, "towards +x"),
        ("markers", {"diameter_m": 20.0e-9, "pitch_m": 400e-6}, "check the units"),
    ],
)
def test_impossible_values(tmp_path, section, values, expect):
    assert expect in _error(tmp_path, scene_dict(**{section: values}))


def test_incompressible_allowed():
    assert scene_from_dict(scene_dict(substrate={"poisson_ratio": 0.5})).substrate.poisson_ratio \
        == 0.5


def test_unknown_effect_suggests(tmp_path):
    msg = _error(tmp_path, scene_dict(scene={"effects": ["shotnoise"]}))
    assert "unknown effect 'shotnoise'" in msg and "'shot_noise'" in msg


def test_effect_listed_twice(tmp_path):
    assert "listed twice" in _error(tmp_path, scene_dict(scene={"effects": ["blur", "blur"]}))


def test_unimplemented_effect_is_refused(tmp_path, monkeypatch):
    """An effect the catalogue knows but places nowhere (none today) is refused by name."""
    from pipeline import effects

    monkeypatch.setitem(effects.CATALOGUE, "future", effects.Effect(
        "future", "physical", "not built", effects.NoParameters, ()))
    msg = _error(tmp_path, scene_dict(scene={"effects": ["future"]}))
    assert "no stage of this version implements it" in msg


def test_effect_parameters_need_the_effect(tmp_path):
    d = scene_dict()
    d["effect"] = {"blur": {"sigma_px": 2.0}}
    assert "which [scene] effects does not name" in _error(tmp_path, d)


def test_effect_parameters_are_validated(tmp_path):
    d = scene_dict(scene={"effects": ["blur"]})
    d["effect"] = {"blur": {"sigma_px": -2.0}}
    assert "[effect.blur] sigma_px: must be > 0" in _error(tmp_path, d)
    d["effect"] = {"blur": {"sigma": 2.0}}
    assert "did you mean 'sigma_px'" in _error(tmp_path, d)


def test_effect_defaults_resolved():
    s = scene_from_dict(scene_dict(scene={"effects": ["read_noise"]}))
    assert s.resolved_effects() == [
        {"name": "read_noise", "kind": "imaging", "params": {"sd_DN": 2.0}}]


def test_inputs_relative_to_scene_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "stack.tif").write_bytes(b"")
    d = scene_dict(synth=None, inputs={"stack": "stack.tif"})
    s = load_scene(write_toml(tmp_path / "sub" / "exp.toml", d))
    assert s.input_path("stack") == (tmp_path / "sub" / "stack.tif").resolve()
    d = scene_dict(synth=None, inputs={"stack": "missing.tif"})
    assert "file not found" in _error(tmp_path, d)


def test_synth_or_inputs(tmp_path):
    assert "needs [synth]" in _error(tmp_path, scene_dict(synth=None))


def test_invalid_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[lens\nradius_m = 1", encoding="utf-8")
    with pytest.raises(InputError, match="invalid TOML"):
        load_scene(p)


def test_cli_bad_scene_exit_2_one_line(tmp_path, capsys):
    path = write_toml(tmp_path / "bad.toml", scene_dict(substrate={"poisson_ratio": 0.7}))
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "scene file not found" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
