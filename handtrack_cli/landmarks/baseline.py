"""The landmark-only baseline: the network's 21 landmarks lifted by the measured depth, no model fitting.

What the tracker with landmarks has to beat (issue 16's targets): per frame,
the hand is found by the observation stage (the skin blob gives the first
crop), the network runs on a crop from the previous frame's landmarks (or
the blob), and the landmarks are lifted by
:func:`~handtrack_cli.landmarks.lifting.lift_landmarks`. A frame whose
presence is below ``landmarks.min_presence`` has no estimate (status 1).

:func:`landmark_baseline` returns per-frame arrays; the robust accuracy suite
(issue 14) shows it as the method ``landmarks`` (registered below when that
suite's ``register_method`` exists), and ``bench accuracy`` of the model
suite as a column beside the tracker's budgets.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import Config
from ..io import STATUS_BAD_FRAME, STATUS_NO_HAND, STATUS_TRACKED, BadFrame, Session
from .stage import LandmarkStage


@dataclass
class BaselineOutput:
    """Per processed frame: ``frame_index`` (N,), ``keypoints`` (N, 21, 3) m (NaN = no estimate),
    ``status`` (N,) poses.h5 codes, ``presence`` (N,); ``fps`` steady-state frames/s (the first frame
    excluded) and ``ms_per_frame`` (observation + network + lifting)."""

    frame_index: np.ndarray
    keypoints: np.ndarray
    status: np.ndarray
    presence: np.ndarray
    fps: float
    ms_per_frame: float


def landmark_baseline(session_dir: str | Path, cfg: Config | None = None, frames=None) -> BaselineOutput:
    """Run the landmark-only baseline over ``frames`` (default all) of a session."""
    from ..model import HandModel
    from ..observe import Segmenter, SkinModel

    cfg = cfg or Config()
    s = Session(session_dir)
    frames = range(len(s)) if frames is None else list(frames)
    segmenter = Segmenter(SkinModel.from_config(cfg.skin), cfg.segment)
    stage = LandmarkStage(cfg.landmarks, s.intrinsics)
    hand_length = HandModel.from_config(cfg.hand).hand_length_m()
    idx, kps, status, presence, times = [], [], [], [], []
    for item in s.frames(frames):
        t0 = time.perf_counter()
        kp = np.full((21, 3), np.nan)
        p = 0.0
        if isinstance(item, BadFrame):
            st = STATUS_BAD_FRAME
            stage.reset()
            index = item.index
        else:
            index = item.index
            obs = segmenter.observe(item, s.intrinsics)
            flm = stage.observe(item.rgb, item.depth, obs.mask if obs.hand_found else None, hand_length)
            st = STATUS_NO_HAND
            if flm is not None:
                p = flm.presence
                if flm.found and np.isfinite(flm.points_m).all():
                    kp, st = flm.points_m, STATUS_TRACKED
        times.append(time.perf_counter() - t0)
        idx.append(index)
        kps.append(kp)
        status.append(st)
        presence.append(p)
    steady = times[1:] or times
    ms = 1000.0 * float(np.mean(steady)) if steady else 0.0
    return BaselineOutput(np.array(idx, dtype=np.int32), np.array(kps).reshape(-1, 21, 3),
                          np.array(status, dtype=np.uint8), np.array(presence), 1000.0 / ms if ms > 0 else 0.0, ms)


def _register_with_the_robust_suite() -> None:
    """Register ``landmarks`` as a method of the robust accuracy suite (issue 14) when it is installed."""
    try:
        from ..bench import MethodOutput, register_method
    except ImportError:
        return

    def run(session_dir, cfg, sequence=None):
        out = landmark_baseline(session_dir, cfg)
        return MethodOutput(out.frame_index, out.keypoints, out.status, out.fps)

    register_method("landmarks", run)


_register_with_the_robust_suite()
