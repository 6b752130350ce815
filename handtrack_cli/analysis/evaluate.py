"""Accuracy metrics of a tracking result against ground truth (pure functions of arrays).

Every function takes arrays and returns arrays or numbers; nothing here reads
files. Keypoints are in metres in the camera frame (formats.md 2, 3); errors
are returned in **millimetres**. NaN in the ground truth means "unknown" and
is skipped everywhere.

The metrics are the standard ones of hand-pose papers (the thesis itself
evaluates qualitatively, section 4.2.1):

- per-keypoint Euclidean error, its mean and median over all keypoints, over
  the five fingertips only, and per joint;
- the *success curve*: the fraction of frames whose **maximum** keypoint
  error is within a threshold, for thresholds 0-80 mm (Taylor et al. 2012,
  Tompson et al. 2014), and its normalised area;
- *jitter*: the mean frame-to-frame motion of the tracked keypoints on
  consecutive frames where the ground truth does not move;
- frames tracked (status 0 or 2) and frames per second from the per-stage
  timings that ``track`` writes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..io.poses import STATUS_NAMES, STATUS_REINITIALISED, STATUS_TRACKED
from ..pose import FINGERTIPS, KEYPOINT_NAMES

#: Thresholds of the success curve, mm: 0, 1, ..., 80.
SUCCESS_THRESHOLDS_MM = np.arange(0.0, 81.0, 1.0)
#: Ground truth moving less than this between two frames (every keypoint) counts as still, mm.
STILL_MM = 1.0


def match_frames(pred_frame_index: np.ndarray, truth_frame_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the prediction and of the ground truth that show the same frame.

    ``pred_frame_index`` (N,) and ``truth_frame_index`` (M,) are session frame
    numbers. Returns ``(pred_rows, truth_rows)``, two (K,) int arrays sorted by
    frame number, such that ``pred_frame_index[pred_rows] ==
    truth_frame_index[truth_rows]``. A frame listed twice in one file is
    matched by its first row.
    """
    _, pred_rows, truth_rows = np.intersect1d(np.asarray(pred_frame_index), np.asarray(truth_frame_index),
                                              assume_unique=False, return_indices=True)
    return pred_rows.astype(np.int64), truth_rows.astype(np.int64)


def keypoint_errors(predicted_m: np.ndarray, truth_m: np.ndarray) -> np.ndarray:
    """Euclidean error of every keypoint, mm.

    ``predicted_m`` and ``truth_m`` are (N, K, 3) camera-frame points in
    metres. Returns (N, K) float64 ``1000 * ||p - t||``; NaN where the ground
    truth (or the prediction) is NaN.
    """
    diff = np.asarray(predicted_m, dtype=np.float64) - np.asarray(truth_m, dtype=np.float64)
    return 1000.0 * np.sqrt(np.sum(diff * diff, axis=-1))


def _nan_stat(values: np.ndarray, fn) -> float | None:
    values = values[np.isfinite(values)]
    return float(fn(values)) if values.size else None


def error_summary(errors_mm: np.ndarray) -> dict:
    """Mean and median of (N, 21) keypoint errors in mm, overall, fingertips only, and per joint.

    Returns ``{"mean_mm", "median_mm", "fingertip_mean_mm",
    "fingertip_median_mm", "per_joint_mean_mm" (21,), "per_joint_median_mm"
    (21,), "keypoints_evaluated"}``; NaN entries are skipped and a statistic
    over no value is ``None`` (per joint: NaN).
    """
    errors_mm = np.asarray(errors_mm, dtype=np.float64).reshape(-1, len(KEYPOINT_NAMES))
    tips = errors_mm[:, list(FINGERTIPS)]
    valid = np.isfinite(errors_mm)
    count = valid.sum(axis=0)
    filled = np.where(valid, errors_mm, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_joint_mean = np.where(count > 0, filled.sum(axis=0) / count, np.nan)
    if errors_mm.shape[0]:
        masked = np.where(valid, errors_mm, np.nan)
        per_joint_median = np.full(masked.shape[1], np.nan)
        has = count > 0
        per_joint_median[has] = np.nanmedian(masked[:, has], axis=0)
    else:
        per_joint_median = np.full(errors_mm.shape[1], np.nan)
    return {
        "mean_mm": _nan_stat(errors_mm, np.mean),
        "median_mm": _nan_stat(errors_mm, np.median),
        "fingertip_mean_mm": _nan_stat(tips, np.mean),
        "fingertip_median_mm": _nan_stat(tips, np.median),
        "per_joint_mean_mm": per_joint_mean,
        "per_joint_median_mm": per_joint_median,
        "keypoints_evaluated": int(valid.sum()),
    }


def max_joint_error(errors_mm: np.ndarray) -> np.ndarray:
    """The largest keypoint error of each frame, mm: (N, K) -> (N,); NaN where a frame has no known keypoint."""
    errors_mm = np.asarray(errors_mm, dtype=np.float64)
    worst = np.max(np.where(np.isfinite(errors_mm), errors_mm, -np.inf), axis=-1, initial=-np.inf)
    return np.where(np.isneginf(worst), np.nan, worst)


def mean_frame_error(errors_mm: np.ndarray) -> np.ndarray:
    """The mean keypoint error of each frame, mm: (N, K) -> (N,); NaN where a frame has no known keypoint."""
    errors_mm = np.asarray(errors_mm, dtype=np.float64)
    valid = np.isfinite(errors_mm)
    count = valid.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.where(valid, errors_mm, 0.0).sum(axis=-1) / count, np.nan)


def success_curve(max_errors_mm: np.ndarray, thresholds_mm: np.ndarray = SUCCESS_THRESHOLDS_MM) -> np.ndarray:
    """Fraction of frames whose maximum keypoint error is within each threshold.

    ``max_errors_mm`` (N,) from :func:`max_joint_error` (NaN frames are not
    counted), ``thresholds_mm`` (T,). Returns (T,) fractions in [0, 1]:
    ``mean(max_error <= threshold)``; all zeros when no frame is known.
    """
    e = np.asarray(max_errors_mm, dtype=np.float64)
    e = e[np.isfinite(e)]
    t = np.asarray(thresholds_mm, dtype=np.float64)
    if e.size == 0:
        return np.zeros(t.shape)
    # searchsorted on the sorted errors counts the frames <= each threshold without a loop
    return np.searchsorted(np.sort(e), t, side="right") / e.size


def curve_area(fractions: np.ndarray, thresholds_mm: np.ndarray = SUCCESS_THRESHOLDS_MM) -> float:
    """Normalised area under a success curve (trapezoids), in [0, 1]: 1 = every frame within the first threshold."""
    t = np.asarray(thresholds_mm, dtype=np.float64)
    f = np.asarray(fractions, dtype=np.float64)
    if t.size < 2 or t[-1] == t[0]:
        return float(f[0]) if f.size else 0.0
    return float(np.sum((f[1:] + f[:-1]) * np.diff(t)) / 2.0 / (t[-1] - t[0]))


def still_pairs(frame_index: np.ndarray, truth_m: np.ndarray, still_mm: float = STILL_MM) -> np.ndarray:
    """Which consecutive row pairs (i, i+1) are consecutive frames on which the ground truth is still.

    ``frame_index`` (N,) sorted, ``truth_m`` (N, K, 3) metres. A pair is still
    when ``frame_index[i+1] == frame_index[i] + 1``, at least one keypoint is
    known in both frames, and every keypoint known in both moved less than
    ``still_mm``. Returns (N-1,) bool.
    """
    frame_index = np.asarray(frame_index)
    if len(frame_index) < 2:
        return np.zeros(0, dtype=bool)
    motion = keypoint_errors(truth_m[1:], truth_m[:-1])  # (N-1, K) mm, NaN where unknown
    known = np.isfinite(motion)
    fast = np.where(known, motion, 0.0) >= still_mm
    return (np.diff(frame_index) == 1) & known.any(axis=-1) & ~fast.any(axis=-1)


def jitter(predicted_m: np.ndarray, pairs: np.ndarray) -> float | None:
    """Mean frame-to-frame motion of the predicted keypoints over the selected pairs, mm.

    ``predicted_m`` (N, K, 3) metres, ``pairs`` (N-1,) bool from
    :func:`still_pairs` (and-ed with "both frames tracked"). The mean of
    ``||p[i+1, k] - p[i, k]||`` over selected pairs and all K keypoints, or
    ``None`` when no pair is selected. On still ground truth every mm of it
    is tracker noise.
    """
    pairs = np.asarray(pairs, dtype=bool)
    if not pairs.any():
        return None
    p = np.asarray(predicted_m, dtype=np.float64)
    motion = keypoint_errors(p[1:][pairs], p[:-1][pairs])
    return _nan_stat(motion, np.mean)


def tracked_mask(status: np.ndarray) -> np.ndarray:
    """(N,) bool: rows whose pose counts as a tracking result (status 0 tracked or 2 re-initialised)."""
    status = np.asarray(status)
    return (status == STATUS_TRACKED) | (status == STATUS_REINITIALISED)


def status_counts(status: np.ndarray) -> dict[str, int]:
    """Rows per status name (formats.md 2), e.g. ``{"tracked": 10, "no hand": 2, ...}``; unknown codes as numbers."""
    codes, counts = np.unique(np.asarray(status, dtype=np.int64), return_counts=True)
    return {STATUS_NAMES.get(int(c), str(int(c))): int(n) for c, n in zip(codes, counts)}


def seconds_per_frame(timing: dict[str, np.ndarray]) -> np.ndarray | None:
    """(N,) seconds spent on each row: the ``total`` stage if written, else the sum of all stages; None without timings."""
    if not timing:
        return None
    if "total" in timing:
        return np.asarray(timing["total"], dtype=np.float64)
    return np.sum([np.asarray(t, dtype=np.float64) for t in timing.values()], axis=0)


def frames_per_second(timing: dict[str, np.ndarray]) -> float | None:
    """Rows processed per second of measured time: ``N / sum(seconds_per_frame)``; None without (non-zero) timings."""
    s = seconds_per_frame(timing)
    if s is None or s.size == 0:
        return None
    total = float(np.sum(s[np.isfinite(s)]))
    return s.size / total if total > 0 else None


@dataclass
class Evaluation:
    """Everything ``handtrack evaluate`` reports; :meth:`to_dict` is its ``--json`` form."""

    rows: int  # rows of poses.h5
    truth_rows: int  # rows of ground_truth.h5
    matched: int  # rows showing a frame present in both files
    tracked: int  # matched rows with status 0 or 2
    not_tracked: int  # matched rows with status 1 or 3 (not used for errors)
    evaluated: int  # tracked matched rows with at least one known ground-truth keypoint
    frames_without_truth: int  # rows of poses.h5 whose frame is not in the ground truth
    status: dict[str, int]  # rows of poses.h5 per status
    mean_mm: float | None
    median_mm: float | None
    fingertip_mean_mm: float | None
    fingertip_median_mm: float | None
    per_joint_mean_mm: dict[str, float | None]
    per_joint_median_mm: dict[str, float | None]
    thresholds_mm: list[float]
    success: list[float]  # fraction of evaluated frames with max error <= threshold
    success_area: float
    jitter_mm: float | None
    still_pairs: int
    still_mm: float
    fps: float | None
    # per evaluated frame, for plots (not in the JSON)
    frame_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)
    frame_mean_mm: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    frame_max_mm: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def to_dict(self) -> dict:
        d = asdict(self)
        for key in ("frame_index", "frame_mean_mm", "frame_max_mm"):
            d.pop(key)
        return d


def _named(values: np.ndarray) -> dict[str, float | None]:
    return {name: (float(v) if np.isfinite(v) else None) for name, v in zip(KEYPOINT_NAMES, values)}


def evaluate(pred_frame_index: np.ndarray, pred_keypoints_m: np.ndarray, status: np.ndarray,
             truth_frame_index: np.ndarray, truth_keypoints_m: np.ndarray, timing: dict[str, np.ndarray] | None = None,
             thresholds_mm: np.ndarray = SUCCESS_THRESHOLDS_MM, still_mm: float = STILL_MM) -> Evaluation:
    """All metrics of a tracking result against ground truth.

    ``pred_frame_index`` (N,), ``pred_keypoints_m`` (N, 21, 3) metres,
    ``status`` (N,) as in poses.h5; ``truth_frame_index`` (M,),
    ``truth_keypoints_m`` (M, 21, 3) metres with NaN where unknown;
    ``timing`` stage -> (N,) seconds. Rows are matched by frame number; only
    rows with status 0 or 2 count for errors and jitter.
    """
    pred_frame_index = np.asarray(pred_frame_index, dtype=np.int64)
    status = np.asarray(status)
    pr, tr = match_frames(pred_frame_index, truth_frame_index)
    frames = pred_frame_index[pr]
    pred = np.asarray(pred_keypoints_m, dtype=np.float64)[pr]
    truth = np.asarray(truth_keypoints_m, dtype=np.float64)[tr]
    ok = tracked_mask(status[pr])

    errors = keypoint_errors(pred[ok], truth[ok])  # (T, 21) mm
    worst = max_joint_error(errors)
    known = np.isfinite(worst)
    summary = error_summary(errors)
    curve = success_curve(worst, thresholds_mm)

    pairs = still_pairs(frames, truth, still_mm) & ok[1:] & ok[:-1]
    return Evaluation(
        rows=len(pred_frame_index), truth_rows=len(np.asarray(truth_frame_index)), matched=len(pr),
        tracked=int(ok.sum()), not_tracked=int((~ok).sum()), evaluated=int(known.sum()),
        frames_without_truth=len(pred_frame_index) - len(pr), status=status_counts(status),
        mean_mm=summary["mean_mm"], median_mm=summary["median_mm"],
        fingertip_mean_mm=summary["fingertip_mean_mm"], fingertip_median_mm=summary["fingertip_median_mm"],
        per_joint_mean_mm=_named(summary["per_joint_mean_mm"]),
        per_joint_median_mm=_named(summary["per_joint_median_mm"]),
        thresholds_mm=[float(t) for t in thresholds_mm], success=[float(f) for f in curve],
        success_area=curve_area(curve, thresholds_mm), jitter_mm=jitter(pred, pairs), still_pairs=int(pairs.sum()),
        still_mm=float(still_mm), fps=frames_per_second(timing or {}),
        frame_index=frames[ok][known], frame_mean_mm=mean_frame_error(errors)[known], frame_max_mm=worst[known],
    )


def pyplot():
    """matplotlib.pyplot on the headless Agg backend, its font-cache chatter kept off the user's stderr."""
    import logging

    import matplotlib

    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_success_curve(evaluations: dict[str, Evaluation], path=None, ax=None):
    """Draw the success curves of one or more labelled evaluations (matplotlib, Agg).

    With ``path`` the figure is saved as PNG there; with ``ax`` it is drawn
    into that axes. Returns the matplotlib figure.
    """
    plt = pyplot()
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.5, 4), dpi=100)
    for label, ev in evaluations.items():
        ax.plot(ev.thresholds_mm, np.asarray(ev.success) * 100.0,
                label=f"{label} (area {ev.success_area:.2f}, {ev.evaluated} frames)")
    ax.set_xlabel("maximum keypoint error threshold (mm)")
    ax.set_ylabel("frames within threshold (%)")
    ax.set_xlim(0, max((ev.thresholds_mm[-1] for ev in evaluations.values()), default=80))
    ax.set_ylim(0, 100)
    ax.grid(True, alpha=0.3)
    ax.set_title("success curve")
    ax.legend(loc="lower right", fontsize=8)
    fig = fig or ax.figure
    if path is not None:
        fig.tight_layout()
        fig.savefig(path, format="png")
        plt.close(fig)
    return fig
