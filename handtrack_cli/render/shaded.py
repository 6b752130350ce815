"""render.shaded."""

from __future__ import annotations

import os
from typing import Iterable

import numpy as np

from ..camera import KINECT_V1, Intrinsics
from ..model import primitives
from .context import _fixed_program_cache, claim_gl_process
from .geometry import BACKGROUND, _check_transforms, _model_geometry
from .platforms import RenderError, new_platform, select_backend

# ---------------------------------------------------------------------------
# Shaded rendering (overlays, synthetic RGB) through pyrender's scene renderer
# ---------------------------------------------------------------------------

#: Pose of pyrender's camera (looking down -z, y up) in the OpenCV camera frame (z forward, y down).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def _offscreen_renderer(width: int, height: int, backend: str, egl_device: int):
    """A pyrender OffscreenRenderer on :func:`new_platform`'s platform (EGL: the shared-display one)."""
    import pyrender
    from pyrender.renderer import Renderer

    class OffscreenRenderer(pyrender.OffscreenRenderer):
        def _create(self):
            self._platform = new_platform(backend, (self.viewport_width, self.viewport_height), egl_device)
            self._platform.init_context()
            self._platform.make_current()
            self._renderer = Renderer(self.viewport_width, self.viewport_height)

    return OffscreenRenderer(width, height)


class ShadedRenderer:
    """Lit colour + depth renders of the posed hand model and extra meshes.

    ``ShadedRenderer(width, height, intrinsics, backend)`` keeps one GL
    context and one pyrender scene; each :meth:`render` updates node poses and
    colours in place (meshes are uploaded once and cached by identity), so
    thousands of calls keep GPU memory and the number of GL programs bounded.
    """

    def __init__(self, width: int, height: int, intrinsics: Intrinsics = KINECT_V1, backend: str = "osmesa",
                 z_near: float = 0.05, z_far: float = 20.0, egl_device: int = 0):
        if width < 1 or height < 1:
            raise RenderError(f"render size must be positive, got {width}x{height}")
        self.width, self.height, self.intrinsics = int(width), int(height), intrinsics
        self.backend, self.z_near, self.z_far, self.egl_device = backend, z_near, z_far, egl_device
        select_backend(backend)
        self._renderer = None
        self._pid = None

    # -- lazily built GL state (in the rendering process) --------------------
    def _setup(self) -> None:
        if self._renderer is not None and self._pid == os.getpid():
            return
        select_backend(self.backend)
        import pyrender

        claim_gl_process()
        try:
            self._renderer = _offscreen_renderer(self.width, self.height, self.backend, self.egl_device)
        except Exception as e:  # pyrender raises bare RuntimeError/AssertionError/ImportError
            raise RenderError(f"cannot create an {self.backend} OpenGL context for shaded rendering "
                              f"({type(e).__name__}: {e})") from None
        self._renderer._renderer._program_cache = _fixed_program_cache()
        self._pid = os.getpid()
        k = self.intrinsics
        # pyrender's IntrinsicsCamera puts pixel centres at half-integers: shift by 0.5 px.
        camera = pyrender.IntrinsicsCamera(k.fx, k.fy, k.cx + 0.5, k.cy + 0.5, znear=self.z_near, zfar=self.z_far)
        self._scene = pyrender.Scene(bg_color=(0.0, 0.0, 0.0, 0.0), ambient_light=(0.25, 0.25, 0.25))
        self._scene.add(camera, pose=_CV_TO_GL)
        self._light = pyrender.DirectionalLight(color=np.ones(3), intensity=2.0)
        self._scene.add(self._light, pose=_CV_TO_GL)
        self._hand_nodes: list = []
        self._hand_key = None
        self._extra: dict[int, tuple] = {}  # id(trimesh) -> (trimesh, node, drawn materials)

    @staticmethod
    def _material(color):
        import pyrender

        return pyrender.MetallicRoughnessMaterial(baseColorFactor=(*map(float, color), 1.0), metallicFactor=0.0,
                                                  roughnessFactor=0.8, doubleSided=True)

    @staticmethod
    def _drawn_materials(mesh) -> list:
        """The materials pyrender draws ``mesh`` (a pyrender Mesh) with.

        ``Mesh.from_trimesh`` deep-copies the material it is given into each
        primitive, so a colour change must go to these copies, not to the
        material passed in.
        """
        return [primitive.material for primitive in mesh.primitives]

    @staticmethod
    def _paint(materials: list, color) -> None:
        """Set the base colour ``color`` (r, g, b in 0..1, opaque) of ``materials``."""
        rgba = np.array([*map(float, color), 1.0])
        for material in materials:
            material.baseColorFactor = rgba

    def _hand(self, model, color) -> list:
        import pyrender

        kind, taper = _model_geometry(model)
        key = (kind.tobytes(), taper.tobytes())
        if key != self._hand_key:
            for node, _ in self._hand_nodes:
                self._scene.remove_node(node)
            self._hand_nodes = []
            for k, t in zip(kind, taper):
                mesh = pyrender.Mesh.from_trimesh(primitives.primitive_mesh(int(k), float(t)),
                                                  material=self._material(color), smooth=int(k) == primitives.SPHERE)
                node = pyrender.Node(mesh=mesh, matrix=np.eye(4))
                self._scene.add_node(node)
                self._hand_nodes.append((node, self._drawn_materials(mesh)))
            self._hand_key = key
        return self._hand_nodes

    def render(self, model=None, transforms: np.ndarray | None = None, color=(0.85, 0.65, 0.55),
               extra: Iterable[tuple] = (), light: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """Render the model posed by ``transforms`` plus ``extra`` meshes.

        ``transforms`` (N, 4, 4): primitive-local -> camera frame (OpenCV, m),
        or None to draw no hand. ``color`` RGB in 0..1. ``extra``: iterable of
        ``(trimesh.Trimesh, (r, g, b), pose (4, 4))`` with the pose mapping the
        mesh into the OpenCV camera frame; pass the same mesh objects every
        call to reuse their GPU buffers. ``light``: intensity of the
        directional light shining along the optical axis (ambient 0.25).

        Returns ``rgb`` (H, W, 3) uint8 (black background) and ``depth``
        (H, W) float32 metres along z, 0 = background.
        """
        self._setup()
        self._light.intensity = float(light)
        if transforms is not None:
            if model is None:
                raise RenderError("transforms given without a model")
            nodes = self._hand(model, color)
            t = _check_transforms(transforms, len(nodes), batched=False)
            for (node, materials), m in zip(nodes, t):
                node.matrix = m  # the scene's world frame is the OpenCV camera frame
                self._paint(materials, color)
        for node, _ in self._hand_nodes:
            node.mesh.is_visible = transforms is not None
        self._update_extra(list(extra))
        rgb, depth = self._renderer.render(self._scene)
        return np.ascontiguousarray(rgb[..., :3]), np.ascontiguousarray(depth, dtype=np.float32)

    def render_depth(self, model, transforms: np.ndarray) -> np.ndarray:
        """Depth only (H, W) float32 metres of the posed model, one pyrender scene render + read-back.

        The thesis's way of rendering a hypothesis (one full-frame render per
        particle); the benchmark's naive baseline. Extra meshes are dropped from the scene.
        """
        import pyrender

        self._setup()
        nodes = self._hand(model, (0.5, 0.5, 0.5))
        for (node, _), m in zip(nodes, _check_transforms(transforms, len(nodes), batched=False)):
            node.matrix = m
            node.mesh.is_visible = True
        self._update_extra([])
        return np.asarray(self._renderer.render(self._scene, flags=pyrender.RenderFlags.DEPTH_ONLY), np.float32)

    def _update_extra(self, extra: list) -> None:
        import pyrender

        wanted = {}
        for item in extra:
            try:
                mesh, color, pose = item
            except (TypeError, ValueError):
                raise RenderError("extra meshes must be (trimesh, (r, g, b), pose 4x4) triples") from None
            pose = np.asarray(pose, dtype=np.float64)
            if pose.shape != (4, 4):
                raise RenderError(f"extra mesh pose must be 4x4, got {pose.shape}")
            wanted[id(mesh)] = (mesh, color, pose)
        for key in [k for k in self._extra if k not in wanted]:
            self._scene.remove_node(self._extra.pop(key)[1])  # pyrender frees its buffers at the next render
        for key, (mesh, color, pose) in wanted.items():
            if key not in self._extra:
                drawn = pyrender.Mesh.from_trimesh(mesh, material=self._material(color), smooth=False)
                node = pyrender.Node(mesh=drawn, matrix=np.eye(4))
                self._scene.add_node(node)
                self._extra[key] = (mesh, node, self._drawn_materials(drawn))  # holding the mesh keeps id() unique
            _, node, materials = self._extra[key]
            node.matrix = pose
            self._paint(materials, color)

    def program_count(self) -> int:
        """GL programs compiled by this renderer (bounded: one per shader variant)."""
        return 0 if self._renderer is None else len(self._renderer._renderer._program_cache._program_cache)

    def close(self) -> None:
        if self._renderer is not None and self._pid == os.getpid():
            self._renderer.delete()
        self._renderer = None

    def __enter__(self) -> "ShadedRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def render_shaded(model, transforms: np.ndarray, intrinsics: Intrinsics, width: int, height: int,
                  color=(0.85, 0.65, 0.55), backend: str = "osmesa") -> np.ndarray:
    """One shaded render of the posed model: (H, W, 4) uint8 RGBA, background alpha 0.

    Builds and closes a :class:`ShadedRenderer`; keep one of those for many frames.
    """
    with ShadedRenderer(width, height, intrinsics, backend=backend) as r:
        rgb, depth = r.render(model, transforms, color=color)
    alpha = np.where(depth > BACKGROUND, 255, 0).astype(np.uint8)
    return np.dstack([rgb, alpha])
