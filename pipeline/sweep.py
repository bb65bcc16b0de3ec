"""Parameter sweeps over scenes, on Dask (``friction-pipeline sweep SWEEP.toml``).

A sweep file names a base scene and a grid of values for scene keys::

    [sweep]
    name = "density"
    base = "contact_asperities.toml"        # relative to the sweep file
    outputs = ["tau_v_Pa", "contact_fraction"]   # from the last stage's summary (optional)

    [sweep.grid]
    "surface.density_per_m2" = [10e12, 20e12, 30e12]
    "scene.seed" = [1, 2, 3]

    [sweep.zip]                             # optional: lists of one length, varied together
    "sliding.velocity_m_s" = [1e-5, 1e-3]
    "camera.frame_rate_Hz" = [0.1, 10.0]

    [sweep.set]                             # optional: one value for every point
    "scene.preset" = "draft"

The points are the Cartesian product of the grid's lists and of the zip (one axis whose
entries take the zip's lists together: a velocity series whose frame rate follows the speed).
Every point is a scene (validated before anything runs) run into
``OUT/points/<id>/`` by :func:`pipeline.run.run_scene`.  A finished point leaves ``point.json``
with its key, the content hash of its resolved scene, of every file the scene reads and of the
code (:func:`pipeline.run.scene_fingerprint`): a point whose key is unchanged is not run again,
so an interrupted sweep resumes where it stopped, and an edit of the base scene or of a file it
reads reruns every point it touches.  A point that fails is recorded with its error and its
traceback, the others go on, and it is retried on the next run; the command exits 1 while any
point has failed.  ``OUT/results.csv`` holds one row a point (its
parameters, outputs, status, error, wall time), and ``OUT/report.html`` / ``report.md``
with ``OUT/sweep.png`` the outputs against each swept parameter, in physical units, with
each point's error bar where its stage reports one.  Points run on a Dask cluster: a local
one by default (``--workers``), or ``--scheduler ADDRESS``.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import InputError
from pipeline.io import dumps_json, read_toml, write_text

DEFAULT_OUTPUTS = ("tau_v_Pa", "contact_fraction", "converged", "tau_mean_Pa")


@dataclass(frozen=True)
class Point:
    """One point of a sweep: its id, parameter values and the scene's data."""

    id: str
    values: dict
    data: dict
    base_path: str
    key: str = ""  # scene_fingerprint of the point's resolved scene


def _table_key(path: Path, where: str, k: str) -> tuple[str, str]:
    if not isinstance(k, str) or k.count(".") != 1:
        raise InputError(f"{path}: [{where}] key {k!r} must be TABLE.KEY, e.g. "
                         "\"contact.mean_pressure_Pa\"")
    table, key = k.split(".")
    return table, key


def load_sweep(path: str | Path, overrides: dict | None = None
               ) -> tuple[str, list[Point], tuple[str, ...]]:
    """Read a sweep file and validate every point's scene.

    Parameters
    ----------
    path
        The sweep file (TOML).
    overrides
        ``{"table.key": value}`` set in every point after the file's ``[sweep.set]`` (a
        caller's choice, e.g. the preset); part of each point's key.

    Raises
    ------
    InputError
        Missing tables or keys, a grid, zip or set key that is not ``table.key``, zip lists of
        unequal lengths, a key both swept and set, or a point whose scene is invalid (named with
        its values).
    """
    from pipeline.run import scene_fingerprint
    from pipeline.scene import scene_from_dict

    path = Path(path)
    doc = read_toml(path, "sweep file")
    sw = doc.get("sweep")
    if (not isinstance(sw, dict) or "base" not in sw
            or not isinstance(sw.get("grid", {}), dict) or not (sw.get("grid") or sw.get("zip"))):
        raise InputError(f"{path}: needs [sweep] with base = \"SCENE.toml\" and a [sweep.grid] "
                         "or a [sweep.zip]")
    sw.setdefault("grid", {})
    unknown = set(sw) - {"name", "base", "grid", "zip", "set", "outputs"}
    if unknown:
        raise InputError(f"{path}: [sweep] unknown key(s) {sorted(unknown)} (valid: name, base, "
                         "grid, zip, set, outputs)")
    zipped, fixed_file = sw.get("zip", {}), sw.get("set", {})
    if not isinstance(zipped, dict) or not isinstance(fixed_file, dict):
        raise InputError(f"{path}: [sweep.zip] and [sweep.set] must be tables of "
                         "\"TABLE.KEY\" = values")
    fixed = {**fixed_file, **(overrides or {})}
    base = (path.parent / sw["base"]).resolve()
    if not base.is_file():
        raise InputError(f"{path}: [sweep] base: scene file not found: {base}")
    base_data = read_toml(base, "the sweep's base scene")
    keys = list(sw["grid"])
    for where, t in (("sweep.grid", sw["grid"]), ("sweep.zip", zipped)):
        for k in t:
            _table_key(path, where, k)
            if not isinstance(t[k], list) or not t[k]:
                raise InputError(f"{path}: [{where}] {k!r} must be a non-empty list of values")
    for k in fixed:
        _table_key(path, "sweep.set", k)
    lengths = {k: len(v) for k, v in zipped.items()}
    if len(set(lengths.values())) > 1:
        raise InputError(f"{path}: [sweep.zip] lists vary together and need one length; got "
                         + ", ".join(f"{k}: {n}" for k, n in lengths.items()))
    both = (set(keys) & set(zipped)) | ((set(keys) | set(zipped)) & set(fixed_file))
    if both:
        raise InputError(f"{path}: key(s) {sorted(both)} both swept and set (give each once)")
    clash = (set(keys) | set(zipped)) & set(overrides or {})
    if clash:
        raise InputError(f"{path}: the sweep varies {sorted(clash)}, which the command sets "
                         "for every point (drop them from the sweep file or from the command)")
    axes = [[dict(zip(keys, combo, strict=True))
             for combo in itertools.product(*(sw["grid"][k] for k in keys))]]
    if zipped:
        n = next(iter(lengths.values()))
        axes.append([{k: v[i] for k, v in zipped.items()} for i in range(n)])
    points = []
    for parts in itertools.product(*axes):
        values = {k: v for part in parts for k, v in part.items()}
        data = copy.deepcopy(base_data)
        for k, v in {**values, **fixed}.items():
            table, key = k.split(".")
            data.setdefault(table, {})[key] = v
        try:
            scene = scene_from_dict(data, base)
        except InputError as exc:
            raise InputError(f"{path}: the point {values} is not a valid scene: {exc}") from None
        # the id names the swept values only; the key (below) covers what is set as well
        pid = hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:12]
        points.append(Point(pid, values, data, str(base), scene_fingerprint(scene)))
    outputs = tuple(sw.get("outputs", DEFAULT_OUTPUTS))
    return str(sw.get("name", path.stem)), points, outputs


def run_point(point: Point, out_dir: str) -> dict:
    """Run one point (in a worker); never raises: a failure is returned as its row."""
    from pipeline.run import run_scene
    from pipeline.scene import scene_from_dict

    folder = Path(out_dir) / "points" / point.id
    t0 = time.perf_counter()
    row = {"id": point.id, **point.values, "key": point.key}
    try:
        rec = run_scene(scene_from_dict(point.data, point.base_path), folder, progress=False,
                        report=False)
        summary = {}
        for st in rec.stages:
            summary.update({k: v for k, v in st["summary"].items()
                            if isinstance(v, int | float | bool | str)})
            # a stage's error estimate (the contact's τ_v error): the sweep's error bars
            summary.update({f"error_estimate.{k}": v for k, v in
                            (st["summary"].get("error_estimate") or {}).items()
                            if isinstance(v, int | float) and not isinstance(v, bool)})
        warnings = [f"{st['stage']}: {w}" for st in rec.stages
                    for w in st["summary"].get("warnings", [])]
        row.update({"status": "ok", "error": "", "traceback": "", "summary": summary,
                    "warnings": " | ".join(warnings)})
    except Exception as exc:  # noqa: BLE001 - a failing point is recorded, the sweep goes on
        row.update({"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                    "traceback": traceback.format_exc(), "summary": {}, "warnings": ""})
    row["wall_time_s"] = time.perf_counter() - t0
    folder.mkdir(parents=True, exist_ok=True)  # a point refused before any stage has none yet
    write_text(folder / "point.json", dumps_json(row))
    return row


def _client(scheduler: str | None, workers: int, processes: bool):
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    # no dashboard, and the scheduler's own HTTP server on a free port: with the default
    # 8787 a second sweep on the same machine warns (or fails, where warnings are errors)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                           dashboard_address=":0", scheduler_kwargs={"dashboard": False})
    return Client(cluster), cluster


def run_sweep(path: str | Path, out_dir: str | Path, scheduler: str | None = None,
              workers: int = 2, processes: bool = True,
              overrides: dict | None = None) -> list[dict]:
    """Run every point of a sweep not finished with its current key, on Dask; write
    results.csv and sweep.png.  The output folder is locked for the sweep's duration.
    ``overrides`` are set in every point (see :func:`load_sweep`)."""
    from pipeline.io import FolderLock

    name, points, outputs = load_sweep(path, overrides)
    out = Path(out_dir)
    with FolderLock(out, "sweep"):
        return _run_locked(name, points, outputs, out, scheduler, workers, processes)


def _finished(point: Point, out: Path) -> dict | None:
    """The record of a point that finished with its current key, else None (to run)."""
    done = out / "points" / point.id / "point.json"
    try:
        row = json.loads(done.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if row.get("status") != "ok" or row.get("key") != point.key:
        return None  # failed (retry) or stale (the scene or a file it reads changed)
    return row


def _run_locked(name: str, points: list[Point], outputs: tuple[str, ...], out: Path,
                scheduler: str | None, workers: int, processes: bool) -> list[dict]:
    import pandas as pd

    rows, todo = [], []
    for p in points:
        row = _finished(p, out)
        if row is not None:
            row["cached"] = True
            rows.append(row)
        else:
            todo.append(p)
    if todo:
        from dask.distributed import as_completed

        client, cluster = _client(scheduler, workers, processes)
        try:
            futures = client.map(run_point, todo, out_dir=str(out), pure=False)
            for fut in as_completed(futures):
                row = fut.result()
                row["cached"] = False
                rows.append(row)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    done = [r for r in rows if r["status"] == "ok"]
    known = set().union(*(r["summary"] for r in done)) if done else set()
    unknown = [o for o in outputs if done and o not in known]
    if unknown and tuple(outputs) != DEFAULT_OUTPUTS:  # the defaults cover every scene kind
        import difflib

        hints = {o: difflib.get_close_matches(o, sorted(known), n=1) for o in unknown}
        raise InputError(
            f"[sweep] outputs: {', '.join(repr(o) for o in unknown)} in no point's summary"
            + "".join(f" (did you mean {h[0]!r}?)" for h in hints.values() if h)
            + f"; the points are kept in {out / 'points'}, a rerun with the key fixed "
            "tabulates them at once")
    from pipeline.report.parameter_sweep import sd_column

    # each output's own sd or error beside it, where the points' summaries report one
    errors = [c for c in (sd_column(o, known) for o in outputs) if c and c not in outputs]
    flat = []
    for r in rows:
        f = {k: v for k, v in r.items() if k not in ("summary", "traceback")}
        f.update({o: r["summary"].get(o) for o in (*outputs, *errors)})
        flat.append(f)
    order = {p.id: i for i, p in enumerate(points)}
    flat.sort(key=lambda r: order[r["id"]])
    table = pd.DataFrame(flat)
    tmp = out / "results.csv.tmp"
    table.to_csv(tmp, index=False)
    tmp.replace(out / "results.csv")
    _report(table, list(points[0].values), list(outputs), out, name)
    return flat


def _report(table, params: list[str], outputs: list[str], out: Path, name: str) -> None:
    """sweep.png, report.html and report.md (:mod:`pipeline.report.parameter_sweep`),
    written beside results.csv each complete or not at all."""
    import shutil

    from pipeline.io import TMP_PREFIX
    from pipeline.report.parameter_sweep import write_sweep_report

    tmp = out / f"{TMP_PREFIX}report"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        write_sweep_report(table, params, outputs, name, lambda n: tmp / n)
        for f in sorted(tmp.iterdir()):
            f.replace(out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


__all__ = ["Point", "load_sweep", "run_point", "run_sweep"]
