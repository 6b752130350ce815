"""The robust accuracy suite (issue 14): hands that are not the tracker's model, scenes that are not kind.

``bench accuracy --suite robust`` synthesises the :data:`ROBUST_SUITE`
sequences (``synth --hand-shape random --scene random``, seeds fixed here)
and scores every registered **method** on them, side by side in one table:

* a method is a function ``run(session_dir, cfg, sequence) ->``
  :class:`MethodOutput` (keypoints per frame, status, frames/s, optionally
  poses of the tracker's model), registered under a name with
  :func:`register_method`. A method that takes a budget (the tracker) runs
  once per budget (16x16 ``default`` and 64x25 ``reference`` by default);
  others run once. ``tracker`` is registered here; other modules register
  theirs on import: the suite imports the modules of
  :data:`METHOD_PLUGINS` when they exist (issue 16's landmark-only
  baseline: ``handtrack_cli.landmarks.baseline`` calls
  ``register_method("landmarks", run)``). A method named in the table but
  not installed shows ``n/a``.
* metrics per sequence and method (:func:`score`): mean 21-keypoint error
  and fingertip error over the frames the method reports (status tracked or
  re-initialised), the percentage of **all** frames whose largest keypoint
  error is below 50 mm (a frame with no estimate counts as a failure), the
  percentage of frames with an estimate, and frames/s (steady state, the
  first frame excluded).
* what the tracker is told: the hand's side and the hand scale a user would
  measure (``synth.json``'s ``tracker_hand_scale``: the ratio of the random
  hand's length to the default model's), nothing else.

Results are plain dicts (``--json``); :func:`robust_markdown` writes the
table, :func:`plot_robust` the error-versus-budget plot and
:func:`write_worst` the overlay pictures of the frames with the largest
error.
"""

from __future__ import annotations

import importlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..analysis import keypoint_errors, max_joint_error
from ..config import BUDGETS, Config
from ..io import Session, read_ground_truth
from ..pose import FINGERTIPS

#: the frames of every robust sequence (at least 60)
ROBUST_FRAMES = 60
#: the tracker's budgets in the table
ROBUST_BUDGETS = ("default", "reference")
#: the error below which a frame counts as a success, mm
SUCCESS_MM = 50.0
#: modules that register further methods when they exist
METHOD_PLUGINS = ("handtrack_cli.landmarks.baseline",)


@dataclass(frozen=True)
class SuiteSequence:
    """One sequence of the suite: ``name``, ``motion``, ``seed`` (motion, noise, hand and unfixed scene
    fields) and the scene fields fixed for coverage (the others are drawn from the seed)."""

    name: str
    motion: str
    seed: int
    scene: dict = field(default_factory=dict)


_KIND = dict(skin_tone="model-mean", exposure=1.0, cast="neutral", face="beside", forearm="sleeve",
             distractor="none", start="open-palm", handedness="right")

#: the sequences: each a random hand (seed) in a scene; together they cover every scene variation
ROBUST_SUITE: tuple[SuiteSequence, ...] = (
    SuiteSequence("shape-only-wave", "wave", 1401, _KIND),
    SuiteSequence("shape-only-random", "random", 1402, _KIND),
    SuiteSequence("light-skin-warm-fist", "fist", 1403, dict(skin_tone="mst2", cast="warm", start="open-palm",
                                                             face="beside", distractor="none")),
    SuiteSequence("dark-skin-count", "count", 1404, dict(skin_tone="mst9", cast="neutral", start="open-palm",
                                                         distractor="none")),
    SuiteSequence("back-of-hand-rotate", "rotate", 1405, dict(start="back", skin_tone="mst5", distractor="none")),
    SuiteSequence("face-touching-pinch", "pinch", 1406, dict(face="touching", skin_tone="mst7", start="open-palm",
                                                             distractor="none", handedness="right")),
    SuiteSequence("left-hand-cool-wave", "wave", 1407, dict(handedness="left", cast="cool", skin_tone="mst4",
                                                            start="open-palm")),
    SuiteSequence("bare-forearm-face-behind", "random", 1408, dict(forearm="bare", face="behind",
                                                                  skin_tone="mst6", start="open-palm")),
    SuiteSequence("other-hand-green-wave", "wave", 1409, dict(distractor="other-hand", cast="green",
                                                              skin_tone="mst3", start="open-palm")),
    SuiteSequence("side-view-dim-static", "static", 1410, dict(start="side", exposure=0.6, skin_tone="mst8",
                                                               distractor="none")),
    SuiteSequence("fist-start-random", "random", 1411, dict(start="fist", skin_tone="mst5", distractor="ball",
                                                            cast="magenta")),
    SuiteSequence("point-start-left-rotate", "rotate", 1412, dict(start="point", handedness="left",
                                                                  skin_tone="mst10", exposure=1.3, face="behind")),
)


# ============================================================================================
# Methods
# ============================================================================================

@dataclass
class MethodOutput:
    """What a method reports for a session: per row ``frame_index`` (N,), ``keypoints`` (N, 21, 3) m
    (NaN = none), ``status`` (N,) (poses.h5 codes), ``fps`` (steady-state frames/s) and, for
    model-based methods, ``poses`` (N, 23) of the tracker's model (drawn in the failure pictures)."""

    frame_index: np.ndarray
    keypoints: np.ndarray
    status: np.ndarray
    fps: float
    poses: np.ndarray | None = None


@dataclass(frozen=True)
class Method:
    name: str
    run: Callable[..., MethodOutput]
    uses_budget: bool = False


METHODS: dict[str, Method] = {}


def register_method(name: str, run: Callable[..., MethodOutput], uses_budget: bool = False) -> None:
    """Add a method to the suite: ``run(session_dir: Path, cfg: Config, sequence: dict) -> MethodOutput``.

    ``cfg`` is the configuration for this sequence (hand scale and side set,
    the budget's particles and generations when ``uses_budget``); ``sequence``
    the sequence's record (name, motion, seed, ``synth.json`` contents).
    """
    METHODS[name] = Method(name, run, uses_budget)


def load_plugins() -> list[str]:
    """Import :data:`METHOD_PLUGINS` that exist (each registers its methods); returns those imported."""
    found = []
    for module in METHOD_PLUGINS:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name and module.startswith(e.name):
                continue
            raise
        found.append(module)
    return found


def sequence_config(base: Config, sequence: dict, budget: str | None = None) -> Config:
    """``base`` with the hand scale and side the tracker is told, and a budget's particles x generations."""
    hand = sequence["synth"]["hand"]
    over = {"hand.hand_scale": float(hand.get("tracker_hand_scale", hand.get("hand_scale", 1.0))),
            "hand.handedness": hand["handedness"]}
    if budget is not None:
        p, g = BUDGETS[budget]
        over.update({"pso.particles": p, "pso.generations": g})
    return base.override(over)


def run_tracker(session_dir: Path, cfg: Config, sequence: dict, observed: Callable | None = None) -> MethodOutput:
    """The model-based tracker (:func:`~handtrack_cli.track.track_session`) over the whole session;
    ``observed(frame_index, Observation or None)`` is told what each frame's swarm fitted."""
    from ..track import track_session

    s = Session(session_dir)
    on_result = None if observed is None else (lambda r, observation: observed(r.frame_index, observation))
    results = track_session(s, cfg, range(len(s)), on_result=on_result)
    steady = results[1:] or results
    total = float(np.mean([r.timing.get("total", 0.0) for r in steady]))
    return MethodOutput(np.array([r.frame_index for r in results]), np.stack([r.keypoints for r in results]),
                        np.array([r.status for r in results], dtype=np.uint8), 1.0 / total if total > 0 else 0.0,
                        np.stack([r.pose for r in results]))


register_method("tracker", run_tracker, uses_budget=True)


# ============================================================================================
# Sequences and scores
# ============================================================================================

def _synth_version(path: Path) -> int | None:
    """The ``version`` of a ``synth.json`` (None when it is missing or unreadable)."""
    try:
        return int(json.loads(path.read_text()).get("version"))
    except (OSError, ValueError, TypeError, AttributeError):
        return None


def make_robust_sequence(root: Path, seq: SuiteSequence, frames: int = ROBUST_FRAMES,
                         size: tuple[int, int] = (640, 480), backend: str = "osmesa") -> Path:
    """Synthesise ``seq`` under ``root`` (made once; reused while its ``synth.json`` is of this
    :data:`~handtrack_cli.synth.SYNTH_VERSION`)."""
    from ..synth import SYNTH_INFO, SYNTH_VERSION, draw_scene, synthesize

    out = Path(root) / f"robust-{seq.name}-s{seq.seed}-{frames}f-{size[0]}x{size[1]}"
    if not (out / "ground_truth.h5").exists() or _synth_version(out / SYNTH_INFO) != SYNTH_VERSION:
        synthesize(out, seq.motion, frames, seq.seed, size=size, noise="kinect", hand_shape="random",
                   scene="random", scene_spec=draw_scene(seq.seed, **seq.scene), backend=backend, overwrite=True)
    return out


def hand_skin_radius(session_dir: Path, skin_model=None, frame: int = 0) -> float | None:
    """Median Mahalanobis radius, under ``skin_model`` (None = the default), of the UV of the hand's
    pixels (the true mask) in one frame: where the hand lands for the skin model (weak radius 1.45)."""
    from ..observe import SkinModel
    from ..synth import read_true_mask, uv_of
    from ..synth.random_scene import mahalanobis_radius

    s = Session(session_dir)
    mask = read_true_mask(session_dir, frame)
    item = next(iter(s.frames([frame])))
    if mask is None or not mask.any() or getattr(item, "rgb", None) is None:
        return None
    skin = skin_model or SkinModel.load(None)
    return float(np.median(mahalanobis_radius(uv_of(item.rgb[mask]), skin.mean, skin.covariance)))


def frame_errors(output: MethodOutput, truth_frame_index: np.ndarray, truth_keypoints: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per ground-truth frame: errors (M, 21) mm (NaN where the method gave no estimate) and its status (M,)."""
    m = len(truth_frame_index)
    errors = np.full((m, 21), np.nan)
    status = np.full(m, 1, dtype=np.uint8)
    pos = {int(f): i for i, f in enumerate(truth_frame_index)}
    rows = np.array([pos.get(int(f), -1) for f in output.frame_index])
    ok = rows >= 0
    status[rows[ok]] = output.status[ok]
    has = ok & np.isin(output.status, (0, 2)) & np.all(np.isfinite(output.keypoints), axis=(1, 2))
    errors[rows[has]] = keypoint_errors(output.keypoints[has], truth_keypoints[rows[has]])
    return errors, status


def score(errors_mm: np.ndarray) -> dict:
    """Suite metrics of per-frame errors (M, 21) mm, NaN rows = no estimate (see the module docstring)."""
    has = np.all(np.isfinite(errors_mm), axis=1)
    worst = max_joint_error(errors_mm[has]) if has.any() else np.zeros(0)
    m = len(errors_mm)
    return {"mean_mm": float(np.mean(errors_mm[has])) if has.any() else None,
            "fingertip_mean_mm": float(np.mean(errors_mm[has][:, list(FINGERTIPS)])) if has.any() else None,
            "pct_below_50mm": 100.0 * float(np.sum(worst < SUCCESS_MM)) / m if m else 0.0,
            "pct_tracked": 100.0 * float(has.sum()) / m if m else 0.0}


def columns_for(methods, budgets) -> list[tuple[str, str | None]]:
    """(method, budget or None) of every table column: budget methods once per budget."""
    cols = []
    for name in methods:
        method = METHODS.get(name)
        if method is not None and method.uses_budget:
            cols += [(name, b) for b in budgets]
        else:
            cols.append((name, None))
    return cols


def column_label(method: str, budget: str | None) -> str:
    if budget is None:
        return method
    p, g = BUDGETS[budget]
    return f"{method} {p}x{g}"


def robust_suite(root: Path, budgets=ROBUST_BUDGETS, methods: tuple[str, ...] | None = None,
                 suite: tuple[SuiteSequence, ...] = ROBUST_SUITE, frames: int = ROBUST_FRAMES,
                 base: Config | None = None, size: tuple[int, int] = (640, 480), progress=None,
                 keep: bool = True) -> dict:
    """Every sequence of ``suite`` scored for every method column; a plain dict (see :func:`robust_markdown`).

    ``methods`` None = every registered method (after :func:`load_plugins`).
    With ``keep`` each run's per-frame output is saved under
    ``root/results`` (``<sequence>--<column>.npz``) for :func:`write_worst`.
    """
    from .stages import machine_description

    base = base or Config()
    plugins = load_plugins()
    methods = tuple(METHODS) if methods is None else tuple(methods)
    cols = columns_for(methods, budgets)
    sequences, runs = [], []
    jobs = [(seq, col) for seq in suite for col in cols]
    made: dict[str, dict] = {}
    results_dir = Path(root) / "results"
    for seq, (name, budget) in (progress(jobs) if progress else jobs):
        if seq.name not in made:
            path = make_robust_sequence(root, seq, frames, size, base.render.backend)
            info = json.loads((path / "synth.json").read_text())
            made[seq.name] = {"name": seq.name, "motion": seq.motion, "seed": seq.seed, "frames": frames,
                              "session": str(path), "synth": info, "skin_radius": hand_skin_radius(path)}
            sequences.append(made[seq.name])
        record = made[seq.name]
        label = column_label(name, budget)
        run = {"sequence": seq.name, "method": name, "budget": budget, "column": label}
        method = METHODS.get(name)
        if method is None:
            run.update(available=False)
            runs.append(run)
            continue
        session = Path(record["session"])
        gt = read_ground_truth(session / "ground_truth.h5")
        cfg = sequence_config(base, record, budget if method.uses_budget else None)
        t0 = time.perf_counter()
        output = method.run(session, cfg, record)
        wall = time.perf_counter() - t0
        errors, status = frame_errors(output, gt.frame_index, gt.keypoints)
        run.update(available=True, fps=float(output.fps), wall_s=wall, **score(errors),
                   frame_max_error_mm=[None if not np.all(np.isfinite(e)) else float(np.max(e)) for e in errors])
        if keep:
            results_dir.mkdir(parents=True, exist_ok=True)
            np.savez(results_dir / f"{seq.name}--{label.replace(' ', '-')}.npz", frame_index=output.frame_index,
                     keypoints=output.keypoints, status=output.status,
                     poses=output.poses if output.poses is not None else np.zeros((0, 23)))
        runs.append(run)
    return {"suite": "robust", "machine": machine_description(), "frames": frames, "size": list(size),
            "budgets": list(budgets), "methods": list(methods), "plugins": plugins,
            "columns": [column_label(*c) for c in cols], "sequences": sequences, "runs": runs}


# ============================================================================================
# Reporting
# ============================================================================================

def _f(v, nd=1) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def _cell(run: dict | None) -> str:
    if run is None or not run.get("available"):
        return "n/a"
    return (f"{_f(run['mean_mm'])} / {_f(run['fingertip_mean_mm'])} / {_f(run['pct_below_50mm'], 0)}% / "
            f"{_f(run['pct_tracked'], 0)}% / {_f(run['fps'], 2)}")


def mean_row(result: dict, column: str) -> dict | None:
    """The mean of every metric over the sequences of one column (None when no run is available)."""
    rs = [r for r in result["runs"] if r["column"] == column and r.get("available")]
    if not rs:
        return None
    avg = lambda k: (float(np.mean([r[k] for r in rs if r[k] is not None]))  # noqa: E731
                     if any(r[k] is not None for r in rs) else None)
    return {"available": True, **{k: avg(k) for k in ("mean_mm", "fingertip_mean_mm", "pct_below_50mm",
                                                          "pct_tracked", "fps")}}


def scene_label(sequence: dict) -> str:
    sc, hand = sequence["synth"]["scene"], sequence["synth"]["hand"]
    radius = sequence.get("skin_radius")
    where = "" if radius is None else f"; hand pixels at skin radius {radius:.1f} (weak threshold 1.45)"
    return (f"{sc['skin_tone']}, x{sc['exposure']:.2f} {sc['cast']}, face {sc['face']}, {sc['forearm']}, "
            f"{sc['distractor']}, start {sc['start']}, {sc['handedness']}; hand scale {hand['scale']:.2f} "
            f"(told {hand['tracker_hand_scale']:.2f}), DIP/PIP {hand['dip_per_pip']:.2f}{where}")


def robust_markdown(result: dict, plot: str | None = None) -> str:
    cols = result["columns"]
    by = {(r["sequence"], r["column"]): r for r in result["runs"]}
    w, h = result["size"]
    lines = [f"{len(result['sequences'])} sequences of {result['frames']} frames ({w}x{h}, Kinect noise; "
             "`synth --hand-shape random --scene random`, seeds below). Each cell: mean 21-keypoint error (mm) / "
             "fingertip mean (mm) / % of all frames whose largest keypoint error is < 50 mm (a frame without an "
             "estimate counts as a failure) / % frames tracked / frames/s. Errors are over the frames a method "
             "reports. The tracker is told the hand's side and, as the start of its own scale estimate, the "
             "measured length (scale); nothing else.", "",
             f"| sequence | motion | seed | {' | '.join(cols)} |", "|---|---|---|" + "---|" * len(cols)]
    for s in result["sequences"]:
        cells = " | ".join(_cell(by.get((s["name"], c))) for c in cols)
        lines.append(f"| {s['name']} | {s['motion']} | {s['seed']} | {cells} |")
    lines.append("| **mean** | | | " + " | ".join(f"**{_cell(mean_row(result, c))}**" for c in cols) + " |")
    lines += ["", "Scenes (skin tone of the Monk scale, exposure and white-balance cast, face, forearm, "
              "distractor, starting pose, side; the random hand's scale, the scale the tracker is told, the "
              "hand's DIP/PIP coupling, and the median Mahalanobis radius of the hand's pixels in frame 0 under "
              "the default skin model):", ""]
    lines += [f"* `{s['name']}` (seed {s['seed']}): {scene_label(s)}" for s in result["sequences"]]
    if plot:
        lines += ["", f"![robust suite: error versus budget]({plot})"]
    return "\n".join(lines)


def plot_robust(result: dict, path: Path) -> None:
    """Mean error versus the tracker's budget (one thin line per sequence, the mean in black); methods
    without a budget as horizontal dashed lines."""
    from ..analysis import pyplot

    plt = pyplot()
    runs = [r for r in result["runs"] if r.get("available") and r["mean_mm"] is not None]
    budgets = [b for b in result["budgets"]]
    x = [int(np.prod(BUDGETS[b])) for b in budgets]
    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=110)
    for i, s in enumerate(result["sequences"]):
        y = [next((r["mean_mm"] for r in runs if r["sequence"] == s["name"] and r["method"] == "tracker"
                   and r["budget"] == b), np.nan) for b in budgets]
        ax.plot(x, y, marker="os^v"[i // 10 % 4], ls=("-", "--", ":")[i // 10 % 3], lw=1, alpha=0.7,
                label=s["name"])   # ten colours, then another marker and line style
    mean = [np.mean([r["mean_mm"] for r in runs if r["method"] == "tracker" and r["budget"] == b] or [np.nan])
            for b in budgets]
    ax.plot(x, mean, marker="s", color="black", lw=2.5, label="tracker, mean")
    for name in {r["method"] for r in runs if r["budget"] is None}:
        m = np.mean([r["mean_mm"] for r in runs if r["method"] == name])
        ax.axhline(m, ls="--", color="tab:red", lw=1.5, label=f"{name}, mean")
    ax.set_xscale("log")
    ax.set_xticks(x, [f"{p}x{g}\n({n} hyps)" for (p, g), n in zip((BUDGETS[b] for b in budgets), x)])
    ax.minorticks_off()
    ax.set_ylabel("mean 21-keypoint error (mm), tracked frames")
    ax.set_xlabel("tracker budget: particles x generations")
    ax.set_title("robust suite: random hands, random scenes")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, ncol=2, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_worst(result: dict, root: Path, out_dir: Path, n: int, base: Config | None = None) -> list[Path]:
    """For every sequence and column, overlay pictures of the ``n`` frames with the largest error.

    Each PNG is the overlay composer's frame (RGB with the method's model, if
    it has poses; depth with the tracker's hand mask) with the method's
    keypoint skeleton (finger colours) and the ground-truth keypoints (white)
    over the RGB panel. Frames without an estimate are ranked after the
    estimated ones and one of them is added when there is any.
    Written as ``out_dir/<sequence>/<column>-<rank>-f<frame>.png``.
    """
    import cv2

    from ..analysis import BONES, OverlayComposer, OverlayOptions, draw_skeleton, put_text
    from ..model import HandModel
    from ..observe import SkinModel

    base = base or Config()
    written = []
    seqs = {s["name"]: s for s in result["sequences"]}
    skin = SkinModel.load(None)
    for run in (r for r in result["runs"] if r.get("available")):
        seq = seqs[run["sequence"]]
        npz = Path(root) / "results" / f"{run['sequence']}--{run['column'].replace(' ', '-')}.npz"
        if not npz.exists():
            continue
        data = np.load(npz)
        session = Session(seq["session"])
        gt = read_ground_truth(session.ground_truth_path)
        errs = np.array([np.inf if e is None else e for e in run["frame_max_error_mm"]])
        finite = np.flatnonzero(np.isfinite(errs))
        pick = list(finite[np.argsort(-errs[finite], kind="stable")][:n])
        lost = np.flatnonzero(~np.isfinite(errs))
        if len(lost):
            pick.append(int(lost[0]))
        cfg = sequence_config(base, seq, None)
        model = HandModel.from_config(cfg.hand)
        composer = OverlayComposer(model, cfg, session.intrinsics, session.size, skin, OverlayOptions())
        rows = {int(f): i for i, f in enumerate(data["frame_index"])}
        folder = Path(out_dir) / run["sequence"]
        folder.mkdir(parents=True, exist_ok=True)
        try:
            for rank, gi in enumerate(pick, start=1):
                fidx = int(gt.frame_index[gi])
                frame = next(iter(session.frames([fidx])))
                i = rows.get(fidx)
                row = None
                if i is not None:
                    pose = data["poses"][i] if len(data["poses"]) else np.full(23, np.nan)
                    row = {"pose": pose, "keypoints": data["keypoints"][i], "score": float("nan"),
                           "status": int(data["status"][i])}
                img = composer.compose(frame, fidx, row)
                h = session.size[1]
                left = img[:h, :session.size[0]]
                thick = max(1, round(h / 240))
                truth_uv = session.intrinsics.project(gt.keypoints[gi])
                for a, b in BONES:
                    pa, pb = truth_uv[a], truth_uv[b]
                    if np.all(np.isfinite([*pa, *pb])):
                        cv2.line(left, tuple(int(round(v)) for v in pa), tuple(int(round(v)) for v in pb),
                                 (255, 255, 255), thick, cv2.LINE_AA)
                if row is not None and np.all(np.isfinite(row["keypoints"])):
                    draw_skeleton(left, session.intrinsics.project(row["keypoints"]), thickness=thick)
                text = (f"{run['column']}: max error {errs[gi]:.0f} mm" if np.isfinite(errs[gi])
                        else f"{run['column']}: no estimate")
                put_text(left, text + "  (white: ground truth)", "bottom-left")
                path = folder / f"{run['column'].replace(' ', '-')}-{rank}-f{fidx:06d}.png"
                cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                written.append(path)
        finally:
            composer.close()
    return written


__all__ = ["ROBUST_SUITE", "ROBUST_FRAMES", "ROBUST_BUDGETS", "SUCCESS_MM", "METHOD_PLUGINS", "SuiteSequence",
           "MethodOutput", "Method", "METHODS", "register_method", "load_plugins", "sequence_config", "run_tracker",
           "make_robust_sequence", "hand_skin_radius", "frame_errors", "score", "columns_for", "column_label", "robust_suite",
           "mean_row", "robust_markdown", "plot_robust", "write_worst"]
