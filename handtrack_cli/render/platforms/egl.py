"""EGL: headless contexts on Mesa's llvmpipe or an NVIDIA GPU (``EGL_DEVICE_ID`` / ``render.egl_device``)."""

from __future__ import annotations

import ctypes
import functools
import os

#: EGL displays of this process in use: (pid, EGLDisplay address) -> live contexts made on it.
_EGL_DISPLAY_USERS: dict[tuple[int, int], int] = {}


def _address(handle) -> int:
    """The address behind an EGL opaque pointer (EGLDisplay, EGLContext), 0 for a null one."""
    return ctypes.cast(handle, ctypes.c_void_p).value or 0


@functools.lru_cache(maxsize=None)
def _shared_display_egl_platform():
    """pyrender's EGL platform with a per-process reference count on its EGLDisplay.

    ``eglGetPlatformDisplayEXT`` hands every context of one device in a
    process the same EGLDisplay, and ``eglTerminate`` ends that display for
    all of them; pyrender's ``delete_context`` terminates it, so closing one
    renderer broke every other renderer of the process (EGL_NOT_INITIALIZED
    at its next make-current or close). This platform destroys only its own
    context and terminates the display when the last context of the process
    on it goes (a later renderer initialises it again).
    """
    from pyrender.platforms import egl

    class SharedDisplayEGLPlatform(egl.EGLPlatform):
        def init_context(self):
            super().init_context()
            self._display_key = (os.getpid(), _address(self._egl_display))
            _EGL_DISPLAY_USERS[self._display_key] = _EGL_DISPLAY_USERS.get(self._display_key, 0) + 1

        def delete_context(self):
            from OpenGL import EGL

            if self._egl_display is None:
                return  # never initialised, or already deleted
            display, context, key = self._egl_display, self._egl_context, getattr(self, "_display_key", None)
            self._egl_display = self._egl_context = None
            try:
                if context is not None:
                    if _address(EGL.eglGetCurrentContext()) == _address(context):
                        EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
                    EGL.eglDestroyContext(display, context)
            finally:
                if key is not None:
                    users = _EGL_DISPLAY_USERS.pop(key, 1) - 1
                    if users > 0:
                        _EGL_DISPLAY_USERS[key] = users
                    else:
                        EGL.eglTerminate(display)

    return SharedDisplayEGLPlatform


def new_platform(size: tuple[int, int], egl_device: int = 0):
    """An uninitialised shared-display EGL platform on device ``egl_device`` with a ``size`` (w, h) default."""
    from pyrender.platforms import egl

    return _shared_display_egl_platform()(*size, device=egl.get_device_by_index(egl_device))
