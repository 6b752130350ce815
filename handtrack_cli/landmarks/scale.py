"""The hand's size from the data: scale estimates of several frames, combined robustly.

Each frame with confident landmarks gives one estimate: the scale that
:func:`~handtrack_cli.landmarks.ik.fit_pose` (``fit_scale=True``) fits to the
lifted landmarks, relative to the model's scale, with the fit's RMS
distance. :class:`ScaleEstimate` keeps the estimates of good fits and gives
their median; once ``frames`` estimates are in, it is final.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ScaleEstimate:
    """Median of per-frame hand scale estimates (absolute ``hand_scale`` values) of fits whose RMS
    keypoint distance is at most ``max_rms_m``; final after ``frames`` of them."""

    frames: int = 5
    max_rms_m: float = 0.02
    lower: float = 0.6
    upper: float = 1.5
    values: list[float] = field(default_factory=list)

    def accepts(self, scale: float, rms_m: float) -> bool:
        """Whether a frame's estimate (absolute scale, the fit's RMS in metres) would be kept."""
        return not self.final and bool(np.isfinite(scale) and np.isfinite(rms_m)) and rms_m <= self.max_rms_m

    def add(self, scale: float, rms_m: float) -> bool:
        """Record one frame's estimate (clipped to [lower, upper]); True if it was kept."""
        if not self.accepts(scale, rms_m):
            return False
        self.values.append(float(np.clip(scale, self.lower, self.upper)))
        return True

    @property
    def final(self) -> bool:
        return len(self.values) >= self.frames

    @property
    def value(self) -> float | None:
        """The median of the kept estimates, or None before the first."""
        return float(np.median(self.values)) if self.values else None
