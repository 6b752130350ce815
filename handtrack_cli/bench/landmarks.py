"""``bench landmarks``: the tracker with and without learned landmarks and the landmark-only baseline,
side by side on the same sessions in one run, with where the time goes.

For each session (with ``ground_truth.h5``): the landmark-only baseline
(:func:`~handtrack_cli.landmarks.baseline.landmark_baseline`), the tracker
with ``landmarks.enabled = false`` (the thesis's tracker) and with landmarks
(the defaults), at the configured budget. What the tracker is told: when the
session has a ``synth.json`` (the robust suite's sessions), the hand's side
and the hand scale a user would measure (``tracker_hand_scale``), as the
robust suite does; with landmarks that scale is only the start value,
estimated from the first frames with landmarks (``--hand-scale auto``). Metrics as the robust suite's: mean 21-keypoint
error and fingertip error (mm) over frames with an estimate, % of all frames
whose largest error is below 50 mm, % frames with an estimate, steady-state
frames/s, and per-stage milliseconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..config import Config
from ..io import Session, read_ground_truth
from ..pose import FINGERTIPS


def _told(session_dir: Path) -> tuple[str | None, float | None]:
    try:
        hand = json.loads((Path(session_dir) / "synth.json").read_text())["hand"]
        return hand.get("handedness"), float(hand.get("tracker_hand_scale", hand.get("scale")))
    except (OSError, ValueError, KeyError, TypeError):
        return None, None


def _metrics(keypoints: np.ndarray, truth: np.ndarray) -> dict:
    err = np.linalg.norm(keypoints - truth, axis=2) * 1000.0  # (N, 21) mm, NaN where no estimate
    has = np.isfinite(err).all(axis=1)
    worst = np.where(has, np.nanmax(np.where(np.isfinite(err), err, 0.0), axis=1), np.inf)
    return {"mean_mm": float(err[has].mean()) if has.any() else None,
            "fingertip_mm": float(err[has][:, list(FINGERTIPS)].mean()) if has.any() else None,
            "under_50mm": float(100.0 * np.mean(worst < 50.0)), "tracked": float(100.0 * has.mean())}


def compare_landmarks(sessions, base: Config | None = None, frames: int | None = None, progress=None) -> dict:
    """Run the three methods on every session; a plain dict of results (``runs``) and the machine."""
    from ..landmarks.baseline import landmark_baseline
    from ..track.tracker import Tracker, track_session
    from .stages import machine_description

    base = base or Config()
    runs = []
    jobs = [(Path(p), m) for p in sessions for m in ("landmarks-only", "tracker", "tracker+landmarks")]
    for path, method in progress(jobs) if progress else jobs:
        s = Session(path)
        n = len(s) if frames is None else min(frames, len(s))
        truth = read_ground_truth(s.ground_truth_path).keypoints[:n].astype(np.float64)
        side, scale = _told(path)
        row = {"session": path.name, "method": method, "frames": n}
        if method == "landmarks-only":
            out = landmark_baseline(path, base, range(n))
            row.update(_metrics(out.keypoints, truth), fps=out.fps, stage_ms={"total": out.ms_per_frame})
        else:
            over = {"landmarks.enabled": method == "tracker+landmarks"}
            if side:
                over["hand.handedness"] = side
            if scale:  # with landmarks only the start value: the scale is then estimated
                over["hand.hand_scale"] = scale
            cfg = base.override(over)
            with Tracker(cfg, s.size, s.intrinsics) as tracker:
                results = track_session(s, cfg, range(n), tracker=tracker)
                learned = dict(tracker.hand_estimate)
            kp = np.stack([r.keypoints for r in results]).astype(np.float64)
            kp[~np.isin([r.status for r in results], (0, 2))] = np.nan
            steady = results[1:] or results
            stage_ms = {k: 1000.0 * float(np.mean([r.timing.get(k, 0.0) for r in steady]))
                        for k in results[-1].timing}
            row.update(_metrics(kp, truth), fps=1000.0 / stage_ms["total"] if stage_ms.get("total") else 0.0,
                       stage_ms=stage_ms, reinitialised=int(sum(r.status == 2 for r in results)),
                       hand_scale=learned.get("hand_scale", cfg.hand.hand_scale),
                       handedness=learned.get("handedness", cfg.hand.side))
        runs.append(row)
    return {"machine": machine_description(), "budget": [base.pso.particles, base.pso.generations],
            "workers": base.tracking.workers, "runs": runs}


def _f(x, digits=1):
    return "n/a" if x is None else f"{x:.{digits}f}"


def landmarks_markdown(result: dict) -> str:
    """The comparison as a Markdown table (a row per session and method, then the means per method)."""
    p, g = result["budget"]
    lines = [f"Budget {p}x{g}, {result['workers']} render worker(s). Mean / fingertip error in mm over "
             "frames with an estimate; % of all frames whose worst keypoint is within 50 mm; % frames with "
             "an estimate; frames/s (steady state); ms per frame in the landmark stage (network + lifting "
             "+ IK) and in rendering.", "",
             "| session | method | mean | tips | < 50 mm | tracked | frames/s | landmarks ms | render ms | scale |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["runs"]:
        st = r.get("stage_ms", {})
        lines.append(f"| {r['session']} | {r['method']} | {_f(r['mean_mm'])} | {_f(r['fingertip_mm'])} | "
                     f"{_f(r['under_50mm'], 0)}% | {_f(r['tracked'], 0)}% | {r['fps']:.2f} | "
                     f"{_f(st.get('landmarks', st.get('total') if r['method'] == 'landmarks-only' else None))} | "
                     f"{_f(st.get('render'))} | {_f(r.get('hand_scale'), 3)} |")
    for method in dict.fromkeys(r["method"] for r in result["runs"]):
        rs = [r for r in result["runs"] if r["method"] == method]
        means = [r["mean_mm"] for r in rs if r["mean_mm"] is not None]
        tips = [r["fingertip_mm"] for r in rs if r["fingertip_mm"] is not None]
        lines.append(f"| **mean** | **{method}** | **{_f(float(np.mean(means)) if means else None)}** | "
                     f"{_f(float(np.mean(tips)) if tips else None)} | "
                     f"{_f(float(np.mean([r['under_50mm'] for r in rs])), 0)}% | "
                     f"{_f(float(np.mean([r['tracked'] for r in rs])), 0)}% | "
                     f"{float(np.mean([r['fps'] for r in rs])):.2f} | | | |")
    return "\n".join(lines)
