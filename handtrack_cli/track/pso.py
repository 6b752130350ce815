"""Particle swarm optimisation over the pose space (thesis 2.3.4, 3.5.1).

A :class:`Swarm` is plain state: positions h_i, velocities v_i, each
particle's best b_i and the swarm's best b, with their scores. The update of
eqs. 2.7-2.8 with the constriction factor of eq. 2.9 is one array expression
over the whole swarm; after it, every particle is projected back into the pose
space, and every ``randomize_every`` generations a fraction of the particles
has one finger joint re-drawn uniformly in its range (2.3.4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..config import PSOConfig
from ..pose import ANGLES, N_POSE, project_to_pose_space

AA_INDICES = (7, 11, 14, 17, 20)  # thumb CMC AA and the four MCP AA (table 3.2)


def disturbance_amplitudes(cfg_init) -> np.ndarray:
    """(23,) maximum disturbance per DOF (appendix B): quaternion, x, y, z, then AA / FE angles."""
    a = np.empty(N_POSE)
    a[:4] = cfg_init.quaternion_amplitude
    a[4:6] = cfg_init.xy_amplitude_m
    a[6] = cfg_init.z_amplitude_m
    a[7:] = cfg_init.fe_amplitude
    a[list(AA_INDICES)] = cfg_init.aa_amplitude
    return a


def disturbed_copies(pose: np.ndarray, count: int, amplitudes: np.ndarray, scale_max: float,
                     rng: np.random.Generator) -> np.ndarray:
    """``count`` random variations (count, 23) of ``pose`` (3.5.2, appendix B).

    Each copy draws one scale s ~ U[0, scale_max] and offsets every DOF by
    s * amplitude * U[-1, 1]; the result is not yet projected.
    """
    s = rng.uniform(0.0, scale_max, size=(count, 1))
    return pose[None, :] + s * amplitudes[None, :] * rng.uniform(-1.0, 1.0, size=(count, N_POSE))


def constriction(c1: float, c2: float) -> float:
    """w = 2 / |2 - psi - sqrt(psi^2 - 4 psi)| with psi = c1 + c2 > 4 (eq. 2.9)."""
    psi = c1 + c2
    if psi <= 4:
        raise ValueError(f"constriction needs c1 + c2 > 4, got {psi}")
    return 2.0 / abs(2.0 - psi - math.sqrt(psi * psi - 4.0 * psi))


@dataclass
class Swarm:
    """State of the swarm after a generation.

    ``positions``, ``velocities``, ``best_positions`` (P, 23); ``scores``,
    ``best_scores`` (P,); ``best`` (23,) and ``best_score`` of the whole run
    so far; ``best_detail`` what the evaluation said besides the score of
    ``best`` (e.g. its energy terms), when it says anything; ``generation``
    counts updates since the initial swarm.
    """

    positions: np.ndarray
    velocities: np.ndarray
    scores: np.ndarray
    best_positions: np.ndarray
    best_scores: np.ndarray
    best: np.ndarray
    best_score: float
    best_index: int
    generation: int = 0
    best_detail: np.ndarray | None = None

    @classmethod
    def start(cls, positions: np.ndarray, scores: np.ndarray, details: np.ndarray | None = None) -> "Swarm":
        """The swarm S_0 after its preliminary evaluation (3.5.1, steps 1-4); velocities zero.

        ``details`` (P, ...) optional per-hypothesis results besides the score.
        """
        positions = np.array(positions, dtype=np.float64)
        scores = np.asarray(scores, dtype=np.float64)
        i = int(np.argmin(scores))
        return cls(positions=positions, velocities=np.zeros_like(positions), scores=scores.copy(),
                   best_positions=positions.copy(), best_scores=scores.copy(), best=positions[i].copy(),
                   best_score=float(scores[i]), best_index=i,
                   best_detail=None if details is None else np.array(details[i]))

    def record(self, scores: np.ndarray, details: np.ndarray | None = None) -> None:
        """Keep each b_i and b only where the new generation improves on them (3.5.1, step 2).

        A new swarm best comes from this generation, so its ``details`` row is kept with it.
        """
        scores = np.asarray(scores, dtype=np.float64)
        self.scores = scores
        better = scores < self.best_scores
        self.best_positions[better] = self.positions[better]
        self.best_scores[better] = scores[better]
        i = int(np.argmin(self.best_scores))
        if self.best_scores[i] < self.best_score:
            self.best, self.best_score, self.best_index = self.best_positions[i].copy(), float(self.best_scores[i]), i
            if details is not None:
                self.best_detail = np.array(details[i])


class PSO:
    """The optimiser of one frame: p particles, g generations (appendix B: 16 x 16).

    ``lower``, ``upper`` (23,): the pose space bounds (angles; the quaternion
    and position are unbounded and projected by normalisation).
    """

    def __init__(self, cfg: PSOConfig, lower: np.ndarray, upper: np.ndarray, model=None):
        self.cfg = cfg
        self.w = constriction(cfg.c1, cfg.c2)
        self.lower, self.upper, self.model = np.asarray(lower, float), np.asarray(upper, float), model
        self.joint_indices = np.arange(23)[ANGLES]

    def advance(self, swarm: Swarm, rng: np.random.Generator) -> np.ndarray:
        """Move every particle one generation (eqs. 2.7, 2.8), project, perturb; returns the positions."""
        c = self.cfg
        h = swarm.positions
        r1 = rng.random(h.shape)
        r2 = rng.random(h.shape)
        v = self.w * (swarm.velocities + c.c1 * r1 * (swarm.best_positions - h) + c.c2 * r2 * (swarm.best - h))
        h = project_to_pose_space(h + v, self.model)
        swarm.generation += 1
        if c.randomize_every and swarm.generation % c.randomize_every == 0:
            self.perturb(h, v, rng)
        swarm.velocities = v
        swarm.positions = h
        return h

    def perturb(self, positions: np.ndarray, velocities: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Re-draw one random finger joint of ``randomize_fraction`` of the particles (in place).

        The chosen joint of each chosen particle is drawn uniformly in its
        range and its velocity component set to zero. Returns the particle indices.
        """
        p = len(positions)
        count = int(round(self.cfg.randomize_fraction * p))
        if count == 0:
            return np.empty(0, dtype=int)
        who = rng.choice(p, size=count, replace=False)
        joint = self.joint_indices[rng.integers(0, len(self.joint_indices), size=count)]
        positions[who, joint] = rng.uniform(self.lower[joint], self.upper[joint])
        velocities[who, joint] = 0.0
        return who

    def run(self, initial: np.ndarray, evaluate: Callable, rng: np.random.Generator,
            generations: int | None = None, initial_scored: tuple | None = None) -> Swarm:
        """Evaluate the initial swarm (P, 23), then ``generations`` updates; returns the final swarm.

        ``evaluate`` maps positions (P, 23) to scores (P,), or to a pair
        (scores (P,), details (P, ...)) whose best row ends in
        ``swarm.best_detail``. The best hypothesis over all generations is
        ``swarm.best``. ``initial_scored``: what ``evaluate(initial)`` gives, when the caller has it
        already (the initial swarm is then not evaluated again).
        """
        def scored(positions):
            out = evaluate(positions)
            return out if isinstance(out, tuple) else (out, None)

        swarm = Swarm.start(initial, *(scored(initial) if initial_scored is None else initial_scored))
        for _ in range(self.cfg.generations if generations is None else generations):
            swarm.record(*scored(self.advance(swarm, rng)))
        return swarm
