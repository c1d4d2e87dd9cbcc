# SPDX-License-Identifier: GPL-3.0-or-later
"""Bone rotation keys <-> quaternion arrays, in bulk, for every rotation mode.

Reading turns a bone's rotation F-curves (quaternion, any Euler order, axis-angle) into
(T, 4) quaternions on the frames the bone is keyed on. Writing puts corrected rotations
back in the bone's own mode, continuous from key to key, touching only the keys whose
rotation changed and moving their Bezier handles with them. Writing is all or nothing:
a failure restores every curve it had touched.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import anim_io
from .core import quaternion as Q
from .errors import TwistError

_INTERPOLATION = {i.identifier: i.value for i in bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items}
_LINEAR = _INTERPOLATION["LINEAR"]
_HANDLE_TYPES = {i.identifier: i.value for i in bpy.types.Keyframe.bl_rna.properties["handle_left_type"].enum_items}
_AUTO_HANDLES = np.array([_HANDLE_TYPES["AUTO"], _HANDLE_TYPES["AUTO_CLAMPED"]], dtype=np.int32)

# Every bulk-accessible keyframe attribute: name -> (components, dtype). Kept in full only
# for curves that get new keys, so the merged, re-sorted curve keeps everything.
_KEY_ATTRS = {
    "co": (2, np.float32),
    "handle_left": (2, np.float32),
    "handle_right": (2, np.float32),
    "interpolation": (1, np.int32),
    "handle_left_type": (1, np.int32),
    "handle_right_type": (1, np.int32),
    "type": (1, np.int32),
    "easing": (1, np.int32),
    "back": (1, np.float32),
    "amplitude": (1, np.float32),
    "period": (1, np.float32),
    "select_control_point": (1, bool),
    "select_left_handle": (1, bool),
    "select_right_handle": (1, bool),
}


class KeyDataError(TwistError):
    """The keys cannot be read or written as asked; the message says why, for the user."""


def rotation_path(mode: str) -> tuple[str, int]:
    """The pose-bone property holding rotations in `mode`, and its number of channels."""
    if mode == "QUATERNION":
        return "rotation_quaternion", 4
    if mode == "AXIS_ANGLE":
        return "rotation_axis_angle", 4
    return "rotation_euler", 3


def to_quaternions(mode: str, values: np.ndarray) -> np.ndarray:
    """(T, 4) unit quaternions from (T, n) channel values in rotation mode `mode`."""
    if mode == "QUATERNION":
        return Q.normalize(values)
    if mode == "AXIS_ANGLE":
        return Q.normalize(Q.from_axis_angle(values[:, 1:], values[:, 0]))  # a zero axis means no rotation
    return Q.from_euler(values, mode)


def from_quaternions(mode: str, q: np.ndarray, old: np.ndarray, changed: np.ndarray) -> np.ndarray:
    """Channel values for rotations `q`, equal to `old` wherever `changed` is False.

    Changed frames get the representation continuous with the keys around them: the
    quaternion hemisphere of the previous kept key, the Euler triple or axis-angle
    nearest the old values, so no new sign flips or 360° jumps appear.
    """
    if mode == "QUATERNION":
        return _continuous_quaternions(q, old, changed)
    new = old.copy()
    if mode == "AXIS_ANGLE":
        new[changed] = _closest_axis_angle(q[changed], old[changed])
    else:
        new[changed] = Q.to_euler(q[changed], mode, reference=old[changed])
    return new


def _continuous_quaternions(q: np.ndarray, old: np.ndarray, changed: np.ndarray) -> np.ndarray:
    if changed.all():
        return Q.make_continuous(q * (1.0 if np.dot(q[0], old[0]) >= 0.0 else -1.0))
    # Kept keys keep their exact values; each changed run takes the sign that continues
    # from the kept key before it (after it, for a run at the start), flipping wherever a
    # rotation turns away from the one before. Only the changed rows are computed.
    new = old.copy()
    lead = int(np.argmin(changed))  # the first kept key
    if lead:
        walk = Q.make_continuous(np.concatenate((old[lead : lead + 1], q[lead - 1 :: -1])))
        new[:lead] = walk[:0:-1]
    rows = np.flatnonzero(changed[lead:]) + lead
    if rows.size:
        follows_change = changed[rows - 1]
        previous = np.where(follows_change[:, None], q[rows - 1], old[rows - 1])
        turns = np.einsum("ij,ij->i", q[rows], previous) < 0.0
        counted = np.cumsum(turns)
        run_start = np.maximum.accumulate(np.where(follows_change, 0, np.arange(rows.size)))
        flipped = (counted - counted[run_start] + turns[run_start]) % 2 == 1
        new[rows] = np.where(flipped[:, None], -q[rows], q[rows])
    return new


def _closest_axis_angle(q: np.ndarray, old: np.ndarray) -> np.ndarray:
    axis, angle = Q.to_axis_angle(q)
    old_axis = Q.normalize_vector(old[:, 1:])
    # (axis, θ) and (-axis, -θ) are the same rotation: keep the one whose axis is nearer.
    flip = np.sum(axis * old_axis, axis=-1) < 0.0
    axis = np.where(flip[:, None], -axis, axis)
    angle = np.where(flip, -angle, angle)
    # θ and θ + 2πk too: keep the angle nearest the old one.
    angle = angle + 2.0 * np.pi * np.round((old[:, 0] - angle) / (2.0 * np.pi))
    return np.concatenate((angle[:, None], axis), axis=-1)


@dataclass
class CurveKeys:
    """One F-curve's keys as stored (float32 frame, value pairs, sorted by frame)."""

    fcurve: bpy.types.FCurve
    co: np.ndarray
    frames: np.ndarray = field(init=False, repr=False)
    values: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.frames = self.co[:, 0].astype(float)
        self.values = self.co[:, 1].astype(float)

    @classmethod
    def read(cls, fcurve: bpy.types.FCurve) -> CurveKeys:
        kp = fcurve.keyframe_points
        co = np.empty(2 * len(kp), dtype=np.float32)
        kp.foreach_get("co", co)
        return cls(fcurve, co.reshape(-1, 2))

    def is_linear(self) -> bool:
        """True when np.interp between keys gives the curve's value: straight segments,
        constant extrapolation, no modifiers."""
        fcurve = self.fcurve
        if fcurve.extrapolation != "CONSTANT" or len(fcurve.modifiers):
            return False
        interp = np.empty(len(self.co), dtype=np.int32)
        fcurve.keyframe_points.foreach_get("interpolation", interp)
        return bool(np.all(interp[:-1] == _LINEAR))

    def at(self, frames: np.ndarray) -> tuple[np.ndarray, int]:
        """Values at `frames`: key values where keyed, the curve's value elsewhere.

        Returns the values and how many frames had no key. Unkeyed frames of straight
        curves are interpolated in numpy; others are evaluated one by one (few frames).
        """
        f, v = self.frames, self.values
        if len(f) == len(frames) and np.array_equal(f, frames):
            return v, 0
        idx = np.clip(np.searchsorted(f, frames), 0, len(f) - 1)
        keyed = f[idx] == frames
        out = np.where(keyed, v[idx], 0.0)
        missing = ~keyed
        if missing.any():
            if self.is_linear():
                out[missing] = np.interp(frames[missing], f, v)
            else:
                evaluate = self.fcurve.evaluate
                out[missing] = [evaluate(x) for x in frames[missing]]
        return out, int(missing.sum())


@dataclass
class BoneKeys:
    """A bone's rotation keys within the frame range, on the union of its channels' frames."""

    bone: str
    mode: str
    data_path: str
    group: str
    curves: list[CurveKeys | None]
    static: np.ndarray
    frames: np.ndarray
    values: np.ndarray
    filled: int = 0
    """Channel values taken from the curve between keys because that channel has no key
    on a frame where another channel of the bone does."""

    _quaternions: np.ndarray | None = field(default=None, repr=False)

    def quaternions(self) -> np.ndarray:
        """(T, 4) rotations on `frames` (computed once)."""
        if self._quaternions is None:
            self._quaternions = to_quaternions(self.mode, self.values)
        return self._quaternions

    def sample(self, frames: np.ndarray) -> np.ndarray:
        """(len(frames), 4) rotations on any frames (other bones' keys), from the curves."""
        cols = [
            ck.at(frames)[0] if ck is not None else np.full(len(frames), s)
            for ck, s in zip(self.curves, self.static, strict=True)
        ]
        return to_quaternions(self.mode, np.stack(cols, axis=-1))


def lock_problem(pose_bone: bpy.types.PoseBone) -> str | None:
    """Why the bone's rotation may not be changed (locked channels), or None."""
    locked = [axis for axis, flag in zip("XYZ", pose_bone.lock_rotation, strict=True) if flag]
    if (
        pose_bone.rotation_mode in {"QUATERNION", "AXIS_ANGLE"}
        and pose_bone.lock_rotations_4d
        and pose_bone.lock_rotation_w
    ):
        locked.insert(0, "W")
    if not locked:
        return None
    return (
        f'Bone "{pose_bone.name}" has locked rotation channels ({", ".join(locked)}); a twist '
        f"correction changes them: unlock them or disable the chain"
    )


def leaves_rest(channels: anim_io.ActionChannels, pose_bone: bpy.types.PoseBone) -> bool:
    """True when the bone can rotate away from its rest pose: rotation curves, or a pose
    rotation that is not the identity."""
    prop, n = rotation_path(pose_bone.rotation_mode)
    data_path = pose_bone.path_from_id(prop)
    if any(channels.find(data_path, i) is not None for i in range(n)):
        return True
    static = to_quaternions(pose_bone.rotation_mode, np.array(getattr(pose_bone, prop), dtype=float)[None])
    return bool(Q.rotation_angle(static)[0] > Q.CHANGE_EPS)


def read_bone(
    channels: anim_io.ActionChannels, pose_bone: bpy.types.PoseBone, frame_range: tuple[float, float] | None
) -> BoneKeys | None:
    """The bone's rotation keys in `frame_range` (None: all), or None if it has no rotation curves.

    Raises KeyDataError for NaN or infinite key values, naming the curve.
    """
    mode = pose_bone.rotation_mode
    prop, n = rotation_path(mode)
    data_path = pose_bone.path_from_id(prop)
    fcurves = [channels.find(data_path, i) for i in range(n)]
    if not any(fc is not None for fc in fcurves):
        return None
    curves = [CurveKeys.read(fc) if fc is not None else None for fc in fcurves]
    static = np.array(getattr(pose_bone, prop), dtype=float)
    for i, ck in enumerate(curves):
        if ck is not None and not len(ck.co):
            raise KeyDataError(f"{data_path}[{i}] is an F-curve without keys; delete it or key it before refining")
        # A float64 sum of float32 keys cannot overflow: it is finite exactly when every key is.
        if ck is not None and not np.isfinite(ck.co.sum(dtype=float)):
            bad = int(np.count_nonzero(~np.all(np.isfinite(ck.co), axis=1)))
            raise KeyDataError(
                f"{data_path}[{i}] has {bad} key(s) with NaN or infinite values; fix them before refining"
            )
    group = next((fc.group.name for fc in fcurves if fc is not None and fc.group is not None), pose_bone.name)

    def in_range(frames: np.ndarray) -> np.ndarray:
        if frame_range is None:
            return frames
        return frames[(frames >= frame_range[0]) & (frames <= frame_range[1])]

    keyed = [in_range(ck.frames) for ck in curves if ck is not None]
    same = all(len(f) == len(keyed[0]) and np.array_equal(f, keyed[0]) for f in keyed[1:])
    frames = keyed[0] if same else np.unique(np.concatenate(keyed))
    cols = []
    filled = 0
    for ck, s in zip(curves, static, strict=True):
        if ck is None:
            cols.append(np.full(len(frames), s))
            continue
        col, missing = ck.at(frames)
        cols.append(col)
        filled += missing
    # (T, n) viewed over channel-major storage: each channel stays contiguous for the conversions.
    values = np.array(cols).T if len(frames) else np.zeros((0, n))
    return BoneKeys(pose_bone.name, mode, data_path, group, curves, static, frames, values, filled)


def fingerprint(
    channels: anim_io.ActionChannels, pose_bones: list[bpy.types.PoseBone], known: dict[str, BoneKeys] | None = None
) -> str:
    """A digest of the bones' rotation keys (every key's frame and value), to tell later
    whether anything changed them. Bones in `known` are digested from the keys already read."""
    digest = hashlib.blake2b(digest_size=16)
    for pose_bone in pose_bones:
        data_path, n = rotation_path(pose_bone.rotation_mode)
        data_path = pose_bone.path_from_id(data_path)
        keys = (known or {}).get(pose_bone.name)
        if keys is not None and keys.data_path == data_path:
            arrays = [ck.co for ck in keys.curves if ck is not None]
        else:
            curves = (channels.find(data_path, i) for i in range(n))
            arrays = [CurveKeys.read(fc).co for fc in curves if fc is not None]
        digest.update(data_path.encode())
        for co in arrays:
            digest.update(co.tobytes())
    return digest.hexdigest()


@dataclass
class CurveWrite:
    """New values for one channel: changed key rows, keys to add, or a curve to create."""

    index: int
    curve: CurveKeys | None
    rows: np.ndarray
    row_values: np.ndarray
    add_frames: np.ndarray
    add_values: np.ndarray


@dataclass
class BoneWrite:
    """Everything to write for one bone; computed without touching Blender data."""

    keys: BoneKeys
    curves: list[CurveWrite]
    changed_frames: int
    added_keys: int = 0
    created_curves: list[int] = field(default_factory=list)


def plan_write(keys: BoneKeys, new_q: np.ndarray) -> BoneWrite | None:
    """What to write for rotations `new_q` on `keys.frames`, or None if nothing changed."""
    old_q = keys.quaternions()
    changed = Q.moved(new_q, old_q)
    if not changed.any():
        return None
    new_values = from_quaternions(keys.mode, new_q, keys.values, changed)
    if not np.all(np.isfinite(new_values)):
        raise KeyDataError(f'The corrected rotations of "{keys.bone}" are not finite; nothing was written')
    writes = []
    added = 0
    created = []
    for i, ck in enumerate(keys.curves):
        if ck is None:
            if np.all(new_values[:, i] == keys.static[i]):
                continue
            # The channel had no curve: it needs keys on every frame of the bone to hold the correction.
            created.append(i)
            writes.append(CurveWrite(i, None, np.zeros(0, int), np.zeros(0), keys.frames, new_values[:, i]))
            continue
        f = ck.frames
        frames = keys.frames[changed]
        idx = np.clip(np.searchsorted(f, frames), 0, len(f) - 1)
        keyed = f[idx] == frames
        vals = new_values[changed, i]
        add_frames, add_values = frames[~keyed], vals[~keyed]
        if add_frames.size:
            # A new key bends the curve up to the channel's next key: pin the bone's unchanged
            # frames next to it at their current values, so those frames stay as they were.
            pos = np.searchsorted(keys.frames, add_frames)
            near = np.unique(np.concatenate((pos - 1, pos + 1)))
            near = near[(near >= 0) & (near < len(keys.frames))]
            near = near[~changed[near] & ~np.isin(keys.frames[near], f)]
            add_frames = np.concatenate((add_frames, keys.frames[near]))
            add_values = np.concatenate((add_values, keys.values[near, i]))
        writes.append(CurveWrite(i, ck, idx[keyed], vals[keyed], add_frames, add_values))
        added += int(add_frames.size)
    return BoneWrite(keys, writes, int(changed.sum()), added, created)


def _read_attrs(kp, names) -> dict[str, np.ndarray]:
    n = len(kp)
    out = {}
    for name in names:
        width, dtype = _KEY_ATTRS[name]
        buf = np.empty(n * width, dtype=dtype)
        kp.foreach_get(name, buf)
        out[name] = buf.reshape(n, width) if width > 1 else buf
    return out


def _write_attrs(kp, arrays: dict[str, np.ndarray]) -> None:
    for name, arr in arrays.items():
        kp.foreach_set(name, np.ascontiguousarray(arr).ravel())


_BULK_READ_SHARE = 10
"""Reading one key's two handle types through Python costs about as much as reading ten
keys' in bulk (measured on Blender 4.2 to 5.0): below a tenth of the curve's keys, the
changed keys are read one by one."""


def _automatic_handles(kp, rows: np.ndarray) -> bool:
    """True when every key in `rows` has automatic handles on both sides."""
    if len(rows) * _BULK_READ_SHARE <= len(kp):
        auto = ("AUTO", "AUTO_CLAMPED")
        return all(
            k.handle_left_type in auto and k.handle_right_type in auto for k in map(kp.__getitem__, rows.tolist())
        )
    types = _read_attrs(kp, ("handle_left_type", "handle_right_type"))
    return all(np.isin(t[rows], _AUTO_HANDLES).all() for t in types.values())


def _modified_arrays(w: CurveWrite) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(saved, new) attribute arrays of an existing curve after applying `w`."""
    kp = w.curve.fcurve.keyframe_points
    if not len(w.add_frames) and _automatic_handles(kp, w.rows):
        # update() recomputes automatic handles from the keys: only 'co' needs writing.
        co = w.curve.co.copy()
        co[w.rows, 1] = w.row_values
        return {"co": w.curve.co}, {"co": co}
    names = _KEY_ATTRS if len(w.add_frames) else ("handle_left", "handle_right")
    saved = _read_attrs(kp, [name for name in names if name != "co"])
    saved["co"] = w.curve.co
    new = {name: arr.copy() for name, arr in saved.items()}
    # Handles move with their key so Bezier segments keep their shape.
    delta = (w.row_values - w.curve.co[w.rows, 1]).astype(np.float32)
    new["handle_left"][w.rows, 1] += delta
    new["handle_right"][w.rows, 1] += delta
    new["co"][w.rows, 1] = w.row_values
    if not len(w.add_frames):
        return saved, new
    # New keys: merge in numpy, sorted by frame, copying each new key's settings from its neighbour.
    n = len(kp)
    src = np.clip(np.searchsorted(saved["co"][:, 0], w.add_frames) - 1, 0, n - 1)
    added = {name: arr[src].copy() for name, arr in new.items()}
    added["co"] = np.stack((w.add_frames, w.add_values), axis=-1).astype(np.float32)
    merged = {name: np.concatenate((new[name], added[name])) for name in new}
    order = np.argsort(merged["co"][:, 0], kind="stable")
    merged = {name: arr[order] for name, arr in merged.items()}
    is_new = np.concatenate((np.zeros(n, bool), np.ones(len(w.add_frames), bool)))[order]
    f = merged["co"][:, 0]
    gap_left = np.diff(f, prepend=f[0] - 1.0)
    gap_right = np.diff(f, append=f[-1] + 1.0)
    for name, gap, sign in (("handle_left", gap_left, -1.0), ("handle_right", gap_right, 1.0)):
        h = merged[name]
        h[is_new, 0] = f[is_new] + sign * gap[is_new] / 3.0
        h[is_new, 1] = merged["co"][is_new, 1]
    return saved, merged


def apply_writes(channels: anim_io.ActionChannels, writes: list[BoneWrite]) -> None:
    """Write every planned change, or none: on failure every touched curve is restored."""
    jobs = []
    for bw in writes:
        for w in bw.curves:
            if w.curve is not None:
                saved, new = _modified_arrays(w)
                jobs.append((w.curve.fcurve, saved, new))
    interpolation = "LINEAR"
    touched: list[tuple[bpy.types.FCurve, dict[str, np.ndarray]]] = []
    created: list[bpy.types.FCurve] = []
    try:
        for fcurve, saved, new in jobs:
            kp = fcurve.keyframe_points
            touched.append((fcurve, saved))
            extra = len(new["co"]) - len(kp)
            if extra:
                kp.add(extra)
            _write_attrs(kp, new)
            fcurve.update()
        for bw in writes:
            for w in bw.curves:
                if w.curve is None:
                    sibling = next((ck for ck in bw.keys.curves if ck is not None), None)
                    if sibling is not None and len(sibling.co):
                        interpolation = sibling.fcurve.keyframe_points[0].interpolation
                    fc = channels.new(bw.keys.data_path, w.index, bw.keys.group)
                    created.append(fc)
                    kp = fc.keyframe_points
                    kp.add(len(w.add_frames))
                    co = np.stack((w.add_frames, w.add_values), axis=-1).astype(np.float32)
                    kp.foreach_set("co", co.ravel())
                    kp.foreach_set("handle_left", co.ravel())
                    kp.foreach_set("handle_right", co.ravel())
                    kp.foreach_set("interpolation", np.full(len(co), _INTERPOLATION[interpolation], np.int32))
                    fc.update()
    except Exception:
        for fcurve, saved in reversed(touched):
            kp = fcurve.keyframe_points
            if len(kp) != len(saved["co"]):
                kp.clear()
                kp.add(len(saved["co"]))
            _write_attrs(kp, saved)
            fcurve.update()
        for fc in created:
            channels.remove(fc)
        raise
