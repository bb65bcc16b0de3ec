"""Marker detection against trackpy and the Cramér–Rao bound, on the same rendered frames.

Frames: 1024² px, 400 dots (20 × 20, 50 px apart) of 2.5 px diameter at random sub-pixel
positions, rendered by the project's exact spot model (disk ⊗ Gaussian PSF, pixel-integrated),
shot + read noise, 8-bit.  Cases: three SNRs in focus and one defocused.  For each case:
RMS error per axis over the CRLB computed from the same spot model, mean bias, detection rate,
false positives, and median milliseconds per frame, one core.

trackpy (optional: ``pip install trackpy numba``) runs with diameter 7, ``invert=True`` (the
dots are dark), the numba engine, and a minimum mass tuned on the truth of the first frame:
the lowest that rejects all its false detections, capped at the 5th percentile of the true
dots' mass (generous to trackpy).

Run:  OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1 \
      python3 analyses/bench_detection.py
Writes analyses/out/bench_detection.json and prints a Markdown table.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from pipeline.imaging.crlb import crlb_px
from pipeline.imaging.markers import DetectionSettings, detect_frame
from pipeline.imaging.render import SpotModel, add_noise, quantize, render_spots

OUT = Path(__file__).resolve().parent / "out"
CASES = [  # name, PSF sigma (px), contrast, full well (e-), read noise (DN)
    ("in focus", 0.7, 0.10, 20000, 2.0),
    ("in focus", 0.7, 0.20, 20000, 2.0),
    ("in focus", 0.7, 0.30, 40000, 1.0),
    ("defocus σ=1.5 px", 1.5, 0.45, 20000, 2.0),
]
N_FRAMES = 8
BG = 0.75 * 255


def frames_for(case, rng):
    _, sigma, contrast, fw, rd = case
    m = SpotModel(2.5, sigma, contrast)
    xs, ys = np.meshgrid(np.arange(20) * 50 + 37, np.arange(20) * 50 + 37)
    out = []
    for _ in range(N_FRAMES):
        true = np.stack([xs.ravel(), ys.ravel()], 1) + rng.random((400, 2))
        clean = render_spots(np.full((1024, 1024), BG), true, m)
        out.append((quantize(add_noise(clean, rng, 255, fw, rd), 8), true))
    peak = contrast * BG * m.fraction(0.0)
    snr = float(peak / np.sqrt(BG / (fw / 255) + rd**2))
    bound = float(np.sqrt((crlb_px(m, BG, 255, fw, rd) ** 2).mean(axis=0)).mean())
    return out, snr, bound


def score(found_xy, true):
    d, k = cKDTree(true).query(found_xy)
    ok = d < 1.5
    err = found_xy[ok] - true[k[ok]]
    return err, int((~ok).sum()), len(np.unique(k[ok]))


def measure(locate, frames):
    """Run ``locate(image) -> (N, 2) positions`` on every frame: errors, false positives,
    dots found and the time of each call."""
    errs, fps, found, times = [], 0, 0, []
    for img, true in frames:
        t0 = time.perf_counter()
        xy = locate(img)
        times.append(time.perf_counter() - t0)
        e, fp, n = score(xy, true)
        errs.append(e)
        fps += fp
        found += n
    return np.concatenate(errs), fps, found, times


def run_ours(frames):
    # as detect_stack does: the first frame's dots give the width (and fit window)
    first, _ = detect_frame(frames[0][0], DetectionSettings(2.5))
    settings = DetectionSettings(2.5, width_px=float(np.median(first["width_px"])))
    return measure(lambda img: detect_frame(img, settings)[0][["x_px", "y_px"]].to_numpy(),
                   frames)


def run_trackpy(frames):
    import trackpy as tp

    tp.quiet()
    img0, true0 = frames[0]
    f0 = tp.locate(img0, 7, invert=True, engine="numba")
    d, _ = cKDTree(true0).query(f0[["x", "y"]].to_numpy())
    true_mass = f0["mass"][d < 1.5]
    false_mass = f0["mass"][d >= 1.5]
    # the lowest threshold that rejects every false detection of frame 0, but never above
    # the 5th percentile of the true dots' mass (tuned on the truth: generous to trackpy)
    minmass = float(min(np.percentile(true_mass, 5),
                        1.01 * false_mass.max() if len(false_mass) else 0.0))
    tp.locate(img0, 7, invert=True, engine="numba", minmass=minmass)  # JIT warm-up
    return measure(lambda img: tp.locate(img, 7, invert=True, engine="numba",
                                         minmass=minmass)[["x", "y"]].to_numpy(), frames)


def main():
    cv2.setNumThreads(1)
    OUT.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(2026)
    try:
        import trackpy  # noqa: F401

        have_tp = True
    except ImportError:
        have_tp = False
        print("trackpy not installed: only this project is measured", file=sys.stderr)
    rows = []
    for case in CASES:
        frames, snr, bound = frames_for(case, rng)
        run_ours(frames[:1])  # warm caches
        for tool, fn in (("pipeline", run_ours), ("trackpy 0.7 numba", run_trackpy)):
            if tool.startswith("trackpy") and not have_tp:
                continue
            err, fp, found, times = fn(frames)
            rms = np.sqrt((err**2).mean(axis=0))
            rows.append({
                "case": case[0], "peak_snr": snr, "tool": tool, "crlb_px": bound,
                "rms_over_crlb_x": float(rms[0] / bound), "rms_over_crlb_y": float(rms[1] / bound),
                "bias_px": [float(v) for v in err.mean(axis=0)],
                "detection_rate": found / (400 * N_FRAMES),
                "false_positives_per_frame": fp / N_FRAMES,
                "ms_per_frame": 1000 * statistics.median(times),
            })
    machine = {"machine": platform.machine(), "cpus": os.cpu_count(),
               "python": platform.python_version(), "numpy": np.__version__,
               "opencv": cv2.__version__,
               "threads": "1 (OMP/OPENBLAS/NUMBA_NUM_THREADS=1, cv2.setNumThreads(1))"}
    (OUT / "bench_detection.json").write_text(json.dumps({"machine": machine, "rows": rows},
                                                         indent=2))
    print(f"machine: {machine}\n")
    print("| case | peak SNR | tool | RMS/CRLB x | RMS/CRLB y | bias x, y (px) | detected |"
          " false/frame | ms/frame |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['case']} | {r['peak_snr']:.1f} | {r['tool']} | {r['rms_over_crlb_x']:.3f} |"
              f" {r['rms_over_crlb_y']:.3f} | {r['bias_px'][0]:+.4f}, {r['bias_px'][1]:+.4f} |"
              f" {100 * r['detection_rate']:.1f} % | {r['false_positives_per_frame']:.1f} |"
              f" {r['ms_per_frame']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
