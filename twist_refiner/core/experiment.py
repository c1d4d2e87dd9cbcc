# SPDX-License-Identifier: GPL-3.0-or-later
"""The paper's experiment (§4): synthetic level-shift errors on BVH clips, refined and scored.

Runs on BVH files without Blender, through the same `engine.refine_chains` the add-on
uses. Protocols: `plain` (the paper's: the offset on a parent, its child compensated),
`hinge` (across the elbow or knee: the offset on the upper arm or thigh, the forearm or
shin left as it was, the hand or foot compensated), and each `natural` (the clip first
gets natural child twist and rotation jitter, as full 3-DOF solver output has, before
errors are injected). Per joint type it gathers FSR, MAE, RMSE and RER, and the change
made to frames without error and to clean clips, outside the intervals the engine finds
in the clean clip itself (real errors, listed by `real_intervals` with their evidence).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import bvh as bvh_io
from . import bvh_import, engine, flip_scan, metrics, roll_flip, synthetic
from . import quaternion as Q
from .chain_forms import choose_forms
from .chains import Chain, detect_chains, with_hinges

PROTOCOLS = ("plain", "natural", "hinge", "hinge natural")

PAPER_TABLE = {
    "frames": 335004,
    "refined": 317611,
    "fsr": 94.81,
    "mae_before": 124.61,
    "mae_after": 8.91,
    "rmse_before": 160.28,
    "rmse_after": 39.96,
    "removed": 92.85,
}
"""Published Table 1 (the paper's whole CMU release, 2,548 files)."""

PAPER_JOINTS = {
    "Shoulder": "FSR > 98%, RER ~1-2%",
    "Arm": "FSR ~92-96%",
    "ForeArm": "FSR > 98%, RER ~1-2%",
    "UpLeg": "FSR ~80%, RER > 20%",
    "Leg": "FSR > 98%, RER ~1-2%",
}
"""Published per-joint figures (Table 2 and Fig. 6, as stated in the text)."""


@dataclass
class Skeleton:
    """What the experiment needs of a BVH clip: chains, their geometry, pose rotations.

    chains: the parent-child chains; hinges: the chains across the elbow and knee. Geometry and
    rotations are in the bone frames of the armature Blender's importer makes, as the batch
    and the operator see the clip; rest: each bone's rest rotation (BVH axes) to turn them back
    into the file's local rotations (`local`).
    """

    chains: list[Chain]
    geometries: dict[Chain, engine.ChainGeometry]
    rotations: dict[str, np.ndarray]
    fps: float
    hinges: list[Chain] = field(default_factory=list)
    name: str = ""
    rest: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def order(self) -> list[Chain]:
        """Every chain in processing order."""
        return with_hinges(self.chains, self.hinges)

    @property
    def automatic(self) -> list[Chain]:
        """The chains a run with the defaults refines: each limb in the form this clip supports."""
        return choose_forms(self.order, self.geometries, self.rotations).chains

    @property
    def samples(self) -> int:
        return next(iter(self.rotations.values())).shape[0]

    def local(self, rotations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Pose rotations of the skeleton's bones as the file's local rotations (its joint frames)."""
        return {b: bvh_io.local_from_pose(self.rest[b], q) for b, q in rotations.items()}

    def pose(self, local: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The file's local rotations of the skeleton's bones as pose rotations (the inverse of `local`)."""
        return {b: bvh_io.pose_from_local(self.rest[b], q) for b, q in local.items()}


def joint_type(name: str) -> str:
    """'LeftUpLeg' -> 'UpLeg': the joint type the paper reports per."""
    for side in ("Left", "Right"):
        if name.startswith(side):
            return name[len(side) :]
    return name


def bvh_skeleton(clip: bvh_io.BVH, name: str = "") -> Skeleton:
    """The clip as the batch's BVH path reads it (the armature Blender's importer makes): its chains,
    their rest geometry and the pose rotations, so the experiment measures what a user's run gives."""
    rig = bvh_import.import_rig(clip)
    found = detect_chains(rig.bone_records())
    every = found.with_hinges()
    geometries = {chain: bvh_import.chain_geometry(rig, chain) for chain in every}
    bones = sorted({b for c in every for b in c.reads})
    indices = [rig.index(b) for b in bones]
    rotations = dict(zip(bones, bvh_import.pose_rotations(clip, rig, indices), strict=True))
    rest = dict(zip(bones, rig.rest[indices], strict=True))
    return Skeleton(list(found.chains), geometries, rotations, clip.fps, list(found.hinges), name, rest)


@dataclass
class Tally:
    """Accumulated figures for one estimator under one protocol."""

    overall: metrics.ErrorStats = field(default_factory=metrics.ErrorStats)
    joints: dict[str, metrics.ErrorStats] = field(default_factory=dict)
    away: metrics.ErrorStats = field(default_factory=metrics.ErrorStats)
    """Error frames of injected intervals away from the clean clip's own intervals (AWAY)."""
    away_joints: dict[str, metrics.ErrorStats] = field(default_factory=dict)
    collateral: metrics.ChangeStats = field(default_factory=metrics.ChangeStats)
    """Change on frames without injected error, outside the clean clip's own intervals."""
    clean: metrics.ChangeStats = field(default_factory=metrics.ChangeStats)
    """Change made to the clip as it is, on every frame."""
    clean_outside: metrics.ChangeStats = field(default_factory=metrics.ChangeStats)
    """Change made to the clip as it is, outside the intervals found in it."""


def _child_axes(skel: Skeleton, chains: list[Chain]) -> dict[Chain, np.ndarray]:
    """Each chain child's own bone axis, in its joint frame (the file's), for natural twist."""
    axes = {}
    for chain in chains:
        geom = skel.geometries[chain]
        axis = geom.grandchild_dir if chain.grandchild is not None else geom.axis_in_child
        axes[chain] = Q.rotate(skel.rest[chain.child], axis)
    return axes


def _natural_chains(skel: Skeleton, protocol: str) -> list[Chain]:
    """The chains whose child gets natural twist: all of them, except hinges under the hinge protocol."""
    if not protocol.startswith("hinge"):
        return skel.chains
    hinge_bones = {m for c in skel.hinges for m in c.middle}
    return [c for c in skel.chains if c.child not in hinge_bones]


def listed_frames(skel: Skeleton, results: dict[Chain, engine.ChainResult]) -> dict[str, np.ndarray]:
    """Bone name -> samples inside an interval the engine listed on a chain of that bone."""
    masks: dict[str, np.ndarray] = {}
    for chain, result in results.items():
        for iv in result.intervals:
            for bone in (chain.parent, chain.child):
                masks.setdefault(bone, np.zeros(skel.samples, dtype=bool))[iv.first : iv.last + 1] = True
    return masks


AWAY = 0.5
"""Seconds: an injected interval this far from every interval found in the clean clip on
the same chain counts toward the `away` figures (the clip's real errors cannot touch it)."""


def _inject(skel: Skeleton, rng: np.random.Generator, protocol: str):
    """(truth, corrupted, errors) of one clip under `protocol`."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}")
    truth = skel.rotations
    if protocol.endswith("natural"):
        # Drawn in the file's joint frames: its jitter is the same motion whatever frames the bones have.
        natural = _natural_chains(skel, protocol)
        local = synthetic.add_natural_motion(skel.local(truth), natural, _child_axes(skel, natural), skel.fps, rng)
        truth = skel.pose(local)
    targets = skel.hinges if protocol.startswith("hinge") else skel.chains
    corrupted, errors = synthetic.inject_level_shifts(truth, targets, skel.geometries, rng)
    return truth, corrupted, errors


def _is_away(err: synthetic.InjectedError, found: dict[Chain, engine.ChainResult], margin: int) -> bool:
    return all(iv.last + margin < err.first or iv.first - margin > err.last for iv in found[err.chain].intervals)


def score_clip(
    skel: Skeleton,
    rng: np.random.Generator,
    tallies: dict[str, Tally],
    *,
    protocol: str = "plain",
    threshold: float = engine.DEFAULT_THRESHOLD,
    hinges: bool = False,
) -> None:
    """Inject errors into one clip, refine it with each estimator in `tallies`, and score it.

    The paper's protocols refine the paper's parent-child chains, or with `hinges` every
    chain (as the add-on does); the hinge protocols always refine every chain.
    """
    truth, corrupted, errors = _inject(skel, rng, protocol)
    order = skel.order if hinges or protocol.startswith("hinge") else skel.chains
    none = np.zeros(skel.samples, dtype=bool)
    masks = synthetic.error_masks(errors, skel.samples)
    margin = int(round(AWAY * skel.fps))  # noqa: RUF046
    # The clean clip's own intervals as the default engine finds them: real errors. Inside
    # them the reference is the clean clip so refined, for every estimator: a real error
    # corrected there is not a failure to restore the clip as it was.
    default = engine.RefineSettings(threshold=threshold)
    cleaned, found = engine.refine_chains(truth, order, skel.geometries, fps=skel.fps, settings=default)
    listed = listed_frames(skel, found)
    reference = {b: np.where(listed[b][:, None], cleaned[b], truth[b]) if b in listed else truth[b] for b in truth}
    for estimator, tally in tallies.items():
        settings = engine.RefineSettings(threshold=threshold, estimator=estimator)
        refined = engine.refine_chains(corrupted, order, skel.geometries, fps=skel.fps, settings=settings)[0]
        untouched = engine.refine_chains(truth, order, skel.geometries, fps=skel.fps, settings=settings)[0]
        for err in errors:
            span, bone = slice(err.first, err.last + 1), err.chain.parent
            before = metrics.error_degrees(corrupted[bone][span], reference[bone][span])
            after = metrics.error_degrees(refined[bone][span], reference[bone][span])
            tally.overall.add(before, after)
            tally.joints.setdefault(joint_type(bone), metrics.ErrorStats()).add(before, after)
            if _is_away(err, found, margin):
                tally.away.add(before, after)
                tally.away_joints.setdefault(joint_type(bone), metrics.ErrorStats()).add(before, after)
        for bone in truth:
            outside = ~listed.get(bone, none)
            tally.collateral.add(metrics.error_degrees(refined[bone], truth[bone])[~masks.get(bone, none) & outside])
            change = metrics.error_degrees(untouched[bone], truth[bone])
            tally.clean.add(change)
            tally.clean_outside.add(change[outside])


def throughput(skeletons: list[Skeleton], estimator: str = "kinematic", repeats: int = 3) -> float:
    """Chain-frames per second of refine_chains over the clips, best of `repeats` passes."""
    settings = engine.RefineSettings(estimator=estimator)
    work = sum(len(s.order) * s.samples for s in skeletons)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for s in skeletons:
            engine.refine_chains(s.rotations, s.order, s.geometries, fps=s.fps, settings=settings)
        best = min(best, time.perf_counter() - start)
    return work / best


def load(paths, drop_first: int = 0, every: int = 1) -> list[Skeleton]:
    """The clips as Skeletons. Unreadable clips raise.

    drop_first: frames cut from the start (1 drops the T-pose frame that Hahne's CMU
    release adds). every: keep every n-th frame, so 120 fps clips play at 60 or 30 fps.
    """
    skeletons = []
    for path in paths:
        skel = bvh_skeleton(bvh_io.read(path), Path(path).stem)
        skel.rotations = {bone: q[drop_first::every] for bone, q in skel.rotations.items()}
        skel.fps /= every
        skeletons.append(skel)
    return skeletons


def run(
    skeletons: list[Skeleton],
    *,
    estimators=engine.ESTIMATORS,
    protocols=PROTOCOLS,
    seeds=(0,),
    threshold: float = engine.DEFAULT_THRESHOLD,
    hinges: bool = False,
) -> dict[str, dict[str, Tally]]:
    """protocol -> estimator -> Tally over every clip and seed (`hinges`: see `score_clip`)."""
    results = {p: {e: Tally() for e in estimators} for p in protocols}
    for protocol in protocols:
        for seed in seeds:
            # One stream per protocol and seed: every estimator sees the same errors.
            rng = np.random.default_rng(seed)
            for skel in skeletons:
                score_clip(skel, rng, results[protocol], protocol=protocol, threshold=threshold, hinges=hinges)
    return results


@dataclass(frozen=True)
class RealInterval:
    """An interval found in a clip as it is, with its evidence (degrees).

    parent_twist and child_twist: the parent's twist about the chain axis and the child's
    (across the middle bones for a hinge chain), one sample before the interval and at its
    peak; an error turns them by opposite amounts, so their sum barely moves. hinge: the
    middle bones' rotation (the elbow or knee bend) at the peak, 0 for a direct chain.
    """

    clip: str
    chain: Chain
    interval: engine.Interval
    parent_twist: tuple[float, float]
    child_twist: tuple[float, float]
    hinge: float

    @property
    def twist_sum(self) -> tuple[float, float]:
        return tuple(float(Q.wrap_degrees(p + c)) for p, c in zip(self.parent_twist, self.child_twist, strict=True))


def _twists(skel: Skeleton, chain: Chain, rotations: dict[str, np.ndarray]):
    """(parent twist, child twist across the middle, middle bend), radians per sample."""
    geom = skel.geometries[chain]
    track = engine.chain_track(rotations, chain, geom)
    return (Q.twist_angle(track.reading, geom.axis), *engine.child_series(track))


def real_intervals(skel: Skeleton, settings: engine.RefineSettings | None = None):
    """Every interval a default run lists in the clip as it is, with evidence; and the refined rotations."""
    settings = settings or engine.RefineSettings()
    refined, results = engine.refine_chains(
        skel.rotations, skel.automatic, skel.geometries, fps=skel.fps, settings=settings
    )
    out = []
    for chain, result in results.items():
        if not result.intervals:
            continue
        parent, child, bend = (np.degrees(x) for x in _twists(skel, chain, skel.rotations))
        for iv in result.intervals:
            span = np.abs(result.offset[iv.first : iv.last + 1])
            peak = iv.first + (int(np.argmax(span)) if span.any() else (iv.last - iv.first) // 2)
            before = max(iv.first - 1, 0)
            out.append(
                RealInterval(
                    skel.name,
                    chain,
                    iv,
                    (float(parent[before]), float(parent[peak])),
                    (float(child[before]), float(child[peak])),
                    float(bend[peak]),
                )
            )
    return out, refined


@dataclass(frozen=True)
class FlipCheck:
    """What a default run made of a roll flip the scan of the file's own rotations (`flip_scan`) found.

    flagged: an interval on the flip's chain overlaps its frames; corrected: one of those is
    corrected and at least three quarters of the flip is gone (the residual within what the scan
    allows the twist sum to move, `roll_flip.cancels`). residual: degrees, the parent's twist
    change over the flip's frames after refining.
    """

    flip: flip_scan.Flip
    intervals: tuple[engine.Interval, ...]
    corrected: bool
    residual: float

    @property
    def flagged(self) -> bool:
        return bool(self.intervals)

    @property
    def paired(self) -> bool:
        """Flagged by paired jumps, not by the roll-flip pass alone."""
        return any(iv.held != "roll_flip" for iv in self.intervals)


def check_flips(skel: Skeleton, clip: bvh_io.BVH, found=None, refined=None) -> list[FlipCheck]:
    """Each roll flip the scan finds in the clip (as `skel` holds it), with what `real_intervals` made of it
    (pass its `found` and `refined` when known)."""
    flips = flip_scan.scan(clip, skel.hinges, skel.name)
    if not flips:
        return []
    if found is None:
        found, refined = real_intervals(skel)
    local = skel.local(refined)
    checks = []
    for flip in flips:
        hits = tuple(
            r.interval
            for r in found
            if r.chain == flip.chain and r.interval.first <= flip.last and r.interval.last >= flip.first
        )
        twist = flip_scan.twist_series(clip, flip.chain, local)[0]
        residual = float(twist[flip.last] - twist[flip.first])
        corrected = any(iv.corrected for iv in hits) and roll_flip.cancels(residual, flip.parent_change)
        checks.append(FlipCheck(flip, hits, corrected, residual))
    return checks


@dataclass(frozen=True)
class EventCheck:
    """What the engine made of a known real error: frames first..last of a chain's parent."""

    flagged: bool
    corrected: bool
    largest_step: float
    """Degrees: the largest change of the parent's twist between frames through the event, after refining."""
    child_moved: float
    """Degrees: the largest change of the child's global orientation there (0 when kept)."""


def check_event(skel: Skeleton, clip: bvh_io.BVH, parent: str, first: int, last: int) -> EventCheck:
    """Whether a default run flags a known error at frames first..last of `parent`'s hinge chain and
    corrects it cleanly; a clip whose limb stays direct has no hinge chain there (StopIteration)."""
    chains = skel.automatic
    chain = next(c for c in chains if c.parent == parent and c.form == "hinge")
    refined, results = engine.refine_chains(skel.rotations, chains, skel.geometries, fps=skel.fps)
    # The event's interval: the largest offset listed across its frames.
    hits = sorted(
        (iv for iv in results[chain].intervals if iv.first <= last and iv.last >= first), key=lambda iv: -abs(iv.peak)
    )
    span = slice(max(first - 1, 0), last + 2)
    twist = np.degrees(_twists(skel, chain, refined)[0][span])
    moved = metrics.error_degrees(
        global_rotation(clip, skel.local(refined), chain.child)[span],
        global_rotation(clip, skel.local(skel.rotations), chain.child)[span],
    )
    return EventCheck(
        bool(hits),
        bool(hits) and hits[0].corrected,
        float(np.max(np.abs(Q.wrap_degrees(np.diff(twist))))),
        float(moved.max()),
    )


def global_rotation(clip: bvh_io.BVH, rotations: dict[str, np.ndarray], joint: str) -> np.ndarray:
    """(T, 4) orientation of `joint` in the clip's world: its ancestors' local rotations composed,
    taken from `rotations` where given, else from the clip (BVH joint frames share the world's
    axes at rest)."""
    path, i = [], clip.index(joint)
    while i >= 0:
        path.append(i)
        i = clip.joints[i].parent
    total = None
    for i in reversed(path):
        name = clip.joints[i].name
        q = rotations[name] if name in rotations else clip.local_rotations(i)
        total = q if total is None else Q.multiply(total, q)
    return total
