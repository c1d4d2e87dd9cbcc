# SPDX-License-Identifier: GPL-3.0-or-later
"""What the numpy tests share (and the Blender tests reuse): a limb motion with injected twist
errors, and humanoid rigs of every name family.

The rigs are built from one humanoid layout (armature space, Z up, the character's left at
+X) and a name family; tests/blender/test_chains_blender.py builds the same rigs as real
armatures.
"""

from __future__ import annotations

import copy
import ctypes
import hashlib
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twist_refiner.core import bvh as B
from twist_refiner.core import engine, sample, synthetic
from twist_refiner.core import quaternion as Q
from twist_refiner.core.bvh_import import joint_geometry
from twist_refiner.core.chains import Chain, detect_chains

# --- Files ---------------------------------------------------------------------------------


def twisted_walk_file(path: Path, seed: int = 0) -> Path:
    """The sample walk (its forearms and shins twist: full 3-DOF joints) with the paper's errors, written to `path`."""
    clean = sample.walk(seconds=2.0, seed=seed)
    twisted, _errors, columns = sample.with_twist_errors(clean, np.random.default_rng(seed))
    B.write(path, twisted, columns)
    return path


def console(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    """The `twist-refiner` console command as a user runs it, in its own process."""
    return subprocess.run(
        [sys.executable, "-m", "twist_refiner.pipeline.cli", *map(str, args)],
        cwd=Path(__file__).resolve().parents[2],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


REVIEWED_WALK = {"held": ("LeftArm", 101, 200, 4.0), "clear": ("RightUpLeg", 251, 260, 40.0)}
"""The errors of `reviewed_walk_file`: bone, first and last frame (counted from 1), degrees."""


def reviewed_walk_file(path: Path) -> tuple[B.BVH, B.BVH]:
    """The sample walk with two errors, written to `path`: a 4° offset on the left upper arm for
    100 frames, which a default run holds for review (slight and long), and a 40° one on the right
    thigh for 10 frames, which it corrects. Returns (clean, twisted)."""
    clean = sample.walk(seconds=3.0, seed=0)
    twisted = copy.deepcopy(clean)
    chains = {c.parent: c for c in detect_chains(B.bone_records(clean)).chains}
    for bone, first, last, degrees in REVIEWED_WALK.values():
        chain = chains[bone]
        parent, child = twisted.index(chain.parent), twisted.index(chain.child)
        offset = np.zeros(clean.frame_count)
        offset[first - 1 : last] = np.radians(degrees)
        p, c = engine.add_twist(
            twisted.local_rotations(parent), twisted.local_rotations(child), joint_geometry(clean, chain), offset
        )
        twisted.set_local_rotations(parent, p)
        twisted.set_local_rotations(child, c)
    B.write(path, twisted)
    return clean, twisted


HINGE_EVENT = ("05_13", "RightArm", 434, 444)
"""A real error across the elbow (issue 13): CMU 05_13's upper arm flips its roll by ~160° over
frames 434-444 while the forearm, a hinge, does not twist and the hand turns the other way."""


@dataclass(frozen=True)
class HingeEventOutcome:
    """What a default run's report and output file say about `HINGE_EVENT`."""

    chain: dict | None  # the report's chain from the upper arm across the elbow, if any
    interval: dict | None  # the report's largest interval of that chain over the event's frames
    arm_moved: float  # degrees: the largest change of the upper arm's rotation over the event
    hand_moved: float  # degrees: the largest change of the hand's global orientation, every frame
    forearm_changed: bool  # any of the forearm's rotation values rewritten


def hinge_event_outcome(src: Path, out: Path, record: dict) -> HingeEventOutcome:
    """Read the default run on `HINGE_EVENT`'s clip: `record` is its file entry in the report."""
    from twist_refiner.core.experiment import global_rotation

    _name, parent, first, last = HINGE_EVENT
    chains = [c for a in record["armatures"] for c in a["chains"] if c["parent"] == parent and c.get("middle")]
    chain_rows = [iv for iv in record["intervals"] if (iv["bone"], iv["child"]) == (parent, "RightHand")]
    hits = [iv for iv in chain_rows if first <= iv["last_frame"] and iv["first_frame"] <= last]
    before, after = B.read(src), B.read(out)
    arm = before.index(parent)
    span = slice(first - 1, last)  # frames count from 1
    arm_moved = np.degrees(Q.angle_between(after.local_rotations(arm)[span], before.local_rotations(arm)[span]))
    hand = np.degrees(
        Q.angle_between(global_rotation(after, {}, "RightHand"), global_rotation(before, {}, "RightHand"))
    )
    forearm = before.rotation_columns(before.index("RightForeArm"))
    return HingeEventOutcome(
        chains[0] if chains else None,
        max(hits, key=lambda iv: abs(iv["peak"])) if hits else None,
        float(arm_moved.max()),
        float(hand.max()),
        bool(np.any(after.motion[:, forearm] != before.motion[:, forearm])),
    )


class _Mallinfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in (
            "arena",
            "ordblks",
            "smblks",
            "hblks",
            "hblkhd",
            "usmblks",
            "fsmblks",
            "uordblks",
            "fordblks",
            "keepcost",
        )
    ]


def arrays_mapped_apart() -> int:
    """Of 32 arrays of 2 MiB alive at once, how many glibc mapped on their own rather than placed in its
    heap, by its own count of mapped chunks (mallinfo2; page-fault counts read 0 on some machines).
    Held together, so that a free chunk the process happens to have takes one at most, not all of
    them in turn. -1 where the C library has no mallinfo2."""
    mallinfo2 = getattr(ctypes.CDLL(None), "mallinfo2", None)
    if mallinfo2 is None:
        return -1
    mallinfo2.restype = _Mallinfo2
    before = mallinfo2().hblks
    arrays = [np.ones(1 << 18) for _ in range(32)]
    mapped = mallinfo2().hblks - before
    del arrays
    return mapped


def digest(path: Path) -> str:
    """The file's SHA-256: to show that an input was not written."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def motion_tokens(text: str) -> np.ndarray:
    """The MOTION values of a BVH text as the strings written in it."""
    return np.array(text[B._motion_values_start(text) :].split())


def daz_hinge_errors(path, seed: int = 0):
    """A CMU clip on a Daz-like rig (`sample.split_twist_joints`), and a copy with roll errors on both
    upper arms' twist bones, counter-rotated on the forearms' twist bones across the elbow, and on the
    left thigh's twist bone, counter-rotated on the foot across the knee."""
    cmu = B.read(path)
    daz = B.parse(B.dumps(sample.split_twist_joints(cmu)))
    chains = [Chain(f"{s}ShldrTwist", f"{s}ForearmTwist", f"{s}Hand", (f"{s}ForearmBend",)) for s in "lr"]
    chains.append(Chain("lThighTwist", "lFoot", "lToe", ("lShin",)))
    twisted, errors, columns = sample.with_twist_errors(
        daz, np.random.default_rng(seed), chains=chains, targets=3, magnitude=(20.0, 120.0)
    )
    return cmu, daz, B.parse(B.dumps(twisted, columns)), errors


# --- A limb in motion ---------------------------------------------------------------------

AXIS = np.array([0.0, 1.0, 0.0])
REST = Q.from_axis_angle([0.0, 0.0, 1.0], np.radians(10.0))  # child rest slightly off the parent's
GEOMETRY = engine.ChainGeometry(AXIS, REST, np.array([0.0, 1.0, 0.0]))


def limb_motion(seconds: float, fps: float, seed: int = 0, twist_speed: float = 0.0, child_twist: float = 0.0):
    """A smooth arm-like motion: parent swings and twists, child bends like an elbow.

    twist_speed adds a steady intended parent twist (degrees per second); child_twist adds
    a natural child twist about its own axis (peak degrees).
    """
    rng = np.random.default_rng(seed)
    n = round(seconds * fps)
    t = np.arange(n) / fps
    swing = synthetic.smooth_noise(n, fps, rng, 60.0)
    swing_dir = np.stack((np.cos(0.3 * t), np.zeros(n), np.sin(0.3 * t)), axis=1)
    twist = synthetic.smooth_noise(n, fps, rng, 40.0) + np.radians(twist_speed) * t
    parent = Q.multiply(Q.from_axis_angle(swing_dir, swing), Q.from_axis_angle(AXIS, twist))
    bend = np.abs(synthetic.smooth_noise(n, fps, rng, 70.0)) + np.radians(5.0)
    child = Q.from_axis_angle([1.0, 0.0, 0.0], bend)
    if child_twist:
        child = Q.multiply(child, Q.from_axis_angle(AXIS, synthetic.smooth_noise(n, fps, rng, child_twist)))
    return parent, child


def inject(parent, child, intervals):
    """intervals: (first, last, degrees)."""
    offset = np.zeros(len(parent))
    for first, last, deg in intervals:
        offset[first : last + 1] = np.radians(deg)
    return engine.add_twist(parent, child, GEOMETRY, offset)


def child_global(parent, child, geometry=GEOMETRY):
    return Q.multiply(Q.multiply(parent, geometry.child_rest), child)


# --- Humanoid rigs ------------------------------------------------------------------------

# Left-side heads (metres); the right side mirrors X.
LAYOUT: dict[str, tuple[float, float, float]] = {
    "hips": (0.0, 0.0, 1.0),
    "spine": (0.0, 0.01, 1.12),
    "chest": (0.0, 0.0, 1.3),
    "neck": (0.0, 0.0, 1.5),
    "head": (0.0, -0.01, 1.6),
    "hip": (0.0, 0.0, 1.0),
    "shoulder": (0.03, 0.0, 1.45),
    "upper_arm": (0.18, 0.0, 1.45),
    "forearm": (0.46, 0.02, 1.45),
    "hand": (0.72, 0.0, 1.45),
    "finger": (0.8, 0.0, 1.45),
    "thumb": (0.75, -0.03, 1.43),
    "thigh": (0.1, 0.0, 0.95),
    "shin": (0.1, -0.01, 0.52),
    "foot": (0.1, 0.02, 0.1),
    "toe": (0.1, -0.1, 0.02),
}
PARENT = {
    "hips": None,
    "spine": "hips",
    "chest": "spine",
    "neck": "chest",
    "head": "neck",
    "shoulder": "chest",
    "upper_arm": "shoulder",
    "forearm": "upper_arm",
    "hand": "forearm",
    "finger": "hand",
    "thumb": "hand",
    "hip": "hips",
    "thigh": "hip",
    "shin": "thigh",
    "foot": "shin",
    "toe": "foot",
}
NEXT = {
    "hips": "spine",
    "spine": "chest",
    "chest": "neck",
    "neck": "head",
    "shoulder": "upper_arm",
    "upper_arm": "forearm",
    "forearm": "hand",
    "hand": "finger",
    "hip": "thigh",
    "thigh": "shin",
    "shin": "foot",
    "foot": "toe",
}
LEAF_TAIL = {"head": (0, 0, 0.15), "finger": (0.06, 0, 0), "thumb": (0.03, -0.03, 0), "toe": (0, -0.07, 0)}
CENTRE = ("hips", "spine", "chest", "neck", "head")
SIDED = ("hip", "shoulder", "upper_arm", "forearm", "hand", "finger", "thumb", "thigh", "shin", "foot", "toe")
CHAIN_ROLES = (
    ("shoulder", "upper_arm", "forearm"),
    ("upper_arm", "forearm", "hand"),
    ("forearm", "hand", "finger"),
    ("thigh", "shin", "foot"),
    ("shin", "foot", "toe"),
)


@dataclass
class Family:
    """A naming family: templates per role; {Side}=Left/Right, {S}=L/R, {s}=l/r.

    inline: role -> template of a twist segment inserted between the role and its next bone.
    helpers: template -> role of a leaf twist helper lying on that role's segment.
    copies: more complete name sets built as separate trees (Rigify ORG- beside DEF-).
    loose: (name template, parent role) of extra bones that are no chain bones.
    """

    names: dict[str, str]
    inline: dict[str, str] = field(default_factory=dict)
    helpers: dict[str, str] = field(default_factory=dict)
    copies: list[dict[str, str]] = field(default_factory=list)
    loose: list[tuple[str, str | None]] = field(default_factory=list)


def fmt(template: str, side: str) -> str:
    return template.format(Side={"L": "Left", "R": "Right"}[side], S=side, s=side.lower())


def _sided(names: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in names.items() if k in SIDED}


def _head(role: str, side: str | None) -> np.ndarray:
    h = np.array(LAYOUT[role])
    if side == "R":
        h[0] = -h[0]
    return h


def _nearest(names: dict[str, str], role: str | None) -> str | None:
    while role is not None and role not in names:
        role = PARENT[role]
    return role


def humanoid_bones(family: Family) -> list[tuple[str, str | None, np.ndarray, np.ndarray]]:
    """(name, parent, head, tail) of a humanoid built with `family`'s names."""
    bones: list[tuple[str, str | None, np.ndarray, np.ndarray]] = []
    for names in [family.names, *family.copies]:
        for side in (None, "L", "R"):
            roles = CENTRE if side is None else SIDED
            for role in roles:
                if role not in names:
                    continue
                name = fmt(names[role], side) if side else names[role]
                parent_role = _nearest(names, PARENT[role])
                parent_side = side if parent_role in SIDED else None
                parent = None
                if parent_role is not None:
                    parent = fmt(names[parent_role], parent_side) if parent_side else names[parent_role]
                    if names is family.names and parent_role in family.inline:
                        parent = fmt(family.inline[parent_role], side) if side else family.inline[parent_role]
                head = _head(role, side)
                nxt = _nearest_child(names, role)
                tail = (
                    _head(nxt, side if nxt in SIDED else None)
                    if nxt
                    else head + np.array(LEAF_TAIL.get(role, (0, 0, 0.1)))
                )
                if names is family.names and role in family.inline:
                    mid = (head + tail) / 2
                    bones.append((name, parent, head, mid))
                    bones.append((fmt(family.inline[role], side) if side else family.inline[role], name, mid, tail))
                else:
                    bones.append((name, parent, head, tail))
    by_name = {b[0]: b for b in bones}
    for template, role in family.helpers.items():
        for side in ("L", "R"):
            base = by_name[fmt(family.names[role], side)]
            nxt = _head(_nearest_child(family.names, role), side)
            mid = (_head(role, side) + nxt) / 2
            bones.append((fmt(template, side), base[0], mid, mid + (nxt - mid) * 0.4))
    for template, role in family.loose:
        for side in ("L", "R"):
            parent = fmt(family.names[role], side) if role in SIDED else (family.names[role] if role else None)
            head = _head(role, side) if role else np.zeros(3)
            bones.append((fmt(template, side), parent, head + np.array([0, 0.1, 0]), head + np.array([0, 0.2, 0])))
    return bones


def _nearest_child(names: dict[str, str], role: str) -> str | None:
    nxt = NEXT.get(role)
    while nxt is not None and nxt not in names:
        nxt = NEXT.get(nxt)
    return nxt


def roll_bone(family: Family, role: str, side: str) -> str | None:
    """The bone that holds a role's roll: the role's own bone, or the named twist bone of a split
    segment (Daz); None for a segment split into halves whose names do not say (Rigify, MakeHuman)."""
    if role not in family.inline:
        return fmt(family.names[role], side)
    template = family.inline[role]
    return fmt(template, side) if "twist" in template.lower() else None


def expected_chains(family: Family) -> list[Chain]:
    names = family.names
    out = []
    for side in ("L", "R"):
        for roles in CHAIN_ROLES:
            if roles[0] in names and roles[1] in names:
                parent = roll_bone(family, roles[0], side)
                if parent is None:
                    continue
                grand = fmt(names[roles[2]], side) if roles[2] in names else None
                above = (fmt(names[roles[0]], side),) if roles[0] in family.inline else ()
                out.append(Chain(parent, fmt(names[roles[1]], side), grand, (), above))
    return out


def records(bones) -> list[tuple[str, str | None, np.ndarray]]:
    return [(name, parent, head) for name, parent, head, _tail in bones]


CMU = Family(
    {
        "hips": "Hips",
        "spine": "Spine",
        "chest": "Spine1",
        "neck": "Neck",
        "head": "Head",
        "hip": "{S}HipJoint",
        "shoulder": "{Side}Shoulder",
        "upper_arm": "{Side}Arm",
        "forearm": "{Side}ForeArm",
        "hand": "{Side}Hand",
        "finger": "{Side}FingerBase",
        "thumb": "{S}Thumb",
        "thigh": "{Side}UpLeg",
        "shin": "{Side}Leg",
        "foot": "{Side}Foot",
        "toe": "{Side}ToeBase",
    }
)


def _mixamo(prefix: str) -> Family:
    n = {k: prefix + v for k, v in CMU.names.items() if k not in ("hip", "finger", "thumb")}
    n.update(finger=prefix + "{Side}HandMiddle1", thumb=prefix + "{Side}HandThumb1")
    return Family(n)


_RIGIFY = {
    "hips": "{P}spine",
    "spine": "{P}spine.001",
    "chest": "{P}spine.003",
    "neck": "{P}spine.004",
    "head": "{P}spine.006",
    "shoulder": "{P}shoulder.{S}",
    "upper_arm": "{P}upper_arm.{S}",
    "forearm": "{P}forearm.{S}",
    "hand": "{P}hand.{S}",
    "finger": "{P}f_middle.01.{S}",
    "thumb": "{P}thumb.01.{S}",
    "thigh": "{P}thigh.{S}",
    "shin": "{P}shin.{S}",
    "foot": "{P}foot.{S}",
    "toe": "{P}toe.{S}",
}


def _rigify(prefix: str) -> dict[str, str]:
    return {k: v.replace("{P}", prefix) for k, v in _RIGIFY.items()}


FAMILIES: dict[str, Family] = {
    "cmu": CMU,
    "mixamo": _mixamo("mixamorig:"),
    "mixamo_numbered": _mixamo("mixamorig12:"),
    "rigify_def": Family(
        _rigify("DEF-"),
        inline={
            "upper_arm": "DEF-upper_arm.{S}.001",
            "forearm": "DEF-forearm.{S}.001",
            "thigh": "DEF-thigh.{S}.001",
            "shin": "DEF-shin.{S}.001",
        },
        copies=[_rigify("ORG-")],
        loose=[
            ("upper_arm_fk.{S}", "shoulder"),
            ("upper_arm_ik.{S}", None),
            ("hand_ik.{S}", None),
            ("MCH-upper_arm_ik.{S}", None),
            ("upper_arm_tweak.{S}", "upper_arm"),
        ],
    ),
    "rigify_org": Family(_rigify("ORG-")),
    "makehuman": Family(
        {
            "hips": "root",
            "spine": "spine04",
            "chest": "spine01",
            "neck": "neck01",
            "head": "head",
            "hip": "pelvis.{S}",
            "shoulder": "clavicle.{S}",
            "upper_arm": "upperarm01.{S}",
            "forearm": "lowerarm01.{S}",
            "hand": "wrist.{S}",
            "finger": "finger3-1.{S}",
            "thigh": "upperleg01.{S}",
            "shin": "lowerleg01.{S}",
            "foot": "foot.{S}",
            "toe": "toe1-1.{S}",
        },
        inline={
            "shoulder": "shoulder01.{S}",
            "upper_arm": "upperarm02.{S}",
            "forearm": "lowerarm02.{S}",
            "thigh": "upperleg02.{S}",
            "shin": "lowerleg02.{S}",
        },
    ),
    "unreal": Family(
        {
            "hips": "pelvis",
            "spine": "spine_01",
            "chest": "spine_03",
            "neck": "neck_01",
            "head": "head",
            "shoulder": "clavicle_{s}",
            "upper_arm": "upperarm_{s}",
            "forearm": "lowerarm_{s}",
            "hand": "hand_{s}",
            "finger": "middle_01_{s}",
            "thumb": "thumb_01_{s}",
            "thigh": "thigh_{s}",
            "shin": "calf_{s}",
            "foot": "foot_{s}",
            "toe": "ball_{s}",
        },
        helpers={
            "upperarm_twist_01_{s}": "upper_arm",
            "lowerarm_twist_01_{s}": "forearm",
            "thigh_twist_01_{s}": "thigh",
            "calf_twist_01_{s}": "shin",
        },
        loose=[("ik_hand_{s}", None), ("ik_foot_{s}", None)],
    ),
    "character_creator": Family(
        {
            "hips": "CC_Base_Hip",
            "spine": "CC_Base_Waist",
            "chest": "CC_Base_Spine02",
            "neck": "CC_Base_NeckTwist01",
            "head": "CC_Base_Head",
            "shoulder": "CC_Base_{S}_Clavicle",
            "upper_arm": "CC_Base_{S}_Upperarm",
            "forearm": "CC_Base_{S}_Forearm",
            "hand": "CC_Base_{S}_Hand",
            "finger": "CC_Base_{S}_Mid1",
            "thumb": "CC_Base_{S}_Thumb1",
            "thigh": "CC_Base_{S}_Thigh",
            "shin": "CC_Base_{S}_Calf",
            "foot": "CC_Base_{S}_Foot",
            "toe": "CC_Base_{S}_ToeBase",
        },
        helpers={
            "CC_Base_{S}_UpperarmTwist01": "upper_arm",
            "CC_Base_{S}_ForearmTwist01": "forearm",
            "CC_Base_{S}_ThighTwist01": "thigh",
            "CC_Base_{S}_CalfTwist01": "shin",
            "CC_Base_{S}_ElbowShareBone": "forearm",
        },
    ),
    "daz_genesis8": Family(
        {
            "hips": "hip",
            "spine": "abdomenLower",
            "chest": "chestUpper",
            "neck": "neckLower",
            "head": "head",
            "shoulder": "{s}Collar",
            "upper_arm": "{s}ShldrBend",
            "forearm": "{s}ForearmBend",
            "hand": "{s}Hand",
            "finger": "{s}Mid1",
            "thumb": "{s}Thumb1",
            "thigh": "{s}ThighBend",
            "shin": "{s}Shin",
            "foot": "{s}Foot",
            "toe": "{s}Toe",
        },
        inline={"upper_arm": "{s}ShldrTwist", "forearm": "{s}ForearmTwist", "thigh": "{s}ThighTwist"},
    ),
    "daz_genesis3": Family(
        {
            "hips": "hip",
            "spine": "abdomen",
            "chest": "chest",
            "neck": "neck",
            "head": "head",
            "shoulder": "{s}Collar",
            "upper_arm": "{s}Shldr",
            "forearm": "{s}ForeArm",
            "hand": "{s}Hand",
            "finger": "{s}Index1",
            "thigh": "{s}Thigh",
            "shin": "{s}Shin",
            "foot": "{s}Foot",
            "toe": "{s}Toe",
        }
    ),
    "biped": Family(
        {
            "hips": "Bip01 Pelvis",
            "spine": "Bip01 Spine",
            "chest": "Bip01 Spine1",
            "neck": "Bip01 Neck",
            "head": "Bip01 Head",
            "shoulder": "Bip01 {S} Clavicle",
            "upper_arm": "Bip01 {S} UpperArm",
            "forearm": "Bip01 {S} Forearm",
            "hand": "Bip01 {S} Hand",
            "finger": "Bip01 {S} Finger2",
            "thigh": "Bip01 {S} Thigh",
            "shin": "Bip01 {S} Calf",
            "foot": "Bip01 {S} Foot",
            "toe": "Bip01 {S} Toe0",
        },
        helpers={"Bip01 {S} UpArmTwist": "upper_arm", "Bip01 {S} ForeTwist": "forearm"},
    ),
    "biped_001": Family(
        {
            "hips": "Bip001 Pelvis",
            "upper_arm": "Bip001 {S} UpperArm",
            "forearm": "Bip001 {S} Forearm",
            "hand": "Bip001 {S} Hand",
            "thigh": "Bip001 {S} Thigh",
            "shin": "Bip001 {S} Calf",
            "foot": "Bip001 {S} Foot",
        },
        helpers={"Bip001 {S} UpArmTwist": "upper_arm"},
    ),
    "dot_l": Family(
        {
            "hips": "hips",
            "chest": "chest",
            "shoulder": "shoulder.{S}",
            "upper_arm": "upper_arm.{S}",
            "forearm": "forearm.{S}",
            "hand": "hand.{S}",
            "thigh": "thigh.{S}",
            "shin": "shin.{S}",
            "foot": "foot.{S}",
            "toe": "toe.{S}",
        },
        helpers={"upper_arm_twist.{S}": "upper_arm", "forearm_roll.{S}": "forearm"},
    ),
    "underscore_lower": Family(
        {
            "hips": "pelvis",
            "chest": "chest",
            "upper_arm": "upper_arm_{s}",
            "forearm": "forearm_{s}",
            "hand": "hand_{s}",
            "thigh": "thigh_{s}",
            "shin": "shin_{s}",
            "foot": "foot_{s}",
        }
    ),
    "underscore_upper_dash": Family(
        {
            "hips": "Hips",
            "shoulder": "Clavicle-{S}",
            "upper_arm": "UpperArm_{S}",
            "forearm": "LowerArm_{S}",
            "hand": "Hand_{S}",
            "thigh": "UpperLeg-{S}",
            "shin": "LowerLeg-{S}",
            "foot": "Foot-{S}",
            "toe": "Toe-{S}",
        }
    ),
    "prefix_l": Family(
        {
            "hips": "Pelvis",
            "chest": "Chest",
            "shoulder": "{S}_Shoulder",
            "upper_arm": "{S}_UpperArm",
            "forearm": "{S}_ForeArm",
            "hand": "{S}_Hand",
            "finger": "{S}_Index1",
            "thigh": "{S}_Thigh",
            "shin": "{S}_Shin",
            "foot": "{S}_Foot",
            "toe": "{S}_Toe",
        }
    ),
    "left_right_words": Family(
        {
            "hips": "Hips",
            "chest": "Chest",
            "upper_arm": "Upper_Arm_{Side}",
            "forearm": "Forearm_{Side}",
            "hand": "Hand_{Side}",
            "thigh": "Thigh_{Side}",
            "shin": "Shin_{Side}",
            "foot": "Foot_{Side}",
        }
    ),
}
