"""capture.drivers."""

from __future__ import annotations

import importlib
import json
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..camera import KINECT_V1, Intrinsics
from ..errors import DeviceError

KINECT_INSTALL = "apt-get install libfreenect-dev && pip install 'handtrack[kinect]'"
REALSENSE_INSTALL = "pip install 'handtrack[realsense]'"


@dataclass(frozen=True)
class CapturedFrame:
    """One frame as a driver delivers it.

    ``rgb``: (H, W, 3) uint8, RGB order. ``depth``: (H, W) uint16, depth along
    the optical axis in millimetres on the rgb pixel grid, 0 = no measurement.
    ``timestamp_s``: capture time in seconds on a monotonic clock of the
    driver's choosing (device clock or host); only differences are used.
    """

    rgb: np.ndarray
    depth: np.ndarray
    timestamp_s: float


class DeviceLost(Exception):
    """The camera stopped delivering frames (unplugged, USB error, time-out)."""


class Driver(ABC):
    """The hardware boundary of ``handtrack record``.

    Lifecycle: :meth:`start` (may raise :class:`DeviceError` when no device
    is there), then :meth:`read` repeatedly, then :meth:`stop` (always
    called, also after :class:`DeviceLost`). After :meth:`start` the
    attributes ``width``, ``height`` (pixels), ``fps`` (nominal frame rate),
    ``intrinsics`` (of the colour grid the depth is registered to) and
    ``device`` (the ``session.json`` device name) are set.
    """

    device: str = "unknown"
    width: int = 0
    height: int = 0
    fps: float = 30.0
    intrinsics: Intrinsics = KINECT_V1

    @abstractmethod
    def start(self) -> None:
        """Open the device and start streaming."""

    @abstractmethod
    def read(self) -> CapturedFrame:
        """Block until the next frame; raise :class:`DeviceLost` if none will come."""

    @abstractmethod
    def stop(self) -> None:
        """Stop streaming and release the device (idempotent)."""

    def describe(self) -> str:
        return f"{self.device} {self.width}x{self.height} at {self.fps:g} fps"


# --------------------------------------------------------------------------
# Kinect v1 (libfreenect)
# --------------------------------------------------------------------------

class KinectDriver(Driver):
    """Microsoft Kinect v1 through libfreenect's Python binding (``freenect``).

    Uses the synchronous API: ``freenect.sync_get_depth(index,
    format=freenect.DEPTH_REGISTERED)`` returns ``(depth, timestamp)`` with
    depth a (480, 640) uint16 array in millimetres already registered to the
    RGB camera (0 = unknown), and ``freenect.sync_get_video(index,
    freenect.VIDEO_RGB)`` a (480, 640, 3) uint8 RGB array; both return
    ``None`` when the device cannot be read. Their arrays wrap libfreenect's
    own buffers, so they are copied at once. The binding exposes no
    calibration, so the intrinsics are those of table A.1 (formats.md:
    fx = 577.3, fy = 579.4 at 640x480). Timestamps are taken from the host's
    monotonic clock on arrival (the device's 32-bit tick counter wraps).
    """

    device = "kinect-v1"
    width, height, fps = 640, 480, 30.0
    intrinsics = KINECT_V1

    def __init__(self, index: int = 0):
        try:
            import freenect  # type: ignore[import-not-found]
        except ImportError:
            raise DeviceError(f"Kinect v1 support is not installed (no Python module 'freenect'): "
                              f"{KINECT_INSTALL}") from None
        self._fn = freenect
        self.index = index
        self._started = False

    def _grab(self):
        depth = self._fn.sync_get_depth(self.index, format=self._fn.DEPTH_REGISTERED)
        video = self._fn.sync_get_video(self.index, self._fn.VIDEO_RGB)
        if depth is None or video is None:
            return None
        return CapturedFrame(rgb=np.array(video[0], dtype=np.uint8, copy=True),
                             depth=np.array(depth[0], dtype=np.uint16, copy=True),
                             timestamp_s=time.monotonic())

    def start(self) -> None:
        self._first = self._grab()
        if self._first is None:
            raise DeviceError(f"no Kinect v1 found at index {self.index} (libfreenect could not open it): "
                              f"is it plugged in, powered, and readable by this user (udev rules)?")
        self._started = True

    def read(self) -> CapturedFrame:
        if self._first is not None:
            frame, self._first = self._first, None
            return frame
        frame = self._grab()
        if frame is None:
            raise DeviceLost("Kinect v1 stopped delivering frames (unplugged?)")
        return frame

    def stop(self) -> None:
        if self._started:
            self._started = False
            self._fn.sync_stop()


# --------------------------------------------------------------------------
# Intel RealSense (pyrealsense2)
# --------------------------------------------------------------------------

def depth_units_to_mm(depth_units: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """Device depth units to millimetres: (H, W) uint16 -> (H, W) uint16.

    ``depth_scale_m`` is metres per unit (``depth_sensor.get_depth_scale()``,
    0.001 on D4xx cameras, 0.0001 on D405). Rounds to the nearest mm (halves
    up), keeps 0 as "no measurement" and saturates at 65535 mm.
    """
    units = np.asarray(depth_units)
    if depth_scale_m == 0.001:
        return units.astype(np.uint16, copy=True)
    mm = np.floor(units.astype(np.float64) * (depth_scale_m * 1000.0) + 0.5)
    return np.clip(mm, 0, 65535).astype(np.uint16)


class RealSenseDriver(Driver):
    """Intel RealSense (D4xx, L515, ...) through ``pyrealsense2``.

    Streams z16 depth and rgb8 colour at ``width`` x ``height`` and ``fps``,
    aligns depth to the colour stream with ``rs.align(rs.stream.color)``,
    converts depth units to mm with the sensor's ``get_depth_scale()`` and
    reports the colour stream's own intrinsics (``fx, fy, ppx, ppy``).
    Timestamps are the frameset's ``get_timestamp()`` (ms, device or global
    clock). ``wait_for_frames`` raising (no frame within ``timeout_ms``)
    means the device is lost.
    """

    device = "realsense"

    def __init__(self, width: int = 640, height: int = 480, fps: float = 30.0, serial: str | None = None,
                 timeout_ms: int = 3000):
        try:
            import pyrealsense2 as rs  # type: ignore[import-not-found]
        except ImportError:
            raise DeviceError(f"RealSense support is not installed (no Python module 'pyrealsense2'): "
                              f"{REALSENSE_INSTALL}") from None
        self._rs = rs
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self.serial = serial
        self.timeout_ms = int(timeout_ms)
        self._pipeline = None

    def start(self) -> None:
        rs = self._rs
        if len(rs.context().query_devices()) == 0:
            raise DeviceError("no RealSense camera found (pyrealsense2 sees no device): is it plugged in "
                              "to a USB 3 port?")
        config = rs.config()
        if self.serial:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, int(self.fps))
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, int(self.fps))
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(config)
        except RuntimeError as e:
            raise DeviceError(f"RealSense camera could not stream {self.width}x{self.height} at "
                              f"{self.fps:g} fps ({e})") from None
        self._pipeline = pipeline
        self.depth_scale_m = float(profile.get_device().first_depth_sensor().get_depth_scale())
        k = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.intrinsics = Intrinsics(fx=float(k.fx), fy=float(k.fy), cx=float(k.ppx), cy=float(k.ppy))
        self.width, self.height = int(k.width), int(k.height)
        self._align = rs.align(rs.stream.color)

    def read(self) -> CapturedFrame:
        while True:
            try:
                frames = self._pipeline.wait_for_frames(self.timeout_ms)
            except RuntimeError as e:
                raise DeviceLost(f"RealSense camera stopped delivering frames ({e})") from None
            aligned = self._align.process(frames)
            depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
            if not depth or not color:
                continue  # an incomplete frameset: wait for the next one
            return CapturedFrame(rgb=np.array(color.get_data(), dtype=np.uint8, copy=True),
                                 depth=depth_units_to_mm(np.asanyarray(depth.get_data()), self.depth_scale_m),
                                 timestamp_s=float(frames.get_timestamp()) / 1000.0)

    def stop(self) -> None:
        if self._pipeline is not None:
            pipeline, self._pipeline = self._pipeline, None
            try:
                pipeline.stop()
            except RuntimeError:
                pass  # already stopped by a disconnect


# --------------------------------------------------------------------------
# choosing a driver
# --------------------------------------------------------------------------

DEVICES = ("auto", "kinect", "realsense")


def open_driver(device: str) -> Driver:
    """A started driver for ``device`` (``kinect``, ``realsense`` or ``auto``).

    ``auto`` tries RealSense, then Kinect v1, and reports both failures in one
    line if neither works. Raises :class:`DeviceError`.
    """
    makers: dict[str, Callable[[], Driver]] = {"realsense": RealSenseDriver, "kinect": KinectDriver}
    if device not in DEVICES:
        raise DeviceError(f"unknown device {device!r} (choose from {', '.join(DEVICES)})")
    names = ["realsense", "kinect"] if device == "auto" else [device]
    failures = []
    for name in names:
        try:
            driver = makers[name]()
            driver.start()
            return driver
        except DeviceError as e:
            failures.append(f"{name}: {e.message}")
    raise DeviceError("no camera: " + "; ".join(failures))


def load_driver_factory(spec: str, options: dict | None = None) -> Driver:
    """Test hook: build a driver from ``MODULE:CALLABLE`` with keyword ``options``.

    The callable must return a :class:`Driver` (not yet started); this is how
    the test suite runs ``handtrack record`` against a synthetic camera.
    """
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise DeviceError(f"--driver-factory must be MODULE:CALLABLE, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as e:
        raise DeviceError(f"--driver-factory {spec!r}: cannot load ({e})") from None
    driver = factory(**(options or {}))
    if not isinstance(driver, Driver):
        raise DeviceError(f"--driver-factory {spec!r} returned {type(driver).__name__}, not a Driver")
    driver.start()
    return driver


def parse_driver_options(text: str | None) -> dict:
    """``--driver-options`` JSON object -> dict (test hook)."""
    if not text:
        return {}
    try:
        value = json.loads(text)
    except ValueError as e:
        raise DeviceError(f"--driver-options is not JSON ({e})") from None
    if not isinstance(value, dict):
        raise DeviceError("--driver-options must be a JSON object")
    return value
