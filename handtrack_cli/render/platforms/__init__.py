"""Headless OpenGL backends, one module each behind a small base (pyrender's ``platforms/`` layout).

``PLATFORMS`` maps a backend name to the module function that makes an
uninitialised pyrender platform for it; :func:`new_platform` looks it up.
"""

from __future__ import annotations

from . import egl, osmesa
from .base import BACKENDS, RenderError, gl_backend_in_use, select_backend

#: backend name -> ``new_platform(size, egl_device)`` of its module.
PLATFORMS = {"osmesa": osmesa.new_platform, "egl": egl.new_platform}


def new_platform(backend: str, size: tuple[int, int], egl_device: int = 0):
    """An uninitialised pyrender platform of ``backend`` with a ``size`` (w, h) default framebuffer."""
    select_backend(backend)
    return PLATFORMS[backend](size, egl_device)


__all__ = ["BACKENDS", "PLATFORMS", "RenderError", "gl_backend_in_use", "new_platform", "select_backend"]
