"""Command-line front end: ``friction-pipeline`` (also ``python -m pipeline``).

A thin layer over the library: parse arguments, call one function, report.  Exit codes:
0 success, 2 bad input (a one-line ``error:`` message on stderr, no traceback), 1 internal
error (with a traceback, to report as a bug) or, for ``sweep``, a point that failed (each
named on stderr, its traceback in its ``point.json``).
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from pipeline import __version__
from pipeline.errors import InputError
from pipeline.io import dumps_json


def _cmd_run(args: argparse.Namespace) -> int:
    from pipeline.run import run_scene
    from pipeline.scene import load_scene

    scene = load_scene(args.scene)
    rec = run_scene(scene, args.out, force=args.force, progress=_progress(args),
                    max_memory=args.max_memory,
                    echo=None if args.quiet else lambda s: print(s, file=sys.stderr, flush=True))
    if not rec.stages:
        print("no stage of this version applies to this scene", file=sys.stderr)
    for line in run_summary(rec.stages, Path(args.out)):
        print(line, file=sys.stderr)
    print(rec.record_path)
    return 0


def run_summary(stages: list[dict], out: Path) -> list[str]:
    """The lines a run ends with on stderr: its headline numbers, every warning, the report.

    Parameters
    ----------
    stages
        The run's stage records (``RunRecord.stages``: name and summary of each).
    out
        The run folder.
    """
    from pipeline.run import stage_named

    by = {st["stage"]: stage_named(st["stage"]).summary(st["summary"]) for st in stages}
    lines = []
    if "friction" in by:
        f = by["friction"]
        lines.append(f"τ̄ = F_T/A = {f.tau_mean_Pa / 1e6:.3f} ± {f.tau_mean_sd_Pa / 1e6:.3f}"
                     f" MPa (area: {f.area_source.split(' (')[0]})")
    if "invert" in by and by["invert"].shear_pressure_law:
        w = by["invert"].shear_pressure_law
        lines.append(f"local law τ = τ0 + α p: τ0 = {w['tau0_Pa'] / 1e6:.4g} ± "
                     f"{w['tau0_sd_Pa'] / 1e6:.2g} MPa, α = {w['slope']:.3g} ± "
                     f"{w['slope_sd']:.2g} (z = {w['z_uniform']:.1f} from a uniform shear, "
                     f"{w['z_amontons']:.1f} from Amontons)")
    if "invert" in by and by["invert"].shear_stretch_law:
        w = by["invert"].shear_stretch_law
        lines.append(f"against the surface stretch τ = τ1 + β (J_s − 1): β = "
                     f"{w['slope_Pa'] / 1e6:.4g} ± {w['slope_sd_Pa'] / 1e6:.2g} MPa (z = "
                     f"{w['z_slope']:.1f}; J_s {w['stretch_min']:.3f}–{w['stretch_max']:.3f})")
    if "contact" in by:
        c = by["contact"]
        lines.append(f"τ_v = {c.tau_v_Pa:.4g} ± {c.error_estimate['tau_v_Pa']:.2g} Pa, "
                     f"contact fraction {c.contact_fraction:.4g}, "
                     f"{'converged' if c.converged else 'NOT converged'}")
    for name, sm in by.items():
        lines += [f"warning ({name}): {w}" for w in sm.warnings]
    from pipeline.layout import RunLayout

    report = RunLayout(out).report_html
    if report.is_file():
        lines.append(f"report: {report}")
    return lines


def _cmd_synth(args: argparse.Namespace) -> int:
    from pipeline.run import check_memory
    from pipeline.scene import load_scene
    from pipeline.synth import synthesize

    scene = load_scene(args.scene)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    check_memory(scene, args.max_memory, ("synth",))
    res = synthesize(scene, out, progress=_progress(args))
    for name in sorted(res.files):
        print(out / name)
    return 0


def _cmd_detect(args: argparse.Namespace) -> int:
    from pipeline.imaging.markers import DetectionSettings, detect_stack, write_markers
    from pipeline.imaging.stack import open_stack
    from pipeline.io import atomic_write

    if args.scene is not None:
        from pipeline.scene import load_scene

        settings = DetectionSettings.from_scene(load_scene(args.scene))
    else:
        if args.diameter_px <= 0:
            raise InputError(f"--diameter-px must be > 0, got {args.diameter_px}")
        settings = DetectionSettings(args.diameter_px, threshold_snr=args.threshold_snr,
                                     polarity=args.polarity)
    stack = open_stack(args.stack)
    table, per_frame = detect_stack(stack, settings, _progress(args), str(args.stack),
                                    stack.n_frames)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise InputError(f"{out.parent}: output folder does not exist")
    if out.is_dir():
        raise InputError(f"{out}: is a folder; --out names the CSV file to write")
    with atomic_write(out, "w") as f:
        write_markers(table, f)
    if stack.lossy_warning():
        print(f"warning: {stack.lossy_warning()}", file=sys.stderr)
    n = len(per_frame)
    print(f"{len(table)} dots in {n} frame{'' if n == 1 else 's'} -> {out}", file=sys.stderr)
    return 0


def _existing_file(path: str | Path, what: str) -> Path:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: {what} not found")
    return p


def _out_folder(path: str | Path) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if not out.parent.is_dir():
        raise InputError(f"{out.parent}: output folder's parent does not exist")
    return out


def _experiment_inputs(scene, args: argparse.Namespace) -> dict[str, Path]:
    """The recording's files: the scene's ``[inputs]`` unless a flag names another."""
    files = {k: v for k, v in ((k, scene.input_path(k)) for k in
                               ("stack", "reference", "force_log")) if v is not None}
    for key in ("stack", "reference", "force_log"):
        given = getattr(args, key, None)
        if given:
            files[key] = _existing_file(given, key.replace("_", " "))
    return files


def _cmd_displacement(args: argparse.Namespace) -> int:
    from pipeline import displacement
    from pipeline.scene import load_scene

    scene = load_scene(args.scene)
    inputs = {"markers": _existing_file(args.markers, "markers CSV (from detect)"),
              "reference_markers": _existing_file(args.reference_markers,
                                                  "reference markers CSV (from detect)")}
    log = _experiment_inputs(scene, args).get("force_log")
    if log is not None:
        inputs["force_log"] = log
    out = _out_folder(args.out)
    summary = displacement.run_stage(scene, out, inputs, _progress(args))
    print(f"{summary.cells_with_data} cells with data ({100 * summary.coverage:.1f} %), "
          f"{summary.steady_frames} steady frames, median σ "
          f"{summary.median_sigma_m * 1e6:.3g} µm ({summary.translation_source})",
          file=sys.stderr)
    for w in summary.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(out / "displacement.npz")
    return 0


def _cmd_friction(args: argparse.Namespace) -> int:
    from pipeline import friction
    from pipeline.scene import load_scene

    scene = load_scene(args.scene)
    inputs = {**_experiment_inputs(scene, args),
              "stress": _existing_file(args.stress, "stress maps (stress.npz, from invert)")}
    for key in ("stack", "reference"):
        if key not in inputs:
            raise InputError(f"{scene.path}: the friction stage measures the contact area in the "
                             f"images: give [inputs] {key} or --{key}")
    out = _out_folder(args.out)
    summary = friction.run_stage(scene, out, inputs, _progress(args))
    print(f"τ̄ = F_T/A = {summary.tau_mean_Pa / 1e6:.3f} ± {summary.tau_mean_sd_Pa / 1e6:.3f} MPa"
          f" (area: {summary.area_source.split(' (')[0]})", file=sys.stderr)
    for w in summary.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(out / "friction.json")
    return 0


def _cmd_invert(args: argparse.Namespace) -> int:
    from pipeline.displacement import DisplacementField
    from pipeline.forcelog import read_checked_log
    from pipeline.inversion import invert_scene
    from pipeline.run import check_memory
    from pipeline.scene import load_scene

    scene = load_scene(args.scene)
    check_memory(scene, args.max_memory, ("invert",))
    disp = Path(args.displacement)
    if not disp.is_file():
        raise InputError(f"{disp}: displacement field not found")
    field = DisplacementField.load(disp)
    log_path = Path(args.force_log) if args.force_log else scene.input_path("force_log")
    log, log_warnings = (read_checked_log(scene, log_path) if log_path is not None
                         else (None, []))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    stress = invert_scene(scene, field, log, field_source=str(disp))
    stress.write(out, effects=scene.resolved_effects())
    for w in log_warnings + stress.info["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(out / "stress.npz")
    return 0


def _cmd_contact(args: argparse.Namespace) -> int:
    from pipeline.contact.model import run_contact, write_contact
    from pipeline.run import check_memory
    from pipeline.scene import load_scene

    scene = load_scene(args.scene)
    if scene.contact is None:
        raise InputError(f"{scene.path}: no [contact] table: not a contact-model scene")
    check_memory(scene, args.max_memory, ("contact",))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    res = run_contact(scene)
    write_contact(res, out, scene.resolved_effects())
    for w in res.record["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    r = res.record
    print(f"tau_v = {r['tau_v_Pa']:.4g} Pa (± {r['error_estimate']['tau_v_Pa']:.2g}), contact "
          f"fraction {r['contact_fraction']:.4g}, {r['wall_time_s']:.2f} s, "
          f"{'converged' if r['converged'] else 'NOT converged'}", file=sys.stderr)
    print(out / "contact.json")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from pipeline.report.notebook import write_report

    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: run folder not found")
    html_path, md_path = write_report(run_dir)
    print(html_path)
    print(md_path)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from pipeline.sweep import run_sweep

    rows = run_sweep(args.sweep, args.out, scheduler=args.scheduler, workers=args.workers,
                     processes=not args.in_process)
    failed = [r for r in rows if r["status"] != "ok"]
    cached = sum(1 for r in rows if r.get("cached"))
    print(f"{len(rows)} points: {len(rows) - len(failed)} ok ({cached} from an earlier run), "
          f"{len(failed)} failed", file=sys.stderr)
    for r in failed:
        print(f"failed {r['id']}: {r['error']} (traceback in "
              f"{Path(args.out) / 'points' / r['id'] / 'point.json'})", file=sys.stderr)
    if (Path(args.out) / "report.html").is_file():
        print(f"report: {Path(args.out) / 'report.html'}", file=sys.stderr)
    print(Path(args.out) / "results.csv")
    return 1 if failed else 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from pipeline.compare import compare
    from pipeline.report.comparison import comparison_warnings, verdict

    s = compare(args.comparison, args.out)
    print(f"τ_a = {s['tau_a_Pa'] / 1e6:.4g} MPa; dτ/dφ measured {s['slope_measured_N']:.3g} ± "
          f"{s['slope_measured_sd_N']:.2g} N, model {s['slope_model_N']:.3g} N: "
          + verdict(s["slope_measured_N"], s["slope_measured_sd_N"], s["slope_model_N"],
                    s["slope_model_sd_N"]), file=sys.stderr)
    for w in comparison_warnings(s):
        print(f"warning ({w.split(': ', 1)[0]}): {w.split(': ', 1)[1]}", file=sys.stderr)
    print(f"report: {Path(args.out) / 'report.html'}", file=sys.stderr)
    print(Path(args.out) / "compare.json")
    return 0


def _cmd_seed_figures(args: argparse.Namespace) -> int:
    from pipeline import seed_experiments as sx
    from pipeline.seed_figures import GEOMETRIES, Study, write_seed_figures

    if args.placements < 1:
        raise InputError(f"--placements must be ≥ 1, got {args.placements}")
    if args.workers < 1:
        raise InputError(f"--workers must be ≥ 1, got {args.workers}")
    if args.part == "model" and (args.series or args.runs):
        raise InputError("--series and --runs are for the experimental series: drop them, or "
                         "use --part experiments or all")
    study = None
    if args.part in ("all", "model"):
        R, h, sd = GEOMETRIES[args.geometry]
        kw = {}
        if args.material:
            from pipeline.materials import read_prony_csv

            kw["material"] = read_prony_csv(args.material)
        study = Study(cap_radius_m=R, height_m=h, height_sd_m=sd, preset=args.preset,
                      placements=args.placements, **kw)
    experiments = None
    if args.part in ("all", "experiments"):
        series = Path(args.series) if args.series else sx.default_series_dir()
        runs = Path(args.runs) if args.runs else Path(args.out) / "runs" / args.preset
        experiments = sx.run_series(series, runs, args.preset, workers=args.workers)
        failed = sx.failures(experiments)
        if failed:
            for f in failed:
                print(f"failed: {f}", file=sys.stderr)
            print("the experimental figures need every point; a rerun retries the failed ones",
                  file=sys.stderr)
            return 1
    res = write_seed_figures(args.out, study, experiments)
    for r in res["verdicts"]:
        print(f"{r['quantity']}: paper {r['paper']}, here {r['project']} — {r['verdict']}",
              file=sys.stderr)
    print(Path(args.out) / "seed.md")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from pipeline.scene import load_scene

    scene = load_scene(args.scene)
    sys.stdout.write(dumps_json(scene.to_dict()))
    return 0


def _progress(args: argparse.Namespace) -> bool | None:
    return False if args.quiet else None


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``friction-pipeline``."""
    from pipeline.scene import Detection

    det = Detection()  # the defaults' one home: the scene's [detection] table
    p = argparse.ArgumentParser(
        prog="friction-pipeline",
        description="Friction of rubber on nano-asperity surfaces: images → stress maps → model.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("scene", help="scene file (TOML)")
        sp.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bars (run: nor a line as each stage starts and ends)")
        sp.add_argument("--max-memory", metavar="SIZE",
                        help="memory budget, e.g. 8GB (default: half the machine's memory, "
                             "or $FRICTION_PIPELINE_MAX_MEMORY); a stage estimated over it "
                             "stops before anything runs")

    r = sub.add_parser("run", help="run every stage the scene asks for into a run folder")
    common(r)
    r.add_argument("--out", required=True, help="run folder (run.json and one folder a stage)")
    r.add_argument("--force", action="store_true", help="recompute stages even if cached")
    r.set_defaults(func=_cmd_run)

    s = sub.add_parser("synth", help="simulate a synthetic scene into an image stack + truth")
    common(s)
    s.add_argument("--out", required=True, help="output folder")
    s.set_defaults(func=_cmd_synth)

    d = sub.add_parser("detect", help="detect marker dots in a stack, one CSV row per dot")
    d.add_argument("stack", help="TIFF stack, video file or folder of images")
    d.add_argument("--out", required=True, help="CSV file (frame, x_px, y_px, sigma_px, ...)")
    d.add_argument("--scene", help="take the dot size and threshold from this scene")
    d.add_argument("--diameter-px", type=float, default=2.5,
                   help="expected dot diameter in pixels (default 2.5)")
    d.add_argument("--threshold-snr", type=float, default=det.threshold_snr,
                   help="candidate threshold in units of the filtered noise (default "
                        f"{det.threshold_snr:g}; with --scene, its [detection])")
    d.add_argument("--polarity", choices=("dark", "bright"), default=det.polarity,
                   help="dots darker (default) or brighter than the block (trackpy's "
                        "invert=True is 'dark'); with --scene, its [detection]")
    d.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_cmd_detect)

    dp = sub.add_parser("displacement", help="index detected dots, remove the rigid motion and "
                                             "accumulate the steady displacement field")
    common(dp)
    dp.add_argument("--markers", required=True, help="dots of the stack (CSV from detect)")
    dp.add_argument("--reference-markers", required=True,
                    help="dots of the unloaded reference image (CSV from detect)")
    dp.add_argument("--force-log", help="force log CSV (default: the scene's [inputs] "
                                        "force_log; without one the markers give the motion)")
    dp.add_argument("--out", required=True,
                    help="output folder (displacement.npz, samples.csv, displacement.json)")
    dp.set_defaults(func=_cmd_displacement)

    fr = sub.add_parser("friction", help="τ̄ = F_T/A from the force log and the contact area "
                                         "measured in the images")
    common(fr)
    fr.add_argument("--stress", required=True, help="stress.npz (from invert)")
    fr.add_argument("--force-log", help="force log CSV (default: the scene's [inputs])")
    fr.add_argument("--stack", help="image stack (default: the scene's [inputs])")
    fr.add_argument("--reference", help="reference image (default: the scene's [inputs])")
    fr.add_argument("--out", required=True, help="output folder (friction.json)")
    fr.set_defaults(func=_cmd_friction)

    i = sub.add_parser("invert", help="invert a displacement field into shear and pressure maps")
    common(i)
    i.add_argument("--displacement", required=True, help="displacement.npz of the scene")
    i.add_argument("--force-log", help="force log CSV (default: the scene's [inputs] force_log)")
    i.add_argument("--out", required=True, help="output folder (stress.npz, inversion.json)")
    i.set_defaults(func=_cmd_invert)

    c = sub.add_parser("contact", help="viscoelastic contact model of a [contact] scene: τ_v")
    common(c)
    c.add_argument("--out", required=True, help="output folder (contact.json, contact.npz)")
    c.set_defaults(func=_cmd_contact)

    rp = sub.add_parser("report", help="write the lab-notebook report of a run folder")
    rp.add_argument("run_dir", help="a run folder (run.json and the stages' folders)")
    rp.set_defaults(func=_cmd_report)

    w = sub.add_parser("sweep", help="run a grid of scenes on Dask; results.csv + figures")
    w.add_argument("sweep", help="sweep file (TOML: [sweep] base, [sweep.grid])")
    w.add_argument("--out", required=True, help="output folder (resumes what it finds there)")
    w.add_argument("--scheduler", help="address of a Dask scheduler (default: a local cluster)")
    w.add_argument("--workers", type=int, default=2, help="local cluster workers (default 2)")
    w.add_argument("--in-process", action="store_true",
                   help="run the local cluster's workers as threads of this process (to debug "
                        "a failing point)")
    w.set_defaults(func=_cmd_sweep)

    cp = sub.add_parser("compare", help="τ = τ_a + τ_v of the contact model against runs")
    cp.add_argument("comparison", help="comparison file (TOML: [compare] smooth, rough, ...)")
    cp.add_argument("--out", required=True, help="output folder (compare.json/csv/png)")
    cp.set_defaults(func=_cmd_compare)
    sf = sub.add_parser("seed-figures", help="the seed paper's model figures, with its "
                                             "numbers beside this project's")
    sf.add_argument("--out", required=True, help="output folder (seed_*.png, seed.json, "
                                                 "seed.md)")
    sf.add_argument("--preset", default="standard", choices=("draft", "standard", "fine"))
    sf.add_argument("--geometry", default="paper", choices=("paper", "shipped"),
                    help="the paper's caps (55 ± 10 nm) or the shipped scene's (30 ± 5 nm)")
    sf.add_argument("--placements", type=int, default=3, help="cap placements a point")
    sf.add_argument("--material", help="a Prony CSV instead of the default PDMS model")
    sf.add_argument("--part", default="all", choices=("all", "model", "experiments"),
                    help="the model figures, the experimental series, or both (default)")
    sf.add_argument("--series", help="folder of the series' sweep files (density.toml, "
                                     "load.toml, velocity.toml; default: the shipped "
                                     "data_samples/seed_series)")
    sf.add_argument("--runs", help="where the series' runs go (default OUT/runs/PRESET; "
                                   "finished points are reused)")
    sf.add_argument("--workers", type=int, default=2, help="Dask workers for the series")
    sf.set_defaults(func=_cmd_seed_figures)

    v = sub.add_parser("validate", help="check a scene and print it resolved (SI, defaults)")
    common(v)
    v.set_defaults(func=_cmd_validate)
    return p


def keep_freed_memory() -> bool:
    """Let the C allocator keep freed memory for reuse instead of returning it to the OS.

    Each frame's detection allocates and frees ~10 MB of full-frame temporaries (float
    copies, filtered images, masks).  glibc hands blocks that large back to the kernel on
    free, and the next frame faults every page in again: ~2700 page faults and ~13 ms a
    1024² frame, a third of ``detect``'s time through the command line (measured; a warm
    notebook process does not pay it, its heap has grown).  Here blocks under 32 MiB come
    from the heap and the heap is trimmed only past 1 GiB free — results are unchanged, the
    resident memory stays at its peak.  glibc only (Linux); elsewhere nothing is changed.

    Returns whether the allocator was tuned.
    """
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt  # glibc's; musl has neither name
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's <malloc.h>
    return bool(mallopt(M_MMAP_THRESHOLD, 32 << 20)) and bool(mallopt(M_TRIM_THRESHOLD, 1 << 30))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    if argv is None:  # run as the program (not called from Python): the process is ours
        keep_freed_memory()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # a full disk, a quota, a vanished mount: not a bug, not the input
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc} while reading or writing files; nothing "
              "half-written was published (check the disk space and permissions)",
              file=sys.stderr)
        return 1
    except Exception:
        traceback.print_exc()
        print("internal error: this is a bug in friction-pipeline; please report it with the "
              "traceback above", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
