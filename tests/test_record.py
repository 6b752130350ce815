"""``handtrack record``: the capture pipeline against a synthetic camera.

:class:`SyntheticCamera` is the one fake the project allows: it sits at the
hardware boundary, behind the same :class:`~handtrack_cli.record.Driver`
interface as the libfreenect and pyrealsense2 drivers, and is selected
through the command's documented test hook ``--driver-factory
test_record:SyntheticCamera --driver-options JSON``. Everything past the
driver (queue, writer thread, PNG files, session.json, CLI) is the real code.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import check_format

from handtrack_cli.camera import Intrinsics
from handtrack_cli.capture import (
    CapturedFrame,
    DeviceLost,
    Driver,
    Recorder,
    depth_units_to_mm,
    preview_image,
)
from handtrack_cli.cli import main
from handtrack_cli.io import Session, parse_session_json

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
FACTORY = "test_record:SyntheticCamera"


class SyntheticCamera(Driver):
    """A camera whose frame ``i`` is computable: rgb[v, u] = (i % 256, u % 256, v % 256),
    depth[v, u] = 400 + 10 i + u mm (0 in the first column), timestamp i / fps on its own clock.

    ``realtime`` paces frames at ``fps`` on the host clock; ``disconnect_after``
    makes it raise DeviceLost after that many frames (an unplugged camera);
    ``noise`` makes frames incompressible (640x480 noise is slow to encode as
    PNG: a writer slower than the camera) while pixel (0, 0) still holds i.
    """

    device = "synthetic-camera"

    def __init__(self, width: int = 32, height: int = 24, fps: float = 30.0, realtime: bool = True,
                 disconnect_after: int | None = None, noise: bool = False):
        self.width, self.height, self.fps = width, height, fps
        self.intrinsics = Intrinsics(fx=50.0, fy=51.0, cx=15.5, cy=11.5)
        self.realtime, self.disconnect_after, self.noise = realtime, disconnect_after, noise
        self.i = 0
        self.started = self.stopped = False

    def start(self) -> None:
        self.started = True
        self.t0 = time.monotonic()
        if self.noise:
            rng = np.random.default_rng(0)
            self._rgb = [rng.integers(0, 256, (self.height, self.width, 3), dtype=np.uint8) for _ in range(3)]
            self._depth = [rng.integers(1, 65535, (self.height, self.width), dtype=np.uint16) for _ in range(3)]

    def read(self) -> CapturedFrame:
        i = self.i
        if self.disconnect_after is not None and i >= self.disconnect_after:
            raise DeviceLost("synthetic camera unplugged")
        if self.realtime:
            delay = self.t0 + i / self.fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        if self.noise:
            rgb, depth = self._rgb[i % 3].copy(), self._depth[i % 3].copy()
            rgb[0, 0, 0] = i % 256
        else:
            rgb, depth = expected_frame(i, self.width, self.height)
        self.i += 1
        return CapturedFrame(rgb=rgb, depth=depth, timestamp_s=100.0 + i / self.fps)

    def stop(self) -> None:
        self.stopped = True


def expected_frame(i: int, width: int = 32, height: int = 24) -> tuple[np.ndarray, np.ndarray]:
    u = np.arange(width)[None, :]
    v = np.arange(height)[:, None]
    rgb = np.zeros((height, width, 3), np.uint8)
    rgb[..., 0] = i % 256
    rgb[..., 1] = u % 256
    rgb[..., 2] = v % 256
    depth = np.broadcast_to(400 + 10 * i + u, (height, width)).astype(np.uint16)
    depth[:, 0] = 0
    return rgb, depth


def record(out: Path, *args: str, **options) -> int:
    return main(["-q", "record", str(out), "--driver-factory", FACTORY, "--driver-options", json.dumps(options),
                 *args])


def meta(out: Path) -> dict:
    return json.loads((out / "session.json").read_text())


# --- pure functions -----------------------------------------------------------

def test_depth_units_to_mm_exact():
    units = np.array([[0, 1, 12345, 65535]], np.uint16)
    assert depth_units_to_mm(units, 0.001).tolist() == [[0, 1, 12345, 65535]]
    # D405: 0.1 mm per unit; 12345 -> 1234.5 mm rounds half up to 1235, 1 -> 0.1 mm -> 0
    assert depth_units_to_mm(units, 0.0001).tolist() == [[0, 0, 1235, 6554]]
    # 2 mm per unit saturates at 65535 mm
    assert depth_units_to_mm(units, 0.002).tolist() == [[0, 2, 24690, 65535]]
    assert depth_units_to_mm(units, 0.002).dtype == np.uint16


def test_preview_image_exact():
    rgb = np.full((1, 4, 3), 7, np.uint8)
    depth = np.array([[0, 400, 1200, 3000]], np.uint16)
    img = preview_image(rgb, depth, near_mm=400, far_mm=2000)
    assert img.shape == (1, 8, 3) and img.dtype == np.uint8
    assert (img[:, :4] == 7).all()
    # 1200 mm: (2000 - 1200) * 255 / 1600 = 127.5 -> 128
    assert img[0, 4:].tolist() == [[255, 0, 0], [255, 255, 255], [128, 128, 128], [0, 0, 0]]


# --- the CLI against the synthetic camera ---------------------------------------

def test_record_frames_writes_exact_valid_session(tmp_path):
    out = tmp_path / "s"
    assert record(out, "--frames", "10", realtime=False) == 0
    check_format("session", out)
    m = meta(out)
    assert m["frame_count"] == 10 and m["device"] == "synthetic-camera"
    assert (m["width"], m["height"], m["fps"]) == (32, 24, 30.0)
    assert m["intrinsics"] == {"fx": 50.0, "fy": 51.0, "cx": 15.5, "cy": 11.5}
    assert m["timestamps_s"] == pytest.approx([i / 30.0 for i in range(10)], abs=1e-9)
    assert "0 frames dropped" in m["notes"] or "no frames dropped" in m["notes"]
    s = Session(out)
    for i in range(10):
        f = s.read(i)
        rgb, depth = expected_frame(i)
        np.testing.assert_array_equal(f.rgb, rgb)
        np.testing.assert_array_equal(f.depth, depth)


def test_record_seconds_uses_device_clock(tmp_path):
    out = tmp_path / "s"
    # 100 fps on the camera's clock: frames at t = 0.00 ... 0.49 s are inside 0.5 s
    assert record(out, "--seconds", "0.5", realtime=False, fps=100.0) == 0
    m = meta(out)
    assert m["frame_count"] == 50
    assert m["timestamps_s"][-1] == pytest.approx(0.49)
    check_format("session", out)


def test_record_device_disconnect_keeps_frames(tmp_path, capsys):
    out = tmp_path / "s"
    assert record(out, realtime=False, disconnect_after=7) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "camera lost (synthetic camera unplugged)" in err[0] and "7 frames" in err[0]
    assert meta(out)["frame_count"] == 7
    check_format("session", out)


def test_record_writer_slower_than_camera_drops_and_counts(tmp_path, capsys):
    """A slow disk: incompressible 640x480 frames at 1000 fps; the writer cannot
    keep up, the capture never waits, frames are dropped and counted."""
    out = tmp_path / "s"
    rc = main(["record", str(out), "--frames", "25", "--queue-frames", "2", "--driver-factory", FACTORY,
               "--driver-options", json.dumps({"width": 640, "height": 480, "fps": 1000.0, "noise": True})])
    assert rc == 0
    summary = capsys.readouterr().out
    m = meta(out)
    assert m["frame_count"] == 25
    ts = np.array(m["timestamps_s"])
    dropped = int(round(ts[-1] * 1000)) + 1 - 25  # camera frame numbers are t * fps
    assert dropped > 0
    assert f"{dropped} dropped" in summary and f"{dropped} frames dropped" in m["notes"]
    assert (np.diff(ts) > 0).all()
    s = Session(out)
    for i in (0, 12, 24):  # the frame on disk is the camera frame its timestamp names
        assert s.read(i).rgb[0, 0, 0] == round(ts[i] * 1000) % 256
    check_format("session", out)


def test_record_full_disk_ends_with_valid_session(tmp_path, capsys):
    """Frame 4's depth file is /dev/full: the kernel answers ENOSPC to the writer."""
    out = tmp_path / "s"
    (out / "depth").mkdir(parents=True)
    os.symlink("/dev/full", out / "depth" / "000004.png")
    assert record(out, "--frames", "10", realtime=False) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no space left on device" in err[0] and str(out) in err[0]
    not_written = re.search(r"(\d+) not written", err[0])  # the camera frames produced before the stop
    assert "4 frames" in err[0] and not_written and 1 <= int(not_written.group(1)) <= 6
    assert meta(out)["frame_count"] == 4
    assert not (out / "rgb" / "000004.png").exists() and not (out / "depth" / "000004.png").exists()
    check_format("session", out)


def test_record_sigint_subprocess(tmp_path):
    out = tmp_path / "s"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), str(REPO), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "handtrack_cli.cli", "-q", "record", str(out),
                             "--driver-factory", FACTORY, "--driver-options", json.dumps({"fps": 30.0})],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        count = 0
        while count < 5:  # session.json is kept current (and valid) while recording
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "recording did not start"
            time.sleep(0.1)
            if (out / "session.json").exists():
                count = parse_session_json(out / "session.json").frame_count
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    check_format("session", out)
    m = meta(out)
    assert m["frame_count"] >= 5
    assert len(list((out / "rgb").glob("*.png"))) == m["frame_count"] == len(list((out / "depth").glob("*.png")))


def test_recorder_api_stops_driver_and_reports(tmp_path):
    cam = SyntheticCamera(realtime=False, disconnect_after=3)
    cam.start()
    rec = Recorder(cam, tmp_path / "s", queue_frames=8)
    result = rec.run()
    assert cam.stopped
    assert (result.written, result.captured, result.dropped, result.stop_reason) == (3, 3, 0, "device lost")


# --- user errors -------------------------------------------------------------------

@pytest.mark.parametrize("device, module, hint", [
    ("kinect", "freenect", "apt-get install libfreenect-dev && pip install 'handtrack[kinect]'"),
    ("realsense", "pyrealsense2", "pip install 'handtrack[realsense]'"),
])
def test_missing_driver_is_one_line_with_install_command(tmp_path, capsys, device, module, hint):
    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed here")
    assert main(["record", str(tmp_path / "s"), "--device", device]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and hint in err[0] and module in err[0]
    assert not (tmp_path / "s").exists()


def test_auto_without_any_driver_names_both(tmp_path, capsys):
    if importlib.util.find_spec("freenect") or importlib.util.find_spec("pyrealsense2"):
        pytest.skip("a camera driver is installed here")
    assert main(["record", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no camera: realsense:" in err and "; kinect:" in err and "\n" not in err


@pytest.mark.parametrize("args", [["--frames", "3", "--seconds", "1"], ["--frames", "0"], ["--seconds", "-1"],
                                  ["--queue-frames", "0"]])
def test_impossible_parameters_exit_2(tmp_path, args):
    assert record(tmp_path / "s", *args) == 2
    assert not (tmp_path / "s").exists()


def test_existing_session_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "s"
    assert record(out, "--frames", "2", realtime=False) == 0
    before = (out / "session.json").read_text()
    assert record(out, "--frames", "3", realtime=False) == 2
    assert "already holds a session" in capsys.readouterr().err
    assert (out / "session.json").read_text() == before
    assert record(out, "--frames", "3", "--overwrite", realtime=False) == 0
    assert meta(out)["frame_count"] == 3
    assert record(out, "--frames", "1", "--overwrite", realtime=False) == 0  # no stale frames survive
    assert meta(out)["frame_count"] == 1
    check_format("session", out)
    assert len(list((out / "rgb").glob("*.png"))) == 1


def test_bad_driver_factory_is_one_line(tmp_path, capsys):
    assert main(["record", str(tmp_path / "s"), "--driver-factory", "no_such_module:X"]) == 2
    assert "cannot load" in capsys.readouterr().err
