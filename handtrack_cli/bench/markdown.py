"""bench.markdown."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from ..config import BUDGETS


def _fmt(v, nd=1) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def _budget_label(name: str) -> str:
    p, g = BUDGETS[name]
    return f"{p}x{g}"


def tracking_markdown(result: dict) -> str:
    m = result["machine"]
    lines = [f"Sequence `{result['sequence']}` ({result['frames']} frames, 640x480, Kinect noise). Machine: "
             f"{m.get('cpu')}, {m.get('cores')} cores; OpenGL backend {result['backend']}. Steady state: the "
             "first (initialisation) frame excluded; ms per frame per stage. *Backward*: the start-up's "
             "backward pass (`tracking.backward_frames`) spread over the frames; *forward*: frames/s without it; "
             "*after start-up*: the forward pass over the frames after the start-up (the first frame and those "
             "the hand's side and size were learned on, frames 0 to N - 1), the speed a long recording approaches. "
             "*Look-ahead* (`tracking.lookahead`): the next frame is read and its hand isolated in a second "
             "thread during this frame's search, so the segment stages overlap the others and the stages add up "
             "to more than the total.",
             "",
             "| budget | workers | look-ahead | frames/s | forward frames/s | after start-up frames/s (N) | "
             "mean error (mm) | total | backward | render | objective | kinematics | optimise | "
             "segment (pre+skin+isolate) | landmarks |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["runs"]:
        s = r["stage_ms"]
        seg = s.get("preprocess", 0) + s.get("skin", 0) + s.get("isolate", 0)
        forward = s.get("total", 0) - s.get("backward", 0)
        lines.append(f"| {_budget_label(r['budget'])} | {r['workers']} | {'on' if r.get('lookahead') else 'off'} | "
                     f"{r['fps']:.2f} | "
                     f"{1000.0 / forward if forward > 0 else 0.0:.2f} | {_fmt(r.get('after_startup_fps'), 2)} "
                     f"({r.get('startup_frames', 1)}) | {_fmt(r['mean_mm'])} | "
                     f"{s.get('total', 0):.1f} | {s.get('backward', 0):.1f} | {s.get('render', 0):.1f} | "
                     f"{s.get('objective', 0):.1f} | {s.get('kinematics', 0):.1f} | {s.get('optimise', 0):.1f} | "
                     f"{seg:.1f} | {s.get('landmarks', 0):.1f} |")
    return "\n".join(lines)


def accuracy_markdown(result: dict, plot: str | None = None) -> str:
    runs = result["runs"]
    budgets = list(dict.fromkeys(r["budget"] for r in runs))
    seqs = list(dict.fromkeys((r["motion"], r["seed"], r["hand_scale"]) for r in runs))
    by = {(r["motion"], r["seed"], r["hand_scale"], r["budget"]): r for r in runs}
    head = " | ".join(f"{_budget_label(b)} mean / tips / <=20 mm" for b in budgets)
    lines = [f"{len(seqs)} synthetic sequences of {result['frames']} frames (640x480, Kinect noise; "
             "`handtrack synth`), each tracked with the hand model scaled like the synthetic hand as the start "
             "of the tracker's own scale estimate (`--hand-scale auto`, the default). Mean "
             "21-keypoint error and fingertip error in mm, and the fraction of frames whose worst keypoint "
             "is within 20 mm.", "", f"| motion | seed | hand scale | {head} |",
             "|---|---|---|" + "---|" * len(budgets)]
    for m, s, h in seqs:
        cells = []
        for b in budgets:
            r = by[(m, s, h, b)]
            cells.append(f"{_fmt(r['mean_mm'])} / {_fmt(r['fingertip_mean_mm'])} / "
                         f"{_fmt(100 * r['success_20mm'] if r['success_20mm'] is not None else None, 0)}%")
        lines.append(f"| {m} | {s} | {h:g} | " + " | ".join(cells) + " |")
    means = []
    for b in budgets:
        rs = [by[(m, s, h, b)] for m, s, h in seqs]
        err = np.mean([r["mean_mm"] for r in rs if r["mean_mm"] is not None])
        fps = np.mean([r["fps"] for r in rs])
        means.append(f"{_fmt(err)} mm at {fps:.2f} frames/s")
    lines.append("| **all** | | | " + " | ".join(f"**{x}**" for x in means) + " |")
    if plot:
        lines += ["", f"![error versus budget]({plot})"]
    return "\n".join(lines)


def plot_accuracy(result: dict, path: Path) -> None:
    """Error versus budget (one line per motion, the mean in black) and frames/s (the reference's figure)."""
    from ..analysis.evaluate import pyplot

    plt = pyplot()
    runs = result["runs"]
    budgets = list(dict.fromkeys(r["budget"] for r in runs))
    x = [np.prod(BUDGETS[b]) for b in budgets]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for m in dict.fromkeys(r["motion"] for r in runs):
        y = [np.mean([r["mean_mm"] for r in runs if r["motion"] == m and r["budget"] == b]) for b in budgets]
        ax.plot(x, y, marker="o", lw=1, alpha=0.7, label=m)
    mean = [np.mean([r["mean_mm"] for r in runs if r["budget"] == b and r["mean_mm"] is not None]) for b in budgets]
    ax.plot(x, mean, marker="s", color="black", lw=2.5, label="all")
    ax.set_xscale("log")
    ax.set_xticks(x, [f"{_budget_label(b)}\n({n} hyps)" for b, n in zip(budgets, x)])
    ax.minorticks_off()
    ax.set_ylabel("mean 21-keypoint error (mm)")
    ax.set_xlabel("budget: particles x generations")
    ax.grid(alpha=0.3)
    fps = [np.mean([r["fps"] for r in runs if r["budget"] == b]) for b in budgets]
    ax2 = ax.twinx()
    ax2.plot(x, fps, ls="--", color="grey", marker="^")
    ax2.set_ylabel("frames/s (dashed)")
    ax.legend(fontsize=8, ncol=2, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def update_markdown(path: Path, name: str, title: str, body: str) -> None:
    """Replace (or append) the section between ``<!-- bench:NAME -->`` markers of ``path``."""
    path = Path(path)
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    stamp = time.strftime("%Y-%m-%d")
    block = f"<!-- bench:{name} -->\n## {title}\n\n_Measured {stamp} with `handtrack bench {name}`._\n\n{body}\n" \
            f"<!-- /bench:{name} -->"
    pattern = re.compile(rf"<!-- bench:{re.escape(name)} -->.*?<!-- /bench:{re.escape(name)} -->", re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)
