"""The objective F(h, O) (thesis 3.5.1, eqs. 3.27-3.33) against hand-computed values.

Depths on the tile grid: D_O in millimetres (what the segmenter gives), D_R in
metres (what the renderer gives). Rendered depths are chosen as dyadic
fractions (0.5625 m = 562.5 mm) so that float32 arithmetic is exact and the
hand-computed numbers are the expected ones to the last bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from handtrack_cli.camera import Intrinsics, Roi
from handtrack_cli.config import ObjectiveConfig
from handtrack_cli.model import HandModel
from handtrack_cli.pose import named_pose
from handtrack_cli.render import DepthRenderer
from handtrack_cli.track import Objective, penalty

# appendix B: lambda_1 0.006, lambda_2 1, lambda_3 0.5, tau_M1 = tau_M2 = 40 mm, epsilon_1 0.001;
# tracking range [400, 900] mm
OBJ = Objective(ObjectiveConfig(), (0.4, 0.9))


def observe(depth_mm, mask):
    """The observation on a tile grid equal to the image (Roi.full: the resampling is the identity)."""
    depth_mm = np.asarray(depth_mm, dtype=np.float32)
    h, w = depth_mm.shape
    obs = OBJ.prepare(depth_mm, np.asarray(mask, dtype=bool), Roi.full((w, h)), (w, h))
    assert np.array_equal(obs.depth_mm, depth_mm) and np.array_equal(obs.mask, mask)
    return obs


def pose_with_abductions(index, middle, ring, little):
    """The open palm with the four MCP AA angles (radians) set (pose indices 11, 14, 17, 20)."""
    p = named_pose("open-palm")
    p[[11, 14, 17, 20]] = index, middle, ring, little
    return p


# --- the modified D_M (3.5.1): one pixel at a time ------------------------------------------------
# (D_O mm, D_R m, is a match). With S_O false, A_or counts D_M; with S_O true, A_and does.
D_M_CASES = [
    (500.0, 0.5, True),       # both in range, |D_R - D_O| = 0 < tau_M1
    (500.0, 0.53125, True),   # 531.25 - 500 = 31.25 < 40
    (500.0, 0.5625, False),   # 62.5 >= 40: a depth mismatch
    (500.0, 0.54, False),     # |D_R - D_O| = 40 (float32: 540.00002) is not < tau_M1
    (0.0, 0.625, True),       # a hole in D_O under a rendered pixel in range: (b)
    (0.0, 0.0, False),        # both zero: NOT a match (the modification)
    (0.0, 0.9375, False),     # a hole, D_R beyond z_max: NOT a match
    (0.0, 0.25, False),       # a hole, D_R before z_min
    (950.0, 0.9375, False),   # |diff| = 12.5 < 40 but both beyond z_max: NOT a match
    (300.0, 0.3125, False),   # |diff| = 12.5 < 40 but both before z_min
    (500.0, 0.0, False),      # observed hand, nothing rendered
    (400.0, 0.40625, True),   # z_min itself is in range (406.25 - 400 = 6.25)
    (900.0, 0.875, True),     # z_max itself is in range (900 - 875 = 25)
]


@pytest.mark.parametrize("d_o, d_r, match", D_M_CASES)
def test_modified_depth_match_one_pixel(d_o, d_r, match):
    rendered = np.array([[[d_r]]], dtype=np.float32)
    a = OBJ.accumulators(rendered, observe([[d_o]], [[False]]))
    assert a[0, 1] == float(match) and a[0, 2] == 0.0  # A_or = D_M, A_and = 0 without skin
    a = OBJ.accumulators(rendered, observe([[d_o]], [[True]]))
    assert a[0, 1] == 1.0 and a[0, 2] == float(match)  # A_or = 1 with skin, A_and = D_M
    # A_delta is min(|D_O - D_R|, tau_M2) whatever D_M says (eq. 3.27)
    assert a[0, 0] == pytest.approx(min(abs(d_o - np.float32(d_r) * np.float32(1000.0)), 40.0), abs=1e-4)


# --- accumulators, F1, F2, F3 and F on a 2 x 3 example ---------------------------------------------
#   D_O (mm)           D_R (m -> mm)                    |D_O - D_R| clamped at 40
#   500  500    0      500    562.5  625              0   40   40
#   600    0  950        0      0    937.5           40    0   12.5      A_delta = 132.5
#   D_M: 1 0 1 / 0 0 0 (hole under 625 matches; 600 vs nothing, both zero, both beyond z_max do not)
#   S_O: 1 1 0 / 1 0 0  ->  S_O or D_M = 1 1 1 / 1 0 0 (A_or = 4),  S_O and D_M = 1 0 0 / 0 0 0 (A_and = 1)
D_O = [[500, 500, 0], [600, 0, 950]]
D_R = [[0.5, 0.5625, 0.625], [0.0, 0.0, 0.9375]]
S_O = [[True, True, False], [True, False, False]]


def test_accumulators_of_the_example():
    a = OBJ.accumulators(np.array([D_R], dtype=np.float32), observe(D_O, S_O))
    assert a.shape == (1, 3) and a.dtype == np.float64
    assert a[0].tolist() == [132.5, 4.0, 1.0]


def test_energy_terms_and_objective_of_the_example():
    obs = observe(D_O, S_O)
    # MCP AA: index 0.1, middle 0.2, ring -0.1, little 0.05 -> Theta = -0.1, 0.3, -0.15 -> F3 = 0.25
    pose = pose_with_abductions(0.1, 0.2, -0.1, 0.05)
    e = OBJ.energies(np.array([D_R], dtype=np.float32), obs, pose[None])
    f1 = 132.5 / (4 + 0.001)  # eq. 3.30 with epsilon_1: 33.11672081979505
    f2 = 1 - 2 * 1 / (1 + 4)  # eq. 3.31: 0.6
    f3 = 0.25  # eq. 3.32
    assert e.shape == (1, 3)
    assert e[0] == pytest.approx([33.11672081979505, 0.6, 0.25], rel=1e-12)
    assert e[0] == pytest.approx([f1, f2, f3], rel=1e-12)
    # eq. 3.33: 0.006 * 33.1167208198 + 1 * 0.6 + 0.5 * 0.25
    assert OBJ.score(e)[0] == pytest.approx(0.9237003249187703, rel=1e-12)


def test_score_uses_the_configured_weights():
    obj = Objective(ObjectiveConfig(lambda1=1.0, lambda2=10.0, lambda3=100.0), (0.4, 0.9))
    e = np.array([[2.0, 0.5, 0.25], [0.0, 0.0, 0.0]])
    assert obj.score(e).tolist() == [2.0 + 5.0 + 25.0, 0.0]


def test_thresholds_come_from_the_configuration():
    # tau_M1 = 70 mm makes 500 vs 562.5 a match; tau_M2 = 10 mm clamps differently
    obj = Objective(ObjectiveConfig(tau_m1_mm=70.0, tau_m2_mm=10.0), (0.4, 0.9))
    d_o = np.array([[500.0, 500.0]], np.float32)
    obs = obj.prepare(d_o, np.zeros((1, 2), bool), Roi.full((2, 1)), (2, 1))
    a = obj.accumulators(np.array([[[0.5625, 0.5]]], np.float32), obs)
    assert a[0].tolist() == [10.0, 2.0, 0.0]
    # a narrower tracking range [0.55, 0.9] m: 500 mm is out, so the rendered 562.5 does not match
    obj = Objective(ObjectiveConfig(tau_m1_mm=70.0), (0.55, 0.9))
    obs = obj.prepare(d_o, np.zeros((1, 2), bool), Roi.full((2, 1)), (2, 1))
    assert obj.accumulators(np.array([[[0.5625, 0.5]]], np.float32), obs)[0, 1] == 0.0


def test_empty_silhouettes_give_the_worst_f2_not_a_division_by_zero():
    # nothing observed, nothing rendered: A_or = A_and = 0 -> F2 = 1, F1 = 0 / epsilon_1 = 0
    obs = observe(np.zeros((2, 2)), np.zeros((2, 2), bool))
    e = OBJ.energies(np.zeros((1, 2, 2), np.float32), obs, named_pose("open-palm")[None])
    assert e[0].tolist() == [0.0, 1.0, 0.0]
    # rendered hand, no observation at all: every pixel is a hole under the hand, a match of D_M
    e = OBJ.energies(np.full((1, 2, 2), 0.5, np.float32), obs, named_pose("open-palm")[None])
    # (F2 = 1: D_M covers the image, S_O is empty, so A_and = 0)
    assert e[0, :2].tolist() == [pytest.approx(40 * 4 / 4.001), 1.0]


def test_data_terms_from_accumulators():
    acc = np.array([[132.5, 4.0, 1.0], [0.0, 10.0, 10.0], [80.0, 0.0, 0.0]])
    f = OBJ.data_terms(acc)
    assert f[:, 0] == pytest.approx([132.5 / 4.001, 0.0, 80.0 / 0.001])
    assert f[:, 1].tolist() == [pytest.approx(0.6), 0.0, 1.0]  # a perfect silhouette overlap: F2 = 0


def test_penalty_counts_only_crossed_adjacent_fingers():
    poses = np.stack([
        pose_with_abductions(0.1, 0.2, -0.1, 0.05),   # -(-0.1) - (-0.15) = 0.25
        pose_with_abductions(0.2, 0.1, 0.0, -0.1),    # fanned out: every Theta > 0 -> 0
        pose_with_abductions(-0.2, 0.0, 0.1, 0.25),   # all crossed: 0.2 + 0.1 + 0.15 = 0.45
        pose_with_abductions(0.0, 0.0, 0.0, 0.0),     # parallel: Theta = 0 -> 0
    ])
    poses[1, 7] = -0.26  # the thumb's AA is not in Q
    assert penalty(poses) == pytest.approx([0.25, 0.0, 0.45, 0.0], abs=1e-15)
    assert penalty(poses[0]) == pytest.approx([0.25])  # one pose (23,) -> (1,)


def test_energies_of_a_generation_are_row_by_row_the_energies_of_each_hypothesis():
    rng = np.random.default_rng(3)
    d_o = rng.choice([0.0, 450.0, 500.0, 620.0, 950.0], size=(5, 7)).astype(np.float32)
    obs = observe(d_o, rng.random((5, 7)) < 0.5)
    rendered = rng.choice([0.0, 0.25, 0.46875, 0.5, 0.625, 0.9375], size=(4, 5, 7)).astype(np.float32)
    poses = np.stack([pose_with_abductions(*rng.uniform(-0.26, 0.26, 4)) for _ in range(4)])
    together = OBJ.energies(rendered, obs, poses)
    one_by_one = np.vstack([OBJ.energies(rendered[i:i + 1], obs, poses[i:i + 1]) for i in range(4)])
    assert np.array_equal(together, one_by_one)


def reference_accumulators(d_r_m, d_o_mm, s_o, z_min=400.0, z_max=900.0, tau1=40.0, tau2=40.0):
    """Eqs. 3.27-3.29 with the modified D_M, pixel by pixel as the thesis states them."""
    a_delta = a_or = a_and = 0.0
    for (j, i), d_o in np.ndenumerate(d_o_mm):
        d_r = float(np.float32(d_r_m[j, i]) * np.float32(1000.0))
        both_in = z_min <= d_o <= z_max and z_min <= d_r <= z_max
        match = (both_in and abs(d_r - d_o) < tau1) or (z_min <= d_r <= z_max and d_o == 0)
        a_delta += min(abs(d_o - d_r), tau2)
        a_or += bool(s_o[j, i]) or match
        a_and += bool(s_o[j, i]) and match
    return a_delta, a_or, a_and


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_accumulators_equal_the_pixel_by_pixel_definition(data):
    shape = data.draw(st.tuples(st.integers(1, 6), st.integers(1, 6)))
    d_o = data.draw(hnp.arrays(np.float32, shape, elements=st.sampled_from(
        [0.0, 350.0, 400.0, 480.0, 500.0, 540.0, 900.0, 925.0])))
    d_r = data.draw(hnp.arrays(np.float32, (2, *shape), elements=st.sampled_from(  # float32 values: exact
        [float(np.float32(v)) for v in (0.0, 0.375, 0.4, 0.5, 0.53125, 0.5625, 0.9, 0.9375)])))
    s_o = data.draw(hnp.arrays(bool, shape))
    a = OBJ.accumulators(d_r, observe(d_o, s_o))
    for k in range(2):
        assert a[k] == pytest.approx(reference_accumulators(d_r[k], d_o, s_o), abs=1e-3)
    f = OBJ.data_terms(a)
    assert np.all(a[:, 2] <= a[:, 1]) and np.all((f[:, 1] >= 0) & (f[:, 1] <= 1))
    assert np.all((f[:, 0] >= 0) & (f[:, 0] <= 40.0 * d_o.size / 0.001))


# --- with real rendered depth ----------------------------------------------------------------------

def test_the_rendered_pose_itself_scores_zero_and_a_shifted_one_does_not():
    """D_O = the render of h: F1 = F2 = 0 exactly; the same hand 2 cm aside: F1, F2 > 0."""
    w, h = 96, 72
    intr = Intrinsics(fx=577.3 * w / 640, fy=579.4 * h / 480, cx=(w - 1) / 2, cy=(h - 1) / 2)
    model = HandModel.load()
    truth = named_pose("open-palm", (0.0, 0.03, 0.6))
    shifted = named_pose("open-palm", (0.02, 0.03, 0.6))
    poses = np.stack([truth, shifted])
    with DepthRenderer(model, w, h, intr, tile=(w, h), max_tiles=2) as r:
        transforms = model.forward(poses).primitive_transforms.astype(np.float32)
        full = r.render_full(transforms[0])
        observed = r.render_tiles(transforms[:1], Roi.full((w, h)))[0]
        rendered = r.render_tiles(transforms, Roi.full((w, h)))
    # the full-image tile is the session camera's view (up to float rounding of the depth)
    assert np.array_equal(observed > 0, full > 0) and np.abs(observed - full).max() < 1e-6
    hand = observed > 0
    assert 200 < hand.sum() < w * h // 2
    obs = OBJ.prepare(observed * np.float32(1000.0), hand, Roi.full((w, h)), (w, h))
    a = OBJ.accumulators(rendered, obs)
    assert a[0].tolist() == [0.0, float(hand.sum()), float(hand.sum())]
    e = OBJ.energies(rendered, obs, poses)
    assert e[0, :2].tolist() == [0.0, 0.0]
    assert e[1, 0] > 1.0 and e[1, 1] > 0.1
    s = OBJ.score(e)
    assert s[0] == pytest.approx(0.5 * penalty(truth)[0]) and s[1] > s[0] + 0.1
