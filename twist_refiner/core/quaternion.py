# SPDX-License-Identifier: GPL-3.0-or-later
"""Vectorized unit-quaternion helpers over arrays of shape (..., 4), stored (w, x, y, z).

Every function broadcasts over leading dimensions, so one call handles every frame
(and every chain) at once. Angles are in radians unless a name says degrees.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12

CHANGE_EPS = 1e-6
"""Radians (about 6e-5°): a frame whose rotation moved less than this is left exactly as it
was. Re-normalizing a quaternion read from float32 keys moves it by up to ~3e-8 rad."""


def identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity rotations of the given leading shape."""
    q = np.zeros((*shape, 4))
    q[..., 0] = 1.0
    return q


def normalize(q: np.ndarray) -> np.ndarray:
    """Scale to unit length; a zero quaternion becomes the identity rather than NaN."""
    q = np.asarray(q, dtype=float)
    n = np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]
    if np.all(n > _EPS):
        return q / n
    out = np.divide(q, n, out=np.zeros_like(q), where=n > _EPS)
    out[..., 0] = np.where(n[..., 0] > _EPS, out[..., 0], 1.0)
    return out


def normalize_vector(v: np.ndarray) -> np.ndarray:
    """Unit vectors; zero-length vectors stay zero (callers decide what that means)."""
    v = np.asarray(v, dtype=float)
    n = np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=True))  # np.linalg.norm's own sum, without its per-call cost
    return np.divide(v, n, out=np.zeros_like(v), where=n > _EPS)


def along(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """v · axis for every vector of v (..., 3) and one axis (3,).

    Written out rather than `v @ axis`: a matrix-vector product goes to BLAS, whose second thread
    then spins after each call and takes the other core from a parallel run's other process."""
    return v[..., 0] * axis[0] + v[..., 1] * axis[1] + v[..., 2] * axis[2]


def conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b (apply b first, then a)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def sandwich(r: np.ndarray, q: np.ndarray) -> np.ndarray:
    """r ⊗ q ⊗ r* for one unit quaternion r (4,) and many q (..., 4): q's scalar part is kept and
    its vector part turned by r's matrix, a third of the arithmetic of two products."""
    q = np.asarray(q, dtype=float)
    m = to_matrix(np.asarray(r, dtype=float))
    x, y, z = q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape)
    out[..., 0] = q[..., 0]
    for row in range(3):
        out[..., row + 1] = m[row, 0] * x + m[row, 1] * y + m[row, 2] * z
    return out


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of (..., 3) vectors, the same values without its per-call cost (about 20 µs a call)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0], out[..., 1], out[..., 2] = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return out


def half_angle_cos_sin(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos(angle / 2) and sin(angle / 2), from one tangent of a quarter of the angle.

    Many numpy builds run float64 sin and cos one element at a time but tan in SIMD, so
    this is several times faster; the rational forms lose no accuracy, and tan's pole
    (angle = 2π + 4πk) only makes t huge, never infinite, in floating point.
    """
    t = np.tan(0.25 * np.asarray(angle, dtype=float))
    t2 = t * t
    inverse = 1.0 / (1.0 + t2)
    return (1.0 - t2) * inverse, 2.0 * t * inverse


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation by `angle` about unit `axis`; axis (..., 3), angle (...)."""
    axis = normalize_vector(axis)
    cos, sin = half_angle_cos_sin(np.asarray(angle, dtype=float)[..., None])
    return np.concatenate((cos, sin * axis), axis=-1)


def to_axis_angle(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis (..., 3) and angle (...) in [0, π]; the identity gets axis +Y (Blender's choice)."""
    q = positive_w(normalize(q))
    s = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    axis = np.divide(q[..., 1:], s[..., None], out=np.zeros((*q.shape[:-1], 3)), where=s[..., None] > _EPS)
    axis[..., 1] = np.where(s > _EPS, axis[..., 1], 1.0)
    return axis, angle


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians, [0, π]) between unit rotations a and b, sign-insensitive.

    Taken from the relative rotation's vector part, which stays accurate for tiny angles.
    """
    return rotation_angle(multiply(conjugate(a), b))


def rotation_angle(q: np.ndarray) -> np.ndarray:
    """Angle (radians, [0, π]) of each rotation."""
    q = np.asarray(q, dtype=float)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def positive_w(q: np.ndarray) -> np.ndarray:
    """Pick the representative with w >= 0 of each rotation."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0.0, -q, q)


def make_continuous(q: np.ndarray, axis: int = -2) -> np.ndarray:
    """Flip signs along `axis` (time) so consecutive quaternions lie in one hemisphere.

    Blender interpolates quaternion channels component-wise, so a sign flip between two
    keys would swing the bone the long way round.
    """
    q = np.moveaxis(np.asarray(q, dtype=float), axis, 0).copy()
    if len(q) < 2:
        return np.moveaxis(q, 0, axis)
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumsum(dots < 0.0, axis=0) % 2
    q[1:] *= np.where(flips[..., None] == 1, -1.0, 1.0)
    return np.moveaxis(q, 0, axis)


def moved(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per row: did unit rotations a and b differ by more than CHANGE_EPS?

    |a·b| = cos(angle / 2): one dot product, cheaper than the angle itself.
    """
    return np.abs(np.einsum("ij,ij->i", a, b)) < np.cos(0.5 * CHANGE_EPS)


def twist_angle(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed twist angle (radians, (-π, π]) of q about unit `axis` by the projection form.

    Equal to the paper's direct method (Eq. 3-8). Where the swing is 180° the twist is
    undefined; the projection is then zero and the angle returned is 0, never NaN.
    """
    q = np.asarray(q, dtype=float)
    return twist_from_parts(q[..., 0], _axial(q, axis))


def twist_swing_angles(q: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Twist angle (signed, (-π, π]) and swing angle ([0, π]) of q about unit `axis`.

    With p = q.xyz · axis, the twist is (w, p·axis) normalized and the swing's half-angle
    cosine is sqrt(w² + p²), so both come from two numbers per rotation.
    """
    q = np.asarray(q, dtype=float)
    return twist_swing_from_parts(q[..., 0], _axial(q, axis), np.einsum("...i,...i->...", q, q))


def _axial(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """q.xyz · axis, the axis made unit first."""
    axis = normalize_vector(axis)
    return along(q[..., 1:], axis) if axis.ndim == 1 else np.sum(q[..., 1:] * axis, axis=-1)


def twist_from_parts(w: np.ndarray, proj: np.ndarray) -> np.ndarray:
    """The twist angle from a rotation's w and its axial part q.xyz · axis."""
    # Taking w >= 0 keeps 2*atan2 inside (-π, π]: q and -q give the same twist.
    sign = np.where(w < 0.0, -1.0, 1.0)
    return 2.0 * np.arctan2(sign * proj, sign * w)


def twist_swing_from_parts(w: np.ndarray, proj: np.ndarray, norm2: np.ndarray | float = 1.0):
    """twist_swing_angles from a rotation's w, its axial part q.xyz · axis and |q|²."""
    twist = twist_from_parts(w, proj)
    kept = w * w + proj * proj
    swing = 2.0 * np.arctan2(np.sqrt(np.maximum(0.0, norm2 - kept)), np.sqrt(kept))
    return twist, swing


def swing_twist(q: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decompose q = swing ⊗ twist, twist about `axis` and swing orthogonal to it.

    Uses the paper's direct method (Eq. 2-7): the swing carries `axis` onto q(axis) along
    the shortest arc, and the twist is what remains. At the singular configuration
    (q turns `axis` by 180°) the shortest arc is not unique; the swing is then taken about
    a fixed axis perpendicular to `axis`, which keeps the result exact and NaN-free.
    """
    q = normalize(q)
    axis = np.broadcast_to(normalize_vector(axis), (*q.shape[:-1], 3))
    w = rotate(q, axis)
    swing = shortest_arc(axis, w)
    twist = multiply(conjugate(swing), q)
    return swing, twist


def shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation taking unit vector a to unit vector b along the great circle (Eq. 4-6).

    Axis n = (a × b)/|a × b| and angle φ = atan2(|a × b|, a · b), which stays accurate
    right up to opposite vectors; only where a × b vanishes in floating point (b = ±a)
    is the axis taken as a fixed perpendicular of a.
    """
    a = normalize_vector(a)
    b = normalize_vector(b)
    normal = cross(a, b)
    sin = np.linalg.norm(normal, axis=-1)
    phi = np.arctan2(sin, np.sum(a * b, axis=-1))
    degenerate = sin < 1e-14
    axis = np.divide(normal, sin[..., None], out=np.zeros_like(normal), where=~degenerate[..., None])
    if np.any(degenerate):
        axis = np.where(degenerate[..., None], perpendicular(a), axis)
    return from_axis_angle(axis, phi)


def perpendicular(a: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each unit vector a (deterministic choice)."""
    a = np.asarray(a, dtype=float)
    helper = np.where((np.abs(a[..., 0]) < 0.9)[..., None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    return normalize_vector(cross(a, helper))


def wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap radians to (-π, π]."""
    a = np.asarray(angle, dtype=float)
    return a - 2.0 * np.pi * np.ceil((a - np.pi) / (2.0 * np.pi))


def wrap_degrees(angle: np.ndarray) -> np.ndarray:
    """Wrap degrees to (-180, 180]."""
    a = np.asarray(angle, dtype=float)
    return 180.0 - np.mod(180.0 - a, 360.0)


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) from rotation matrices (..., 3, 3), numerically stable branch choice."""
    m = np.asarray(m, dtype=float)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    cands = np.stack(
        (
            np.stack(
                (1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1
            ),
            np.stack(
                (
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m00 - m11 - m22,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ),
                -1,
            ),
            np.stack(
                (
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m00 + m11 - m22,
                    m[..., 1, 2] + m[..., 2, 1],
                ),
                -1,
            ),
            np.stack(
                (
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m00 - m11 + m22,
                ),
                -1,
            ),
        ),
        axis=-2,
    )
    choice = np.argmax(np.stack((tr, m00, m11, m22), -1), axis=-1)
    q = np.take_along_axis(cands, choice[..., None, None], axis=-2)[..., 0, :]
    return positive_w(normalize(q))


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions."""
    q = normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # Written entry by entry: four np.stack calls cost more than the arithmetic for a few rests.
    m = np.empty((*q.shape[:-1], 3, 3))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    m[..., 1, 0], m[..., 1, 1], m[..., 1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    m[..., 2, 0], m[..., 2, 1], m[..., 2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return m


_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def from_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """Quaternions from Euler angles (radians, (..., 3) as X, Y, Z values) in Blender's sense.

    Blender's order 'XYZ' applies X first, then Y, then Z (R = Rz · Ry · Rx); BVH channel
    lists 'Zrotation Yrotation Xrotation' are the same rotation as Blender's 'XYZ'.
    """
    angles = np.asarray(angles, dtype=float)
    cos, sin = half_angle_cos_sin(np.ascontiguousarray(np.moveaxis(angles, -1, 0)))
    i, j, k = (_AXIS_INDEX[c] for c in order)
    # q = q_k ⊗ q_j ⊗ q_i written out; p is +1 when i, j, k run cyclically (X, Y, Z).
    p = 1.0 if (j - i) % 3 == 1 else -1.0
    ci, si = cos[i], sin[i]
    kj_cc, kj_ss = cos[k] * cos[j], p * sin[k] * sin[j]
    kj_cs, kj_sc = cos[k] * sin[j], sin[k] * cos[j]
    q = np.empty((*angles.shape[:-1], 4))
    q[..., 0] = kj_cc * ci + kj_ss * si
    q[..., 1 + i] = kj_cc * si - kj_ss * ci
    q[..., 1 + j] = kj_cs * ci + p * kj_sc * si
    q[..., 1 + k] = kj_sc * ci - p * kj_cs * si
    return q


def to_euler(q: np.ndarray, order: str, reference: np.ndarray | None = None) -> np.ndarray:
    """Euler angles (..., 3) as X, Y, Z values for Blender order `order`.

    With `reference` (previous angles, same shape), each result is the equivalent Euler
    triple closest to it, so animation curves get no new 360° jumps.
    """
    m = to_matrix(q)
    i, j, k = (_AXIS_INDEX[c] for c in order)
    # R = R_k · R_j · R_i ; parity of the permutation decides the signs.
    parity = 1.0 if (j - i) % 3 == 1 else -1.0
    sy = -parity * m[..., k, i]
    cy = np.hypot(m[..., k, j], m[..., k, k])
    first = np.arctan2(parity * m[..., k, j], m[..., k, k])
    middle = np.arctan2(sy, cy)  # atan2 stays accurate near ±90°, where arcsin does not
    last = np.arctan2(parity * m[..., j, i], m[..., i, i])
    gimbal = cy < 1e-8  # where either branch errs by at most ~1e-8 rad
    if np.any(gimbal):
        first = np.where(gimbal, np.arctan2(-parity * m[..., j, k], m[..., j, j]), first)
        last = np.where(gimbal, 0.0, last)
    out = np.empty((*m.shape[:-2], 3))
    out[..., i] = first
    out[..., j] = middle
    out[..., k] = last
    if reference is not None:
        out = euler_closest(out, order, np.asarray(reference, dtype=float))
    return out


def euler_closest(angles: np.ndarray, order: str, reference: np.ndarray) -> np.ndarray:
    """Among the Euler triples equal to `angles`, pick the one nearest `reference`."""
    i, j, k = (_AXIS_INDEX[c] for c in order)
    alt = angles.copy()
    alt[..., i] += np.pi
    alt[..., j] = np.pi - alt[..., j]
    alt[..., k] += np.pi
    best = None
    best_cost = None
    for cand in (angles, alt):
        cand = reference + wrap(cand - reference)
        cost = np.sum((cand - reference) ** 2, axis=-1)
        if best is None:
            best, best_cost = cand, cost
        else:
            take = cost < best_cost
            best = np.where(take[..., None], cand, best)
            best_cost = np.where(take, cost, best_cost)
    return best
