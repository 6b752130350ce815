"""Benchmarks: stage speeds (render, kinematics, segmentation) and the tracking and accuracy suites
(the model suite and the robust suite with pluggable methods).
"""

from __future__ import annotations

from .batch import batch_markdown, benchmark_batch
from .markdown import (
    accuracy_markdown,
    plot_accuracy,
    tracking_markdown,
    update_markdown,
)
from .robust import (
    METHODS,
    ROBUST_BUDGETS,
    ROBUST_FRAMES,
    ROBUST_SUITE,
    MethodOutput,
    SuiteSequence,
    make_robust_sequence,
    plot_robust,
    register_method,
    robust_markdown,
    robust_suite,
    write_worst,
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
    "METHODS",
    "MethodOutput",
    "ROBUST_BUDGETS",
    "ROBUST_FRAMES",
    "ROBUST_SUITE",
    "SuiteSequence",
    "batch_markdown",
    "benchmark_batch",
    "make_robust_sequence",
    "plot_robust",
    "register_method",
    "robust_markdown",
    "robust_suite",
    "write_worst",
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
