# SPDX-License-Identifier: GPL-3.0-or-later
"""The paper's experiment (§4): synthetic level-shift errors on BVH clips, refined and scored.

Runs on BVH files without Blender, through the same `engine.refine_chains` the add-on
uses. Two protocols: `plain` (the paper's), and `natural` (the clip first gets natural
child twist and rotation jitter, as full 3-DOF solver output has, before errors are
injected). Per joint type it gathers FSR, MAE, RMSE and RER, and the change made to
frames without error and to clean clips.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import bvh as bvh_io
from . import engine, metrics, synthetic
from .chains import Chain, detect_chains

PROTOCOLS = ("plain", "natural")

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
    """What the experiment needs of a BVH clip: chains, their geometry, local rotations."""

    chains: list[Chain]
    geometries: dict[Chain, engine.ChainGeometry]
    rotations: dict[str, np.ndarray]
    fps: float


def joint_type(name: str) -> str:
    """'LeftUpLeg' -> 'UpLeg': the joint type the paper reports per."""
    for side in ("Left", "Right"):
        if name.startswith(side):
            return name[len(side) :]
    return name


def bvh_skeleton(clip: bvh_io.BVH) -> Skeleton:
    """Chains found from the joint names, with rest geometry from the offsets."""
    chains = list(detect_chains(bvh_io.bone_records(clip)))
    geometries = {chain: bvh_io.chain_geometry(clip, chain) for chain in chains}
    bones = sorted({b for c in chains for b in (c.parent, c.child)})
    rotations = {b: clip.local_rotations(clip.index(b)) for b in bones}
    return Skeleton(chains, geometries, rotations, clip.fps)


@dataclass
class Tally:
    """Accumulated figures for one estimator under one protocol."""

    overall: metrics.ErrorStats = field(default_factory=metrics.ErrorStats)
    joints: dict[str, metrics.ErrorStats] = field(default_factory=dict)
    collateral: metrics.ChangeStats = field(default_factory=metrics.ChangeStats)
    clean: metrics.ChangeStats = field(default_factory=metrics.ChangeStats)


def _child_axes(skel: Skeleton) -> dict[Chain, np.ndarray]:
    """Each chain child's own bone axis, in its frame, for natural twist."""
    axes = {}
    for chain, geom in skel.geometries.items():
        own = geom.grandchild_dir if chain.grandchild is not None else geom.axis_in_child
        axes[chain] = own
    return axes


def score_clip(
    skel: Skeleton,
    rng: np.random.Generator,
    tallies: dict[str, Tally],
    *,
    protocol: str = "plain",
    threshold: float = engine.DEFAULT_THRESHOLD,
) -> None:
    """Inject errors into one clip, refine it with each estimator in `tallies`, and score it."""
    truth = skel.rotations
    if protocol == "natural":
        truth = synthetic.add_natural_motion(truth, skel.chains, _child_axes(skel), skel.fps, rng)
    elif protocol != "plain":
        raise ValueError(f"unknown protocol {protocol!r}")
    corrupted, errors = synthetic.inject_level_shifts(truth, skel.chains, skel.geometries, rng)
    samples = next(iter(truth.values())).shape[0]
    masks = synthetic.error_masks(errors, samples)
    for estimator, tally in tallies.items():
        settings = engine.RefineSettings(threshold=threshold, estimator=estimator)
        refined = engine.refine_chains(corrupted, skel.chains, skel.geometries, fps=skel.fps, settings=settings)[0]
        untouched = engine.refine_chains(truth, skel.chains, skel.geometries, fps=skel.fps, settings=settings)[0]
        for err in errors:
            span = slice(err.first, err.last + 1)
            bone = err.chain.parent
            before = metrics.error_degrees(corrupted[bone][span], truth[bone][span])
            after = metrics.error_degrees(refined[bone][span], truth[bone][span])
            tally.overall.add(before, after)
            tally.joints.setdefault(joint_type(bone), metrics.ErrorStats()).add(before, after)
        for bone in truth:
            clean_frames = ~masks.get(bone, np.zeros(samples, dtype=bool))
            tally.collateral.add(metrics.error_degrees(refined[bone], truth[bone])[clean_frames])
            tally.clean.add(metrics.error_degrees(untouched[bone], truth[bone]))


def throughput(skeletons: list[Skeleton], estimator: str = "kinematic", repeats: int = 3) -> float:
    """Chain-frames per second of refine_chains over the clips, best of `repeats` passes."""
    settings = engine.RefineSettings(estimator=estimator)
    work = sum(len(s.chains) * next(iter(s.rotations.values())).shape[0] for s in skeletons)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for s in skeletons:
            engine.refine_chains(s.rotations, s.chains, s.geometries, fps=s.fps, settings=settings)
        best = min(best, time.perf_counter() - start)
    return work / best


def load(paths, drop_first: int = 0, every: int = 1) -> list[Skeleton]:
    """The clips as Skeletons. Unreadable clips raise.

    drop_first: frames cut from the start (1 drops the T-pose frame that Hahne's CMU
    release adds). every: keep every n-th frame, so 120 fps clips play at 60 or 30 fps.
    """
    skeletons = []
    for path in paths:
        skel = bvh_skeleton(bvh_io.read(path))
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
) -> dict[str, dict[str, Tally]]:
    """protocol -> estimator -> Tally over every clip and seed."""
    results = {p: {e: Tally() for e in estimators} for p in protocols}
    for protocol in protocols:
        for seed in seeds:
            # One stream per protocol and seed: every estimator sees the same errors.
            rng = np.random.default_rng(seed)
            for skel in skeletons:
                score_clip(skel, rng, results[protocol], protocol=protocol, threshold=threshold)
    return results
