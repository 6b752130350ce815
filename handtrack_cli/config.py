"""One typed configuration for every stage, defaulting to the thesis's appendix B.

A :class:`Config` is a tree of frozen dataclasses, one section per stage. It is
loaded from TOML (:func:`load_config`), overridden by command-line flags
(:meth:`Config.override`), printed as TOML (:func:`to_toml`) and saved as JSON
into every output file (:meth:`Config.to_dict`). Unknown keys and wrong types
are :class:`~handtrack_cli.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError, read_user_file
from .pose import NAMED_POSES


def _doc(text: str, **kw):
    return field(metadata={"doc": text}, **kw)


#: ``segment.isolation`` choices.
ISOLATIONS = ("depth+skin", "depth", "skin")


@dataclass(frozen=True)
class SkinConfig:
    """Skin colour classifier (thesis 3.2.1, appendix B)."""

    model: str = _doc("skin model JSON; empty = the packaged default (table B.1 c)", default="")
    strong_probability: float = _doc("cumulative probability of the strong-skin ellipse (eq. 3.12)", default=0.40)
    weak_probability: float = _doc("cumulative probability of the weak-skin ellipse (eq. 3.12)", default=0.65)


@dataclass(frozen=True)
class SegmentConfig:
    """Hand detection and isolation (thesis 3.1, 3.2.3, 2.3.3)."""

    median_ksize: int = _doc("RGB median filter diameter, pixels (thesis 3.1)", default=5)
    dilate_radius: int = _doc("radius of the circular dilation of strong skin, pixels", default=5)
    mask_dilated: bool = _doc("S_O keeps the dilation ring around strong skin (reference); false: only the "
                              "blob's skin pixels, so the silhouette term does not reward a fatter hand", default=False)
    min_blob_pixels: int = _doc("skin components smaller than this are dropped (tau_B)", default=400)
    blob_choice: str = _doc("'nearest' to the previous hand (reference) or 'largest' (thesis)", default="nearest")
    depth_min_m: float = _doc("tracking range near limit z_Tmin, metres (appendix B); with depth-first isolation "
                              "the bound of the working range found per frame (egocentric: 0.25)", default=0.4)
    depth_max_m: float = _doc("tracking range far limit z_Tmax, metres (appendix B); the working range's far bound "
                              "(egocentric: 0.45)", default=0.9)
    hand_radius_m: float = _doc("observed depth kept within this distance of the previous hand centre", default=0.25)
    isolation: str = _doc("'depth+skin': the depth-first hand candidate refined by (adapted) skin; 'depth': the "
                          "candidate alone (also used for depth-only sessions); 'skin': 2D skin blobs (thesis 3.2.3)",
                          default="depth+skin")
    min_skin_fraction: float = _doc("with 'depth+skin': when skin covers less than this fraction of the depth "
                                    "candidate, the colour is not trusted on that frame and S_O is the candidate "
                                    "(skin then only trims a sleeve or a shadow, not a hand the colour model "
                                    "half-misses)", default=0.9)
    skin_rim_px: int = _doc("with 'depth+skin': the candidate's non-skin pixels leave S_O only where a disc of "
                            "this radius fits in them, pixels (a sleeve, not the rim where the hand's colour blends "
                            "with the background); 0 = all leave. Robust suite at 1: IoU +0.005, tracking 8.21 -> "
                            "8.29 mm", default=0)


@dataclass(frozen=True)
class CandidateConfig:
    """The depth-first hand candidate (observe.hand_candidate, beyond the thesis; issue 15)."""

    jump_m: float = _doc("neighbouring pixels whose depths differ by this much or more are not connected, metres",
                         default=0.03)
    min_area_m2: float = _doc("smallest hand: area of the candidate at its depth, m^2 (a fist edge-on)",
                              default=0.004)
    max_area_m2: float = _doc("largest hand: area of the candidate at its depth after the wrist cut, m^2",
                              default=0.025)
    max_extent_m: float = _doc("largest hand: diagonal of the candidate's box in the image plane, metres",
                               default=0.30)
    max_blobs: int = _doc("the nearest this many depth blobs are examined", default=6)
    depth_extent_m: float = _doc("of a blob, the part within this depth behind its near end is the hand's "
                                 "(the arm goes back towards the body), metres", default=0.15)
    profile_bin_m: float = _doc("slice length of the width profile along the blob's principal axis, metres",
                                default=0.005)
    max_hand_length_m: float = _doc("wrist to fingertip at most, metres: a longer blob is cut at the wrist",
                                    default=0.21)
    min_hand_length_m: float = _doc("the wrist is at least this far from the hand end, metres (a fist)",
                                    default=0.06)
    wrist_ratio: float = _doc("the wrist is the narrowest slice between the palm and max_hand_length_m when it is "
                              "narrower than this fraction of the palm's width (else the cut is at "
                              "max_hand_length_m)", default=0.9)
    max_palm_radius_m: float = _doc("largest hand: radius of the largest disc inside the candidate, metres (a palm "
                                    "or a fist; a face is wider); 0 = no limit", default=0.06)
    neck_radius_m: float = _doc("a blob too large for a hand is split where it narrows below this inscribed radius "
                                "(a hand touching a face: at the thumb), metres; 0 = never split", default=0.015)
    merge_width_ratio: float = _doc("after such a split, the chosen part joins the parts it touches no wider than this "
                                    "times it (inscribed disc) if the union is hand-sized; 0 = never (0.10.3: 0; with "
                                    "fists too, a fist tracked 14.4 -> 15.4 mm)", default=1.5)
    merge_max_curl: float = _doc("... only when tracking a hand whose previous pose's fingers are less closed than "
                                 "this (pose.finger_curl: 0 open, 1 a fist; a fist's joined palm brings a stub of "
                                 "forearm)", default=0.5)
    track_gate_m: float = _doc("when tracking, the hand-sized candidate nearest the previous hand centre is chosen "
                               "if within this distance, metres (else the nearest to the camera)", default=0.15)
    range_margin_m: float = _doc("the working range is the candidate's depth span widened by this, metres",
                                 default=0.03)
    regrow_margin_m: float = _doc("pieces of the hand split off by depth jumps (curled fingers) rejoin within "
                                  "this depth of the candidate's span, metres", default=0.03)
    regrow_radius_m: float = _doc("... and within this distance of its centre in the image plane, metres",
                                  default=0.15)
    regrow_split_m: float = _doc("... but into the parts a split at a neck took away (a face the hand touches) only "
                                 "within this distance of the piece, metres", default=0.025)
    regrow_gap_px: int = _doc("... across gaps of missing depth of at most this many pixels", default=2)
    fill_holes_px: int = _doc("pixels with no depth inside the candidate's silhouette (closing of this radius, "
                              "pixels) belong to it; 0 = none", default=3)


@dataclass(frozen=True)
class AdaptConfig:
    """Skin colour adapted per session from the depth candidate (Argyros & Lourakis 2004; issue 15)."""

    enabled: bool = _doc("adapt the skin model to each session (with colour and 'depth+skin' isolation)",
                         default=True)
    rate: float = _doc("gamma of the online update: the session's colour moments move this fraction towards "
                       "each frame's (a running mean over the first 1/rate frames)", default=0.3)
    covariance_scale: float = _doc("the adapted covariance is the hand's colour covariance times this (so the "
                                   "0.40 / 0.65 thresholds hold most of the hand)", default=4.0)
    min_std: float = _doc("floor of the adapted standard deviation per channel, 8-bit U, V units", default=3.0)
    trim_radius: float = _doc("a frame's colour fit keeps the pixels within this Mahalanobis radius (the sleeve "
                              "or a shadow inside the candidate fall out)", default=2.5)
    min_pixels: int = _doc("a frame adapts the model only with at least this many candidate pixels", default=200)
    max_pixels: int = _doc("a frame's colour fit uses at most this many of the candidate's pixels (evenly "
                           "strided)", default=4000)
    min_inlier_fraction: float = _doc("... and when at least this fraction of them fit the trimmed Gaussian",
                                      default=0.5)
    erode_px: int = _doc("the candidate is eroded by this many pixels before its colours are used (edges mix "
                         "hand and background)", default=2)


@dataclass(frozen=True)
class HandConfig:
    """Hand model (thesis 3.3)."""

    model: str = _doc("hand dimensions file (TOML); empty = the packaged adult right hand", default="")
    hand_scale: float = _doc("global scale of every dimension (the start value when estimate_scale)", default=1.0)
    estimate_scale: bool = _doc("estimate hand_scale from the lifted landmarks over the first frames "
                                "(landmarks.scale_frames; recorded in poses.h5's hand_model); needs "
                                "landmarks.enabled, else hand_scale is used as given", default=True)
    handedness: str = _doc("'right', 'left' (mirrored) or 'auto': the tracker takes the landmark network's "
                           "handedness (without colour: the depth fits' vote, landmarks.depth_handedness_frames; right without "
                           "landmarks and everywhere else)", default="auto")
    thumb_scale: float = _doc("length scale of the thumb's segments", default=1.0)
    index_scale: float = _doc("length scale of the index finger's segments", default=1.0)
    middle_scale: float = _doc("length scale of the middle finger's segments", default=1.0)
    ring_scale: float = _doc("length scale of the ring finger's segments", default=1.0)
    little_scale: float = _doc("length scale of the little finger's segments", default=1.0)

    @property
    def side(self) -> str:
        """The model's handedness: 'auto' is 'right' until the tracker learns otherwise."""
        return "right" if self.handedness == "auto" else self.handedness


@dataclass(frozen=True)
class RenderConfig:
    """Depth rendering of hypotheses (thesis 3.4)."""

    backend: str = _doc("OpenGL platform: 'osmesa' or 'egl'", default="osmesa")
    tile_width: int = _doc("width of one hypothesis tile, pixels", default=64)
    tile_height: int = _doc("height of one hypothesis tile, pixels", default=64)
    roi_padding: float = _doc("padding of the region of interest around the hand, fraction of its size", default=0.1)
    z_near_m: float = _doc("near clipping plane z_N, metres (table A.1)", default=0.1)
    z_far_m: float = _doc("far clipping plane z_F, metres (table A.1)", default=8.0)
    egl_device: int = _doc("EGL device index (EGL_DEVICE_ID) when several GPUs exist", default=0)
    raycast: bool = _doc("draw spheres and cones exactly, ray-cast through the rectangle of their projection "
                         "(2 triangles each; faster on llvmpipe); false = meshes (80-triangle icospheres, 12-sided "
                         "cones), as before 0.4.0", default=True)


@dataclass(frozen=True)
class ObjectiveConfig:
    """Objective function F (eqs. 3.27-3.33, appendix B); depths in millimetres."""

    lambda1: float = _doc("weight of F1, the mean clamped depth difference", default=0.006)
    lambda2: float = _doc("weight of F2, the silhouette mismatch", default=1.0)
    lambda3: float = _doc("weight of F3, the adjacent-finger abduction penalty", default=0.5)
    tau_m1_mm: float = _doc("depth-match threshold tau_M1 of D_M, mm", default=40.0)
    tau_m2_mm: float = _doc("clamp tau_M2 of the depth difference in A_delta, mm", default=40.0)
    tau_m3_mm: float = _doc("tau_M3 of appendix B, mm: listed with the energy parameters but used by no equation "
                            "of the thesis; recorded, not used", default=50.0)
    epsilon1: float = _doc("epsilon_1 guarding the division in F1", default=0.001)
    lambda4: float = _doc("weight of E_lm, the capped mean distance of the projected keypoints to the "
                          "landmarks in units of the hand's size (beyond the thesis; 0 = the thesis's F; "
                          "used only with landmarks.enabled)", default=3.0)
    lambda4_depth: float = _doc("lambda4 on frames whose landmarks were read off the depth picture (no colour): "
                                "they hold the fit less (robust suite, depth only, five seeds: 11.6 mm at 1.5, "
                                "13.6 at 3)", default=1.5)
    landmark_cap: float = _doc("the largest normalised distance one landmark adds to E_lm", default=0.3)
    landmark_tolerance: float = _doc("normalised landmark distances below this cost nothing in E_lm (the "
                                     "network's landmarks sit a few pixels off the model's joints)", default=0.06)


@dataclass(frozen=True)
class PSOConfig:
    """Particle swarm optimisation (eqs. 2.7-2.9, appendix B)."""

    particles: int = _doc("particles per generation p", default=16)
    generations: int = _doc("generations per frame g", default=16)
    c1: float = _doc("cognitive component", default=2.8)
    c2: float = _doc("social component", default=1.3)
    randomize_every: int = _doc("i_r: every this many generations part of the swarm has a finger joint re-drawn", default=3)
    randomize_fraction: float = _doc("fraction of the particles re-drawn every i_r generations", default=0.5)
    seed: int = _doc("random seed; a run is reproducible bit for bit", default=0)


@dataclass(frozen=True)
class InitConfig:
    """Swarm initialisation around a pose (thesis 3.5.2, appendix B)."""

    aa_amplitude: float = _doc("maximum disturbance of abduction angles, rad", default=0.15)
    fe_amplitude: float = _doc("maximum disturbance of flexion angles, rad", default=0.15)
    quaternion_amplitude: float = _doc("maximum disturbance of quaternion components", default=0.5)
    xy_amplitude_m: float = _doc("maximum disturbance of x and y, metres", default=0.03)
    z_amplitude_m: float = _doc("maximum disturbance of z, metres", default=0.015)
    amplitude_scale_max: float = _doc("amplitudes are multiplied by U[0, this]", default=0.3)
    place_at_blob: bool = _doc("place the first pose at the observed hand blob (beyond the thesis, 5.1.1)", default=True)
    particles: int = _doc("particles of the search on (re-)initialisation frames", default=64)
    generations: int = _doc("generations of the search on (re-)initialisation frames", default=30)
    spread: float = _doc("disturbance scale maximum on (re-)initialisation frames (amplitudes times U[0, this])",
                         default=1.0)


@dataclass(frozen=True)
class TrackingConfig:
    """The tracking loop (thesis 3.5, 2.3.4)."""

    loss_score: float = _doc("a frame whose best score F is above this is lost and searched again from the blob "
                             "(a good fit scores about 0.1-0.3)", default=0.5)
    loss_distance_m: float = _doc("model-to-blob centroid distance beyond which tracking is lost, metres", default=0.08)
    workers: int = _doc("render processes per frame: 1 = this process alone (llvmpipe rasterises with threads of "
                        "its own; bench track on 2 cores, alternated in one run: 12.3 frames/s with 1, 11.2 with 2), "
                        "2 = a generation's hypotheses split with a second process", default=1)
    blas_threads: int = _doc("threads of the BLAS libraries while a tracker runs, in its process and render workers, "
                             "whatever the import order or environment (threads.py); 0 = as the environment and "
                             "import left them. Idle BLAS threads spin on the cores the renderer needs",
                             default=1)
    prefetch: bool = _doc("read (decode) the next frame's files in a second thread while this frame is tracked; "
                          "the same rows as false", default=True)
    lookahead: bool = _doc("isolate frame k + 1's hand in a second thread while frame k is searched, around "
                           "the pose frame k starts from (its landmarks still come after); other rows, as "
                           "resumable (robust suite 8.07 mm against 8.03; 1.2x frames/s, bench track)",
                           default=True)
    predict_motion: bool = _doc("also seed half the swarm around a constant-velocity prediction from the last "
                                "two frames (beyond the thesis)", default=True)
    forearm_cut: bool = _doc("drop the observation beyond the previous pose's wrist, along the hand's axis (a bare "
                             "forearm, the stub of arm a wrist cut leaves; beyond the thesis)", default=True)
    forearm_cut_m: float = _doc("where that cut lies from the previous pose's wrist, metres: beyond it (> 0) or inside "
                                "the palm (< 0: a tracked wrist that slid down the arm is not held there by the stub "
                                "the cut leaves; 0.5.0, before +0.005)", default=-0.01)
    forearm_cut_depth_only_m: float = _doc("... on frames without colour that the landmark network does not see either "
                                           "(landmarks.depth_picture off), metres (robust suite, depth only, no "
                                           "landmarks: 46 % of frames under 50 mm at -0.01, 55 % at +0.005)",
                                           default=0.005)
    forearm_cut_fist_m: float = _doc("where the cut lies for a closed fist (the previous pose's finger curl 1), metres; "
                                     "the margin moves linearly from forearm_cut_m (curl 0) to this: a cut inside a "
                                     "fist's palm leaves the model nothing to hold it and it slides up the hand",
                                     default=0.005)
    start_cut: bool = _doc("on a frame without a previous pose (a start, a re-initialisation), drop the observation "
                           "beyond the landmarks' wrist along their wrist -> middle MCP axis, when they are found "
                           "(the depth's wrist cut finds no neck where the wrist widens gently into the arm)",
                           default=True)
    start_cut_m: float = _doc("where that cut lies beyond the landmarks' wrist, metres (robust suite, every frame cut "
                              "so, fists too: IoU with the true mask 0.822 uncut, 0.836 at 0, 0.839 at 0.01)",
                              default=0.01)
    start_cut_straightness: float = _doc("... only when the landmarks' fingers are at least this straight "
                                         "(pose.finger_straightness of the network's metric landmarks: a fist "
                                         "about 0.5, an open hand 0.9-1); a fist keeps its stub of arm (cut, it "
                                         "tracked 0.6 mm worse)", default=0.8)
    backward_frames: int = _doc("offline start-up: from each (re-)initialisation, this many frames are tracked "
                                "again backwards from the next frame's pose, their forward pose a particle of "
                                "each search; 0 = forward only (before 0.8.0; 25 in 0.8.0)", default=35)
    backward_generations: int = _doc("PSO generations of each backward search (it starts from the next frame's "
                                     "pose, as a tracked frame does); 0 = pso.generations", default=0)


@dataclass(frozen=True)
class LandmarksConfig:
    """Learned hand landmarks (MediaPipe's model on LiteRT; beyond the thesis): start, recovery, E_lm, hand side and size."""

    enabled: bool = _doc("run the landmark network; false = the thesis's tracker as before (bit for bit with "
                         "segment.isolation = skin, adapt.enabled = false, render.raycast = false, tracking.forearm_cut_m = 0.005, "
                         "tracking.backward_frames = 0, tracking.lookahead = false)",
                         default=True)
    model_dir: str = _doc("directory of hand_landmark_full.tflite; empty = $HANDTRACK_MODEL_DIR, else "
                          "~/.cache/handtrack/models (`handtrack landmarks fetch`)", default="")
    threads: int = _doc("CPU threads of the LiteRT interpreter (2: 8.7 ms a crop here, 1: 16.4 ms; the render "
                        "worker is idle meanwhile)", default=2)
    min_presence: float = _doc("landmarks count as found when the network's presence score is at least this "
                               "(on the robust suite's frames, background blacked out: at 0.75, 74 % found, 19 "
                               "of 134 more than 25 px off, 2 within 15 px rejected; at 0.65, 30 off)",
                               default=0.75)
    depth_picture: bool = _doc("on frames without colour the network sees the depth surface lit from the camera, "
                               "the background beyond the hand black; false = no landmarks without colour (before "
                               "0.9.0)", default=True)
    depth_handedness_frames: int = _doc("without colour, hand.handedness = auto is the majority vote of this many "
                                        "frames' depth fits (the right and the left model fitted to the lifted "
                                        "landmarks, the lower RMS a vote), not the network's; 0 = right", default=3)
    crop_scale: float = _doc("side of the square crop fed to the network, times the hand's extent", default=1.8)
    blackout: bool = _doc("the network sees only the hand: pixels off the hand mask (dilated by blackout_margin) "
                          "are blacked out in its crops (a skin-coloured ball beside the hand is otherwise read "
                          "as its thumb); false = the crop as the camera saw it", default=True)
    blackout_margin: float = _doc("the hand mask's dilation before the blacking out, times the mask's extent (the "
                                  "longer side of its box; on the robust suite's frames 0.15 and 0.3 did alike, "
                                  "0.3 kept the model hand's presence at 0.9)", default=0.3)
    lift_window_m: float = _doc("radius around each landmark searched for the nearest hand surface, metres",
                                default=0.012)
    ik_iterations: int = _doc("Levenberg-Marquardt steps of the inverse kinematics", default=25)
    init_variants: int = _doc("poses fitted to the landmarks from different starts seeded into the "
                              "(re-)initialisation swarm", default=3)
    init_generations: int = _doc("generations of the (re-)initialisation search started from the landmark "
                                 "fit (init.particles particles)", default=15)
    init_spread: float = _doc("disturbance scale maximum around the landmark fit on (re-)initialisation",
                              default=0.5)
    scale_frames: int = _doc("frames whose landmark fits are combined (median) into the hand's scale",
                             default=5)
    scale_max_curl: float = _doc("a frame counts towards the scale only when the fit's fingers and the last "
                                 "tracked pose's are this open at most (pose.finger_curl: 0 open, 1 a fist): the "
                                 "landmarks of curled fingers read the hand 10-35 % small", default=0.15)
    scale_refine_range: float = _doc("once the landmarks' scale is final, the depth refines it: the factor in "
                                     "[1 - this, 1 + this] whose short search on that frame gives the lowest F "
                                     "(the network's landmarks sit towards the wrist on some hands, which reads "
                                     "them 2-7 % small); 0 = the landmarks' scale as it is", default=0.1)
    scale_refine_steps: int = _doc("evenly spaced factors tried by the refinement of the scale", default=11)
    scale_refine_generations: int = _doc("generations of each factor's search (pso.particles particles)",
                                         default=8)
    loss_distance: float = _doc("lost when the median distance of the model's projected keypoints to "
                                "confident landmarks exceeds this fraction of the hand's size", default=0.15)
    loss_score_jump: float = _doc("lost when F exceeds this times the median F of the last 10 tracked frames "
                                  "(and by 0.12 at least); 0 = off", default=2.5)
    probe_above: float = _doc("a tracked frame with F (without E_lm) above this, and no hand found by the network "
                              "in colour, is also searched from the blob's orientations, kept when the frame's "
                              "objective prefers it (status 2): a fit in a wrong basin no loss test sees; 0 = off",
                              default=0.25)
    probe_every: int = _doc("... only on frames whose index is a multiple of this (each costs about a start: "
                            "depth-only sequences with a high F ran at 0.55-0.8x)", default=5)
    track_fit: bool = _doc("on every tracked frame with lifted landmarks, the pose fitted to them (inverse "
                           "kinematics from the previous pose) replaces the swarm's last particle, when the "
                           "depth prefers it to the previous pose", default=True)
    finger_swap: bool = _doc("after a tracked frame's search, each finger of that fit is tried in the best pose, one "
                             "at a time, and kept where the depth (F) prefers it (robust suite, five seeds: 8.89 -> "
                             "8.77 mm with colour, 10.91 -> 10.40 without)", default=True)
    finger_fit: bool = _doc("the fingers that swap tries are fitted to the lifted landmarks on the best pose's own "
                            "palm (its orientation and wrist held) rather than taken from that fit (robust suite, "
                            "5 seeds: 8.77 -> 8.21 mm with colour, 10.40 -> 10.17 without)", default=True)
    track_fit_iterations: int = _doc("Levenberg-Marquardt steps of that fit and of its robust refit (it starts "
                                     "near its answer; robust suite over PSO seeds 0-2: 9.37 mm at 5, 9.57 at 10)", default=5)
    blob_orientations: bool = _doc("without landmarks, start from 2 axis directions x blob_rolls rolls at the blob, "
                                   "a short search each, the best kept (off: the open palm facing the camera, both "
                                   "axis directions)", default=True)
    blob_rolls: int = _doc("without landmarks, the blob's start poses are rolled about the hand's long axis by "
                           "this many evenly spaced angles (8: every 45 degrees, palm towards and away and both "
                           "edge-on views included; 6 missed the edge-on hand of side-view-dim-static)", default=8)
    blob_articulations: str = _doc("without landmarks, named poses (comma-separated) whose joint angles the blob's "
                                   "starts take, each in every orientation ('open-palm, fist' also finds a closed "
                                   "or pointing start; robust suite: 0.2 mm worse with colour)", default="open-palm")
    blob_reach_end: bool = _doc("without landmarks, each start is moved along its axis until its fingers reach the "
                                "blob's end, not centred on it (an edge-on hand whose blob runs down the arm; robust "
                                "suite: 0.8 mm worse with colour, 4.6 mm better depth only)", default=False)
    blob_generations: int = _doc("without landmarks, generations of the short search per start orientation "
                                 "(5, as in 0.3.0, left the edge-on hand's right orientation behind wrong ones on "
                                 "two seeds of three)", default=15)
    blob_finalists: int = _doc("without landmarks, the initialisation search (init.particles x init.generations) "
                               "runs from this many of the best short searches, the lowest F kept (1: from the "
                               "best only, as in 0.3.0)", default=3)

    def articulations(self) -> tuple[str, ...]:
        """The named poses of ``blob_articulations``, in order."""
        return tuple(name.strip() for name in self.blob_articulations.split(",") if name.strip())


@dataclass(frozen=True)
class Config:
    """Every parameter of handtrack; defaults are the thesis's appendix B."""

    skin: SkinConfig = field(default_factory=SkinConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    candidate: CandidateConfig = field(default_factory=CandidateConfig)
    adapt: AdaptConfig = field(default_factory=AdaptConfig)
    hand: HandConfig = field(default_factory=HandConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    pso: PSOConfig = field(default_factory=PSOConfig)
    init: InitConfig = field(default_factory=InitConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    landmarks: LandmarksConfig = field(default_factory=LandmarksConfig)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def differences(self, other: "Config | dict", ignore: tuple[tuple[str, str], ...] = ()) -> list[str]:
        """``section.key: mine vs other's`` for every value that differs; ``other`` may be a stored
        configuration's dict (a key it lacks differs); ``ignore``: (section, key) pairs."""
        mine = self.to_dict()
        theirs = other.to_dict() if isinstance(other, Config) else other
        return [f"{s}.{k}: {mine[s][k]!r} vs {theirs.get(s, {}).get(k)!r}" for s in mine for k in mine[s]
                if (s, k) not in ignore and mine[s][k] != theirs.get(s, {}).get(k)]

    def override(self, values: dict[str, Any]) -> "Config":
        """A copy with ``{"section.key": value}`` replaced; ``None`` values are skipped."""
        tree = self.to_dict()
        for dotted, value in values.items():
            if value is None:
                continue
            section, _, key = dotted.partition(".")
            if section not in tree or key not in tree[section]:
                raise ConfigError(f"unknown configuration key {dotted!r}")
            tree[section][key] = value
        return from_dict(tree)


BUDGETS: dict[str, tuple[int, int]] = {
    "default": (16, 16),  # appendix B
    "medium": (32, 20),
    "reference": (64, 25),  # Oikonomidis et al. 2011 / FORTH's scripts
}


def _check_type(name: str, value: Any, typ: Any) -> Any:
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"configuration key {name!r} must be true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"configuration key {name!r} must be an integer, got {value!r}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"configuration key {name!r} must be a number, got {value!r}")
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"configuration key {name!r} must be a string, got {value!r}")
        return value
    raise TypeError(typ)  # pragma: no cover - a programming error in this module


def _validate(cfg: Config) -> Config:
    checks = [
        (cfg.skin.strong_probability > 0 and cfg.skin.weak_probability < 1
         and cfg.skin.strong_probability < cfg.skin.weak_probability,
         "skin.strong_probability", "probabilities must satisfy 0 < strong < weak < 1"),
        (cfg.segment.median_ksize >= 1 and cfg.segment.median_ksize % 2 == 1,
         "segment.median_ksize", "must be a positive odd number"),
        (cfg.segment.dilate_radius >= 0, "segment.dilate_radius", "must be >= 0"),
        (cfg.segment.min_blob_pixels >= 0, "segment.min_blob_pixels", "must be >= 0"),
        (cfg.segment.blob_choice in ("nearest", "largest"), "segment.blob_choice", "must be 'nearest' or 'largest'"),
        (0 <= cfg.segment.depth_min_m < cfg.segment.depth_max_m, "segment.depth_min_m",
         "must satisfy 0 <= depth_min_m < depth_max_m"),
        (cfg.segment.hand_radius_m > 0, "segment.hand_radius_m", "must be > 0"),
        (cfg.segment.isolation in ISOLATIONS, "segment.isolation", f"must be one of {', '.join(ISOLATIONS)}"),
        (0 <= cfg.segment.min_skin_fraction <= 1, "segment.min_skin_fraction", "must be in [0, 1]"),
        (cfg.candidate.jump_m > 0, "candidate.jump_m", "must be > 0"),
        (0 < cfg.candidate.min_area_m2 < cfg.candidate.max_area_m2, "candidate.min_area_m2",
         "must satisfy 0 < min_area_m2 < max_area_m2"),
        *((getattr(cfg.candidate, key) > 0, f"candidate.{key}", "must be > 0") for key in ("max_extent_m",
                                                                                           "depth_extent_m")),
        (cfg.candidate.max_blobs >= 1, "candidate.max_blobs", "must be >= 1"),
        (cfg.candidate.profile_bin_m > 0, "candidate.profile_bin_m", "must be > 0"),
        (0 < cfg.candidate.min_hand_length_m < cfg.candidate.max_hand_length_m, "candidate.min_hand_length_m",
         "must satisfy 0 < min_hand_length_m < max_hand_length_m"),
        (0 < cfg.candidate.wrist_ratio <= 1, "candidate.wrist_ratio", "must be in (0, 1]"),
        (cfg.candidate.merge_width_ratio >= 0, "candidate.merge_width_ratio", "must be >= 0"),
        *((getattr(cfg.candidate, key) >= 0, f"candidate.{key}", "must be >= 0")
          for key in ("track_gate_m", "range_margin_m", "regrow_margin_m", "regrow_radius_m", "regrow_gap_px",
                      "fill_holes_px")),
        (0 < cfg.adapt.rate <= 1, "adapt.rate", "must be in (0, 1]"),
        *((getattr(cfg.adapt, key) > 0, f"adapt.{key}", "must be > 0") for key in ("covariance_scale", "min_std",
                                                                                    "trim_radius")),
        (3 <= cfg.adapt.min_pixels <= cfg.adapt.max_pixels, "adapt.min_pixels", "must satisfy 3 <= min_pixels <= max_pixels"),
        (0 <= cfg.adapt.min_inlier_fraction <= 1, "adapt.min_inlier_fraction", "must be in [0, 1]"),
        (cfg.adapt.erode_px >= 0, "adapt.erode_px", "must be >= 0"),
        (0.25 <= cfg.hand.hand_scale <= 4, "hand.hand_scale", "must be in [0.25, 4] (the adult model's size is 1)"),
        (cfg.hand.handedness in ("right", "left", "auto"), "hand.handedness", "must be 'right', 'left' or 'auto'"),
        (min(cfg.hand.thumb_scale, cfg.hand.index_scale, cfg.hand.middle_scale, cfg.hand.ring_scale,
             cfg.hand.little_scale) > 0, "hand.*_scale", "finger scales must be > 0"),
        (cfg.render.backend in ("osmesa", "egl"), "render.backend", "must be 'osmesa' or 'egl'"),
        (8 <= cfg.render.tile_width <= 512 and 8 <= cfg.render.tile_height <= 512, "render.tile_width",
         "tile sizes must be 8..512 pixels"),
        (cfg.render.roi_padding >= 0, "render.roi_padding", "must be >= 0"),
        (cfg.render.egl_device >= 0, "render.egl_device", "must be >= 0"),
        (0 < cfg.render.z_near_m < cfg.render.z_far_m, "render.z_near_m", "must satisfy 0 < z_near < z_far"),
        *((getattr(cfg.objective, key) > 0, f"objective.{key}", "must be > 0") for key in ("tau_m1_mm", "tau_m2_mm")),
        *((getattr(cfg.objective, key) >= 0, f"objective.{key}", "must be >= 0")
          for key in ("lambda1", "lambda2", "lambda3")),
        (cfg.objective.epsilon1 > 0, "objective.epsilon1", "must be > 0"),
        (cfg.pso.seed >= 0, "pso.seed", "must be >= 0"),
        (cfg.pso.particles >= 2, "pso.particles", "must be >= 2"),
        (cfg.pso.generations >= 1, "pso.generations", "must be >= 1"),
        (cfg.pso.c1 + cfg.pso.c2 > 4, "pso.c1", "constriction needs c1 + c2 > 4 (eq. 2.9)"),
        (cfg.pso.randomize_every >= 0, "pso.randomize_every", "must be >= 0 (0 = never)"),
        (0 <= cfg.pso.randomize_fraction <= 1, "pso.randomize_fraction", "must be in [0, 1]"),
        (cfg.init.amplitude_scale_max >= 0, "init.amplitude_scale_max", "must be >= 0"),
        (cfg.init.particles >= 2, "init.particles", "must be >= 2"),
        (cfg.init.generations >= 1, "init.generations", "must be >= 1"),
        (cfg.init.spread >= 0, "init.spread", "must be >= 0"),
        (cfg.tracking.workers >= 1, "tracking.workers", "must be >= 1"),
        (cfg.tracking.loss_score > 0, "tracking.loss_score", "must be > 0 (F is >= 0: at 0 or below every frame is lost)"),
        (cfg.tracking.loss_distance_m > 0, "tracking.loss_distance_m", "must be > 0"),
        (cfg.tracking.blas_threads >= 0, "tracking.blas_threads", "must be >= 0"),
        (cfg.tracking.backward_frames >= 0, "tracking.backward_frames", "must be >= 0"),
        (cfg.tracking.backward_generations >= 0, "tracking.backward_generations", "must be >= 0"),
        *((-0.05 <= getattr(cfg.tracking, key) <= 0.05, f"tracking.{key}", "must be within -0.05..0.05 m")
          for key in ("forearm_cut_m", "forearm_cut_depth_only_m", "forearm_cut_fist_m")),
        (cfg.objective.lambda4 >= 0, "objective.lambda4", "must be >= 0"),
        (cfg.objective.lambda4_depth >= 0, "objective.lambda4_depth", "must be >= 0"),
        (cfg.objective.landmark_cap > 0, "objective.landmark_cap", "must be > 0"),
        (cfg.landmarks.threads >= 1, "landmarks.threads", "must be >= 1"),
        (0 <= cfg.landmarks.min_presence <= 1, "landmarks.min_presence", "must be in [0, 1]"),
        (cfg.landmarks.crop_scale >= 1, "landmarks.crop_scale", "must be >= 1"),
        (cfg.landmarks.blackout_margin >= 0, "landmarks.blackout_margin", "must be >= 0"),
        (cfg.landmarks.lift_window_m > 0, "landmarks.lift_window_m", "must be > 0"),
        *((getattr(cfg.landmarks, key) >= 1, f"landmarks.{key}", "must be >= 1")
          for key in ("ik_iterations", "init_variants", "init_generations", "blob_generations", "blob_finalists",
                      "track_fit_iterations", "blob_rolls", "probe_every", "scale_refine_steps")),
        (bool(cfg.landmarks.articulations()) and set(cfg.landmarks.articulations()) <= set(NAMED_POSES),
         "landmarks.blob_articulations", f"must name poses of {', '.join(NAMED_POSES)}"),
        (cfg.landmarks.scale_frames >= 1, "landmarks.scale_frames", "must be >= 1"),
        (cfg.landmarks.depth_handedness_frames >= 0, "landmarks.depth_handedness_frames", "must be >= 0"),
        (0 < cfg.landmarks.scale_max_curl <= 1, "landmarks.scale_max_curl", "must be in (0, 1]"),
        (0 <= cfg.landmarks.scale_refine_range < 1, "landmarks.scale_refine_range", "must be in [0, 1)"),
        (cfg.landmarks.scale_refine_generations >= 0, "landmarks.scale_refine_generations", "must be >= 0"),
        (cfg.landmarks.loss_distance > 0, "landmarks.loss_distance", "must be > 0"),
        (cfg.landmarks.loss_score_jump >= 0, "landmarks.loss_score_jump", "must be >= 0"),
        (cfg.landmarks.probe_above >= 0, "landmarks.probe_above", "must be >= 0"),
    ]
    for ok, key, why in checks:
        if not ok:
            raise ConfigError(f"configuration key {key!r}: {why}")
    return cfg


def from_dict(tree: dict[str, Any], source: str = "configuration") -> Config:
    """Build a validated :class:`Config` from nested dicts (partial trees allowed)."""
    if not isinstance(tree, dict):
        raise ConfigError(f"{source}: must be a table of sections")
    sections = {}
    hints = typing.get_type_hints(Config)
    for section, values in tree.items():
        if section not in hints:
            raise ConfigError(f"unknown configuration section {section!r}")
        if not isinstance(values, dict):
            raise ConfigError(f"configuration section {section!r} must be a table")
        cls = hints[section]
        field_types = typing.get_type_hints(cls)
        kwargs = {}
        for key, value in values.items():
            if key not in field_types:
                raise ConfigError(f"unknown configuration key {section + '.' + key!r}")
            kwargs[key] = _check_type(f"{section}.{key}", value, field_types[key])
        sections[section] = cls(**kwargs)
    return _validate(Config(**sections))


def load_config(path: str | Path | None) -> Config:
    """Read a TOML configuration file; ``None`` gives the defaults."""
    if path is None:
        return Config()
    path = Path(path)
    text = read_user_file(path, "configuration file", ConfigError)
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML ({e})", path) from None
    try:
        return from_dict(tree, str(path))
    except ConfigError as e:
        raise ConfigError(e.message, path) from None


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(value)  # a TOML basic string is a JSON string


def to_toml(cfg: Config, comments: bool = True) -> str:
    """The configuration as TOML text that :func:`load_config` reads back."""
    lines: list[str] = []
    for sec in dataclasses.fields(cfg):
        section = getattr(cfg, sec.name)
        if comments and section.__doc__:
            lines.append(f"# {section.__doc__.strip()}")
        lines.append(f"[{sec.name}]")
        for f in dataclasses.fields(section):
            text = f"{f.name} = {_toml_value(getattr(section, f.name))}"
            if comments and f.metadata.get("doc"):
                text += f"  # {f.metadata['doc']}"
            lines.append(text)
        lines.append("")
    return "\n".join(lines)
