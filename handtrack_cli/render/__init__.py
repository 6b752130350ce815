"""OpenGL rendering: tiled metric depth of many hypotheses per pass (:class:`DepthRenderer`), lit
renders for overlays and synthesis (:class:`ShadedRenderer`), one module per GL backend in ``platforms/``.
"""

from __future__ import annotations

from . import platforms
from .context import claim_gl_process
from .depth import DepthRenderer
from .geometry import BACKGROUND, PrimitiveSet
from .shaded import ShadedRenderer, render_shaded

__all__ = [
    "BACKGROUND",
    "DepthRenderer",
    "PrimitiveSet",
    "ShadedRenderer",
    "claim_gl_process",
    "platforms",
    "render_shaded",
]
