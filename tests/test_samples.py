"""The committed sample stacks are exactly what their scenes regenerate (determinism)."""

from __future__ import annotations

import pytest

from pipeline.io import load_npz, sha256_file
from pipeline.scene import load_scene
from pipeline.synth import OUTPUT_FILES, synthesize
from tests.conftest import SAMPLES

NAMES = ["smooth_uniform", "rough_gradient", "hard_low_snr"]


@pytest.mark.parametrize("name", NAMES)
def test_committed_sample_regenerates_byte_identical(tmp_path, name):
    res = synthesize(load_scene(SAMPLES / f"{name}.toml"), tmp_path)
    for f in OUTPUT_FILES:
        assert res.files[f] == sha256_file(SAMPLES / name / f), (
            f"{name}/{f} differs from what its scene produces; regenerate with "
            f"friction-pipeline synth data_samples/{name}.toml --out data_samples/{name}")


def test_samples_fit_the_size_budget():
    total = sum(p.stat().st_size for n in NAMES for p in (SAMPLES / n).iterdir())
    assert total <= 25e6


@pytest.mark.parametrize("name", NAMES)
def test_sample_truth_is_physical(name):
    t = load_npz(SAMPLES / name / "truth.npz", required=("shear_x_Pa", "pressure_Pa", "ux_m"))
    cell = t["x_m"][1] - t["x_m"][0]
    assert t["pressure_Pa"].sum() * cell**2 == pytest.approx(1.4, rel=1e-3)
    assert t["shear_x_Pa"].max() <= 0 and t["ux_m"].min() < -3e-4
    assert float(t["friction_force_N"]) == pytest.approx(-t["shear_x_Pa"].sum() * cell**2,
                                                         rel=1e-3)
