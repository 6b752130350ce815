"""handtrack report: a self-contained HTML page with its plots, from real poses.h5 / ground_truth.h5 files."""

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

from handtrack_cli.analysis import config_rows, stage_order, unattributed_seconds
from handtrack_cli.cli import cli, main
from handtrack_cli.io import read_poses, write_ground_truth


class Page(HTMLParser):
    """Collects the figures (id -> decoded PNG) and every URL-bearing attribute of a page."""

    def __init__(self):
        super().__init__()
        self.figures: dict[str, np.ndarray] = {}
        self.urls: list[str] = []
        self.text: list[str] = []
        self._figure = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "figure":
            self._figure = a.get("id")
        for key in ("src", "href"):
            if key in a:
                self.urls.append(a[key])
        if tag == "img":
            src = a["src"]
            assert src.startswith("data:image/png;base64,")
            png = np.frombuffer(base64.b64decode(src.split(",", 1)[1]), dtype=np.uint8)
            self.figures[self._figure] = cv2.imdecode(png, cv2.IMREAD_COLOR)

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
    poses, session = run
    out = tmp_path / "report.html"
    r = CliRunner().invoke(cli, ["report", str(poses), "-o", str(out)])  # ground truth found via the attribute
    assert r.exit_code == 0, r.output
    page = parse(out)
    assert set(page.figures) == {"plot-score", "plot-timing", "plot-modules", "plot-phases", "plot-error",
                                 "plot-success"}
    for key, img in page.figures.items():
        assert img is not None and img.shape[0] >= 150 and img.shape[1] >= 300, key
        assert img.std() > 10, key  # something is drawn
    assert all(u.startswith("data:") for u in page.urls)  # self-contained
    text = " ".join(page.text)
    assert "frames per second" in text and "5" in text  # 20 frames in 4 s
    assert "mean error" in text and "pso.particles" in text and "render.backend" in text
    assert str(session / "ground_truth.h5") in text or "ground_truth.h5" in text
    assert "1 no hand" in text and "1 re-initialised" in text
    assert "Error per keypoint" in text and "little_tip" in text


def test_report_without_ground_truth_and_with_session(run, tmp_path):
    poses, session = run
    (session / "ground_truth.h5").rename(tmp_path / "gt.h5")
    out = tmp_path / "r1.html"
    assert main(["-q", "report", str(poses), "-o", str(out)]) == 0
    page = parse(out)
    assert "plot-error" not in page.figures and "plot-success" not in page.figures
    assert "Error per keypoint" not in " ".join(page.text)
    assert "plot-score" in page.figures and "plot-phases" in page.figures
    other = write_session(tmp_path / "other", frames=20, width=8, height=8)
    (tmp_path / "gt.h5").rename(other / "ground_truth.h5")
    out2 = tmp_path / "r2.html"
    assert main(["-q", "report", str(poses), "--session", str(other), "-o", str(out2)]) == 0
    assert "plot-success" in parse(out2).figures


def test_report_errors_are_one_line(run, tmp_path, capsys):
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
    p = read_poses(run[0])
    assert stage_order(p.timing) == ["load", "preprocess", "skin", "isolate", "kinematics", "render", "objective",
                                     "optimise"]
    # write_poses gives each of the 8 stages total / 10: 0.2 s total leaves 0.04 s unattributed
    np.testing.assert_allclose(unattributed_seconds(p.timing), 0.04, atol=1e-6)
    assert unattributed_seconds({"a": np.ones(2)}) is None
    assert ("pso.particles", "16") in config_rows(p)


def test_report_of_an_empty_run(tmp_path):
    poses = write_poses(tmp_path / "empty.h5", np.zeros(0, dtype=int), np.zeros((0, 21, 3)), [])
    out = tmp_path / "empty.html"
    assert main(["-q", "report", str(poses), "-o", str(out)]) == 0
    assert "plot-score" in parse(out).figures
    assert json.loads(read_poses(poses).attrs["config"])
