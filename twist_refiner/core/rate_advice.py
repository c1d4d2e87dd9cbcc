# SPDX-License-Identifier: GPL-3.0-or-later
"""The frame-rate trap: keys captured at one rate, played in a scene at another.

Blender's BVH importer leaves "Update Scene FPS" off, so a 120 fps capture lands in a 24 fps
scene one key per frame: the threshold (°/s) and the Longest Interval (s) are then read at
24 fps, five times too coarse and too short, and an error that lasts 0.6 s of capture looks
like 3 s. When intervals were left alone for being too long, the chains are run again at
common capture rates to find whether one of them would correct them, so the user can be told
exactly what to change. A BVH read without a scene has its file's own rate: it gets the
advice without the search.
"""

from __future__ import annotations

from . import engine, outcome

CAPTURE_RATES = (30.0, 50.0, 60.0, 100.0, 120.0, 240.0)
"""Frame rates of common capture systems and exports, tried from the lowest."""


def too_long_count(results: dict, limits: outcome.Limits) -> int:
    """How many of the engine's intervals were left alone for not returning in time."""
    return sum(
        1
        for result in results.values()
        for iv in result.intervals
        if iv.held == "unreturned" and outcome.unreturned(iv.first, limits).status == "too_long"
    )


def correcting_rates(rotations, chains, geometries, *, settings, fps: float, spacing: float, range_limited: bool):
    """The common capture rates above `fps` at which no interval is too long any more.

    `spacing` is the frames between keys (1 for a capture keyed on every frame); the engine
    is run on the same samples as if the scene ran at each rate.
    """
    samples = len(next(iter(rotations.values())))
    rates = []
    for rate in CAPTURE_RATES:
        if rate <= fps * 1.01:
            continue
        sample_rate = rate / spacing
        _, results = engine.refine_chains(rotations, chains, geometries, fps=sample_rate, settings=settings)
        max_len = max(1, round(settings.max_interval * sample_rate))
        limits = outcome.Limits(samples, max_len, settings.max_interval, rate, range_limited)
        corrected = sum(iv.corrected for r in results.values() for iv in r.intervals)
        if corrected and not too_long_count(results, limits):
            rates.append(rate)
    return rates


def _listed(rates: list[float]) -> str:
    names = [f"{r:.4g}" for r in rates]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]


def _not_corrected(count: int, limits: outcome.Limits) -> str:
    frames = round(limits.seconds * limits.fps)
    return (
        f"{count} flagged interval{'s were' if count != 1 else ' was'} not corrected: the offset lasted longer than "
        f"Longest Interval ({limits.seconds:.3g} s = {frames} frames at {limits.fps:.4g} fps). "
    )


def advice_at_file_rate(count: int, limits: outcome.Limits) -> str:
    """What to tell the user about `count` intervals too long in a clip read at its file's own rate
    (a BVH without a scene): there is no other rate to suggest."""
    return _not_corrected(count, limits) + (
        f"{limits.fps:.4g} fps is the file's own frame rate, so if these are real errors, raise the longest "
        "interval (--max-interval) and run again."
    )


def advice(count: int, limits: outcome.Limits, rates: list[float]) -> str:
    """What to tell the user about `count` intervals left alone for being too long."""
    text = _not_corrected(count, limits)
    if rates:
        return text + (
            f"At {_listed(rates)} fps {'they' if count != 1 else 'it'} would be. If the take was captured at a higher "
            f"rate than {limits.fps:.4g} fps (Blender's BVH importer leaves Update Scene FPS off, so a 120 fps file "
            f"plays at the scene's {limits.fps:.4g} fps), set Output Properties > Frame Rate to the capture rate and "
            "run again; otherwise raise Longest Interval."
        )
    return text + (
        "If these are real errors, raise Longest Interval and run again; if the scene's frame rate is not the "
        "capture rate, set it first (Output Properties > Frame Rate)."
    )
