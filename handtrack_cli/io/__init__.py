"""Files in and out: session directories, ``poses.h5``, ``ground_truth.h5`` (docs/formats.md), their
validator (:mod:`.check`) and the data set importers (:mod:`.importers`).
"""

from __future__ import annotations

from . import importers
from .check import CHECKS, check_poses, check_session, check_skin, check_truth
from .frames import parse_frame_range, select_frames
from .poses import (
    POSES_FORMAT,
    STATUS_BAD_FRAME,
    STATUS_NAMES,
    STATUS_NO_HAND,
    STATUS_REINITIALISED,
    STATUS_TRACKED,
    PoseRow,
    Poses,
    PosesWriter,
    count_rows,
    read_poses,
    same_session,
)
from .session import (
    FORMAT,
    IMAGE_SUFFIXES,
    REQUIRED_KEYS,
    STREAMS_DEPTH,
    STREAMS_RGBD,
    VERSION,
    BadFrame,
    Frame,
    Session,
    SessionInfo,
    SessionStats,
    SessionWriter,
    parse_session_json,
    read_image,
    session_stats,
    utc_now,
)
from .truth import TRUTH_FORMAT, GroundTruth, read_ground_truth, write_ground_truth

__all__ = [
    "BadFrame",
    "CHECKS",
    "FORMAT",
    "Frame",
    "GroundTruth",
    "IMAGE_SUFFIXES",
    "POSES_FORMAT",
    "PoseRow",
    "Poses",
    "PosesWriter",
    "REQUIRED_KEYS",
    "STATUS_BAD_FRAME",
    "STATUS_NAMES",
    "STATUS_NO_HAND",
    "STATUS_REINITIALISED",
    "STATUS_TRACKED",
    "STREAMS_DEPTH",
    "STREAMS_RGBD",
    "Session",
    "SessionInfo",
    "SessionStats",
    "SessionWriter",
    "TRUTH_FORMAT",
    "VERSION",
    "check_poses",
    "check_session",
    "check_skin",
    "check_truth",
    "count_rows",
    "importers",
    "parse_frame_range",
    "parse_session_json",
    "read_ground_truth",
    "read_image",
    "read_poses",
    "same_session",
    "select_frames",
    "session_stats",
    "utc_now",
    "write_ground_truth",
]
