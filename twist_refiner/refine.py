# SPDX-License-Identifier: GPL-3.0-or-later
"""Refine one armature's assigned action in place: the Blender-side job shared by the
operator and the batch.

Order matters for the user's data: validate everything, read every key, run the engine,
plan every write, and only then write, all or nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import action_data, anim_io, original, results, rig, rig_chains
from .core import blend, engine, outcome, rate_advice
from .core.chains import Chain

FRAME_RANGES = ("ACTION", "SCENE", "PREVIEW")


class RefineError(Exception):
    """The object cannot be refined as asked; nothing was changed. The message is for the user."""


@dataclass
class RefineSummary:
    """What a run did. intervals are per chain, in scene frames."""

    intervals: dict[Chain, list[results.FrameInterval]]
    bones_changed: list[str]
    largest: float
    seconds: float
    message: str
    detect_only: bool = False
    warnings: list[str] = field(default_factory=list)


def _frame_limits(scene: bpy.types.Scene, frame_range: str) -> tuple[float, float] | None:
    if frame_range == "ACTION":
        return None
    if frame_range == "PREVIEW" and scene.use_preview_range:
        return float(scene.frame_preview_start), float(scene.frame_preview_end)
    if frame_range in ("SCENE", "PREVIEW"):
        return float(scene.frame_start), float(scene.frame_end)
    raise RefineError(f"Unknown frame range {frame_range!r}; use one of {', '.join(FRAME_RANGES)}")


def _sample_ranges(timeline: np.ndarray, frame_ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Scene frame ranges -> inclusive sample index ranges on `timeline`."""
    out = []
    for start, end in frame_ranges:
        first = int(np.searchsorted(timeline, start - 0.5))
        last = int(np.searchsorted(timeline, end + 0.5)) - 1
        if last >= first:
            out.append((first, last))
    return out


def _complement(samples: int, ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The sample ranges of 0..samples-1 not covered by `ranges` (inclusive pairs)."""
    out, start = [], 0
    for first, last in sorted(ranges):
        if first > start:
            out.append((start, first - 1))
        start = max(start, last + 1)
    if start < samples:
        out.append((start, samples - 1))
    return out


def _partial_corrections(chain_results, timeline: np.ndarray, action, min_confidence: float, detect_only: bool):
    """Where less than the whole offset is removed: below `min_confidence` none, and where the
    stored review gives an interval a Strength below 1, that share. Returns (chain -> spans for
    `blend.weights`, (chain, interval index) -> its outcome)."""
    stored = results.strengths(action)
    spacing = float(np.median(np.diff(timeline))) if len(timeline) > 1 else 1.0
    spans: dict[Chain, list[blend.Span]] = {}
    partial: dict[tuple[Chain, int], outcome.Outcome] = {}
    for chain, result in chain_results.items():
        for k, iv in enumerate(result.intervals):
            if not iv.corrected:
                continue
            if iv.confidence < min_confidence:
                spans.setdefault(chain, []).append(blend.Span(iv.first, iv.last, 0.0))
                partial[(chain, k)] = outcome.Outcome(
                    "low_confidence",
                    f"confidence {iv.confidence:.2f} is below Minimum Confidence {min_confidence:.2f}: left as it is",
                )
                continue
            first, last = float(timeline[iv.first]), float(timeline[iv.last])
            share = next(
                (
                    (strength, ease)
                    for start, end, strength, ease in stored.get((chain.parent, chain.child), [])
                    if start <= last and first <= end
                ),
                None,
            )
            if share is not None:
                strength, ease = share
                spans.setdefault(chain, []).append(blend.Span(iv.first, iv.last, strength, round(ease / spacing)))
                verb = "will be corrected" if detect_only else "corrected"
                partial[(chain, k)] = outcome.Outcome(
                    "to_correct" if detect_only else "blended",
                    f"{verb} at {strength:.0%} strength, easing over {ease} frame(s) at each edge",
                )
    return spans, partial


def _original_rotations(obj, action, channels, bones: list[str], keys, limits, timeline: np.ndarray):
    """The bones' rotations in the kept original take, when their keys are still exactly as the
    last run wrote them (so working from the original loses no edit of the animator's); else None.

    Refining from the original makes a second run honour a changed review (an interval ignored
    or blended after it was corrected) instead of finding nothing left to correct.
    """
    kept = original.original_of(action)
    stored = action.twist_refiner_results.keys_fingerprint
    pose = [obj.pose.bones[name] for name in bones]
    if kept is None or not stored or action_data.fingerprint(channels, pose, keys) != stored:
        return None
    source = anim_io.channels_in(obj, kept)
    out = {}
    for name in bones:
        try:
            bk = action_data.read_bone(source, obj.pose.bones[name], limits)
        except action_data.KeyDataError:
            return None
        if bk is None or not np.array_equal(bk.frames, keys[name].frames):
            return None
        out[name] = bk.quaternions() if np.array_equal(bk.frames, timeline) else bk.sample(timeline)
    return out


def _frame_intervals(chain_results, timeline: np.ndarray, keep, detect_only: bool, bounds: outcome.Limits, partial):
    """Chain -> the engine's intervals in scene frames, each with its outcome (`partial` first)."""

    def frame(i: int) -> int:
        return round(float(timeline[i]))

    out = {}
    for chain, result in chain_results.items():
        kept = None
        if keep is not None:
            kept = np.zeros(len(timeline), bool)
            for first, last in keep[chain]:
                kept[first : last + 1] = True
        rows = []
        for k, iv in enumerate(result.intervals):
            ignored = kept is not None and not kept[iv.first : iv.last + 1].all()
            what = partial.get((chain, k)) or outcome.classify(
                iv.first, iv.last, iv.corrected, ignored=ignored, detect_only=detect_only, limits=bounds
            )
            corrected = iv.corrected and not ignored and what.status != "low_confidence"
            rows.append(
                results.FrameInterval(
                    chain.parent,
                    chain.child,
                    frame(iv.first),
                    frame(iv.last),
                    iv.peak,
                    iv.confidence,
                    corrected,
                    what.status,
                    what.reason,
                )
            )
        out[chain] = rows
    return out


def _left_alone(intervals: list[results.FrameInterval], detect_only: bool) -> str:
    """ "; 2 left as they were: 1 not correctable (too long), 1 ignored", or "" if none was."""
    counts: dict[str, int] = {}
    for iv in intervals:
        if iv.status != ("to_correct" if detect_only else "corrected"):
            counts[iv.status] = counts.get(iv.status, 0) + 1
    if not counts:
        return ""
    parts = [f"{n} {outcome.STATUS_PHRASES[status]}" for status, n in sorted(counts.items())]
    verb = "will be left as they are" if detect_only else "left as they were"
    return f"; {_count(sum(counts.values()), 'interval')} {verb}: " + ", ".join(parts)


def _count(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _skip(chain: Chain, reason: str) -> str:
    return f"Skipped chain {chain.parent} > {chain.child}: {reason}"


def _chains_with_geometry(armature, chains: list[Chain], warn) -> tuple[list[Chain], dict]:
    """The chains whose bones exist and give a twist axis, with their geometry; the others are
    skipped with a warning, so one bad chain does not stop the others."""
    geometries = {}
    for chain in chains:
        try:
            geometries[chain] = rig.chain_geometry(armature, chain)
        except rig.RigError as exc:
            warn(_skip(chain, str(exc).removeprefix(f"Chain {chain.parent} > {chain.child}: ")))
    return [c for c in chains if c in geometries], geometries


def _read_chain_keys(obj, channels, chains: list[Chain], limits, warn):
    """Each chain bone's keys, read once. Returns (keys, chains with keys on both bones,
    chains without rotation keys); a chain with unreadable keys is skipped with a warning."""
    keys: dict[str, action_data.BoneKeys | None] = {}
    bad: dict[str, str] = {}
    for name in dict.fromkeys(n for c in chains for n in (c.parent, c.child)):
        try:
            keys[name] = action_data.read_bone(channels, obj.pose.bones[name], limits)
        except action_data.KeyDataError as exc:
            bad[name] = str(exc)
    used, unkeyed = [], []
    for chain in chains:
        problem = bad.get(chain.parent) or bad.get(chain.child)
        if problem:
            warn(_skip(chain, problem))
        elif keys[chain.parent] is None or keys[chain.child] is None:
            unkeyed.append(chain)
        else:
            used.append(chain)
    return keys, used, unkeyed


def _unlocked(obj, chains: list[Chain], warn) -> list[Chain]:
    """The chains whose bones may be rotated; a chain with a locked bone is skipped with a warning."""
    out = []
    for chain in chains:
        problem = action_data.lock_problem(obj.pose.bones[chain.parent]) or action_data.lock_problem(
            obj.pose.bones[chain.child]
        )
        if problem:
            warn(_skip(chain, problem))
        else:
            out.append(chain)
    return out


def object_problem(obj: bpy.types.Object | None) -> str | None:
    """Why `obj`'s assigned action cannot be refined in place, or None if it can.

    One check for the operator's poll, the panel and `refine_object`, so the greyed-out
    button, its tooltip and the error of a scripted call all say the same thing.
    """
    if obj is None:
        return "No active object"
    if obj.type != "ARMATURE":
        return f'"{obj.name}" is not an armature'
    action = anim_io.assigned_action(obj)[0]
    if action is None:
        return f'"{obj.name}" has no animation data or no action assigned'
    if original.refined_of(action) is not None:
        return f'"{obj.name}" plays the original take for comparison: press Compare to go back to the refined one'
    return anim_io.edit_problem(obj)


def refine_object(
    obj: bpy.types.Object,
    *,
    settings: engine.RefineSettings,
    chains: list[Chain] | None = None,
    frame_range: str = "ACTION",
    detect_only: bool = False,
    min_confidence: float = 0.0,
    keep_original: bool = False,
    report: Callable[[set[str], str], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RefineSummary:
    """Detect (and unless `detect_only`, remove) twist errors in `obj`'s assigned action.

    Intervals below `min_confidence` are flagged, not corrected; a stored interval's Strength
    below 1 corrects it in part. With `keep_original`, the first run that changes keys keeps a
    copy of the action as it was (see `original`).

    Raises RefineError with a message for the user; the action is then exactly as it was.
    `report({'WARNING'}, msg)` receives warnings; `progress(done, total)` chain counts.
    """
    t0 = time.perf_counter()
    warnings: list[str] = []

    def warn(msg: str) -> None:
        warnings.append(msg)
        if report is not None:
            report({"WARNING"}, msg)

    problem = object_problem(obj)
    if problem:
        raise RefineError(problem)
    action, _slot = anim_io.assigned_action(obj)
    channels = anim_io.channels_for(obj)
    if channels is None or channels.fcurves is None or not len(channels.fcurves):
        raise RefineError(f'Action "{action.name}" has no F-curves for "{obj.name}"')
    scene = bpy.context.scene
    if obj.name not in scene.objects and obj.users_scene:
        scene = obj.users_scene[0]  # its own scene's frame rate and ranges (a .blend in the batch)
    limits = _frame_limits(scene, frame_range)
    if chains is None:
        chains = list(rig_chains.chains_for_object(obj))
    if not chains:
        raise RefineError(f'No joint chains found on "{obj.name}"; add chains in the Twist panel')
    chains, geometries = _chains_with_geometry(obj.data, chains, warn)
    keys, used, unkeyed = _read_chain_keys(obj, channels, chains, limits, warn)
    if not used:
        if chains and len(unkeyed) == len(chains):
            names = ", ".join(sorted({n for c in chains for n in (c.parent, c.child)}))
            raise RefineError(f'Action "{action.name}" has no rotation curves on the chain bones ({names})')
        raise RefineError(f'None of the chains of "{obj.name}" can be refined: ' + "; ".join(warnings))
    if unkeyed:
        warn("Skipped chains without rotation keys: " + ", ".join(f"{c.parent} > {c.child}" for c in unkeyed))
    if not detect_only:
        used = _unlocked(obj, used, warn)
        if not used:
            raise RefineError(f'None of the chains of "{obj.name}" can be refined: ' + "; ".join(warnings))
    # The compensation holds the child across the bones between it and the parent only
    # while they keep their rest pose: a chain over a rotating twist bone is left alone.
    moving = {
        c: [b for b in rig.between(obj.data, c.parent, c.child) if action_data.leaves_rest(channels, obj.pose.bones[b])]
        for c in used
    }
    for chain, names in moving.items():
        if names:
            warn(
                f"Skipped chain {chain.parent} > {chain.child}: "
                + ", ".join(f'"{n}"' for n in names)
                + " between them rotates"
            )
    used = [c for c in used if not moving[c]]
    if not used:
        raise RefineError(
            "Every chain spans a rotating bone between parent and child; pick direct children in the Twist panel"
        )
    bones = list(dict.fromkeys(n for c in used for n in (c.parent, c.child)))
    for name in bones:
        if keys[name].filled:
            warn(f'"{name}": its rotation channels are keyed on different frames; worked on their union')

    timeline = keys[bones[0]].frames
    if not all(np.array_equal(keys[n].frames, timeline) for n in bones[1:]):
        timeline = np.unique(np.concatenate([keys[n].frames for n in bones]))
    if len(timeline) < 3:
        where = "in the frame range" if limits is not None else "in the action"
        raise RefineError(f"The chain bones have {len(timeline)} keyed frame(s) {where}; refining needs at least 3")
    rotations = {}
    for name in bones:
        bk = keys[name]
        rotations[name] = bk.quaternions() if np.array_equal(bk.frames, timeline) else bk.sample(timeline)
    from_original = None if detect_only else _original_rotations(obj, action, channels, bones, keys, limits, timeline)
    if from_original is not None:
        rotations = from_original

    render = scene.render
    fps = render.fps / render.fps_base
    # Sparse keys are further apart than a frame: the threshold is per second, so scale it.
    sample_rate = fps / float(np.median(np.diff(timeline)))

    ignored = results.ignored_ranges(action)
    keep = None
    if ignored:
        keep = {
            c: _complement(len(timeline), _sample_ranges(timeline, ignored.get((c.parent, c.child), []))) for c in used
        }

    if progress is not None:
        progress(0, len(used))
    try:
        # All chains in one call: the engine finds their jumps in vectorized passes over blocks of chains.
        current, chain_results = engine.refine_chains(
            rotations, used, geometries, fps=sample_rate, settings=settings, keep=keep
        )
    except ValueError as exc:
        raise RefineError(str(exc)) from None
    if progress is not None:
        progress(len(used), len(used))

    spans, partial = _partial_corrections(chain_results, timeline, action, min_confidence, detect_only)
    if spans and not detect_only:
        offsets = {c: r.offset for c, r in chain_results.items()}
        weights = {c: blend.weights(len(timeline), chain_spans) for c, chain_spans in spans.items()}
        current = blend.apply(rotations, used, geometries, offsets, weights)

    bounds = outcome.Limits(
        len(timeline),
        max(1, round(settings.max_interval * sample_rate)),
        settings.max_interval,
        fps,
        limits is not None,
    )
    intervals = _frame_intervals(chain_results, timeline, keep, detect_only, bounds, partial)
    too_long = rate_advice.too_long_count(chain_results, bounds)
    advice = ""
    if too_long:
        rates = rate_advice.correcting_rates(
            rotations,
            used,
            geometries,
            settings=settings,
            fps=fps,
            spacing=fps / sample_rate,
            range_limited=limits is not None,
        )
        advice = rate_advice.advice(too_long, bounds, rates)
        warn(advice)

    bones_changed: list[str] = []
    if not detect_only:
        writes = []
        try:
            for name in bones:
                bk = keys[name]
                # A bone's frames are a subset of the timeline: all of it, or rows of it.
                everywhere = len(bk.frames) == len(timeline)
                rows = None if everywhere else np.searchsorted(timeline, bk.frames)
                plan = action_data.plan_write(bk, current[name] if everywhere else current[name][rows])
                lost = 0
                if not everywhere:
                    unkeyed = np.ones(len(timeline), bool)
                    unkeyed[rows] = False
                    lost = int(np.count_nonzero(action_data.moved(current[name], rotations[name]) & unkeyed))
                if lost:
                    warn(
                        f'"{name}" has no keys on {lost} corrected frame(s) where other chain bones do; '
                        "those were not changed"
                    )
                if plan is not None:
                    writes.append(plan)
                    bones_changed.append(name)
        except action_data.KeyDataError as exc:
            raise RefineError(str(exc)) from None
        for bw in writes:
            if bw.added_keys:
                warn(f'"{bw.keys.bone}": added {bw.added_keys} key(s) on frames where a rotation channel had none')
            if bw.created_curves:
                names = "WXYZ" if len(bw.keys.curves) == 4 else "XYZ"
                channel_list = ", ".join(names[i] for i in bw.created_curves)
                warn(f'"{bw.keys.bone}": created F-curves for its unkeyed rotation channel(s) {channel_list}')
        made = False
        if keep_original and writes:
            kept, made = original.keep(action)
        try:
            action_data.apply_writes(channels, writes)
        except Exception as exc:
            if made:
                original.forget(action, kept)
            raise RefineError(f"Writing the corrected keys failed, the action was restored: {exc}") from None

    all_intervals = [iv for ivs in intervals.values() for iv in ivs]
    applied = [iv for iv in all_intervals if iv.corrected] if not detect_only else []
    shown = applied if not detect_only else all_intervals
    largest = max((abs(iv.peak) for iv in shown), default=0.0)
    seconds = time.perf_counter() - t0
    if not all_intervals:
        message = f"No twist errors found on {_count(len(used), 'chain')}, {seconds:.2f} s"
    elif detect_only:
        message = (
            f"Found {_count(len(all_intervals), 'interval')} "
            f"on {_count(len({iv.bone for iv in all_intervals}), 'bone')}, "
            f"largest {largest:.0f}°, {seconds:.2f} s; nothing was changed"
        )
    else:
        message = (
            f"Refined {_count(len(applied), 'interval')} on {_count(len(bones_changed), 'bone')}, "
            f"largest {largest:.0f}°, {seconds:.2f} s"
        )
    message += _left_alone(all_intervals, detect_only)
    if from_original is not None:
        message += " (from the original take)"
    results.store(
        action,
        all_intervals,
        summary=message,
        estimator=settings.estimator,
        threshold=settings.threshold,
        detect_only=detect_only,
        scene=scene,
        warnings=warnings,
        advice=advice,
    )
    if keep_original and not detect_only and original.original_of(action) is not None:
        pose = [obj.pose.bones[name] for name in bones]
        unchanged = {name: keys[name] for name in bones if name not in bones_changed}
        action.twist_refiner_results.keys_fingerprint = action_data.fingerprint(channels, pose, unchanged)
    return RefineSummary(intervals, bones_changed, largest, seconds, message, detect_only, warnings)
