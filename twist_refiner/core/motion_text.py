# SPDX-License-Identifier: GPL-3.0-or-later
"""The numbers of a BVH MOTION section: their values, and where each line and token lies.

Reading a library at speed means not handing every number to Python's float(): a body of
plain decimals (`-12.3456`: ASCII digits, signs, points and whitespace) is parsed by numpy in
C and laid out from its bytes in a few vectorized passes. Anything else (exponents, nan,
other characters) takes the line-by-line path, which gives the same values and layout. The
layout lets `bvh.dumps` rewrite a changed token without splitting the whole text again.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MotionText:
    """The motion values of a text body and their layout (offsets are into the body)."""

    values: np.ndarray  # every number, in order
    line_starts: np.ndarray  # (lines + 1,) offset of each line as str.splitlines cuts them, then the end
    first_tokens: np.ndarray  # (lines,) index of each line's first number
    decimals: int  # the most digits after a decimal point


def scan(body: str) -> MotionText:
    """The numbers of `body` (whitespace-separated); ValueError at a token that is not one."""
    fast = _scan_bytes(body) if body.isascii() and not re.search(r"[\x1c-\x1f]", body) else None
    return fast if fast is not None else _scan_lines(body)


def _scan_lines(body: str) -> MotionText:
    lines = body.splitlines(keepends=True)
    tokens = [line.split() for line in lines]
    values = np.array([t for words in tokens for t in words], dtype=float)
    counts = np.array([len(words) for words in tokens], dtype=np.int64)
    starts = np.concatenate(([0], np.cumsum([len(line) for line in lines], dtype=np.int64)))
    decimals = max(map(len, re.findall(r"\.(\d+)", body)), default=0)
    firsts = np.concatenate(([0], np.cumsum(counts, dtype=np.int64)))[:-1]
    return MotionText(values, starts, firsts, decimals)


def _scan_bytes(body: str) -> MotionText | None:
    """The fast path: plain decimals only; None where the text needs the line-by-line one.

    The values come from numpy's C parser; the layout from comparisons and searches on the
    bytes (no per-byte lookup tables or running sums, which cost ten times more).
    """
    data = np.frombuffer(body.encode("ascii"), dtype=np.uint8)
    plain = (data < ord("0")) & (data != ord(" ")) & (data != ord(".")) & (data != ord("-")) & (data != ord("+"))
    if (data > ord("9")).any() or (plain & ((data < 9) | (data > 13))).any():
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy 1.x only warns at a token that is not a number
        try:
            values = np.fromstring(body, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    space = data <= ord(" ")
    first = np.flatnonzero(~space & np.concatenate(([True], space[:-1])))
    if first.size != values.size:  # "1-2" or "1.2.3" read as two numbers
        return None
    last = np.flatnonzero(~space & np.concatenate((space[1:], [True]))) + 1
    dots = np.flatnonzero(data == ord("."))
    decimals = int((last[np.searchsorted(last, dots)] - dots - 1).max()) if dots.size else 0
    breaks = np.flatnonzero(
        (data == 10) | (data == 11) | (data == 12) | ((data == 13) & np.append(data[1:] != 10, True))
    )
    ends = breaks + 1 if breaks.size and breaks[-1] == data.size - 1 else np.append(breaks + 1, data.size)
    starts = np.concatenate(([0], ends)).astype(np.int64)
    return MotionText(values, starts, np.searchsorted(first, starts[:-1]).astype(np.int64), decimals)
