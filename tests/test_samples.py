"""The committed sample stacks are what their scenes regenerate (determinism, by content).

Images and the force log are integers and fixed-format text: they must match byte for byte.
The truth arrays and the numbers in ``synth.json`` are floats whose last bits depend on the
CPU's BLAS kernels, so they are compared with a relative tolerance of 1e-12 of each array's
scale: far below any physical change (a change of the model moves them by 1e-6 or more), far
above the 1e-17 m a different CPU gives on 5e-4 m.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.io import load_npz, sha256_file
from pipeline.scene import load_scene
from pipeline.synth import OUTPUT_FILES, synthesize
from tests.conftest import SAMPLES

NAMES = ["smooth_uniform", "rough_gradient", "hard_low_snr"]
RTOL = 1e-12
# files whose bytes carry floats computed through BLAS; compared by content
FLOAT_FILES = ("truth.npz", "synth.json")


def assert_same_arrays(new: dict, old: dict, where: str) -> None:
    """Same keys, same dtypes and shapes; integers and strings equal, floats within RTOL."""
    assert sorted(new) == sorted(old), f"{where}: keys differ"
    for k in old:
        a, b = np.asarray(new[k]), np.asarray(old[k])
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}:{k} dtype/shape differ"
        if np.issubdtype(b.dtype, np.floating):
            scale = float(np.max(np.abs(b))) if b.size else 0.0
            np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * scale,
                                       err_msg=f"{where}:{k}")
        else:
            np.testing.assert_array_equal(a, b, err_msg=f"{where}:{k}")


def assert_same_json(new, old, where: str) -> None:
    """Equal JSON trees, numbers within RTOL (the hash of truth.npz is skipped: by content)."""
    if isinstance(old, dict):
        assert isinstance(new, dict) and sorted(new) == sorted(old), f"{where}: keys differ"
        for k in old:
            if where.endswith("files") and k in FLOAT_FILES:
                continue
            assert_same_json(new[k], old[k], f"{where}.{k}")
    elif isinstance(old, list):
        assert isinstance(new, list) and len(new) == len(old), f"{where}: lengths differ"
        for i, (a, b) in enumerate(zip(new, old, strict=True)):
            assert_same_json(a, b, f"{where}[{i}]")
    elif isinstance(old, float) and not isinstance(old, bool):
        assert new == pytest.approx(old, rel=RTOL, abs=0.0), where
    else:
        assert new == old, where


def assert_same_output(new: Path, old: Path) -> None:
    """One synthesis output against its committed copy, by content."""
    if new.name == "truth.npz":
        assert_same_arrays(load_npz(new), load_npz(old), str(old))
    elif new.name == "synth.json":
        assert_same_json(json.loads(new.read_text(encoding="utf-8")),
                         json.loads(old.read_text(encoding="utf-8")), str(old))
    else:
        assert sha256_file(new) == sha256_file(old), f"{old}: bytes differ"


@pytest.mark.parametrize("name", NAMES)
def test_committed_sample_regenerates(tmp_path, name):
    synthesize(load_scene(SAMPLES / f"{name}.toml"), tmp_path)
    for f in OUTPUT_FILES:
        try:
            assert_same_output(tmp_path / f, SAMPLES / name / f)
        except AssertionError as exc:
            raise AssertionError(
                f"{exc}\n{name}/{f} differs from what its scene produces; regenerate with "
                f"friction-pipeline synth data_samples/{name}.toml --out data_samples/{name}"
            ) from None


def test_content_comparison_tolerates_the_last_bits_and_catches_a_real_change(tmp_path):
    """The comparison passes a 1e-15 relative perturbation (another CPU's BLAS) and fails a
    1e-9 one (a changed model), on the truth arrays and on synth.json."""
    old = load_npz(SAMPLES / "smooth_uniform" / "truth.npz")
    ux = old["ux_m"]
    assert_same_arrays({**old, "ux_m": ux * (1 + 1e-15)}, old, "truth")
    with pytest.raises(AssertionError):
        assert_same_arrays({**old, "ux_m": ux * (1 + 1e-9)}, old, "truth")
    with pytest.raises(AssertionError):
        assert_same_arrays({**old, "marker_i": old["marker_i"] + 1}, old, "truth")
    meta = json.loads((SAMPLES / "smooth_uniform" / "synth.json").read_text(encoding="utf-8"))
    assert_same_json({**meta, "friction_force_N": meta["friction_force_N"] * (1 + 1e-15)},
                     meta, "synth")
    with pytest.raises(AssertionError):
        assert_same_json({**meta, "friction_force_N": meta["friction_force_N"] * (1 + 1e-9)},
                         meta, "synth")
    with pytest.raises(AssertionError):  # an image hash is compared exactly
        assert_same_json({**meta, "files": {**meta["files"], "stack.tif": "0" * 64}},
                         meta, "synth")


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
