"""render.context."""

from __future__ import annotations

import os

from .platforms import RenderError, new_platform, select_backend

#: The process that created the first GL context (a forked child inherits the value; see _Context).
_GL_PROCESS: int | None = None


def claim_gl_process() -> None:
    """Record that this process makes GL contexts; a RenderError in a child forked after its parent did.

    Mesa's llvmpipe threads do not survive a fork: a context made in such a child would hang.
    """
    global _GL_PROCESS
    if _GL_PROCESS is not None and _GL_PROCESS != os.getpid():
        raise RenderError("this process was forked after its parent created an OpenGL context; "
                          "fork workers before the first render, or use the 'spawn' start method")
    _GL_PROCESS = os.getpid()


class _Context:
    """A headless GL context owned by a pyrender platform, created in the process that uses it.

    ``size`` is the default framebuffer's size (OSMesa renders into a client
    buffer of that size; EGL has none and needs FBOs).
    """

    def __init__(self, backend: str, size: tuple[int, int] = (16, 16), egl_device: int = 0):
        select_backend(backend)
        claim_gl_process()
        self.backend, self.size, self.egl_device = backend, size, egl_device
        self.pid = os.getpid()
        try:
            self.platform = new_platform(backend, size, egl_device)
            self.platform.init_context()
            if backend == "osmesa" and not self.platform._context:
                raise RuntimeError("OSMesaCreateContextAttribs returned no context")
            self.platform.make_current()
        except (ImportError, OSError, RuntimeError, ValueError, AssertionError, AttributeError) as e:
            raise RenderError(f"cannot create an {backend} OpenGL context ({type(e).__name__}: {e}); "
                              f"run `make system` or apt-get install "
                              f"{'libosmesa6' if backend == 'osmesa' else 'libegl1 libegl-mesa0 libgl1-mesa-dri'} "
                              f"libgl1 libxrender1") from None

    def current(self) -> None:
        self.platform.make_current()

    def close(self) -> None:
        if os.getpid() == self.pid and self.platform is not None:
            try:
                self.platform.delete_context()
            finally:
                self.platform = None


def _fixed_program_cache():
    """A pyrender ShaderProgramCache keyed on shader names and defines only.

    pyrender keys its cache on ``OpenGL.contextdata.getContext()``, which
    under OSMesa is a new, never-equal object per call: every draw compiled a
    new program (facts.md: 11,137 programs, +2.6 GB after 300 renders). One
    cache belongs to one renderer, hence to one context, so the context key is
    not needed.
    """
    from pyrender.shader_program import ShaderProgram, ShaderProgramCache

    class ContextFreeProgramCache(ShaderProgramCache):
        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            defines = defines or {}
            names = [os.path.basename(f) for f in (vertex_shader, fragment_shader, geometry_shader) if f]
            key = tuple(sorted([(s, 1) for s in names] + [(d, defines[d]) for d in defines]))
            if key not in self._program_cache:
                vs, fs = (os.path.join(self.shader_dir, f) for f in (vertex_shader, fragment_shader))
                gs = os.path.join(self.shader_dir, geometry_shader) if geometry_shader else None
                self._program_cache[key] = ShaderProgram(vertex_shader=vs, fragment_shader=fs,
                                                         geometry_shader=gs, defines=defines)
            return self._program_cache[key]

    return ContextFreeProgramCache()
