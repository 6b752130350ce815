"""Rows of the tracker before issue 16 on examples/session (frames 0-9, one worker, seed 0).

``tracker_before_landmarks.npz`` was written by this script at commit 9773a79 (main before the
landmarks existed). Run today with ``landmarks.enabled = false`` and the other settings of then, it must
give the same file (``tests/test_track_landmarks.py`` names them and checks that through the CLI).
"""

import numpy as np

from handtrack_cli.config import Config
from handtrack_cli.io import Session
from handtrack_cli.track import track_session

if __name__ == "__main__":
    cfg = Config().override({"tracking.workers": 1, "landmarks.enabled": False})
    res = track_session(Session("examples/session"), cfg, range(10))
    np.savez_compressed("tests/data/tracker_before_landmarks.npz",
                        frame_index=np.array([r.frame_index for r in res], np.int32),
                        poses=np.stack([r.pose for r in res]).astype(np.float32),
                        keypoints=np.stack([r.keypoints for r in res]).astype(np.float32),
                        score=np.array([r.score for r in res], np.float32),
                        energy=np.stack([r.energy for r in res]).astype(np.float32),
                        status=np.array([r.status for r in res], np.uint8))
