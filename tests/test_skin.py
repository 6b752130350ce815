"""Skin colour model: thresholds (eqs. 3.11-3.12), classification, hysteresis, training on every layout."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from conftest import check_format
from hypothesis import given, settings
from hypothesis import strategies as st

from handtrack_cli.cli import main
from handtrack_cli.errors import FormatError
from handtrack_cli.observe import (
    SKIN_NON,
    SKIN_STRONG,
    SKIN_WEAK,
    SkinModel,
    hysteresis,
    model_from_histogram,
    probability_for_radius,
    radius_for_probability,
    rgb_to_uv,
)

UCI = __import__("pathlib").Path(__file__).resolve().parents[1].parent / "shared/data/uci-skin/Skin_NonSkin.txt"

# Skin colours of the fixtures (RGB) and a non-skin colour far from them.
A, B, C = (200, 130, 110), (190, 140, 100), (170, 120, 110)  # UV (109, 173), (103, 163), (116, 160)
NON = (20, 60, 220)


def uv_of(rgb) -> np.ndarray:
    u, v = rgb_to_uv(np.array([[rgb]], dtype=np.uint8))
    return np.array([u[0, 0], v[0, 0]], dtype=np.float64)


# --------------------------------------------------------------------------- thresholds

def test_radius_for_probability_appendix_c():
    # a = sqrt(-2 ln(1 - p)), by hand:
    assert radius_for_probability(0.40) == pytest.approx(math.sqrt(-2 * math.log(0.60)), abs=1e-12)
    assert radius_for_probability(0.40) == pytest.approx(1.010768, abs=1e-6)  # facts.md erratum: not 1.18
    assert radius_for_probability(0.65) == pytest.approx(1.449015, abs=1e-6)  # the thesis's 1.45
    assert radius_for_probability(0.50) == pytest.approx(1.177410, abs=1e-6)  # the thesis's 1.18 is p = 0.5
    assert radius_for_probability(0.0) == 0.0
    p = np.linspace(0, 0.99, 23)
    np.testing.assert_allclose(probability_for_radius(radius_for_probability(p)), p, atol=1e-12)
    assert probability_for_radius(2.0) == pytest.approx(1 - math.exp(-2.0), abs=1e-15)
    with pytest.raises(ValueError):
        radius_for_probability(1.0)
    with pytest.raises(ValueError):
        probability_for_radius(-1.0)


def test_radius_probability_matches_a_monte_carlo_gaussian():
    # Eq. 3.11 is the fraction of a 2D Gaussian inside the Mahalanobis radius.
    model = SkinModel([110.0, 150.0], [[80.0, -60.0], [-60.0, 120.0]])
    rng = np.random.default_rng(0)
    samples = rng.multivariate_normal(model.mean, model.covariance, 200_000)
    inside = model.radius(samples) <= model.strong_radius
    assert inside.mean() == pytest.approx(0.40, abs=0.005)


# --------------------------------------------------------------------------- classification

def test_lut_classes_on_the_axes_of_a_diagonal_model():
    # sigma_u = 10, sigma_v = 5: the radius of (u, v) is sqrt(((u-128)/10)^2 + ((v-100)/5)^2).
    m = SkinModel([128.0, 100.0], [[100.0, 0.0], [0.0, 25.0]])
    lut = m.lut()
    assert lut.shape == (256, 256) and lut.dtype == np.uint8
    assert lut[128, 100] == SKIN_STRONG
    assert lut[138, 100] == SKIN_STRONG   # r = 1.0 <= 1.0108
    assert lut[139, 100] == SKIN_WEAK     # r = 1.1
    assert lut[128, 107] == SKIN_WEAK     # r = 1.4 <= 1.449
    assert lut[128, 108] == SKIN_NON      # r = 1.6
    assert lut[142, 100] == SKIN_WEAK     # r = 1.4
    assert lut[143, 100] == SKIN_NON      # r = 1.5
    assert set(np.unique(lut)) == {SKIN_NON, SKIN_WEAK, SKIN_STRONG}
    # the strong region holds exactly the grid points inside the ellipse
    u, v = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    r2 = ((u - 128) / 10.0) ** 2 + ((v - 100) / 5.0) ** 2
    np.testing.assert_array_equal(lut == SKIN_STRONG, r2 <= -2 * math.log(0.6))


def test_classify_an_image_is_the_lut_of_its_uv():
    m = SkinModel.load()
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    yuv = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV)
    np.testing.assert_array_equal(m.classify(rgb), m.lut()[yuv[..., 1], yuv[..., 2]])
    with pytest.raises(ValueError):
        m.classify(rgb[..., 0])


def test_classify_uv_is_the_lut_and_the_adapted_classes_blend_it_with_the_prior():
    """``classify_uv`` gives the LUT's classes; adapted, the classes are the stronger of prior and adapted model."""
    from handtrack_cli.config import AdaptConfig
    from handtrack_cli.observe import AdaptiveSkin

    m = SkinModel.load()
    u, v = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    np.testing.assert_array_equal(m.classify_uv(u.astype(np.uint8), v.astype(np.uint8)), m.lut())
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    rgb[10:30, 10:50] = (150, 110, 90)
    adaptive = AdaptiveSkin(m, AdaptConfig())
    hand = np.zeros((40, 60), bool)
    hand[10:30, 10:50] = True
    assert adaptive.update(rgb, hand)
    yuv = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV)
    both = np.maximum(m.lut(), adaptive.model.lut())[yuv[..., 1], yuv[..., 2]]
    np.testing.assert_array_equal(adaptive.classify(rgb), both)



def test_restored_moments_give_the_adapted_model_and_go_on_adapting_alike():
    """An AdaptiveSkin restored from another's moments (what poses.h5 stores for --resume) has its model to the
    bit, classifies alike and stays equal after one more update; zero updates restore the prior."""
    from handtrack_cli.config import AdaptConfig
    from handtrack_cli.observe import AdaptiveSkin

    m = SkinModel.load()
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (40, 60, 3), dtype=np.uint8) for _ in range(3)]
    hand = np.zeros((40, 60), bool)
    hand[10:30, 10:50] = True
    for k, rgb in enumerate(frames):
        rgb[hand] = (150 + 5 * k, 110, 90)
    first = AdaptiveSkin(m, AdaptConfig())
    for rgb in frames[:2]:
        assert first.update(rgb, hand)
    second = AdaptiveSkin(m, AdaptConfig())
    second.restore(*first.moments())
    assert second.model.to_json() == first.model.to_json()
    np.testing.assert_array_equal(second.classify(frames[2]), first.classify(frames[2]))
    first.update(frames[2], hand)
    second.update(frames[2], hand)
    assert second.moments()[0] == first.moments()[0] == 3
    np.testing.assert_array_equal(second.moments()[2], first.moments()[2])
    second.restore(0, None, None)
    assert second.model is m and second.moments() == (0, None, None)

def test_packaged_default_is_table_b1c_and_valid(tmp_path):
    m = SkinModel.load()
    np.testing.assert_array_equal(m.mean, [112.8, 157.0])
    np.testing.assert_array_equal(m.covariance, [[78.4, -83.0], [-83.0, 165.5]])
    assert (m.strong_probability, m.weak_probability) == (0.40, 0.65)
    m.save(tmp_path / "m.json")
    check_format("skin", tmp_path / "m.json")
    back = SkinModel.load(tmp_path / "m.json")
    np.testing.assert_array_equal(back.lut(), m.lut())


def test_bad_model_files_are_format_errors(tmp_path):
    p = tmp_path / "bad.json"
    with pytest.raises(FormatError, match="no such skin model"):
        SkinModel.load(p)
    p.write_text("{nope")
    with pytest.raises(FormatError, match="not valid JSON"):
        SkinModel.load(p)
    d = SkinModel.load().to_dict()
    d["covariance"] = [[1.0, 2.0], [2.0, 1.0]]
    p.write_text(json.dumps(d))
    with pytest.raises(FormatError, match="positive definite") as e:
        SkinModel.load(p)
    assert str(p) in str(e.value)


@pytest.mark.parametrize("mean, message", [([0.44, 0.61], "not 8-bit U, V (0..255); 0..1 units?"),
                                           ([112.8, 300.0], "not 8-bit U, V (0..255)")])
def test_a_model_whose_mean_is_not_8_bit_uv_is_refused_by_the_reader_and_the_check(tmp_path, mean, message):
    from handtrack_cli.io.check import check_skin
    d = SkinModel.load().to_dict()
    d["mean"] = mean
    p = tmp_path / "units.json"
    p.write_text(json.dumps(d))
    with pytest.raises(FormatError, match=message.replace("(", r"\(").replace(")", r"\)").replace("?", r"\?")):
        SkinModel.load(p)
    assert any(message in line for line in check_skin(p))


def test_a_model_without_its_thresholds_is_refused_as_check_refuses_it(tmp_path):
    from handtrack_cli.io.check import check_skin
    d = SkinModel.load().to_dict()
    del d["weak_probability"]
    p = tmp_path / "partial.json"
    p.write_text(json.dumps(d))
    with pytest.raises(FormatError, match="missing key 'weak_probability'"):
        SkinModel.load(p)
    assert any("missing key 'weak_probability'" in line for line in check_skin(p))


_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
                     lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                     max_leaves=12)


@settings(max_examples=150, deadline=None)
@given(mean=_json, cov=_json, strong=_json, weak=_json, samples=_json, extra=_json)
def test_model_reader_never_fails_other_than_format_error(mean, cov, strong, weak, samples, extra):
    d = {"format": "handtrack-skin", "version": 1, "color_space": "uv", "mean": mean, "covariance": cov,
         "strong_probability": strong, "weak_probability": weak, "samples": samples, "datasets": extra}
    try:
        m = SkinModel.from_dict(d, "fuzz.json")
    except FormatError as e:
        assert "fuzz.json" in str(e)
    else:
        assert m.lut().shape == (256, 256)


# --------------------------------------------------------------------------- hysteresis

def test_hysteresis_keeps_weak_8_connected_to_strong_only():
    S, W = SKIN_STRONG, SKIN_WEAK
    classes = np.array([
        [S, S, 0, 0, 0, 0, 0, 0],
        [S, S, 0, 0, 0, W, W, 0],
        [0, 0, W, 0, 0, W, W, 0],   # (2, 2) touches strong only diagonally
        [0, 0, 0, W, 0, 0, 0, 0],   # ... and (3, 3) touches it through (2, 2)
        [0, 0, 0, 0, 0, 0, 0, 0],
        [W, 0, 0, 0, 0, 0, 0, S],   # isolated weak; isolated strong
    ], dtype=np.uint8)
    want = np.zeros(classes.shape, bool)
    want[0:2, 0:2] = True
    want[2, 2] = want[3, 3] = True
    want[5, 7] = True
    np.testing.assert_array_equal(hysteresis(classes), want)
    # dilation of radius 1 (3x3 ellipse = cross): strong grows, and the grown pixels belong to the mask
    grown = hysteresis(classes, dilate_radius=1)
    assert grown[2, 1] and grown[0, 2] and grown[4, 7] and not grown[5, 0] and not grown[1, 5]


# --------------------------------------------------------------------------- training fixtures

def _image(skin_counts: list[tuple[tuple, int]], size=(10, 10)) -> tuple[np.ndarray, np.ndarray]:
    """RGB image whose first pixels (raster order) are the skin colours, the rest NON; and its skin mask."""
    h, w = size
    flat = np.tile(np.array(NON, np.uint8), (h * w, 1))
    skin = np.zeros(h * w, bool)
    at = 0
    for colour, n in skin_counts:
        flat[at:at + n] = colour
        skin[at:at + n] = True
        at += n
    return flat.reshape(h, w, 3), skin.reshape(h, w)


SCENES = [[(A, 20), (B, 10)], [(C, 15), (A, 5)]]


def _expected(scenes=SCENES):
    uv = np.concatenate([np.repeat(uv_of(c)[None], n, axis=0) for scene in scenes for c, n in scene])
    return uv.mean(axis=0), np.cov(uv.T, ddof=1), len(uv)


def _write_rgb(path, rgb):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _write_mask(path, skin, skin_level=255, other=0, colour=False):
    path.parent.mkdir(parents=True, exist_ok=True)
    m = np.where(skin, skin_level, other).astype(np.uint8)
    if colour:  # IBTD: RGB masks, non-skin white, skin any colour
        m = np.stack([m, np.where(skin, 40, 255), m], axis=-1).astype(np.uint8)
    assert cv2.imwrite(str(path), m)


def make_layout(root, layout: str):
    """A data set in a real layout (lossless PNG images so the colours stay exact)."""
    for i, scene in enumerate(SCENES):
        rgb, skin = _image(scene)
        if layout == "fsd_a":
            _write_rgb(root / "origin_images" / f"im{i:05d}.png", rgb)
            _write_mask(root / "skin_masks" / f"im{i:05d}.png", skin, 255, 0)
        elif layout == "fsd_b":
            _write_rgb(root / "Original" / f"p{i}.png", rgb)
            _write_mask(root / "Skin" / f"p{i}_s.png", skin, 0, 255)
        elif layout == "ibtd":
            _write_rgb(root / f"{i:04d}.png", rgb)
            _write_mask(root / "Mask" / f"{i:04d}.bmp", skin, 90, 255, colour=True)
        elif layout == "hgr":
            _write_rgb(root / "original_images" / f"h_{i}.png", rgb)
            _write_mask(root / "skin_masks" / f"h_{i}.bmp", skin, 0, 255)
        elif layout == "pratheepan":
            part = ["FacePhoto", "FamilyPhoto"][i]
            stem = f"photo,{i}"  # the data set has a file name with a comma
            _write_rgb(root / part / f"{stem}.png", rgb)
            _write_mask(root / "Ground_Truth" / f"GroundT_{part}" / f"{stem}.png", skin, 255, 0)
        elif layout == "pairs":
            _write_rgb(root / "img" / f"x{i}.png", rgb)
            _write_mask(root / "lab" / f"x{i}_mask.png", skin, 1, 0)
    return root


@pytest.mark.parametrize("layout,spec", [
    ("fsd_a", "{root}"), ("fsd_b", "{root}"), ("fsd_b", "fsd:{root}"), ("ibtd", "{root}"), ("hgr", "{root}"),
    ("pratheepan", "pratheepan:{root}"), ("pairs", "pairs:{root}/img,{root}/lab"),
])
def test_train_skin_on_each_layout_gives_the_exact_mean_and_covariance(tmp_path, layout, spec):
    root = make_layout(tmp_path / layout, layout)
    out = tmp_path / "skin.json"
    args = ["-q", "train-skin", spec.format(root=root), "-o", str(out), "--workers", "1"]
    if layout == "pairs":
        args += ["--skin-value", "1"]
    assert main(args) == 0
    check_format("skin", out)
    m = SkinModel.load(out)
    mean, cov, n = _expected()
    np.testing.assert_allclose(m.mean, mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.covariance, cov, rtol=0, atol=1e-9)
    assert m.samples == n == 50
    assert m.datasets[0]["images"] == 2 and m.datasets[0]["skin_pixels"] == 50


def test_train_skin_json_is_the_model_alone_on_stdout(tmp_path, capsys):
    import json
    a = make_layout(tmp_path / "a", "hgr")
    capsys.readouterr()
    assert main(["train-skin", f"hgr:{a}", "-o", str(tmp_path / "skin.json"), "--workers", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 50


def test_combined_datasets_in_two_workers_and_inverted_masks(tmp_path, capsys):
    a = make_layout(tmp_path / "a", "hgr")
    b = make_layout(tmp_path / "b", "fsd_a")
    out = tmp_path / "skin.json"
    assert main(["-q", "train-skin", f"hgr:{a}", str(b), "-o", str(out), "--workers", "2"]) == 0
    m = SkinModel.load(out)
    mean, cov, n = _expected(SCENES + SCENES)
    np.testing.assert_allclose(m.mean, mean, atol=1e-9)
    np.testing.assert_allclose(m.covariance, cov, atol=1e-9)
    assert m.samples == 2 * 50 and [d["name"] for d in m.datasets] == ["hgr", "fsd"]
    # inverted, the skin of both fixtures is the single NON colour: a degenerate Gaussian, a user error
    assert main(["train-skin", f"hgr:{a}", str(b), "-o", str(out), "--invert-masks", "--workers", "1"]) == 2
    assert "no usable Gaussian" in capsys.readouterr().err


def test_bad_items_are_reported_counted_and_skipped(tmp_path, capsys):
    root = make_layout(tmp_path / "p", "pairs")
    rgb, skin = _image([(A, 3)])
    _write_rgb(root / "img" / "nomask.png", rgb)                        # an image without a mask
    _write_rgb(root / "img" / "big.png", np.zeros((12, 10, 3), np.uint8))
    _write_mask(root / "lab" / "big.png", np.zeros((10, 10), bool))      # size mismatch
    (root / "img" / "broken.png").write_bytes(b"not a png")
    _write_mask(root / "lab" / "broken.png", skin)                       # unreadable image
    out = tmp_path / "skin.json"
    assert main(["train-skin", f"pairs:{root}/img,{root}/lab", "--skin-value", "1", "-o", str(out),
                 "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert "skipped 3 item(s)" in err
    assert "nomask.png: no mask" in err and "broken.png: unreadable image" in err and "big.png" in err
    m = SkinModel.load(out)
    assert m.datasets[0]["images"] == 2 and m.samples == 50


def test_no_skin_pixels_and_bad_specs_are_one_line_errors(tmp_path, capsys):
    root = tmp_path / "p"
    rgb, skin = _image([])
    _write_rgb(root / "img" / "a.png", rgb)
    _write_mask(root / "lab" / "a.png", skin)
    assert main(["train-skin", f"pairs:{root}/img,{root}/lab", "-o", str(tmp_path / "s.json")]) == 2
    err = capsys.readouterr().err
    assert "no skin pixels" in err and err.count("\n") == 1
    assert not (tmp_path / "s.json").exists()
    assert main(["train-skin", str(tmp_path), "-o", str(tmp_path / "s.json")]) == 2
    assert "cannot tell the data set's layout" in capsys.readouterr().err
    assert main(["train-skin", "pairs:/nope,/nada", "-o", str(tmp_path / "s.json")]) == 2
    assert main(["train-skin", str(UCI), "-o", str(tmp_path / "s.json"), "--strong-probability", "0.7"]) == 2
    assert "must lie inside" in capsys.readouterr().err


def test_model_from_histogram_is_exact_for_huge_counts():
    # 10^9 pixels on two colours: the two-pass estimate is exact (eqs. 3.13-3.14).
    h = np.zeros((256, 256), np.int64)
    h[100, 150] = 600_000_000
    h[110, 140] = 400_000_000
    h[104, 160] = 1
    mean, cov, n = model_from_histogram(h)
    x = np.array([[100, 150], [110, 140], [104, 160]], float)
    w = np.array([6e8, 4e8, 1])
    mu = (w[:, None] * x).sum(0) / w.sum()
    d = x - mu
    want = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / (w.sum() - 1)
    np.testing.assert_allclose(mean, mu, rtol=1e-14)
    np.testing.assert_allclose(cov, want, rtol=1e-9)
    assert n == 1_000_000_001


# --------------------------------------------------------------------------- evaluation

def test_evaluation_counts_on_a_drawn_image(tmp_path):
    """skin-eval with the default model on one image whose classes and truth are known pixel by pixel."""
    from handtrack_cli.observe import colours_of_class

    model = SkinModel.load()
    strong = colours_of_class(model, SKIN_STRONG)[0]
    weak = colours_of_class(model, SKIN_WEAK)[0]
    non = colours_of_class(model, SKIN_NON)[0]
    rgb = np.tile(non, (10, 10, 1))
    truth = np.zeros((10, 10), bool)
    rgb[0:4, 0:4] = strong                # 16 strong, all skin
    truth[0:4, 0:4] = True
    rgb[4, 0:4] = weak                    # 4 weak touching strong, skin
    truth[4, 0:4] = True
    rgb[8:10, 7:10] = weak                # 6 isolated weak, non-skin
    truth[0, 9] = True                    # 1 skin pixel the model misses (non-skin colour)
    root = tmp_path / "e"
    _write_rgb(root / "img" / "a.png", rgb)
    _write_mask(root / "lab" / "a.png", truth)
    m = tmp_path / "m.json"
    model.save(m)
    from click.testing import CliRunner

    from handtrack_cli.cli import cli

    r = CliRunner().invoke(cli, ["skin-eval", str(m), f"pairs:{root}/img,{root}/lab", "--json", "--workers", "1"])
    assert r.exit_code == 0, r.output
    ev = json.loads(r.output[r.output.index("{"):])["evaluation"]
    assert ev["strong"]["true_positive_rate"] == pytest.approx(16 / 21)
    assert ev["strong"]["false_positive_rate"] == 0
    sw = ev["strong_or_weak"]
    assert (sw["true_positives"], sw["false_positives"], sw["false_negatives"]) == (20, 6, 1)
    assert sw["precision"] == pytest.approx(20 / 26) and sw["false_positive_rate"] == pytest.approx(6 / 79)
    hy = ev["hysteresis"]
    assert (hy["true_positives"], hy["false_positives"], hy["false_negatives"]) == (20, 0, 1)
    assert hy["f1"] == pytest.approx(2 * 1 * (20 / 21) / (1 + 20 / 21))


@pytest.mark.skipif(not UCI.exists(), reason=f"{UCI} is absent (no ../shared beside the clone)")
def test_uci_round_trip_on_the_shared_file(tmp_path):
    """Train on the real UCI data (B, G, R rows), compare with a direct numpy estimate, hold out 20 %."""
    rows = np.loadtxt(UCI, dtype=np.int64)
    skin = rows[rows[:, 3] == 1]
    rgb = skin[:, [2, 1, 0]].astype(np.uint8)[:, None, :]
    yuv = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV)[:, 0, 1:].astype(np.float64)
    out = tmp_path / "uci.json"
    assert main(["-q", "train-skin", str(UCI), "-o", str(out), "--workers", "1"]) == 0
    m = SkinModel.load(out)
    np.testing.assert_allclose(m.mean, yuv.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(m.covariance, np.cov(yuv.T, ddof=1), atol=1e-8)
    assert m.samples == 50_859

    held = tmp_path / "held.json"
    plot = tmp_path / "uv.png"
    assert main(["-q", "train-skin", f"uci:{UCI}", "-o", str(held), "--holdout", "0.2", "--seed", "3",
                 "--plot", str(plot), "--workers", "2"]) == 0
    check_format("skin", held)
    ev = SkinModel.load(held).evaluation
    assert 0.17 * 245_057 < ev["pixels"] < 0.23 * 245_057
    assert ev["strong_or_weak"]["true_positive_rate"] > 0.5
    assert ev["strong_or_weak"]["false_positive_rate"] < 0.01
    assert ev["strong"]["true_positive_rate"] < ev["strong_or_weak"]["true_positive_rate"]
    assert "hysteresis" not in ev  # rows have no neighbours
    assert cv2.imread(str(plot)).shape[2] == 3
    # the held-out rows were not trained on: train + held-out pixels = all rows
    assert SkinModel.load(held).datasets[0]["pixels"] + ev["pixels"] == 245_057


def test_train_skins_plot_may_be_written_again_in_any_format_but_never_over_a_training_image(tmp_path, capsys):
    root = make_layout(tmp_path / "pairs", "pairs")
    base = ["-q", "train-skin", f"pairs:{root}/img,{root}/lab", "--skin-value", "1", "--workers", "1",
            "-o", str(tmp_path / "s.json")]
    for _ in range(2):  # a re-run replaces its own model and its own (SVG) plot
        assert main([*base, "--plot", str(tmp_path / "h.svg")]) == 0
    image = sorted((root / "img").iterdir())[0]
    before = image.read_bytes()
    capsys.readouterr()
    assert main([*base, "--plot", str(image)]) == 2
    assert "would overwrite an input" in capsys.readouterr().err and image.read_bytes() == before
