# SPDX-License-Identifier: GPL-3.0-or-later
"""Refine one armature's assigned action in place: the Blender-side job shared by the
operator and the batch.

Order matters for the user's data: validate everything (`_validate`, `_usable_chains`),
read every key (`_samples`), run the engine (`_detect`), plan every write (`_plan_writes`),
and only then write (`_write`), all or nothing; then say what was done (`refine_bvh.summary_message`) and
store the results with the action.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import action_data, anim_io, checks, original, overrides, results, rig, rig_chains
from .core import blend, decisions, engine, outcome, rate_advice, refine_bvh
from .core import quaternion as Q
from .core.chain_forms import FormChoice, choose_forms
from .core.chains import ALL_SPAN_ROTATING, Chain, ChainDetection, skip_note, without_rotating_between
from .errors import TwistError

FRAME_RANGES = ("ACTION", "SCENE", "PREVIEW")

Warn = Callable[[str], None]


class RefineError(TwistError):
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
    chains: list[Chain] = field(default_factory=list)
    """The chains the run refined, in order, each in the form it took."""


@dataclass
class _Target:
    """What a run works on, validated; no key read yet."""

    obj: bpy.types.Object
    action: bpy.types.Action
    channels: anim_io.ActionChannels
    limits: tuple[float, float] | None  # scene frames to work in; None: the whole action
    chains: list[Chain]


@dataclass
class _Samples:
    """The rotation keys of the chains that can be refined, on one timeline."""

    chains: list[Chain]
    geometries: dict[Chain, engine.ChainGeometry]
    bones: list[str]
    keys: dict[str, action_data.BoneKeys]
    timeline: np.ndarray  # scene frames
    rotations: dict[str, np.ndarray]  # (len(timeline), 4) per bone
    from_original: bool  # rotations of the kept original take, not of the keys as they are


@dataclass
class _Detection:
    """What the engine found: corrected rotations per bone, intervals per chain, rate advice."""

    current: dict[str, np.ndarray]
    intervals: dict[Chain, list[results.FrameInterval]]
    advice: str


def scene_fps(scene: bpy.types.Scene) -> float:
    """The scene's frame rate in frames per second."""
    return scene.render.fps / scene.render.fps_base


def refine_object(
    obj: bpy.types.Object,
    *,
    scene: bpy.types.Scene,
    settings: engine.RefineSettings,
    chains: list[Chain] | None = None,
    frame_range: str = "ACTION",
    detect_only: bool = False,
    keep_original: bool = False,
    report: Callable[[set[str], str], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    candidates: list[Chain] | None = None,
    review: decisions.Decisions | None = None,
) -> RefineSummary:
    """Detect (and unless `detect_only`, remove) twist errors in `obj`'s assigned action.

    `scene` gives the frame rate and ranges. chains: None for the armature's chain set; an
    automatic set takes, per limb with a hinge, the form the action supports (`chain_forms`).
    candidates: that chain set (`rig_chains.chains_for_object(obj)`), if the caller has made it.
    review: frame ranges accepted and ignored beside the review stored with the action (a review file).
    Intervals below `settings.min_confidence` are flagged, not corrected (the engine's floor); a
    stored interval's Strength below 1 corrects it in part. With `keep_original`, the first run
    that changes keys keeps a copy of the action as it was (see `original`). Raises a TwistError
    with a message for the user; the action is then exactly as it was. `report({'WARNING'}, msg)` receives
    warnings; `progress(done, total)` chain counts.
    """
    t0 = time.perf_counter()
    warnings: list[str] = []

    def warn(msg: str) -> None:
        warnings.append(msg)
        if report is not None:
            report({"WARNING"}, msg)

    automatic = chains is None and checks.is_armature(obj) and rig_chains.is_automatic(obj.data)
    target = _validate(obj, scene, frame_range, chains if chains is not None else candidates)
    _say_what_follows(target, warn)
    samples = _samples(target, _usable_chains(target, detect_only, warn, warnings), detect_only, warn)
    if automatic:
        samples = _in_chosen_forms(samples, choose_forms(samples.chains, samples.geometries, samples.rotations))
    found = _detect(target, samples, scene, settings, detect_only, progress, warn, review)
    bones_changed: list[str] = []
    if not detect_only:
        writes = _plan_writes(samples, found.current, warn)
        _write(target, writes, keep_original)
        bones_changed = [bw.keys.bone for bw in writes]
    seconds = time.perf_counter() - t0
    all_intervals = [iv for ivs in found.intervals.values() for iv in ivs]
    message, largest = refine_bvh.summary_message(all_intervals, samples.chains, bones_changed, seconds, detect_only)
    if samples.from_original:
        message += " (from the original take)"
    results.store(
        target.action,
        all_intervals,
        summary=message,
        estimator=settings.estimator,
        threshold=settings.threshold,
        detect_only=detect_only,
        scene=scene,
        warnings=warnings,
        advice=found.advice,
    )
    if keep_original and not detect_only and original.original_of(target.action) is not None:
        _remember_keys(target, samples, bones_changed)
    return RefineSummary(
        found.intervals, bones_changed, largest, seconds, message, detect_only, warnings, samples.chains
    )


def _in_chosen_forms(samples: _Samples, choice: FormChoice) -> _Samples:
    """The samples of the chains `choice` kept; rotations of the bones no chain uses stay unwritten."""
    geometries = {c: samples.geometries[c] for c in choice.chains}
    return dataclasses.replace(samples, chains=choice.chains, geometries=geometries)


def automatic_chains(obj: bpy.types.Object, scene: bpy.types.Scene) -> tuple[ChainDetection, FormChoice]:
    """The armature's automatic chains with each limb's form decided from its action, as a run over
    the whole action decides it. Without keys to decide from, every limb stays direct."""
    found = rig_chains.detect(obj.data)
    if not found.hinges:
        return found, FormChoice(found.chains)
    candidates = found.with_hinges()
    try:
        target = _validate(obj, scene, "ACTION", candidates)
        samples = _samples(target, _usable_chains(target, True, _quiet, []), True, _quiet)
    except TwistError as exc:
        return found, FormChoice(found.chains, [f"Every limb direct: the hinges are found from the keys, and {exc}"])
    return found, choose_forms(candidates, samples.geometries, samples.rotations)


def _quiet(_message: str) -> None:
    """Warnings while deciding forms are the run's to give, not the chain list's."""


def run_chains(obj: bpy.types.Object, scene: bpy.types.Scene) -> list[Chain]:
    """The chains a run on `obj` uses: the stored ones, or the automatic ones in the forms its action supports."""
    if rig_chains.is_automatic(obj.data):
        return automatic_chains(obj, scene)[1].chains
    return rig_chains.stored_chains(obj.data)


def _validate(obj: bpy.types.Object, scene: bpy.types.Scene, frame_range: str, chains: list[Chain] | None) -> _Target:
    """Everything that can be checked before reading a key."""
    problem = checks.object_problem(obj)
    if problem:
        raise RefineError(problem)
    action, _slot = anim_io.assigned_action(obj)
    channels = anim_io.channels_for(obj)
    if channels is None or channels.fcurves is None or not len(channels.fcurves):
        raise RefineError(f'Action "{action.name}" has no F-curves for "{obj.name}"')
    limits = _frame_limits(scene, frame_range)
    if chains is None:
        chains = list(rig_chains.chains_for_object(obj))
    if not chains:
        raise RefineError(f'No joint chains found on "{obj.name}"; add chains in the Twist panel')
    return _Target(obj, action, channels, limits, chains)


def _say_what_follows(target: _Target, warn: Warn) -> None:
    """Refuse an action shared with an armature of another rest pose; say what else the
    correction moves: the armatures sharing the action, what follows the chain bones."""
    problem = rig.shared_rest_problem(target.obj, anim_io.sharing_objects(target.obj), target.chains)
    if problem:
        raise RefineError(problem)
    for note in filter(None, [overrides.sharing_note(target.obj), *overrides.followers(target.obj, target.chains)]):
        warn(note)


def _usable_chains(
    target: _Target, detect_only: bool, warn: Warn, warnings: list[str]
) -> tuple[list[Chain], dict[Chain, engine.ChainGeometry], dict[str, action_data.BoneKeys | None]]:
    """The chains that can be refined, their geometry and their bones' keys; each chain left out
    is said why. Raises RefineError when none is left."""
    obj, action = target.obj, target.action
    chains, geometries = _chains_with_geometry(obj.data, _once_each(target.chains, warn), warn)
    overridden = overrides.chain_overrides(obj, chains)
    for chain, reason in overridden.items():
        warn(skip_note(chain, reason))
    chains = [c for c in chains if c not in overridden]
    keys, used, unkeyed = _read_chain_keys(obj, target.channels, chains, target.limits, warn)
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
    channels, bones = target.channels, obj.pose.bones
    used = without_rotating_between(
        used, rig.parent_of(obj.data), lambda name: action_data.leaves_rest(channels, bones[name]), warn
    )
    if not used:
        raise RefineError(ALL_SPAN_ROTATING)
    return used, geometries, keys


def _samples(
    target: _Target,
    usable: tuple[list[Chain], dict[Chain, engine.ChainGeometry], dict[str, action_data.BoneKeys | None]],
    detect_only: bool,
    warn: Warn,
) -> _Samples:
    """The usable chains' rotations on one timeline (the union of their bones' keyed frames);
    a refine works from the kept original take when the keys are as the last run left them."""
    used, geometries, keys = usable
    bones = list(dict.fromkeys(n for c in used for n in c.reads if keys[n] is not None))
    for name in bones:
        if keys[name].filled:
            warn(f'"{name}": its rotation channels are keyed on different frames; worked on their union')
    timeline = keys[bones[0]].frames
    if not all(np.array_equal(keys[n].frames, timeline) for n in bones[1:]):
        timeline = np.unique(np.concatenate([keys[n].frames for n in bones]))
    if len(timeline) < 3:
        where = "in the frame range" if target.limits is not None else "in the action"
        raise RefineError(f"The chain bones have {len(timeline)} keyed frame(s) {where}; refining needs at least 3")
    rotations = {}
    for name in bones:
        bk = keys[name]
        rotations[name] = bk.quaternions() if np.array_equal(bk.frames, timeline) else bk.sample(timeline)
    # A hinge chain's middle bone, or a bone above the parent, without rotation keys keeps its rest pose throughout.
    for name in {m for c in used for m in (*c.middle, *c.above) if keys[m] is None}:
        rotations[name] = Q.identity((len(timeline),))
    obj, action, channels, limits = target.obj, target.action, target.channels, target.limits
    from_original = None if detect_only else _original_rotations(obj, action, channels, bones, keys, limits, timeline)
    if from_original is not None:
        rotations = from_original
    kept = {n: keys[n] for n in bones}
    return _Samples(used, geometries, bones, kept, timeline, rotations, from_original is not None)


def _detect(
    target: _Target,
    samples: _Samples,
    scene: bpy.types.Scene,
    settings: engine.RefineSettings,
    detect_only: bool,
    progress: Callable[[int, int], None] | None,
    warn: Warn,
    review: decisions.Decisions | None,
) -> _Detection:
    """Run the engine on every usable chain, blend the partial corrections, classify what it found."""
    timeline, used = samples.timeline, samples.chains
    fps = scene_fps(scene)
    # Sparse keys are further apart than a frame: the threshold is per second, so scale it.
    sample_rate = fps / float(np.median(np.diff(timeline)))
    reviewed = _reviewed_ranges(target.action, timeline, used, review or decisions.Decisions())
    if progress is not None:
        progress(0, len(used))
    try:
        # All chains in one call: the engine finds their jumps in vectorized passes over blocks of chains.
        current, chain_results = engine.refine_chains(
            samples.rotations,
            used,
            samples.geometries,
            fps=sample_rate,
            settings=settings,
            keep=reviewed.keep,
            accept=reviewed.accept,
        )
    except ValueError as exc:
        raise RefineError(str(exc)) from None
    if progress is not None:
        progress(len(used), len(used))
    for chain, result in chain_results.items():
        if result.skipped:  # a chain across a hinge whose middle bone twists in this action
            warn(skip_note(chain, result.skipped))
    spans, partial = _partial_corrections(chain_results, timeline, target.action, detect_only)
    if spans and not detect_only:
        offsets = {c: r.offset for c, r in chain_results.items()}
        weights = {c: blend.weights(len(timeline), chain_spans) for c, chain_spans in spans.items()}
        current = blend.apply(samples.rotations, used, samples.geometries, offsets, weights)
    bounds = outcome.Limits(
        len(timeline),
        max(1, round(settings.max_interval * sample_rate)),
        settings.max_interval,
        fps,
        target.limits is not None,
        settings.min_confidence,
    )
    kept = decisions.kept_samples(reviewed.keep, chain_results, len(timeline))
    intervals = refine_bvh.frame_intervals(chain_results, detect_only, bounds, timeline, kept, partial)
    too_long = rate_advice.too_long_count(chain_results, bounds)
    advice = ""
    if too_long:
        rates = rate_advice.correcting_rates(
            samples.rotations,
            used,
            samples.geometries,
            settings=settings,
            fps=fps,
            spacing=fps / sample_rate,
            range_limited=target.limits is not None,
        )
        advice = rate_advice.advice(too_long, bounds, rates)
        warn(advice)
    return _Detection(current, intervals, advice)


def _reviewed_ranges(action, timeline: np.ndarray, chains: list[Chain], review: decisions.Decisions):
    """The engine's ranges of the rows the review stored with the action ignored or accepted, and of a
    review file's decisions (`review`: parent bone -> frame ranges)."""
    ignored, accepted = results.reviewed_ranges(action, "IGNORED"), results.reviewed_ranges(action, "ACCEPTED")
    return decisions.engine_ranges(
        chains,
        timeline,
        lambda c: ignored.get((c.parent, c.child), []) + review.ignore.get(c.parent, []),
        lambda c: accepted.get((c.parent, c.child), []) + review.accept.get(c.parent, []),
    )


def _plan_writes(samples: _Samples, current: dict[str, np.ndarray], warn: Warn) -> list[action_data.BoneWrite]:
    """The key writes of every changed bone, planned and checked before any is made."""
    timeline = samples.timeline
    writes = []
    for name in samples.bones:
        bk = samples.keys[name]
        # A bone's frames are a subset of the timeline: all of it, or rows of it.
        everywhere = len(bk.frames) == len(timeline)
        rows = None if everywhere else np.searchsorted(timeline, bk.frames)
        plan = action_data.plan_write(bk, current[name] if everywhere else current[name][rows])
        if not everywhere:
            unkeyed = np.ones(len(timeline), bool)
            unkeyed[rows] = False
            lost = int(np.count_nonzero(Q.moved(current[name], samples.rotations[name]) & unkeyed))
            if lost:
                warn(
                    f'"{name}" has no keys on {lost} corrected frame(s) where other chain bones do; '
                    "those were not changed"
                )
        if plan is not None:
            writes.append(plan)
    for bw in writes:
        if bw.added_keys:
            warn(f'"{bw.keys.bone}": added {bw.added_keys} key(s) on frames where a rotation channel had none')
        if bw.created_curves:
            names = "WXYZ" if len(bw.keys.curves) == 4 else "XYZ"
            channel_list = ", ".join(names[i] for i in bw.created_curves)
            warn(f'"{bw.keys.bone}": created F-curves for its unkeyed rotation channel(s) {channel_list}')
    return writes


def _write(target: _Target, writes: list[action_data.BoneWrite], keep_original: bool) -> None:
    """Make every planned write, or none: a failure restores every touched curve (and drops
    the original take this run kept)."""
    made = False
    if keep_original and writes:
        kept, made = original.keep(target.action)
    try:
        action_data.apply_writes(target.channels, writes)
    except Exception as exc:
        if made:
            original.forget(target.action, kept)
        raise RefineError(f"Writing the corrected keys failed, the action was restored: {exc}") from None


def _remember_keys(target: _Target, samples: _Samples, bones_changed: list[str]) -> None:
    """Fingerprint the chain keys as this run left them: the next run may start from the original."""
    pose = [target.obj.pose.bones[name] for name in samples.bones]
    unchanged = {name: samples.keys[name] for name in samples.bones if name not in bones_changed}
    fingerprint = action_data.fingerprint(target.channels, pose, unchanged)
    target.action.twist_refiner_results.keys_fingerprint = fingerprint


def _frame_limits(scene: bpy.types.Scene, frame_range: str) -> tuple[float, float] | None:
    if frame_range == "ACTION":
        return None
    if frame_range == "PREVIEW" and scene.use_preview_range:
        return float(scene.frame_preview_start), float(scene.frame_preview_end)
    if frame_range in ("SCENE", "PREVIEW"):
        return float(scene.frame_start), float(scene.frame_end)
    raise RefineError(f"Unknown frame range {frame_range!r}; use one of {', '.join(FRAME_RANGES)}")


def _partial_corrections(chain_results, timeline: np.ndarray, action, detect_only: bool):
    """Where the stored review gives a corrected interval a Strength below 1: that share of its
    offset. Returns (chain -> spans for `blend.weights`, (chain, interval index) -> its outcome)."""
    stored = results.strengths(action)
    spacing = float(np.median(np.diff(timeline))) if len(timeline) > 1 else 1.0
    spans: dict[Chain, list[blend.Span]] = {}
    partial: dict[tuple[Chain, int], outcome.Outcome] = {}
    for chain, result in chain_results.items():
        for k, iv in enumerate(result.intervals):
            if not iv.corrected:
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


def _once_each(chains: list[Chain], warn: Warn) -> list[Chain]:
    """Each parent > child pair once: refined twice, the second pass finds nothing left and its
    empty result would hide what the first one changed."""
    first: dict[tuple[str, str], Chain] = {}
    for chain in chains:
        if (chain.parent, chain.child) in first:
            warn(f"Chain {chain.parent} > {chain.child} is listed twice; refined once")
        first.setdefault((chain.parent, chain.child), chain)
    return list(first.values())


def _chains_with_geometry(armature, chains: list[Chain], warn) -> tuple[list[Chain], dict]:
    """The chains whose bones exist and give a twist axis, with their geometry; the others are
    skipped with a warning, so one bad chain does not stop the others."""
    geometries = {}
    for chain in chains:
        try:
            geometries[chain] = rig.chain_geometry(armature, chain)
        except rig.RigError as exc:
            warn(skip_note(chain, str(exc).removeprefix(f"Chain {chain.parent} > {chain.child}: ")))
    return [c for c in chains if c in geometries], geometries


def _read_chain_keys(obj, channels, chains: list[Chain], limits, warn):
    """Each chain bone's keys, read once. Returns (keys, chains with keys on both bones,
    chains without rotation keys); a chain with unreadable keys is skipped with a warning."""
    keys: dict[str, action_data.BoneKeys | None] = {}
    bad: dict[str, str] = {}
    for name in dict.fromkeys(n for c in chains for n in c.reads):
        try:
            keys[name] = action_data.read_bone(channels, obj.pose.bones[name], limits)
        except action_data.KeyDataError as exc:
            bad[name] = str(exc)
    used, unkeyed = [], []
    for chain in chains:
        problem = next((bad[n] for n in chain.reads if n in bad), None)
        if problem:
            warn(skip_note(chain, problem))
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
            warn(skip_note(chain, problem))
        else:
            out.append(chain)
    return out
