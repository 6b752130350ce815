"""The report in a real browser: headless Chromium loads it, every image decodes, nothing is clipped at a
1280-pixel-wide window, no line of its text is hundreds of characters long; the screenshot of `report
--screenshot`. Skipped, with the reason, where Chromium is not installed or cannot start."""

from __future__ import annotations

import cv2
import pytest
from test_report import parse, rendered_run

from handtrack_cli.analysis import BrowserError, find_chromium, measure_page
from handtrack_cli.cli import main

WINDOW_PX = 1280
LONGEST_LINE = 300  # characters


@pytest.fixture(scope="module")
def chromium(tmp_path_factory):
    """Chromium's path, after a trivial page loaded in it; the module is skipped where it cannot."""
    exe = find_chromium()
    if exe is None:
        pytest.skip("no Chromium on PATH (Debian package chromium; make system installs it)")
    probe = tmp_path_factory.mktemp("probe") / "probe.html"
    probe.write_text("<!DOCTYPE html><html><body><p>probe</p></body></html>", encoding="utf-8")
    try:
        measure_page(probe)
    except BrowserError as e:
        pytest.skip(f"Chromium cannot run here: {e}")
    return exe


@pytest.fixture(scope="module")
def report(chromium, tmp_path_factory):
    """A report with ground truth of a rendered session, its screenshot, and what Chromium measured on it in a
    1280-pixel-wide window: (page, screenshot, PageMeasure)."""
    root = tmp_path_factory.mktemp("browser")
    poses, _ = rendered_run(root, frames=10)
    page, shot = root / "report.html", root / "report.png"
    assert main(["-q", "report", str(poses), "-o", str(page), "--screenshot", str(shot)]) == 0
    return page, shot, measure_page(page, width=WINDOW_PX)


def test_every_image_decodes_and_nothing_is_clipped(report):
    """Each <img> of the page decodes in Chromium and the page fits a 1280-pixel-wide window, details open."""
    page, _, measured = report
    parsed = parse(page)
    images = sum(len(v) for v in parsed.pictures.values()) + len(parsed.figures)
    assert len(measured.images) == images >= 20  # 8 filmstrip + 8 worst + plots
    undecoded = [i["alt"] for i in measured.images if i["width"] <= 0 or i["height"] <= 0]
    assert not undecoded, undecoded
    assert measured.window_width == WINDOW_PX
    assert measured.scroll_width <= WINDOW_PX, measured.scroll_width


def test_no_visible_line_is_hundreds_of_characters(report):
    """The rendered text (innerText, every <details> open) has no line of 300 characters or more."""
    _, _, measured = report
    assert measured.lines > 100  # the tables and the TOML were measured, open
    assert len(measured.longest_line) < LONGEST_LINE, measured.longest_line[:120]


def test_the_checks_catch_a_bad_page(chromium, tmp_path):
    """A broken image, a too-wide block and a long line are each seen: the checks above can fail."""
    page = tmp_path / "bad.html"
    page.write_text('<!DOCTYPE html><html><body><img alt="broken" src="data:image/png;base64,AAAA">'
                    '<div style="width: 2000px">wide</div><details><summary>s</summary><p>' + "x" * 1000 +
                    "</p></details></body></html>", encoding="utf-8")
    measured = measure_page(page, width=WINDOW_PX)
    assert measured.images == [{"alt": "broken", "width": 0, "height": 0}]
    assert measured.scroll_width >= 2000
    assert len(measured.longest_line) == 1000  # inside a closed <details>: opened before measuring


def test_report_screenshot(report):
    """report --screenshot writes a 1280-pixel-wide PNG of the page's top, with the page drawn in it."""
    _, shot, _ = report
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[1] == WINDOW_PX and image.shape[0] >= 800
    assert image.std() > 20  # text and pictures, not a blank window
