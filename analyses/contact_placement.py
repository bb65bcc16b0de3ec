"""Where the contact sits in the marker lattice's reference frame, from a sample's truth.

The pipeline places every displacement, and so every traction map, at the marker's *reference*
position (where rigid sliding alone would have put it: ``displacement.marker_samples``), and
the synthesis applies its tractions there too.  The lens, though, presses and shears the rubber
that is *under it now*, at x = X + u(X).  With lateral displacements of a third of the contact
radius (547 µm at the apex of smooth_uniform, a = 1.46 mm) the two are not the same place: this
script measures, on each sample's truth field, the set of reference points X whose current
position lies in the lens's contact disc |X + u(X)| < a — its centroid, its half-extents along
and across sliding, its area over πa² — i.e. where a real recording's maps would put the
contact, for the geometric non-linearity of issue 17.

Run:  python3 analyses/contact_placement.py   (a second; prints a Markdown table)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def placement(name: str) -> dict:
    """The reference-frame image of the contact disc on sample ``name``'s truth (SI)."""
    t = np.load(ROOT / "data_samples" / name / "truth.npz")
    a = float(t["contact_radius_m"])
    X, Y = np.meshgrid(t["x_m"], t["y_m"])
    ux, uy = t["ux_m"], t["uy_m"]
    under = np.hypot(X + ux, Y + uy) < a
    disc = np.hypot(X, Y) < a
    i0, j0 = np.argmin(np.abs(t["y_m"])), np.argmin(np.abs(t["x_m"]))
    return {"sample": name, "a_m": a, "ux_apex_m": float(ux[i0, j0]),
            "centroid_m": (float(X[under].mean()), float(Y[under].mean())),
            "half_extent_x_m": float(np.ptp(X[under]) / 2),
            "half_extent_y_m": float(np.ptp(Y[under]) / 2),
            "area_ratio": float(under.sum() / disc.sum())}


def main() -> None:
    print("| sample | a (µm) | u_x at the apex (µm) | centroid in the reference frame (µm) | "
          "half-extent along / across sliding (µm) | area / πa² |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name in ("smooth_uniform", "rough_gradient", "hard_low_snr"):
        p = placement(name)
        cx, cy = (1e6 * v for v in p["centroid_m"])
        print(f"| {name} | {1e6 * p['a_m']:.0f} | {1e6 * p['ux_apex_m']:.0f} | "
              f"({cx:+.0f}, {cy:+.0f}) | {1e6 * p['half_extent_x_m']:.0f} / "
              f"{1e6 * p['half_extent_y_m']:.0f} | {p['area_ratio']:.3f} |")


if __name__ == "__main__":
    main()
