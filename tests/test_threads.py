"""The BLAS threads of a tracking process (``handtrack_cli/threads.py``)."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from handtrack_cli.camera import Intrinsics
from handtrack_cli.config import Config
from handtrack_cli.threads import BlasThreads
from handtrack_cli.track.tracker import Tracker


def _blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_blas_threads_holds_every_blas_at_the_count_and_restores_it():
    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        held = BlasThreads(1)
        assert _blas_threads() == [1] * len(before)
        held.restore()
        held.restore()  # idempotent
        assert _blas_threads() == before


def test_blas_threads_zero_leaves_the_libraries_as_they_are():
    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        held = BlasThreads(0)
        assert _blas_threads() == before
        held.restore()
        assert _blas_threads() == before


def test_a_tracker_holds_the_configured_blas_threads_until_it_is_closed():
    cfg = Config().override({"landmarks.enabled": False, "tracking.blas_threads": 1})
    np.dot(np.ones((64, 64)), np.ones((64, 64)))  # numpy's BLAS is loaded
    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        with Tracker(cfg, (80, 60), Intrinsics(70.0, 70.0, 39.5, 29.5)):
            assert set(_blas_threads()) == {1}
        assert _blas_threads() == before
