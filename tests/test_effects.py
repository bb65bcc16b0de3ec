"""The effect catalogue: where each effect acts, and that a stage implements every place."""

from __future__ import annotations

import pytest

from pipeline import synth
from pipeline.effects import CATALOGUE, SITES, Effect, NoParameters, acting_on

SYNTH_PLACES = ("timeline", "sites", "placement", "background", "optics", "dots", "moving",
                "noise", "force_log")


def test_every_image_and_measurement_effect_has_its_function_in_synth():
    """An effect the catalogue places in the synthetic images or force log has exactly one
    function there, and synth simulates nothing the catalogue does not place there."""
    placed = {n for n, e in CATALOGUE.items() if set(e.acts_on) & set(SYNTH_PLACES)}
    assert placed == set(synth.EFFECTS)
    assert {"dust", "shot_noise", "force_noise", "stage_jitter"} <= placed


def test_stages_follow_from_the_places():
    assert CATALOGUE["finite_thickness"].implemented_in == ("synth", "invert")
    assert CATALOGUE["viscoelastic"].implemented_in == ("contact",)
    assert CATALOGUE["blur"].implemented_in == ("synth",)
    assert CATALOGUE["large_strain"].implemented_in == ("synth", "invert")
    for e in CATALOGUE.values():
        assert set(e.acts_on) <= set(SITES)


def test_effects_act_in_catalogue_order_whatever_the_scene_order():
    """The background's effects compose in one order (the samples' bytes depend on it)."""
    names = ("dust", "read_noise", "contact_shading", "illumination", "shot_noise")
    assert acting_on("background", names) == ["illumination", "contact_shading", "dust"]
    assert acting_on("noise", names) == ["shot_noise", "read_noise"]
    assert acting_on("timeline", names) == []
    with pytest.raises(KeyError, match="not a place"):
        acting_on("lens", names)


def test_an_effect_at_an_unknown_place_is_refused():
    with pytest.raises(ValueError, match="unknown places"):
        Effect("glare", "imaging", "stray light", NoParameters, ("window",))
