"""Observation -> Swarm -> Pose: the objective (3.27-3.33), the particle swarm (2.7-2.9), the
tracker's policies and the loop over frames.
"""

from __future__ import annotations

from .objective import Objective, TiledObservation, penalty
from .policies import (
    ELONGATED_RATIO,
    JOINT_DEPTH_BEHIND_SKIN_M,
    blob_poses,
    cut_forearm,
    predict_pose,
    seed_swarm,
    track_lost,
)
from .pso import (
    AA_INDICES,
    PSO,
    Swarm,
    constriction,
    disturbance_amplitudes,
    disturbed_copies,
)
from .tracker import (
    STAGES,
    Evaluator,
    FrameResult,
    ResumePlan,
    Sighting,
    Tracker,
    bad_frame_result,
    plan_resume,
    resumable_rows,
    resume_extras,
    resume_point,
    track_session,
)

__all__ = [
    "AA_INDICES",
    "ELONGATED_RATIO",
    "Evaluator",
    "FrameResult",
    "JOINT_DEPTH_BEHIND_SKIN_M",
    "Objective",
    "PSO",
    "ResumePlan",
    "STAGES",
    "Sighting",
    "Swarm",
    "TiledObservation",
    "Tracker",
    "bad_frame_result",
    "blob_poses",
    "constriction",
    "cut_forearm",
    "disturbance_amplitudes",
    "disturbed_copies",
    "penalty",
    "plan_resume",
    "predict_pose",
    "resumable_rows",
    "resume_extras",
    "resume_point",
    "seed_swarm",
    "track_lost",
    "track_session",
]
