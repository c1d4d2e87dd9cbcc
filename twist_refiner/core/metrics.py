# SPDX-License-Identifier: GPL-3.0-or-later
"""Accuracy metrics of the paper's experiment (§4.2) and of collateral change."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import quaternion as Q

SUCCESS_DROP = 0.8
"""A frame is refined when its rotation error dropped by at least this share (FSR)."""


def error_degrees(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic rotation error between two rotation tracks, degrees."""
    return np.degrees(Q.angle_between(a, b))


@dataclass
class ErrorStats:
    """Rotation errors on error frames before and after refinement, accumulated over clips."""

    before: list[np.ndarray] = field(default_factory=list)
    after: list[np.ndarray] = field(default_factory=list)

    def add(self, before: np.ndarray, after: np.ndarray) -> None:
        self.before.append(np.asarray(before, float))
        self.after.append(np.asarray(after, float))

    def _cat(self):
        if not self.before:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(self.before), np.concatenate(self.after)

    def summary(self) -> dict[str, float]:
        """frames, refined, FSR %, MAE/RMSE before and after (°), RER %, removed %."""
        before, after = self._cat()
        n = before.size
        if n == 0:
            return {
                "frames": 0,
                "refined": 0,
                "fsr": float("nan"),
                "mae_before": float("nan"),
                "mae_after": float("nan"),
                "rmse_before": float("nan"),
                "rmse_after": float("nan"),
                "rer": float("nan"),
                "removed": float("nan"),
            }
        # A relative tolerance keeps an exact 80% drop from failing on rounding.
        refined = int(np.count_nonzero(after <= (1.0 - SUCCESS_DROP + 1e-9) * before))
        mae_b, mae_a = float(before.mean()), float(after.mean())
        rer = 100.0 * mae_a / mae_b if mae_b > 0 else float("nan")
        return {
            "frames": n,
            "refined": refined,
            "fsr": 100.0 * refined / n,
            "mae_before": mae_b,
            "mae_after": mae_a,
            "rmse_before": float(np.sqrt(np.mean(before**2))),
            "rmse_after": float(np.sqrt(np.mean(after**2))),
            "rer": rer,
            "removed": 100.0 - rer,
        }


@dataclass
class ChangeStats:
    """Distribution of rotation change (°) on frames that should not have changed."""

    values: list[np.ndarray] = field(default_factory=list)

    def add(self, change: np.ndarray) -> None:
        self.values.append(np.asarray(change, float).ravel())

    def summary(self) -> dict[str, float]:
        v = np.concatenate(self.values) if self.values else np.zeros(0)
        if v.size == 0:
            return {"frames": 0, "p99": float("nan"), "max": float("nan"), "over_0_5": 0}
        return {
            "frames": int(v.size),
            "p99": float(np.percentile(v, 99)),
            "max": float(v.max()),
            "over_0_5": int(np.count_nonzero(v > 0.5)),
        }
