"""The tracking loop: Frame -> Observation -> Swarm -> Pose (thesis 3.5, fig. 3.1).

For every frame: isolate the hand (:mod:`segment`), choose the region of
interest (the previous pose's projected box joined with the observed blob's
box, padded), put the observation on the tile grid once, and run the PSO
(:mod:`pso`) whose generations are scored by rendering every hypothesis in one
tiled pass (:mod:`render`) and evaluating the objective (:mod:`objective`).

Temporal coherence (3.5.2): frame k+1's swarm is the solution of frame k plus
disturbed copies with the per-DOF amplitudes of appendix B. Beyond the thesis
(its 5.1.1): the first pose is placed at the observed blob, oriented by the
blob's principal axis (both directions are tried), and a frame whose score or
model-to-blob distance says the track is lost is re-initialised the same way.

Randomness is drawn from ``default_rng([seed, frame_index])`` and the pose
carried to the next frame is rounded to float32 (what ``poses.h5`` stores), so
a resumed run gives exactly the rows of an uninterrupted one.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Intrinsics, Roi
from ..config import Config
from ..io.poses import (
    STATUS_BAD_FRAME,
    STATUS_NO_HAND,
    STATUS_REINITIALISED,
    STATUS_TRACKED,
    PoseRow,
    Poses,
    PosesWriter,
)
from ..io.session import BadFrame, Frame, Session
from ..model.hand import HandModel
from ..observe.segment import Observation, Segmenter
from ..observe.skin_model import SkinModel
from ..pose import N_KEYPOINTS, N_POSE, named_pose
from ..render.depth import DepthRenderer
from ..render.platforms import RenderError
from ..timing import StageTimer
from .objective import Objective, TiledObservation, penalty
from .policies import blob_poses, cut_forearm, predict_pose, seed_swarm, track_lost
from .pso import PSO, Swarm, disturbance_amplitudes

STAGES = ("load", "preprocess", "skin", "isolate", "kinematics", "render", "objective", "optimise", "total")


@dataclass
class FrameResult:
    """The pose of one frame, as a row of ``poses.h5``."""

    frame_index: int
    pose: np.ndarray  # (23,) float32, NaN when no estimate
    keypoints: np.ndarray  # (21, 3) float32 metres
    score: float
    energy: np.ndarray  # (3,) F1, F2, F3
    status: int
    timing: dict[str, float] = field(default_factory=dict)
    swarm_hypotheses: np.ndarray | None = None  # (P, 23) the last generation
    swarm_scores: np.ndarray | None = None  # (P,)

    @classmethod
    def empty(cls, frame_index: int, status: int, timing: dict[str, float] | None = None) -> "FrameResult":
        return cls(frame_index, np.full(N_POSE, np.nan, np.float32), np.full((N_KEYPOINTS, 3), np.nan, np.float32),
                   float("nan"), np.full(3, np.nan, np.float32), status, dict(timing or {}))


# ---------------------------------------------------------------------------
# Hypothesis evaluation, optionally split over worker processes
# ---------------------------------------------------------------------------

def _worker_main(conn, renderer: DepthRenderer, objective: Objective) -> None:
    """A render worker: scores its share of every generation (spawned process)."""
    obs = None
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "observation":
                obs = msg[1]
            elif msg[0] == "evaluate":
                conn.send(objective.accumulators(renderer.render_tiles(msg[1], obs.roi), obs))
            else:
                break
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        renderer.close()


class Evaluator:
    """Scores hypotheses against the current observation: FK, tiled render, objective.

    With ``workers`` > 1 the hypotheses of a generation are split between this
    process and ``workers - 1`` spawned render processes (one GL context
    each), so both cores render. Accumulates per-stage seconds in ``clock``.
    """

    def __init__(self, model: HandModel, renderer: DepthRenderer, objective: Objective, workers: int = 1):
        self.model, self.renderer, self.objective = model, renderer, objective
        self.clock = StageTimer(("kinematics", "render", "objective"))
        self.obs: TiledObservation | None = None
        self._conns, self._procs = [], []
        ctx = mp.get_context("spawn")
        for _ in range(max(0, workers - 1)):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker_main, args=(child, renderer, objective), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    def set_observation(self, obs: TiledObservation) -> None:
        self.obs = obs
        for conn in self._conns:
            conn.send(("observation", obs))

    def energies(self, poses: np.ndarray) -> np.ndarray:
        """(P, 3) F1, F2, F3 of hypotheses (P, 23)."""
        clock = self.clock
        with clock("kinematics"):
            transforms = self.model.forward(poses).primitive_transforms.astype(np.float32)
        parts = np.array_split(np.arange(len(poses)), len(self._conns) + 1)
        with clock("render"):  # this process's own pass
            for conn, idx in zip(self._conns, parts[1:]):
                conn.send(("evaluate", transforms[idx]))
            depth = self.renderer.render_tiles(transforms[parts[0]], self.obs.roi)
        with clock("objective"):
            acc = [self.objective.accumulators(depth, self.obs)]
        with clock("render"):  # waiting for the workers' passes
            for conn in self._conns:
                try:
                    acc.append(conn.recv())
                except EOFError:
                    raise RenderError("a render worker process ended unexpectedly (try --workers 1)") from None
        return np.column_stack([self.objective.data_terms(np.concatenate(acc)), penalty(poses)])

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []
        self.renderer.close()


# ---------------------------------------------------------------------------
# The tracker
# ---------------------------------------------------------------------------

class Tracker:
    """Tracks one hand through the frames of a session.

    ``cfg``: the whole :class:`~handtrack_cli.config.Config`; ``size``
    (width, height) and ``intrinsics`` of the session's camera. Call
    :meth:`track` per frame in order (or :meth:`resume_from` first), then
    :meth:`close`.
    """

    def __init__(self, cfg: Config, size: tuple[int, int], intrinsics: Intrinsics,
                 skin_model: SkinModel | None = None, model: HandModel | None = None):
        self.cfg = cfg
        self.size, self.intrinsics = size, intrinsics
        self.model = model or HandModel.from_config(cfg.hand)
        self.skin_model = skin_model or SkinModel.from_config(cfg.skin)
        self.segmenter = Segmenter(self.skin_model, cfg.segment)
        self.objective = Objective(cfg.objective, (cfg.segment.depth_min_m, cfg.segment.depth_max_m))
        self.tile = (cfg.render.tile_width, cfg.render.tile_height)
        max_tiles = -(-max(cfg.pso.particles, cfg.init.particles) // max(1, cfg.tracking.workers))
        renderer = DepthRenderer.from_config(self.model, cfg.render, size[0], size[1], intrinsics,
                                             max_tiles=max_tiles)
        self.evaluator = Evaluator(self.model, renderer, self.objective, workers=cfg.tracking.workers)
        self.pso = PSO(cfg.pso, self.model.lower, self.model.upper, self.model)
        self.amplitudes = disturbance_amplitudes(cfg.init)
        self.previous: np.ndarray | None = None  # (23,) float32-rounded pose of the last tracked frame
        self.before: np.ndarray | None = None  # (23,) the one before it, when tracked too
        self._template = named_pose("open-palm", (0.0, 0.0, 0.0))  # fig. 3.10, wrist at the origin
        self._template_centre = self.hand_centre(self.model.forward(self._template).keypoints[0])

    # -- state carried between frames --
    def resume_from(self, pose: np.ndarray | None, before: np.ndarray | None = None) -> None:
        """Continue after a frame whose stored pose (23,) was ``pose`` and the one before it
        ``before`` (None/NaN: not tracked)."""
        def valid(p):
            p = None if p is None else np.asarray(p, dtype=np.float32)
            return None if p is None or not np.isfinite(p).all() else p
        self.previous = valid(pose)
        self.before = valid(before) if self.previous is not None else None

    def hand_centre(self, keypoints: np.ndarray) -> np.ndarray:
        """(3,) the centre of a hand's keypoints (21, 3), metres."""
        return keypoints.mean(axis=0)

    # -- one frame --
    def track(self, frame: Frame, load_s: float = 0.0) -> FrameResult:
        """Estimate the pose of ``frame``; never raises for a frame without a hand."""
        t_start = time.perf_counter()
        ev = self.evaluator
        ev.clock.reset()
        prev_kp = None if self.previous is None else self.model.forward(self.previous).keypoints[0]
        obs = self.segmenter.observe(frame, self.intrinsics, None if prev_kp is None else self.hand_centre(prev_kp))
        timing = {"load": load_s, **obs.timing}
        if not obs.hand_found:
            self.previous = self.before = None
            timing["total"] = time.perf_counter() - t_start + load_s
            return FrameResult.empty(frame.index, STATUS_NO_HAND, timing)

        if prev_kp is not None and self.cfg.tracking.forearm_cut_m > 0:
            obs = cut_forearm(obs, prev_kp, self.intrinsics, self.cfg.tracking.forearm_cut_m)
        rng = np.random.default_rng([self.cfg.pso.seed, frame.index])
        t_opt = time.perf_counter()
        status = STATUS_TRACKED
        if self.previous is None:
            swarm = self._initialise(obs, rng)
            status = STATUS_REINITIALISED
        else:
            swarm = self._optimise(self._seed_swarm(self.previous, rng, predicted=self._predict()), obs, rng)
            if self._lost(swarm, obs):
                retry = self._initialise(obs, rng)
                if retry.best_score < swarm.best_score:
                    swarm, status = retry, STATUS_REINITIALISED
        pose = swarm.best.astype(np.float32)
        kp = self.model.forward(pose.astype(np.float64)).keypoints[0]
        energy, score = swarm.best_detail, swarm.best_score  # as the search scored the chosen hypothesis
        self.before = self.previous if status == STATUS_TRACKED else None
        self.previous = pose
        elapsed = time.perf_counter() - t_opt
        timing.update(ev.clock.seconds)
        timing["optimise"] = max(0.0, elapsed - ev.clock.total())
        timing["total"] = time.perf_counter() - t_start + load_s
        # the last generation, best first; an initialisation search's larger swarm is cut to p particles
        keep = np.argsort(swarm.scores, kind="stable")[:self.cfg.pso.particles]
        return FrameResult(frame.index, pose, kp.astype(np.float32), score, energy.astype(np.float32), status,
                           timing, swarm.positions[keep].astype(np.float32), swarm.scores[keep].astype(np.float32))

    def _predict(self) -> np.ndarray | None:
        """Constant-velocity prediction (23,) from the last two tracked frames, or None."""
        if not self.cfg.tracking.predict_motion or self.before is None:
            return None
        return predict_pose(self.previous, self.before, self.model)

    def _seed_swarm(self, pose: np.ndarray, rng: np.random.Generator, particles: int | None = None,
                    spread: float | None = None, predicted: np.ndarray | None = None) -> np.ndarray:
        """S_0 of a frame: ``pose`` first, then disturbed copies (3.5.2), projected.

        With a ``predicted`` pose, it is the second particle and the centre of
        half of the disturbed copies.
        """
        p = particles or self.cfg.pso.particles
        spread = self.cfg.init.amplitude_scale_max if spread is None else spread
        return seed_swarm(pose, p, self.amplitudes, spread, rng, self.model, predicted)

    def _roi(self, obs: Observation, keypoints: np.ndarray) -> Roi:
        """The box of the swarm's first pose (the previous pose, or the start pose) projected, joined
        with the blob's box so no observed hand pixel lies outside, padded (FORTH: 10 %)."""
        pts = [self.intrinsics.project(keypoints[keypoints[:, 2] > 0.05])]
        if obs.bbox is not None:
            x0, y0, x1, y1 = obs.bbox
            pts.append(np.array([[x0, y0], [x1 - 1, y1 - 1]], dtype=np.float64))
        tw, th = self.tile
        return Roi.around(np.vstack(pts), self.cfg.render.roi_padding, self.size, aspect=tw / th)

    def _optimise(self, initial: np.ndarray, obs: Observation,
                  rng: np.random.Generator, generations: int | None = None) -> Swarm:
        roi = self._roi(obs, self.model.forward(initial[0]).keypoints[0])
        self.evaluator.set_observation(self.objective.prepare(obs.depth_mm, obs.mask, roi, self.tile))

        def score(poses):
            energies = self.evaluator.energies(poses)
            return self.objective.score(energies), energies

        return self.pso.run(initial, score, rng, generations)

    def _lost(self, swarm: Swarm, obs: Observation) -> bool:
        centre = self.hand_centre(self.model.forward(swarm.best).keypoints[0])
        return track_lost(swarm.best_score, centre, obs.centroid_m, self.cfg.tracking)

    # -- (re-)initialisation from the blob --
    def blob_poses(self, obs: Observation) -> list[np.ndarray]:
        """Open-palm poses (23,) placed at the blob (:func:`~handtrack_cli.track.policies.blob_poses`)."""
        return blob_poses(obs.mask, obs.centroid_m, self._template, self._template_centre)

    def _initialise(self, obs: Observation, rng: np.random.Generator) -> Swarm:
        """Start afresh at the blob when place_at_blob (else at the fixed open-palm pose)."""
        ic = self.cfg.init
        starts = self.blob_poses(obs) if ic.place_at_blob else [named_pose("open-palm")]
        best = None
        for start in starts:
            initial = self._seed_swarm(start, rng, particles=ic.particles, spread=ic.spread)
            swarm = self._optimise(initial, obs, rng, generations=ic.generations)
            if best is None or swarm.best_score < best.best_score:
                best = swarm
        return best

    def close(self) -> None:
        self.evaluator.close()

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def bad_frame_result(index: int, load_s: float = 0.0) -> FrameResult:
    """The row of a frame whose files could not be read (status 3)."""
    return FrameResult.empty(index, STATUS_BAD_FRAME, {"load": load_s, "total": load_s})


def _append_whole(writer: PosesWriter, row: PoseRow) -> None:
    """``writer.append(row)`` with Ctrl-C held back until every dataset has the row.

    A KeyboardInterrupt between two datasets would leave a partial row (which
    ``read_poses`` drops and ``--resume`` overwrites, but its work is lost). SIGINT
    received meanwhile is passed to the previous handler once the row is
    written (in the main thread only, where Python runs signal handlers).
    """
    if threading.current_thread() is not threading.main_thread():
        writer.append(row)
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(frame))
    try:
        writer.append(row)
    finally:
        signal.signal(signal.SIGINT, previous)
    if received and callable(previous):
        previous(signal.SIGINT, received[0])


def resume_point(done: Poses) -> tuple[np.ndarray | None, np.ndarray | None, int | None]:
    """Where ``track --resume`` continues rows already written: (the last pose, the one before it,
    the last frame index), the poses (23,) None where that row was not tracked (a pose is carried only
    from a tracked or re-initialised row, the one before only into a tracked row)."""
    if not len(done):
        return None, None, None
    carried = (STATUS_TRACKED, STATUS_REINITIALISED)
    last = done.poses[-1] if done.status[-1] in carried else None
    before = None
    if len(done) > 1 and done.status[-2] in carried and done.status[-1] == STATUS_TRACKED:
        before = done.poses[-2]
    return last, before, int(done.frame_index[-1])


def track_session(session: Session, cfg: Config, frames, writer: PosesWriter | None = None,
                  skin_model: SkinModel | None = None, resume: tuple | None = None, save_swarm: bool = False,
                  progress=None, on_bad_frame=None, tracker: "Tracker | None" = None) -> list[FrameResult]:
    """Track ``frames`` (indices, in order) of ``session``; each row goes to ``writer`` as it is made.

    ``resume`` = (pose, pose_before) of the rows already written (see
    :meth:`Tracker.resume_from`). ``progress`` wraps the frame iterator
    (tqdm); ``on_bad_frame(BadFrame)`` is told of unreadable frames. Returns
    the results (also when interrupted: what was done is already written).
    """
    own = tracker is None
    tracker = tracker or Tracker(cfg, session.size, session.intrinsics, skin_model=skin_model)
    results: list[FrameResult] = []
    try:
        tracker.resume_from(*(resume or (None, None)))
        it = progress(frames) if progress else frames
        for i in it:
            t_load = time.perf_counter()
            item = next(iter(session.frames([i])))
            load_s = time.perf_counter() - t_load
            if isinstance(item, BadFrame):
                tracker.resume_from(None)
                result = bad_frame_result(i, load_s)
                if on_bad_frame:
                    on_bad_frame(item)
            else:
                result = tracker.track(item, load_s)
            if writer is not None:
                _append_whole(writer, PoseRow(result.frame_index, result.pose, result.keypoints, result.score,
                                              result.energy, result.status, result.timing,
                                              result.swarm_hypotheses if save_swarm else None,
                                              result.swarm_scores if save_swarm else None))
            results.append(result)
    finally:
        if own:
            tracker.close()
    return results
