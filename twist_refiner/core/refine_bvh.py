# SPDX-License-Identifier: GPL-3.0-or-later
"""Refine a BVH clip without Blender: the same engine call, on the same rotations, as through Blender.

`refine_bvh` builds the armature Blender's importer would make (`bvh_import`), runs
`engine.refine_chains` on the chain bones' pose rotations exactly as `refine.refine_object`
does on the imported action, and maps the corrected rotations back into the file's own text
(`bvh.apply_pose_changes`, then `bvh.dumps`, which rewrites only the changed values). Frames are
numbered from 1, where Blender's importer puts the file's first frame, so the intervals read
the same on both paths. The checks and messages are the ones `refine_object` gives.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import bvh as B
from . import decisions, engine, outcome, rate_advice
from . import quaternion as Q
from .bvh_import import ImportedRig, chain_geometry, import_rig, pose_rotations
from .chain_forms import choose_forms
from .chains import ALL_SPAN_ROTATING, Chain, detect_chains, skip_note, without_rotating_between
from .text import plural

FIRST_FRAME = 1
"""Blender's importer keys the file's first frame on frame 1 (its default frame_start)."""


class RefineError(ValueError):
    """The clip cannot be refined as asked; the message is for the user."""


@dataclass(frozen=True)
class FrameInterval:
    """A flagged interval of one chain in frame numbers (inclusive)."""

    bone: str
    child: str
    frame_start: int
    frame_end: int
    peak: float
    confidence: float
    corrected: bool
    status: str = ""
    """A key of core.outcome.STATUS_LABELS ("" for "corrected" or "to_correct" by `corrected`)."""
    reason: str = ""
    form: str = "direct"
    """The chain's form (`Chain.form`): a "hinge" row's twist is read across the bones between."""


@dataclass
class BVHRefinement:
    """What `refine_bvh` did: intervals per chain, the bones it changed and the refined clip."""

    chains: list[Chain]
    intervals: dict[Chain, list[FrameInterval]]
    bones_changed: list[str]
    message: str
    clip: B.BVH | None  # the refined copy (None with detect_only), its text kept from the input
    columns: list[int] = field(default_factory=list)  # motion columns rewritten
    original: B.BVH | None = field(default=None, repr=False)  # the input, as parsed
    warnings: list[str] = field(default_factory=list)

    @property
    def text(self) -> str | None:
        """The refined file: the input's text with only the changed values rewritten."""
        return None if self.clip is None else B.dumps(self.clip, self.columns, original=self.original)


def summary_message(
    intervals: list[FrameInterval], chains: list[Chain], bones_changed: list[str], seconds: float, detect_only: bool
) -> tuple[str, float]:
    """The one-line summary of a run, as the operator reports it and the batch records it, and the
    largest offset it corrected (or found). It names the chains that ran across a hinge: which
    form a limb took is decided per clip, and it changes what can be found."""
    chain_count = len(chains)
    applied = [iv for iv in intervals if iv.corrected] if not detect_only else []
    shown = applied if not detect_only else intervals
    largest = max((abs(iv.peak) for iv in shown), default=0.0)
    if not intervals:
        message = f"No twist errors found on {plural(chain_count, 'chain')}, {seconds:.2f} s"
    elif detect_only:
        bones = len({iv.bone for iv in intervals})
        message = (
            f"Found {plural(len(intervals), 'interval')} on {plural(bones, 'bone')}, "
            f"largest {largest:.0f}°, {seconds:.2f} s; nothing was changed"
        )
    else:
        message = (
            f"Refined {plural(len(applied), 'interval')} on {plural(len(bones_changed), 'bone')}, "
            f"largest {largest:.0f}°, {seconds:.2f} s"
        )
    return message + _left_alone(intervals, detect_only) + _across_hinges(chains), largest


def _across_hinges(chains: list[Chain]) -> str:
    """ "; 2 of 10 chains across a hinge (RightArm, LeftArm)", or "" when every chain is direct."""
    parents = [c.parent for c in chains if c.middle]
    if not parents:
        return ""
    return f"; {len(parents)} of {plural(len(chains), 'chain')} across a hinge ({', '.join(parents)})"


def _left_alone(intervals: list[FrameInterval], detect_only: bool) -> str:
    """ "; 2 left as they were: 1 ignored, 1 too long to correct", or "" if none was."""
    counts: dict[str, int] = {}
    for iv in intervals:
        if iv.status != ("to_correct" if detect_only else "corrected"):
            counts[iv.status] = counts.get(iv.status, 0) + 1
    if not counts:
        return ""
    parts = [f"{n} {outcome.STATUS_PHRASES[status]}" for status, n in sorted(counts.items())]
    verb = "will be left as they are" if detect_only else "left as they were"
    return f"; {plural(sum(counts.values()), 'interval')} {verb}: " + ", ".join(parts)


def detected_chains(clip: B.BVH, rig: ImportedRig | None = None) -> list[Chain]:
    """The chains automatic detection allows on the armature the importer would make: both forms
    of each limb with a hinge, in processing order; `refine_bvh` keeps the one the data support."""
    rig = rig or import_rig(clip)
    if rig.derived.candidates is None:
        rig.derived.candidates = detect_chains(rig.bone_records()).with_hinges()
    return list(rig.derived.candidates)


def _geometry(rig: ImportedRig, chain: Chain) -> engine.ChainGeometry:
    """The chain's rest geometry, made once per rig; ValueError with the reason when its bones cannot give one."""
    made = rig.derived.geometries
    if chain not in made:
        made[chain] = chain_geometry(rig, chain)
    return made[chain]


def _usable(clip: B.BVH, rig: ImportedRig, chains: list[Chain], name: str, warnings: list[str]):
    """The chains that can be refined and their geometry; each one left out is said why, in the
    words `refine.refine_object` uses. Raises RefineError when none is left."""
    geometries = {}
    for chain in chains:
        try:
            geometries[chain] = _geometry(rig, chain)
        except ValueError as exc:
            warnings.append(skip_note(chain, str(exc)))
    chains = [c for c in chains if c in geometries]

    def rotates(i: int) -> bool:
        return any(c.lower().endswith("rotation") for c in clip.joints[i].channels)

    used = [c for c in chains if rotates(rig.index(c.parent)) and rotates(rig.index(c.child))]
    if not used:
        if chains:
            names = ", ".join(sorted({n for c in chains for n in (c.parent, c.child)}))
            raise RefineError(f'Action "{name}" has no rotation curves on the chain bones ({names})')
        raise RefineError(f'None of the chains of "{name}" can be refined: ' + "; ".join(warnings))
    if len(used) < len(chains):
        names = ", ".join(f"{c.parent} > {c.child}" for c in chains if c not in used)
        warnings.append(f"Skipped chains without rotation keys: {names}")
    kept = without_rotating_between(used, rig.parent_of, lambda name: rotates(rig.index(name)), warnings.append)
    if not kept:
        raise RefineError(ALL_SPAN_ROTATING)
    return kept, {c: geometries[c] for c in kept}


def frame_intervals(
    results: dict[Chain, engine.ChainResult],
    detect_only: bool,
    bounds: outcome.Limits,
    frames: np.ndarray,
    kept: dict[Chain, np.ndarray] | None = None,
    partial: dict | None = None,
) -> dict[Chain, list[FrameInterval]]:
    """Chain -> the engine's intervals in frame numbers, each with its outcome; both paths use it.

    frames[i] is sample i's frame; kept[chain] marks the samples the user did not ignore (None:
    nothing ignored); partial maps (chain, index) to an outcome already decided (a blend).
    """
    partial = partial or {}
    out = {}
    for chain, result in results.items():
        mask = None if kept is None else kept[chain]
        rows = []
        for k, iv in enumerate(result.intervals):
            ignored = mask is not None and not mask[iv.first : iv.last + 1].all()
            what = partial.get((chain, k)) or outcome.classify(
                iv.first,
                iv.held,
                ignored=ignored,
                detect_only=detect_only,
                limits=bounds,
                confidence=iv.confidence,
                peak=iv.peak,
                frames=round(float(frames[iv.last])) - round(float(frames[iv.first])) + 1,
            )
            if iv.accepted and iv.corrected and not ignored:
                what = outcome.accepted(what)
            rows.append(
                FrameInterval(
                    chain.parent,
                    chain.child,
                    round(float(frames[iv.first])),
                    round(float(frames[iv.last])),
                    iv.peak,
                    iv.confidence,
                    iv.corrected and not ignored,
                    what.status,
                    what.reason,
                    chain.form,
                )
            )
        out[chain] = rows
    return out


def refine_bvh(
    clip: B.BVH,
    settings: engine.RefineSettings | None = None,
    *,
    chains: list[Chain] | None = None,
    detect_only: bool = False,
    name: str = "clip",
    rig: ImportedRig | None = None,
    candidates: list[Chain] | None = None,
    review: decisions.Decisions | None = None,
) -> BVHRefinement:
    """Detect (and unless `detect_only`, remove) twist errors in `clip`; `clip` itself is not changed.

    settings: None for the defaults. chains: None for automatic detection, each limb with a
    hinge taking the form this clip's rotations support (`chain_forms`). name: what the
    messages call the armature (the importer names it after the file). rig: `import_rig(clip)` and
    candidates: `detected_chains(clip, rig)`, if the caller has made them already. review: frame
    ranges accepted and ignored per chain parent bone (a review file's, `pipeline.review_file`). Raises RefineError (or
    bvh.BVHError for a joint without three rotation channels) with a message for the user.
    """
    t0 = time.perf_counter()
    settings = settings or engine.RefineSettings()
    rig = rig or import_rig(clip)
    automatic = chains is None
    chains = list(chains if not automatic else candidates if candidates is not None else detected_chains(clip, rig))
    if not chains:
        raise RefineError(f'No joint chains found on "{name}"; give the chains')
    warnings: list[str] = []
    used, geometries = _usable(clip, rig, chains, name, warnings)
    if clip.frame_count < 3:
        raise RefineError(
            f"The chain bones have {clip.frame_count} keyed frame(s) in the action; refining needs at least 3"
        )
    bones = list(dict.fromkeys(n for c in used for n in c.reads))
    rotations = dict(zip(bones, pose_rotations(clip, rig, [rig.index(n) for n in bones]), strict=True))
    if automatic:
        used = choose_forms(used, geometries, rotations).chains
    fps = clip.fps
    timeline = np.arange(clip.frame_count) + FIRST_FRAME
    review = review or decisions.Decisions()
    reviewed = decisions.engine_ranges(
        used, timeline, lambda c: review.ignore.get(c.parent, []), lambda c: review.accept.get(c.parent, [])
    )
    try:
        current, results = engine.refine_chains(
            rotations, used, geometries, fps=fps, settings=settings, keep=reviewed.keep, accept=reviewed.accept
        )
    except ValueError as exc:
        raise RefineError(str(exc)) from None
    bounds = outcome.Limits(
        clip.frame_count,
        max(1, round(settings.max_interval * fps)),
        settings.max_interval,
        fps,
        False,
        settings.min_confidence,
    )
    kept = decisions.kept_samples(reviewed.keep, results, clip.frame_count)
    intervals = frame_intervals(results, detect_only, bounds, timeline, kept)
    too_long = rate_advice.too_long_count(results, bounds)
    if too_long:  # the rate is the file's own Frame Time: no other rate to try
        warnings.append(rate_advice.advice_at_file_rate(too_long, bounds))
    changed = [] if detect_only else [n for n in bones if Q.moved(current[n], rotations[n]).any()]
    out = None
    columns: list[int] = []
    if not detect_only:
        out = B.BVH(clip.joints, clip.frame_time, clip.motion.copy(), clip.source)
        changes = [B.PoseChange(i, rig.rest[i], rotations[b], current[b]) for b in changed for i in [rig.index(b)]]
        B.apply_pose_changes(out, changes)
        columns = [c for change in changes for c in out.rotation_columns(change.index)]
    flat = [iv for ivs in intervals.values() for iv in ivs]
    message, _largest = summary_message(flat, used, changed, time.perf_counter() - t0, detect_only)
    return BVHRefinement(used, intervals, changed, message, out, columns, clip, warnings)
