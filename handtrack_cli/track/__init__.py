"""Observation -> Swarm -> Pose: the objective (3.27-3.33), the particle swarm (2.7-2.9), the
tracker's policies and the loop over frames.
"""

from __future__ import annotations

from .objective import Objective, TiledObservation, penalty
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
    Tracker,
    bad_frame_result,
    cut_forearm,
    track_session,
)

__all__ = [
    "AA_INDICES",
    "Evaluator",
    "FrameResult",
    "Objective",
    "PSO",
    "STAGES",
    "Swarm",
    "TiledObservation",
    "Tracker",
    "bad_frame_result",
    "constriction",
    "cut_forearm",
    "disturbance_amplitudes",
    "disturbed_copies",
    "penalty",
    "track_session",
]
