# SPDX-License-Identifier: GPL-3.0-or-later
"""Export the results list to JSON or CSV, in the batch report's schema (`pipeline.report`).

The JSON file is a whole batch report with one file entry (the .blend) and one armature, so a
pipeline reads a panel export and a batch report with the same code; the CSV file has one row
per interval with the report's interval fields (`report.CSV_FIELDS`).
"""

from __future__ import annotations

import csv
import dataclasses
import os
from pathlib import Path

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from . import checks, original, refine, results
from .pipeline import files, report

FORMATS = (("JSON", "JSON", "The batch report's JSON document"), ("CSV", "CSV", "One row per interval"))


def _interval(item) -> results.FrameInterval:
    """A stored row for the report; a row ignored since the run is reported as ignored."""
    interval = results.as_frame_interval(item)
    if item.state == "IGNORED" and not item.applied:
        return dataclasses.replace(interval, status="ignored", reason="ignored in the review: left as it is")
    return interval


def file_record(obj: bpy.types.Object, action: bpy.types.Action) -> report.FileRecord:
    """The stored results of `obj`'s action as one file entry of a batch report."""
    res = action.twist_refiner_results
    intervals = [report.IntervalRecord.from_interval(_interval(item)) for item in res.intervals]
    changed = sorted({n for iv in intervals if iv.corrected for n in (iv.bone, iv.child)})
    chains = refine.run_chains(obj, bpy.context.scene)
    entry = report.ArmatureRecord(
        obj.name, action.name, [float(v) for v in action.frame_range], chains, None, intervals, changed, res.summary
    )
    first, last = action.frame_range
    counts = report.Counts(
        armatures=1,
        chains=len(chains),
        intervals=len(intervals),
        corrected=sum(iv.corrected for iv in intervals),
        bones_flagged=len({iv.bone for iv in intervals}),
        bones_changed=len(changed),
        frames=round(last - first) + 1,
    )
    warnings = [f'"{obj.name}": {w}' for w in res.warnings.splitlines() if w]
    return report.FileRecord(
        bpy.data.filepath, "blend", None, "ok", None, [entry], intervals, counts, warnings=warnings
    )


def document(obj: bpy.types.Object, action: bpy.types.Action) -> dict:
    """The whole report document of the results, as `--report` writes it."""
    res = action.twist_refiner_results
    record = file_record(obj, action)
    settings = {
        "threshold": res.threshold,
        "estimator": res.estimator,
        "detect_only": res.detect_only,
        "source": "panel export",
    }
    return report.run_report(bpy.app.version_string, settings, [record], report.summarize([record], 0.0))


def write_csv(path: Path, record: report.FileRecord) -> None:
    """The intervals as CSV, written to a temp file and renamed (no partial file on failure)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with files.temp_output(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=report.CSV_FIELDS)
            writer.writeheader()
            writer.writerows(report.csv_rows([record]))
        os.replace(tmp, path)


class ANIM_OT_twist_results_export(bpy.types.Operator, ExportHelper):
    """Save the results list to a JSON file (the batch report's schema) or a CSV file (one row per interval)"""

    bl_idname = "anim.twist_results_export"
    bl_label = "Export Twist Results"
    bl_options = {"REGISTER"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json;*.csv", options={"HIDDEN"}, description="Files shown")
    file_format: EnumProperty(name="Format", description="JSON report or CSV table", items=FORMATS, default="JSON")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return checks.poll(cls, checks.results_problem(context))

    def check(self, context: bpy.types.Context) -> bool:
        """Follow the chosen format with the file's extension."""
        self.filename_ext = "." + self.file_format.lower()
        return super().check(context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        action = original.results_action(obj)
        path = Path(bpy.path.abspath(self.filepath))
        if path.suffix.lower() not in (".json", ".csv"):
            path = path.with_suffix("." + self.file_format.lower())
        try:
            if path.suffix.lower() == ".csv":
                write_csv(path, file_record(obj, action))
            else:
                files.write_json_atomic(path, document(obj, action))
        except OSError as exc:
            self.report({"ERROR"}, f"Could not write {path}: {exc.strerror or exc}")
            return {"CANCELLED"}
        count = len(action.twist_refiner_results.intervals)
        self.report({"INFO"}, f"Exported {report.plural(count, 'interval')} to {path}")
        return {"FINISHED"}


_classes = (ANIM_OT_twist_results_export,)
register, unregister = bpy.utils.register_classes_factory(_classes)
