"""Seconds per pipeline stage: one small timer instead of clock arithmetic woven into the stages."""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Iterable, Iterator


class StageTimer:
    """Accumulates wall-clock seconds per named stage (``time.perf_counter``).

    ``with timer("render"): ...`` adds the block's duration to
    ``timer.seconds["render"]``; a stage timed twice in one frame adds up
    (the tracker's render time is its own pass plus the wait for the workers').
    """

    def __init__(self, stages: Iterable[str] = ()):
        self.seconds: dict[str, float] = dict.fromkeys(stages, 0.0)

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - start

    def reset(self) -> None:
        """Every stage back to 0 s (kept in the same order)."""
        for stage in self.seconds:
            self.seconds[stage] = 0.0

    def total(self) -> float:
        """Seconds over all stages."""
        return sum(self.seconds.values())
