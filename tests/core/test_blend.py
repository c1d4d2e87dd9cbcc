# SPDX-License-Identifier: GPL-3.0-or-later
"""Partial corrections: the weights of a strength with eased edges, applied exactly."""

from __future__ import annotations

import numpy as np

from tests.core.helpers import GEOMETRY, child_global, inject, limb_motion
from twist_refiner.core import blend, engine, metrics
from twist_refiner.core.chains import Chain


def test_weights_ease_from_full_at_the_edges_to_the_strength_inside() -> None:
    w = blend.weights(40, [blend.Span(10, 29, 0.25, ease=4)])
    assert np.all(w[:10] == 1.0) and np.all(w[30:] == 1.0)
    assert np.allclose(w[14:26], 0.25)
    edge = w[10:15]
    assert np.all(np.diff(edge) < 0) and edge[0] > 0.9  # fades from about 1 down to 0.25
    assert np.allclose(w[10:30], w[10:30][::-1])  # symmetric
    assert np.all(blend.weights(40, [blend.Span(10, 29, 0.25)])[10:30] == 0.25)  # no ease: a step


def test_a_blended_offset_keeps_the_child_exactly_and_removes_its_share() -> None:
    parent, child = limb_motion(3.0, 120.0, seed=5)
    bad_p, bad_c = inject(parent, child, [(100, 159, 80.0)])
    chain = Chain("p", "c")
    rotations, geometries = {"p": bad_p, "c": bad_c}, {chain: GEOMETRY}
    _, results = engine.refine_chains(rotations, [chain], geometries, fps=120.0)
    assert metrics.error_degrees(results[chain].parent, parent).max() < 1.0
    weights = blend.weights(len(parent), [blend.Span(100, 159, 0.5, ease=5)])
    out = blend.apply(rotations, [chain], geometries, {chain: results[chain].offset}, {chain: weights})
    error = metrics.error_degrees(out["p"], parent)
    assert np.allclose(error[110:150], 40.0, atol=1.0)
    assert error[:100].max() < 1e-6 and error[160:].max() < 1e-6
    held = metrics.error_degrees(child_global(out["p"], out["c"]), child_global(bad_p, bad_c))
    assert held.max() < 1e-6
    # Full weights give the engine's own result.
    full = blend.apply(rotations, [chain], geometries, {chain: results[chain].offset}, {})
    assert metrics.error_degrees(full["p"], results[chain].parent).max() < 1e-6
