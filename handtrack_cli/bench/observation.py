"""The observation benchmark (issue 15): hand-mask IoU against the true hand mask, and tracking error.

On the accuracy suite's synthetic sequences (hand, forearm with sleeve,
skin-coloured face, torso, wall; Kinect v1 noise), per sequence:

* **mask IoU** of S_O against the true hand mask (the hand model alone
  rendered in the ground-truth pose; pixels where the observed depth is
  more than 3 cm in front of it, i.e. hidden, are left out), for the
  thesis's isolation (2D skin blobs, ``segment.isolation = "skin"``, no
  adaptation: the code before issue 15) and the depth-first one, with
  colour, with a colour cast (gains 0.7 / 1.0 / 1.4 on R G B, half the
  brightness) and with depth only;
* **tracking error** (mean 21-keypoint error, mm) at a budget, before and
  after, and after on the depth-only copy of the sequence.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np

from ..config import Config

CAST_GAINS = (0.7, 1.0, 1.4)
CAST_BRIGHTNESS = 0.5


def colour_cast(rgb: np.ndarray, gains=CAST_GAINS, brightness: float = CAST_BRIGHTNESS) -> np.ndarray:
    """(H, W, 3) uint8 RGB with per-channel ``gains`` and ``brightness`` applied (clipped)."""
    out = rgb.astype(np.float32) * (np.asarray(gains, np.float32) * np.float32(brightness))
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def before_config(cfg: Config) -> Config:
    """The configuration that reproduces the isolation before issue 15 (2D skin blobs, fixed skin)."""
    return cfg.override({"segment.isolation": "skin", "adapt.enabled": False})


def true_hand_masks(session, hand_scale: float, backend: str = "osmesa") -> np.ndarray:
    """(N, H, W) bool: the hand model alone in each frame's ground-truth pose, visible pixels."""
    from ..config import HandConfig
    from ..io import read_ground_truth
    from ..model import HandModel
    from ..render import DepthRenderer

    gt = read_ground_truth(session.ground_truth_path)
    if gt.poses is None:
        raise ValueError(f"{session.ground_truth_path}: no poses (not a synthetic session)")
    model = HandModel.from_config(HandConfig(hand_scale=hand_scale))
    w, h = session.size
    r = DepthRenderer(model, w, h, session.intrinsics, backend=backend)
    try:
        masks = []
        transforms = model.forward(gt.poses.astype(np.float64)).primitive_transforms.astype(np.float32)
        for i in range(len(gt.frame_index)):
            z = r.render_full(transforms[i])
            d = session.read(int(gt.frame_index[i])).depth.astype(np.float32) * 0.001
            hidden = (d > 0) & (d < z - 0.03)
            masks.append((z > 0) & ~hidden)
    finally:
        r.close()
    return np.stack(masks)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(int((a | b).sum()), 1))


def mask_ious(session, truth: np.ndarray, cfg: Config, variant: str, start_cut: bool = False) -> list[float]:
    """Per-frame IoU of S_O against ``truth`` (N, H, W) for one ``variant``: 'colour', 'cast' or 'depth'.

    With ``start_cut`` (and ``landmarks.enabled``), S_O is the one the tracker fits on a frame without a
    previous pose: cut at the landmarks' wrist (:func:`~handtrack_cli.track.policies.cut_at_landmarks`,
    ``tracking.start_cut``) where the landmark network finds the hand with its fingers open; it crops at the blob or
    at its own landmarks of the frame before, as the tracker's does without a pose.
    """
    from ..landmarks import LandmarkStage
    from ..model import HandModel
    from ..observe import Segmenter, SkinModel
    from ..track.policies import cut_at_landmarks

    seg = Segmenter(SkinModel.from_config(cfg.skin), cfg.segment, cfg.candidate, cfg.adapt)
    stage = LandmarkStage(cfg.landmarks, session.intrinsics) if start_cut and cfg.landmarks.enabled else None
    hand_length = HandModel.from_config(cfg.hand).hand_length_m() if stage is not None else 0.0
    previous, out = None, []
    for i, frame in enumerate(session.frames()):
        if variant == "cast":
            frame = dataclasses.replace(frame, rgb=colour_cast(frame.rgb))
        elif variant == "depth":
            frame = dataclasses.replace(frame, rgb=None)
        obs = seg.observe(frame, session.intrinsics, previous)
        previous = obs.centroid_m if obs.hand_found else None
        if stage is not None and obs.hand_found:
            flm = stage.observe(frame.rgb, frame.depth, obs.mask, hand_length)
            obs = cut_at_landmarks(obs, flm, session.intrinsics, cfg.tracking)
        out.append(_iou(obs.mask, truth[i]))
    return out


def depth_only_copy(src: Path, dst: Path) -> Path:
    """A depth-only session (formats.md 1, ``streams = ["depth"]``) of ``src``'s depth and ground truth
    (made again when ``src``'s ground truth is not the copy's: the sequence was synthesised again)."""
    src, dst = Path(src), Path(dst)
    truth = src / "ground_truth.h5"
    if (dst / "session.json").exists():
        copied = dst / truth.name
        if not truth.exists() or (copied.exists() and copied.stat().st_mtime == truth.stat().st_mtime):
            return dst
        shutil.rmtree(dst)
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copytree(src / "depth", dst / "depth", dirs_exist_ok=True)
    if (src / "ground_truth.h5").exists():
        shutil.copy2(src / "ground_truth.h5", dst / "ground_truth.h5")
    meta = json.loads((src / "session.json").read_text())
    meta["streams"] = ["depth"]
    meta["notes"] = f"depth-only copy of {src}: " + meta.get("notes", "")
    (dst / "session.json").write_text(json.dumps(meta, indent=1))
    return dst


def observation_suite(root: Path, suite=None, frames: int = 40, budget: str = "default", base: Config | None = None,
                      workers: int = 2, track: bool = True, seeds: int = 1, progress=None) -> dict:
    """Mask IoU (before / after, colour / cast / depth) and tracking error before / after per sequence.

    Each tracking run is repeated with ``pso.seed`` 0 .. ``seeds - 1``; the
    error is the mean over the seeds (``error_*_runs_mm`` holds each).
    """
    from ..io import Session
    from .stages import machine_description
    from .suites import SUITE, _budget_config, make_sequence, track_and_score

    base = base or Config()
    suite = suite or SUITE
    rows = []
    for motion, seed, scale in progress(suite) if progress else suite:
        path = make_sequence(root, motion, seed, scale, frames)
        s = Session(path)
        truth = true_hand_masks(s, scale, base.render.backend)
        row = {"motion": motion, "seed": seed, "hand_scale": scale, "frames": len(s)}
        cfg_before, cfg_after = before_config(base), base
        for name, cfg, variant in (("before_colour", cfg_before, "colour"), ("before_cast", cfg_before, "cast"),
                                   ("after_colour", cfg_after, "colour"), ("after_cast", cfg_after, "cast"),
                                   ("after_depth", cfg_after, "depth")):
            row[f"iou_{name}"] = float(np.mean(mask_ious(s, truth, cfg, variant)))
        if track:
            for name, cfg, session_dir in (
                    ("before", cfg_before, path), ("after", cfg_after, path),
                    ("after_depth", cfg_after, depth_only_copy(path, path.parent / (path.name + "-depth")))):
                runs = [track_and_score(session_dir, _budget_config(cfg.override({"pso.seed": k}), budget, workers,
                                                                    scale), motion, seed, scale, budget)
                        for k in range(seeds)]
                errors = [r.mean_mm for r in runs]
                row[f"error_{name}_runs_mm"] = errors
                row[f"error_{name}_mm"] = None if None in errors else float(np.mean(errors))
                row[f"fps_{name}"] = float(np.mean([r.fps for r in runs]))
        rows.append(row)
    return {"machine": machine_description(), "frames": frames, "budget": budget, "seeds": seeds, "rows": rows}


def _f(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


def _err(row: dict, name: str) -> str:
    runs = [v for v in row.get(f"error_{name}_runs_mm", []) if v is not None]
    text = _f(row.get(f"error_{name}_mm"), 1)
    return text + (f" ({min(runs):.1f}-{max(runs):.1f})" if len(runs) > 1 else "")


def observation_markdown(result: dict) -> str:
    """The Markdown section of :func:`observation_suite`'s result."""
    from .markdown import _budget_label

    m = result["machine"]
    rows = result["rows"]
    track = "error_before_mm" in rows[0] if rows else False
    lines = [
        f"Machine: {m.get('cpu', '?')}, {m.get('cores', '?')} cores, shared with other agents' jobs while this ran "
        f"(loaded: timings are not comparable with the other sections). {len(rows)} synthetic sequences of "
        f"{result['frames']} frames (640x480, Kinect v1 noise, forearm with sleeve, skin-coloured face and torso "
        f"behind). IoU of S_O against the true hand mask (the hand model alone in the ground-truth pose), mean "
        f"over the frames. *Before*: 2D skin blobs with the fixed table B.1 (c) model (`segment.isolation = "
        f"\"skin\"`, `adapt.enabled = false`, the code before issue 15). *After*: the depth-first candidate "
        f"refined by adapted skin (the defaults). *Cast*: gains 0.7 / 1.0 / 1.4 on R G B at half brightness. "
        f"*Depth*: the same frames with no colour."
        + (f" Tracking error: mean 21-keypoint error, mean over {result.get('seeds', 1)} PSO seeds "
           f"(`pso.seed` 0-{result.get('seeds', 1) - 1}; in brackets the smallest and largest run)."
           if track and result.get("seeds", 1) > 1 else ""),
        "",
        "| motion | seed | IoU before | IoU before, cast | IoU after | IoU after, cast | IoU after, depth only |"
        + (f" error before (mm, {_budget_label(result['budget'])}) | error after | error after, depth only |"
           if track else ""),
        "|---|---|---|---|---|---|---|" + ("---|---|---|" if track else ""),
    ]
    for r in rows:
        line = (f"| {r['motion']} | {r['seed']} | {_f(r['iou_before_colour'])} | {_f(r['iou_before_cast'])} | "
                f"{_f(r['iou_after_colour'])} | {_f(r['iou_after_cast'])} | {_f(r['iou_after_depth'])} |")
        if track:
            line += "".join(f" {_err(r, k)} |" for k in ("before", "after", "after_depth"))
        lines.append(line)
    mean = lambda k: float(np.mean([r[k] for r in rows if r.get(k) is not None]))  # noqa: E731
    line = (f"| **all** | | **{mean('iou_before_colour'):.3f}** | **{mean('iou_before_cast'):.3f}** | "
            f"**{mean('iou_after_colour'):.3f}** | **{mean('iou_after_cast'):.3f}** | "
            f"**{mean('iou_after_depth'):.3f}** |")
    if track:
        line += (f" **{mean('error_before_mm'):.1f}** | **{mean('error_after_mm'):.1f}** | "
                 f"**{mean('error_after_depth_mm'):.1f}** |")
    lines.append(line)
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# On the robust suite (issue 14): random hands in random scenes, with their true masks
# --------------------------------------------------------------------------------------------

def _robust_run(session_dir: Path, cfg: Config, record: dict, truth: np.ndarray) -> dict:
    """One tracking run scored like the robust suite: mean error (mm, tracked frames), % under 50 mm, % tracked,
    and ``iou_fitted``: the mean IoU against ``truth`` (N, H, W) of the S_O each frame's swarm fitted (the
    candidate cut at the previous pose's wrist, ``tracking.forearm_cut_m``; 0 on a frame without a hand)."""
    from ..io import read_ground_truth
    from . import robust

    gt = read_ground_truth(Path(session_dir) / "ground_truth.h5")
    ious = []

    def observed(frame_index: int, obs) -> None:
        ious.append(0.0 if obs is None else _iou(obs.mask, truth[frame_index]))

    out = robust.run_tracker(Path(session_dir), cfg, record, observed=observed)
    errors, _ = robust.frame_errors(out, gt.frame_index, gt.keypoints)
    return {**robust.score(errors), "iou_fitted": float(np.mean(ious)) if ious else None}


def robust_observation_suite(root: Path, frames: int | None = None, budget: str = "default",
                             base: Config | None = None, track: bool = True, depth_track: bool = True,
                             sequences: tuple[str, ...] | None = None, save: Path | None = None,
                             progress=None) -> dict:
    """Per robust-suite sequence: S_O's IoU against the session's true mask (``mask/``) before and after,
    with colour and with depth only, and the tracker's error before and after (and on the depth-only copy).

    The tracker is told the side and hand scale, as in the robust suite. With ``save`` the result so far is
    written (JSON) after every sequence.
    """
    from ..io import Session
    from ..synth import read_true_mask
    from . import robust
    from .stages import machine_description

    base = base or Config()
    frames = frames or robust.ROBUST_FRAMES
    suite = [s for s in robust.ROBUST_SUITE if sequences is None or s.name in sequences]
    result = {"suite": "robust", "machine": machine_description(), "frames": frames, "budget": budget, "rows": []}
    for seq in progress(suite) if progress else suite:
        path = robust.make_robust_sequence(root, seq, frames, backend=base.render.backend)
        record = {"name": seq.name, "synth": json.loads((path / "synth.json").read_text())}
        s = Session(path)
        truth = np.stack([read_true_mask(path, i) for i in range(len(s))])
        cfg_after = robust.sequence_config(base, record, budget)
        cfg_before = before_config(cfg_after)
        row = {"motion": seq.name, "seed": seq.seed, "frames": len(s)}
        for name, cfg, variant in (("before_colour", cfg_before, "colour"), ("after_colour", cfg_after, "colour"),
                                   ("after_depth", cfg_after, "depth")):
            row[f"iou_{name}"] = float(np.mean(mask_ious(s, truth, cfg, variant, start_cut=name != "before_colour")))
        if track:
            runs = [("before", cfg_before, path), ("after", cfg_after, path)]
            if depth_track:
                runs.append(("after_depth", cfg_after, depth_only_copy(path, path.parent / (path.name + "-depth"))))
            for name, cfg, session_dir in runs:
                r = _robust_run(session_dir, cfg, record, truth)
                row[f"iou_fitted_{name}"] = r["iou_fitted"]
                row[f"error_{name}_mm"] = r["mean_mm"]
                row[f"tracked_{name}_pct"] = r["pct_tracked"]
                row[f"below50_{name}_pct"] = r["pct_below_50mm"]
        result["rows"].append(row)
        if save:
            Path(save).write_text(json.dumps(result, indent=1, default=float))
    return result


def robust_observation_markdown(result: dict) -> str:
    """The Markdown section of :func:`robust_observation_suite`'s result."""
    from .markdown import _budget_label

    m = result["machine"]
    rows = result["rows"]
    track = bool(rows) and "error_before_mm" in rows[0]
    depth = bool(rows) and "error_after_depth_mm" in rows[0]
    lines = [
        f"Machine: {m.get('cpu', '?')}, {m.get('cores', '?')} cores, shared with other agents' jobs (loaded). "
        f"The robust suite's {len(rows)} sequences of {result['frames']} frames (`bench accuracy --suite robust`: "
        f"random hands, skin tones, exposures and casts, faces beside, behind and touching the hand, bare "
        f"forearms, distractors). IoU of S_O against each session's true hand mask (`mask/`), mean over the "
        f"frames; *before* = the thesis's skin blobs with the fixed model (`segment.isolation = \"skin\"`, "
        f"`adapt.enabled = false`), *after* = the defaults, *depth* = the frames without colour; the S_O the "
        f"tracker fits on a frame without a previous pose (a start): the observation stage, cut at the "
        f"landmarks' wrist where the landmark network finds the hand with its fingers open (`tracking.start_cut`). "
        f"*Fitted*: the S_O "
        f"the tracker's swarm fitted in each frame (the "
        f"candidate found at the previous hand and cut at the previous pose's wrist, `tracking.forearm_cut_m`)."
        + (f" Tracking at {_budget_label(result['budget'])}: mean 21-keypoint error over the frames with an "
           f"estimate (mm) / % of frames under 50 mm / % of frames with an estimate." if track else ""),
        "",
        "| sequence | IoU before | IoU after | IoU after, depth only |"
        + (" IoU fitted |" if track else "") + (" IoU fitted, depth only |" if depth else "")
        + (" error before | error after |" if track else "") + (" error after, depth only |" if depth else ""),
        "|---|---|---|---|" + ("---|---|---|" if track else "") + ("---|---|" if depth else ""),
    ]

    def err(r, k):
        if f"error_{k}_mm" not in r:
            return "-"
        return (f"{_f(r[f'error_{k}_mm'], 1)} / {r[f'below50_{k}_pct']:.0f}% / {r[f'tracked_{k}_pct']:.0f}%")

    for r in rows:
        line = f"| {r['motion']} | {_f(r['iou_before_colour'])} | {_f(r['iou_after_colour'])} | {_f(r['iou_after_depth'])} |"
        if track:
            line += f" {_f(r.get('iou_fitted_after'))} |"
        if depth:
            line += f" {_f(r.get('iou_fitted_after_depth'))} |"
        if track:
            line += f" {err(r, 'before')} | {err(r, 'after')} |"
        if depth:
            line += f" {err(r, 'after_depth')} |"
        lines.append(line)
    if rows:
        mean = lambda k: float(np.mean([r[k] for r in rows if r.get(k) is not None]))  # noqa: E731
        line = (f"| **all** | **{mean('iou_before_colour'):.3f}** | **{mean('iou_after_colour'):.3f}** | "
                f"**{mean('iou_after_depth'):.3f}** |")
        if track:
            line += f" **{mean('iou_fitted_after'):.3f}** |"
        if depth:
            line += f" **{mean('iou_fitted_after_depth'):.3f}** |"
        if track:
            line += "".join(f" **{mean(f'below50_{k}_pct'):.0f}% < 50 mm** |" for k in ("before", "after"))
        if depth:
            line += f" **{mean('below50_after_depth_pct'):.0f}% < 50 mm** |"
        lines.append(line)
    return "\n".join(lines)
