"""Where the displacement field's error near the contact's edge comes from.

The synthesis records every marker's true displacement in every frame (``truth.npz``:
``marker_*``), so a run's samples can be split into what detection got wrong and what the
gridding adds:

- *detection*: each used sample against its marker's truth, rms z and mean by band of
  r − a (the localisation error is calibrated if rms z ≈ 1 everywhere);
- *gridding*: the exact samples (the truths at the same positions, frames and tracks)
  accumulated by :func:`~pipeline.displacement.grid_field`; the cells at their centres
  against the truth field there (what moving a sample to its centre costs), by band, with
  the stated σ beside;
- *inversion*: the exact samples' field inverted by the scene's inversion stage (σ the real
  run's), fitted at the cell centres and where the samples lie: the contact radius and apex
  the estimator returns from a field without detection noise.

Runs: a sample scene's committed images, or a recording of ``analyses/apex_location.py``
(``--seed-camera``: 1024² px at 8 µm, the apex (30, −20) µm off the image centre).

Run:  OPENBLAS_NUM_THREADS=1 python3 analyses/edge_error.py [--seed-camera] [scene ...]
Prints the tables; writes nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from data_positions import experiment as sample_experiment
from scipy.spatial import cKDTree

from pipeline.displacement import DisplacementField, Samples, grid_field
from pipeline.forcelog import read_force_log
from pipeline.inversion.stage import invert_scene
from pipeline.io import load_npz
from pipeline.run import run_scene

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analyses" / "out"
BANDS_M = (-np.inf, -200e-6, -100e-6, -40e-6, -20e-6, 0.0, 20e-6, 40e-6, 100e-6, 200e-6, np.inf)


def experiment(name: str, seed_camera: bool):
    """(scene, recording folder, run folder, apex in the field's frame) of a sample's images."""
    if seed_camera:  # analyses/apex_location.py's recording
        rec = OUT / "apex_location" / name / "recording"
        if not (rec / "truth.npz").is_file():
            raise SystemExit(f"{rec}: run analyses/apex_location.py {name} first")
        run = OUT / "apex_location" / name / "run"
        sc = sample_experiment(name, run.parent, rec,
                               {"width_px": 1024, "height_px": 1024, "pixel_size_m": 8e-6,
                                "field_center_m": [0.0, 0.0]})
        apex = np.array([30e-6, -20e-6])
    else:
        rec = ROOT / "data_samples" / name
        run = OUT / "edge_error" / name / "run"
        run.parent.mkdir(parents=True, exist_ok=True)
        sc = sample_experiment(name, run.parent)
        apex = np.zeros(2)
    if not (run / "displacement" / "samples.csv").is_file():
        run_scene(sc, run, progress=False, report=False)
    return sc, rec, run, apex


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed-camera", action="store_true")
    ap.add_argument("scenes", nargs="*", default=["smooth_uniform", "rough_gradient"])
    args = ap.parse_args(argv)
    for name in args.scenes:
        sc, rec, run, apex = experiment(name, args.seed_camera)
        t = load_npz(rec / "truth.npz")
        a = float(t["contact_radius_m"])
        f = DisplacementField.load(run / "displacement" / "displacement.npz")
        S = pd.read_csv(run / "displacement" / "samples.csv")
        S = S[S["used"]].reset_index(drop=True)
        frame = S["frame"].to_numpy()
        truth = np.zeros((len(S), 2))
        for k in np.unique(frame):  # each sample's marker truth: same frame, same position
            m = t["marker_frame"] == k
            sel = frame == k
            _, j = cKDTree(np.column_stack([t["marker_ref_x_m"][m], t["marker_ref_y_m"][m]])
                           ).query(S.loc[sel, ["x_m", "y_m"]].to_numpy() - apex)
            truth[sel] = np.column_stack([t["marker_ux_m"][m][j], t["marker_uy_m"][m][j]])
        off = f.frame_offsets_m
        err = np.column_stack([S["ux_m"], S["uy_m"]]) - off[frame] - truth
        err -= np.median(err, axis=0)  # the free rigid offset
        sig = S["sigma_m"].to_numpy()
        r = np.hypot(S["x_m"] - apex[0], S["y_m"] - apex[1]) - a
        exact = Samples(frame=frame, i=S["i"].to_numpy(), j=S["j"].to_numpy(),
                        x_m=S["x_m"].to_numpy(), y_m=S["y_m"].to_numpy(),
                        ux_m=truth[:, 0] + off[frame, 0], uy_m=truth[:, 1] + off[frame, 1],
                        sigma_m=sig)
        g = grid_field(exact, f.x_m, f.y_m, off, f.steady)
        X, Y = np.meshgrid(f.x_m - apex[0], f.y_m - apex[1])
        rc = np.hypot(X, Y) - a
        # the truth at the cell centres: the synthesis's field grid when it is the field's
        aligned = (t["ux_m"].shape == f.ux_m.shape and np.allclose(t["x_m"], f.x_m - apex[0]))
        print(f"\n{name} ({'1024² at 8 µm' if args.seed_camera else 'committed images'}),"
              f" a = {1e3 * a:.4f} mm")
        print("| r − a (µm) | samples | detection rms z (x, y) | detection mean (µm) | cells |"
              " centred move error rms (µm) | its mean (µm) | stated σ (µm) |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- |")
        for lo, hi in zip(BANDS_M[:-1], BANDS_M[1:], strict=True):
            q = (r >= lo) & (r < hi)
            c = g.mask & (rc >= lo) & (rc < hi)
            z = np.sqrt(np.mean((err[q] / sig[q, None]) ** 2, axis=0)) if q.any() else [np.nan] * 2
            mean = 1e6 * err[q].mean(axis=0) if q.any() else [np.nan] * 2
            if aligned and c.any():
                e = (g.ux_m - t["ux_m"])[c]
                move = f"{1e6 * np.sqrt(np.mean(e**2)):.3f} | {1e6 * e.mean():+.3f}"
            else:
                move = "n/a | n/a"
            print(f"| [{lo * 1e6:.0f}, {hi * 1e6:.0f}) | {q.sum()} | {z[0]:.2f}, {z[1]:.2f} | "
                  f"{mean[0]:+.3f}, {mean[1]:+.3f} | {c.sum()} | {move} | "
                  f"{1e6 * np.median(f.sigma_m[c]) if c.any() else np.nan:.3f} |")
        log = read_force_log(rec / "force_log.csv")
        g = dataclasses.replace(g, sigma_m=np.where(g.mask, f.sigma_m, np.nan),
                                sigma_at_samples_m=np.where(g.mask, f.sigma_at_samples_m,
                                                            np.nan))
        for where in ("centres", "samples"):
            scene = dataclasses.replace(sc, inversion=dataclasses.replace(
                sc.inversion, data_positions=where))
            st = invert_scene(scene, g, log)
            loc = st.info["contact_location"]
            c = 1e6 * (np.array(st.info["contact_center_m"]) - apex)
            print(f"exact samples fitted at the {where}: radius − truth "
                  f"{1e6 * (st.info['contact_radius_m'] - a):+.2f} ± "
                  f"{1e6 * loc['radius_sd_m']:.2f} µm, apex ({c[0]:+.2f}, {c[1]:+.2f}) µm")


if __name__ == "__main__":
    main(sys.argv[1:])
