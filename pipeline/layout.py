"""Where a run folder keeps what: the one object every writer and reader of a run asks.

A run folder ``DIR`` holds ``run.json`` (the record), ``.lock`` (held while a run writes),
one folder per stage (``DIR/<stage>/``, its outputs and ``stage.json``) and ``report/``.
:data:`STAGE_FILES` names each stage's outputs; :class:`RunLayout` turns names into paths, so
``run``, the command line, the report and ``compare`` cannot drift apart.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.errors import InputError

STAGE_FILES: dict[str, tuple[str, ...]] = {
    "synth": ("stack.tif", "reference.tif", "force_log.csv", "truth.npz", "synth.json"),
    "detect": ("markers.csv", "reference_markers.csv", "detect.json"),
    "displacement": ("displacement.npz", "samples.csv", "displacement.json"),
    "invert": ("stress.npz", "inversion.json"),
    "friction": ("friction.json",),
    "contact": ("contact.json", "contact.npz"),
}
EXPERIMENT_FILES = {"stack": "stack.tif", "reference": "reference.tif",
                    "force_log": "force_log.csv"}  # [inputs] key -> the synth stage's output


@dataclass(frozen=True)
class RunLayout:
    """The paths of one run folder.

    Parameters
    ----------
    root
        The run folder (``--out``).
    """

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def record(self) -> Path:
        """``run.json``: the resolved scene, versions, input hashes, per-stage summaries."""
        return self.root / "run.json"

    @property
    def lock(self) -> Path:
        """The lock a run holds while it writes (:class:`pipeline.io.FolderLock`)."""
        return self.root / ".lock"

    @property
    def report_dir(self) -> Path:
        return self.root / "report"

    @property
    def report_html(self) -> Path:
        return self.report_dir / "report.html"

    @property
    def report_md(self) -> Path:
        return self.report_dir / "report.md"

    def stage(self, name: str) -> Path:
        """A stage's folder."""
        if name not in STAGE_FILES:
            raise KeyError(f"no stage {name!r} (stages: {', '.join(STAGE_FILES)})")
        return self.root / name

    def stage_record(self, name: str) -> Path:
        """A stage's ``stage.json`` (cache key, output hashes, summary)."""
        return self.stage(name) / "stage.json"

    def file(self, stage: str, name: str) -> Path:
        """One of a stage's outputs, by its name in :data:`STAGE_FILES`."""
        if name not in STAGE_FILES[stage]:
            raise KeyError(f"stage {stage!r} writes no {name!r} "
                           f"(it writes {', '.join(STAGE_FILES[stage])})")
        return self.stage(stage) / name

    def outputs(self, stage: str) -> dict[str, Path]:
        """Every output of a stage, name → path."""
        return {n: self.stage(stage) / n for n in STAGE_FILES[stage]}

    def experiment_inputs(self, scene: Any) -> dict[str, Path]:
        """Stack, reference and force log of an imaging scene: the synth stage's outputs for
        a synthetic scene, else the scene's ``[inputs]`` (those it names)."""
        if scene.synth is not None:
            return {k: self.file("synth", f) for k, f in EXPERIMENT_FILES.items()}
        out = {k: scene.input_path(k) for k in EXPERIMENT_FILES}
        return {k: v for k, v in out.items() if v is not None}

    def recorded_inputs(self, record: Mapping[str, Any]) -> dict[str, Path]:
        """The same, from a finished run's ``run.json`` (no scene object needed)."""
        scene = record["scene"]
        if scene.get("synth"):
            return {k: self.file("synth", f) for k, f in EXPERIMENT_FILES.items()}
        base = Path(scene["path"]).parent
        given = scene.get("inputs") or {}
        return {k: (base / given[k]).resolve() for k in EXPERIMENT_FILES if given.get(k)}

    def read_record(self) -> dict[str, Any]:
        """``run.json``, parsed.

        Raises
        ------
        InputError
            The folder holds no readable run.json.
        """
        import json

        try:
            return json.loads(self.record.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputError(f"{self.root}: no run.json: not a run folder (run "
                             "`friction-pipeline run SCENE --out DIR` first)") from None
        except (OSError, ValueError) as exc:
            raise InputError(f"{self.record}: not a readable run record ({exc})") from None


__all__ = ["EXPERIMENT_FILES", "STAGE_FILES", "RunLayout"]
