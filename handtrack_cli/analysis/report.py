"""A self-contained HTML report of a tracking run (``handtrack report``).

One page, no external resource: every picture and plot is a PNG embedded as
base64, and there is no script. In reading order it shows:

* a **summary** table (frames, status, steady-state speed, score, errors,
  session, hand model, software);
* a **filmstrip** of evenly spaced frames: the shaded model in the tracked
  pose and its 21-keypoint skeleton over the colour image (the grey depth
  image for a depth-only session), cropped around the hand, status and score
  under each; the pictures are drawn by the overlay video's own
  :meth:`~handtrack_cli.overlay.OverlayComposer.picture`;
* with ground truth, the **worst frames** (largest mean keypoint error), the
  estimate beside the ground-truth skeleton, and the **accuracy** plots:
  error per frame, error per keypoint and frame (a heatmap, with the mean per
  keypoint beside it), the success curve;
* the **score and status** per frame; with the landmark network's answer
  stored in poses.h5 and the session's camera, the fitted model **against
  the landmarks** per frame (a second opinion that needs no ground truth);
  with the adapted skin colour stored in poses.h5, the **skin colour** the
  session's skin model adapted to per frame against the prior's;
  the **keypoint trajectories** (wrist
  and fingertips, x y z in the camera frame over time, the ground truth
  dashed), the **time** per frame per stage with the initialisation frames
  marked and the axis scaled to the steady state, and the average time per
  module and per optimisation phase over the steady-state frames (the
  thesis's figures 4.6 and 4.7);
* folded away (``<details>``): the configuration as TOML, the hand model and
  the skin model as tables, the per-keypoint numbers.

Sections that need ground truth (or the session's images) say so in one line
when it is missing.
"""

from __future__ import annotations

import base64
import html
import io
import json
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..config import Config, from_dict, to_toml
from ..errors import ConfigError
from ..io.poses import STATUS_NAMES, STATUS_REINITIALISED, STATUS_TRACKED, Poses
from ..io.truth import GroundTruth
from ..pose import KEYPOINT_NAMES, POSE_NAMES
from .evaluate import (
    Evaluation,
    frames_per_second,
    keypoint_errors,
    match_frames,
    plot_success_curve,
    pyplot,
    seconds_per_frame,
    status_counts,
    tracked_mask,
)

#: Stages outside the optimisation (figure 4.6 of the thesis), in pipeline order.
MODULE_STAGES = ("load", "preprocess", "skin", "isolate")
#: Phases of the optimisation (figure 4.7): forward kinematics, rendering, the objective, the swarm update.
PHASE_STAGES = ("kinematics", "render", "objective", "optimise")
STATUS_COLOURS = {0: "#2ca02c", 1: "#7f7f7f", 2: "#ff7f0e", 3: "#d62728"}
#: Pictures of the filmstrip, evenly spaced over the rows of poses.h5.
FILMSTRIP_FRAMES = 8
#: Worst frames shown when ground truth exists.
WORST_FRAMES = 4
#: Size of one picture (width, height) in pixels, and the padding of the box around the hand (fraction of its size).
PICTURE_SIZE = (320, 240)
PICTURE_PADDING = 0.35
#: Keypoints whose trajectories are plotted, and their colours (the skeleton's finger colours; the wrist black).
TRAJECTORY_KEYPOINTS = ("wrist", "thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip")
TRAJECTORY_COLOURS = ("#222222", "#e03c3c", "#d9a300", "#3aa63a", "#2f86e0", "#a050e0")
#: The plots of the accuracy section (they need ground truth), in page order.
ACCURACY_PLOTS = ("error", "joints", "success")


@dataclass
class Plot:
    """One embedded figure: ``key`` names it in the page (``id="plot-<key>"``), ``png`` its bytes."""

    key: str
    title: str
    png: bytes
    caption: str = ""


@dataclass
class Picture:
    """One picture of a frame: ``png`` bytes, ``caption`` lines shown under it, ``alt`` text."""

    png: bytes
    caption: list[str]
    alt: str


@dataclass
class FramePictures:
    """The pictures of the report: ``filmstrip`` (one per frame), ``worst`` (estimate, ground truth) pairs.

    ``note`` says in one line why there are none (no session, ...), else is empty.
    """

    filmstrip: list[Picture] = field(default_factory=list)
    worst: list[tuple[Picture, Picture]] = field(default_factory=list)
    note: str = ""


# ---------------------------------------------------------------------------
# Which frames: steady state, initialisation, errors per keypoint
# ---------------------------------------------------------------------------

def initialisation_rows(status: np.ndarray) -> np.ndarray:
    """(N,) bool: rows searched from scratch (status re-initialised: the first frame, and after a loss)."""
    return np.asarray(status) == STATUS_REINITIALISED


def steady_rows(status: np.ndarray) -> np.ndarray:
    """(N,) bool: rows tracked from the previous frame's pose (status tracked), the tracker's steady state."""
    return np.asarray(status) == STATUS_TRACKED


def joint_errors(poses: Poses, truth: GroundTruth) -> tuple[np.ndarray, np.ndarray]:
    """The error of every keypoint of every evaluated row: ``(rows (T,) int, errors (T, 21) mm)``.

    Rows are those of ``poses`` with status tracked or re-initialised whose
    frame has ground truth with at least one known keypoint, in frame order;
    an unknown ground-truth keypoint is NaN (as :func:`~handtrack_cli.evaluate.evaluate`).
    """
    pr, tr = match_frames(poses.frame_index, truth.frame_index)
    ok = tracked_mask(np.asarray(poses.status)[pr])
    pr, tr = pr[ok], tr[ok]
    errors = keypoint_errors(np.asarray(poses.keypoints)[pr], np.asarray(truth.keypoints)[tr])
    known = np.isfinite(errors).any(axis=1)
    return pr[known], errors[known]


def truth_by_row(poses: Poses, truth: GroundTruth) -> np.ndarray:
    """(N, 21, 3) metres: the ground-truth keypoints of each row's frame, NaN where there is none."""
    out = np.full((len(poses), 21, 3), np.nan)
    pr, tr = match_frames(poses.frame_index, truth.frame_index)
    out[pr] = np.asarray(truth.keypoints, dtype=np.float64)[tr]
    return out


def filmstrip_rows(n: int, count: int = FILMSTRIP_FRAMES) -> np.ndarray:
    """(<= count,) int: rows 0 .. n - 1 evenly spaced, the first and the last included."""
    if n <= 0 or count <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.rint(np.linspace(0, n - 1, min(count, n))).astype(np.int64))


def worst_rows(rows: np.ndarray, errors: np.ndarray, count: int = WORST_FRAMES) -> np.ndarray:
    """(<= count,) int: the ``rows`` with the largest mean keypoint error (``errors`` (T, 21) mm), worst first."""
    mean = np.nanmean(errors, axis=1) if len(errors) else np.zeros(0)
    order = np.argsort(-mean, kind="stable")[:max(count, 0)]
    return np.asarray(rows)[order]


# ---------------------------------------------------------------------------
# Plots (matplotlib, Agg; PNG bytes)
# ---------------------------------------------------------------------------

def figure_png(fig) -> bytes:
    """A matplotlib figure as PNG bytes (the figure is closed)."""
    plt = pyplot()
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def plot_score_status(frame_index: np.ndarray, score: np.ndarray, status: np.ndarray) -> bytes:
    """Objective score F per frame (line) above a strip coloured by status (formats.md 2). Arrays (N,)."""
    plt = pyplot()
    fig, (ax, strip) = plt.subplots(2, 1, figsize=(9, 3.8), sharex=True, gridspec_kw={"height_ratios": [4, 1]})
    frame_index, score, status = np.asarray(frame_index), np.asarray(score, dtype=np.float64), np.asarray(status)
    ax.plot(frame_index, score, lw=1, color="#1f77b4")
    ax.set_ylabel("objective F")
    ax.set_title("score per frame")
    ax.grid(True, alpha=0.3)
    for code, name in STATUS_NAMES.items():
        sel = status == code
        if sel.any():
            strip.scatter(frame_index[sel], np.zeros(int(sel.sum())), marker="|", s=200, color=STATUS_COLOURS[code],
                          label=f"{name} ({int(sel.sum())})")
    strip.set_yticks([])
    strip.set_xlabel("frame")
    if len(frame_index):
        strip.legend(loc="upper center", bbox_to_anchor=(0.5, -0.9), ncol=4, fontsize=8, frameon=False)
    return figure_png(fig)


def landmark_offsets_px(poses: Poses, intrinsics, min_presence: float) -> np.ndarray:
    """(N,) the median distance, pixels, between each row's fitted keypoints projected with ``intrinsics``
    and the landmarks the network found on its frame (``landmarks/uv``); NaN where the row has no pose, the
    network did not run or its presence is below ``min_presence`` (it found no hand)."""
    n = len(poses)
    out = np.full(n, np.nan)
    if poses.landmarks_uv is None or not n:
        return out
    presence = np.nan_to_num(np.asarray(poses.landmarks_presence, dtype=np.float64), nan=-1.0)
    ok = (np.isfinite(poses.keypoints).all(axis=(1, 2)) & np.isfinite(poses.landmarks_uv).all(axis=(1, 2))
          & (presence >= min_presence) & (poses.keypoints[:, :, 2] > 0).all(axis=1))
    if ok.any():
        uv = intrinsics.project(poses.keypoints[ok].astype(np.float64))
        out[ok] = np.median(np.linalg.norm(uv - poses.landmarks_uv[ok], axis=2), axis=1)
    return out


def plot_landmark_offsets(frame_index: np.ndarray, offsets_px: np.ndarray, presence: np.ndarray) -> bytes:
    """The per-frame offsets of :func:`landmark_offsets_px` (N,) above the network's presence score (N,)."""
    plt = pyplot()
    fig, (ax, pres) = plt.subplots(2, 1, figsize=(9, 3.8), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(frame_index, offsets_px, lw=1, color="#d62728")
    ax.set_ylabel("median offset (px)")
    ax.set_ylim(bottom=0)
    ax.set_title("fitted keypoints against the landmark network")
    ax.grid(True, alpha=0.3)
    pres.plot(frame_index, presence, lw=1, color="#7f7f7f")
    pres.set_ylim(0, 1.05)
    pres.set_ylabel("presence")
    pres.set_xlabel("frame")
    pres.grid(True, alpha=0.3)
    return figure_png(fig)


def plot_skin_colour(frame_index: np.ndarray, updates: np.ndarray, uv_mean: np.ndarray, second_moment: np.ndarray,
                     prior_mean=None) -> bytes:
    """The session's adapted skin colour per frame (``skin/*`` of poses.h5): the U and V means (N, 2), 8-bit
    units, each with a band of one standard deviation (from the second moments (N, 2, 2)), the prior model's
    mean (2,) dashed, above the count of frames adapted to (N,)."""
    plt = pyplot()
    fig, (ax, count) = plt.subplots(2, 1, figsize=(9, 3.8), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    frame_index = np.asarray(frame_index)
    mean = np.asarray(uv_mean, dtype=np.float64)
    var = np.diagonal(np.asarray(second_moment, dtype=np.float64), axis1=1, axis2=2) - mean ** 2
    std = np.sqrt(np.clip(var, 0.0, None))
    for c, (name, colour) in enumerate((("U", "#1f77b4"), ("V", "#d62728"))):
        ax.plot(frame_index, mean[:, c], lw=1, color=colour, label=f"adapted {name}")
        ax.fill_between(frame_index, mean[:, c] - std[:, c], mean[:, c] + std[:, c], color=colour, alpha=0.15,
                        lw=0)
        if prior_mean is not None:
            ax.axhline(float(prior_mean[c]), color=colour, lw=1, ls="--", label=f"prior {name}")
    ax.set_ylabel("U, V (8-bit)")
    ax.set_title("skin colour adapted to the session")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    count.plot(frame_index, updates, lw=1, color="#7f7f7f")
    count.set_ylim(bottom=0)
    count.set_ylabel("frames")
    count.set_xlabel("frame")
    count.grid(True, alpha=0.3)
    return figure_png(fig)


def stage_order(timing: dict[str, np.ndarray]) -> list[str]:
    """The stages of ``timing`` except ``total``: modules, then optimisation phases, then any other, in that order."""
    known = [s for s in MODULE_STAGES + PHASE_STAGES if s in timing]
    return known + sorted(s for s in timing if s not in known and s != "total")


def unattributed_seconds(timing: dict[str, np.ndarray]) -> np.ndarray | None:
    """(N,) seconds of ``total`` not covered by the named stages (clipped at 0); None without ``total``."""
    if "total" not in timing:
        return None
    parts = [np.asarray(timing[s], dtype=np.float64) for s in stage_order(timing)]
    named = np.sum(parts, axis=0) if parts else 0.0
    return np.clip(np.asarray(timing["total"], dtype=np.float64) - named, 0.0, None)


def steady_time_limit_ms(totals_ms: np.ndarray, initialising: np.ndarray) -> float | None:
    """The time axis's top, ms: 1.15 x the slowest steady-state frame, None when no initialisation frame is slower.

    ``totals_ms`` (N,) time per frame, ``initialising`` (N,) bool. None (let
    the axis fit everything) when there is no steady-state frame.
    """
    totals_ms = np.asarray(totals_ms, dtype=np.float64)
    steady = totals_ms[~np.asarray(initialising, dtype=bool) & np.isfinite(totals_ms)]
    if steady.size == 0 or not np.isfinite(totals_ms).any():
        return None
    top = 1.15 * float(steady.max())
    return top if np.nanmax(totals_ms) > top else None


def plot_stage_times(frame_index: np.ndarray, timing: dict[str, np.ndarray], status: np.ndarray) -> bytes:
    """Milliseconds per frame in each stage, stacked, ``total`` as a line; initialisation frames shaded.

    ``timing``: stage -> (N,) seconds; ``status`` (N,). The axis is scaled to
    the steady state (:func:`steady_time_limit_ms`): an initialisation frame
    beyond it is cut and its total written at the top.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.8))
    frame_index = np.asarray(frame_index)
    stages = stage_order(timing)
    layers = [1000.0 * np.asarray(timing[s], dtype=np.float64) for s in stages]
    labels = list(stages)
    rest = unattributed_seconds(timing)
    if rest is not None and rest.any():
        layers.append(1000.0 * rest)
        labels.append("other")
    init = initialisation_rows(status)
    per_frame = seconds_per_frame(timing)
    totals_ms = 1000.0 * per_frame if per_frame is not None else np.zeros(len(frame_index))
    if layers and len(frame_index):
        ax.stackplot(frame_index, *layers, labels=labels, alpha=0.85, step="mid")
    if "total" in timing and len(frame_index):
        ax.step(frame_index, totals_ms, where="mid", color="k", lw=0.8, label="total")
    for k, f in enumerate(frame_index[init]):
        ax.axvspan(f - 0.5, f + 0.5, color="#ff7f0e", alpha=0.25, lw=0, label="initialisation" if k == 0 else None)
    top = steady_time_limit_ms(totals_ms, init) if len(frame_index) else None
    if top is not None:
        ax.set_ylim(0, top)
        cut = np.flatnonzero(totals_ms > top)
        for i in cut[:12]:
            ax.annotate(f"{totals_ms[i] / 1000:.2f} s", (frame_index[i], top), xytext=(3, -3),
                        textcoords="offset points", ha="left", va="top", fontsize=8, color="#a04000")
    else:
        ax.set_ylim(bottom=0)
    ax.set_xlabel("frame")
    ax.set_ylabel("time (ms)")
    ax.set_title("time per frame per stage")
    ax.grid(True, alpha=0.3)
    if labels and len(frame_index):
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    return figure_png(fig)


def plot_mean_times(timing: dict[str, np.ndarray], stages: list[str], title: str, rows: np.ndarray | None = None
                    ) -> bytes:
    """Horizontal bars of the mean milliseconds per frame of each of ``stages`` (as figures 4.6 and 4.7).

    ``rows`` (N,) bool selects the frames averaged (default all).
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 0.5 + 0.45 * max(len(stages), 1)))

    def mean_ms(values):
        v = np.asarray(values, dtype=np.float64)
        v = v if rows is None else v[rows]
        return 1000.0 * float(np.mean(v)) if len(v) else 0.0

    means = [mean_ms(timing[s]) for s in stages]
    y = np.arange(len(stages))
    ax.barh(y, means, color="#1f77b4")
    ax.set_yticks(y, stages)
    ax.invert_yaxis()
    for yi, m in zip(y, means):
        ax.text(m, yi, f" {m:.3g} ms", va="center", fontsize=8)
    ax.set_xlabel("mean time per frame (ms)")
    ax.set_xlim(0, max(means + [1e-3]) * 1.25)
    ax.set_title(title)
    return figure_png(fig)


def plot_frame_errors(ev: Evaluation) -> bytes:
    """Mean and maximum keypoint error (mm) of each evaluated frame."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(ev.frame_index, ev.frame_mean_mm, lw=1, label="mean over keypoints")
    ax.plot(ev.frame_index, ev.frame_max_mm, lw=1, label="largest keypoint error")
    ax.set_xlabel("frame")
    ax.set_ylabel("error (mm)")
    ax.set_ylim(bottom=0)
    ax.set_title("keypoint error per frame")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return figure_png(fig)


def plot_joint_errors(frame_index: np.ndarray, errors: np.ndarray) -> bytes:
    """Heatmap of the error (mm) of each keypoint (rows) in each evaluated frame (columns), the mean and median
    per keypoint beside it. ``frame_index`` (T,) increasing, ``errors`` (T, 21) mm (NaN = unknown, grey).

    Each column spans its frame number f, [f - 0.5, f + 0.5], so the frames
    left out (not tracked, or without ground truth) are grey gaps and the
    frame axis stays true.
    """
    plt = pyplot()
    fig, (heat, bars) = plt.subplots(1, 2, figsize=(9, 5.2), sharey=True, gridspec_kw={"width_ratios": [3, 1]})
    errors = np.asarray(errors, dtype=np.float64)
    finite = errors[np.isfinite(errors)]
    vmax = float(np.percentile(finite, 99)) if finite.size else 1.0
    # one column per frame number, [f - 0.5, f + 0.5]; a gap (frames not evaluated) is an empty (NaN) column
    f = np.asarray(frame_index, dtype=np.float64)
    edges, values = [], []
    for k, (frame, column) in enumerate(zip(f, errors)):
        if k and frame - 0.5 > edges[-1]:
            values.append(np.full(len(KEYPOINT_NAMES), np.nan))
            edges.append(frame - 0.5)
        elif not k:
            edges.append(frame - 0.5)
        values.append(column)
        edges.append(frame + 0.5)
    heat.set_facecolor("#e8e8e8")
    image = None
    if values:
        image = heat.pcolormesh(np.asarray(edges), np.arange(len(KEYPOINT_NAMES) + 1) - 0.5,
                                np.ma.masked_invalid(np.asarray(values).T), cmap="magma_r", vmin=0,
                                vmax=max(vmax, 1e-6))
    heat.set_ylim(len(KEYPOINT_NAMES) - 0.5, -0.5)
    heat.set_yticks(np.arange(len(KEYPOINT_NAMES)), [n.replace("_", " ") for n in KEYPOINT_NAMES], fontsize=7)
    heat.set_xlabel("frame")
    heat.set_title("error per keypoint and frame (mm)")
    if image is not None:
        fig.colorbar(image, ax=heat, fraction=0.04, pad=0.02)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a keypoint never known: NaN, no bar
        mean, median = np.nanmean(errors, axis=0), np.nanmedian(errors, axis=0)
    y = np.arange(len(KEYPOINT_NAMES))
    bars.barh(y, np.nan_to_num(mean), color="#1f77b4")
    bars.plot(median, y, "|", color="k", ms=9, mew=1.5)
    bars.set_xlabel("error (mm)")
    bars.set_title("mean (bar), median (|)", fontsize=10)
    bars.grid(True, axis="x", alpha=0.3)
    return figure_png(fig)


def plot_trajectories(frame_index: np.ndarray, keypoints_m: np.ndarray, status: np.ndarray,
                      truth_m: np.ndarray | None = None) -> bytes:
    """x, y and z (camera frame, mm) of the wrist and the fingertips over the frames, the ground truth dashed.

    ``keypoints_m`` (N, 21, 3) estimated, metres; ``status`` (N,): rows not
    tracked are gaps; ``truth_m`` (N, 21, 3) the ground truth of each row's
    frame (NaN where none) or None.
    """
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.6), sharex=True)
    f = np.asarray(frame_index)
    est = np.where(tracked_mask(status)[:, None, None], np.asarray(keypoints_m, dtype=np.float64), np.nan) * 1000.0
    for axis, (ax, name) in enumerate(zip(axes, ("x", "y", "z"))):
        for name_k, colour in zip(TRAJECTORY_KEYPOINTS, TRAJECTORY_COLOURS):
            k = KEYPOINT_NAMES.index(name_k)
            ax.plot(f, est[:, k, axis], color=colour, lw=1.2, label=name_k.replace("_", " ") if axis == 0 else None)
            if truth_m is not None:
                ax.plot(f, 1000.0 * np.asarray(truth_m)[:, k, axis], color=colour, lw=0.9, ls="--", alpha=0.8)
        ax.set_ylabel(f"{name} (mm)")
        ax.grid(True, alpha=0.3)
    axes[0].set_title("keypoint trajectories, camera frame" + (" (dashed: ground truth)" if truth_m is not None
                                                                 else ""))
    axes[-1].set_xlabel("frame")
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    return figure_png(fig)


def build_plots(poses: Poses, evaluation: Evaluation | None, truth: GroundTruth | None = None,
                offsets_px: np.ndarray | None = None) -> list[Plot]:
    """Every figure of the report for a tracking result (and its evaluation and ground truth, if there are;
    ``offsets_px`` (N,): the fitted model against the stored landmarks, :func:`landmark_offsets_px`)."""
    plots = []
    if evaluation is not None and evaluation.evaluated:
        plots.append(Plot("error", "Keypoint error per frame", plot_frame_errors(evaluation),
                          "Frames with status tracked or re-initialised and known ground truth."))
        if truth is not None:
            rows, errors = joint_errors(poses, truth)
            if len(rows):
                plots.append(Plot("joints", "Error per keypoint", plot_joint_errors(poses.frame_index[rows], errors),
                                  "Left: the error of each keypoint in each evaluated frame; right: its mean (bar) "
                                  "and median (tick) over those frames."))
        fig = plot_success_curve({"tracked": evaluation})
        plots.append(Plot("success", "Success curve", figure_png(fig),
                          "Fraction of frames whose largest keypoint error is within each threshold."))
    plots.append(Plot("score", "Score and status per frame", plot_score_status(poses.frame_index, poses.score,
                                                                              poses.status),
                      "Objective F of the chosen hypothesis (lower is better); the strip shows each frame's status."))
    if offsets_px is not None and np.isfinite(offsets_px).any():
        plots.append(Plot("landmarks", "Fitted model against the landmark network",
                          plot_landmark_offsets(poses.frame_index, offsets_px, poses.landmarks_presence),
                          "Median distance between the fitted keypoints' projection and the landmarks the "
                          "network found (poses.h5), and its presence score: a second opinion without ground "
                          "truth. A jump: they disagree (either may be wrong)."))
    if poses.skin_updates is not None and (poses.skin_updates > 0).any():
        prior = poses.json_attr("skin_model")
        prior_mean = prior.get("mean") if isinstance(prior, dict) else None
        plots.append(Plot("skin", "Adapted skin colour",
                          plot_skin_colour(poses.frame_index, poses.skin_updates, poses.skin_uv_mean,
                                           poses.skin_uv_second_moment, prior_mean),
                          "The hand's mean U and V after each frame (poses.h5 skin/*; band: one standard "
                          "deviation), the prior's dashed, and the frames adapted to. A drift: the light or the "
                          "white balance changed; no line yet: no hand found."))
    if len(poses):
        plots.append(Plot("trajectories", "Keypoint trajectories",
                          plot_trajectories(poses.frame_index, poses.keypoints, poses.status,
                                            None if truth is None else truth_by_row(poses, truth)),
                          "Wrist and fingertips in the camera frame (x right, y down, z forward from the camera); "
                          "gaps are frames without a tracked pose."))
    if poses.timing:
        init, steady = initialisation_rows(poses.status), steady_rows(poses.status)
        plots.append(Plot("timing", "Time per frame per stage",
                          plot_stage_times(poses.frame_index, poses.timing, poses.status),
                          f"Milliseconds each stage took per frame, stacked; 'other' is total minus the named "
                          f"stages. Shaded: the {int(init.sum())} initialisation frame(s) (searched from scratch "
                          "with the wider initial swarm); the axis is scaled to the steady state and a frame "
                          "beyond it is labelled with its time."))
        rows = steady if steady.any() else None
        scope = (f"over the {int(steady.sum())} steady-state (tracked) frames, initialisation excluded"
                 if steady.any() else "over every frame (none was tracked from the previous frame)")
        modules = [s for s in stage_order(poses.timing) if s not in PHASE_STAGES]
        phases = [s for s in PHASE_STAGES if s in poses.timing]
        if modules:
            plots.append(Plot("modules", "Average time per frame per module",
                              plot_mean_times(poses.timing, modules, "average time per module, except optimisation",
                                              rows), f"As figure 4.6 of the thesis, {scope}."))
        if phases:
            plots.append(Plot("phases", "Average time per frame per optimisation phase",
                              plot_mean_times(poses.timing, phases, "average time per phase of optimisation", rows),
                              f"As figure 4.7 of the thesis, {scope}."))
    return plots


# ---------------------------------------------------------------------------
# Pictures of frames (the overlay's composer)
# ---------------------------------------------------------------------------

def png_bytes(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB as PNG bytes."""
    ok, data = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("cannot encode PNG")
    return data.tobytes()


def row_caption(poses: Poses, r: int, errors_mm: np.ndarray | None = None) -> list[str]:
    """Caption lines of row ``r``: frame and status, score, and with ``errors_mm`` (21,) its keypoint errors."""
    status = int(poses.status[r])
    lines = [f"frame {int(poses.frame_index[r])} · {STATUS_NAMES.get(status, f'status {status}')}"]
    if np.isfinite(poses.score[r]) and status in (STATUS_TRACKED, STATUS_REINITIALISED):
        lines.append(f"F = {float(poses.score[r]):.4f}")
    if errors_mm is not None and np.isfinite(errors_mm).any():
        k = int(np.nanargmax(errors_mm))
        lines.append(f"error {np.nanmean(errors_mm):.1f} mm mean, {errors_mm[k]:.1f} mm max "
                     f"({KEYPOINT_NAMES[k].replace('_', ' ')})")
    return lines


def frame_pictures(poses: Poses, session, cfg: Config, skin_model, truth: GroundTruth | None = None,
                   filmstrip: int = FILMSTRIP_FRAMES, worst: int = WORST_FRAMES,
                   size: tuple[int, int] = PICTURE_SIZE) -> FramePictures:
    """The filmstrip and the worst frames of a run over its ``session`` (a :class:`~handtrack_cli.io.Session`).

    Each picture is :meth:`OverlayComposer.picture`: the model in the row's
    pose and the estimated skeleton over the frame's image, cropped to the
    box around the keypoints (estimate and ground truth), ``size`` pixels;
    the worst frames' ground-truth picture shows the ground-truth skeleton
    over the same box. Rows whose frame is not in the session are left out.
    """
    from ..camera import Roi
    from ..model import HandModel
    from .overlay import OverlayComposer

    n = len(session)
    inside = (poses.frame_index >= 0) & (poses.frame_index < n)
    truth_kp = truth_by_row(poses, truth) if truth is not None else None
    per_row_errors = {}
    worst_list = np.zeros(0, dtype=np.int64)
    if truth is not None:
        rows, errors = joint_errors(poses, truth)
        per_row_errors = dict(zip(rows.tolist(), errors))
        keep = inside[rows] if len(rows) else np.zeros(0, bool)
        worst_list = worst_rows(rows[keep], errors[keep], worst)
    strip = np.flatnonzero(inside)[filmstrip_rows(int(inside.sum()), filmstrip)]
    model = HandModel.from_config(cfg.hand)
    composer = OverlayComposer(model, cfg, session.intrinsics, session.size, skin_model)
    out = FramePictures()
    tracked = tracked_mask(poses.status)

    def box_of(r: int) -> Roi:
        points = [poses.keypoints[r]] if tracked[r] else []
        if truth_kp is not None:
            points.append(truth_kp[r])
        uv = session.intrinsics.project(np.concatenate(points)) if points else np.zeros((0, 2))
        return Roi.around(uv, PICTURE_PADDING, session.size, aspect=size[0] / size[1])

    def estimate(frame, r: int, box: Roi) -> np.ndarray:
        shown = poses.poses[r] if tracked[r] else None, poses.keypoints[r] if tracked[r] else None
        return composer.picture(frame, *shown, roi=box, size=size)

    try:
        for r in strip.tolist():
            frame = next(session.frames([int(poses.frame_index[r])]))
            out.filmstrip.append(Picture(png_bytes(estimate(frame, r, box_of(r))),
                                         row_caption(poses, r, per_row_errors.get(r)),
                                         f"frame {int(poses.frame_index[r])}: the model over the image"))
        for r in worst_list.tolist():
            f, box = int(poses.frame_index[r]), box_of(r)
            frame = next(session.frames([f]))
            actual = composer.picture(frame, None, truth_kp[r], roi=box, size=size)
            out.worst.append((Picture(png_bytes(estimate(frame, r, box)),
                                      ["estimate", *row_caption(poses, r, per_row_errors.get(r))],
                                      f"frame {f}: estimate"),
                              Picture(png_bytes(actual), ["ground truth", f"frame {f}"], f"frame {f}: ground truth")))
    finally:
        composer.close()
    return out


# ---------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------

def _fmt(value, unit: str = "", digits: int = 1) -> str:
    if value is None:
        return "n/a"
    return f"{value:.{digits}f}{unit}"


def hand_model_summary(poses: Poses) -> str:
    """One line about the run's hand model (name, handedness, scale), from its ``hand_model`` attribute."""
    model = poses.json_attr("hand_model")
    if not isinstance(model, dict):
        text = str(poses.attrs.get("hand_model", "") or "not recorded")
        return text if len(text) <= 120 else text[:117] + "..."
    parts = [str(model.get("name") or model.get("source") or "hand model"), str(model.get("handedness", "?")),
             f"scale {model.get('hand_scale', 1.0):g}"]
    scales = model.get("finger_scales") or {}
    changed = {k: v for k, v in scales.items() if v != 1.0}
    if changed:
        parts.append("finger scales " + ", ".join(f"{k} {v:g}" for k, v in changed.items()))
    return "; ".join(parts)


def speed_rows(poses: Poses) -> list[tuple[str, str]]:
    """Summary rows about speed: the steady state's frames per second and the initialisation's time."""
    per_frame = seconds_per_frame(poses.timing)
    if per_frame is None or not len(poses):
        return [("speed", "no timings recorded")]
    init, steady = initialisation_rows(poses.status), steady_rows(poses.status)
    rows = []
    if steady.any():
        ms = 1000.0 * float(np.mean(per_frame[steady]))
        rows.append(("steady state", f"{1000.0 / ms:.2f} frames/s ({ms:.0f} ms per tracked frame, "
                                     f"{int(steady.sum())} frames)"))
    if init.any():
        rows.append(("initialisation", f"{float(np.mean(per_frame[init])):.2f} s per frame "
                                       f"({int(init.sum())} frame{'s' if init.sum() != 1 else ''})"))
    fps = frames_per_second(poses.timing)
    rows.append(("whole run", f"{_fmt(fps, ' frames/s', 2)} ({float(np.nansum(per_frame)):.1f} s for "
                              f"{len(poses)} frames)"))
    return rows


def summary_rows(poses: Poses, evaluation: Evaluation | None, truth_path: str | None,
                 session_path: str | None = None, offsets_px: np.ndarray | None = None) -> list[tuple[str, str]]:
    """(label, value) rows of the summary table, each value one short line; ``session_path`` is the session the
    report read (when it is not the one the run recorded, both are shown); ``offsets_px`` (N,) the fitted
    model against the stored landmarks (:func:`landmark_offsets_px`)."""
    counts = status_counts(poses.status)
    rows = [
        ("frames", f"{len(poses)}" + (f" ({int(poses.frame_index[0])}-{int(poses.frame_index[-1])})" if len(poses)
                                      else "")),
        ("status", ", ".join(f"{n} {name}" for name, n in counts.items()) or "none"),
        *speed_rows(poses),
        ("mean score", _fmt(float(np.nanmean(poses.score)) if np.isfinite(poses.score).any() else None, digits=4)),
    ]
    if evaluation is None:
        rows.append(("ground truth", "none"))
    else:
        rows += [
            ("ground truth", f"{truth_path} ({evaluation.truth_rows} frames, {evaluation.evaluated} evaluated, "
                             f"{evaluation.not_tracked} not tracked)"),
            ("mean error", _fmt(evaluation.mean_mm, " mm")),
            ("median error", _fmt(evaluation.median_mm, " mm")),
            ("fingertip mean error", _fmt(evaluation.fingertip_mean_mm, " mm")),
            ("success curve area", _fmt(evaluation.success_area, digits=3) + " (thresholds 0-80 mm)"),
            ("jitter", _fmt(evaluation.jitter_mm, " mm", 2)
             + f" (on still ground truth, {evaluation.still_pairs} frame pairs)"),
        ]
    if offsets_px is not None and np.isfinite(offsets_px).any():
        rows.append(("fit against landmarks", f"median {np.nanmedian(offsets_px):.1f} px over "
                                               f"{int(np.isfinite(offsets_px).sum())} frames, 90th percentile "
                                               f"{np.nanpercentile(offsets_px, 90):.1f} px (the landmark network's "
                                               "answer; no ground truth needed)"))
    recorded = str(poses.attrs.get("session", "") or "")
    if session_path is not None and session_path != recorded:
        rows.append(("session", session_path + (f" (the run recorded {recorded})" if recorded else "")))
    elif recorded:
        rows.append(("session", recorded))
    rows.append(("hand model", hand_model_summary(poses)))
    for key in ("software_version", "created"):
        if key in poses.attrs:
            rows.append((key.replace("_", " "), str(poses.attrs[key])))
    return rows


def config_rows(poses: Poses) -> list[tuple[str, str]]:
    """``section.key`` -> value rows of the file's ``config`` attribute (JSON); one raw row if it does not parse."""
    text = poses.attrs.get("config", "")
    try:
        tree = json.loads(text) if text else {}
    except ValueError:
        return [("config", str(text))]
    if not isinstance(tree, dict):
        return [("config", str(text))]
    rows = []
    for section, values in tree.items():
        if isinstance(values, dict):
            rows += [(f"{section}.{k}", json.dumps(v)) for k, v in values.items()]
        else:
            rows.append((str(section), json.dumps(values)))
    return rows


def recorded_config(poses: Poses) -> Config | None:
    """The run's configuration (its ``config`` attribute); None when it is not one this version reads."""
    tree = poses.json_attr("config")
    if not isinstance(tree, dict):
        return None
    try:
        return from_dict(tree, "config attribute")
    except ConfigError:
        return None


def _flatten(tree, prefix: str = "") -> list[tuple[str, str]]:
    """Rows ``a.b.c`` -> value of a nested dict; lists of numbers on one short line."""
    rows = []
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            rows += _flatten(value, name + ".")
        elif isinstance(value, list) and all(isinstance(v, (int, float)) for v in value):
            rows.append((name, "[" + ", ".join(f"{v:g}" for v in value) + "]"))
        else:
            rows.append((name, value if isinstance(value, str) else json.dumps(value)))
    return rows


def hand_model_rows(poses: Poses) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """(description rows, pose-limit rows) of the ``hand_model`` attribute; both empty when it is not JSON."""
    model = poses.json_attr("hand_model")
    if not isinstance(model, dict):
        return [], []
    rows = [(k, str(model[k])) for k in ("name", "source", "handedness") if k in model]
    rows.append(("hand scale", f"{model.get('hand_scale', 1.0):g}"))
    if model.get("finger_scales"):
        rows.append(("finger length scales", ", ".join(f"{k} {v:g}" for k, v in model["finger_scales"].items())))
    if "dip_per_pip" in model:
        rows.append(("DIP / PIP flexion", f"{model['dip_per_pip']:.3f} (eq. 3.15)"))
    primitives = model.get("primitives") or []
    if primitives:
        kinds = [p.get("kind", "?") for p in primitives]
        rows.append(("primitives", f"{len(primitives)}: " + ", ".join(f"{kinds.count(k)} {k}s"
                                                                      for k in sorted(set(kinds)))))
    dims = model.get("dimensions") or {}
    rows += _flatten({k: v for k, v in dims.items() if k != "name"})
    limits = []
    lower, upper = model.get("lower") or [], model.get("upper") or []
    for name, lo, hi in list(zip(POSE_NAMES, lower, upper))[7:]:  # the 16 joint angles (quaternion, position free)
        if lo is None and hi is None:
            continue
        lo_deg = "-inf" if lo is None else f"{np.degrees(lo):.0f}"
        hi_deg = "inf" if hi is None else f"{np.degrees(hi):.0f}"
        limits.append((name, f"{lo_deg} .. {hi_deg} deg"))
    return rows, limits


def _dataset_label(dataset) -> str:
    """A skin data set entry of formats.md 4 in a few words: ``name (N images)``."""
    if not isinstance(dataset, dict):
        return str(dataset)
    extra = [f"{dataset[k]} {k}" for k in ("images", "pixels") if dataset.get(k)]
    return str(dataset.get("name", "?")) + (f" ({', '.join(extra)})" if extra else "")


def skin_model_rows(poses: Poses) -> list[tuple[str, str]]:
    """Rows of the ``skin_model`` attribute (formats.md 4); empty when it is not JSON."""
    skin = poses.json_attr("skin_model")
    if not isinstance(skin, dict) or not skin:
        return []
    rows = []
    if "source" in skin:
        rows.append(("source", str(skin["source"])))
    if "color_space" in skin:
        rows.append(("colour space", f"{skin['color_space']} (BT.601)"))
    if "mean" in skin:
        rows.append(("mean (U, V)", ", ".join(f"{v:.3f}" for v in skin["mean"])))
    if "covariance" in skin:
        rows.append(("covariance", " ; ".join(", ".join(f"{v:.3f}" for v in row) for row in skin["covariance"])))
    for key in ("samples", "strong_probability", "weak_probability"):
        if key in skin:
            rows.append((key.replace("_", " "), str(skin[key])))
    if skin.get("datasets"):
        rows.append(("fitted on", ", ".join(_dataset_label(d) for d in skin["datasets"])))
    rows += [(f"evaluation {k}", v) for k, v in _flatten(skin.get("evaluation") or {})]
    return rows


def joint_rows(evaluation: Evaluation | None) -> list[tuple[str, str]]:
    """(keypoint, "mean / median mm") rows of an evaluation; none without one."""
    if evaluation is None or not evaluation.evaluated:
        return []
    return [(name, f"{_fmt(mean)} / {_fmt(evaluation.per_joint_median_mm[name])} mm")
            for name, mean in evaluation.per_joint_mean_mm.items()]


# ---------------------------------------------------------------------------
# The page
# ---------------------------------------------------------------------------

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1000px; padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; } h2 { font-size: 1.2em; margin-top: 1.8em; }
h3 { font-size: 1em; margin: 1.2em 0 0.3em; }
p.path { margin-top: 0; color: #555; overflow-wrap: anywhere; }
p.note { color: #555; font-style: italic; }
table { border-collapse: collapse; margin: 0.5em 0; }
th, td { text-align: left; vertical-align: top; padding: 2px 14px 2px 0; border-bottom: 1px solid #eee;
         font-size: 0.9em; }
th { font-weight: 600; white-space: nowrap; } td { overflow-wrap: anywhere; }
table.limits td, table.model td { font-family: monospace; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.85em; color: #555; }
.strip { display: grid; grid-template-columns: repeat(4, minmax(0, 1fr)); gap: 10px; }
.strip figure, .pair figure { margin: 0; }
.strip img, .pair img { width: 100%; display: block; border-radius: 2px; }
.strip figcaption, .pair figcaption { font-size: 0.8em; line-height: 1.3; margin-top: 3px; }
.pairs { display: grid; grid-template-columns: repeat(2, minmax(0, 1fr)); gap: 14px 22px; }
.pair { display: grid; grid-template-columns: 1fr 1fr; gap: 6px; }
details { margin: 0.6em 0; } summary { cursor: pointer; font-weight: 600; }
pre { background: #f6f6f6; padding: 0.6em; font-size: 0.8em; white-space: pre-wrap; overflow-wrap: anywhere; }
"""


def _table(rows: list[tuple[str, str]], css: str) -> str:
    body = "\n".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    return f'<table class="{css}">\n{body}\n</table>'


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def _picture(p: Picture, css_id: str = "") -> str:
    caption = "<br>".join(html.escape(line) for line in p.caption)
    ident = f' id="{css_id}"' if css_id else ""
    return f"<figure{ident}>{_img(p.png, p.alt)}<figcaption>{caption}</figcaption></figure>"


def _note(text: str) -> str:
    return f'<p class="note">{html.escape(text)}</p>'


def _plot(p: Plot, heading: str = "h3") -> str:
    return (f'<{heading}>{html.escape(p.title)}</{heading}>\n<figure id="plot-{p.key}">{_img(p.png, p.title)}'
            f"<figcaption>{html.escape(p.caption)}</figcaption></figure>")


def _details(title: str, body: str, key: str) -> str:
    return f'<details id="{key}"><summary>{html.escape(title)}</summary>\n{body}\n</details>'


def render_html(title: str, plots: list[Plot], summary: list[tuple[str, str]], config: list[tuple[str, str]],
                joints: list[tuple[str, str]] = (), pictures: FramePictures | None = None,
                config_text: str | None = None, hand: tuple[list, list] = ([], []),
                skin: list[tuple[str, str]] = (), subtitle: str = "", has_truth: bool = False) -> str:
    """The report page (see the module doc): summary, pictures, plots, and the folded tables."""
    by_key = {p.key: p for p in plots}
    parts = [f"<h1>{html.escape(title)}</h1>"]
    if subtitle:
        parts.append(f'<p class="path">{html.escape(subtitle)}</p>')
    parts += ["<h2>Summary</h2>", _table(summary, "summary")]

    parts.append('<h2>Filmstrip</h2>\n<section id="filmstrip">')
    if pictures is not None and pictures.filmstrip:
        parts.append('<div class="strip">' + "\n".join(_picture(p) for p in pictures.filmstrip) + "</div>")
        parts.append("<p><small>Evenly spaced frames: the model in the tracked pose over the image, the estimated "
                     "keypoint skeleton, cropped around the hand.</small></p>")
    else:
        parts.append(_note(pictures.note if pictures is not None and pictures.note else "No frames to show."))
    parts.append("</section>")

    parts.append('<h2>Worst frames</h2>\n<section id="worst">')
    if not has_truth:
        parts.append(_note("No ground truth for this run: the worst frames need one (a session with a "
                           "ground_truth.h5, given with --session)."))
    elif pictures is not None and pictures.worst:
        pairs = "\n".join(f'<div class="pair">{_picture(a)}{_picture(b)}</div>' for a, b in pictures.worst)
        parts.append(f'<div class="pairs">{pairs}</div>')
        parts.append("<p><small>The frames with the largest mean keypoint error, worst first: the estimate (model "
                     "and skeleton) beside the ground-truth skeleton, over the same crop.</small></p>")
    else:
        parts.append(_note(pictures.note if pictures is not None and pictures.note
                           else "No evaluated frame (none tracked with known ground truth)."))
    parts.append("</section>")

    parts.append('<h2>Accuracy</h2>\n<section id="accuracy">')
    if not has_truth:
        parts.append(_note("No ground truth for this run: keypoint errors and the success curve need one."))
    elif not any(k in by_key for k in ACCURACY_PLOTS):
        parts.append(_note("No evaluated frame (none tracked with known ground truth)."))
    parts += [_plot(by_key[k]) for k in ACCURACY_PLOTS if k in by_key]
    parts.append("</section>")
    for heading, keys in (("Score and status", ("score",)), ("Against the landmarks", ("landmarks",)),
                          ("Adapted skin colour", ("skin",)), ("Keypoint trajectories", ("trajectories",)),
                          ("Time", ("timing", "modules", "phases"))):
        shown = [by_key[k] for k in keys if k in by_key]
        if len(shown) == 1:
            parts.append(_plot(shown[0], "h2"))
        elif shown:
            parts += [f"<h2>{heading}</h2>", *map(_plot, shown)]

    parts.append("<h2>Configuration and models</h2>")
    parts.append(_details("Configuration (TOML, as handtrack config prints it)",
                          f"<pre>{html.escape(config_text)}</pre>" if config_text else
                          (_table(config, "config") if config else _note("No configuration recorded.")), "config"))
    hand_rows, limits = hand
    hand_body = (_table(hand_rows, "model") + ("<p>Joint angle limits:</p>" + _table(limits, "limits") if limits
                                               else "")
                 if hand_rows else _note("No hand model description recorded."))
    parts.append(_details("Hand model", hand_body, "hand-model"))
    parts.append(_details("Skin model", _table(list(skin), "model") if skin else
                          _note("No skin model recorded."), "skin-model"))
    if joints:
        parts.append(_details("Error per keypoint (mean / median)", _table(list(joints), "joints"), "joint-table"))
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
        *[p for p in parts if p], "</body>", "</html>", "",
    ])


def build_report(poses: Poses, title: str, evaluation: Evaluation | None = None, truth_path: str | None = None,
                 truth: GroundTruth | None = None, pictures: FramePictures | None = None, subtitle: str = "",
                 session_path: str | None = None, intrinsics=None) -> str:
    """The whole HTML page for a tracking result and, if given, its evaluation against ground truth
    (``truth``: the ground truth itself, for the per-keypoint plots), its :func:`frame_pictures` and the
    session's camera ``intrinsics`` (the fitted model against the stored landmarks)."""
    cfg = recorded_config(poses)
    offsets = None if intrinsics is None else landmark_offsets_px(poses, intrinsics,
                                                                  (cfg or Config()).landmarks.min_presence)
    return render_html(title, build_plots(poses, evaluation, truth, offsets),
                       summary_rows(poses, evaluation, truth_path, session_path, offsets), config_rows(poses),
                       joint_rows(evaluation), pictures, None if cfg is None else to_toml(cfg), hand_model_rows(poses),
                       skin_model_rows(poses), subtitle, has_truth=evaluation is not None)
