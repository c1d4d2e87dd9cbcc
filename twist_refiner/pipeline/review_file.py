# SPDX-License-Identifier: GPL-3.0-or-later
"""A review file: the decisions a person took on a run's report, for the next run (`--review`).

In the panel an animator accepts a row held for review or ignores one; a pipeline writes the same
decisions in a JSON file, each naming the file, the bone (the chain's parent, as the report's
intervals do), the frames and "accept" or "ignore", and the batch and the console command take
them. Without Blender: the parser checks the file before any input is read, and each file's run
says which decisions it could not carry out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from ..core import outcome
from ..core.decisions import Decisions
from . import files

DECISIONS = ("accept", "ignore")
MET = {"accept": ("corrected", "blended", "to_correct"), "ignore": ("ignored",)}
"""The report statuses that show a decision was carried out."""


class ReviewFileError(ValueError):
    """The review file cannot be used; the message says which entry and why."""


@dataclass(frozen=True)
class Entry:
    """One decision: the frames (inclusive) of `bone`'s interval in `file` (any armature, or `object`)."""

    file: str
    bone: str
    first_frame: int
    last_frame: int
    decision: str
    object: str | None = None

    def to_json(self) -> dict:
        return asdict(self)

    @property
    def where(self) -> str:
        return f"{self.bone} {self.first_frame}-{self.last_frame}"


def load(path: str) -> tuple[Entry, ...]:
    """The entries of a review file: a list (or {"review": list}) of {file, bone, first_frame,
    last_frame, decision[, object]}; `file` paths relative to the current folder, as inputs are."""
    try:
        data = files.json_list(path, "review", "decisions")
    except ValueError as exc:
        raise ReviewFileError(str(exc)) from None
    entries = [_entry(path, i, item) for i, item in enumerate(data)]
    _refuse_conflicts(path, entries)
    return tuple(entries)


def _entry(path: str, i: int, item) -> Entry:
    where = f"{path}: decision {i + 1}"
    if not isinstance(item, dict):
        raise ReviewFileError(f"{where}: expected an object with file, bone, first_frame, last_frame, decision")
    for key in ("file", "bone"):
        if not isinstance(item.get(key), str) or not item[key]:
            raise ReviewFileError(f'{where}: "{key}" must be a non-empty string')
    frames = [item.get(key) for key in ("first_frame", "last_frame")]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in frames):
        raise ReviewFileError(f'{where}: "first_frame" and "last_frame" must be whole frame numbers')
    if frames[0] > frames[1]:
        raise ReviewFileError(f"{where}: first_frame {frames[0]} is after last_frame {frames[1]}")
    if item.get("decision") not in DECISIONS:
        raise ReviewFileError(f'{where}: "decision" must be "accept" or "ignore", not {item.get("decision")!r}')
    obj = item.get("object")
    if obj is not None and not isinstance(obj, str):
        raise ReviewFileError(f'{where}: "object" must be an armature name')
    unknown = sorted(set(item) - {"file", "bone", "first_frame", "last_frame", "decision", "object"})
    if unknown:
        raise ReviewFileError(f"{where}: unknown key {unknown[0]!r}")
    return Entry(str(Path(item["file"]).resolve()), item["bone"], frames[0], frames[1], item["decision"], obj)


def _refuse_conflicts(path: str, entries: list[Entry]) -> None:
    """Overlapping frames of one bone both accepted and ignored: which one is meant cannot be told."""
    for k, a in enumerate(entries):
        for b in entries[k + 1 :]:
            same = (a.file, a.bone) == (b.file, b.bone) and (
                a.object is None or b.object is None or a.object == b.object
            )
            if same and a.decision != b.decision and a.first_frame <= b.last_frame and b.first_frame <= a.last_frame:
                raise ReviewFileError(f"{path}: {a.where} of {a.file} is both accepted and ignored")


def from_json(data: list[dict]) -> tuple[Entry, ...]:
    return tuple(Entry(**item) for item in data)


def not_among_inputs(entries: tuple[Entry, ...], inputs: list[str]) -> str | None:
    """The first entry's file that no input of the run is, as a message, or None."""
    taken = {str(Path(p).resolve()) for p in inputs}
    for entry in entries:
        if entry.file not in taken:
            return f"{entry.file} ({entry.where}) is not among the inputs"
    return None


def for_armature(entries: tuple[Entry, ...], file: str, obj: str) -> tuple[Entry, ...]:
    """The entries that apply to armature `obj` of input `file`."""
    path = str(Path(file).resolve())
    return tuple(e for e in entries if e.file == path and e.object in (None, obj))


def decisions(entries: tuple[Entry, ...]) -> Decisions:
    """The engine-side frame ranges of one armature's entries."""
    out = Decisions()
    for entry in entries:
        ranges = out.accept if entry.decision == "accept" else out.ignore
        ranges.setdefault(entry.bone, []).append((entry.first_frame, entry.last_frame))
    return out


def unmet(entries: tuple[Entry, ...], intervals) -> list[str]:
    """What the run could not do of the entries, one line each: no interval at the frames, or one
    the engine cannot correct (`outcome.ACCEPTABLE` lists what a review may accept). `intervals`:
    the armature's report rows (`report.IntervalRecord`)."""
    lines = []
    for entry in entries:
        hits = [
            iv
            for iv in intervals
            if iv.bone == entry.bone and iv.first_frame <= entry.last_frame and iv.last_frame >= entry.first_frame
        ]
        if any(iv.status in MET[entry.decision] for iv in hits):
            continue
        if not hits:
            lines.append(f"review: no interval of {entry.where} to {entry.decision}")
            continue
        status = hits[0].status
        if entry.decision == "accept":
            lines.append(f"review: {outcome.not_acceptable(entry.where, status)}")
        else:
            lines.append(f"review: {entry.where} ({outcome.STATUS_LABELS.get(status, status)}) was not ignored")
    return lines
