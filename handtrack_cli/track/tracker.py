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
carried to the next frame is rounded to float32 (what ``poses.h5`` stores), and
``poses.h5`` stores the adapted skin colour after every frame, so a resumed run
gives exactly the rows of an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing as mp
import signal
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..camera import Intrinsics, Roi
from ..config import Config
from ..interrupts import DeferredInterrupts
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
from ..landmarks import FrameLandmarks, LandmarkStage, ScaleEstimate, landmark_energy
from ..model.hand import HandModel
from ..observe.segment import Observation, Segmenter
from ..observe.skin_model import SkinModel
from ..pose import FINGER_ANGLES, N_KEYPOINTS, N_POSE, QUAT, finger_curl, named_pose, project_to_pose_space
from ..render.depth import DepthRenderer
from ..render.platforms import RenderError
from ..threads import BlasThreads
from ..timing import StageTimer
from .objective import Objective, TiledObservation, penalty
from .policies import (
    blob_poses,
    cut_at_landmarks,
    cut_forearm,
    far_from_landmarks,
    forearm_margin,
    orientation_poses,
    predict_pose,
    reach_blob_end,
    score_jumped,
    seed_swarm,
    track_lost,
)
from .pso import PSO, Swarm, disturbance_amplitudes, disturbed_copies

log = logging.getLogger(__name__)

#: Scores F of the last tracked frames the loss test by a score jump compares against (and a resumed run reads
#: back from the rows written).
RECENT_SCORES = 10
#: poses.h5's timing/<stage> datasets; ``backward``: the frame's second search in a backward pass
#: (``tracking.backward_frames``), its stages not counted in the others; ``total`` includes it.
STAGES = ("load", "preprocess", "skin", "isolate", "landmarks", "kinematics", "render", "objective", "optimise",
          "backward", "total")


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
    landmarks_uv: np.ndarray | None = None  # (21, 2) the landmark network's answer, pixels (None: it did not run)
    landmarks_presence: float = float("nan")
    skin_state: tuple | None = None  # the adapted skin colour after this frame (AdaptiveSkin.moments; None: none)

    @classmethod
    def empty(cls, frame_index: int, status: int, timing: dict[str, float] | None = None) -> "FrameResult":
        return cls(frame_index, np.full(N_POSE, np.nan, np.float32), np.full((N_KEYPOINTS, 3), np.nan, np.float32),
                   float("nan"), np.full(3, np.nan, np.float32), status, dict(timing or {}))


# ---------------------------------------------------------------------------
# Hypothesis evaluation, optionally split over worker processes
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Sighting:
    """What the tracker saw of one frame before its search (:meth:`Tracker.sight`): ``observation`` the
    frame's :class:`Observation` as isolated (before the forearm cut, which depends on the previous pose),
    ``landmarks`` the network's answer (None: no landmark stage, or no hand found), ``colour`` whether the
    frame had colour; ``timing`` the seconds of its stages (load, preprocess, skin, isolate; landmarks: the
    network, not the inverse kinematics); ``skin_state`` the adapted skin colour after it
    (:meth:`Tracker.skin_state`). A backward pass (:meth:`Tracker.track_backward`) searches these again
    rather than observing the frames twice; holding one costs about 2 MB at 640x480 (the S_O, D_O, skin
    and candidate images)."""

    frame_index: int
    observation: Observation
    landmarks: FrameLandmarks | None
    colour: bool
    timing: dict = field(default_factory=dict, compare=False)
    skin_state: tuple | None = field(default=None, compare=False)


def _worker_main(conn, renderer: DepthRenderer, objective: Objective, blas_threads: int = 0) -> None:
    """A render worker: scores its share of every generation (spawned process; its BLAS held at
    ``blas_threads``, :class:`~handtrack_cli.threads.BlasThreads`)."""
    BlasThreads(blas_threads)  # for the process's life
    # a terminal's Ctrl-C reaches the whole process group: the parent finishes its frame (interrupts.py) and
    # closes this worker then, so it must not die under the parent's search (SIGTERM still ends it)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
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
    each), so both cores render; ``blas_threads``: their BLAS threads (0: as the library starts).
    Accumulates per-stage seconds in ``clock``.
    """

    def __init__(self, model: HandModel, renderer: DepthRenderer, objective: Objective, workers: int = 1,
                 blas_threads: int = 0):
        self.model, self.renderer, self.objective = model, renderer, objective
        self.clock = StageTimer(("kinematics", "render", "objective"))
        self.obs: TiledObservation | None = None
        self.keypoints: np.ndarray | None = None  # (P, 21, 3) m of the last energies() call
        self._conns, self._procs = [], []
        ctx = mp.get_context("spawn")
        for _ in range(max(0, workers - 1)):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker_main, args=(child, renderer, objective, blas_threads), daemon=True)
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
            kin = self.model.forward(poses)
            self.keypoints = kin.keypoints  # for terms beyond the rendered ones (the landmark term)
            transforms = kin.primitive_transforms.astype(np.float32)
        with clock("render"):  # this process's own pass
            own = transforms
            if self._conns:  # the workers' shares first, so they render while this process does
                parts = np.array_split(np.arange(len(poses)), len(self._conns) + 1)
                for conn, idx in zip(self._conns, parts[1:]):
                    conn.send(("evaluate", transforms[idx]))
                own = transforms[parts[0]]
            depth = self.renderer.render_tiles(own, self.obs.roi)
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
    :meth:`close`. Until then the process's BLAS runs ``tracking.blas_threads``
    threads (:class:`~handtrack_cli.threads.BlasThreads`).
    """

    def __init__(self, cfg: Config, size: tuple[int, int], intrinsics: Intrinsics,
                 skin_model: SkinModel | None = None, model: HandModel | None = None):
        self.cfg = cfg
        self.size, self.intrinsics = size, intrinsics
        self.model = model or HandModel.from_config(cfg.hand)
        lc = cfg.landmarks
        # beyond the thesis (issue 16): the landmark network; None = the thesis's tracker, unchanged
        self.landmarks = LandmarkStage(lc, intrinsics) if lc.enabled else None
        self.handedness_known = cfg.hand.handedness != "auto" or self.landmarks is None or model is not None
        self.scale_known = not cfg.hand.estimate_scale or self.landmarks is None or model is not None
        self.scale_estimate = ScaleEstimate(frames=lc.scale_frames)
        self._refine_scale_pending = False  # the landmarks' scale just became final: the depth refines it
        self.hand_estimate: dict = {}  # what was learned about the hand from the data (poses.h5 attribute)
        self.hand_changed = False  # set when the model changed; the caller records it and clears the flag
        self._recent_f: deque = deque(maxlen=RECENT_SCORES)  # F of the last tracked frames (loss by a score jump)
        self.skin_model = skin_model or SkinModel.from_config(cfg.skin)
        self.segmenter = Segmenter.from_config(cfg, self.skin_model)
        self.objective = Objective(cfg.objective, (cfg.segment.depth_min_m, cfg.segment.depth_max_m))
        self.tile = (cfg.render.tile_width, cfg.render.tile_height)
        max_tiles = -(-max(cfg.pso.particles, cfg.init.particles) // max(1, cfg.tracking.workers))
        renderer = DepthRenderer.from_config(self.model, cfg.render, size[0], size[1], intrinsics,
                                             max_tiles=max_tiles)
        self.evaluator = Evaluator(self.model, renderer, self.objective, workers=cfg.tracking.workers,
                                   blas_threads=cfg.tracking.blas_threads)
        self._tiled_for: tuple[Observation, Roi] | None = None  # what the evaluator's tiles were made from
        self.last_observation: Observation | None = None  # what the last frame's swarm fitted (None: no hand)
        self.last_sighting: Sighting | None = None  # what was seen of the last frame before its search
        self.pso = PSO(cfg.pso, self.model.lower, self.model.upper, self.model)
        self.amplitudes = disturbance_amplitudes(cfg.init)
        self.previous: np.ndarray | None = None  # (23,) float32-rounded pose of the last tracked frame
        self.before: np.ndarray | None = None  # (23,) the one before it, when tracked too
        self._template = named_pose("open-palm", (0.0, 0.0, 0.0))  # fig. 3.10, wrist at the origin
        self._template_centre = self.hand_centre(self.model.forward(self._template).keypoints[0])
        # numpy's idle BLAS threads would spin on the cores the renderer and the network need (threads.py)
        self._blas = BlasThreads(cfg.tracking.blas_threads)

    # -- the hand model learned from the data (handedness, scale) --
    def set_hand(self, hand_scale: float | None = None, handedness: str | None = None) -> None:
        """Rebuild the hand model with another ``hand_scale`` and/or ``handedness`` (the renderer's
        primitives do not change: only the transforms it is sent do)."""
        hc = dataclasses.replace(self.cfg.hand, hand_scale=float(hand_scale or self.model.hand_scale),
                                 handedness=handedness or self.model.handedness)
        self.model = HandModel.from_config(hc)
        self.evaluator.model = self.model
        self.pso.model = self.model
        self._template_centre = self.hand_centre(self.model.forward(self._template).keypoints[0])
        self.hand_changed = True

    def restore_hand(self, estimate: dict, last_frame: int) -> None:
        """Learn the hand as an earlier run had learned it after frame ``last_frame``: replays its
        poses.h5 ``hand_estimate`` (the handedness and the frame it was decided on, the per-frame scale
        estimates) up to that frame, so a resumed run goes on exactly as an uninterrupted one."""
        side, decided = estimate.get("handedness"), estimate.get("handedness_frame")
        if not self.handedness_known and side in ("right", "left") and decided is not None \
                and decided <= last_frame:
            if "handedness_votes" in estimate:  # decided by the depth fits' votes (no colour)
                self.hand_estimate["handedness_votes"] = [v for v in estimate["handedness_votes"] if v[0] <= decided]
            self._decide_handedness(side, float(estimate.get("right_score", 0.5)), int(decided))
        elif not self.handedness_known:  # a decision by depth fits still open: its votes so far
            for frame, vote in estimate.get("handedness_votes", []):
                if frame <= last_frame:
                    self._vote_handedness(int(frame), vote)
        if not self.scale_known:
            for frame, value in estimate.get("scale_history", []):
                if frame <= last_frame:
                    self._add_scale(int(frame), float(value))
        refined = estimate.get("scale_refined")
        if self._refine_scale_pending and refined is not None and refined[0] <= last_frame:
            self._refine_scale_pending = False
            self.hand_estimate.update(hand_scale=float(refined[1]), scale_refined=refined,
                                      scale_landmarks=estimate.get("scale_landmarks"))
            self.set_hand(hand_scale=float(refined[1]))
        self.hand_changed = False

    def hand_attributes(self) -> dict[str, str]:
        """The poses.h5 attributes of the hand as now known: ``hand_model`` (the model's JSON) and
        ``hand_estimate`` (JSON: what was learned from the data: handedness, right_score, hand_scale,
        scale_frames)."""
        return {"hand_model": json.dumps(self.model.to_dict()), "hand_estimate": json.dumps(self.hand_estimate)}

    def _learn_hand(self, flm: FrameLandmarks, frame_index: int) -> None:
        """Handedness from the first confident landmarks; the scale from the first scale_frames fits."""
        fits = {}  # side -> the scale-fitted IK of that side's model (the depth fits' vote)
        if not self.handedness_known:
            if not flm.from_depth:
                self._decide_handedness("right" if flm.right >= 0.5 else "left", float(flm.right), frame_index)
            elif flm.liftable and self.cfg.landmarks.depth_handedness_frames > 0:
                fits = self._depth_fits(flm)
                self._vote_handedness(frame_index, "right" if fits["right"][2][0] <= fits["left"][2][0] else "left")
        if not self.scale_known and flm.liftable:
            # the vote fitted the model of either side as set_hand builds it: the model's own fit is that one
            poses, scales, rms = fits.get(self.model.handedness) or self.landmarks.initial_poses(
                self.model, flm, fit_scale=True)
            value = self.model.hand_scale * float(scales[0])
            # curled fingers' landmarks read the hand small: only an open enough hand counts, by the fit and
            # by the last tracked pose (a fit may trade the curl for a smaller hand)
            curls = [poses[0]] + ([] if self.previous is None else [self.previous])
            open_enough = bool(np.all(finger_curl(np.stack(curls)) <= self.cfg.landmarks.scale_max_curl))
            if open_enough and self.scale_estimate.accepts(value, float(rms[0])):
                self._add_scale(frame_index, value)

    def _depth_fits(self, flm: FrameLandmarks) -> dict[str, tuple]:
        """The lifted landmarks of a frame without colour fitted (scale too: :meth:`LandmarkStage.initial_poses`)
        by the right and by the left model at the model's scale; the lower RMS (``[2][0]``) is the frame's vote."""
        return {side: self.landmarks.initial_poses(
                    self.model if side == self.model.handedness else HandModel.from_config(
                        dataclasses.replace(self.cfg.hand, hand_scale=self.model.hand_scale, handedness=side)),
                    flm, fit_scale=True)
                for side in ("right", "left")}

    def _vote_handedness(self, frame_index: int, side: str) -> None:
        """One frame's vote for the side (frames without colour); the majority of
        ``landmarks.depth_handedness_frames`` votes decides, recorded with the votes in ``hand_estimate``."""
        votes = self.hand_estimate.setdefault("handedness_votes", [])
        votes.append([frame_index, side])
        if len(votes) >= self.cfg.landmarks.depth_handedness_frames:
            right = sum(v[1] == "right" for v in votes) / len(votes)
            self._decide_handedness("right" if right >= 0.5 else "left", right, frame_index)  # a tie: right
        self.hand_changed = True

    def _decide_handedness(self, side: str, right_score: float, frame_index: int) -> None:
        self.hand_estimate.update(handedness=side, right_score=right_score, handedness_frame=frame_index)
        self.handedness_known = True
        if side != self.model.handedness:
            self.set_hand(handedness=side)
        self.hand_changed = True

    def _add_scale(self, frame_index: int, value: float) -> None:
        """One frame's scale estimate: the model takes the median so far when it moved by > 0.5 %."""
        self.scale_estimate.add(value, 0.0)
        median = self.scale_estimate.value
        history = self.hand_estimate.setdefault("scale_history", [])
        history.append([frame_index, value])
        self.hand_estimate.update(hand_scale=median, scale_frames=len(history))
        if abs(median - self.model.hand_scale) > 0.005 * median:
            self.set_hand(hand_scale=median)
        self.hand_changed = True
        self.scale_known = self.scale_estimate.final
        self._refine_scale_pending = self.scale_known and self.cfg.landmarks.scale_refine_range > 0

    # -- state carried between frames --
    def resume_from(self, pose: np.ndarray | None, before: np.ndarray | None = None,
                    recent_scores=(), skin_state: tuple | None = None) -> None:
        """Continue after a frame whose stored pose (23,) was ``pose`` and the one before it
        ``before`` (None/NaN: not tracked); ``recent_scores``: the scores F of the tracked rows since
        the last untracked one (the loss test by a score jump compares against them); ``skin_state``: the
        adapted skin colour after that frame (:meth:`skin_state`, as ``poses.h5`` stores it; None: the skin
        goes on as it is)."""
        def valid(p):
            p = None if p is None else np.asarray(p, dtype=np.float32)
            return None if p is None or not np.isfinite(p).all() else p
        self.previous = valid(pose)
        self.before = valid(before) if self.previous is not None else None
        self.last_observation = self.last_sighting = None
        self._recent_f.clear()
        if self.landmarks is not None:
            self.landmarks.reset()
        if self.previous is not None:
            self._recent_f.extend(float(f) for f in recent_scores)
        if skin_state is not None:
            self.segmenter.adaptive.restore(*skin_state)

    def skin_state(self) -> tuple | None:
        """The session's adapted skin colour now: (updates, (U, V) mean (2,), second moment (2, 2)) of
        :meth:`~handtrack_cli.observe.skin_adapt.AdaptiveSkin.moments`; None when the skin does not adapt
        (``adapt.enabled`` false)."""
        return self.segmenter.adaptive.moments() if self.cfg.adapt.enabled else None

    def hand_centre(self, keypoints: np.ndarray) -> np.ndarray:
        """(3,) the centre of a hand's keypoints (21, 3), metres."""
        return keypoints.mean(axis=0)

    def _forearm_margin(self, colour: bool) -> float:
        """Where the forearm cut lies from the previous pose's wrist, metres (``cut_forearm``'s margin), for a
        frame with or without ``colour``: ``forearm_cut_depth_only_m`` where the landmark network cannot see
        the frame (no colour, and no depth picture: ``landmarks.depth_picture`` or ``landmarks.enabled``
        off), else the margin that follows the previous pose's curl."""
        tc = self.cfg.tracking
        if not colour and not (self.landmarks is not None and self.cfg.landmarks.depth_picture):
            return tc.forearm_cut_depth_only_m
        return forearm_margin(float(finger_curl(self.previous)), tc.forearm_cut_m, tc.forearm_cut_fist_m)

    def track(self, frame: Frame, load_s: float = 0.0) -> FrameResult:
        """Estimate the pose of ``frame``; never raises for a frame without a hand. What was seen of the
        frame before its search is left in ``last_sighting`` (None: no hand found). The result carries the
        adapted skin colour after the frame (``skin_state``). The same as :meth:`sight` from the previous
        pose, :meth:`learn` and :meth:`search`."""
        t_start = time.perf_counter()
        sight = self.sight(frame, load_s)
        self.learn(sight)
        return self.search(sight, t_start)

    def sight(self, frame: Frame, load_s: float = 0.0) -> Sighting:
        """What is seen of ``frame`` before its search, from the previous frame's pose: :meth:`isolate`, then
        :meth:`find_landmarks`."""
        return self.find_landmarks(frame, self.isolate(frame, load_s, self.previous, self.model))

    def isolate(self, frame: Frame, load_s: float, previous: np.ndarray | None, model: HandModel) -> Sighting:
        """The hand of ``frame`` isolated (:class:`~handtrack_cli.observe.Segmenter`) around the pose ``previous``
        (23,) (None: none) of ``model``, without landmarks. It touches only the segmenter's own state (the
        adapted skin colour), so with ``tracking.lookahead`` it runs in a second thread, in frame order,
        while the frame before is searched."""
        prev_kp = None if previous is None else model.forward(previous).keypoints[0]
        obs = self.segmenter.observe(frame, self.intrinsics, None if prev_kp is None else self.hand_centre(prev_kp),
                                     None if previous is None else float(finger_curl(previous)))
        return Sighting(frame.index, obs, None, frame.rgb is not None, {"load": load_s, **obs.timing},
                        self.skin_state())

    def find_landmarks(self, frame: Frame, sight: Sighting) -> Sighting:
        """``sight`` (:meth:`isolate` of ``frame``) with the landmark network's answer on a crop from the
        previous frame's pose (its projected keypoints: stored in poses.h5, so a resumed run crops as an
        uninterrupted one; without one, from the blob)."""
        if self.landmarks is None:
            return sight
        if not sight.observation.hand_found:
            self.landmarks.reset()
            return sight
        t_landmarks = time.perf_counter()
        prev_kp = self._previous_keypoints()
        hint = None if prev_kp is None else self.intrinsics.project(prev_kp)
        flm = self.landmarks.observe(frame.rgb, frame.depth, sight.observation.mask, self.model.hand_length_m(), hint)
        return dataclasses.replace(sight, landmarks=flm,
                                   timing={**sight.timing, "landmarks": time.perf_counter() - t_landmarks})

    @property
    def refining_scale(self) -> bool:
        """Whether the next forward search refines the hand's scale by the depth (and may change the model)."""
        return self._refine_scale_pending

    def learn(self, sight: Sighting) -> None:
        """What a frame's confident landmarks tell of the hand (handedness, scale: :meth:`_learn_hand`);
        it may change the model (``hand_changed``)."""
        if sight.landmarks is not None and sight.landmarks.found:
            self._learn_hand(sight.landmarks, sight.frame_index)

    def search(self, sight: Sighting, t_start: float | None = None) -> FrameResult:
        """The pose of the frame seen in ``sight`` (:meth:`sight`, after :meth:`learn`), searched from the
        previous pose; ``t_start``: when the frame's work began (its ``total`` time; default now)."""
        t_start = time.perf_counter() if t_start is None else t_start
        self.evaluator.clock.reset()
        timing = dict(sight.timing)
        self.last_observation = self.last_sighting = None
        if not sight.observation.hand_found:
            self.previous = self.before = None
            if self.landmarks is not None:
                self._recent_f.clear()
            timing["total"] = time.perf_counter() - t_start + timing.get("load", 0.0)
            result = FrameResult.empty(sight.frame_index, STATUS_NO_HAND, timing)
        else:
            if self.landmarks is not None:
                self.landmarks.clock.reset()
            self.last_sighting = sight
            result = self._search(sight, self._previous_keypoints(), timing, t_start)
        result.skin_state = sight.skin_state
        return result

    def track_backward(self, sightings: list[Sighting], forward: list[FrameResult], anchor: np.ndarray,
                       between=None) -> list[tuple[FrameResult, Observation | None]]:
        """Search the frames of ``sightings`` (in time order; what the forward pass saw of them) again from
        the last to the first, starting from ``anchor`` (23,) the pose of the frame after them; ``forward``
        their results of the forward pass, whose pose is a particle of each backward search (so the backward
        row is never worse by the search's own energy). The frames are not observed again: each search
        fits the forward pass's S_O (cut at the backward pass's own previous wrist) and landmarks.
        Returns per frame, in time order, the row kept (the backward search's; the forward row where the
        backward search gave no pose) and the S_O it fitted, with the forward pass's stage times, the backward
        search's time as ``backward`` and both in ``total``. The forward pass's state (previous poses, landmarks,
        recent scores) is left as it was; nothing is learned about the hand (handedness, scale, skin colour)
        from these frames again: the forward pass goes on as if this had not run (a resumed run does too:
        :func:`resumable_rows`). ``between()`` is called before each search (``track_session``: where Ctrl-C
        lands, so it need not wait for the whole pass; the state is restored all the same)."""
        saved = (self.previous, self.before, self.last_observation, self.last_sighting, list(self._recent_f),
                 None if self.landmarks is None else self.landmarks.previous_uv)
        out: list[tuple[FrameResult, Observation | None]] = []
        try:
            self.resume_from(anchor)
            for sight, row in zip(sightings[::-1], forward[::-1]):  # every held row has a pose
                if between is not None:
                    between()
                t_start = time.perf_counter()
                self.evaluator.clock.reset()
                if self.landmarks is not None:
                    self.landmarks.clock.reset()
                back = self._search(sight, self._previous_keypoints(), {}, t_start, forward_pose=row.pose)
                spent = back.timing["total"]
                timing = {**row.timing, "backward": spent, "total": row.timing.get("total", 0.0) + spent}
                if np.isfinite(back.pose).all():  # (the skin colour after the frame is the forward pass's)
                    out.append((dataclasses.replace(back, status=row.status, timing=timing,
                                                    skin_state=row.skin_state), self.last_observation))
                else:
                    out.append((dataclasses.replace(row, timing=timing), None))
        finally:
            self.previous, self.before, self.last_observation, self.last_sighting = saved[:4]
            self._recent_f.clear()
            self._recent_f.extend(saved[4])
            if self.landmarks is not None:
                self.landmarks.previous_uv = saved[5]
        return out[::-1]

    def _previous_keypoints(self) -> np.ndarray | None:
        """(21, 3) the previous pose's keypoints with the current model, metres, or None."""
        return None if self.previous is None else self.model.forward(self.previous).keypoints[0]

    def _search(self, sight: Sighting, prev_kp: np.ndarray | None, timing: dict, t_start: float,
                forward_pose: np.ndarray | None = None) -> FrameResult:
        """The swarm's search of one frame from what was seen of it; ``prev_kp`` the previous pose's
        keypoints (:meth:`_previous_keypoints`), ``timing`` the frame's stage times so far, ``t_start``
        when the frame began; ``forward_pose`` (23,): a backward pass (:meth:`track_backward`), with that
        pose in the swarm and no learning of the hand."""
        backward = forward_pose is not None
        ev = self.evaluator
        obs, flm = sight.observation, sight.landmarks
        if prev_kp is not None and self.cfg.tracking.forearm_cut:
            obs = cut_forearm(obs, prev_kp, self.intrinsics, self._forearm_margin(sight.colour))
        elif prev_kp is None:
            obs = cut_at_landmarks(obs, flm, self.intrinsics, self.cfg.tracking)
        self.last_observation = obs
        rng = np.random.default_rng([self.cfg.pso.seed, sight.frame_index] + ([1] if backward else []))
        t_opt = time.perf_counter()
        status = STATUS_TRACKED
        fit = None  # the landmarks' own pose of this frame, when they were fitted
        if self.previous is None:
            swarm = self._initialise(obs, rng, flm)
            status = STATUS_REINITIALISED
        else:
            initial = self._seed_swarm(self.previous, rng, predicted=self._predict())
            if backward and len(initial) > 3:
                initial[-2] = forward_pose
            generations = (self.cfg.tracking.backward_generations or None) if backward else None
            score_poses = self._scorer(initial[0], obs, flm)
            scored = None
            if self.cfg.landmarks.track_fit and flm is not None and flm.liftable and len(initial) > 2:
                # the landmarks' own answer joins the swarm, so a drifted fit can jump back in one frame, when
                # the depth prefers it to the last pose (F without E_lm): confident but wrong landmarks (a
                # ball read as the thumb) must not carry the swarm off the hand. It is scored in the initial
                # swarm's pass (tiles are independent: the same numbers as a pass of its own).
                fit = project_to_pose_space(self.landmarks.tracking_pose(self.model, flm, self.previous), self.model)
                scores, energies = score_poses(np.vstack([initial, fit[None]]))
                depth = self.objective.score(energies)
                if depth[-1] < depth[0]:
                    initial[-1] = fit
                    scores, energies = np.delete(scores, -2), np.delete(energies, -2, axis=0)
                scored = (scores[:len(initial)], energies[:len(initial)])
            swarm = self.pso.run(initial, score_poses, rng, generations, initial_scored=scored)
            if fit is not None and self.cfg.landmarks.finger_swap:
                swarm = self._swap_fingers(swarm, fit, obs, flm)
            if self._lost(swarm, obs, flm):
                retry = self._initialise(obs, rng, flm)
                # the depth decides (F, without the landmark term): landmarks that are wrong but confident
                # (an edge-on hand) must not pull a good fit away from the depth
                if self._depth_score(retry) < self._depth_score(swarm):
                    swarm, status = retry, STATUS_REINITIALISED
            elif not backward and self._probe_due(swarm, obs, sight.frame_index, flm):
                probe = self._initialise_from_orientations(obs, rng)
                # judged by the frame's whole objective (F + lambda_4 E_lm with landmarks): a face in S_O can
                # give a pose on it a lower F, but not one near the landmarks
                scores, _ = self._scorer(swarm.best, obs, flm)(np.vstack([swarm.best, probe.best]))
                if scores[1] < scores[0]:
                    log.debug("frame %d: the blob's orientations scored %.3f against the track's %.3f",
                              sight.frame_index, scores[1], scores[0])
                    swarm, status = probe, STATUS_REINITIALISED
        if self._refine_scale_pending and not backward:
            swarm = self._refine_scale(swarm, obs, rng, flm, sight.frame_index)
        pose = swarm.best.astype(np.float32)
        kp = self.model.forward(pose.astype(np.float64)).keypoints[0]
        energy = swarm.best_detail  # as the search scored the chosen hypothesis
        score = self._depth_score(swarm)  # the row's score is F (formats.md 2), without lambda_4 E_lm
        self.before = self.previous if status == STATUS_TRACKED else None
        self.previous = pose
        elapsed = time.perf_counter() - t_opt
        timing.update(ev.clock.seconds)
        inside = ev.clock.total()
        if self.landmarks is not None:
            self._recent_f.append(float(np.float32(score)))  # as poses.h5 stores it (for --resume)
            ik = self.landmarks.clock.seconds["ik"]
            timing["landmarks"] = timing.get("landmarks", 0.0) + ik  # the network (:meth:`sight`) and the IK
            inside += ik  # the inverse kinematics ran inside the optimisation's clock
        timing["optimise"] = max(0.0, elapsed - inside)
        timing["total"] = time.perf_counter() - t_start + timing.get("load", 0.0)
        # the last generation, best first; an initialisation search's larger swarm is cut to p particles
        keep = np.argsort(swarm.scores, kind="stable")[:self.cfg.pso.particles]
        return FrameResult(sight.frame_index, pose, kp.astype(np.float32), score, energy.astype(np.float32), status,
                           timing, swarm.positions[keep].astype(np.float32), swarm.scores[keep].astype(np.float32),
                           None if flm is None else flm.uv.astype(np.float32),
                           float("nan") if flm is None else float(flm.presence))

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
                  rng: np.random.Generator, generations: int | None = None,
                  flm: FrameLandmarks | None = None) -> Swarm:
        return self.pso.run(initial, self._scorer(initial[0], obs, flm), rng, generations)

    def _scorer(self, anchor: np.ndarray, obs: Observation, flm: FrameLandmarks | None = None):
        """The frame's objective, F (+ lambda_4 E_lm with landmarks ``flm``), as a function of poses (P, 23) ->
        (scores (P,), energies (P, 3)), on the tiles of the box around ``anchor`` (23,)'s keypoints."""
        roi = self._roi(obs, self.model.forward(anchor).keypoints[0])
        if self._tiled_for is None or self._tiled_for[0] is not obs or self._tiled_for[1] != roi:
            # a search on the same observation and box as the last one (the frame's search after the check
            # of the landmarks' fit) reuses its tiles, and the workers keep theirs
            self.evaluator.set_observation(self.objective.prepare(obs.depth_mm, obs.mask, roi, self.tile))
            self._tiled_for = (obs, roi)
        oc = self.cfg.objective
        lam = oc.lambda4_depth if flm is not None and flm.from_depth else oc.lambda4
        with_landmarks = flm is not None and flm.found and lam > 0

        def score(poses):
            energies = self.evaluator.energies(poses)
            f = self.objective.score(energies)
            if with_landmarks:  # F + lambda_4 E_lm (beyond the thesis)
                f = f + lam * landmark_energy(self.evaluator.keypoints, self.intrinsics, flm.uv, flm.weights,
                                              flm.hand_size_px, oc.landmark_cap, oc.landmark_tolerance)
            return f, energies

        return score

    def _swap_fingers(self, swarm: Swarm, fit: np.ndarray, obs: Observation, flm: FrameLandmarks) -> Swarm:
        """The swarm with its best pose's fingers taken from ``fit`` (23,), the landmarks' fit of the frame
        (with ``landmarks.finger_fit``: from the landmarks fitted on the best pose's own palm instead),
        where the depth prefers them (F, without the landmark term, as for the fit particle: confident but
        wrong landmarks must not pull a finger off the depth): each finger tried alone in one pass beside the
        best pose as it is (so all are scored on the same tiles), then, when several were preferred, all of
        those at once against the best single one. The search moves whole poses, so a fit with the right
        index finger and a wrong middle one never wins against a track with the opposite; finger by finger
        it can. The swarm's particles are left as they are."""
        best = swarm.best
        if self.cfg.landmarks.finger_fit:
            fit = project_to_pose_space(self.landmarks.fingers_on_palm(self.model, flm, best), self.model)
        trials = np.repeat(best[None], 1 + len(FINGER_ANGLES), axis=0)
        for i, angles in enumerate(FINGER_ANGLES, start=1):
            trials[i, list(angles)] = fit[list(angles)]
        score_poses = self._scorer(best, obs, flm)  # both passes on the same tiles
        scores, energies = score_poses(trials)
        depth = self.objective.score(energies)
        preferred = np.flatnonzero(depth[1:] < depth[0]) + 1
        if len(preferred) == 0:
            return swarm
        pick = preferred[np.argmin(depth[preferred])]
        pose, score, detail = trials[pick], scores[pick], energies[pick]
        if len(preferred) > 1:
            together = best.copy()
            for i in preferred:
                together[list(FINGER_ANGLES[i - 1])] = fit[list(FINGER_ANGLES[i - 1])]
            scores, energies = score_poses(np.vstack([pose, together]))
            depth = self.objective.score(energies)
            if depth[1] < depth[0]:
                pose, score, detail = together, scores[1], energies[1]
        return dataclasses.replace(swarm, best=pose.copy(), best_score=float(score), best_detail=np.array(detail))

    def _refine_scale(self, swarm: Swarm, obs: Observation, rng: np.random.Generator,
                      flm: FrameLandmarks | None, frame_index: int) -> Swarm:
        """The landmarks' final scale refined by the depth: for each factor of
        ``landmarks.scale_refine_range`` / ``scale_refine_steps``, a short search from this frame's pose with
        the model at that scale; the model keeps the scale whose search reached the lowest F (without the
        landmark term), and that search's swarm is the frame's result. Recorded in ``hand_estimate``
        (``scale_landmarks``, ``scale_refined`` = [frame, scale]) and replayed on ``--resume``."""
        lc = self.cfg.landmarks
        self._refine_scale_pending = False
        base = self.model.hand_scale
        best, best_scale = swarm, base
        start = swarm.best.astype(np.float32)
        for factor in np.linspace(1.0 - lc.scale_refine_range, 1.0 + lc.scale_refine_range, lc.scale_refine_steps):
            self.set_hand(hand_scale=base * float(factor))
            trial = self._optimise(self._seed_swarm(start, rng), obs, rng, generations=lc.scale_refine_generations,
                                   flm=flm)
            if self._depth_score(trial) < self._depth_score(best):
                best, best_scale = trial, self.model.hand_scale
        self.set_hand(hand_scale=best_scale)
        self.hand_estimate.update(hand_scale=best_scale, scale_landmarks=base,
                                  scale_refined=[int(frame_index), best_scale])
        log.debug("hand scale %.3f from the landmarks, %.3f refined by the depth", base, best_scale)
        return best

    def _depth_score(self, swarm: Swarm) -> float:
        """F of the swarm's best hypothesis (eq. 3.27, without lambda_4 E_lm); without landmarks its score."""
        if self.landmarks is None:
            return swarm.best_score
        return float(self.objective.score(swarm.best_detail[None])[0])

    def _lost(self, swarm: Swarm, obs: Observation, flm: FrameLandmarks | None = None) -> bool:
        """Lost by the thesis-era tests (:func:`track_lost`); with landmarks also when the model's
        keypoints are far from confident landmarks or F jumped against the last frames."""
        kp = self.model.forward(swarm.best).keypoints[0]
        f = self._depth_score(swarm)
        if track_lost(f, self.hand_centre(kp), obs.centroid_m, self.cfg.tracking):
            return True
        if self.landmarks is None:
            return False
        lc = self.cfg.landmarks
        if flm is not None and flm.found and far_from_landmarks(kp, self.intrinsics, flm.uv, flm.weights,
                                                                flm.hand_size_px, lc.loss_distance):
            log.debug("frame lost: the model is far from the landmarks")
            return True
        if score_jumped(f, self._recent_f, lc.loss_score_jump):
            log.debug("frame lost: F %.3f jumped against the last frames' %s", f, list(self._recent_f))
            return True
        return False

    def _probe_due(self, swarm: Swarm, obs: Observation, frame_index: int, flm: FrameLandmarks | None) -> bool:
        """Whether a tracked frame is also searched from the blob's orientations (``landmarks.probe_above``,
        ``probe_every``): its F is high, though no loss test fired, and the network did not find the hand in
        colour (its landmarks hold the fit; those of the shaded depth are weaker). Never for the thesis's
        tracker."""
        lc = self.cfg.landmarks
        if flm is not None and flm.found and not flm.from_depth:
            return False  # the network found the hand in colour, and the model is not far from it (else: lost)
        return (self.landmarks is not None and lc.probe_above > 0 and frame_index % lc.probe_every == 0
                and self.cfg.init.place_at_blob and lc.blob_orientations and obs.centroid_m is not None
                and self._depth_score(swarm) > lc.probe_above)

    # -- (re-)initialisation from the blob --
    def blob_poses(self, obs: Observation) -> list[np.ndarray]:
        """Open-palm poses (23,) placed at the blob (:func:`~handtrack_cli.track.policies.blob_poses`)."""
        return blob_poses(obs.mask, obs.centroid_m, self._template, self._template_centre)

    def _initialise(self, obs: Observation, rng: np.random.Generator, flm: FrameLandmarks | None = None) -> Swarm:
        """Start afresh: from the landmarks (their IK fits) when found; with the landmark stage but no
        landmarks, from many orientations at the blob; else (the thesis's tracker) at the blob when
        place_at_blob, else at the fixed open-palm pose."""
        ic = self.cfg.init
        if self.landmarks is not None:
            if flm is not None and flm.liftable:
                return self._initialise_from_landmarks(obs, rng, flm)
            if ic.place_at_blob and self.cfg.landmarks.blob_orientations:
                return self._initialise_from_orientations(obs, rng)
        starts = self.blob_poses(obs) if ic.place_at_blob else [named_pose("open-palm")]
        best = None
        for start in starts:
            initial = self._seed_swarm(start, rng, particles=ic.particles, spread=ic.spread)
            swarm = self._optimise(initial, obs, rng, generations=ic.generations)
            if best is None or swarm.best_score < best.best_score:
                best = swarm
        return best

    def _initialise_from_landmarks(self, obs: Observation, rng: np.random.Generator,
                                   flm: FrameLandmarks) -> Swarm:
        """One search seeded with the IK fits of the lifted landmarks (best first) and disturbed copies
        of the best fit."""
        ic, lc = self.cfg.init, self.cfg.landmarks
        fits, _, _ = self.landmarks.initial_poses(self.model, flm)
        variants = fits[:max(1, min(lc.init_variants, ic.particles - 1))]
        copies = disturbed_copies(variants[0], ic.particles - len(variants), self.amplitudes, lc.init_spread, rng)
        initial = project_to_pose_space(np.vstack([variants, copies]), self.model)
        return self._optimise(initial, obs, rng, generations=lc.init_generations, flm=flm)

    def orientation_poses(self, obs: Observation) -> list[np.ndarray]:
        """Start poses (23,) at the blob without landmarks (:func:`~handtrack_cli.track.policies.
        orientation_poses`): for each of ``landmarks.blob_articulations``, both directions of its axis x
        ``landmarks.blob_rolls`` evenly spaced rolls about the hand's long axis."""
        out = []
        for name in self.cfg.landmarks.articulations():
            template = named_pose(name, (0.0, 0.0, 0.0))
            template[QUAT] = (0.0, 0.0, 0.0, 1.0)
            template_centre = self.hand_centre(self.model.forward(template).keypoints[0])
            starts = blob_poses(obs.mask, obs.centroid_m, template, template_centre)
            if self.cfg.landmarks.blob_reach_end:
                starts = [reach_blob_end(p, self.model.forward(p).keypoints[0], obs.mask, self.intrinsics)
                          for p in starts]
            centre = self.hand_centre(self.model.forward(starts[0]).keypoints[0])
            out += orientation_poses(starts, centre, self.cfg.landmarks.blob_rolls)
        return out

    def _initialise_from_orientations(self, obs: Observation, rng: np.random.Generator) -> Swarm:
        """A short search (p particles, blob_generations) from each of :meth:`orientation_poses`, then
        the initialisation search (init.particles x init.generations) from each of the ``blob_finalists``
        best of them; the lowest F is kept."""
        ic, lc = self.cfg.init, self.cfg.landmarks
        short = [self._optimise(self._seed_swarm(start, rng, spread=ic.spread), obs, rng,
                                generations=lc.blob_generations) for start in self.orientation_poses(obs)]
        short.sort(key=lambda swarm: swarm.best_score)  # stable: ties keep the orientations' order
        best = short[0]
        for finalist in short[:lc.blob_finalists]:
            initial = self._seed_swarm(finalist.best, rng, particles=ic.particles, spread=lc.init_spread)
            final = self._optimise(initial, obs, rng, generations=ic.generations)
            if final.best_score <= best.best_score:
                best = final
        return best

    def close(self) -> None:
        self.evaluator.close()
        self._blas.restore()

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def bad_frame_result(index: int, load_s: float = 0.0) -> FrameResult:
    """The row of a frame whose files could not be read (status 3)."""
    return FrameResult.empty(index, STATUS_BAD_FRAME, {"load": load_s, "total": load_s})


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


def resumable_rows(done: Poses) -> int:
    """How many of the rows already written a resumed run keeps, so that it goes on exactly as an
    uninterrupted run: the forward pass's state after a row (the last pose and the one before it, the scores
    F of the last :data:`RECENT_SCORES` tracked rows) is read back from the rows, which is exact unless one
    of those rows was changed by a backward pass (``timing/backward`` > 0, ``tracking.backward_frames``).
    Then the rows from that pass's (re-)initialised row on are tracked again (at most the pass's frames and
    :data:`RECENT_SCORES` more), and so on back while that row's own history holds such rows. A pass that
    had not been written (a run killed while it held its rows) left no rows at all."""
    status = done.status
    backward = done.timing.get("backward")
    if backward is None or not len(done):
        return len(done)
    changed = np.asarray(backward) > 0
    keep = len(done)
    while keep > 0:
        untracked = np.flatnonzero(~np.isin(status[:keep], (STATUS_TRACKED, STATUS_REINITIALISED)))
        start = max(int(untracked[-1]) + 1 if len(untracked) else 0, keep - RECENT_SCORES)
        hit = np.flatnonzero(changed[start:keep])
        if not len(hit):
            return keep
        starts = np.flatnonzero(status[:start + int(hit[0]) + 1] == STATUS_REINITIALISED)
        keep = int(starts[-1]) if len(starts) else 0
    return 0


@dataclass(frozen=True)
class ResumePlan:
    """How a resumed run goes on from the rows already written (:func:`plan_resume`).

    ``keep``: the rows it keeps (:func:`resumable_rows`; the rest are tracked again); ``last_frame``: the
    frame index of the last row kept (None: none); ``state``: (pose, pose before, recent scores F, the
    adapted skin colour after the last row kept, or None when the file does not store it, the
    :func:`lookahead_pose`) for :func:`track_session`'s ``resume``; ``learned``: (hand_estimate, last_frame) for
    :meth:`Tracker.restore_hand`, None when no row is kept.
    """

    keep: int
    last_frame: int | None
    state: tuple
    learned: tuple | None


def plan_resume(done: Poses, track_again: bool = True) -> ResumePlan:
    """Where a resumed run continues ``done`` (:func:`resumable_rows`, :func:`resume_point`,
    :func:`resume_extras`); ``track_again`` false keeps every row (no frame is left to track)."""
    keep = resumable_rows(done) if track_again else len(done)
    done = done.head(keep)
    last, before, last_frame = resume_point(done)
    if last_frame is None:
        return ResumePlan(keep, None, (last, before, [], None, None), None)
    recent, estimate = resume_extras(done)
    skin = None if done.skin_updates is None else (int(done.skin_updates[-1]), done.skin_uv_mean[-1],
                                                   done.skin_uv_second_moment[-1])
    return ResumePlan(keep, last_frame, (last, before, recent, skin, lookahead_pose(done)), (estimate, last_frame))


def lookahead_pose(done: Poses) -> np.ndarray | None:
    """With ``tracking.lookahead``, the pose (23,) the frame after the rows ``done`` is isolated around: the one
    carried into the last row's search, i.e. the row before it when tracked or re-initialised and the last
    row is not a bad frame (which forgets the pose before its search); else None."""
    carried = (STATUS_TRACKED, STATUS_REINITIALISED)
    if len(done) < 2 or done.status[-1] == STATUS_BAD_FRAME or done.status[-2] not in carried:
        return None
    return done.poses[-2]


def resume_extras(done: Poses) -> tuple[list[float], dict]:
    """What else a resumed run with landmarks needs from the rows already written (issue 16): the
    scores F of the tracked rows since the last untracked one (the last :data:`RECENT_SCORES`: the loss
    test by a score jump) and the learned hand (the ``hand_estimate`` attribute, for
    :meth:`Tracker.restore_hand`)."""
    tracked = np.isin(done.status, (STATUS_TRACKED, STATUS_REINITIALISED))
    since = len(tracked) - (int(np.flatnonzero(~tracked)[-1]) + 1 if (~tracked).any() else 0)
    recent = [float(x) for x in done.score[len(tracked) - since:][-RECENT_SCORES:]]
    try:
        estimate = json.loads(done.attrs.get("hand_estimate", "") or "{}")
    except ValueError:
        estimate = {}
    return recent, estimate if isinstance(estimate, dict) else {}


def track_session(session: Session, cfg: Config, frames, writer: PosesWriter | None = None,
                  skin_model: SkinModel | None = None, resume: tuple | None = None, save_swarm: bool = False,
                  progress=None, on_bad_frame=None, tracker: "Tracker | None" = None,
                  on_result=None) -> list[FrameResult]:
    """Track ``frames`` (indices, in order) of ``session``; each row goes to ``writer`` as it is made.

    ``resume`` = (pose, pose before, recent scores F, skin state, look-ahead pose) of the rows
    already written (:class:`ResumePlan`'s ``state``; :meth:`Tracker.resume_from`, :func:`lookahead_pose`).
    ``progress`` wraps the frame iterator
    (tqdm); ``on_bad_frame(BadFrame)`` is told of unreadable frames;
    ``on_result(FrameResult, Observation or None)`` of every row written, with
    the S_O its swarm fitted. With ``tracking.backward_frames``, the rows
    from each (re-)initialisation on are searched again backwards
    (:meth:`Tracker.track_backward`, on what the forward pass saw of their
    frames) before they are written. With ``tracking.lookahead``, frame k + 1 is read and its hand isolated
    (:meth:`Tracker.isolate`) in a second thread while frame k is searched, around the pose frame k's search
    starts from (one frame older than without it); its landmarks are found after that search, as without it.
    A searched row's ``total`` is then its step's wall time, which its load and isolation times overlap.
    Returns the results (also when interrupted: what was written).
    """
    own = tracker is None
    tracker = tracker or Tracker(cfg, session.size, session.intrinsics, skin_model=skin_model)
    results: list[FrameResult] = []
    order = list(frames)
    # tracking.backward_frames: the rows from a (re-)initialisation on are held back (with what was seen of
    # their frames) until that many more frames are tracked, then searched again backwards and written (an
    # interrupted run loses the held rows: --resume tracks them again, as an uninterrupted run would)
    held: list[tuple[Sighting, FrameResult, Observation | None]] = []
    window = cfg.tracking.backward_frames
    interrupts = DeferredInterrupts()  # Ctrl-C and SIGTERM land between two rows, not inside an OpenGL call

    def emit(result: FrameResult, observation: Observation | None) -> None:
        if writer is not None:
            updates, mean, second = result.skin_state or (0, None, None)
            writer.append(PoseRow(result.frame_index, result.pose, result.keypoints, result.score,
                                  result.energy, result.status, result.timing,
                                  result.swarm_hypotheses if save_swarm else None,
                                  result.swarm_scores if save_swarm else None,
                                  result.landmarks_uv, result.landmarks_presence, updates, mean, second))
        results.append(result)
        if on_result is not None:
            on_result(result, observation)
        interrupts.check()

    def release(anchor: np.ndarray | None) -> None:
        """The held rows tracked backwards from ``anchor`` (the pose of the frame after them; None: from the
        last held row's, which is written as it is), then written."""
        rows, tail = held[:], []
        held.clear()
        if anchor is None and rows:
            anchor, tail = rows[-1][1].pose, [rows.pop()[1:]]
        kept = tracker.track_backward([s for s, _, _ in rows], [r for _, r, _ in rows], anchor,
                                      between=interrupts.check) if rows else []
        for result, observation in kept + tail:
            emit(result, observation)

    # tracking.prefetch: frame k + 1 is read in a second thread while frame k is tracked; a frame's load time
    # is then what its reading added to the frame (the wait for it). tracking.lookahead: also isolated there.
    lookahead = cfg.tracking.lookahead
    loader = ThreadPoolExecutor(1, "handtrack-load") if cfg.tracking.prefetch or lookahead else None
    ahead: Future | None = None
    state = tuple(resume or ())
    seen_from = state[4] if len(state) > 4 else None  # the pose the first frame is isolated around, with lookahead

    def isolated(index: int, previous: np.ndarray | None, model) -> tuple[Frame | BadFrame, Sighting | None, float]:
        """Frame ``index`` read and its hand isolated around ``previous`` of ``model`` (the look-ahead thread's
        work): (the frame or the BadFrame, the :meth:`Tracker.isolate` sighting or None, the read's seconds)."""
        t_load = time.perf_counter()
        item = _read_frame(session, index)
        load_s = time.perf_counter() - t_load
        return item, None if isinstance(item, BadFrame) else tracker.isolate(item, load_s, previous, model), load_s

    try:
        tracker.resume_from(*(state[:4] or (None,)))
        it = progress(order) if progress else order
        if lookahead and order:
            ahead = loader.submit(isolated, order[0],
                                  None if seen_from is None else np.asarray(seen_from, np.float32), tracker.model)
        with interrupts:
            for k, i in enumerate(it):
                interrupts.check()
                t_load = time.perf_counter()
                if lookahead:
                    frame, sight, load_s = ahead.result()
                    t_start = t_load
                    sight = frame if sight is None else tracker.find_landmarks(frame, sight)
                else:
                    item = ahead.result() if ahead is not None else _read_frame(session, i)
                    load_s = time.perf_counter() - t_load
                    ahead = loader.submit(_read_frame, session, order[k + 1]) if loader and k + 1 < len(order) \
                        else None
                    t_start = time.perf_counter()
                    sight = item if isinstance(item, BadFrame) else tracker.sight(item, load_s)
                bad = isinstance(sight, BadFrame)
                if bad:
                    tracker.resume_from(None)
                    result = bad_frame_result(i, load_s)
                    result.skin_state = tracker.skin_state()  # unchanged: the frame was not seen
                    if on_bad_frame:
                        on_bad_frame(sight)
                else:
                    tracker.learn(sight)
                # with lookahead the next frame is isolated around the pose this frame's search starts from, with
                # the model as it is after this frame: during the search unless the search refines the hand's
                # scale (once a session), which a resumed run would otherwise replay before that isolation
                seen_from = tracker.previous
                after = lookahead and k + 1 < len(order) and not bad and tracker.refining_scale
                if lookahead and not after:
                    ahead = loader.submit(isolated, order[k + 1], seen_from, tracker.model) \
                        if k + 1 < len(order) else None
                if not bad:
                    result = tracker.search(sight, t_start)
                    if lookahead:  # its load and isolation overlapped the frame before: the step's wall time
                        result.timing["total"] = time.perf_counter() - t_start
                if after:
                    ahead = loader.submit(isolated, order[k + 1], seen_from, tracker.model)
                if writer is not None and tracker.hand_changed:  # the hand learned from the data (issue 16)
                    writer.set_attributes(tracker.hand_attributes())
                    tracker.hand_changed = False
                observation = tracker.last_observation if on_result is not None else None  # (held: 2 MB a frame)
                if held:
                    if result.status == STATUS_TRACKED and len(held) < window:
                        held.append((tracker.last_sighting, result, observation))
                        continue
                    release(result.pose if result.status == STATUS_TRACKED else None)
                if result.status == STATUS_REINITIALISED and window > 0:
                    held.append((tracker.last_sighting, result, observation))
                else:
                    emit(result, observation)
            release(None)
    finally:
        if loader is not None:
            loader.shutdown(wait=True, cancel_futures=True)
        if own:
            tracker.close()
    return results


def _read_frame(session: Session, index: int) -> Frame | BadFrame:
    """Frame ``index`` of ``session``, or the :class:`BadFrame` in its place."""
    return next(iter(session.frames([index])))
