# SPDX-License-Identifier: GPL-3.0-or-later
"""Read BVH motion files into arrays, and write them back keeping the file's own text.

A refined clip must differ from its input only in the corrected values, so `write`
starts from the text that was read and replaces only the motion tokens whose value
changed at the file's printed precision; hierarchy, layout, line endings and every
other token stay byte for byte.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from . import quaternion as Q
from .chains import Chain
from .engine import ChainGeometry


class BVHError(ValueError):
    """The file is not a readable BVH."""


@dataclass
class Joint:
    name: str
    parent: int  # index into BVH.joints, -1 for a root
    offset: np.ndarray  # (3,)
    channels: list[str]  # e.g. ["Zrotation", "Yrotation", "Xrotation"]
    channel_start: int  # column of the first channel in BVH.motion
    end_site: np.ndarray | None = None  # offset of an End Site child, if any


@dataclass
class BVH:
    joints: list[Joint]
    frame_time: float
    motion: np.ndarray  # (frames, channels), as in the file
    source: str = field(default="", repr=False)  # the whole text as read ("" for a made-up clip)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time if self.frame_time > 0 else 0.0

    @property
    def frame_count(self) -> int:
        return int(self.motion.shape[0])

    def index(self, name: str) -> int:
        for i, joint in enumerate(self.joints):
            if joint.name == name:
                return i
        raise KeyError(name)

    def children(self, index: int) -> list[int]:
        return [i for i, j in enumerate(self.joints) if j.parent == index]

    def rotation_order(self, index: int) -> str:
        """The joint's rotation as a Blender Euler order ('ZYX' channels -> 'XYZ')."""
        letters = [c[0].upper() for c in self.joints[index].channels if c.lower().endswith("rotation")]
        return "".join(reversed(letters))

    def rotation_columns(self, index: int) -> list[int]:
        """Motion columns of the joint's X, Y and Z rotation channels."""
        joint = self.joints[index]
        cols = {
            c[0].upper(): joint.channel_start + k
            for k, c in enumerate(joint.channels)
            if c.lower().endswith("rotation")
        }
        if len(cols) != 3:
            raise BVHError(f"joint {joint.name!r} does not have three rotation channels")
        return [cols["X"], cols["Y"], cols["Z"]]

    def local_rotations(self, index: int) -> np.ndarray:
        """(frames, 4) quaternions of the joint's local rotation (BVH has no rest rotation)."""
        angles = np.radians(self.motion[:, self.rotation_columns(index)])
        return Q.from_euler(angles, self.rotation_order(index))

    def set_local_rotations(self, index: int, rotations: np.ndarray) -> None:
        """Write (frames, 4) quaternions back as the joint's Euler channels, continuous with the old values."""
        cols = self.rotation_columns(index)
        old = np.radians(self.motion[:, cols])
        new = Q.to_euler(rotations, self.rotation_order(index), reference=old)
        self.motion[:, cols] = np.degrees(new)


def parse(text: str) -> BVH:
    """Parse BVH text. Raises BVHError with the reason on malformed input."""
    motion = _MOTION.search(text)
    head = text[: motion.start()] if motion else ""
    tokens = []
    for line in head.splitlines():
        words = line.split()
        if len(words) > 2 and words[0].lower() in ("root", "joint"):
            words = [words[0], "_".join(words[1:])]  # "Bip01 L Thigh" -> Bip01_L_Thigh, as Blender names the bone
        tokens += words
    keywords = [t.lower() for t in tokens]
    if motion is None or "hierarchy" not in keywords:
        raise BVHError("no HIERARCHY and MOTION sections")
    motion_text = text[motion.end() :]
    joints: list[Joint] = []
    stack: list[int] = []
    pending_end = False
    channel_count = 0
    i = keywords.index("hierarchy") + 1
    try:
        while i < len(tokens):
            tok = keywords[i]
            if tok in ("root", "joint"):
                joints.append(Joint(tokens[i + 1], stack[-1] if stack else -1, np.zeros(3), [], channel_count))
                i += 2
            elif tok == "end":
                pending_end = True
                i += 2
            elif tok == "{":
                stack.append(-2 if pending_end else len(joints) - 1)
                i += 1
            elif tok == "}":
                stack.pop()
                pending_end = False if not stack or stack[-1] != -2 else pending_end
                i += 1
            elif tok == "offset":
                offset = np.array([float(t) for t in tokens[i + 1 : i + 4]])
                if stack and stack[-1] == -2:
                    joints[stack[-2]].end_site = offset
                else:
                    joints[-1].offset = offset
                i += 4
            elif tok == "channels":
                n = int(tokens[i + 1])
                joints[-1].channels = tokens[i + 2 : i + 2 + n]
                joints[-1].channel_start = channel_count
                channel_count += n
                i += 2 + n
            else:
                raise BVHError(f"unexpected token {tokens[i]!r} in HIERARCHY")
    except (IndexError, ValueError) as exc:
        raise BVHError(f"malformed HIERARCHY: {exc}") from exc
    if not joints or stack:
        raise BVHError("HIERARCHY has no joints or unbalanced braces")

    lines = motion_text.strip().splitlines()
    try:
        frames = int(lines[0].split(":")[1])
        frame_time = float(lines[1].split(":")[1])
        values = np.array(" ".join(lines[2:]).split(), dtype=float)
    except (IndexError, ValueError) as exc:
        raise BVHError(f"malformed MOTION header or values: {exc}") from exc
    if frames < 0 or channel_count == 0 or values.size != frames * channel_count:
        raise BVHError(f"MOTION holds {values.size} values, expected {frames} frames x {channel_count} channels")
    return BVH(joints, frame_time, values.reshape(frames, channel_count), text)


def read(path) -> BVH:
    """Read a BVH file (newlines untranslated, so `write` keeps CRLF or LF as found)."""
    try:
        with open(path, encoding="utf-8", errors="strict", newline="") as f:
            text = f.read()
    except UnicodeDecodeError as exc:
        raise BVHError(f"not a text file: {exc}") from exc
    return parse(text)


# --- Writing ---------------------------------------------------------------------------

DEFAULT_DECIMALS = 6
"""Decimals for a clip that has no text of its own, or whose values are all integers."""

_MOTION = re.compile(r"^[ \t]*MOTION[ \t]*(?=\r?$)", re.M | re.I)
"""The MOTION keyword on a line of its own (a joint may be called "MOTION_capture")."""

_LINE = re.compile(r"\s*[^\r\n]*(?:\r\n|\r|\n|$)")
_FRACTION = re.compile(r"\.(\d+)")
_SPACE = re.compile(r"(\s+)")


def write(path, bvh: BVH, columns: Iterable[int] | None = None, decimals: int | None = None) -> None:
    """Write `bvh` to `path` as `dumps` gives it (no newline translation)."""
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(dumps(bvh, columns, decimals))


def dumps(bvh: BVH, columns: Iterable[int] | None = None, decimals: int | None = None) -> str:
    """The BVH text of `bvh`.

    A clip that was read keeps its text: only tokens in `columns` (motion columns; None
    means all) whose value moved by half a unit of the printed precision or more are
    rewritten, with the file's own number of decimals. A made-up clip (no source text)
    is written in full with `decimals` (default 6).
    """
    if not bvh.source:
        return _generate(bvh, DEFAULT_DECIMALS if decimals is None else decimals)
    original = parse(bvh.source)
    if original.motion.shape != bvh.motion.shape:
        raise BVHError(
            f"the motion is {bvh.motion.shape[0]} x {bvh.motion.shape[1]} values but the file's layout is "
            f"{original.motion.shape[0]} x {original.motion.shape[1]}; the text cannot be kept"
        )
    start = _motion_values_start(bvh.source)
    body = bvh.source[start:]
    if decimals is None:
        decimals = max((len(m) for m in _FRACTION.findall(body)), default=0) or DEFAULT_DECIMALS
    count = bvh.motion.shape[1]
    cols = np.arange(count) if columns is None else np.unique(np.fromiter(columns, dtype=int))
    if cols.size == 0:
        return bvh.source
    if cols[0] < 0 or cols[-1] >= count:
        raise BVHError(f"motion column out of range 0..{count - 1}")
    changed = np.abs(bvh.motion[:, cols] - original.motion[:, cols]) >= 0.5 * 10.0**-decimals
    frames, which = np.nonzero(changed)
    if frames.size == 0:
        return bvh.source
    flat = frames * count + cols[which]
    values = bvh.motion.reshape(-1)[flat]

    lines = body.splitlines(keepends=True)
    counts = np.fromiter((len(line.split()) for line in lines), dtype=np.int64, count=len(lines))
    firsts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    line_of = np.searchsorted(firsts, flat, side="right") - 1
    for line_index in np.unique(line_of).tolist():
        pieces = _SPACE.split(lines[line_index])
        positions = [k for k, piece in enumerate(pieces) if piece and not piece.isspace()]
        here = line_of == line_index
        for token, value in zip((flat[here] - firsts[line_index]).tolist(), values[here].tolist(), strict=True):
            pieces[positions[token]] = f"{value:.{decimals}f}"
        lines[line_index] = "".join(pieces)
    return bvh.source[:start] + "".join(lines)


def _motion_values_start(text: str) -> int:
    """Offset of the first motion value: after MOTION and its Frames and Frame Time lines."""
    pos = _MOTION.search(text).end()
    for _ in range(2):
        pos = _LINE.match(text, pos).end()
    return pos


def _generate(bvh: BVH, decimals: int) -> str:
    """Full BVH text for a clip made in memory (tab-indented, LF line endings)."""
    out = ["HIERARCHY"]

    def number(v: float) -> str:
        return f"{v:.{decimals}f}"

    def joint(index: int, depth: int) -> None:
        j = bvh.joints[index]
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET {' '.join(number(v) for v in j.offset)}")
        out.append(f"{pad}\tCHANNELS {len(j.channels)} {' '.join(j.channels)}")
        for child in bvh.children(index):
            joint(child, depth + 1)
        if j.end_site is not None:
            end = " ".join(number(v) for v in j.end_site)
            out.extend((f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET {end}", pad + "\t}"))
        out.append(pad + "}")

    order: list[int] = []

    def visit(index: int) -> None:
        order.append(index)
        for child in bvh.children(index):
            visit(child)

    for root in (i for i, j in enumerate(bvh.joints) if j.parent < 0):
        visit(root)
    starts = np.cumsum([0] + [len(bvh.joints[i].channels) for i in order[:-1]])
    in_order = order == list(range(len(bvh.joints)))
    if not in_order or any(bvh.joints[i].channel_start != s for i, s in zip(order, starts, strict=True)):
        raise BVHError("joints must be listed depth-first with their channels in that order to be written")
    for root in (i for i, j in enumerate(bvh.joints) if j.parent < 0):
        joint(root, 0)
    out += ["MOTION", f"Frames: {bvh.frame_count}", f"Frame Time: {bvh.frame_time:.8g}"]
    fmt = " ".join([f"%.{decimals}f"] * bvh.motion.shape[1])
    out += [fmt % tuple(row) for row in bvh.motion.tolist()]
    return "\n".join(out) + "\n"


# --- Geometry and Blender's frames -----------------------------------------------------

BLENDER_FROM_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""The importer's default axis conversion (forward -Z, up Y): BVH (x, y, z) -> (x, -z, y)."""


def rest_heads(bvh: BVH) -> np.ndarray:
    """(J, 3) rest position of every joint: the sum of the OFFSETs down to it."""
    heads = np.zeros((len(bvh.joints), 3))
    for i, j in enumerate(bvh.joints):
        heads[i] = j.offset + (heads[j.parent] if j.parent >= 0 else 0.0)
    return heads


def bone_records(bvh: BVH) -> list[tuple[str, str | None, np.ndarray]]:
    """(name, parent name, rest head) per joint, as `chains.detect_chains` takes them."""
    heads = rest_heads(bvh)
    return [(j.name, bvh.joints[j.parent].name if j.parent >= 0 else None, heads[i]) for i, j in enumerate(bvh.joints)]


def chain_geometry(bvh: BVH, chain: Chain) -> ChainGeometry:
    """Rest geometry of `chain` in BVH joint frames, which all share the world's axes at rest.

    The twist axis is the child's offset; the child's rest orientation is the identity;
    the grandchild direction runs from the child's head to the grandchild's (or to the
    child's End Site). Where the child branches (a hand) or that direction has no length,
    the child frame's Z axis stands in for it, as the paper does for the hand.
    """
    parent, child = bvh.index(chain.parent), bvh.index(chain.child)
    if bvh.joints[child].parent != parent:
        raise BVHError(f"{chain.child!r} is not a child of {chain.parent!r}")
    axis = Q.normalize_vector(bvh.joints[child].offset)
    if np.linalg.norm(axis) == 0.0:
        raise BVHError(f"{chain.child!r} has a zero OFFSET, so the chain has no twist axis")
    to_gc = np.zeros(3)
    if chain.grandchild and len(bvh.children(child)) == 1:
        to_gc = rest_heads(bvh)[bvh.index(chain.grandchild)] - rest_heads(bvh)[child]
    elif not chain.grandchild and bvh.joints[child].end_site is not None:
        to_gc = bvh.joints[child].end_site
    gc = Q.normalize_vector(to_gc)
    return ChainGeometry(axis=axis, grandchild_dir=gc if np.linalg.norm(gc) > 0 else np.array([0.0, 0.0, 1.0]))


def rest_rotations(matrix_local: np.ndarray) -> np.ndarray:
    """(J, 4) rest rotations, in BVH axes, of bones an importer made: from their (J, 3, 3) matrix_local.

    The importer builds bones in BVH axes and then applies the axis conversion to the
    armature, so a bone's matrix_local is BLENDER_FROM_BVH · R_rest.
    """
    return Q.from_matrix(BLENDER_FROM_BVH.T @ np.asarray(matrix_local, dtype=float))


def local_from_pose(rest: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """BVH local rotations from pose-bone rotations: R_rest ⊗ q_pose ⊗ R_rest*.

    The inverse of the importer's `R_rest⁻¹ · Euler(channels) · R_rest`.
    """
    return Q.multiply(Q.multiply(rest, pose), Q.conjugate(rest))
