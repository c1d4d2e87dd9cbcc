# SPDX-License-Identifier: GPL-3.0-or-later
"""Read BVH motion files into arrays, and write them back keeping the file's own text.

A refined clip must differ from its input only in the corrected values, so `write`
starts from the text that was read and replaces only the motion tokens whose value
changed at the file's printed precision; hierarchy, layout, line endings and every
other token stay byte for byte.
"""

from __future__ import annotations

import re
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import motion_text
from . import quaternion as Q


class BVHError(ValueError):
    """The file is not a readable BVH: the reason, and where (file, line) when known."""

    def __init__(self, reason: str, line: int | None = None, path=None) -> None:
        self.reason, self.line, self.path = reason, line, path
        super().__init__(reason)

    def __str__(self) -> str:
        where = [str(p) for p in (self.path,) if p] + ([f"line {self.line}"] if self.line else [])
        return f"{', '.join(where)}: {self.reason}" if where else self.reason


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
    layout: motion_text.MotionText | None = field(default=None, repr=False, compare=False)  # of the source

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
        return self.local_rotations_of([index])[0]

    def local_rotations_of(self, indices: Sequence[int]) -> np.ndarray:
        """(joints, frames, 4): `local_rotations` of several joints, one conversion per rotation order
        (a conversion per joint costs numpy's per-call overhead many times over on short clips)."""
        out = np.empty((len(indices), self.frame_count, 4))
        for order, rows in _by_order(self, indices).items():
            columns = [self.rotation_columns(indices[k]) for k in rows]
            out[rows] = np.moveaxis(Q.from_euler(np.radians(self.motion[:, columns]), order), 1, 0)
        return out

    def set_local_rotations(self, index: int, rotations: np.ndarray) -> None:
        """Write (frames, 4) quaternions back as the joint's Euler channels, continuous with the old values."""
        cols = self.rotation_columns(index)
        old = np.radians(self.motion[:, cols])
        new = Q.to_euler(rotations, self.rotation_order(index), reference=old)
        self.motion[:, cols] = np.degrees(new)


MAX_ANGLE = 1e5
"""Largest rotation value read, in degrees (about 278 turns). Blender keeps rotations in single
precision, which beyond this no longer holds a hundredth of a degree; no capture comes close."""

MAX_DISTANCE = 1e6
"""Largest offset or position value read, in the file's units (10 km in centimetres)."""

FRAME_TIME_RANGE = (1e-4, 10.0)
"""Seconds per frame accepted: 10,000 fps down to one frame every 10 s."""

_CHANNEL_NAMES = {f"{axis}{kind}" for axis in "xyz" for kind in ("position", "rotation")}


@dataclass
class _Line:
    """One non-empty line of the file: its number (from 1), where it starts, its words."""

    number: int
    start: int
    words: list[str]

    @property
    def keyword(self) -> str:
        return self.words[0].lower()


def parse(text: str) -> BVH:
    """Parse BVH text, validating every value before anything is built on it.

    The layout is read line by line as Blender's importer reads it (a keyword per line, one
    frame per line), so a file accepted here is one the importer reads the same way. Raises
    BVHError with the line and the reason: malformed layout, a channel count that does not
    match its names, a non-finite or absurd value, a Frame Time out of range.

    The frame lines are read in bulk (`motion_text`) and checked as arrays; only a file that
    fails a check is read again line by line, which finds and names the line at fault.
    """
    start = _motion_values_start(text)
    lines = _lines(text[:start])
    if not lines or lines[0].keyword != "hierarchy":
        raise BVHError("the file does not start with HIERARCHY", lines[0].number if lines else None)
    joints, end = _parse_hierarchy(lines)
    frames, frame_time, _time_line = _motion_header(lines[end:])
    fast = _frame_values(text[start:], frames, joints)
    if fast is not None:
        return BVH(joints, frame_time, fast.values.reshape(frames, -1), text, fast)
    lines = _lines(text)
    joints, end = _parse_hierarchy(lines)
    frame_time, motion = _parse_motion(lines[end:], joints)
    return BVH(joints, frame_time, motion, text)


def _frame_values(body: str, frames: int, joints: list[Joint]) -> motion_text.MotionText | None:
    """The frame lines read in bulk, or None when any check fails (a line holding other than one
    frame's values, a value that is not a number or out of range)."""
    width = sum(len(j.channels) for j in joints)
    if width == 0:
        return None
    try:
        found = motion_text.scan(body)
    except ValueError:
        return None
    per_line = np.diff(np.append(found.first_tokens, found.values.size))
    rows = per_line[per_line > 0]
    if rows.size != frames or (rows != width).any():
        return None
    with np.errstate(invalid="ignore"):
        if not (np.abs(found.values.reshape(frames, width)) <= _value_limits(joints)).all():
            return None
    return found


_LINE_TEXT = re.compile(r"[^\r\n]*(?:\r\n|\r|\n)|[^\r\n]+$")
"""A line as Blender's importer splits the file (universal newlines, nothing else)."""


def _lines(text: str) -> list[_Line]:
    """The non-empty lines of `text`."""
    out = []
    for number, match in enumerate(_LINE_TEXT.finditer(text), 1):
        words = match.group().split()
        if words:
            out.append(_Line(number, match.start(), words))
    return out


def _number(line: _Line, word: str, low: float, high: float, what: str) -> float:
    """float(word), which must be within [low, high] (so never NaN or infinite)."""
    try:
        value = float(word)
    except ValueError:
        raise BVHError(f"{what} {word!r} is not a number", line.number) from None
    if not low <= value <= high:
        raise BVHError(f"{what} {word} is not between {low:g} and {high:g}", line.number)
    return value


def _expect(lines: list[_Line], k: int, keyword: str, size: int | None = None) -> _Line:
    """lines[k], which must start with `keyword` (and have `size` words)."""
    if k >= len(lines):
        raise BVHError(f"the file ends where {keyword.upper()} was expected", lines[-1].number)
    line = lines[k]
    if line.keyword != keyword or (size is not None and len(line.words) != size):
        shape = f" with {size - 1} value(s)" if size is not None and size > 1 else ""
        raise BVHError(f"expected {keyword.upper()}{shape}, found {' '.join(line.words)[:60]!r}", line.number)
    return line


def _offset(lines: list[_Line], k: int) -> np.ndarray:
    line = _expect(lines, k, "offset", 4)
    return np.array([_number(line, w, -MAX_DISTANCE, MAX_DISTANCE, "OFFSET value") for w in line.words[1:]])


def _channels(lines: list[_Line], k: int) -> list[str]:
    """The CHANNELS line: its count must match its names, each named once; 0 or 3 rotations."""
    line = _expect(lines, k, "channels")
    names = line.words[2:]
    if len(line.words) < 2 or line.words[1] != str(len(names)):
        raise BVHError(
            f"CHANNELS says {line.words[1] if len(line.words) > 1 else 'nothing'} but names {len(names)}", line.number
        )
    lowered = [c.lower() for c in names]
    if not set(lowered) <= _CHANNEL_NAMES or len(set(lowered)) != len(lowered):
        raise BVHError(
            f"CHANNELS must name each of X/Y/Z position/rotation at most once: {' '.join(names)}", line.number
        )
    if sum(c.endswith("rotation") for c in lowered) not in (0, 3):
        raise BVHError("a joint needs all three rotation channels or none", line.number)
    return names


def _parse_hierarchy(lines: list[_Line]) -> tuple[list[Joint], int]:
    """Joints from the HIERARCHY lines; returns them and the index of the MOTION line."""
    joints: list[Joint] = []
    stack: list[int] = []  # the joints whose block is open
    seen: dict[str, int] = {}  # joint name -> line
    channel_count = 0
    k = 1
    while k < len(lines):
        line = lines[k]
        word = line.keyword
        if word in ("root", "joint"):
            if (word == "root") != (not stack) or len(line.words) < 2:
                raise BVHError(f"{line.words[0]} is not allowed here, or has no name", line.number)
            name = "_".join(line.words[1:])  # "Bip01 L Thigh" -> Bip01_L_Thigh, as Blender names the bone
            if name in seen:
                raise BVHError(f"joint name {name!r} is used twice (line {seen[name]} and here)", line.number)
            seen[name] = line.number
            _expect(lines, k + 1, "{", 1)
            offset = _offset(lines, k + 2)
            channels = _channels(lines, k + 3)
            joints.append(Joint(name, stack[-1] if stack else -1, offset, channels, channel_count))
            channel_count += len(channels)
            stack.append(len(joints) - 1)
            k += 4
        elif word == "end":
            if not stack or len(line.words) < 2 or line.words[1].lower() != "site":
                raise BVHError("End Site is not allowed here", line.number)
            _expect(lines, k + 1, "{", 1)
            joints[stack[-1]].end_site = _offset(lines, k + 2)
            _expect(lines, k + 3, "}", 1)
            k += 4
        elif word == "}" and len(line.words) == 1 and stack:
            stack.pop()
            k += 1
        elif word == "motion" and len(line.words) == 1 and not stack and joints:
            return joints, k
        else:
            raise BVHError(f"unexpected {' '.join(line.words)[:60]!r} in HIERARCHY", line.number)
    raise BVHError("the file ends inside HIERARCHY, before MOTION", lines[-1].number)


def _motion_header(lines: list[_Line]) -> tuple[int, float, _Line]:
    """The frame count and Frame Time after MOTION (`lines` start at MOTION), and the Frame Time line."""
    frames_line = _expect(lines, 1, "frames:", 2)
    try:
        frames = int(frames_line.words[1])
    except ValueError:
        frames = -1
    if frames < 0:
        raise BVHError(f"Frames: {frames_line.words[1]!r} is not a frame count", frames_line.number)
    time_line = _expect(lines, 2, "frame", 3)
    if time_line.words[1].lower() != "time:":
        raise BVHError("expected Frame Time: SECONDS", time_line.number)
    return frames, _number(time_line, time_line.words[2], *FRAME_TIME_RANGE, "Frame Time (seconds)"), time_line


def _parse_motion(lines: list[_Line], joints: list[Joint]) -> tuple[float, np.ndarray]:
    """Frame Time and the (frames, channels) values, one frame per line, each value in range."""
    frames, frame_time, time_line = _motion_header(lines)
    rows = lines[3:]
    width = sum(len(j.channels) for j in joints)
    if len(rows) != frames:
        where = rows[-1].number if rows else time_line.number
        raise BVHError(f"expected {frames} frame lines (Frames: {frames}), found {len(rows)}", where)
    if width == 0:
        raise BVHError("no joint has channels", time_line.number)
    for row in rows:
        if len(row.words) != width:
            raise BVHError(f"{len(row.words)} values on a frame line, the HIERARCHY has {width} channels", row.number)
    try:
        motion = np.array([row.words for row in rows], dtype=float).reshape(frames, width)
    except ValueError:
        bad = next(row for row in rows for w in row.words if not _is_number(w))
        raise BVHError(f"a frame value is not a number: {' '.join(bad.words)[:60]!r}", bad.number) from None
    _check_motion_range(motion, joints, rows)
    return frame_time, motion


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def _value_limits(joints: list[Joint]) -> np.ndarray:
    """Per motion column, the largest magnitude read: MAX_ANGLE for rotations, MAX_DISTANCE otherwise."""
    return np.array([MAX_ANGLE if c.lower().endswith("rotation") else MAX_DISTANCE for j in joints for c in j.channels])


def _check_motion_range(motion: np.ndarray, joints: list[Joint], rows: list[_Line]) -> None:
    """Every motion value finite and within MAX_ANGLE (rotations) or MAX_DISTANCE (positions)."""
    names = [f"{j.name} {c}" for j in joints for c in j.channels]
    limits = _value_limits(joints)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(motion) <= limits)
    if bad.any():
        frame, column = (int(v[0]) for v in np.nonzero(bad))
        raise BVHError(
            f"{names[column]} is {float(motion[frame, column])!r} in frame {frame + 1}, "
            f"not a finite value within ±{limits[column]:g}",
            rows[frame].number,
        )


def read(path) -> BVH:
    """Read a BVH file (newlines untranslated, so `write` keeps CRLF or LF as found)."""
    try:
        with open(path, encoding="utf-8", errors="strict", newline="") as f:
            text = f.read()
    except UnicodeDecodeError as exc:
        raise BVHError(f"not a UTF-8 text file: {exc.reason} at byte {exc.start}", path=path) from None
    try:
        return parse(text)
    except BVHError as exc:
        raise BVHError(exc.reason, exc.line, path) from None


# --- Writing ---------------------------------------------------------------------------

DEFAULT_DECIMALS = 6
"""Decimals for a clip that has no text of its own, or whose values are all integers."""


def write(path, bvh: BVH, columns: Iterable[int] | None = None, decimals: int | None = None) -> None:
    """Write `bvh` to `path` as `dumps` gives it (no newline translation)."""
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(dumps(bvh, columns, decimals))


def dumps(
    bvh: BVH, columns: Iterable[int] | None = None, decimals: int | None = None, original: BVH | None = None
) -> str:
    """The BVH text of `bvh`.

    A clip that was read keeps its text: only tokens in `columns` (motion columns; None
    means all) whose value moved by half a unit of the printed precision or more are
    rewritten, with the file's own number of decimals. A made-up clip (no source text)
    is written in full with `decimals` (default 6). `original`: the clip as parsed from
    `bvh.source`, if the caller has it (it is parsed again otherwise).
    """
    if not bvh.source:
        return _generate(bvh, DEFAULT_DECIMALS if decimals is None else decimals)
    if original is None or original.source is not bvh.source:
        original = parse(bvh.source)
    if original.motion.shape != bvh.motion.shape:
        raise BVHError(
            f"the motion is {bvh.motion.shape[0]} x {bvh.motion.shape[1]} values but the file's layout is "
            f"{original.motion.shape[0]} x {original.motion.shape[1]}; the text cannot be kept"
        )
    start = _motion_values_start(bvh.source)
    layout = original.layout or motion_text.scan(bvh.source[start:])
    decimals = (layout.decimals or DEFAULT_DECIMALS) if decimals is None else decimals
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
    return _rewrite(bvh.source, start, layout, flat, values, decimals)


def _rewrite(text: str, start: int, layout: motion_text.MotionText, flat, values, decimals: int) -> str:
    """`text` with the motion tokens numbered `flat` (ascending, from `start`) set to `values`."""
    out, done = [], 0
    for begin, value in zip((layout.token_starts[flat] + start).tolist(), values.tolist(), strict=True):
        out += [text[done:begin], f"{value:.{decimals}f}"]
        done = motion_text.TOKEN.match(text, begin).end()
    return "".join([*out, text[done:]])


_MOTION = re.compile(r"(?:^|(?<=[\r\n]))[ \t\f\v]*MOTION[ \t\f\v]*(?:\r\n|\r|\n|$)", re.I)
"""The first line that is the one word MOTION (a joint may be called "MOTION_capture")."""


def _motion_values_start(text: str) -> int:
    """Offset of the first motion value: after MOTION's Frames and Frame Time lines (the
    end of the text when there is no MOTION line or they are missing)."""
    motion = _MOTION.search(text)
    if motion is None:
        return len(text)
    pos, found = motion.end(), 0
    for line in _LINE_TEXT.finditer(text, pos):
        if line.group().split():
            found += 1
        pos = line.end()
        if found == 2:
            return pos
    return len(text)


def _generate(bvh: BVH, decimals: int) -> str:
    """Full BVH text for a clip made in memory (tab-indented, LF line endings)."""

    def number(v: float) -> str:
        return f"{v:.{decimals}f}"

    children: list[list[int]] = [[] for _ in bvh.joints]
    for i, j in enumerate(bvh.joints):
        if j.parent >= 0:
            children[j.parent].append(i)
    out = ["HIERARCHY"]
    order: list[int] = []
    # Depth first with an explicit stack (no recursion, so any depth of hierarchy works).
    todo = [(i, 0, False) for i, j in reversed(list(enumerate(bvh.joints))) if j.parent < 0]
    while todo:
        index, depth, closing = todo.pop()
        j, pad = bvh.joints[index], "\t" * depth
        if closing:
            if j.end_site is not None:
                end = " ".join(number(v) for v in j.end_site)
                out.extend((f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET {end}", pad + "\t}"))
            out.append(pad + "}")
            continue
        order.append(index)
        out.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET {' '.join(number(v) for v in j.offset)}")
        out.append(f"{pad}\tCHANNELS {len(j.channels)} {' '.join(j.channels)}")
        todo.append((index, depth, True))
        todo.extend((c, depth + 1, False) for c in reversed(children[index]))
    starts = np.cumsum([0] + [len(bvh.joints[i].channels) for i in order[:-1]])
    in_order = order == list(range(len(bvh.joints)))
    if not in_order or any(bvh.joints[i].channel_start != s for i, s in zip(order, starts, strict=True)):
        raise BVHError("joints must be listed depth-first with their channels in that order to be written")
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


def pose_from_local(rest: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Pose-bone rotations from BVH local rotations: R_rest* ⊗ q_local ⊗ R_rest, as the importer sets them."""
    return Q.multiply(Q.multiply(Q.conjugate(rest), local), rest)


class PoseChange(NamedTuple):
    """A change of joint `index`'s pose-bone rotations (frames, 4), its bone's rest rotation `rest`."""

    index: int
    rest: np.ndarray
    old: np.ndarray
    new: np.ndarray


def _by_order(bvh: BVH, indices: Sequence[int]) -> dict[str, list[int]]:
    """Positions in `indices` grouped by their joint's rotation order."""
    groups: dict[str, list[int]] = defaultdict(list)
    for k, index in enumerate(indices):
        groups[bvh.rotation_order(index)].append(k)
    return groups


def apply_pose_changes(bvh: BVH, changes: Sequence[PoseChange]) -> None:
    """Rewrite each changed joint's rotation channels for the change of its pose-bone rotations.

    The importer sets pose = R_rest⁻¹ · R_bvh · R_rest, so the file's new rotation is
    (R_rest · Δ · R_rest⁻¹) · R_bvh with Δ = pose_new · pose_old⁻¹. Only the frames whose pose
    changed are converted, those of every joint with one rotation order at once: the other
    frames keep their values bit for bit (and cost nothing).
    """
    for order, members in _by_order(bvh, [c.index for c in changes]).items():
        group = [
            changes[k]._replace(old=np.asarray(changes[k].old, float), new=np.asarray(changes[k].new, float))
            for k in members
        ]
        rows = [np.flatnonzero((c.new != c.old).any(axis=1)) for c in group]
        if not any(r.size for r in rows):
            continue
        pairs = list(zip(group, rows, strict=True))
        frames = np.concatenate(rows)[:, None]
        columns = np.concatenate([np.tile(bvh.rotation_columns(c.index), (r.size, 1)) for c, r in pairs])
        rests = np.concatenate([np.tile(np.asarray(c.rest, dtype=float), (r.size, 1)) for c, r in pairs])
        before = np.radians(bvh.motion[frames, columns])
        new = np.concatenate([c.new[r] for c, r in pairs])
        delta = Q.multiply(new, Q.conjugate(np.concatenate([c.old[r] for c, r in pairs])))
        rotations = Q.multiply(local_from_pose(rests, delta), Q.from_euler(before, order))
        bvh.motion[frames, columns] = np.degrees(Q.to_euler(rotations, order, reference=before))
