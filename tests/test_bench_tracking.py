"""The tracking benchmark (`bench track`): the start-up a long recording pays once, and the speed after it."""

from __future__ import annotations

import pytest

from handtrack_cli.bench import tracking_markdown
from handtrack_cli.bench.suites import _budget_config, make_sequence, startup_frames, track_and_score
from handtrack_cli.config import Config

pytestmark = pytest.mark.xdist_group("landmarks")


def test_the_start_up_ends_after_the_last_frame_the_hand_was_learned_on():
    """The start-up runs to the last of the side's, the scale estimates' and the refinement's frames (frame 0 alone
    when nothing was learned)."""
    assert startup_frames({}) == 1
    assert startup_frames({"handedness_frame": 0, "scale_history": [[0, 1.0], [2, 1.1], [3, 1.0]]}) == 4
    assert startup_frames({"handedness_frame": 1, "scale_history": [[1, 1.0]], "scale_refined": [5, 1.02]}) == 6


def test_a_tracked_sequence_reports_its_speed_after_the_start_up(tmp_path):
    """track_and_score on a rendered sequence counts the start-up frames and the forward pass's frames/s after
    them, and the bench table shows both."""
    seq = make_sequence(tmp_path, "wave", 11, 1.0, 8, size=(320, 240))
    cfg = _budget_config(Config(), "default", 1).override({"pso.particles": 8, "pso.generations": 4})
    run = track_and_score(seq, cfg, "wave", 11, 1.0, "default")
    assert 1 <= run.startup_frames < 8 and run.after_startup_fps > 0
    table = tracking_markdown({"machine": {}, "backend": "osmesa", "sequence": seq.name, "frames": 8,
                               "runs": [run.to_dict()]})
    assert "after start-up frames/s (N)" in table and f"({run.startup_frames}) |" in table
    assert "| look-ahead |" in table and f"| {'on' if run.lookahead else 'off'} |" in table
