# SPDX-License-Identifier: GPL-3.0-or-later
"""The built-in sample clip (a humanoid walking, made from formulas, no data files), and
twist errors injected into any BVH clip for the demo and the tests.

The skeleton uses the CMU / MotionBuilder joint names and hierarchy so that automatic
chain detection, the demo and the tests see what a user's mocap clip looks like. The
motion is a gait cycle: leg swing, knee bend, foot roll, opposite arm swing, elbow bend,
pelvis sway and a counter-rotating torso, with the natural twist real limbs show
(thigh and upper-arm rotation, forearm pronation), so detection has real twist to
leave alone. BVH axes: Y up, the character walks along +Z, its left is +X.
"""

from __future__ import annotations

import copy

import numpy as np

from . import bvh as B
from . import quaternion as Q
from .bvh import BVH, Joint
from .bvh_import import joint_geometry
from .chains import Chain, detect_chains
from .synthetic import InjectedError, inject_level_shifts

ROOT_CHANNELS = ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]
JOINT_CHANNELS = ["Zrotation", "Yrotation", "Xrotation"]

# (name, parent, offset in cm, End Site offset or None), parents listed before children.
_LEFT_LEG = [
    ("LeftUpLeg", "Hips", (9.0, -6.0, 0.0), None),
    ("LeftLeg", "LeftUpLeg", (0.0, -43.0, 0.0), None),
    ("LeftFoot", "LeftLeg", (0.0, -41.0, -1.0), None),
    ("LeftToeBase", "LeftFoot", (0.0, -6.0, 12.0), (0.0, 0.0, 6.0)),
]
_TORSO = [
    ("Spine", "Hips", (0.0, 9.0, -1.0), None),
    ("Spine1", "Spine", (0.0, 18.0, 0.0), None),
    ("Neck", "Spine1", (0.0, 22.0, 1.0), None),
    ("Head", "Neck", (0.0, 9.0, 2.0), (0.0, 17.0, 0.0)),
]
_LEFT_ARM = [
    ("LeftShoulder", "Spine1", (3.0, 18.0, 0.0), None),
    ("LeftArm", "LeftShoulder", (15.0, 0.0, 0.0), None),
    ("LeftForeArm", "LeftArm", (28.0, 0.0, 0.0), None),
    ("LeftHand", "LeftForeArm", (25.0, 0.0, 0.0), (17.0, 0.0, 0.0)),
]

HIP_HEIGHT = 96.0
"""Root height in cm with the legs straight (hip, knee and ankle offsets add up to 90, the foot to 6)."""

STEP_SECONDS = 1.1
"""Length of one gait cycle (two steps)."""

SPEED = 125.0
"""Walking speed in cm/s."""


def _mirror(name: str) -> str:
    return name.replace("Left", "Right")


def _skeleton() -> list[tuple[str, str | None, tuple, tuple | None]]:
    """The joint table in file order: Hips, legs, then torso with the arms under Spine1."""
    rows: list[tuple[str, str | None, tuple, tuple | None]] = [("Hips", None, (0.0, 0.0, 0.0), None)]
    for side in (False, True):
        for name, parent, off, end in _LEFT_LEG:
            if side:
                name, parent = _mirror(name), _mirror(parent)
                off = (0.0 - off[0], off[1], off[2])
                end = None if end is None else (0.0 - end[0], end[1], end[2])
            rows.append((name, parent, off, end))
    rows += _TORSO  # then both arms, which hang from Spine1 beside the Neck
    for side in (False, True):
        for name, parent, off, end in _LEFT_ARM:
            if side:
                name, parent = _mirror(name), _mirror(parent)
                off = (0.0 - off[0], off[1], off[2])
                end = None if end is None else (0.0 - end[0], end[1], end[2])
            rows.append((name, parent, off, end))
    return rows


def _rot(axis: str, degrees: np.ndarray) -> np.ndarray:
    e = np.zeros(3)
    e["XYZ".index(axis)] = 1.0
    return Q.from_axis_angle(e, np.radians(degrees))


def _chain(*rotations: np.ndarray) -> np.ndarray:
    """Compose rotations, the first one applied last (outermost), like matrix products."""
    out = rotations[0]
    for r in rotations[1:]:
        out = Q.multiply(out, r)
    return out


def _bump(phase: np.ndarray, centre: float, width: float) -> np.ndarray:
    """A smooth peak of height 1 at gait phase `centre` (share of the cycle), periodic."""
    d = Q.wrap(phase - 2.0 * np.pi * centre)
    return np.exp(-0.5 * (d / (2.0 * np.pi * width)) ** 2)


def _left_side(phase: np.ndarray, wobble) -> dict[str, np.ndarray]:
    """Local rotations of the left limbs at gait phase `phase` (radians, 0 = left heel strike).

    Stance is the first 60% of the cycle, swing the rest: the hip flexes forward at heel
    strike and extends at toe-off, the knee bends a little in stance and about 60° in
    swing, and the left arm swings opposite the left leg.
    """
    s, c = np.sin(phase), np.cos(phase)
    # Leg: flexion about X (negative brings the foot forward), a little abduction and the
    # thigh's natural rotation about its own axis (Y).
    hip_flex = 8.0 + 20.0 * np.cos(phase - 0.3)
    up_leg = _chain(_rot("X", -hip_flex), _rot("Z", 3.0 + 2.0 * s), _rot("Y", 6.0 * s + wobble(4.0)))
    knee = 4.0 + 14.0 * _bump(phase, 0.14, 0.06) + 58.0 * _bump(phase, 0.72, 0.08)
    leg = _chain(_rot("X", knee), _rot("Y", 3.0 * c))
    ankle = 6.0 * _bump(phase, 0.02, 0.04) - 10.0 * _bump(phase, 0.45, 0.08) + 14.0 * _bump(phase, 0.62, 0.05)
    foot = _chain(_rot("X", ankle), _rot("Z", 2.0 * s))
    toe = _rot("X", -20.0 * _bump(phase, 0.55, 0.05))
    # Arm: from the T-pose down along the body (about Z), swinging opposite the leg (about X
    # after the drop, positive is backwards), upper-arm rotation about its own axis (X),
    # and an elbow bending forward (negative Y) most in the forward swing.
    shoulder = _chain(_rot("Z", 2.0 * np.sin(2.0 * phase)), _rot("Y", -2.0 * c))
    arm = _chain(_rot("X", 16.0 * c), _rot("Z", -78.0 + 2.0 * s), _rot("X", 12.0 * c + wobble(5.0)))
    elbow = 15.0 + 15.0 * np.clip(-c, 0.0, None) + wobble(2.0)
    fore_arm = _chain(_rot("Y", -elbow), _rot("X", 20.0 + 10.0 * np.sin(phase + 0.5) + wobble(4.0)))
    hand = _chain(_rot("Z", -6.0 + 3.0 * s), _rot("Y", 4.0 * c))
    return {
        "LeftUpLeg": up_leg,
        "LeftLeg": leg,
        "LeftFoot": foot,
        "LeftToeBase": toe,
        "LeftShoulder": shoulder,
        "LeftArm": arm,
        "LeftForeArm": fore_arm,
        "LeftHand": hand,
    }


def _mirror_rotation(q: np.ndarray) -> np.ndarray:
    """The rotation reflected through the character's median (YZ) plane: (w, x, -y, -z)."""
    return q * np.array([1.0, 1.0, -1.0, -1.0])


def walk(seconds: float = 4.0, fps: float = 120.0, seed: int = 0) -> BVH:
    """A walking clip of `seconds` at `fps` as a BVH with ZYX rotation channels.

    `seed` varies the small smooth irregularities, so several distinct clips can be made.
    """
    if seconds <= 0 or fps <= 0:
        raise ValueError("seconds and fps must be positive")
    rng = np.random.default_rng(seed)
    frames = max(3, round(seconds * fps))
    t = np.arange(frames) / fps
    phase = 2.0 * np.pi * t / STEP_SECONDS

    def wobble(amplitude: float) -> np.ndarray:
        """A smooth irregular signal (degrees) of about `amplitude`, slower than the gait."""
        out = np.zeros(frames)
        for _ in range(3):
            out += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * rng.uniform(0.15, 0.7) * t + rng.uniform(0, 2 * np.pi))
        return amplitude * out / 2.0

    rows = _skeleton()
    names = [r[0] for r in rows]
    joints: list[Joint] = []
    start = 0
    for name, parent, offset, end in rows:
        channels = ROOT_CHANNELS if parent is None else JOINT_CHANNELS
        joints.append(
            Joint(
                name,
                -1 if parent is None else names.index(parent),
                np.array(offset, dtype=float),
                list(channels),
                start,
                None if end is None else np.array(end, dtype=float),
            )
        )
        start += len(channels)

    rotations = dict(_left_side(phase, wobble))
    for name, q in _left_side(phase + np.pi, wobble).items():
        rotations[_mirror(name)] = _mirror_rotation(q)
    sway = np.sin(phase)
    rotations["Hips"] = _chain(
        _rot("Y", 5.0 * sway + wobble(2.0)), _rot("Z", -3.0 * sway), _rot("X", 4.0 + wobble(1.0))
    )
    rotations["Spine"] = _chain(_rot("Y", -3.0 * sway), _rot("X", 2.0 + 1.5 * np.cos(2 * phase)))
    rotations["Spine1"] = _chain(_rot("Y", -4.0 * sway), _rot("Z", 1.5 * sway))
    rotations["Neck"] = _chain(_rot("Y", 2.0 * sway), _rot("X", -3.0))
    rotations["Head"] = _chain(_rot("Y", 3.0 * sway + wobble(3.0)), _rot("X", 2.0 * np.cos(2 * phase) + wobble(2.0)))

    motion = np.zeros((frames, start))
    motion[:, 0] = 2.5 * np.sin(phase)
    motion[:, 1] = HIP_HEIGHT - 2.5 + 1.5 * np.cos(2.0 * (phase - 0.5))
    motion[:, 2] = SPEED * t
    clip = BVH(joints, 1.0 / fps, motion)
    for i in range(len(joints)):
        clip.set_local_rotations(i, rotations[names[i]])
    return clip


def with_twist_errors(
    clip: BVH, rng: np.random.Generator, chains: list[Chain] | None = None, **injection
) -> tuple[BVH, list[InjectedError], list[int]]:
    """A copy of `clip` with level-shift twist errors (`synthetic.inject_level_shifts`).

    chains: where errors may go (default: the chains detected from the joint names).
    `injection` goes to inject_level_shifts (targets, intervals, length, magnitude,
    margin). Returns the corrupted clip, the injected errors and the motion columns that
    changed (the rotation channels of the errors' parents and children), so
    `bvh.dumps(corrupted, columns)` keeps every other value of a read file as it was.
    """
    if chains is None:
        chains = detect_chains(B.bone_records(clip)).chains
    geometries = {c: joint_geometry(clip, c) for c in chains}
    names = sorted({n for c in chains for n in c.bones})
    rotations = {n: clip.local_rotations(clip.index(n)) for n in names}
    corrupted, errors = inject_level_shifts(rotations, chains, geometries, rng, **injection)
    out = copy.deepcopy(clip)
    columns: list[int] = []
    for name in sorted({n for e in errors for n in (e.chain.parent, e.chain.child)}):
        i = out.index(name)
        out.set_local_rotations(i, corrupted[name])
        columns += out.rotation_columns(i)
    return out, errors, columns


DAZ_NAMES = {
    "Hips": "hip",
    "LowerBack": "abdomenLower",
    "Spine": "abdomenUpper",
    "Spine1": "chestUpper",
    "Neck": "neckLower",
    "Neck1": "neckUpper",
    "Head": "head",
    **{
        f"{side}{cmu}": f"{s}{daz}"
        for side, s in (("Left", "l"), ("Right", "r"))
        for cmu, daz in (
            ("Shoulder", "Collar"),
            ("Hand", "Hand"),
            ("FingerBase", "Carpal3"),
            ("HandIndex1", "Index1"),
            ("Leg", "Shin"),
            ("Foot", "Foot"),
            ("ToeBase", "Toe"),
        )
    },
    **{f"{s.upper()}{cmu}": f"{s}{daz}" for s in "lr" for cmu, daz in (("HipJoint", "HipJoint"), ("Thumb", "Thumb1"))},
}
"""CMU joint names as Daz Genesis 8 names its bones (the joints `DAZ_SPLITS` splits aside)."""

DAZ_SPLITS = {
    f"{side}{cmu}": (f"{s}{daz}Bend", f"{s}{daz}Twist")
    for side, s in (("Left", "l"), ("Right", "r"))
    for cmu, daz in (("Arm", "Shldr"), ("ForeArm", "Forearm"), ("UpLeg", "Thigh"))
}
"""The CMU joints a Daz Genesis 8 rig splits into a Bend bone and an in-line Twist bone."""


def split_twist_joints(clip: BVH, splits=DAZ_SPLITS, names=DAZ_NAMES, at: float = 0.5) -> BVH:
    """`clip` on a rig whose limb segments are split into in-line bones, as Daz Genesis 8's are.

    Each joint of `splits` (it must have one child) becomes a Bend joint that takes the swing of
    its local rotation and, `at` of the way down the bone, a Twist joint that takes the roll
    about the bone axis (`quaternion.swing_twist`); the roll does not move the bone's end, so
    every joint moves exactly as before. The other joints are renamed by `names`.
    """
    rows: list[tuple[str, int, np.ndarray, list[str], np.ndarray | None]] = []
    rotations: list[np.ndarray] = []
    sources: list[int] = []  # the clip joint whose non-rotation channels each new joint keeps
    hangs = {}  # clip joint -> index of the new joint its children hang from
    shift = {}  # clip joint -> how far its children's offsets move up the bone
    for i, joint in enumerate(clip.joints):
        parent = hangs.get(joint.parent, -1)
        offset = joint.offset - shift.get(joint.parent, 0.0)
        local = clip.local_rotations(i)
        if joint.name not in splits:
            rows.append((names.get(joint.name, joint.name), parent, offset, joint.channels, joint.end_site))
            rotations.append(local)
            sources.append(i)
            hangs[i] = len(rows) - 1
            continue
        (child,) = clip.children(i)
        down = at * clip.joints[child].offset
        swing, twist = Q.swing_twist(local, clip.joints[child].offset)
        bend, roll = splits[joint.name]
        rows.append((bend, parent, offset, joint.channels, None))
        rows.append((roll, len(rows) - 1, down, joint.channels, None))
        rotations += [swing, twist]
        sources += [i, i]
        hangs[i], shift[i] = len(rows) - 1, down
    return _clip_of(clip, rows, rotations, sources)


def _clip_of(clip: BVH, rows, rotations: list[np.ndarray], sources: list[int]) -> BVH:
    """A BVH of these joints and local rotations, each other channel (the root's position) kept from `sources`."""
    joints, columns, start = [], [], 0
    for name, parent, offset, channels, end in rows:
        joints.append(Joint(name, parent, np.asarray(offset, dtype=float), list(channels), start, end))
        start += len(channels)
    out = BVH(joints, clip.frame_time, np.zeros((clip.frame_count, start)))
    for k, (joint, source) in enumerate(zip(joints, sources, strict=True)):
        old = clip.joints[source]
        for c, channel in enumerate(joint.channels):
            if not channel.lower().endswith("rotation"):
                columns.append(old.channel_start + c)
                out.motion[:, joint.channel_start + c] = clip.motion[:, old.channel_start + c]
        out.set_local_rotations(k, rotations[k])
    return out
