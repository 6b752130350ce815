"""The small base of the headless OpenGL backends: the error type and the per-process platform choice.

PyOpenGL binds its platform (``PYOPENGL_PLATFORM``) at the first ``import
OpenGL``, once per process, so a process renders with one backend only.
"""

from __future__ import annotations

import os
import sys

from ...errors import RenderError

#: The backends, in order of preference (OSMesa first: no GPU, no display needed).
BACKENDS = ("osmesa", "egl")




# ---------------------------------------------------------------------------
# Backend selection
# ---------------------------------------------------------------------------

def gl_backend_in_use() -> str | None:
    """The PyOpenGL platform of this process ('osmesa', 'egl', other) or None if OpenGL is not imported yet."""
    if "OpenGL" not in sys.modules:
        return None
    return os.environ.get("PYOPENGL_PLATFORM", "default")


def select_backend(backend: str) -> None:
    """Make ``backend`` ('osmesa' or 'egl') this process's OpenGL platform.

    PyOpenGL binds its platform at the first ``import OpenGL``, once per
    process; asking for another one later is a :class:`RenderError` (run the
    other backend in a subprocess).
    """
    if backend not in BACKENDS:
        raise RenderError(f"unknown OpenGL backend {backend!r} (want one of {', '.join(BACKENDS)})")
    current = gl_backend_in_use()
    if current is None:
        os.environ["PYOPENGL_PLATFORM"] = backend
        return
    if current != backend:
        raise RenderError(f"this process already uses the OpenGL platform {current!r}; "
                          f"the {backend!r} backend needs a fresh process")
