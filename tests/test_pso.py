"""Particle swarm optimisation (thesis 2.3.4, 3.5.1, eqs. 2.7-2.9) and the swarm seeding of 3.5.2."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from handtrack_cli.config import ConfigError, InitConfig, PSOConfig, from_dict
from handtrack_cli.model import HandModel
from handtrack_cli.pose import (
    ANGLES,
    POSE_LOWER,
    POSE_UPPER,
    named_pose,
    project_to_pose_space,
)
from handtrack_cli.track import (
    PSO,
    Swarm,
    constriction,
    disturbance_amplitudes,
    disturbed_copies,
)

MODEL = HandModel.load()


def make_pso(**changes) -> PSO:
    return PSO(dataclasses.replace(PSOConfig(), **changes), MODEL.lower, MODEL.upper, MODEL)


def random_poses(rng, p):
    """p valid poses (p, 23) around the open palm."""
    base = named_pose("open-palm")
    poses = base + rng.normal(0.0, 0.2, (p, 23)) * np.r_[np.ones(4), 0.1 * np.ones(3), np.ones(16)]
    return project_to_pose_space(poses, MODEL)


# --- eq. 2.9 ----------------------------------------------------------------------------------------

def test_constriction_of_appendix_b_is_0_7298():
    # psi = 4.1: 2 / |2 - 4.1 - sqrt(16.81 - 16.4)| = 2 / 2.7403124237 = 0.7298437881 (facts.md: 0.7298)
    assert constriction(2.8, 1.3) == pytest.approx(0.7298437881283576, rel=1e-12)
    assert round(constriction(2.8, 1.3), 4) == 0.7298
    assert make_pso().w == constriction(2.8, 1.3)
    # psi = 4.5: 2 / |2 - 4.5 - sqrt(20.25 - 18)| = 2 / 4 = 0.5
    assert constriction(3.0, 1.5) == 0.5


@pytest.mark.parametrize("c1, c2", [(2.0, 2.0), (1.0, 1.3)])
def test_constriction_needs_psi_above_4(c1, c2):
    with pytest.raises(ValueError, match="c1 \\+ c2 > 4"):
        constriction(c1, c2)
    with pytest.raises(ConfigError, match="pso.c1"):
        from_dict({"pso": {"c1": c1, "c2": c2}})


# --- Swarm: b_i and b kept only on improvement (3.5.1) -----------------------------------------------

def test_swarm_start_ranks_the_initial_swarm():
    pos = np.arange(3 * 23, dtype=float).reshape(3, 23)
    s = Swarm.start(pos, [3.0, 1.0, 2.0])
    assert s.best_index == 1 and s.best_score == 1.0 and np.array_equal(s.best, pos[1])
    assert np.array_equal(s.best_positions, pos) and s.best_scores.tolist() == [3.0, 1.0, 2.0]
    assert not s.velocities.any() and s.generation == 0
    pos[1] = -1.0  # the swarm owns copies
    assert s.best[0] == 23.0 and s.best_positions[1, 0] == 23.0


def test_swarm_record_keeps_bests_only_on_improvement():
    pos0 = np.zeros((3, 23))
    s = Swarm.start(pos0, [3.0, 1.0, 2.0])
    s.positions = np.full((3, 23), 1.0)
    s.record([2.5, 1.5, 2.0])  # particle 0 improves; 1 is worse; 2 ties (not an improvement)
    assert s.scores.tolist() == [2.5, 1.5, 2.0]
    assert s.best_scores.tolist() == [2.5, 1.0, 2.0]
    assert s.best_positions[:, 0].tolist() == [1.0, 0.0, 0.0]
    assert s.best_score == 1.0 and s.best_index == 1 and s.best[0] == 0.0  # b unchanged
    s.positions = np.full((3, 23), 2.0)
    s.record([9.0, 9.0, 0.5])  # particle 2 beats the swarm's best
    assert s.best_scores.tolist() == [2.5, 1.0, 0.5]
    assert s.best_score == 0.5 and s.best_index == 2 and s.best[0] == 2.0
    s.positions = np.full((3, 23), 3.0)
    s.record([0.5, 0.7, 0.6])  # 0 ties with b: b stays particle 2's; b_0 improves
    assert s.best_score == 0.5 and s.best_index == 2 and s.best[0] == 2.0
    assert s.best_positions[:, 0].tolist() == [3.0, 3.0, 2.0]
    s.best_positions[2, 0] = 7.0  # b is a copy, not a view of b_i
    assert s.best[0] == 2.0


# --- eqs. 2.7, 2.8 and the projection -----------------------------------------------------------------

def test_advance_is_eqs_2_7_and_2_8_then_the_projection():
    pso = make_pso(randomize_every=0)
    rng = np.random.default_rng(5)
    h = random_poses(rng, 16)
    s = Swarm.start(h, rng.random(16))
    s.velocities = rng.normal(0.0, 0.05, h.shape)
    s.best_positions = random_poses(rng, 16)
    v0, b_i, b = s.velocities.copy(), s.best_positions.copy(), s.best.copy()
    twin = copy.deepcopy(rng)
    out = pso.advance(s, rng)
    r1, r2 = twin.random(h.shape), twin.random(h.shape)
    v = 0.7298437881283576 * (v0 + 2.8 * r1 * (b_i - h) + 1.3 * r2 * (b - h))
    assert np.array_equal(s.velocities, v)
    assert np.array_equal(out, project_to_pose_space(h + v, MODEL)) and out is s.positions
    assert s.generation == 1


def test_every_update_is_projected_into_the_pose_space():
    """Large velocities throw particles out of their ranges; each generation is put back (2.3.4)."""
    pso = make_pso()
    rng = np.random.default_rng(0)
    s = Swarm.start(random_poses(rng, 32), rng.random(32))
    s.best_positions = s.positions + rng.normal(0.0, 3.0, s.positions.shape)  # far outside the limits
    clamped = 0
    for _ in range(12):
        h = pso.advance(s, rng)
        angles = h[:, ANGLES]
        assert np.all(angles >= MODEL.lower[ANGLES]) and np.all(angles <= MODEL.upper[ANGLES])
        assert np.allclose(np.linalg.norm(h[:, :4], axis=1), 1.0, atol=1e-12)
        clamped += np.sum((angles == MODEL.lower[ANGLES]) | (angles == MODEL.upper[ANGLES]))
        s.record(rng.random(32))
    assert clamped > 100  # the test did push particles onto the limits
    assert np.array_equal(MODEL.lower, POSE_LOWER) and np.array_equal(MODEL.upper, POSE_UPPER)


# --- the perturbation schedule (2.3.4, appendix B: i_r = 3, half the particles) -------------------------

def test_perturbation_every_i_r_generations_half_the_particles_one_joint_each():
    p, i_r = 16, 3
    pso = make_pso(particles=p, randomize_every=i_r, randomize_fraction=0.5)
    rng = np.random.default_rng(11)
    s = Swarm.start(random_poses(rng, p), rng.random(p))
    for generation in range(1, 13):
        h, v0, b_i, b = s.positions.copy(), s.velocities.copy(), s.best_positions.copy(), s.best.copy()
        twin = copy.deepcopy(rng)
        pso.advance(s, rng)
        r1, r2 = twin.random(h.shape), twin.random(h.shape)
        v = pso.w * (v0 + 2.8 * r1 * (b_i - h) + 1.3 * r2 * (b - h))
        unperturbed = project_to_pose_space(h + v, MODEL)
        changed = s.positions != unperturbed
        if generation % i_r:
            assert not changed.any(), f"generation {generation} was perturbed"
            assert np.array_equal(s.velocities, v)
        else:
            rows, joints = np.nonzero(changed)
            assert len(rows) == p // 2 and len(set(rows.tolist())) == p // 2  # half, one joint each
            assert np.all((joints >= 7) & (joints < 23))  # a joint angle, never orientation or position
            new = s.positions[rows, joints]
            assert np.all((new >= MODEL.lower[joints]) & (new <= MODEL.upper[joints]))
            assert np.all(s.velocities[rows, joints] == 0.0)
            keep = ~changed
            assert np.array_equal(s.velocities[keep], v[keep])
        s.record(rng.random(p))
    assert s.generation == 12


def test_perturbed_joints_are_uniform_in_their_ranges():
    """Draws of perturb() over many particles: every joint angle is chosen, values fill [lower, upper]."""
    pso = make_pso(randomize_fraction=0.5)
    rng = np.random.default_rng(2)
    p = 4000
    base = np.tile(named_pose("open-palm"), (p, 1))
    pos, vel = base.copy(), np.ones_like(base)
    who = pso.perturb(pos, vel, rng)
    assert len(who) == p // 2 and len(np.unique(who)) == p // 2
    rows, joints = np.nonzero(pos != base)
    assert np.array_equal(np.sort(rows), np.sort(who))
    assert set(joints.tolist()) == set(range(7, 23))
    assert np.all(vel[rows, joints] == 0.0) and (vel == 0).sum() == p // 2
    u = (pos[rows, joints] - MODEL.lower[joints]) / (MODEL.upper[joints] - MODEL.lower[joints])
    assert u.min() >= 0.0 and u.max() <= 1.0
    counts = np.histogram(u, bins=10, range=(0.0, 1.0))[0]
    expected = len(u) / 10  # 200 per bin; binomial sd ~ 13.4
    assert np.all(np.abs(counts - expected) < 5 * math.sqrt(expected * 0.9)), counts


def test_no_perturbation_when_disabled():
    rng = np.random.default_rng(4)
    for pso in (make_pso(randomize_every=0), make_pso(randomize_fraction=0.0)):
        s = Swarm.start(random_poses(rng, 8), rng.random(8))
        for _ in range(6):
            h, v0, b_i, b = s.positions.copy(), s.velocities.copy(), s.best_positions.copy(), s.best.copy()
            twin = copy.deepcopy(rng)
            pso.advance(s, rng)
            r1, r2 = twin.random(h.shape), twin.random(h.shape)
            v = pso.w * (v0 + 2.8 * r1 * (b_i - h) + 1.3 * r2 * (b - h))
            assert np.array_equal(s.positions, project_to_pose_space(h + v, MODEL))
            s.record(rng.random(8))


# --- PSO.run -------------------------------------------------------------------------------------------

def test_run_returns_the_best_over_all_generations():
    """With scores unrelated to position the last generation is rarely the best; run keeps the overall best."""
    pso = make_pso(particles=8, generations=10)
    seen_positions, seen_scores = [], []
    noise = np.random.default_rng(7)

    def evaluate(positions):
        scores = noise.random(len(positions))
        seen_positions.append(positions.copy())
        seen_scores.append(scores)
        return scores

    rng = np.random.default_rng(1)
    swarm = pso.run(random_poses(rng, 8), evaluate, rng)
    assert len(seen_scores) == 11 and swarm.generation == 10  # the initial swarm + g generations
    scores = np.concatenate(seen_scores)
    k = int(np.argmin(scores))
    assert swarm.best_score == scores[k]
    assert np.array_equal(swarm.best, np.concatenate(seen_positions)[k])
    assert k < 80  # (seed 7) the best was not in the last generation, so it was remembered
    # each b_i is the best of particle i over all generations
    per_particle = np.stack(seen_scores)  # (11, 8)
    assert np.array_equal(swarm.best_scores, per_particle.min(axis=0))
    assert swarm.best_index == int(np.argmin(per_particle.min(axis=0)))
    assert pso.run(random_poses(rng, 8), evaluate, rng, generations=3).generation == 3


def test_run_keeps_the_details_of_the_best_hypothesis():
    """An evaluation returning (scores, details): best_detail is the row evaluated with the best."""
    pso = make_pso(particles=8, generations=10)
    noise = np.random.default_rng(3)

    def evaluate(positions):
        scores = noise.random(len(positions))
        return scores, np.column_stack([scores, positions[:, 7]])  # the detail names its own hypothesis

    rng = np.random.default_rng(2)
    swarm = pso.run(random_poses(rng, 8), evaluate, rng)
    assert swarm.best_detail[0] == swarm.best_score and swarm.best_detail[1] == swarm.best[7]
    assert make_pso(particles=4, generations=2).run(random_poses(rng, 4), lambda p: noise.random(4),
                                                    rng).best_detail is None


def test_run_minimises_a_smooth_energy():
    """On a quadratic bowl around a valid pose, the swarm's best moves towards it."""
    target = named_pose("pinch")
    pso = make_pso(particles=32, generations=40)

    def energy(positions):
        d = positions - target
        return (d[:, ANGLES] ** 2).sum(axis=1) + 100.0 * (d[:, 4:7] ** 2).sum(axis=1)

    rng = np.random.default_rng(3)
    start = random_poses(rng, 32)
    swarm = pso.run(start, energy, rng)
    assert swarm.best_score < 0.1 * energy(start).min()


def test_seeded_runs_are_reproducible_bit_for_bit():
    pso = make_pso()

    def energy(positions):
        return np.abs(positions - named_pose("fist")).sum(axis=1)

    def run(seed):
        rng = np.random.default_rng(seed)
        return pso.run(random_poses(rng, 16), energy, rng)

    a, b, c = run(9), run(9), run(10)
    for name in ("positions", "velocities", "scores", "best_positions", "best_scores", "best"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.best_score == b.best_score
    assert not np.array_equal(a.best, c.best)



def test_an_initial_swarm_scored_by_the_caller_is_not_evaluated_again_and_gives_the_same_run():
    pso = make_pso()
    calls = []

    def energy(positions):
        calls.append(len(positions))
        d = np.abs(positions - named_pose("fist")).sum(axis=1)
        return d, d[:, None]

    initial = random_poses(np.random.default_rng(3), 16)
    plain = pso.run(initial, energy, np.random.default_rng(4))
    calls.clear()
    given = pso.run(initial, energy, np.random.default_rng(4), initial_scored=energy(initial))
    assert calls == [16] * (1 + pso.cfg.generations)  # the caller's own evaluation, then the generations
    for name in ("positions", "scores", "best_positions", "best", "best_detail"):
        assert np.array_equal(getattr(plain, name), getattr(given, name)), name

# --- swarm seeding of the next frame (3.5.2, appendix B) ----------------------------------------------

def test_disturbance_amplitudes_are_those_of_appendix_b():
    a = disturbance_amplitudes(InitConfig())
    want = np.full(23, 0.15)  # FE 0.15 rad
    want[:4] = 0.5  # quaternion components
    want[4:6] = 0.03  # x, y: 3 cm
    want[6] = 0.015  # z: 1.5 cm
    want[[7, 11, 14, 17, 20]] = 0.15  # AA 0.15 rad
    assert a.tolist() == want.tolist()
    a = disturbance_amplitudes(InitConfig(aa_amplitude=0.2, fe_amplitude=0.1, z_amplitude_m=0.02))
    assert a[[7, 11, 14, 17, 20]].tolist() == [0.2] * 5 and a[6] == 0.02
    assert a[[8, 9, 10, 12, 13, 15, 16, 18, 19, 21, 22]].tolist() == [0.1] * 11


def test_disturbed_copies_stay_within_the_amplitudes_times_0_3():
    pose = named_pose("open-palm")
    amp = disturbance_amplitudes(InitConfig())
    copies = disturbed_copies(pose, 20000, amp, 0.3, np.random.default_rng(0))
    assert copies.shape == (20000, 23)
    ratio = np.abs(copies - pose) / amp  # per DOF, in units of its amplitude
    assert ratio.max() <= 0.3
    assert np.all(ratio.max(axis=0) > 0.27)  # the bound is reached for every DOF
    # one common scale s ~ U[0, 0.3] per copy: no DOF of a copy moves more than s amplitudes, and
    # small-scale copies are small in every DOF
    s_lower = ratio.max(axis=1)
    assert np.mean(s_lower < 0.03) > 0.05  # about 10 % of the copies have s < 0.03
    # exactly pose + s * amplitude * U[-1, 1] with the generator's draws
    twin = np.random.default_rng(0)
    s = twin.uniform(0.0, 0.3, size=(20000, 1))
    assert np.array_equal(copies, pose + s * amp * twin.uniform(-1.0, 1.0, size=(20000, 23)))
    assert np.array_equal(disturbed_copies(pose, 5, amp, 0.0, np.random.default_rng(1)), np.tile(pose, (5, 1)))
