"""capture.preview."""

from __future__ import annotations

import time

import numpy as np

from ..errors import DeviceError
from .recorder import Recorder


def preview_image(rgb: np.ndarray, depth_mm: np.ndarray, near_mm: float = 400.0, far_mm: float = 2000.0
                  ) -> np.ndarray:
    """Side-by-side preview: (H, W, 3) uint8 RGB and (H, W) uint16 mm -> (H, 2W, 3) uint8.

    Depth is shown as grey, 255 at ``near_mm`` falling linearly to 0 at
    ``far_mm`` (clamped); pixels without a measurement are pure red.
    """
    d = depth_mm.astype(np.float32)
    grey = np.clip((far_mm - d) * (255.0 / (far_mm - near_mm)), 0, 255)
    grey = np.floor(grey + 0.5).astype(np.uint8)
    vis = np.repeat(grey[..., None], 3, axis=2)
    vis[depth_mm == 0] = (255, 0, 0)
    return np.concatenate([rgb, vis], axis=1)


class Preview:
    """A live window (matplotlib) showing the newest frame at most every 0.1 s.

    Needs a display and an interactive matplotlib backend (Tk); without them
    :class:`DeviceError` says so before recording starts.
    """

    def __init__(self):
        import os
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise DeviceError("--preview needs a display (DISPLAY is not set); record without --preview")
        import matplotlib
        try:
            matplotlib.use("TkAgg")
        except (ImportError, ValueError) as e:
            raise DeviceError(f"--preview needs Tk for its window ({e}): apt-get install python3-tk, "
                              f"or record without --preview") from None
        import matplotlib.pyplot as plt
        self._plt = plt
        plt.ion()
        self._fig, self._ax = plt.subplots(num="handtrack record")
        self._ax.set_axis_off()
        self._image = None
        self._shown_at = 0.0

    def __call__(self, recorder: Recorder) -> None:
        frame = recorder.latest
        now = time.monotonic()
        if frame is None or now - self._shown_at < 0.1 or not self._plt.fignum_exists(self._fig.number):
            return
        img = preview_image(frame.rgb, frame.depth)
        if self._image is None:
            self._image = self._ax.imshow(img)
        else:
            self._image.set_data(img)
        self._ax.set_title(f"{recorder.writer.info.frame_count} frames, {recorder.dropped} dropped")
        self._fig.canvas.draw_idle()
        self._fig.canvas.flush_events()
        self._shown_at = now

    def close(self) -> None:
        self._plt.close(self._fig)
