"""The seed paper's model figures, one command, end to end on draft."""

from __future__ import annotations

import json

from pipeline.cli import main


def test_the_seed_figure_command_on_draft(tmp_path, capsys):
    """Every figure and the table are written; the numbers obey the physics the figures
    show: τ_v grows with the pressure and with the caps' height at a fixed base, the
    partial-contact slope is positive, fits use only valid points."""
    out = tmp_path / "seed"
    assert main(["seed-figures", "--part", "model", "--out", str(out), "--preset", "draft",
                 "--placements", "1"]) == 0
    for f in ("seed_suspended.png", "seed_partial.png", "seed_height.png", "seed.json",
              "seed.md"):
        assert (out / f).stat().st_size > 0, f
    res = json.loads((out / "seed.json").read_text())
    for row in res["suspended"]["table"].values():
        taus = row["tau_v_Pa"]
        assert all(b > a for a, b in zip(taus, taus[1:], strict=False))
        if row["exponent_p"] is not None:
            assert sum(row["valid"]) >= 3
            assert 1.0 < row["exponent_p"] < 1.6  # the scaling's 4/3 and the paper's 1.43
    assert res["partial"]["slope_N"] > 0
    fb = res["height"]["fixed_base"]
    assert fb["h_over_R"][-1] == 1.0 or abs(fb["h_over_R"][-1] - 1.0) < 1e-9
    assert all(b > a for a, b in zip(fb["tau_v_per_density_N"], fb["tau_v_per_density_N"][1:],
                                     strict=False))
    table = (out / "seed.md").read_text()
    assert "| partial contact: dτ_v/dφ (N) | 5e-08 |" in table
    assert "partial contact" in capsys.readouterr().err
    assert main(["seed-figures", "--part", "model", "--out", str(tmp_path / "x"),
                 "--placements", "0"]) == 2
