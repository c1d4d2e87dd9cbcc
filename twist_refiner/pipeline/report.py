# SPDX-License-Identifier: GPL-3.0-or-later
"""The report's JSON schema: one record per file, the run's summary, and the chain and
interval entries inside them.

One module for the schema, without Blender, so the batch's `--report`, a worker's partial
report and an export of the panel's results write the same fields. `FileRecord` is what the
per-file job fills in; `to_json`/`from_json` are the only places that know the JSON keys.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.chains import Chain
from ..core.text import plural

TOOL = "twist_refiner batch"
STATUSES = ("ok", "error", "skipped")


def chain_to_json(chain: Chain) -> dict:
    """A chain as the report and --chains files write it: its form ("direct" or "hinge") for the
    reader, who cannot tell which one detection took; `middle` only for a chain across a hinge, `above`
    only for a parent read with the bones above it in its split limb segment."""
    out = {"parent": chain.parent, "child": chain.child, "grandchild": chain.grandchild, "form": chain.form}
    if chain.middle:
        out["middle"] = list(chain.middle)
    if chain.above:
        out["above"] = list(chain.above)
    return out


def chain_from_json(data: dict) -> Chain:
    return Chain(
        data["parent"],
        data["child"],
        data.get("grandchild") or None,
        tuple(data.get("middle") or ()),
        tuple(data.get("above") or ()),
    )


@dataclass(frozen=True)
class IntervalRecord:
    """One flagged interval of a chain, in scene frames (inclusive); peak in degrees.

    `status` is a key of `core.outcome.STATUS_LABELS` (what was done with it), `reason` why."""

    bone: str
    child: str
    first_frame: int
    last_frame: int
    peak: float
    confidence: float
    corrected: bool
    status: str = ""
    reason: str = ""

    @classmethod
    def from_interval(cls, iv: Any) -> IntervalRecord:
        """From a `results.FrameInterval` (or anything with its fields; status in any case)."""
        return cls(
            iv.bone,
            iv.child,
            int(iv.frame_start),
            int(iv.frame_end),
            round(float(iv.peak), 3),
            round(float(iv.confidence), 3),
            bool(iv.corrected),
            str(iv.status).lower(),
            iv.reason,
        )

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> IntervalRecord:
        return cls(**data)


@dataclass
class ArmatureRecord:
    """One armature of a file: its chains and what refining it gave, or why it was skipped."""

    object: str
    action: str
    frame_range: list[float]
    chains: list[Chain] = field(default_factory=list)
    skipped: str | None = None
    intervals: list[IntervalRecord] | None = None
    bones_changed: list[str] | None = None
    message: str | None = None

    def to_json(self) -> dict:
        out: dict[str, Any] = {
            "object": self.object,
            "action": self.action,
            "frame_range": list(self.frame_range),
            "chains": [chain_to_json(c) for c in self.chains],
        }
        if self.skipped is not None:
            out["skipped"] = self.skipped
        if self.intervals is not None:
            out["intervals"] = [iv.to_json() for iv in self.intervals]
            out["bones_changed"] = list(self.bones_changed or [])
            out["message"] = self.message
        return out

    @classmethod
    def from_json(cls, data: dict) -> ArmatureRecord:
        intervals = data.get("intervals")
        return cls(
            data["object"],
            data["action"],
            list(data["frame_range"]),
            [chain_from_json(c) for c in data["chains"]],
            data.get("skipped"),
            None if intervals is None else [IntervalRecord.from_json(iv) for iv in intervals],
            data.get("bones_changed"),
            data.get("message"),
        )


@dataclass
class Counts:
    """What a file's run found and changed; all zero unless it was written (or checked)."""

    armatures: int = 0
    chains: int = 0
    intervals: int = 0
    corrected: int = 0
    bones_flagged: int = 0
    bones_changed: int = 0
    frames: int = 0


@dataclass
class Seconds:
    """Where a file's time went (the JSON key of `import_` is "import")."""

    import_: float = 0.0
    engine: float = 0.0
    export: float = 0.0
    total: float = 0.0

    def to_json(self) -> dict:
        return {"import": self.import_, "engine": self.engine, "export": self.export, "total": self.total}

    @classmethod
    def from_json(cls, data: dict) -> Seconds:
        return cls(data["import"], data["engine"], data["export"], data["total"])


SECONDS_KEYS = ("import", "engine", "export", "total")


@dataclass
class FileRecord:
    """The report entry of one input file."""

    input: str
    format: str | None
    output: str | None = None
    status: str = "error"
    error: str | None = None
    armatures: list[ArmatureRecord] = field(default_factory=list)
    intervals: list[IntervalRecord] = field(default_factory=list)
    counts: Counts = field(default_factory=Counts)
    seconds: Seconds = field(default_factory=Seconds)
    warnings: list[str] = field(default_factory=list)
    traceback: str | None = None

    @classmethod
    def failed(cls, input: str, format: str | None, error: str) -> FileRecord:
        """A file refused before any work (or whose worker died), with the reason."""
        return cls(input, format, error=error)

    @classmethod
    def interrupted(cls, input: str, format: str | None) -> FileRecord:
        """A file the run did not get to finish because it was interrupted."""
        return cls(input, format, status="interrupted", error="the run was interrupted before this file was done")

    def nothing_written(self) -> None:
        """A file that failed after refining: nothing it found was written, so nothing is
        reported as corrected or changed (the intervals stay, as found)."""
        self.output = None
        self.counts.corrected = self.counts.bones_changed = 0
        self.intervals = [dataclasses.replace(iv, corrected=False) for iv in self.intervals]
        for entry in self.armatures:
            if entry.intervals is not None:
                entry.intervals = [dataclasses.replace(iv, corrected=False) for iv in entry.intervals]
                entry.bones_changed = []

    def to_json(self) -> dict:
        out = {
            "input": self.input,
            "output": self.output,
            "format": self.format,
            "status": self.status,
            "error": self.error,
            "armatures": [a.to_json() for a in self.armatures],
            "intervals": [iv.to_json() for iv in self.intervals],
            "counts": dataclasses.asdict(self.counts),
            "seconds": self.seconds.to_json(),
            "warnings": list(self.warnings),
        }
        if self.traceback is not None:
            out["traceback"] = self.traceback
        return out

    @classmethod
    def from_json(cls, data: dict) -> FileRecord:
        return cls(
            data["input"],
            data["format"],
            data["output"],
            data["status"],
            data["error"],
            [ArmatureRecord.from_json(a) for a in data["armatures"]],
            [IntervalRecord.from_json(iv) for iv in data["intervals"]],
            Counts(**data["counts"]),
            Seconds.from_json(data["seconds"]),
            list(data["warnings"]),
            data.get("traceback"),
        )


CSV_FIELDS = ("input", "object", "action", *(f.name for f in dataclasses.fields(IntervalRecord)), "form")
"""Columns of the CSV form of a report: one row per interval, with its file, object, action and
the form of its chain ("direct" or "hinge", "" when the chain is not in the armature's list)."""


def csv_rows(records: list[FileRecord]) -> list[dict]:
    """The report's intervals as CSV rows (see CSV_FIELDS), armature by armature."""
    return [
        {"input": record.input, "object": armature.object, "action": armature.action, **iv.to_json(), "form": form}
        for record in records
        for armature in record.armatures
        for iv, form in _with_forms(armature)
    ]


def _with_forms(armature: ArmatureRecord) -> list[tuple[IntervalRecord, str]]:
    """Each interval of the armature with its chain's form, found by (parent, child)."""
    forms = {(c.parent, c.child): c.form for c in armature.chains or []}
    return [(iv, forms.get((iv.bone, iv.child), "")) for iv in armature.intervals or []]


def progress_line(done: int, total: int, record: FileRecord) -> str:
    """The line printed as each file finishes."""
    name = Path(record.input).name
    if record.status == "error":
        return f"[{done}/{total}] {name}: ERROR: {record.error}"
    if record.status == "skipped":
        return f"[{done}/{total}] {name}: skipped: {record.error}"
    c = record.counts
    what = f"{plural(c.intervals, 'interval')} on {plural(c.bones_flagged, 'bone')}"
    if record.warnings:  # a decision of the review not carried out, a chain left out: the report says which
        what += f", {plural(len(record.warnings), 'warning')}"
    if record.output is None:
        what += " (detect only)"
    return f"[{done}/{total}] {name}: {what} ({record.seconds.total:.1f} s)"


def summarize(records: list[FileRecord], wall: float, interrupted: bool = False) -> dict:
    """The run's totals; rates over the wall-clock time of the whole run. Corrections count
    only from files that were written."""
    ok = [r for r in records if r.status == "ok"]
    frames = sum(r.counts.frames for r in ok)
    per_file = [r.seconds.to_json() for r in records]
    return {
        "files": len(records),
        "ok": len(ok),
        "error": sum(r.status == "error" for r in records),
        "skipped": sum(r.status == "skipped" for r in records),
        "interrupted": interrupted,
        "intervals": sum(r.counts.intervals for r in records),
        "corrected": sum(r.counts.corrected for r in ok),
        "frames": frames,
        "seconds": {k: round(sum(s[k] for s in per_file), 3) for k in SECONDS_KEYS},
        "wall_seconds": round(wall, 3),
        "files_per_second": round(len(records) / wall, 3) if wall > 0 else None,
        "frames_per_second": round(frames / wall, 1) if wall > 0 else None,
    }


def done_line(summary: dict, wall: float, report_path: str | None) -> str:
    """The last line of a run."""
    s = summary
    word = "Interrupted" if s["interrupted"] else "Done"
    return (
        f"{word}: {s['ok']} ok, {s['error']} failed, {s['skipped']} skipped of {s['files']} file(s); "
        f"{s['intervals']} interval(s) flagged, {s['corrected']} corrected; "
        f"{s['frames']} frames in {wall:.1f} s ({s['files_per_second']} files/s, {s['frames_per_second']} frames/s)"
        + (f"; report: {report_path}" if report_path else "")
    )


def run_report(blender: str | None, settings: dict, records: list[FileRecord], summary: dict) -> dict:
    """The whole `--report` document (`blender` is None for the console command without Blender)."""
    return {
        "tool": TOOL,
        "blender": blender,
        "settings": settings,
        "files": [r.to_json() for r in records],
        "summary": summary,
    }
