"""Detection through the command line against trackpy through a script, on stacks of varied
frames: where the time goes, and the accuracy each buys.

Stacks: 1024² px, 8-bit, shot + read noise, ``N_FRAMES`` frames a stack, dots at random
sub-pixel positions on a jittered square lattice, rendered by the project's spot model.  Cases
vary the dot size, the density and the illumination (a gradient of ±15 % across the frame
and a vignette), and one is defocused.  For each case:

* ``friction-pipeline detect STACK --out CSV --diameter-px D -q`` in a subprocess: its wall
  time over the frames (start-up included), and the cost of one more frame (the difference
  from the same command on a one-frame stack, over the extra frames);
* the same detection in process, split into reading, noise, background, candidates, fits and
  writing the CSV;
* trackpy (optional: ``pip install trackpy numba``) in a subprocess: a script that imports it,
  reads the TIFF with tifffile, runs ``tp.batch(frames, diameter, invert=True, minmass=...,
  engine="numba")`` and writes the CSV; ``minmass`` tuned on the truth of frame 0 (the lowest
  that rejects its false detections, capped at the 5th percentile of the true dots' mass:
  generous to trackpy), the diameter the odd integer above 2.5× the dot size;
* the RMS error per axis against the truth, the detection rate and false positives a frame.

Timing: ``--rounds`` rounds (default 5), each running the four commands (pipeline and
trackpy, one frame and the whole stack) one after the other, so that a slow spell of this
shared machine hits both tools; the per-frame costs and the speed-ups are medians over the
rounds, with the speed-up's range.

Both tools run on one core: every command is pinned to CPU 0 with ``taskset`` where it
exists (OpenCV would otherwise spread its filters over both cores, and trackpy's numba
engine uses one), and the in-process split sets OpenCV to one thread.

The stacks are written uncompressed (as cameras write them, via tifffile): reading a page is
then ~1 ms for both tools; a zlib-compressed stack (the pipeline's own synthetic output) adds
~10 ms a frame to both.

Run:  OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1 \\
      python3 analyses/bench_detection_cli.py [--frames 60] [--rounds 5]
Writes analyses/out/bench_detection_cli.json and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import tifffile
from scipy.spatial import cKDTree

from pipeline.imaging import markers as M
from pipeline.imaging.render import SpotModel, add_noise, quantize, render_spots
from pipeline.imaging.stack import open_stack

OUT = Path(__file__).resolve().parent / "out"
SIZE = 1024
# name, dot diameter (px), PSF σ (px), lattice pitch (px), contrast, gradient
CASES = [
    ("2.0 px, 196 dots, even light", 2.0, 0.7, 70, 0.30, False),
    ("2.8 px, 441 dots, gradient", 2.8, 0.7, 48, 0.30, True),
    ("4.0 px, 900 dots, gradient", 4.0, 0.7, 34, 0.30, True),
    ("2.8 px defocus σ=1.5, 441 dots", 2.8, 1.5, 48, 0.45, True),
]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
       "NUMBA_NUM_THREADS": "1"}


def render_stack(case, n_frames, rng):
    _, diam, psf, pitch, contrast, gradient = case
    m = SpotModel(diam, psf, contrast)
    X, Y = np.meshgrid(np.arange(SIZE), np.arange(SIZE))
    bg = np.full((SIZE, SIZE), 0.75 * 255)
    if gradient:
        bg = bg * (0.85 + 0.3 * X / SIZE) * (1 - 0.15 * (np.hypot(X - 512, Y - 512) / 724) ** 2)
    k = np.arange(pitch // 2 + 8, SIZE - pitch // 2, pitch)
    gx, gy = np.meshgrid(k, k)
    frames, truths = [], []
    for _ in range(n_frames):
        true = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(-3, 3, (gx.size, 2))
        clean = render_spots(bg, true, m)
        frames.append(quantize(add_noise(clean, rng, 255, 20000, 2.0), 8))
        truths.append(true)
    return frames, truths


def score(table, truths, xcol="x", ycol="y"):
    errs, fps, found = [], 0, 0
    for f, true in enumerate(truths):
        t = table[table["frame"] == f]
        xy = t[[xcol, ycol]].to_numpy()
        if not len(xy):
            continue
        d, k = cKDTree(true).query(xy)
        ok = d < 1.5
        errs.append(xy[ok] - true[k[ok]])
        fps += int((~ok).sum())
        found += len(np.unique(k[ok]))
    err = np.concatenate(errs)
    n = sum(len(t) for t in truths)
    return {"rms_px": [float(v) for v in np.sqrt((err**2).mean(axis=0))],
            "detection_rate": found / n, "false_positives_per_frame": fps / len(truths)}


PIN = ["taskset", "-c", "0"] if shutil.which("taskset") else []


def wall(cmd) -> float:
    t0 = time.perf_counter()
    subprocess.run([*PIN, *cmd], check=True, env=ENV, capture_output=True)
    return time.perf_counter() - t0


def split(stack_path: Path, diam: float, csv: Path) -> dict[str, float]:
    """The in-process detection's time by step, ms a frame."""
    cv2.setNumThreads(1)  # one core, as the subprocesses are pinned
    t = dict.fromkeys(("read", "noise", "background", "candidates", "fits+selection",
                       "write"), 0.0)
    t0 = time.perf_counter()
    frames = list(open_stack(stack_path))
    t["read"] = time.perf_counter() - t0
    first, _ = M.detect_frame(frames[0], M.DetectionSettings(diam))
    s = M.DetectionSettings(diam, width_px=float(np.median(first["width_px"])))
    tables = []
    for f, fr in enumerate(frames):
        img = fr.astype(np.float32)
        a = time.perf_counter()
        noise = M.frame_noise(fr)
        b = time.perf_counter()
        bg = M.background(img, s.dot_diameter_px)
        c = time.perf_counter()
        dk = bg - img
        dk -= np.median(dk[::8, ::8])
        c2 = time.perf_counter()
        M.find_candidates(dk, max(noise, 1e-6), s)
        d = time.perf_counter()
        table, _ = M.detect_frame(fr, s, frame_index=f)
        e = time.perf_counter()
        tables.append(table)
        t["noise"] += b - a
        t["background"] += c - b
        t["candidates"] += d - c2
        # detect_frame repeats the steps above: its fits and selection are what is left
        t["fits+selection"] += (e - d) - (d - a)
    table = pd.concat(tables, ignore_index=True)
    t0 = time.perf_counter()
    with open(csv, "w", encoding="utf-8", newline="\n") as f:
        M.write_markers(table, f)
    t["write"] = time.perf_counter() - t0
    return {k: 1e3 * v / len(frames) for k, v in t.items()}


TRACKPY = """
import sys, tifffile, trackpy as tp
tp.quiet()
frames = tifffile.imread(sys.argv[1])
f = tp.batch(frames, int(sys.argv[2]), invert=True, minmass=float(sys.argv[3]),
             engine="numba", processes=1)
f.to_csv(sys.argv[4], index=False)
"""


def trackpy_minmass(frame, true, diameter):
    import trackpy as tp

    tp.quiet()
    f0 = tp.locate(frame, diameter, invert=True, engine="numba")
    d, _ = cKDTree(true).query(f0[["x", "y"]].to_numpy())
    true_mass, false_mass = f0["mass"][d < 1.5], f0["mass"][d >= 1.5]
    return float(min(np.percentile(true_mass, 5),
                     1.01 * false_mass.max() if len(false_mass) else 0.0))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    try:
        import trackpy  # noqa: F401

        have_tp = True
    except ImportError:
        have_tp = False
        print("trackpy not installed: only this project is measured", file=sys.stderr)
    rng = np.random.default_rng(2026)
    rows = []
    exe = [sys.executable, "-m", "pipeline"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for case in CASES:
            name, diam = case[0], case[1]
            frames, truths = render_stack(case, args.frames, rng)
            stack, one = tmp / "stack.tif", tmp / "one.tif"
            tifffile.imwrite(stack, np.stack(frames))
            tifffile.imwrite(one, np.stack(frames[:1]))
            csv = tmp / "m.csv"
            cmd = [*exe, "detect", str(stack), "--out", str(csv), "--diameter-px", str(diam),
                   "-q"]
            cmd1 = [*cmd[:4], str(one), *cmd[5:]]
            wall(cmd1)  # the OS's file cache
            if have_tp:
                diameter = int(2 * np.floor(1.25 * diam + 1.5) + 1)
                minmass = trackpy_minmass(frames[0], truths[0], diameter)
                (tmp / "tp.py").write_text(TRACKPY)
                tcmd = [sys.executable, str(tmp / "tp.py"), str(stack), str(diameter),
                        str(minmass), str(tmp / "tp.csv")]
                tcmd1 = [*tcmd[:2], str(one), *tcmd[3:]]
            t = {k: [] for k in ("one", "all", "tp_one", "tp_all")}
            for _ in range(args.rounds):  # interleaved: a slow spell hits both tools
                t["one"].append(wall(cmd1))
                t["all"].append(wall(cmd))
                if have_tp:
                    t["tp_one"].append(wall(tcmd1))
                    t["tp_all"].append(wall(tcmd))
            ours = score(pd.read_csv(csv), truths, "x_px", "y_px")
            steps = split(stack, diam, tmp / "s.csv")
            t = {k: np.array(v) for k, v in t.items()}
            per_frame = (t["all"] - t["one"]) / (args.frames - 1)
            row = {"case": name, "frames": args.frames, "rounds": args.rounds,
                   "dots_per_frame": len(truths[0]),
                   "pipeline_cli_ms_per_frame": 1e3 * float(np.median(t["all"])) / args.frames,
                   "pipeline_cli_ms_per_extra_frame": 1e3 * float(np.median(per_frame)),
                   "pipeline_one_frame_s": float(np.median(t["one"])),
                   "pipeline_steps_ms_per_frame": steps, "pipeline": ours}
            if have_tp:
                tp_score = score(pd.read_csv(tmp / "tp.csv"), truths)
                tp_frame = (t["tp_all"] - t["tp_one"]) / (args.frames - 1)
                ratio = tp_frame / per_frame
                row.update({"trackpy_diameter": diameter,
                            "trackpy_script_ms_per_frame":
                                1e3 * float(np.median(t["tp_all"])) / args.frames,
                            "trackpy_ms_per_extra_frame": 1e3 * float(np.median(tp_frame)),
                            "trackpy_one_frame_s": float(np.median(t["tp_one"])),
                            "trackpy": tp_score,
                            "speedup_whole_stack": float(np.median(t["tp_all"] / t["all"])),
                            "speedup_per_frame": float(np.median(ratio)),
                            "speedup_per_frame_range": [float(ratio.min()), float(ratio.max())]})
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
    machine = {"machine": platform.machine(), "cpus": os.cpu_count(),
               "python": platform.python_version(), "numpy": np.__version__,
               "date": time.strftime("%Y-%m-%d")}
    (OUT / "bench_detection_cli.json").write_text(json.dumps({"machine": machine,
                                                              "rows": rows}, indent=1))
    print("| case | pipeline CLI: a frame more (ms) · one-frame run (s) | trackpy script: a "
          "frame more (ms) · one-frame run (s) | speed-up a frame · whole stack | RMS x, y (px) "
          "pipeline | trackpy | detection pipeline / trackpy |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        tp_ = r.get("trackpy")
        print(f"| {r['case']} | {r['pipeline_cli_ms_per_extra_frame']:.1f} · "
              f"{r['pipeline_one_frame_s']:.2f} | "
              + (f"{r['trackpy_ms_per_extra_frame']:.1f} · {r['trackpy_one_frame_s']:.2f} | "
                 f"{r['speedup_per_frame']:.1f}× ({r['speedup_per_frame_range'][0]:.1f}–"
                 f"{r['speedup_per_frame_range'][1]:.1f}) · {r['speedup_whole_stack']:.1f}× | "
                 if tp_ else "– | – | ")
              + f"{r['pipeline']['rms_px'][0]:.4f}, {r['pipeline']['rms_px'][1]:.4f} | "
              + (f"{tp_['rms_px'][0]:.4f}, {tp_['rms_px'][1]:.4f} | " if tp_ else "– | ")
              + f"{100 * r['pipeline']['detection_rate']:.1f} % / "
              + (f"{100 * tp_['detection_rate']:.1f} % |" if tp_ else "– |"))
        print("   steps (ms/frame): " + ", ".join(
            f"{k} {v:.1f}" for k, v in r["pipeline_steps_ms_per_frame"].items()))


if __name__ == "__main__":
    main()
