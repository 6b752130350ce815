"""The hand model: kinematics (thesis 3.3.1), shape (3.3.2), named poses, `handtrack model`."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handtrack_cli.bench import benchmark_kinematics
from handtrack_cli.cli import main
from handtrack_cli.config import Config, HandConfig
from handtrack_cli.errors import FormatError, HandtrackError
from handtrack_cli.model import (
    CYLINDER,
    N_NODES,
    NODE_NAMES,
    NODE_PARENTS,
    SPHERE,
    HandModel,
    read_dimensions,
)
from handtrack_cli.pose import (
    ADJACENT_FINGER_PAIRS,
    DIP_PER_PIP,
    FINGERS,
    JOINT_NAMES,
    KEYPOINT_NAMES,
    NAMED_POSES,
    POSE_LOWER,
    POSE_NAMES,
    POSE_UPPER,
    abduction_differences,
    finger_curl,
    finger_straightness,
    named_pose,
    parse_pose_vector,
    project_to_pose_space,
)
from handtrack_cli.rotations import (
    joint_pose_matrix,
    matrix_to_quaternion,
    quat_from_axis_angle,
    quat_multiply,
    quaternion_to_matrix,
    rotation_x,
    rotation_y,
    rotation_z,
    vector_norm,
)

KP = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
PI = {n: i for i, n in enumerate(POSE_NAMES)}
CHAINS = {f: [KP["wrist"]] + [KP[n] for n in KEYPOINT_NAMES if n.startswith(f + "_")] for f in FINGERS}


@pytest.fixture(scope="module")
def model():
    return HandModel.load()


def identity_pose(**angles_deg) -> np.ndarray:
    p = np.zeros(23)
    p[3] = 1.0
    for name, deg in angles_deg.items():
        p[PI[name]] = math.radians(deg)
    return p


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = np.empty((n, 23))
    p[:, :4] = rng.normal(size=(n, 4))
    p[:, 4:7] = rng.uniform(-0.2, 0.2, (n, 3)) + (0, 0, 0.6)
    p[:, 7:] = rng.uniform(POSE_LOWER[7:], POSE_UPPER[7:], (n, 16))
    return project_to_pose_space(p)


# --- rotations: exact values ---------------------------------------------------------------------
def test_rotations_match_eq_3_19_and_3_18():
    t = math.radians(30)
    c, s = math.cos(t), math.sin(t)
    np.testing.assert_allclose(rotation_x(t)[:3, :3], [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)
    np.testing.assert_allclose(rotation_z(t)[:3, :3], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(rotation_y(t)[:3, :3], [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    aa, fe = np.array([0.3, -0.2]), np.array([1.1, 0.4])
    np.testing.assert_allclose(joint_pose_matrix(aa, fe), rotation_z(aa) @ rotation_x(fe), atol=1e-15)


def test_quaternion_exact_values_and_round_trip():
    h = math.sqrt(0.5)
    # 90 deg about z maps x -> y
    np.testing.assert_allclose(quaternion_to_matrix([0, 0, h, h]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    # 180 deg about x
    np.testing.assert_allclose(quaternion_to_matrix([1, 0, 0, 0]), np.diag([1.0, -1, -1]), atol=1e-15)
    # unnormalised input is normalised, zero is the identity
    np.testing.assert_allclose(quaternion_to_matrix([0, 0, 2, 2]), quaternion_to_matrix([0, 0, h, h]), atol=1e-15)
    np.testing.assert_allclose(quaternion_to_matrix([0, 0, 0, 0]), np.eye(3))
    q = random_poses(50, seed=3)[:, :4]
    q *= np.where(q[:, 3:] < 0, -1, 1)
    np.testing.assert_allclose(matrix_to_quaternion(quaternion_to_matrix(q)), q, atol=1e-12)

def test_quaternion_to_matrix_is_the_written_out_formula_to_the_bit():
    """The table of products gives each entry as 1 - 2 (yy + zz), 2 (xy - wz), ... computed in that order."""
    q = np.random.default_rng(0).normal(size=(50, 4))
    q[:5] = 0.0
    n = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3])
    x, y, z, w = (np.where(n > 1e-12, q[:, k], float(k == 3)) / np.where(n > 1e-12, n, 1.0) for k in range(4))
    want = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1).reshape(50, 3, 3)
    assert quaternion_to_matrix(q).tobytes() == want.tobytes()




def test_quaternion_to_matrix_is_the_normalised_formula_to_the_bit_into_out_too():
    """quaternion_to_matrix is the textbook formula on the quaternion divided by np.linalg.norm, bit for bit
    (a zero quaternion the identity), and writes the same numbers into ``out``, a view of 4x4 transforms."""
    rng = np.random.default_rng(4)
    q = rng.normal(size=(500, 4)) * rng.choice([1e-13, 1e-3, 1.0, 1e3], size=(500, 1))
    q[::50] = 0.0
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    u = np.where(n > 1e-12, q / np.where(n > 1e-12, n, 1.0), [0.0, 0.0, 0.0, 1.0])
    x, y, z, w = u.T
    ref = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                    2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                    2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1).reshape(-1, 3, 3)
    np.testing.assert_array_equal(quaternion_to_matrix(q), ref)
    g = np.zeros((500, 4, 4))
    quaternion_to_matrix(q, out=g[:, :3, :3])
    np.testing.assert_array_equal(g[:, :3, :3], ref)
    assert (g[:, 3] == 0).all() and (g[:, :3, 3] == 0).all()
    v = rng.normal(size=(7, 5, 3))
    np.testing.assert_array_equal(vector_norm(v), np.linalg.norm(v, axis=-1))

# --- the open hand and the frame convention ------------------------------------------------------
def test_identity_and_zero_angles_give_the_open_hand(model):
    d, _ = read_dimensions()
    kp = model.forward(identity_pose()).keypoints[0]
    np.testing.assert_allclose(kp[KP["wrist"]], 0.0)
    for f in FINGERS[1:]:
        fd = d["fingers"][f]
        mcp = np.array(fd["mcp_mm"]) / 1000
        lengths = np.cumsum([0.0] + fd["segment_lengths_mm"]) / 1000
        expected = mcp + np.outer(lengths, [0.0, -1.0, 0.0])  # straight along -y
        got = kp[[KP[f"{f}_mcp"], KP[f"{f}_pip"], KP[f"{f}_dip"], KP[f"{f}_tip"]]]
        np.testing.assert_allclose(got, expected, atol=1e-12)
    # hand-computed: middle fingertip = hand length from the wrist (86.6 + 50.5 + 32.3 + 20.5 mm)
    np.testing.assert_allclose(kp[KP["middle_tip"]], [0.0095, -0.1899, 0.0], atol=1e-12)
    # the thumb is on the +x side, the palm faces -z (camera), fingers point up in the image (-y)
    assert kp[KP["thumb_tip"], 0] > kp[KP["index_tip"], 0] > kp[KP["little_tip"], 0]
    assert kp[KP["thumb_tip"], 2] < 0  # the thumb rests slightly in front of the palm
    assert np.all(kp[[KP[f"{f}_tip"] for f in FINGERS[1:]], 1] < -0.15)


def test_translation_and_rotation_of_the_whole_hand(model):
    local = model.forward(identity_pose()).keypoints[0]
    p = identity_pose()
    h = math.sqrt(0.5)
    p[:4] = (0, 0, h, h)  # 90 deg about the optical axis
    p[4:7] = (0.1, -0.2, 0.5)
    kp = model.forward(p).keypoints[0]
    np.testing.assert_allclose(kp, np.column_stack([-local[:, 1], local[:, 0], local[:, 2]]) + (0.1, -0.2, 0.5),
                               atol=1e-12)


def test_single_pose_returns_a_batch_of_one(model):
    kin = model.forward(identity_pose())
    assert kin.primitive_transforms.shape == (1, 37, 4, 4) and kin.keypoints.shape == (1, 21, 3)
    assert kin.joint_transforms.shape == (1, 16, 4, 4)
    with pytest.raises(ValueError):
        model.forward(np.zeros((2, 22)))


# --- kinematic properties -------------------------------------------------------------------------
@pytest.mark.parametrize("handedness,scale", [("right", 1.0), ("left", 1.0), ("right", 0.8)])
def test_segment_lengths_are_the_same_in_every_pose(handedness, scale):
    m = HandModel.load(hand_scale=scale, handedness=handedness)
    kp = m.forward(random_poses(200, seed=1)).keypoints
    rest = m.forward(identity_pose()).keypoints[0]
    for chain in CHAINS.values():
        seg = np.linalg.norm(np.diff(kp[:, chain], axis=1), axis=2)
        seg0 = np.linalg.norm(np.diff(rest[chain], axis=0), axis=1)
        np.testing.assert_allclose(seg, np.broadcast_to(seg0, seg.shape), atol=1e-12)


@pytest.mark.parametrize("finger", FINGERS[1:])
def test_flexing_moves_a_fingertip_towards_the_palm(model, finger):
    palm_centre = model.forward(identity_pose()).keypoints[0][[0, 5, 9, 13, 17]].mean(axis=0)
    for joint in ("mcp_fe", "pip_fe"):
        kp = model.forward(np.stack([identity_pose(**{f"{finger}_{joint}": a}) for a in (0, 30, 60, 90)])).keypoints
        tip = kp[:, KP[f"{finger}_tip"]]
        assert tip[1, 2] < tip[0, 2] < 0.0 + 1e-12  # leaves the palm plane on the palm side (-z, the camera)
        assert np.all(np.diff(np.linalg.norm(tip - palm_centre, axis=1)) < 0)


def test_flexing_the_thumb_moves_it_across_the_palm(model):
    for joint in ("thumb_cmc_fe", "thumb_mcp_fe", "thumb_ip_fe"):
        kp = model.forward(np.stack([identity_pose(**{joint: a}) for a in (0, 30, 60, 90)])).keypoints
        tip = kp[:, KP["thumb_tip"]]
        assert np.all(np.diff(tip[:, 0]) < 0)  # towards the little finger (-x)
        assert np.all(np.diff(np.linalg.norm(tip - kp[:, KP["little_mcp"]], axis=1)) < 0)


def test_positive_abduction_turns_fingers_towards_the_thumb(model):
    for f in FINGERS[1:]:
        kp = model.forward(identity_pose(**{f"{f}_mcp_aa": 10})).keypoints[0]
        d = kp[KP[f"{f}_tip"]] - kp[KP[f"{f}_mcp"]]
        np.testing.assert_allclose(math.degrees(math.atan2(d[0], -d[1])), 10.0, atol=1e-9)
    spread = named_pose("spread")
    assert np.all(abduction_differences(spread[None]) > 0)
    crossed = identity_pose(index_mcp_aa=-10, middle_mcp_aa=5)
    np.testing.assert_allclose(abduction_differences(crossed[None]), [[math.radians(-15), math.radians(5), 0.0]])
    assert ADJACENT_FINGER_PAIRS == ((11, 14), (14, 17), (17, 20))


def test_finger_curl_is_zero_open_and_near_one_for_a_fist():
    """finger_curl: 0 for the open palm, above 0.9 for the fist, between for the point (index extended)."""
    curl = finger_curl(np.stack([named_pose(n) for n in ("open-palm", "point", "fist")]))
    assert curl.shape == (3,) and curl[0] == 0.0 and 0.6 < curl[1] < curl[2] and curl[2] > 0.9


def test_hand_length_is_wrist_to_middle_tip_of_the_open_hand_and_scales_with_it(model):
    """hand_length_m: the open model's wrist-to-middle-tip distance (15-22 cm for the packaged hand), times hand_scale."""
    tip = model.rest_keypoints_local()[12]
    assert model.hand_length_m() == float(np.linalg.norm(tip)) and 0.15 < model.hand_length_m() < 0.22
    big = HandModel.from_config(HandConfig(hand_scale=1.1))
    assert np.isclose(big.hand_length_m(), 1.1 * model.hand_length_m())


def test_finger_straightness_of_the_models_keypoints_is_one_open_and_low_for_a_fist(model):
    """finger_straightness: 1 for the open palm's keypoints, below 0.45 for the fist's, between for the point
    (the index straight, the other three curled); batched over poses."""
    kp = model.forward(np.stack([named_pose(n) for n in ("open-palm", "point", "fist")])).keypoints
    s = finger_straightness(kp)
    assert s.shape == (3,) and np.isclose(s[0], 1.0) and s[2] < 0.45 < s[1] < 0.9
    assert np.isclose(finger_straightness(kp[1] * 1000.0), s[1])  # any unit


def test_dip_is_two_thirds_of_pip(model):
    poses = random_poses(100, seed=2)
    kp = model.forward(poses).keypoints
    for f in FINGERS[1:]:
        a, b, c = (kp[:, KP[f"{f}_{j}"]] for j in ("pip", "dip", "tip"))
        u, v = b - a, c - b
        cos = np.sum(u * v, axis=1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        np.testing.assert_allclose(np.arccos(np.clip(cos, -1, 1)), DIP_PER_PIP * poses[:, PI[f"{f}_pip_fe"]],
                                   atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6),
                min_size=23, max_size=23))
def test_projection_enforces_limits_and_unit_quaternion(values):
    p = np.array(values)
    q = project_to_pose_space(p)
    assert np.all(q[7:] >= POSE_LOWER[7:]) and np.all(q[7:] <= POSE_UPPER[7:])
    np.testing.assert_allclose(np.linalg.norm(q[:4]), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(q[4:7], p[4:7])
    inside = (p[7:] >= POSE_LOWER[7:]) & (p[7:] <= POSE_UPPER[7:])
    np.testing.assert_array_equal(q[7:][inside], p[7:][inside])
    np.testing.assert_allclose(project_to_pose_space(q), q, atol=1e-15)  # idempotent


def test_projection_exact_values_and_batch(model):
    p = np.zeros((2, 23))
    p[0, :4] = (0, 0, 3, 4)
    p[0, PI["index_pip_fe"]] = 3.0  # beyond 110 deg
    p[0, PI["ring_mcp_aa"]] = -1.0  # beyond -15 deg
    p[1, PI["thumb_ip_fe"]] = -0.5
    q = project_to_pose_space(p, model)
    np.testing.assert_allclose(q[0, :4], [0, 0, 0.6, 0.8])
    np.testing.assert_allclose(q[1, :4], [0, 0, 0, 1])  # zero quaternion -> identity
    assert q[0, PI["index_pip_fe"]] == pytest.approx(math.radians(110))
    assert q[0, PI["ring_mcp_aa"]] == pytest.approx(math.radians(-15))
    assert q[1, PI["thumb_ip_fe"]] == 0.0
    assert p[0, 3] == 4  # pure: the input is untouched
    # limits of table 2.1
    deg = np.degrees(model.upper[7:])
    np.testing.assert_allclose(deg, [15, 90, 110, 90] + [15, 90, 110] * 4)
    np.testing.assert_allclose(np.degrees(model.lower[7:]), [-15, 0, 0, 0] + [-15, 0, 0] * 4)


def test_left_is_the_mirror_of_the_right():
    right, left = HandModel.load(), HandModel.load(handedness="left")
    poses = random_poses(20, seed=4)
    kr, kl = right.forward(poses), left.forward(poses)
    r = quaternion_to_matrix(poses[:, :4])
    t = poses[:, None, 4:7]
    local_r = np.einsum("pji,pkj->pki", r, kr.keypoints - t)  # R^T (k - t)
    local_l = np.einsum("pji,pkj->pki", r, kl.keypoints - t)
    np.testing.assert_allclose(local_l, local_r * (-1, 1, 1), atol=1e-12)
    assert np.all(np.linalg.det(kl.primitive_transforms[..., :3, :3]) < 0)
    assert np.all(np.linalg.det(kr.primitive_transforms[..., :3, :3]) > 0)
    # identity orientation: the left thumb is on the image's -x side
    k0 = left.forward(identity_pose()).keypoints[0]
    assert k0[KP["thumb_tip"], 0] < 0 < k0[KP["little_tip"], 0]


# --- batched vs one pose at a time ----------------------------------------------------------------
def reference_keypoints(d: dict, pose: np.ndarray, left: bool = False) -> np.ndarray:
    """One pose, joint by joint, straight from the dimensions file (eqs. 3.16-3.18, 3x3 algebra)."""
    def rx(a):
        return rotation_x(a)[:3, :3]

    def rz(a):
        return rotation_z(a)[:3, :3]

    r0 = quaternion_to_matrix(pose[:4]) @ (np.diag([-1.0, 1, 1]) if left else np.eye(3))
    t0 = pose[4:7]
    out = np.zeros((21, 3))
    out[0] = t0
    th = d["thumb"]
    rot = r0 @ rz(math.radians(th["rest_abduction_deg"])) @ rx(math.radians(th["rest_palmar_deg"])) \
        @ rotation_y(math.radians(th["torsion_deg"]))[:3, :3]
    pos = t0 + r0 @ (np.array(th["cmc_mm"]) / 1000)
    angles = [(pose[7], pose[8]), (0, pose[9]), (0, pose[10])]
    out[1] = pos
    for i, ((aa, fe), length) in enumerate(zip(angles, np.array(th["segment_lengths_mm"]) / 1000)):
        rot = rot @ rz(aa) @ rx(fe)
        pos = pos + rot @ (0, -length, 0)
        out[2 + i] = pos
    for fi, f in enumerate(FINGERS[1:]):
        fd = d["fingers"][f]
        aa, fe, pip = pose[11 + 3 * fi: 14 + 3 * fi]
        pos = t0 + r0 @ (np.array(fd["mcp_mm"]) / 1000)
        rot = r0
        out[5 + 4 * fi] = pos
        for i, ((a, b), length) in enumerate(zip([(aa, fe), (0, pip), (0, pip * 2 / 3)],
                                                 np.array(fd["segment_lengths_mm"]) / 1000)):
            rot = rot @ rz(a) @ rx(b)
            pos = pos + rot @ (0, -length, 0)
            out[6 + 4 * fi + i] = pos
    return out


@pytest.mark.parametrize("handedness", ["right", "left"])
def test_batched_equals_one_pose_at_a_time(handedness):
    m = HandModel.load(handedness=handedness)
    d, _ = read_dimensions()
    poses = random_poses(32, seed=5)
    batch = m.forward(poses)
    for i, pose in enumerate(poses):
        one = m.forward(pose)
        np.testing.assert_allclose(batch.primitive_transforms[i], one.primitive_transforms[0], atol=1e-14)
        np.testing.assert_allclose(batch.keypoints[i], one.keypoints[0], atol=1e-14)
        np.testing.assert_allclose(batch.keypoints[i], reference_keypoints(d, pose, handedness == "left"),
                                   atol=1e-12)


@pytest.mark.parametrize("handedness", ["right", "left"])
def test_keypoint_jacobian_is_the_derivative_of_the_keypoints(handedness):
    """The analytic Jacobian matches central differences of the forward kinematics: camera-frame rotation
    vector (q -> q(dr) q), wrist position, and every joint angle (a PIP moving its DIP too)."""
    m = HandModel.load(handedness=handedness, finger_scales=[1.1, 0.9, 1.0, 1.05, 0.95])
    poses = random_poses(6, seed=11)
    jac = m.keypoint_jacobian(m.forward(poses))
    eps = 1e-6
    numeric = np.empty_like(jac)
    for k in range(22):
        moved = []
        for sign in (1.0, -1.0):
            p = poses.copy()
            if k < 3:
                axis = np.zeros(3)
                axis[k] = 1.0
                p[:, :4] = quat_multiply(np.broadcast_to(quat_from_axis_angle(axis, sign * eps), (6, 4)), poses[:, :4])
            else:
                p[:, k + 1] += sign * eps  # the position, then the angles: pose index = column + 1
            moved.append(m.forward(p).keypoints)
        numeric[..., k] = (moved[0] - moved[1]) / (2 * eps)
    np.testing.assert_allclose(jac, numeric, atol=1e-8)


# --- shape ---------------------------------------------------------------------------------------
def test_the_37_primitives_on_the_38_node_tree(model):
    names = model.primitive_names
    assert len(names) == 37 and len(set(names)) == 37
    assert model.primitive_kind.dtype == np.uint8 and model.primitive_kind.shape == (37,)
    assert model.primitive_taper.dtype == np.float32 and model.primitive_taper.shape == (37,)
    kind = dict(zip(names, model.primitive_kind))
    assert int(np.sum(model.primitive_kind == SPHERE)) == 22 and int(np.sum(model.primitive_kind == CYLINDER)) == 15
    assert kind["palm"] == CYLINDER and kind["palm_cap_proximal"] == kind["palm_cap_distal"] == SPHERE
    assert [kind[f"thumb_{p}"] for p in ("base", "mcp", "proximal", "ip", "distal", "tip")] == \
        [SPHERE, SPHERE, CYLINDER, SPHERE, CYLINDER, SPHERE]
    for f in FINGERS[1:]:
        parts = [kind[f"{f}_{p}"] for p in ("mcp", "proximal", "pip", "middle", "dip", "distal", "tip")]
        assert parts == [SPHERE, CYLINDER] * 3 + [SPHERE]
    assert np.all(model.primitive_taper[model.primitive_kind == SPHERE] == 1)
    # a tree of 38 nodes rooted at the wrist; the thumb CMC is a node without a shape
    assert N_NODES == len(NODE_NAMES) == len(NODE_PARENTS) == 38
    assert NODE_PARENTS[0] == -1 and all(0 <= p < i for i, p in enumerate(NODE_PARENTS) if i)
    assert "thumb_cmc" in NODE_NAMES and "thumb_cmc" not in names
    assert NODE_PARENTS[NODE_NAMES.index("thumb_base")] == NODE_NAMES.index("thumb_cmc")
    assert set(NODE_NAMES) - {"wrist", "thumb_cmc"} == set(names) - {"palm"}
    assert JOINT_NAMES == tuple(n for n in KEYPOINT_NAMES if not n.endswith("_tip"))


def _axis(t):
    """Base centre, top centre, base radius of a cylinder transform (uniform xy scale)."""
    return t[:3, 3], t[:3, 3] + t[:3, 2], np.linalg.norm(t[:3, 0])


def test_segments_join_their_spheres_without_gaps(model):
    """Each cone starts at a joint sphere's centre with that sphere's radius and ends at the next
    sphere's centre with the next radius, in any pose: no holes in the silhouette."""
    idx = {n: i for i, n in enumerate(model.primitive_names)}
    kin = model.forward(random_poses(10, seed=6))
    for tr in kin.primitive_transforms:
        for f in FINGERS:
            spheres = ["mcp", "ip", "tip"] if f == "thumb" else ["mcp", "pip", "dip", "tip"]
            cones = ["proximal", "distal"] if f == "thumb" else ["proximal", "middle", "distal"]
            for a, c, b in zip(spheres, cones, spheres[1:]):
                sa, sb, cone = tr[idx[f"{f}_{a}"]], tr[idx[f"{f}_{b}"]], tr[idx[f"{f}_{c}"]]
                base, top, r = _axis(cone)
                np.testing.assert_allclose(base, sa[:3, 3], atol=1e-12)
                np.testing.assert_allclose(top, sb[:3, 3], atol=1e-12)
                assert r == pytest.approx(np.linalg.norm(sa[:3, 0]), rel=1e-9)
                assert r * model.primitive_taper[idx[f"{f}_{c}"]] == pytest.approx(np.linalg.norm(sb[:3, 0]),
                                                                                   rel=1e-6)


def test_tip_keypoint_is_the_far_end_of_the_tip_sphere(model):
    kin = model.forward(random_poses(5, seed=7))
    idx = {n: i for i, n in enumerate(model.primitive_names)}
    for f in FINGERS:
        dist = kin.primitive_transforms[:, idx[f"{f}_distal"]]
        tip = kin.primitive_transforms[:, idx[f"{f}_tip"]]
        r = np.linalg.norm(tip[:, :3, 0], axis=1)
        axis = dist[:, :3, 2] / np.linalg.norm(dist[:, :3, 2], axis=1, keepdims=True)
        np.testing.assert_allclose(kin.keypoints[:, KP[f"{f}_tip"]], tip[:, :3, 3] + r[:, None] * axis, atol=1e-12)


def test_realistic_dimensions(model):
    idx = {n: i for i, n in enumerate(model.primitive_names)}
    t = model.forward(identity_pose()).primitive_transforms[0]
    palm = t[idx["palm"]]
    top_breadth = 2 * np.linalg.norm(palm[:3, 0]) * model.primitive_taper[idx["palm"]]
    top_thickness = 2 * np.linalg.norm(palm[:3, 1]) * model.primitive_taper[idx["palm"]]
    assert top_breadth == pytest.approx(0.085, abs=1e-4)
    assert 0.025 <= top_thickness <= 0.030
    radii = [np.linalg.norm(t[idx[f"{f}_{j}"]][:3, 0]) for f in FINGERS[1:] for j in ("mcp", "pip", "dip", "tip")]
    assert 0.007 <= min(radii) and max(radii) <= 0.011
    kp = model.forward(identity_pose()).keypoints[0]
    assert np.linalg.norm(kp[KP["middle_tip"]] - kp[KP["wrist"]]) == pytest.approx(0.19, abs=0.002)


def test_mesh_is_closed_and_follows_the_pose(model):
    pose = named_pose("fist")
    mesh = model.mesh(pose, resolution=1)
    assert isinstance(mesh, trimesh.Trimesh) and mesh.is_watertight
    assert 2e-4 < mesh.volume < 6e-4  # m^3: a hand is ~400 cm^3 (primitives overlap)
    kp = model.forward(pose).keypoints[0]
    assert np.all(mesh.bounds[0] < kp.min(axis=0)) and np.all(mesh.bounds[1] > kp.max(axis=0))
    left = HandModel.load(handedness="left").mesh(pose, resolution=1)
    assert left.volume == pytest.approx(mesh.volume)  # mirrored faces re-wound outwards


# --- scales, dimensions file, configuration ------------------------------------------------------
def test_hand_scale_and_finger_scales():
    base = HandModel.load().forward(identity_pose()).keypoints[0]
    np.testing.assert_allclose(HandModel.load(hand_scale=1.1).forward(identity_pose()).keypoints[0], base * 1.1,
                               atol=1e-12)
    m = HandModel.load(finger_scales={"index": 1.2})
    kp = m.forward(identity_pose()).keypoints[0]
    seg = np.linalg.norm(np.diff(kp[CHAINS["index"]], axis=0), axis=1)
    seg0 = np.linalg.norm(np.diff(base[CHAINS["index"]], axis=0), axis=1)
    np.testing.assert_allclose(seg[1:], seg0[1:] * 1.2)
    np.testing.assert_allclose(seg[0], seg0[0])  # the MCP stays where it was
    np.testing.assert_allclose(kp[CHAINS["middle"]], base[CHAINS["middle"]])
    with pytest.raises(HandtrackError):
        HandModel.load(finger_scales={"pinky": 1.0})
    with pytest.raises(HandtrackError):
        HandModel.load(hand_scale=0)


def test_from_config():
    cfg = Config().override({"hand.hand_scale": 0.9, "hand.handedness": "left", "hand.ring_scale": 1.1})
    m = HandModel.from_config(cfg.hand)
    assert (m.handedness, m.hand_scale, m.finger_scales["ring"]) == ("left", 0.9, 1.1)
    json.dumps(m.to_dict())


def test_a_users_own_dimensions_file(tmp_path):
    text = read_text_packaged()
    text = text.replace("segment_lengths_mm = [46.6, 27.2, 18.4]", "segment_lengths_mm = [50.0, 30.0, 20.0]")
    path = tmp_path / "my_hand.toml"
    path.write_text(text)
    m = HandModel.load(path)
    kp = m.forward(identity_pose()).keypoints[0]
    np.testing.assert_allclose(np.linalg.norm(kp[KP["index_tip"]] - kp[KP["index_dip"]]), 0.020)
    assert m.to_dict()["source"] == str(path)


def read_text_packaged() -> str:
    from importlib import resources
    return resources.files("handtrack_cli.data").joinpath("hand_right.toml").read_text()


@pytest.mark.parametrize("mutate,message", [
    (lambda t: t.replace('format = "handtrack-hand"', 'format = "x"'), "unknown format 'x'"),
    (lambda t: t.replace("[fingers.ring]", "[fingers.rung]"), "fingers.ring"),
    (lambda t: t.replace("radii_mm = [11.0, 10.0, 9.0]", "radii_mm = [11.0, 10.0]"), "thumb.radii_mm"),
    (lambda t: t.replace("hand_length_mm = 190.0", "hand_length_mm = -1"), "hand_length_mm"),
    (lambda t: t.replace("radii_mm = [9.5, 8.6, 7.8, 7.0]", "radii_mm = [9.5, 8.6, 7.8, 70.0]"), "tip radius"),
    (lambda t: t + "\n[[[", "not valid TOML"),
])
def test_bad_dimensions_files_are_one_line_errors(tmp_path, mutate, message):
    path = tmp_path / "bad.toml"
    path.write_text(mutate(read_text_packaged()))
    with pytest.raises(FormatError) as e:
        HandModel.load(path)
    assert message in str(e.value) and str(path) in str(e.value) and "\n" not in str(e.value)


def test_missing_dimensions_file(tmp_path):
    with pytest.raises(FormatError, match="no such hand model file"):
        HandModel.load(tmp_path / "nope.toml")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_reader_of_untrusted_files_fails_cleanly(tmp_path, data):
    """Random corruptions of a valid file either load or raise FormatError, nothing else."""
    text = read_text_packaged()
    i = data.draw(st.integers(0, len(text) - 1))
    n = data.draw(st.integers(1, 40))
    junk = data.draw(st.text(max_size=20))
    path = tmp_path / "fuzz.toml"
    path.write_bytes((text[:i] + junk + text[i + n:]).encode("utf-8", "surrogatepass"))
    try:
        m = HandModel.load(path)
    except FormatError as e:
        assert "\n" not in str(e)
    else:
        assert m.forward(identity_pose()).keypoints.shape == (1, 21, 3)


def test_packaged_file_parses_as_plain_toml():
    tree = tomllib.loads(read_text_packaged())
    assert tree["format"] == "handtrack-hand" and tree["version"] == 1


# --- named poses ---------------------------------------------------------------------------------
def test_named_poses(model):
    assert set(NAMED_POSES) == {"open-palm", "fist", "point", "pinch", "spread", "thumbs-up"}
    for name in NAMED_POSES:
        p = named_pose(name)
        assert p.shape == (23,)
        np.testing.assert_allclose(project_to_pose_space(p), p, atol=1e-12)  # inside the pose space
    with pytest.raises(HandtrackError, match="unknown pose"):
        named_pose("wave")


def test_open_palm_is_the_initial_pose_of_fig_3_10(model):
    p = named_pose("open-palm")
    np.testing.assert_allclose(p[:4], [0, 0, 0, 1])
    kp = model.forward(p).keypoints[0]
    assert 0.45 <= kp[:, 2].mean() <= 0.55  # about 0.5 m in front of the camera
    centre = kp.mean(axis=0)
    u, v = 577.3 * centre[0] / centre[2], 579.4 * centre[1] / centre[2]  # pixels from the principal point
    assert abs(u) < 40 and abs(v) < 40
    assert np.all(abduction_differences(p[None]) > 0)  # slightly spread
    assert np.all(p[[PI[f"{f}_mcp_fe"] for f in FINGERS[1:]]] == 0)  # extended


def test_fist_pinch_point_thumbs_up_shapes(model):
    def kp(name):
        return model.forward(named_pose(name)).keypoints[0]

    fist, pinch, point, up, opened = kp("fist"), kp("pinch"), kp("point"), kp("thumbs-up"), kp("open-palm")
    tips = [KP[f"{f}_tip"] for f in FINGERS[1:]]
    wrist_to_tips = lambda k: np.linalg.norm(k[tips] - k[0], axis=1)  # noqa: E731
    assert np.all(wrist_to_tips(fist) < 0.6 * wrist_to_tips(opened))
    assert np.linalg.norm(pinch[KP["thumb_tip"]] - pinch[KP["index_tip"]]) == pytest.approx(0.017, abs=0.002)
    assert wrist_to_tips(point)[0] == pytest.approx(wrist_to_tips(opened)[0], rel=0.05)  # index straight
    assert np.all(wrist_to_tips(point)[1:] < 0.6 * wrist_to_tips(opened)[1:])
    thumb = up[KP["thumb_tip"]] - up[KP["thumb_cmc"]]
    assert thumb[1] < -0.8 * np.linalg.norm(thumb[:2])  # points up in the image


def test_parse_pose_vector():
    np.testing.assert_allclose(parse_pose_vector(" ".join(["0"] * 22 + ["1.5"])), [0] * 22 + [1.5])
    np.testing.assert_allclose(parse_pose_vector(",".join(["1"] * 23)), [1] * 23)
    for bad in ("1 2 3", "a " * 23, " ".join(["nan"] * 23)):
        with pytest.raises(HandtrackError):
            parse_pose_vector(bad)


def test_benchmark_kinematics_reports_ms_per_call():
    r = benchmark_kinematics(P=64, repeats=20)
    assert r["P"] == 64 and r["ms_per_call"] > 0 and r["us_per_pose"] > 0


# --- the CLI -------------------------------------------------------------------------------------
@pytest.mark.parametrize("ext", [".ply", ".obj", ".glb", ".stl"])
def test_cli_export_every_format(tmp_path, ext, model):
    out = tmp_path / f"hand{ext}"
    assert main(["-q", "model", "export", "--pose", "pinch", "-o", str(out)]) == 0
    loaded = trimesh.load(out, force="mesh")
    expected = model.mesh(named_pose("pinch"))
    assert len(loaded.faces) == len(expected.faces)
    np.testing.assert_allclose(loaded.bounds, expected.bounds, atol=1e-5)


def test_cli_export_keypoints_left_and_scale(tmp_path):
    out, kpf = tmp_path / "hand.ply", tmp_path / "kp.json"
    vec = " ".join(f"{v:.17g}" for v in named_pose("point"))
    assert main(["-q", "model", "export", "--pose-vector", vec, "--hand-scale", "0.9", "--left",
                 "-o", str(out), "--keypoints", str(kpf)]) == 0
    data = json.loads(kpf.read_text())
    assert data["names"] == list(KEYPOINT_NAMES)
    expected = HandModel.load(hand_scale=0.9, handedness="left").forward(named_pose("point")).keypoints[0]
    np.testing.assert_allclose(data["keypoints_m"], expected, atol=1e-6)
    assert trimesh.load(out, force="mesh").bounds[0][0] == pytest.approx(
        HandModel.load(hand_scale=0.9, handedness="left").mesh(named_pose("point")).bounds[0][0], abs=1e-6)


def test_cli_export_projects_out_of_range_poses(tmp_path, capsys):
    kpf = tmp_path / "kp.json"
    vec = "0 0 0 2 0 0 0.5 " + " ".join(["3"] * 16)
    assert main(["model", "export", "--pose-vector", vec, "-o", str(tmp_path / "h.stl"), "--keypoints", str(kpf)]) == 0
    assert "outside the pose space" in capsys.readouterr().out
    pose = np.array(json.loads(kpf.read_text())["pose"])
    np.testing.assert_allclose(pose, project_to_pose_space(parse_pose_vector(vec)))


@pytest.mark.parametrize("args,message", [
    (["-o", "{d}/hand.xyz"], "unknown mesh format"),
    (["-o", "{d}/missing/hand.ply"], "does not exist"),
    (["--pose-vector", "1 2 3", "-o", "{d}/hand.ply"], "expected 23 numbers"),
    (["--pose", "fist", "--pose-vector", "1", "-o", "{d}/hand.ply"], "not both"),
    (["--hand-scale", "-2", "-o", "{d}/hand.ply"], "must be > 0"),
    (["-o", "{d}/hand.ply", "--keypoints", "{d}/kp.txt"], "must end in .json"),
    (["--config", "{d}/nope.toml", "-o", "{d}/hand.ply"], "no such configuration file"),
])
def test_cli_export_errors_are_one_line_exit_2(tmp_path, capsys, args, message):
    code = main(["model", "export"] + [a.format(d=tmp_path) for a in args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.glob("hand.*"))


def test_cli_export_unknown_pose_name(capsys, tmp_path):
    assert main(["model", "export", "--pose", "wave", "-o", str(tmp_path / "h.ply")]) == 2


def test_cli_info(capsys):
    assert main(["model", "info"]) == 0
    out = capsys.readouterr().out
    for text in ("thumb_cmc_aa", "110.0°", "hand length 190.0 mm", "torsion 45°", "38-node"):
        assert text in out
    assert main(["model", "info", "--json", "--left"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["handedness"] == "left" and len(data["primitives"]) == 37 and data["pose_names"] == list(POSE_NAMES)
