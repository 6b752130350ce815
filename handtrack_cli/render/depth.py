"""OpenGL rendering of hand hypotheses (thesis 3.4): the tracker's hot loop.

Two renderers share one headless GL platform per process (OSMesa by
default, EGL as the second backend; PyOpenGL picks its platform once per
process, see :func:`select_backend`):

* :class:`DepthRenderer` -- metric depth of many hypotheses in ONE pass:
  every hypothesis of a PSO generation is drawn into its own tile of one
  framebuffer (FORTH's scheme), with instanced unit primitives carrying the
  forward-kinematics transforms, a virtual camera zoomed onto the region of
  interest (:class:`Roi`) and ``gl_ClipDistance`` so no hypothesis bleeds
  into a neighbouring tile. Depth is the linear eye z (metres along the
  optical axis) written by the fragment shader into an R32F attachment of
  the renderer's own framebuffer object: exact, no decoding of the
  non-linear depth buffer. Shaders: ``shaders/depth_raycast.vert|frag`` (the
  exact primitives, the default) and ``shaders/depth_tiles.vert|frag`` (meshes).
* :class:`ShadedRenderer` -- a lit colour render (plus depth) of the posed
  model and extra meshes through pyrender's scene renderer, for overlay
  videos and synthetic RGB. One scene whose nodes are updated per call.
* :func:`benchmark_render` -- the numbers behind ``handtrack bench render``.

Camera model (thesis eqs. 3.20-3.26, OpenCV convention): a camera-frame
point (X, Y, Z) in metres (x right, y down, z forward) projects to pixel
``u = fx X / Z + cx``, ``v = fy Y / Z + cy``, the centre of pixel (i, j)
being the integer point (i, j).

Both pyrender's OSMesa shader-program cache miss (a new program per draw
call, facts.md) and GL state across processes are handled here: programs are
cached without the context key, and every GL context is created lazily in
the process that renders. A renderer pickles without GL state ('spawn'
workers build their own); Mesa cannot render in a child forked after its
parent made a context, so such a child gets a RenderError instead of a hang.
Under EGL every context of a process uses one EGLDisplay per device; it is
terminated only when the process's last context on it is deleted, so
renderers close in any order (:func:`_shared_display_egl_platform`).
"""

from __future__ import annotations

import ctypes
import importlib.resources
import math
import os

import numpy as np

from ..camera import Intrinsics, Roi
from ..model import primitives
from .context import _Context
from .geometry import BACKGROUND, _check_transforms, _model_geometry
from .platforms import RenderError, select_backend

# ---------------------------------------------------------------------------
# Tiled depth rendering: all hypotheses of a generation in one pass
# ---------------------------------------------------------------------------

def _shader_source(name: str) -> str:
    return importlib.resources.files("handtrack_cli.render.shaders").joinpath(name).read_text()


# instance record: 12 floats of the 3x4 transform, taper, tile index
_INSTANCE_FLOATS = 14

# a ray-cast primitive's proxy: the corners of its screen rectangle (0 | 1, 0 | 1), two triangles
_RECTANGLE = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32),
              np.array([[0, 1, 2], [2, 1, 3]], np.int32))


def _det3(m: np.ndarray) -> np.ndarray:
    """Determinants (...,) of 3x3 matrices (..., 3, 3), in float64 by the rule of Sarrus (only their signs
    are used: a pass's face culling; LAPACK's per-matrix call costs more than a pass's own draw)."""
    m = np.asarray(m, dtype=np.float64)
    a, b, c = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    d, e, f = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    g, h, i = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


class _DepthGL:
    """GL objects of one :class:`DepthRenderer` in one process: context, program, VAOs, buffers, FBOs."""

    def __init__(self, r: "DepthRenderer"):
        self.ctx = _Context(r.backend, egl_device=r.egl_device)
        from OpenGL import GL

        self.GL = GL
        self.raycast = r.raycast
        limit = int(GL.glGetIntegerv(GL.GL_MAX_RENDERBUFFER_SIZE))
        if max(r.grid_size) > limit or max(r.width, r.height) > limit:
            raise RenderError(f"framebuffer {r.grid_size} exceeds this GL's limit of {limit} pixels")
        self.kinds = []  # (program, uniform locations, vao, instance vbo, index count, primitive indices, instances)
        programs = {}  # one program for meshes, one per ray-cast kind
        for kind, idx, taper in r.kinds:
            key = kind if r.raycast else None
            if key not in programs:
                programs[key] = self._program(r.backend, key)
            program, uniforms = programs[key]
            if r.raycast:
                verts, faces = _RECTANGLE
            else:
                verts, faces = primitives.unit_sphere() if kind == primitives.SPHERE else primitives.unit_cylinder()
            vao = GL.glGenVertexArrays(1)
            GL.glBindVertexArray(vao)
            vbo, ebo, ivbo = GL.glGenBuffers(3)
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
            GL.glBufferData(GL.GL_ARRAY_BUFFER, verts.nbytes, np.ascontiguousarray(verts, np.float32),
                            GL.GL_STATIC_DRAW)
            GL.glEnableVertexAttribArray(0)
            GL.glVertexAttribPointer(0, 3, GL.GL_FLOAT, GL.GL_FALSE, 12, ctypes.c_void_p(0))
            GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, ebo)
            GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, faces.nbytes, np.ascontiguousarray(faces, np.uint32),
                            GL.GL_STATIC_DRAW)
            # per-instance records for max_tiles hypotheses; taper and tile columns never change
            inst = np.zeros((r.max_tiles, len(idx), _INSTANCE_FLOATS), np.float32)
            inst[:, :, 12] = taper
            inst[:, :, 13] = np.arange(r.max_tiles)[:, None]
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, ivbo)
            GL.glBufferData(GL.GL_ARRAY_BUFFER, inst.nbytes, inst, GL.GL_STREAM_DRAW)
            for loc, offset, size in ((1, 0, 4), (2, 16, 4), (3, 32, 4), (4, 48, 1), (5, 52, 1)):
                GL.glEnableVertexAttribArray(loc)
                GL.glVertexAttribPointer(loc, size, GL.GL_FLOAT, GL.GL_FALSE, 4 * _INSTANCE_FLOATS,
                                         ctypes.c_void_p(offset))
                GL.glVertexAttribDivisor(loc, 1)
            self.kinds.append((program, uniforms, vao, ivbo, faces.size, idx, inst))
        GL.glBindVertexArray(0)
        self.fbos: dict[tuple[int, int], tuple] = {}
        self.read = {}  # (w, h) -> read-back array
        # State that never changes in this context is set once here; what a pass may change
        # (framebuffer, uniforms, culling) is set only when it differs from the last pass's.
        GL.glEnable(GL.GL_SCISSOR_TEST)  # the clear touches only the tile rows in use
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glClearColor(BACKGROUND, 0.0, 0.0, 0.0)
        GL.glClearDepth(1.0)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)
        for i in range(4):  # gl_ClipDistance keeps each mesh in its tile; ray-cast rectangles need none
            (GL.glDisable if self.raycast else GL.glEnable)(GL.GL_CLIP_DISTANCE0 + i)
        # ray-cast rectangles, whose pixels outside the tile the fragment shader drops, are never culled
        GL.glDisable(GL.GL_CULL_FACE)
        self.cull = None  # the face culled in the last pass (meshes), None: culling off
        self.bound = None  # the framebuffer size bound in the last pass
        self.uniforms_set = {}  # program -> the (layout, camera) its uniforms hold

    def _program(self, backend: str, raycast_kind: int | None) -> tuple[int, dict]:
        """The depth program and its uniform locations: mesh primitives (``raycast_kind`` None) or the
        ray-cast variant for spheres or cones (``RAYCAST`` and ``RAYCAST_SPHERE`` / ``RAYCAST_CONE``)."""
        GL = self.GL
        from OpenGL.GL import shaders

        def source(name: str) -> str:
            text = _shader_source(name)
            if raycast_kind is None:
                return text
            head, rest = text.split("\n", 1)  # the define goes right after #version
            shape = "RAYCAST_SPHERE" if raycast_kind == primitives.SPHERE else "RAYCAST_CONE"
            return f"{head}\n#define {shape}\n{rest}"

        stem = "depth_tiles" if raycast_kind is None else "depth_raycast"
        try:
            program = shaders.compileProgram(
                shaders.compileShader(source(f"{stem}.vert"), GL.GL_VERTEX_SHADER),
                shaders.compileShader(source(f"{stem}.frag"), GL.GL_FRAGMENT_SHADER),
                validate=False)
        except (RuntimeError, GL.GLError) as e:
            raise RenderError(f"depth shaders do not compile on {backend}: {str(e)[:300]}") from None
        return program, {n: GL.glGetUniformLocation(program, n)
                         for n in ("camera", "tile_size", "grid_scale", "grid_cols", "depth_range")}

    def framebuffer(self, w: int, h: int):
        """An FBO of w x h with an R32F colour attachment and a 24-bit depth buffer (created once)."""
        GL = self.GL
        if (w, h) not in self.fbos:
            fbo = GL.glGenFramebuffers(1)
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
            color, depth = GL.glGenRenderbuffers(2)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, color)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_R32F, w, h)
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, color)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, depth)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT24, w, h)
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, depth)
            status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
            if status != GL.GL_FRAMEBUFFER_COMPLETE:
                raise RenderError(f"R32F framebuffer {w}x{h} incomplete on this GL (status 0x{int(status):x})")
            GL.glDrawBuffers(1, [GL.GL_COLOR_ATTACHMENT0])
            self.fbos[(w, h)] = (fbo, color, depth)
            self.read[(w, h)] = np.empty((h, w), np.float32)
        return self.fbos[(w, h)][0], self.read[(w, h)]

    def draw(self, transforms: np.ndarray, fb_size: tuple[int, int], rows_used: int, tile: tuple[int, int],
             cols: int, camera: Intrinsics, depth_range: tuple[float, float]) -> np.ndarray:
        """One pass: every hypothesis of ``transforms`` (P, N, 4, 4) into its tile; returns the rows read back."""
        GL = self.GL
        fw, fh = fb_size
        tw, th = tile
        p = len(transforms)
        fbo, out = self.framebuffer(fw, fh)
        used_h = rows_used * th
        if self.bound != (fw, fh):
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
            GL.glViewport(0, 0, fw, fh)
            self.bound = (fw, fh)
        if not self.raycast:
            # The meshes are closed, outward-wound surfaces: drawing only the faces turned to the
            # camera gives the same depth at about half the rasteriser's work. A mirrored transform
            # (det < 0, left hands) turns its winding round; a pass mixing both signs is not culled.
            det = _det3(transforms[:, :, :3, :3])
            cull = GL.GL_FRONT if (det > 0).all() else GL.GL_BACK if (det < 0).all() else None
            if cull != self.cull:
                if cull is None:
                    GL.glDisable(GL.GL_CULL_FACE)
                else:
                    GL.glEnable(GL.GL_CULL_FACE)
                    GL.glCullFace(cull)
                self.cull = cull
        GL.glScissor(0, 0, fw, used_h)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        layout = (fw, fh, tw, th, cols, depth_range)
        lens = (camera.fx, camera.fy, camera.cx, camera.cy)
        for program, loc, vao, ivbo, count, idx, inst in self.kinds:
            GL.glUseProgram(program)
            held = self.uniforms_set.get(program)
            if held is None or held[0] != layout:
                GL.glUniform2f(loc["tile_size"], tw, th)
                GL.glUniform2f(loc["grid_scale"], tw / fw, th / fh)
                GL.glUniform1i(loc["grid_cols"], cols)
                GL.glUniform2f(loc["depth_range"], *depth_range)
            if held is None or held != (layout, lens):
                GL.glUniform4f(loc["camera"], *lens)
                self.uniforms_set[program] = (layout, lens)
            n = len(idx)
            inst[:p, :, :12] = transforms[:, idx, :3, :].reshape(p, n, 12)
            GL.glBindVertexArray(vao)
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, ivbo)
            GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, p * n * 4 * _INSTANCE_FLOATS, inst)
            GL.glDrawElementsInstanced(GL.GL_TRIANGLES, count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(0), p * n)
        GL.glReadPixels(0, 0, fw, used_h, GL.GL_RED, GL.GL_FLOAT, out[:used_h])
        return out[:used_h]

    def close(self) -> None:
        if os.getpid() != self.ctx.pid:
            return  # a forked child must not free its parent's GL objects
        GL = self.GL
        try:
            self.ctx.current()
            for fbo, color, depth in self.fbos.values():
                GL.glDeleteFramebuffers(1, [fbo])
                GL.glDeleteRenderbuffers(2, [color, depth])
            for program in {k[0] for k in self.kinds}:
                GL.glDeleteProgram(program)
        finally:
            self.ctx.close()


class DepthRenderer:
    """Metric depth of hand hypotheses, many per pass (thesis 3.4; FORTH's tiled scheme).

    ``model``: :class:`PrimitiveSet` protocol (``primitive_kind``,
    ``primitive_taper``, N primitives). ``width``, ``height``,
    ``intrinsics``: the session's camera (full frame, pixels). ``tile``
    (tile_w, tile_h) pixels; ``max_tiles`` hypotheses per pass (more are drawn
    in several passes); ``backend`` 'osmesa' or 'egl'; ``z_near``, ``z_far``
    clipping planes in metres. ``raycast``: every primitive is drawn exactly,
    by casting each pixel's ray against the sphere or truncated cone through
    the rectangle that holds the primitive's projection (2 triangles, exact
    from the projected conics: ``shaders/depth_raycast.vert``), instead of as
    a mesh (an 80-triangle icosphere, a 48-triangle 12-sided cone); llvmpipe's
    pass is bound by the number of triangles, so this is the faster one too.

    The GL context is created lazily, in the process that first renders, so
    a renderer may be built in a parent and used in worker processes: send it
    to 'spawn' workers (it pickles without GL state), or fork the workers
    before the parent's first render (Mesa's threads do not survive a fork
    after a context exists; such a child gets a :class:`RenderError`, not a
    hang).
    """

    def __init__(self, model, width: int, height: int, intrinsics: Intrinsics, tile: tuple[int, int] = (64, 64),
                 max_tiles: int = 64, backend: str = "osmesa", z_near: float = 0.1, z_far: float = 8.0,
                 egl_device: int = 0, raycast: bool = True):
        kind, taper = _model_geometry(model)
        tw, th = (int(x) for x in tile)
        if min(tw, th) < 1 or max_tiles < 1 or width < 1 or height < 1:
            raise RenderError(f"render sizes must be positive (tile {tile}, max_tiles {max_tiles}, "
                              f"image {width}x{height})")
        if not 0 < z_near < z_far:
            raise RenderError(f"clipping planes must satisfy 0 < z_near < z_far, got {z_near}, {z_far}")
        select_backend(backend)
        self.n_primitives = len(kind)
        self.kinds = [(k, np.flatnonzero(kind == k), taper[kind == k])
                      for k in (primitives.SPHERE, primitives.CYLINDER) if (kind == k).any()]
        self.width, self.height, self.intrinsics = int(width), int(height), intrinsics
        self.tile, self.max_tiles = (tw, th), int(max_tiles)
        self.cols = math.ceil(math.sqrt(self.max_tiles))
        self.rows = math.ceil(self.max_tiles / self.cols)
        self.grid_size = (self.cols * tw, self.rows * th)
        self.backend, self.z_near, self.z_far, self.egl_device = backend, float(z_near), float(z_far), egl_device
        self.raycast = bool(raycast)
        self._gl: _DepthGL | None = None

    @classmethod
    def from_config(cls, model, render_cfg, width: int, height: int, intrinsics: Intrinsics,
                    max_tiles: int = 64) -> "DepthRenderer":
        """A renderer with the tile size, backend and clipping planes of ``cfg.render``."""
        return cls(model, width, height, intrinsics, tile=(render_cfg.tile_width, render_cfg.tile_height),
                   max_tiles=max_tiles, backend=render_cfg.backend, z_near=render_cfg.z_near_m,
                   z_far=render_cfg.z_far_m, egl_device=render_cfg.egl_device,
                   raycast=render_cfg.raycast)

    def _state(self) -> _DepthGL:
        if self._gl is None or self._gl.ctx.pid != os.getpid():
            self._gl = _DepthGL(self)  # first use, or first use after a fork
        self._gl.ctx.current()
        return self._gl

    def render_tiles(self, transforms: np.ndarray, roi: Roi) -> np.ndarray:
        """Depth of every hypothesis seen by the virtual camera zoomed onto ``roi``.

        ``transforms`` (P, N, 4, 4): primitive-local -> camera frame (OpenCV,
        metres) per hypothesis. Returns (P, tile_h, tile_w) float32: metres
        along the optical axis, :data:`BACKGROUND` (0) where no primitive is.
        Tile pixel (j, i) shows the full-image point of
        ``roi.sample_points(tile_w, tile_h)`` -- the pixel grid
        ``roi.resample`` puts the observation on. Up to ``max_tiles``
        hypotheses are drawn in ONE pass (one clear, one instanced draw per
        primitive kind, one glReadPixels).
        """
        t = _check_transforms(transforms, self.n_primitives, batched=True).astype(np.float32)
        tw, th = self.tile
        camera = roi.camera(self.intrinsics, tw, th)
        gl = self._state()
        out = np.empty((len(t), th, tw), np.float32)
        for start in range(0, len(t), self.max_tiles):
            chunk = t[start:start + self.max_tiles]
            rows_used = math.ceil(len(chunk) / self.cols)
            raw = gl.draw(chunk, self.grid_size, rows_used, (tw, th), self.cols, camera, (self.z_near, self.z_far))
            tiles = raw.reshape(rows_used, th, self.cols, tw).swapaxes(1, 2).reshape(-1, th, tw)
            out[start:start + len(chunk)] = tiles[:len(chunk)]
        return out

    def render_full(self, transforms: np.ndarray) -> np.ndarray:
        """Depth (H, W) float32 of one hypothesis (N, 4, 4) with the session's camera (overlays, tests)."""
        t = _check_transforms(transforms, self.n_primitives, batched=False).astype(np.float32)
        size = (self.width, self.height)
        raw = self._state().draw(t[None], size, 1, size, 1, self.intrinsics, (self.z_near, self.z_far))
        return raw.copy()

    def close(self) -> None:
        if self._gl is not None:
            self._gl.close()
            self._gl = None

    def __enter__(self) -> "DepthRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_gl"] = None  # GL objects do not travel; the receiving process makes its own
        return state
