# SPDX-License-Identifier: GPL-3.0-or-later
"""The numbers of a BVH MOTION section: their values, and where each line and token lies.

Reading a library at speed means not handing every number to Python's float(): a body of
plain decimals (`-12.3456`: ASCII digits, signs, points and whitespace) is parsed and laid out
from its bytes in a few vectorized passes. Anything else (exponents, nan,
other characters) takes the line-by-line path, which gives the same values and layout. The
layout lets `bvh.dumps` rewrite a changed token without splitting the whole text again.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


@dataclass(frozen=True)
class MotionText:
    """The motion values of a text body and their layout (offsets are into the body)."""

    values: np.ndarray  # every number, in order
    token_starts: np.ndarray  # (values,) offset of each number's text
    first_tokens: np.ndarray  # (lines,) index of each line's first number, lines as str.splitlines cuts them
    decimals: int  # the most digits after a decimal point


def scan(body: str) -> MotionText:
    """The numbers of `body` (whitespace-separated); ValueError at a token that is not one."""
    fast = _scan_bytes(body) if body.isascii() else None
    return fast if fast is not None else _scan_lines(body)


def _scan_lines(body: str) -> MotionText:
    lines = body.splitlines(keepends=True)
    tokens = [line.split() for line in lines]
    values = np.array([t for words in tokens for t in words], dtype=float)
    counts = np.array([len(words) for words in tokens], dtype=np.int64)
    token_starts = np.fromiter((m.start() for m in TOKEN.finditer(body)), dtype=np.int64, count=values.size)
    decimals = max(map(len, re.findall(r"\.(\d+)", body)), default=0)
    firsts = np.concatenate(([0], np.cumsum(counts, dtype=np.int64)))[:-1]
    return MotionText(values, token_starts, firsts, decimals)


TOKEN = re.compile(r"\S+")
"""A token as str.split() cuts them (the same whitespace)."""


_PLAIN = b"0123456789+-. \t\n\r\x0b\x0c"
"""The bytes of a body of plain decimals: digits, sign, point, whitespace and line breaks."""


def _scan_bytes(body: str) -> MotionText | None:
    """The fast path, for a table of plain decimals (every line that holds numbers holds as many);
    None where the text needs the line-by-line one.

    The layout comes from comparisons and searches on the bytes (no per-byte lookup tables or
    running sums, which cost ten times more), the values from `_plain_values`. A byte other than
    those of `_PLAIN` (the other characters `str.splitlines` breaks at among them) takes the
    line-by-line path.
    """
    raw = body.encode("ascii")
    if raw.translate(None, _PLAIN):
        return None
    data = np.frombuffer(raw, dtype=np.uint8)
    space = data <= ord(" ")
    first = np.flatnonzero(~space & np.concatenate(([True], space[:-1])))
    starts = _line_starts(raw, data)
    first_tokens = np.searchsorted(first, starts[:-1]).astype(np.int64, copy=False)
    counts = np.diff(np.append(first_tokens, first.size))
    if ((counts != 0) & (counts != counts.max(initial=0))).any():
        return None
    if not first.size:
        return MotionText(np.empty(0), first.astype(np.int64), first_tokens, 0)
    ends = np.flatnonzero(~space & np.append(space[1:], True)) + 1
    found = _plain_values(raw, data, first, ends)
    if found is None:
        return None
    values, decimals = found
    return MotionText(values, first.astype(np.int64, copy=False), first_tokens, decimals)


WIDEST = 17
"""The longest token read in bulk: a sign, a point and 15 digits, an integer float64 holds exactly."""

TENS = np.array([float(10**k) for k in range(WIDEST)])
"""Powers of ten, each exact in float64."""


def _plain_values(raw: bytes, data: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, int] | None:
    """Every token's value (float()'s bits) and the most digits after a point; None at a token
    float() refuses ("1-2", "1.2.3"), whose verdict then comes from the line-by-line path.

    A token of a sign, at most 15 digits and a point is the integer of its digits over a power of
    ten, both exact in float64, so one division rounds it as float() does. Tokens of one shape
    (length, point, sign) are read as rows of bytes whose columns are each one power of ten, so a
    table printed with one precision takes a few passes. Other tokens go to float() one by one.
    """
    lead = data[starts]
    signed = (lead == ord("-")) | (lead == ord("+"))
    if raw.count(b"-") + raw.count(b"+") != np.count_nonzero(signed):
        return None  # a sign inside a token
    length = ends - starts
    points, after = _points(raw, data, starts, ends)
    count = length - points - signed
    plain = (points <= 1) & (count >= 1) & (count <= 15)
    shape = np.where(plain, (length * (WIDEST + 1) + after + 1) * 2 + signed, -1).astype(np.int16)
    mantissa = _mantissas(data, starts, shape)
    frac = np.maximum(after, 0)
    values = mantissa / TENS[np.minimum(frac, WIDEST - 1)]
    np.negative(values, out=values, where=lead == ord("-"))
    for i in np.flatnonzero(~plain).tolist():
        try:
            values[i] = float(raw[starts[i] : ends[i]])
        except ValueError:
            return None
    return values, int(frac.max(initial=0))


def _mantissas(data: np.ndarray, starts: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """The integer of each token's digits, by groups of one shape (-1: not read here, 0).

    The groups come from one stable sort of the small shape codes, so a text of many shapes
    costs no more passes over its tokens than one of a single shape."""
    mantissa = np.zeros(starts.size)
    order = np.argsort(shape, kind="stable")
    ordered = shape[order]
    cuts = np.flatnonzero(ordered[1:] != ordered[:-1]) + 1
    for begin, end in zip([0, *cuts.tolist()], [*cuts.tolist(), order.size], strict=True):
        key = int(ordered[begin])
        if key < 0:
            continue
        width, point, sign = key // 2 // (WIDEST + 1), key // 2 % (WIDEST + 1) - 1, key % 2
        group = order[begin:end]
        place = width - 1 - np.arange(width)  # bytes to each column's right, the point's among them
        power = TENS[place - (place > point) * (point >= 0)]
        power[(place == point) | (np.arange(width) < sign)] = 0.0
        rows = sliding_window_view(data, width)[starts[group]]
        mantissa[group] = np.einsum("ij,j->i", rows, power) - ord("0") * power.sum()
    return mantissa


def _points(raw: bytes, data: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each token's count of points, and the digits after its point (-1 for none; any one of several).

    A table is printed with one precision: where every point of the text sits that far from the end
    of a token, no search is needed to know whose it is."""
    first = raw.find(b".")
    if first < 0:
        return np.zeros(starts.size, dtype=np.int64), np.full(starts.size, -1)
    guess = int(ends[np.searchsorted(ends, first, side="right")]) - 1 - first
    hit = (data[np.maximum(ends - 1 - guess, 0)] == ord(".")) & (ends - starts > guess)
    if np.count_nonzero(hit) == raw.count(b"."):
        return hit.astype(np.int64), np.where(hit, guess, -1)
    dots = np.flatnonzero(data == ord("."))
    owner = np.searchsorted(ends, dots, side="right")
    after = np.full(starts.size, -1)
    after[owner] = ends[owner] - 1 - dots
    return np.bincount(owner, minlength=starts.size), after


def _line_starts(raw: bytes, data: np.ndarray) -> np.ndarray:
    """Where each line starts as `str.splitlines` cuts them (\n, \r\n, \r, \v, \f), then the end."""
    if any(c in raw for c in (b"\r", b"\v", b"\f")):
        breaks = np.flatnonzero(
            (data == 10) | (data == 11) | (data == 12) | ((data == 13) & np.append(data[1:] != 10, True))
        )
    else:
        breaks = np.flatnonzero(data == 10)
    ends = breaks + 1 if breaks.size and breaks[-1] == data.size - 1 else np.append(breaks + 1, data.size)
    return np.concatenate(([0], ends)).astype(np.int64, copy=False)
