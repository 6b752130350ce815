"""A self-contained HTML report of a tracking run (``handtrack report``).

One page, no external resource: every plot is a matplotlib PNG embedded as
base64. It shows the objective score and status per frame, the time per frame
per stage and the average time per module and per optimisation phase (the
thesis's figures 4.6 and 4.7), the keypoint error per frame and the success
curve when ground truth exists, and a summary table (frames, fps, errors, the
configuration the run used).
"""

from __future__ import annotations

import base64
import html
import io
import json
from dataclasses import dataclass

import numpy as np

from ..io.poses import STATUS_NAMES, Poses
from .evaluate import (
    Evaluation,
    frames_per_second,
    plot_success_curve,
    pyplot,
    status_counts,
)

#: Stages outside the optimisation (figure 4.6 of the thesis), in pipeline order.
MODULE_STAGES = ("load", "preprocess", "skin", "isolate")
#: Phases of the optimisation (figure 4.7): forward kinematics, rendering, the objective, the swarm update.
PHASE_STAGES = ("kinematics", "render", "objective", "optimise")
STATUS_COLOURS = {0: "#2ca02c", 1: "#7f7f7f", 2: "#ff7f0e", 3: "#d62728"}


@dataclass
class Plot:
    """One embedded figure: ``key`` names it in the page (``id="plot-<key>"``), ``png`` its bytes."""

    key: str
    title: str
    png: bytes
    caption: str = ""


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


def plot_stage_times(frame_index: np.ndarray, timing: dict[str, np.ndarray]) -> bytes:
    """Milliseconds per frame in each stage, stacked, with ``total`` as a line. ``timing``: stage -> (N,) seconds."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.8))
    stages = stage_order(timing)
    layers = [1000.0 * np.asarray(timing[s], dtype=np.float64) for s in stages]
    labels = list(stages)
    rest = unattributed_seconds(timing)
    if rest is not None and rest.any():
        layers.append(1000.0 * rest)
        labels.append("other")
    if layers and len(frame_index):
        ax.stackplot(frame_index, *layers, labels=labels, alpha=0.85)
    if "total" in timing and len(frame_index):
        ax.plot(frame_index, 1000.0 * np.asarray(timing["total"]), color="k", lw=0.8, label="total")
    ax.set_xlabel("frame")
    ax.set_ylabel("time (ms)")
    ax.set_title("time per frame per stage")
    ax.grid(True, alpha=0.3)
    if labels and len(frame_index):
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    return figure_png(fig)


def plot_mean_times(timing: dict[str, np.ndarray], stages: list[str], title: str) -> bytes:
    """Horizontal bars of the mean milliseconds per frame of each of ``stages`` (as figures 4.6 and 4.7)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 0.5 + 0.45 * max(len(stages), 1)))
    means = [1000.0 * float(np.mean(timing[s])) if len(timing[s]) else 0.0 for s in stages]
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


def build_plots(poses: Poses, evaluation: Evaluation | None) -> list[Plot]:
    """Every figure of the report for a tracking result (and its evaluation, if ground truth exists)."""
    plots = [Plot("score", "Score and status per frame", plot_score_status(poses.frame_index, poses.score,
                                                                          poses.status),
                  "Objective F of the chosen hypothesis (lower is better); the strip shows each frame's status.")]
    if poses.timing:
        plots.append(Plot("timing", "Time per frame per stage", plot_stage_times(poses.frame_index, poses.timing),
                          "Seconds each stage took per frame, stacked; 'other' is total minus the named stages."))
        modules = [s for s in stage_order(poses.timing) if s not in PHASE_STAGES]
        phases = [s for s in PHASE_STAGES if s in poses.timing]
        if modules:
            plots.append(Plot("modules", "Average time per frame per module",
                              plot_mean_times(poses.timing, modules, "average time per module, except optimisation"),
                              "As figure 4.6 of the thesis."))
        if phases:
            plots.append(Plot("phases", "Average time per frame per optimisation phase",
                              plot_mean_times(poses.timing, phases, "average time per phase of optimisation"),
                              "As figure 4.7 of the thesis."))
    if evaluation is not None and evaluation.evaluated:
        plots.append(Plot("error", "Keypoint error per frame", plot_frame_errors(evaluation),
                          "Frames with status tracked or re-initialised and known ground truth."))
        fig = plot_success_curve({"tracked": evaluation})
        plots.append(Plot("success", "Success curve", figure_png(fig),
                          "Fraction of frames whose largest keypoint error is within each threshold."))
    return plots


def _fmt(value, unit: str = "", digits: int = 1) -> str:
    if value is None:
        return "n/a"
    return f"{value:.{digits}f}{unit}"


def summary_rows(poses: Poses, evaluation: Evaluation | None, truth_path: str | None) -> list[tuple[str, str]]:
    """(label, value) rows of the summary table."""
    fps = frames_per_second(poses.timing)
    counts = status_counts(poses.status)
    rows = [
        ("frames", f"{len(poses)}" + (f" ({int(poses.frame_index[0])}-{int(poses.frame_index[-1])})" if len(poses)
                                      else "")),
        ("status", ", ".join(f"{n} {name}" for name, n in counts.items()) or "none"),
        ("frames per second", _fmt(fps, digits=3)),
        ("time per frame", _fmt(None if not fps else 1000.0 / fps, " ms")),
        ("mean score", _fmt(float(np.mean(poses.score)) if len(poses) else None, digits=4)),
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
            ("success curve area (0-80 mm)", _fmt(evaluation.success_area, digits=3)),
            ("jitter on still ground truth", _fmt(evaluation.jitter_mm, " mm", 2)
             + f" ({evaluation.still_pairs} frame pairs)"),
        ]
    for key in ("session", "hand_model", "software_version", "created"):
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


def _table(rows: list[tuple[str, str]], css: str) -> str:
    body = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f'<table class="{css}">\n{body}\n</table>'


_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1000px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0; }
th, td { text-align: left; padding: 2px 12px 2px 0; border-bottom: 1px solid #eee; font-size: 0.9em; }
th { font-weight: 600; } table.config td { font-family: monospace; }
figure { margin: 1em 0; } figure img { max-width: 100%; } figcaption { font-size: 0.85em; color: #555; }
"""


def joint_rows(evaluation: Evaluation | None) -> list[tuple[str, str]]:
    """(keypoint, "mean / median mm") rows of an evaluation; none without one."""
    if evaluation is None or not evaluation.evaluated:
        return []
    return [(name, f"{_fmt(mean)} / {_fmt(evaluation.per_joint_median_mm[name])} mm")
            for name, mean in evaluation.per_joint_mean_mm.items()]


def render_html(title: str, plots: list[Plot], summary: list[tuple[str, str]],
                config: list[tuple[str, str]], joints: list[tuple[str, str]] = ()) -> str:
    """The report page: summary table, every plot as an embedded PNG, per-joint errors, the configuration."""
    figures = []
    for p in plots:
        data = base64.b64encode(p.png).decode("ascii")
        figures.append(f'<h2>{html.escape(p.title)}</h2>\n<figure id="plot-{p.key}">'
                       f'<img alt="{html.escape(p.title)}" src="data:image/png;base64,{data}">'
                       f"<figcaption>{html.escape(p.caption)}</figcaption></figure>")
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
        f"<h1>{html.escape(title)}</h1>", "<h2>Summary</h2>", _table(summary, "summary"),
        *figures, *(["<h2>Error per keypoint (mean / median)</h2>", _table(list(joints), "joints")] if joints else []),
        "<h2>Configuration</h2>",
        _table(config, "config") if config else "<p>no configuration recorded</p>",
        "</body>", "</html>", "",
    ])


def build_report(poses: Poses, title: str, evaluation: Evaluation | None = None,
                 truth_path: str | None = None) -> str:
    """The whole HTML page for a tracking result and, if given, its evaluation against ground truth."""
    return render_html(title, build_plots(poses, evaluation), summary_rows(poses, evaluation, truth_path),
                       config_rows(poses), joint_rows(evaluation))
