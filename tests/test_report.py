"""handtrack report: a self-contained HTML page with its pictures and plots, from real sessions, poses.h5 and
ground_truth.h5 files, the pictures rendered with real OpenGL."""

from __future__ import annotations

import base64
import json
from html.parser import HTMLParser

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import check_format, write_session
from test_evaluate import base_keypoints, write_poses

from handtrack_cli.analysis import (
    config_rows,
    filmstrip_rows,
    stage_order,
    steady_time_limit_ms,
    unattributed_seconds,
    worst_rows,
)
from handtrack_cli.camera import Intrinsics
from handtrack_cli.cli import cli, main
from handtrack_cli.config import Config
from handtrack_cli.io import PoseRow, Poses, PosesWriter, SessionWriter, read_poses, write_ground_truth
from handtrack_cli.model import HandModel
from handtrack_cli.observe import SKIN_STRONG, SkinModel, colours_of_class
from handtrack_cli.pose import named_pose
from handtrack_cli.render import ShadedRenderer


class Page(HTMLParser):
    """Collects the plots (figure id -> decoded PNG), the pictures of each section (section id -> decoded PNGs),
    every URL-bearing attribute and the text of a page."""

    def __init__(self):
        super().__init__()
        self.figures: dict[str, np.ndarray] = {}
        self.pictures: dict[str, list[np.ndarray]] = {}
        self.urls: list[str] = []
        self.text: list[str] = []
        self.tags: list[str] = []
        self._figure = None
        self._section = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        if tag == "figure":
            self._figure = a.get("id")
        if tag == "section":
            self._section = a.get("id")
        for key in ("src", "href"):
            if key in a:
                self.urls.append(a[key])
        if tag == "img":
            src = a["src"]
            assert src.startswith("data:image/png;base64,")
            png = np.frombuffer(base64.b64decode(src.split(",", 1)[1]), dtype=np.uint8)
            image = cv2.imdecode(png, cv2.IMREAD_COLOR)
            if self._figure is not None and self._figure.startswith("plot-"):
                self.figures[self._figure] = image
            else:
                self.pictures.setdefault(self._section, []).append(image)

    def handle_endtag(self, tag):
        if tag == "figure":
            self._figure = None
        if tag == "section":
            self._section = None

    def handle_data(self, data):
        self.text.append(data)


def parse(path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


@pytest.fixture
def run(tmp_path):
    """poses.h5 (20 frames, session attribute "session") beside the session it records, with ground truth."""
    n = 20
    session = write_session(tmp_path / "session", frames=n, width=32, height=24)
    truth = base_keypoints(n)
    write_ground_truth(session / "ground_truth.h5", np.arange(n), truth)
    pred = truth.copy()
    pred[:, :, 0] += np.linspace(0, 0.04, n)[:, None]  # error grows 0 .. 40 mm
    status = np.zeros(n, dtype=int)
    status[5] = 1
    status[6] = 2
    poses = write_poses(tmp_path / "poses.h5", np.arange(n), pred, status, totals=np.full(n, 0.2),
                        config={"pso": {"particles": 16, "generations": 16}, "render": {"backend": "osmesa"}})
    check_format("poses", poses)
    check_format("truth", session / "ground_truth.h5")
    return poses, session


def test_report_contains_its_plots_and_summary(run, tmp_path):
    """The report finds the ground truth through the recorded session and holds every plot and summary row."""
    poses, session = run
    out = tmp_path / "report.html"
    # ground truth found via the attribute; pictures of this random session are left out (see the rendered tests)
    r = CliRunner().invoke(cli, ["report", str(poses), "-o", str(out), "--filmstrip", "0", "--worst", "0"])
    assert r.exit_code == 0, r.output
    page = parse(out)
    assert set(page.figures) == {"plot-error", "plot-joints", "plot-success", "plot-score", "plot-trajectories",
                                 "plot-timing", "plot-modules", "plot-phases"}
    for key, img in page.figures.items():
        assert img is not None and img.shape[0] >= 150 and img.shape[1] >= 300, key
        assert img.std() > 10, key  # something is drawn
    assert all(u.startswith("data:") for u in page.urls)  # self-contained
    assert "script" not in page.tags
    text = " ".join(page.text)
    assert "5.00 frames/s" in text  # 20 frames in 4 s
    assert "mean error" in text and "particles = 16" in text and 'backend = "osmesa"' in text  # the TOML
    assert str(session / "ground_truth.h5") in text or "ground_truth.h5" in text
    assert "1 no hand" in text and "1 re-initialised" in text
    assert "Error per keypoint" in text and "little_tip" in text


def test_report_without_ground_truth_and_with_session(run, tmp_path):
    """Without ground truth the accuracy plots are left out and say so; --session names another session's."""
    poses, session = run
    (session / "ground_truth.h5").rename(tmp_path / "gt.h5")
    out = tmp_path / "r1.html"
    assert main(["-q", "report", str(poses), "-o", str(out), "--filmstrip", "0", "--worst", "0"]) == 0
    page = parse(out)
    assert not {"plot-error", "plot-joints", "plot-success"} & set(page.figures)
    text = " ".join(page.text)
    assert "Error per keypoint" not in text and "No ground truth for this run" in text
    assert "plot-score" in page.figures and "plot-phases" in page.figures and "plot-trajectories" in page.figures
    other = write_session(tmp_path / "other", frames=20, width=8, height=8)
    (tmp_path / "gt.h5").rename(other / "ground_truth.h5")
    out2 = tmp_path / "r2.html"
    assert main(["-q", "report", str(poses), "--session", str(other), "-o", str(out2), "--filmstrip", "0",
                 "--worst", "0"]) == 0
    assert "plot-success" in parse(out2).figures


def test_report_errors_are_one_line(run, tmp_path, capsys):
    """A missing file, directory or session is a one-line error and no report is written."""
    poses, _ = run
    cases = [
        (["report", str(tmp_path / "nope.h5"), "-o", str(tmp_path / "r.html")], "nope.h5: no such file"),
        (["report", str(poses), "-o", str(tmp_path / "no" / "r.html")], "no such directory"),
        (["report", str(poses), "--session", str(tmp_path / "nosession"), "-o", str(tmp_path / "r.html")],
         "no such session directory"),
    ]
    for args, message in cases:
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "r.html").exists()


def test_stage_order_and_unattributed_time(run):
    """Stages come in pipeline order; 'other' is total minus the named stages."""
    p = read_poses(run[0])
    assert stage_order(p.timing) == ["load", "preprocess", "skin", "isolate", "kinematics", "render", "objective",
                                     "optimise"]
    # write_poses gives each of the 8 stages total / 10: 0.2 s total leaves 0.04 s unattributed
    np.testing.assert_allclose(unattributed_seconds(p.timing), 0.04, atol=1e-6)
    assert unattributed_seconds({"a": np.ones(2)}) is None
    assert ("pso.particles", "16") in config_rows(p)


def test_report_of_an_empty_run(tmp_path):
    """A poses.h5 with no rows still gives a page."""
    poses = write_poses(tmp_path / "empty.h5", np.zeros(0, dtype=int), np.zeros((0, 21, 3)), [])
    out = tmp_path / "empty.html"
    assert main(["-q", "report", str(poses), "-o", str(out)]) == 0
    assert "plot-score" in parse(out).figures
    assert json.loads(read_poses(poses).attrs["config"])


def test_a_run_whose_session_is_gone_gets_its_report_and_a_one_line_warning(tmp_path, capsys):
    poses = write_poses(tmp_path / "gone.h5", np.zeros(0, dtype=int), np.zeros((0, 21, 3)), [])
    assert main(["report", str(poses), "-o", str(tmp_path / "gone.html")]) == 0
    err = capsys.readouterr().err.strip()
    assert "no pictures in the report" in err and len(err.splitlines()) == 1, err


# -- pictures of a real rendered session ----------------------------------------------------------------------------

W, H = 160, 120
K = Intrinsics(fx=577.3 / 4, fy=579.4 / 4, cx=(W - 1) / 2, cy=(H - 1) / 2)


def rendered_run(root, frames: int = 12, truth: bool = True):
    """A session of the model hand moving sideways (skin-coloured over grey, its depth in mm, 1.5 m behind) and a
    poses.h5 tracking it with an x error growing 0 .. 22 mm; frame 0 is the slow initialisation, frame 5 "no
    hand". ``truth``: the rendered keypoints are the session's ground_truth.h5. The stored landmarks are the true
    keypoints' projection (presence 0.9; none on the "no hand" frame). Returns (poses path, session)."""
    model, skin = HandModel.load(), SkinModel.load()
    strong = colours_of_class(skin, SKIN_STRONG)[len(colours_of_class(skin, SKIN_STRONG)) // 2]
    poses = [named_pose("open-palm", position_m=(0.03 * np.sin(i / 3), 0.09, 0.5)) for i in range(frames)]
    session = root / "session"
    with ShadedRenderer(W, H, K) as r, SessionWriter(session, W, H, K, fps=15.0, device="test") as w:
        for p in poses:
            _, depth = r.render(model, model.forward(p).primitive_transforms[0])
            rgb = np.where((depth > 0)[..., None], strong, np.array([90, 90, 90], np.uint8)).astype(np.uint8)
            w.write(rgb, np.where(depth > 0, np.rint(depth * 1000), 1500).astype(np.uint16))
    true_kp = model.forward(np.stack(poses)).keypoints
    if truth:
        write_ground_truth(session / "ground_truth.h5", np.arange(frames), true_kp, np.stack(poses))
    attrs = {"config": Config().to_json(), "skin_model": skin.to_json(), "hand_model": json.dumps(model.to_dict()),
             "session": str(session)}
    stages = ("load", "skin", "render", "optimise", "total")
    with PosesWriter(root / "poses.h5", stages, attrs, landmarks=True, skin=True) as pw:
        for i, p in enumerate(poses):
            status = 2 if i == 0 else 1 if i == 5 else 0
            total = 3.0 if i == 0 else 0.1 + 0.01 * (i % 3)
            timing = {"load": 0.1 * total, "skin": 0.1 * total, "render": 0.6 * total, "optimise": 0.1 * total,
                      "total": total}
            est = p.copy()
            est[4] += 0.002 * i
            kp = model.forward(est).keypoints[0]
            if status == 1:
                est, kp = np.full(23, np.nan), np.full((21, 3), np.nan)
            pw.append(PoseRow(i, est.astype(np.float32), kp.astype(np.float32), 0.1 + 0.01 * i,
                              np.zeros(3, np.float32), status, timing,
                              landmarks_uv=None if status == 1 else K.project(true_kp[i]).astype(np.float32),
                              landmarks_presence=np.nan if status == 1 else 0.9,
                              skin_updates=i, skin_uv_mean=np.array([110.0 + i, 150.0]),
                              skin_uv_second_moment=np.outer([110.0 + i, 150.0], [110.0 + i, 150.0]) + 4 * np.eye(2)))
    check_format("session", session)
    check_format("poses", root / "poses.h5")
    return root / "poses.h5", session


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """The report of :func:`rendered_run` with ground truth: (page path, session)."""
    root = tmp_path_factory.mktemp("rendered")
    poses, session = rendered_run(root)
    out = root / "report.html"
    assert main(["-q", "report", str(poses), "-o", str(out)]) == 0
    return out, session


def blue_pixels(bgr: np.ndarray) -> int:
    """Pixels of a BGR picture much bluer than red: the blended model (and the blue and violet bones)."""
    return int(((bgr[..., 0].astype(int) - bgr[..., 2]) > 40).sum())


def test_report_with_ground_truth_has_the_filmstrip_and_the_worst_frames(rendered):
    """Eight evenly spaced pictures show the model over the hand; four worst frames pair estimate and truth."""
    out, _ = rendered
    page = parse(out)
    strip, worst = page.pictures["filmstrip"], page.pictures["worst"]
    assert len(strip) == 8 and len(worst) == 8  # 4 pairs
    assert all(p is not None and p.shape == (240, 320, 3) for p in strip + worst)
    # BGR: the model's blue is blended over the skin-coloured hand in the tracked frames' pictures
    bluish = [blue_pixels(p) for p in strip]
    assert bluish[3] == 0 and min(bluish[:3] + bluish[4:]) > 300, bluish  # row 5 ("no hand") has no model
    text = " ".join(page.text)
    assert "frame 0 · re-initialised" in text and "frame 5 · no hand" in text  # rows 0, 2, 3, 5, 6, 8, 9, 11
    # the worst frames are the last ones (the error grows), worst first, and the truth picture has no model
    assert text.index("frame 11 · tracked") < text.index("frame 10 · tracked")
    for estimate, truth in zip(worst[::2], worst[1::2]):
        assert blue_pixels(estimate) > 3 * blue_pixels(truth), (blue_pixels(estimate), blue_pixels(truth))
    assert "mm max" in text and "F = 0.1" in text
    assert "plot-joints" in page.figures and "plot-trajectories" in page.figures


def test_report_sets_the_fit_against_the_stored_landmarks(rendered):
    """With the session's camera, the page plots the fitted keypoints against the stored landmarks and sums
    them up in the summary (the fit drifts from them by 2 mm a frame)."""
    out, _ = rendered
    page = parse(out)
    assert "plot-landmarks" in page.figures
    text = " ".join(page.text)
    assert "fit against landmarks" in text and "over 11 frames" in text


def test_report_plots_the_adapted_skin_colour_stored_in_the_rows(rendered):
    """A poses.h5 with the skin datasets (skin/*) gets a plot of the adapted skin colour."""
    out, _ = rendered
    assert "plot-skin" in parse(out).figures


def test_landmark_offsets_are_the_median_pixel_distance():
    """Offsets of 3, 4 px give 5 px; a row without a pose or whose network found no hand is NaN."""
    from handtrack_cli.analysis.report import landmark_offsets_px

    kp = np.tile(base_keypoints(1), (3, 1, 1)).astype(np.float32)
    uv = K.project(kp.astype(np.float64)) + [3.0, 4.0]
    kp[1] = np.nan
    poses = Poses(np.arange(3), np.zeros((3, 23), np.float32), kp, np.zeros(3), np.zeros((3, 3)),
                  np.array([0, 1, 0], np.uint8), {}, {}, None, None, uv.astype(np.float32),
                  np.array([0.9, 0.9, 0.5], np.float32))
    offsets = landmark_offsets_px(poses, K, 0.75)
    assert offsets[0] == pytest.approx(5.0, abs=1e-3) and np.isnan(offsets[1:]).all()


def test_report_without_ground_truth_has_the_filmstrip_alone(tmp_path):
    """Without ground truth the filmstrip is drawn and the worst frames and accuracy say why in one line."""
    poses, session = rendered_run(tmp_path, frames=6, truth=False)
    out = tmp_path / "report.html"
    assert main(["-q", "report", str(poses), "-o", str(out), "--filmstrip", "3"]) == 0
    page = parse(out)
    assert len(page.pictures["filmstrip"]) == 3 and "worst" not in page.pictures
    text = " ".join(page.text)
    assert "No ground truth for this run: the worst frames need one" in text
    assert "No ground truth for this run: keypoint errors" in text
    # a run whose session is gone: the filmstrip says so too
    moved = tmp_path / "elsewhere"
    session.rename(moved)
    assert main(["-q", "report", str(poses), "-o", str(out)]) == 0
    page = parse(out)
    assert not page.pictures.get("filmstrip") and "No session to draw the frames from" in " ".join(page.text)


def test_report_tables_are_short_lines(rendered):
    """The configuration is TOML and the hand and skin models are tables: no value is a JSON dump."""
    out, _ = rendered
    page = parse(out)
    text = "".join(page.text)
    assert "[pso]" in text and "particles = 16  #" in text
    assert "segment_lengths_mm" in text and "little_pip_fe" in text and "deg" in text  # hand model and limits
    assert "mean (U, V)" in text and "strong probability" in text
    assert max(len(line) for line in text.splitlines()) < 300
    assert '{"' not in text


def test_frame_choice_and_time_axis():
    """Filmstrip rows are evenly spaced with both ends; worst rows come worst first; the time axis ignores init."""
    np.testing.assert_array_equal(filmstrip_rows(30, 4), [0, 10, 19, 29])
    np.testing.assert_array_equal(filmstrip_rows(3, 8), [0, 1, 2])
    assert len(filmstrip_rows(0)) == 0
    errors = np.array([[1.0, 3.0], [9.0, np.nan], [4.0, 4.0]])
    np.testing.assert_array_equal(worst_rows(np.array([7, 8, 9]), errors, 2), [8, 9])
    totals = np.array([3000.0, 100.0, 120.0, 90.0])
    init = np.array([True, False, False, False])
    assert steady_time_limit_ms(totals, init) == pytest.approx(138.0)
    assert steady_time_limit_ms(totals[1:], init[1:]) is None  # nothing beyond the steady state: no cut
    assert steady_time_limit_ms(totals[:1], init[:1]) is None  # no steady state at all
