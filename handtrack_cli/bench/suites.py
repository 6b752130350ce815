"""Benchmarks of the whole tracker: speed per budget and accuracy on synthetic sequences.

The stage benchmarks live with their stages (``render.benchmark_render``,
``hand_model.benchmark_kinematics``, ``segment.benchmark_segment``); this
module measures the tracker end to end on sessions made by :mod:`synth`:

* :func:`benchmark_tracking` -- frames per second and per-stage milliseconds
  for budgets and worker counts, all measured in one run on one sequence;
* :func:`accuracy_suite` -- the fixed suite of ``make bench-accuracy``:
  several motions, seeds and hand scales tracked at several budgets, with the
  21-keypoint error of :mod:`evaluate`.

Results are plain dicts; :func:`markdown_section` and :func:`update_markdown`
write them into ``docs/benchmarks.md`` between ``<!-- bench:NAME -->``
markers.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.evaluate import evaluate
from ..config import BUDGETS, Config
from ..io.session import Session
from ..io.truth import read_ground_truth

#: (motion, seed, hand scale) of the accuracy suite
SUITE = (("wave", 1, 1.0), ("fist", 2, 0.9), ("rotate", 3, 1.1), ("pinch", 4, 1.0),
         ("count", 5, 1.0), ("random", 6, 0.95), ("static", 7, 1.05))
SUITE_BUDGETS = ("default", "medium", "reference")  # 16x16, 32x20, 64x25


@dataclass
class Run:
    """One tracked sequence: results and timings."""

    motion: str
    seed: int
    hand_scale: float
    budget: str
    workers: int
    frames: int
    mean_mm: float | None
    fingertip_mean_mm: float | None
    success_20mm: float | None
    fps: float  # steady state: frames after the first, from the per-frame total time
    stage_ms: dict[str, float]
    startup_frames: int = 1  # the start-up: frames up to the last one the hand was learned on (side, size)
    after_startup_fps: float | None = None  # the forward pass over the frames after it (a long recording's speed)
    lookahead: bool = False  # tracking.lookahead: the next frame seen in a second thread

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def make_sequence(root: Path, motion: str, seed: int, hand_scale: float, frames: int,
                  size: tuple[int, int] = (640, 480)) -> Path:
    """A synthetic session under ``root`` (made once, reused when already there)."""
    from ..synth.writer import synthesize

    out = Path(root) / f"{motion}-s{seed}-h{hand_scale:g}-{frames}f-{size[0]}x{size[1]}"
    if not (out / "session.json").exists():
        synthesize(out, motion, frames, seed, hand_scale=hand_scale, size=size, noise="kinect", overwrite=True)
    return out


def track_and_score(session_dir: Path, cfg: Config, motion: str = "", seed: int = 0, hand_scale: float = 1.0,
                    budget: str = "") -> Run:
    """Track a whole synthetic session in memory and score it against its ground truth."""
    from ..track.tracker import Tracker, track_session

    s = Session(session_dir)
    with Tracker(cfg, s.size, s.intrinsics) as tracker:
        results = track_session(s, cfg, range(len(s)), tracker=tracker)
        startup = startup_frames(tracker.hand_estimate)
    gt = read_ground_truth(s.ground_truth_path)
    idx = np.array([r.frame_index for r in results])
    kp = np.stack([r.keypoints for r in results])
    status = np.array([r.status for r in results], dtype=np.uint8)
    ev = evaluate(idx, kp, status, gt.frame_index, gt.keypoints)
    stages = sorted({k for r in results for k in r.timing})
    steady = results[1:] or results
    stage_ms = {k: 1000.0 * float(np.mean([r.timing.get(k, 0.0) for r in steady])) for k in stages}
    curve = dict(zip((float(t) for t in ev.thresholds_mm), ev.success))
    after = [r.timing.get("total", 0.0) - r.timing.get("backward", 0.0) for r in results if r.frame_index >= startup]
    return Run(motion=motion, seed=seed, hand_scale=hand_scale, budget=budget, workers=cfg.tracking.workers,
               frames=len(results), mean_mm=ev.mean_mm, fingertip_mean_mm=ev.fingertip_mean_mm,
               success_20mm=curve.get(20.0), fps=1000.0 / stage_ms["total"] if stage_ms.get("total") else 0.0,
               stage_ms=stage_ms, startup_frames=startup, lookahead=cfg.tracking.lookahead,
               after_startup_fps=1.0 / float(np.mean(after)) if after and np.mean(after) > 0 else None)


def startup_frames(hand_estimate: dict) -> int:
    """Frames of a run's start-up: the first frame and every one up to the last the tracker learned the hand on
    (its side, a scale estimate, the scale's refinement by the depth; ``Tracker.hand_estimate``). A long
    recording pays them once, as it pays the start's backward pass."""
    frames = [0, hand_estimate.get("handedness_frame", 0)]
    frames += [int(f) for f, _ in hand_estimate.get("scale_history", [])]
    if hand_estimate.get("scale_refined"):
        frames.append(int(hand_estimate["scale_refined"][0]))
    return max(int(f) for f in frames) + 1


def _budget_config(base: Config, budget: str, workers: int, hand_scale: float = 1.0) -> Config:
    p, g = BUDGETS[budget]
    return base.override({"pso.particles": p, "pso.generations": g, "tracking.workers": workers,
                          "hand.hand_scale": hand_scale})


def benchmark_tracking(root: Path, budgets=("default", "reference"), workers=(1, 2), frames: int = 40,
                       base: Config | None = None, progress=None, lookaheads=(None,)) -> dict:
    """Frames per second and per-stage ms of the tracker for each budget x worker count x look-ahead
    (``tracking.lookahead``; None: as ``base`` has it) (one run)."""
    from .stages import machine_description

    base = base or Config()
    seq = make_sequence(root, "wave", 11, 1.0, frames)
    runs = []
    combos = [(b, w, a) for b in budgets for w in workers for a in lookaheads]
    for b, w, a in progress(combos) if progress else combos:
        cfg = _budget_config(base, b, w)
        cfg = cfg if a is None else cfg.override({"tracking.lookahead": bool(a)})
        runs.append(track_and_score(seq, cfg, "wave", 11, 1.0, b).to_dict())
    return {"machine": machine_description(), "backend": base.render.backend, "sequence": str(seq.name),
            "frames": frames, "runs": runs}


def accuracy_suite(root: Path, budgets=SUITE_BUDGETS, suite=SUITE, frames: int = 40, base: Config | None = None,
                   workers: int = 2, progress=None) -> dict:
    """The accuracy benchmark: every sequence of ``suite`` tracked at every budget."""
    from .stages import machine_description

    base = base or Config()
    jobs = [(m, s, h, b) for (m, s, h) in suite for b in budgets]
    runs = []
    for motion, seed, scale, budget in progress(jobs) if progress else jobs:
        seq = make_sequence(root, motion, seed, scale, frames)
        runs.append(track_and_score(seq, _budget_config(base, budget, workers, scale), motion, seed, scale,
                                    budget).to_dict())
    return {"machine": machine_description(), "frames": frames, "runs": runs}
