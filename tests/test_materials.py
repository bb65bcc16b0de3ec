"""Prony models, master curves from isotherms and the Prony fit."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.materials import (
    Prony,
    default_pdms,
    fit_prony,
    master_curve,
    plot_prony,
    read_prony_csv,
)


def test_complex_modulus_limits_and_symmetry():
    m = Prony(1e6, (9e6,), (1e-3,))
    assert m.shear_modulus(0.0) == pytest.approx(1e6)
    assert m.shear_modulus(1e9).real == pytest.approx(1e7, rel=1e-5)
    w = np.array([10.0, 1e3, 1e5])
    np.testing.assert_allclose(m.shear_modulus(-w), np.conj(m.shear_modulus(w)))
    assert np.all(m.shear_modulus(w).imag > 0)
    # the loss peaks at ωτ = 1 with G''= G1/2
    assert m.shear_modulus(1e3).imag == pytest.approx(4.5e6)
    assert m.contact_modulus(0.0) == pytest.approx(4e6)  # 2G/(1 − ν), ν = 0.5


def test_default_pdms_matches_physics_md():
    m = default_pdms()
    tan = [float(np.imag(g) / np.real(g)) for g in m.shear_modulus(2 * np.pi * np.array(
        [1.0, 1e2, 1e4]))]
    assert tan == pytest.approx([0.016, 0.04, 0.10], rel=0.05)


def test_prony_csv_round_trip_and_errors(tmp_path):
    m = default_pdms()
    m.save_csv(tmp_path / "m.csv")
    back = read_prony_csv(tmp_path / "m.csv")
    np.testing.assert_allclose(back.shear_modulus([1.0, 1e6]), m.shear_modulus([1.0, 1e6]),
                               rtol=1e-8)
    (tmp_path / "bad.csv").write_text("relaxation_time_s,shear_modulus_Pa\ninf,1e6\n1e-3,-5\n")
    with pytest.raises(InputError, match=">= 0"):
        read_prony_csv(tmp_path / "bad.csv")
    (tmp_path / "col.csv").write_text("tau,G\n1,2\n")
    with pytest.raises(InputError, match="missing column 'relaxation_time_s'"):
        read_prony_csv(tmp_path / "col.csv")


def _isotherms(tmp_path, temps, c1=6.0, c2=120.0, tref=20.0, f=(0.01, 50.0)):
    """Isotherms of a known model seen through a known WLF shift."""
    m = default_pdms()
    rows = ["temperature_C,frequency_Hz,storage_Pa,loss_Pa"]
    for T in temps:
        logaT = -c1 * (T - tref) / (c2 + T - tref)
        for fr in np.logspace(np.log10(f[0]), np.log10(f[1]), 12):
            g = m.shear_modulus(2 * np.pi * fr * 10**logaT)
            rows.append(f"{T},{fr:.6g},{g.real:.9g},{g.imag:.9g}")
    p = tmp_path / "dmta.csv"
    p.write_text("\n".join(rows) + "\n")
    return p


def test_master_curve_recovers_the_shifts_and_wlf(tmp_path):
    temps = np.arange(-40.0, 21.0, 6.0)
    mc = master_curve(_isotherms(tmp_path, temps), 20.0)
    true = -6.0 * (mc.temperatures_C - 20.0) / (120.0 + mc.temperatures_C - 20.0)
    np.testing.assert_allclose(mc.log_shift, true, atol=0.05)
    assert mc.wlf_C1 == pytest.approx(6.0, rel=0.1) and mc.wlf_C2 == pytest.approx(120, rel=0.1)
    model, misfit = fit_prony(mc.frequency_Hz, mc.storage_Pa, mc.loss_Pa, per_decade=1)
    assert misfit < 0.05
    w = 2 * np.pi * np.logspace(0, 4, 5)
    np.testing.assert_allclose(model.shear_modulus(w).imag, default_pdms().shear_modulus(w).imag,
                               rtol=0.15)
    plot_prony(model, tmp_path / "fit.png", mc)
    assert (tmp_path / "fit.png").stat().st_size > 1000


def test_bad_dmta_data(tmp_path):
    with pytest.raises(InputError, match="at least two isotherms"):
        master_curve(_isotherms(tmp_path, [20.0]), 20.0)
    p = _isotherms(tmp_path, [20.0, 10.0])
    lines = p.read_text().splitlines()
    lines[3] = "20.0,1.0,-5,3"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="row 4: storage_Pa must be > 0"):
        master_curve(p, 20.0)
    # flat isotherms three decades apart in modulus: no shift superposes them
    rows = ["temperature_C,frequency_Hz,storage_Pa,loss_Pa"]
    rows += [f"20,{f},1e6,1e4" for f in (0.01, 0.1, 1.0)]
    rows += [f"0,{f},1e9,1e7" for f in (0.01, 0.1, 1.0)]
    (tmp_path / "apart.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(InputError, match="do not overlap"):
        master_curve(tmp_path / "apart.csv", 20.0)


def test_a_prony_file_without_its_equilibrium_row_is_refused(tmp_path):
    """Without G∞ the model is a liquid and the elastic solve is singular: a clear error,
    not a LinAlgError traceback."""
    from pipeline.errors import InputError
    from pipeline.materials import read_prony_csv

    p = tmp_path / "noinf.csv"
    p.write_text("relaxation_time_s,shear_modulus_Pa\n1e-3,1e6\n1e-1,2e6\n")
    with pytest.raises(InputError, match="no equilibrium row"):
        read_prony_csv(p)
    p.write_text("relaxation_time_s,shear_modulus_Pa\n1e-3,1e6\ninf,0\n")
    with pytest.raises(InputError, match="G∞ > 0"):
        read_prony_csv(p)
