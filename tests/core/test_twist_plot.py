# SPDX-License-Identifier: GPL-3.0-or-later
"""The twist plot's series and their placement in pixels, without Blender or a GPU."""

from __future__ import annotations

import numpy as np

from tests.core.helpers import GEOMETRY, inject, limb_motion
from twist_refiner.core import twist_plot


def test_the_series_show_the_injected_level_shift_on_parent_and_child() -> None:
    parent, child = limb_motion(2.0, 120.0, seed=2)
    bad_p, bad_c = inject(parent, child, [(100, 139, 170.0)])  # past ±180° on the way: unwrapped
    frames = np.arange(len(parent), dtype=float) + 1.0
    clean = twist_plot.twists(frames, parent, child, GEOMETRY)
    bad = twist_plot.twists(frames, bad_p, bad_c, GEOMETRY)
    shift_p, shift_c = bad.parent - clean.parent, bad.child - clean.child
    assert np.allclose(shift_p[100:140], 170.0, atol=1e-6) and np.allclose(shift_p[:100], 0.0, atol=1e-6)
    assert np.allclose(shift_c[100:140], -170.0, atol=1e-6) and np.allclose(shift_c[140:], 0.0, atol=1e-6)


def test_the_window_and_the_pixels() -> None:
    frames = np.arange(1.0, 201.0)
    rows = twist_plot.window(frames, 50, 59)
    assert frames[rows[0]] == 40 and frames[rows[-1]] == 69  # ten frames each side
    rows = twist_plot.window(frames, 50, 89)
    assert frames[rows[0]] == 10 and frames[rows[-1]] == 129  # as long as the interval each side
    box = twist_plot.Box(100.0, 50.0, 200.0, 100.0)
    pts = twist_plot.to_pixels([0.0, 10.0], [-1.0, 1.0], box, (0.0, 10.0), (-1.0, 1.0))
    assert np.allclose(pts, [[100.0, 50.0], [300.0, 150.0]])
    series = twist_plot.Series(frames[:3], np.array([0.0, 10.0, 20.0]), np.array([0.0, -10.0, -20.0]))
    plot = twist_plot.Plot("t", 1, 3, series, series, "after")
    low, high = twist_plot.value_range(plot)
    assert low < -20.0 and high > 20.0
