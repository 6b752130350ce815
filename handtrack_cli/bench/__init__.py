"""Benchmarks: stage speeds (render, kinematics, segmentation) and the tracking and accuracy suites.
"""

from __future__ import annotations

from .markdown import (
    accuracy_markdown,
    plot_accuracy,
    tracking_markdown,
    update_markdown,
)
from .stages import (
    benchmark_hypotheses,
    benchmark_kinematics,
    benchmark_render,
    benchmark_segment,
    gl_description,
    machine_description,
)
from .suites import (
    SUITE,
    SUITE_BUDGETS,
    Run,
    accuracy_suite,
    benchmark_tracking,
    make_sequence,
    track_and_score,
)

__all__ = [
    "Run",
    "SUITE",
    "SUITE_BUDGETS",
    "accuracy_markdown",
    "accuracy_suite",
    "benchmark_hypotheses",
    "benchmark_kinematics",
    "benchmark_render",
    "benchmark_segment",
    "benchmark_tracking",
    "gl_description",
    "machine_description",
    "make_sequence",
    "plot_accuracy",
    "track_and_score",
    "tracking_markdown",
    "update_markdown",
]
