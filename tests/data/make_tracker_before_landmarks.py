"""Rows of the tracker before issue 16 on examples/session (frames 0-9, workers 1, seed 0)."""
import numpy as np

from handtrack_cli.config import Config
from handtrack_cli.io import Session
from handtrack_cli.track import track_session

cfg = Config().override({"tracking.workers": 1})
s = Session("examples/session")
res = track_session(s, cfg, range(10))
np.savez_compressed("tests/data/tracker_before_landmarks.npz",
    frame_index=np.array([r.frame_index for r in res], np.int32),
    poses=np.stack([r.pose for r in res]).astype(np.float32),
    keypoints=np.stack([r.keypoints for r in res]).astype(np.float32),
    score=np.array([r.score for r in res], np.float32),
    energy=np.stack([r.energy for r in res]).astype(np.float32),
    status=np.array([r.status for r in res], np.uint8))
print([r.status for r in res], [round(float(r.score),4) for r in res])
