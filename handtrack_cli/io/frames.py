"""Which frames of a session to process: the one place that turns user choices into frame numbers."""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import HandtrackError


def select_frames(count: int, start: int = 0, end: int | None = None, step: int = 1,
                  path: str | Path | None = None) -> range:
    """The frames ``start, start + step, ... < end`` of a session of ``count`` frames (``end`` None: all).

    ``end`` beyond the session is clipped to ``count``; a negative ``start``
    or ``end``, a ``step`` below 1, or no frame selected from a session that has some is a one-line error
    (naming ``path``, the session, when given).
    """
    if start < 0 or step < 1 or (end is not None and end < 0):
        raise HandtrackError(f"--start and --end must be >= 0 and --step >= 1 (got {start}, {end}, {step})", path)
    clipped = count if end is None else min(end, count)
    if count and start >= clipped:
        why = f"is not before --end {end}" if end is not None and end <= start else \
            f"is beyond the last frame {count - 1}"
        raise HandtrackError(f"no frame selected: --start {start} {why}", path)
    return range(start, clipped, step)


def parse_frame_range(text: str | None, count: int) -> range:
    """``A:B`` (zero-based, B exclusive, either may be empty) -> range within [0, count); None: all."""
    if text is None:
        return select_frames(count)
    m = re.fullmatch(r"\s*(\d*)\s*:\s*(\d*)\s*", text)
    if not m:
        raise HandtrackError(f"--frames must be A:B (zero-based, B exclusive), got {text!r}")
    a = int(m.group(1)) if m.group(1) else 0
    b = int(m.group(2)) if m.group(2) else count
    if not 0 <= a < b <= count:
        raise HandtrackError(f"--frames {text} is outside the {count} frames available (0:{count})")
    return select_frames(count, a, b)
