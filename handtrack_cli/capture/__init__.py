"""Recording from depth cameras: drivers (Kinect v1 via libfreenect, RealSense), the recorder, the preview.
"""

from __future__ import annotations

from .drivers import (
    DEVICES,
    KINECT_INSTALL,
    REALSENSE_INSTALL,
    CapturedFrame,
    DeviceLost,
    Driver,
    KinectDriver,
    RealSenseDriver,
    depth_units_to_mm,
    load_driver_factory,
    open_driver,
    parse_driver_options,
)
from .preview import Preview, preview_image
from .recorder import (
    STOP_DEVICE_LOST,
    STOP_DISK,
    STOP_FRAMES,
    STOP_INTERRUPTED,
    STOP_SECONDS,
    Recorder,
    RecordResult,
)

__all__ = [
    "CapturedFrame",
    "DEVICES",
    "DeviceLost",
    "Driver",
    "KINECT_INSTALL",
    "KinectDriver",
    "Preview",
    "REALSENSE_INSTALL",
    "RealSenseDriver",
    "RecordResult",
    "Recorder",
    "STOP_DEVICE_LOST",
    "STOP_DISK",
    "STOP_FRAMES",
    "STOP_INTERRUPTED",
    "STOP_SECONDS",
    "depth_units_to_mm",
    "load_driver_factory",
    "open_driver",
    "parse_driver_options",
    "preview_image",
]
