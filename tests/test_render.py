"""The renderers (thesis 3.4) against analytic answers, on real OpenGL (OSMesa here, EGL in a subprocess)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from handtrack_cli.camera import Intrinsics, Roi
from handtrack_cli.model import primitives
from handtrack_cli.render import (
    BACKGROUND,
    DepthRenderer,
    PrimitiveSet,
    ShadedRenderer,
    render_shaded,
)
from handtrack_cli.render.platforms import RenderError, select_backend

REPO = Path(__file__).resolve().parents[1]
K = Intrinsics(fx=400.0, fy=410.0, cx=159.5, cy=119.5)
W, H = 320, 240

# Run every renderer of this module on OSMesa (the default backend); EGL runs in a subprocess.
select_backend("osmesa")


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")  # pragma: no cover


def affine(scale=(1.0, 1.0, 1.0), translation=(0.0, 0.0, 0.0), rotation=None) -> np.ndarray:
    m = np.eye(4)
    r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    m[:3, :3] = r @ np.diag(scale)
    m[:3, 3] = translation
    return m


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


SPHERE = PrimitiveSet.of([primitives.SPHERE])
WALL = trimesh.creation.box((3.0, 3.0, 0.02))


# ---------------------------------------------------------------------------
# ShadedRenderer
# ---------------------------------------------------------------------------

def test_shaded_wall_depth_colour_and_background():
    """A fronto-parallel wall at z = 1 m renders at its front face z = 0.99 m, in its colour; no hand drawn."""
    with ShadedRenderer(W, H, K) as r:
        rgb, depth = r.render(extra=[(WALL, (0.1, 0.2, 0.9), affine(translation=(0, 0, 1.0)))])
        assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8
        assert depth.shape == (H, W) and depth.dtype == np.float32
        np.testing.assert_allclose(depth, 0.99, atol=1e-4)
        assert (rgb[..., 2] > rgb[..., 0]).all()
        # the wall moved out of view: nothing left, background is 0 and black
        rgb, depth = r.render(extra=[(WALL, (0.1, 0.2, 0.9), affine(translation=(0, 0, -2.0)))])
        assert (depth == BACKGROUND).all() and (rgb == 0).all()


def test_shaded_sphere_silhouette_matches_projection_and_mirroring():
    """The sphere's silhouette lies inside the analytic disc; a mirrored transform draws the same pixels."""
    t = affine(scale=(0.05, 0.05, 0.05), translation=(0.02, -0.01, 0.5))
    rgba = render_shaded(SPHERE, t[None], K, W, H, color=(0.9, 0.6, 0.5))
    assert rgba.shape == (H, W, 4) and rgba.dtype == np.uint8
    alpha = rgba[..., 3] > 0
    assert (rgba[~alpha, :3] == 0).all()
    # analytic: a ray through pixel (u, v) hits the sphere iff its distance to the centre < radius
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, dtype=float)], -1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    c = np.array([0.02, -0.01, 0.5])
    dist = np.linalg.norm(np.cross(rays, c), axis=-1)
    assert not (alpha & (dist > 0.0501)).any()  # the inscribed icosphere never exceeds the sphere
    assert alpha[dist < 0.05 * 0.85].all()  # and covers its inner part
    mirrored = t.copy()
    mirrored[:3, 0] *= -1  # det < 0
    rgba_m = render_shaded(SPHERE, mirrored[None], K, W, H)
    assert ((rgba_m[..., 3] > 0) == alpha).mean() > 0.995


def test_shaded_renderer_bounded_over_many_calls():
    """Programs stay at one per shader variant and memory flat over 300 renders with changing meshes (facts.md leak)."""
    model = PrimitiveSet.of([primitives.SPHERE, primitives.CYLINDER], [1.0, 0.6])
    rng = np.random.default_rng(1)
    with ShadedRenderer(160, 120, K) as r:
        walls = [trimesh.creation.box((1.0, 1.0, 0.01)) for _ in range(3)]
        for i in range(40):
            r.render(model, np.stack([affine((0.03,) * 3, (0, 0, 0.6)), affine((0.01, 0.01, 0.05), (0.05, 0, 0.6))]),
                     extra=[(walls[i % 3], (0.5, 0.5, 0.5), affine(translation=(0, 0, 1.5)))])
        programs, before = r.program_count(), rss_mb()
        for i in range(300):
            t = np.stack([affine((0.03,) * 3, (rng.normal(0, 0.01), 0, 0.6)),
                          affine((0.01, 0.01, 0.05), (0.05, 0, 0.6))])
            r.render(model, t, color=tuple(rng.random(3)),
                     extra=[(walls[i % 3], (0.5, 0.5, 0.5), affine(translation=(0, 0, 1.5)))])
        assert r.program_count() == programs <= 2
        assert rss_mb() - before < 40


def test_shaded_colour_changes_reach_meshes_already_drawn():
    """A mesh drawn once takes each new colour: its pixels equal a fresh renderer's first render in that colour.

    pyrender's Mesh.from_trimesh deep-copies the material it is given; the
    colour must go to the copy it draws (the hand's primitives and extras alike).
    """
    ball = PrimitiveSet.of([primitives.SPHERE])
    hand_pose = affine((0.04,) * 3, (0.0, 0.0, 0.5))[None]
    wall_pose = affine(translation=(0, 0, 1.0))
    red, blue = (0.9, 0.1, 0.1), (0.1, 0.2, 0.9)

    def first_render(hand_colour, wall_colour):
        with ShadedRenderer(W, H, K) as fresh:
            return fresh.render(ball, hand_pose, color=hand_colour, extra=[(WALL, wall_colour, wall_pose)])[0]

    with ShadedRenderer(W, H, K) as r:
        renders = [r.render(ball, hand_pose, color=c, extra=[(WALL, w, wall_pose)])[0]
                   for c, w in ((red, blue), (blue, red), (red, blue))]
    np.testing.assert_array_equal(renders[0], first_render(red, blue))
    np.testing.assert_array_equal(renders[1], first_render(blue, red))
    np.testing.assert_array_equal(renders[2], renders[0])
    centre, corner = (H // 2, W // 2), (5, 5)  # the sphere covers the centre, the wall the corner
    for rgb, (sphere_channel, wall_channel) in zip(renders, ((0, 2), (2, 0), (0, 2))):
        assert np.argmax(rgb[centre]) == sphere_channel and np.argmax(rgb[corner]) == wall_channel


def test_shaded_bad_input_is_a_render_error():
    with ShadedRenderer(32, 24, K) as r:
        with pytest.raises(RenderError, match="shape"):
            r.render(SPHERE, np.eye(4)[None].repeat(2, 0))
        with pytest.raises(RenderError, match="triples"):
            r.render(extra=[WALL])
    with pytest.raises(RenderError, match="fresh process"):
        select_backend("egl")
    with pytest.raises(RenderError, match="unknown OpenGL backend"):
        select_backend("glx")


def run_in_fresh_process(code: str) -> dict:
    """Run ``code`` (which prints one JSON line last) in a new interpreter: PyOpenGL binds one platform per process."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "EGL_DEVICE_ID")}
    with tempfile.TemporaryDirectory() as tmp:  # a script file, so that 'spawn' workers can import its functions
        script = Path(tmp) / "script.py"
        script.write_text(textwrap.dedent(code))
        r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, cwd=REPO,
                           timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_shaded_renderer_on_egl():
    out = run_in_fresh_process("""
        import json, numpy as np, trimesh
        from handtrack_cli.camera import Intrinsics
        from handtrack_cli.render import ShadedRenderer
        wall = trimesh.creation.box((3.0, 3.0, 0.02)); pose = np.eye(4); pose[2, 3] = 1.0
        with ShadedRenderer(64, 48, Intrinsics(80, 80, 31.5, 23.5), backend="egl") as r:
            for _ in range(50):
                rgb, depth = r.render(extra=[(wall, (0.1, 0.2, 0.9), pose)])
            print(json.dumps({"min": float(depth.min()), "max": float(depth.max()), "blue": int(rgb[..., 2].min()),
                              "programs": r.program_count()}))
    """)
    assert abs(out["min"] - 0.99) < 1e-4 and abs(out["max"] - 0.99) < 1e-4
    assert out["blue"] > 0 and out["programs"] == 1


@pytest.mark.parametrize("first", ["shaded", "depth"])
def test_egl_renderers_share_the_display_and_close_in_either_order(first):
    """Under EGL a shaded and a depth renderer of one process share one EGLDisplay: closing one leaves the
    other rendering, closing both works in either order, and a renderer made afterwards renders again."""
    out = run_in_fresh_process(f"""
        import json, numpy as np, trimesh
        from handtrack_cli.model import primitives
        from handtrack_cli.camera import Intrinsics
        from handtrack_cli.render import DepthRenderer, PrimitiveSet, ShadedRenderer
        from handtrack_cli.render.platforms.egl import _EGL_DISPLAY_USERS
        k = Intrinsics(80, 80, 31.5, 23.5)
        wall = trimesh.creation.box((3.0, 3.0, 0.02)); pose = np.eye(4); pose[2, 3] = 1.0
        ball = np.diag([0.1, 0.1, 0.1, 1.0]); ball[2, 3] = 0.5
        def shaded(r):
            return float(r.render(extra=[(wall, (0.1, 0.2, 0.9), pose)])[1].max())
        def depth(r):
            d = r.render_full(ball[None])
            return float(d[d > 0].min())
        renderers = {{"shaded": ShadedRenderer(64, 48, k, backend="egl"),
                     "depth": DepthRenderer(PrimitiveSet.of([primitives.SPHERE]), 64, 48, k, backend="egl")}}
        draw = {{"shaded": shaded, "depth": depth}}
        out = {{"before": {{n: draw[n](r) for n, r in renderers.items()}},
               "users": [sum(_EGL_DISPLAY_USERS.values())]}}
        first, second = {first!r}, {"depth" if first == "shaded" else "shaded"!r}
        renderers[first].close()
        out["users"].append(sum(_EGL_DISPLAY_USERS.values()))
        out["survivor"] = draw[second](renderers[second])
        renderers[second].close()
        out["users"].append(sum(_EGL_DISPLAY_USERS.values()))
        renderers[first].close(); renderers[second].close()  # closing twice is harmless
        with ShadedRenderer(64, 48, k, backend="egl") as s, \\
                DepthRenderer(PrimitiveSet.of([primitives.SPHERE]), 64, 48, k, backend="egl") as d:
            out["after"] = {{"shaded": shaded(s), "depth": depth(d)}}
        out["users"].append(sum(_EGL_DISPLAY_USERS.values()))
        print(json.dumps(out))
    """)
    second = "depth" if first == "shaded" else "shaded"
    assert abs(out["before"]["shaded"] - 0.99) < 1e-4  # the wall's front face
    assert 0.4 <= out["before"]["depth"] < 0.403  # the front of the 80-triangle sphere of radius 0.1 m at 0.5 m
    assert out["survivor"] == out["before"][second]
    assert out["after"] == out["before"]
    assert out["users"] == [2, 1, 0, 0]  # the display is terminated with the process's last context


# ---------------------------------------------------------------------------
# DepthRenderer: analytic answers
# ---------------------------------------------------------------------------

KS = Intrinsics(fx=300.0, fy=310.0, cx=79.5, cy=59.5)  # a small 160x120 camera for per-pixel ray tests
WS, HS = 160, 120


def pixel_rays(k: Intrinsics, w: int, h: int) -> np.ndarray:
    """(h, w, 3) rays through the pixel centres with z = 1 (so the ray parameter is the depth z)."""
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    return np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1)


def ray_sphere_depth(rays: np.ndarray, centre, radius: float) -> np.ndarray:
    """z of the first intersection of rays (z = 1 scaled) with a sphere, 0 where they miss."""
    c = np.asarray(centre, dtype=float)
    a = (rays * rays).sum(-1)
    b = (rays * c).sum(-1)
    disc = b * b - a * (c @ c - radius ** 2)
    t = (b - np.sqrt(np.maximum(disc, 0))) / a
    return np.where(disc > 0, t, 0.0)


def ray_ellipsoid_depth(rays: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """z of the first intersection of rays (z = 1 scaled) with the unit sphere under ``transform``, 0 where they miss."""
    inv = np.linalg.inv(transform[:3, :3])
    eye, d = inv @ -transform[:3, 3], rays @ inv.T  # the rays in the sphere's frame
    a, b = (d * d).sum(-1), (d * eye).sum(-1)
    disc = b * b - a * (eye @ eye - 1.0)
    return np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, 0.0)


def ray_cone_depth(rays: np.ndarray, transform: np.ndarray, taper: float) -> np.ndarray:
    """z of the first intersection of rays (z = 1 scaled) with the closed truncated unit cone (radius 1 at z = 0,
    ``taper`` at z = 1) under ``transform``, 0 where they miss."""
    inv = np.linalg.inv(transform[:3, :3])
    e, d = inv @ -transform[:3, 3], rays @ inv.T
    k = taper - 1.0
    re = 1.0 + k * e[2]
    a = d[..., 0] ** 2 + d[..., 1] ** 2 - k * k * d[..., 2] ** 2
    b = e[0] * d[..., 0] + e[1] * d[..., 1] - k * d[..., 2] * re
    c = e[0] ** 2 + e[1] ** 2 - re ** 2
    h = b * b - a * c
    best = np.full(a.shape, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        for sign in (-1.0, 1.0):  # the side, on its finite, positive-radius part
            t = (-b + sign * np.sqrt(np.maximum(h, 0.0))) / a
            z = e[2] + t * d[..., 2]
            ok = (h >= 0) & (t > 0) & (z >= 0) & (z <= 1) & (1 + k * z > 0)
            best = np.where(ok & (t < best), t, best)
        for zc in (0.0, 1.0):  # the end discs
            t = (zc - e[2]) / d[..., 2]
            xy = e[:2] + t[..., None] * d[..., :2]
            ok = (t > 0) & ((xy ** 2).sum(-1) <= (1 + k * zc) ** 2)
            best = np.where(ok & (t < best), t, best)
    return np.where(np.isfinite(best), best, 0.0)


def ray_mesh_depth(rays: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """z of the nearest intersection of rays (..., 3) from the origin with triangles (F, 3, 3) (Moller-Trumbore)."""
    d = rays.reshape(-1, 1, 3)
    v0, e1, e2 = triangles[:, 0], triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    p = np.cross(d, e2)
    det = (p * e1).sum(-1)
    inv = 1.0 / np.where(np.abs(det) < 1e-15, np.nan, det)
    s = -v0
    u = (s * p).sum(-1) * inv
    q = np.cross(s, e1)
    v = (d * q).sum(-1) * inv
    t = (e2 * q).sum(-1) * inv
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(hit, t, np.inf).min(axis=1)
    return np.where(np.isfinite(t), t, 0.0).reshape(rays.shape[:-1])


def posed_triangles(kind: int, taper: float, transform: np.ndarray) -> np.ndarray:
    m = primitives.primitive_mesh(kind, taper)
    v = m.vertices @ transform[:3, :3].T + transform[:3, 3]
    return v[m.faces]


def compare(rendered: np.ndarray, reference: np.ndarray, tol_m: float, min_agree: float = 0.995):
    """Silhouettes agree on all but grazing pixels; depth within ``tol_m`` where both are foreground."""
    fg_r, fg_a = rendered > BACKGROUND, reference > BACKGROUND
    assert fg_a.sum() > 100
    assert (fg_r == fg_a).mean() >= min_agree, (fg_r != fg_a).sum()
    both = fg_r & fg_a
    err = np.abs(rendered[both] - reference[both])
    assert err.max() <= tol_m, err.max()
    return err


@pytest.fixture(scope="module")
def sphere_renderer():
    with DepthRenderer(SPHERE, WS, HS, KS, tile=(32, 24), max_tiles=16) as r:
        yield r


def test_mesh_sphere_depth_is_the_ray_intersection():
    """A finger-joint-sized sphere (r = 9 mm) drawn as a mesh: analytic ray-sphere depth within 1 mm per pixel."""
    centre, radius = (0.012, -0.006, 0.35), 0.009
    with DepthRenderer(SPHERE, WS, HS, KS, raycast=False) as r:
        depth = r.render_full(affine((radius,) * 3, centre)[None])
    assert depth.dtype == np.float32 and depth.shape == (HS, WS)
    rays = pixel_rays(KS, WS, HS)
    analytic = ray_sphere_depth(rays, centre, radius)
    compare(depth, analytic, tol_m=3e-3, min_agree=0.99)  # silhouette: grazing rays on the 80-triangle sphere
    unit = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    off_axis = np.linalg.norm(np.cross(unit, centre), axis=-1)  # ray-to-centre distance
    # off the silhouette band the 80-triangle sphere is within 1 mm of the true one (its faces sag up to 0.9 mm)
    interior = off_axis < 0.75 * radius
    assert interior.sum() > 80
    assert np.abs(depth[interior] - analytic[interior]).max() <= 1e-3
    # and exactly the depth of the 80-triangle icosphere it draws (ray-polyhedron intersection), to 0.05 mm
    tri = posed_triangles(primitives.SPHERE, 1.0, affine((radius,) * 3, centre))
    compare(depth, ray_mesh_depth(rays, tri), tol_m=5e-5)


def test_raycast_sphere_depth_is_the_exact_ray_intersection(sphere_renderer):
    """A ray-cast sphere (r = 9 mm) and a tilted ellipsoid are their analytic ray intersections to 0.05 mm, silhouettes
    included."""
    centre, radius = (0.012, -0.006, 0.35), 0.009
    depth = sphere_renderer.render_full(affine((radius,) * 3, centre)[None])
    assert depth.dtype == np.float32 and depth.shape == (HS, WS)
    rays = pixel_rays(KS, WS, HS)
    compare(depth, ray_sphere_depth(rays, centre, radius), tol_m=5e-5, min_agree=0.9995)
    t = affine((0.02, 0.012, 0.008), (-0.01, 0.01, 0.3), rot_x(0.7))
    compare(sphere_renderer.render_full(t[None]), ray_ellipsoid_depth(rays, t), tol_m=5e-5, min_agree=0.9995)


@pytest.mark.parametrize("raycast", [False, True])
def test_cylinder_and_cone_depth_are_the_ray_intersection(raycast):
    """A straight cylinder seen side-on: analytic depth within 1 mm (ray-cast: 0.05 mm); a tapered elliptic cone:
    the depth of the mesh drawn (ray-cast: of a 36-sided mesh, to 0.5 mm, the mesh's sag at grazing rays)."""
    r_cyl, length = 0.01, 0.06
    rot = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=float)  # local +z -> camera +x (axis across the view)
    t_cyl = affine((r_cyl, r_cyl, length), (-0.03, 0.004, 0.3), rot)
    cone = PrimitiveSet.of([primitives.CYLINDER], [0.5])
    t_cone = affine((0.012, 0.008, 0.05), (0.0, -0.02, 0.32), rot_x(0.9))  # elliptic, tilted, tapered
    rays = pixel_rays(KS, WS, HS)
    with DepthRenderer(PrimitiveSet.of([primitives.CYLINDER]), WS, HS, KS, raycast=raycast) as r:
        depth = r.render_full(t_cyl[None])
    # analytic: the circular cylinder y^2 + (z - z0)^2 = r^2 about the line (y0, z0), x in [x0, x0 + L]
    y0, z0 = 0.004, 0.3
    a = rays[..., 1] ** 2 + 1.0
    b = rays[..., 1] * y0 + z0
    disc = b * b - a * (y0 ** 2 + z0 ** 2 - r_cyl ** 2)
    z = (b - np.sqrt(np.maximum(disc, 0))) / a
    x = rays[..., 0] * z
    off_axis = np.abs(rays[..., 1] * z0 - y0) / np.sqrt(a)  # ray-to-axis distance in the y-z plane
    # away from the caps' rim and (meshes) the grazing silhouette band (12 flat sides sag up to 0.34 mm)
    inside = (off_axis < (0.999 if raycast else 0.75) * r_cyl) & (x > -0.03 + 0.002) & (x < 0.03 - 0.002)
    err = np.abs(depth[inside] - z[inside])
    assert inside.sum() > 300 and err.max() <= (5e-5 if raycast else 1e-3), err.max()
    if not raycast:
        compare(depth, ray_mesh_depth(rays, posed_triangles(primitives.CYLINDER, 1.0, t_cyl)), tol_m=5e-5)
    with DepthRenderer(cone, WS, HS, KS, raycast=raycast) as r:
        depth = r.render_full(t_cone[None])
    if raycast:
        m = primitives.primitive_mesh(primitives.CYLINDER, 0.5, resolution=3)
        fine = (m.vertices @ t_cone[:3, :3].T + t_cone[:3, 3])[m.faces]
        compare(depth, ray_mesh_depth(rays, fine), tol_m=5e-4, min_agree=0.995)
    else:
        compare(depth, ray_mesh_depth(rays, posed_triangles(primitives.CYLINDER, 0.5, t_cone)), tol_m=5e-5)


def test_raycast_rectangles_hold_every_pixel_of_their_primitive():
    """Oblique ellipsoids and tapered elliptic cones, some cut by the image's edge or filling most of it: every
    pixel whose ray hits the exact primitive is drawn at its depth (the rectangle from the projected conics is never
    too small), and no other."""
    rng = np.random.default_rng(11)
    rays = pixel_rays(KS, WS, HS)
    cone_taper = (0.4, 1.0, 1.7)
    model = PrimitiveSet.of([primitives.SPHERE] + [primitives.CYLINDER] * 3, [1.0, *cone_taper])
    missed = drawn_wrongly = hit = 0
    with DepthRenderer(model, WS, HS, KS) as r:
        for _ in range(12):
            z = rng.uniform(0.15, 0.5)
            t = np.stack([affine(rng.uniform(0.004, 0.03, 3), (*rng.uniform(-0.3, 0.3, 2) * z, z),
                                 np.linalg.qr(rng.normal(size=(3, 3)))[0]) for _ in range(4)])
            t[1:, :3, 2] *= 3.0  # long cones
            for i in range(4):
                away = np.tile(affine((0.01,) * 3, (0, 0, -1.0)), (4, 1, 1))  # the others behind the camera
                away[i] = t[i]
                depth = r.render_full(away)
                ref = ray_ellipsoid_depth(rays, t[0]) if i == 0 else ray_cone_depth(rays, t[i], cone_taper[i - 1])
                fg, fg_ref = depth > BACKGROUND, ref > BACKGROUND
                missed += (fg_ref & ~fg).sum()
                drawn_wrongly += (fg & ~fg_ref).sum()
                hit += fg_ref.sum()
                both = fg & fg_ref
                if both.any():
                    assert np.abs(depth[both] - ref[both]).max() <= 5e-5
    assert hit > 20000 and missed <= 2e-4 * hit and drawn_wrongly <= 2e-4 * hit, (hit, missed, drawn_wrongly)


def test_a_cone_longer_than_its_tile_stays_in_it():
    """A long tilted cone across its tile, edge to edge, and a cone reaching nearer than z_near (cast over its
    whole tile) fill their own tiles and nothing of their neighbours'; each tile as when drawn alone."""
    cone = PrimitiveSet.of([primitives.CYLINDER], [0.6])
    axis = np.array([0.78, 0.62, 0.1]) / np.linalg.norm([0.78, 0.62, 0.1])  # across the tile's diagonal and beyond
    side = np.cross(axis, [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(axis, [0.0, 0.0, 1.0]))
    long = affine((0.006, 0.004, 0.25), (-0.1, -0.08, 0.45), np.column_stack([side, np.cross(axis, side), axis]))
    near = affine((0.05, 0.05, 0.3), (0.0, 0.0, 0.05))  # reaches nearer than z_near: the whole tile is cast
    away = affine((0.01,) * 3, (0.0, 0.0, -1.0))
    hyps = np.stack([away, long, away, away, near, away])[:, None]
    roi = Roi.around(np.array([[60.0, 40.0], [100.0, 80.0]]), 0.0, (WS, HS), aspect=1.0)
    with DepthRenderer(cone, WS, HS, KS, tile=(24, 24), max_tiles=6) as r:
        tiles = r.render_tiles(hyps, roi)
        alone = r.render_tiles(hyps[[1, 4]], roi)
    assert (tiles[1][:, 0] > 0).any() and (tiles[1][:, -1] > 0).any() and (tiles[4] > 0).mean() > 0.2  # edge to edge
    assert (tiles[[0, 2, 3, 5]] == BACKGROUND).all()
    np.testing.assert_array_equal(tiles[[1, 4]], alone)


def test_mirrored_transforms_render_without_culling(sphere_renderer):
    t = affine((0.02, 0.015, 0.01), (0.0, 0.0, 0.4), rot_x(0.3))
    m = t.copy()
    m[:3, 1] *= -1  # det < 0: the same surface, opposite winding
    np.testing.assert_allclose(sphere_renderer.render_full(m[None]), sphere_renderer.render_full(t[None]), atol=1e-6)


# ---------------------------------------------------------------------------
# Tiles, the ROI camera and resampling
# ---------------------------------------------------------------------------

def random_hypotheses(rng, p: int, n_sph: int = 3, n_cyl: int = 2, z: float = 0.4) -> np.ndarray:
    """(p, n, 4, 4) random scaled, rotated primitives near the optical axis at depth ``z``."""
    n = n_sph + n_cyl
    t = np.tile(np.eye(4), (p, n, 1, 1))
    q = rng.normal(size=(p, n, 3, 3))
    rot, _ = np.linalg.qr(q)
    t[..., :3, :3] = rot * rng.uniform(0.006, 0.02, (p, n, 1, 3))
    t[..., :3, 3] = rng.normal([0, 0, z], [0.02, 0.02, 0.01], (p, n, 3))
    return t


MIXED = PrimitiveSet.of([0, 0, 0, 1, 1], [1, 1, 1, 0.7, 1.0])


def tile_mismatch(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels whose depths differ by more than 0.1 mm.

    A tile elsewhere in the framebuffer sees its vertices shifted by a whole
    number of pixels in float32 clip space; the rasterizer's sub-pixel
    snapping (1/256 px on llvmpipe) can then flip the coverage of a pixel
    centre lying within ~1/256 px of an edge: about 1 pixel in 10^4-10^5.
    """
    return float((np.abs(a - b) > 1e-4).mean())


def test_each_tile_equals_its_hypothesis_rendered_alone():
    rng = np.random.default_rng(3)
    hyps = random_hypotheses(rng, 23)
    roi = Roi.around(KS.project(hyps[..., :3, 3].reshape(-1, 3)), 0.3, (WS, HS), aspect=40 / 30)
    with DepthRenderer(MIXED, WS, HS, KS, tile=(40, 30), max_tiles=10) as r:  # 23 = 3 passes of <= 10
        tiles = r.render_tiles(hyps, roi)
        assert tiles.shape == (23, 30, 40) and tiles.dtype == np.float32
        alone = np.concatenate([r.render_tiles(hyps[i:i + 1], roi) for i in range(23)])
        assert tile_mismatch(tiles, alone) <= 1e-3
        assert (tiles > 0).mean() > 0.05


def test_no_hypothesis_bleeds_into_a_neighbouring_tile(sphere_renderer):
    """A sphere far larger than the ROI fills its own tile and nothing of its neighbours (clip distances)."""
    big = affine((0.2,) * 3, (0.0, 0.0, 0.5))
    away = affine((0.01,) * 3, (0.0, 0.0, -1.0))  # behind the camera: an empty tile
    hyps = np.stack([away, away, big, away, away, away, big, away])[:, None]
    roi = Roi.around(np.array([[70.0, 50.0], [90.0, 70.0]]), 0.0, (WS, HS), aspect=32 / 24)
    tiles = sphere_renderer.render_tiles(hyps, roi)
    assert (tiles[[2, 6]] > 0).all()
    assert (tiles[[0, 1, 3, 4, 5, 7]] == BACKGROUND).all()


def test_roi_camera_and_resample_agree_with_the_full_frame():
    """Full-frame depth resampled to the ROI equals the tile: exactly at an odd integer zoom, closely otherwise."""
    rng = np.random.default_rng(5)
    hyps = random_hypotheses(rng, 4)
    with DepthRenderer(MIXED, WS, HS, KS, tile=(32, 24), max_tiles=4) as r:
        # zoom 3 with the box on pixel edges: tile pixel centres fall on full-image pixel centres
        exact = Roi(40 - 0.5, 25 - 0.5, 40 - 0.5 + 96, 25 - 0.5 + 72)
        tiles = r.render_tiles(hyps, exact)
        for i in range(4):
            full = exact.resample(r.render_full(hyps[i]), 32, 24)
            assert ((tiles[i] > 0) == (full > 0)).mean() >= 0.998
            both = (tiles[i] > 0) & (full > 0)
            assert np.abs(tiles[i][both] - full[both]).max() <= 1e-4
        # an arbitrary box (non-integer zoom, partly outside the image): nearest-neighbour agreement
        loose = Roi(-12.3, 5.7, 131.9, 113.1)
        tiles = r.render_tiles(hyps, loose)
        for i in range(4):
            full = loose.resample(r.render_full(hyps[i]), 32, 24)
            assert ((tiles[i] > 0) == (full > 0)).mean() >= 0.97
            both = (tiles[i] > 0) & (full > 0)
            assert np.median(np.abs(tiles[i][both] - full[both])) <= 1e-3


def test_roi_geometry_by_hand():
    roi = Roi.around(np.array([[10.0, 20.0], [29.0, 29.0]]), 0.5, (640, 480), aspect=1.0)
    # pixels 10..29 x 20..29 cover [9.5, 29.5] x [19.5, 29.5]: 20 x 10, padded x2 -> 40 x 20, square -> 40 x 40
    assert (roi.u0, roi.v0, roi.u1, roi.v1) == (-0.5, 4.5, 39.5, 44.5)
    cam = roi.camera(Intrinsics(500.0, 500.0, 319.5, 239.5), 80, 80)  # zoom 2
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (1000.0, 1000.0, 639.5, 469.5)
    # the tile camera maps a point to tile pixel 2 (u - u0) - 0.5
    point = np.array([0.01, -0.02, 0.5])
    u, v = Intrinsics(500.0, 500.0, 319.5, 239.5).project(point)
    assert np.allclose(cam.project(point), [2 * (u + 0.5) - 0.5, 2 * (v - 4.5) - 0.5])
    # clipped to the image; the whole image when no point is finite
    clipped = Roi.around(np.array([[-50.0, -50.0], [15.0, 11.0]]), 0.0, (640, 480), aspect=1.0)
    assert clipped == Roi(-0.5, -2.5, 15.5, 13.5)  # [-0.5, 15.5] x [-0.5, 11.5] made square about its centre
    assert Roi.around(np.array([[3.0, 3.0]]), 0.0, (640, 480)) == Roi(-1.0, -1.0, 7.0, 7.0)  # min_size 8
    assert Roi.around(np.full((3, 2), np.nan), 0.0, (64, 48), aspect=64 / 48) == Roi.full((64, 48))
    image = np.arange(48 * 64, dtype=np.float32).reshape(48, 64)
    np.testing.assert_array_equal(Roi.full((64, 48)).resample(image, 64, 48), image)
    half = Roi(-0.5, -0.5, 63.5, 47.5).resample(image, 32, 24)  # centres at 0.5, 2.5, ... round up
    np.testing.assert_array_equal(half, image[1::2, 1::2])
    outside = Roi(-10.5, -0.5, 9.5, 19.5).resample(image, 20, 20, fill=-1)
    assert (outside[:, :10] == -1).all() and (outside[:, 10:] == image[:20, :10]).all()
    assert list(roi.contains(np.array([[0, 5], [40, 5]]))) == [True, False]
    assert roi.union(Roi(100, 100, 101, 101)) == Roi(-0.5, 4.5, 101, 101)
    assert roi.grow(2.0) == Roi(-20.5, -15.5, 59.5, 64.5)
    with pytest.raises(RenderError, match="non-empty"):
        Roi(5, 5, 5, 9)


def test_depth_renderer_bad_input(sphere_renderer):
    with pytest.raises(RenderError, match=r"\(P, 1, 4, 4\)"):
        sphere_renderer.render_tiles(np.eye(4)[None], Roi.full((WS, HS)))
    with pytest.raises(RenderError, match="z_near"):
        DepthRenderer(SPHERE, WS, HS, KS, z_near=1.0, z_far=0.5)
    with pytest.raises(RenderError, match="unknown primitive kind"):
        DepthRenderer(PrimitiveSet.of([7]), WS, HS, KS)


# ---------------------------------------------------------------------------
# The real hand model, bounded resources, workers, EGL
# ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def hand():
    from handtrack_cli.model import HandModel

    return HandModel.load()


def gl_program_names(limit: int = 2048) -> int:
    """Live GL program objects in the current context (glIsProgram over the names Mesa hands out)."""
    from OpenGL import GL

    return sum(bool(GL.glIsProgram(i)) for i in range(1, limit))


@pytest.mark.parametrize("raycast", [False, True])
def test_real_hand_model_tiles_match_full_frame_and_stay_bounded(hand, raycast):
    """2560 hypotheses of the 37-primitive hand, meshes or ray-cast: tiles agree with the full frame; RSS and
    GL programs (one for meshes, one per ray-cast kind) stay flat."""
    from handtrack_cli.bench import benchmark_hypotheses
    from handtrack_cli.camera import KINECT_V1

    transforms, keypoints = benchmark_hypotheses(hand, 64, seed=2)
    assert transforms.shape == (64, 37, 4, 4)
    roi = Roi.around(KINECT_V1.project(keypoints), 0.1, (640, 480), aspect=1.0)
    with DepthRenderer(hand, 640, 480, KINECT_V1, tile=(48, 48), max_tiles=64, raycast=raycast) as r:
        tiles = r.render_tiles(transforms, roi)
        full = r.render_full(transforms[0])
        # the hand is in front of the camera at about 0.5 m and fills a good part of its tile
        fg = tiles > 0
        assert 0.15 < fg.mean() < 0.9 and 0.4 < tiles[fg].min() and tiles[fg].max() < 0.65
        agree = (roi.resample(full, 48, 48) > 0) == fg[0]
        assert agree.mean() > 0.95
        alone = np.concatenate([r.render_tiles(transforms[i:i + 1], roi) for i in range(0, 64, 9)])
        assert tile_mismatch(tiles[::9], alone) <= 1e-3
        programs, before = gl_program_names(), rss_mb()
        for i in range(40):  # 40 passes x 64 = 2560 hypotheses
            r.render_tiles(transforms[::-1] if i % 2 else transforms, roi)
        assert gl_program_names() == programs == (2 if raycast else 1)
        assert rss_mb() - before < 20


@pytest.mark.parametrize("raycast", [False, True])
def test_a_pass_does_not_depend_on_the_passes_before_it(hand, raycast):
    """The GL state a pass leaves (framebuffer, tile layout, camera uniforms, culling) is set again when the
    next pass needs another: interleaved full frames, two boxes and a left hand's mirrored (unculled) pass
    give each pass's depth exactly as a fresh renderer does."""
    from handtrack_cli.bench import benchmark_hypotheses
    from handtrack_cli.camera import KINECT_V1

    transforms, keypoints = benchmark_hypotheses(hand, 16, seed=4)
    near = Roi.around(KINECT_V1.project(keypoints), 0.1, (640, 480), aspect=1.0)
    wide = Roi.around(KINECT_V1.project(keypoints), 0.6, (640, 480), aspect=1.0)
    mirrored = transforms @ np.diag([-1.0, 1.0, 1.0, 1.0])
    jobs = [("tiles", transforms, near), ("full", transforms[3], None), ("tiles", transforms[:5], wide),
            ("tiles", mirrored, near), ("full", mirrored[0], None), ("tiles", transforms, near)]

    def draw(r, kind, t, roi):
        return r.render_tiles(t, roi) if kind == "tiles" else r.render_full(t)

    with DepthRenderer(hand, 640, 480, KINECT_V1, tile=(64, 64), max_tiles=16, raycast=raycast) as shared:
        interleaved = [draw(shared, *job) for job in jobs]
    for job, got in zip(jobs, interleaved):
        with DepthRenderer(hand, 640, 480, KINECT_V1, tile=(64, 64), max_tiles=16, raycast=raycast) as fresh:
            assert np.array_equal(got, draw(fresh, *job)), job[0]
    assert (interleaved[0] > 0).mean() > 0.15 and (interleaved[1] > 0).mean() > 0.005


@pytest.mark.parametrize("handedness", ["right", "left"])
def test_culled_pass_equals_unculled_pass(handedness):
    """Back-face culling of the meshes (`render.raycast = false`; a pass whose transforms' determinants share one
    sign) changes no depth.

    The same generation is rendered once alone (culled: det > 0 for a right
    hand, < 0 for a left one) and once with a mirrored copy of its first
    hypothesis placed behind the camera: that hypothesis draws nothing but
    mixes the signs, so the pass is drawn without culling.
    """
    from handtrack_cli.bench import benchmark_hypotheses
    from handtrack_cli.camera import KINECT_V1
    from handtrack_cli.model import HandModel

    model = HandModel.load(handedness=handedness)
    transforms, keypoints = benchmark_hypotheses(model, 16, seed=7)
    det = np.linalg.det(transforms[..., :3, :3])
    assert ((det > 0) if handedness == "right" else (det < 0)).all()
    behind = transforms[0].copy()
    behind[:, :3, 0] *= -1  # mirrored: the opposite determinant sign
    behind[:, 2, 3] -= 2.0  # about 1.5 m behind the camera
    roi = Roi.around(KINECT_V1.project(keypoints), 0.1, (640, 480), aspect=1.0)
    with DepthRenderer(model, 640, 480, KINECT_V1, tile=(64, 64), max_tiles=17, raycast=False) as r:
        culled = r.render_tiles(transforms, roi)
        unculled = r.render_tiles(np.concatenate([transforms, behind[None]]), roi)
    assert (unculled[16] == BACKGROUND).all()
    assert (culled > 0).mean() > 0.15
    assert (np.abs(culled - unculled[:16]) > 1e-4).sum() <= 5  # of 16 x 64 x 64 pixels


def test_spawned_and_forked_workers_render_like_the_parent(hand):
    """A renderer built in the parent renders in 'spawn' workers and in children forked before any GL use."""
    out = run_in_fresh_process("""
        import json, multiprocessing as mp, numpy as np
        from handtrack_cli.bench import benchmark_hypotheses
        from handtrack_cli.camera import KINECT_V1, Roi
        from handtrack_cli.errors import RenderError
        from handtrack_cli.model import HandModel
        from handtrack_cli.render import DepthRenderer

        model = HandModel.load()
        T, kp = benchmark_hypotheses(model, 8, seed=4)
        roi = Roi.around(KINECT_V1.project(kp), 0.1, (640, 480))
        r = DepthRenderer(model, 640, 480, KINECT_V1, tile=(32, 32), max_tiles=8)

        def work(part):
            return r.render_tiles(part, roi)

        def forked_after_gl(_):
            try:
                r.render_tiles(T[:1], roi)
                return "rendered"
            except RenderError as e:
                return str(e)

        if __name__ == "__main__":
            with mp.get_context("fork").Pool(2) as pool:  # no GL context in the parent yet
                forked = np.concatenate(pool.map(work, [T[:4], T[4:]]))
            with mp.get_context("spawn").Pool(2) as pool:
                spawned = np.concatenate(pool.map(work, [T[:4], T[4:]]))
            mine = r.render_tiles(T, roi)
            with mp.get_context("fork").Pool(1) as pool:
                late = pool.map(forked_after_gl, [0])[0]
            off = lambda a: float((np.abs(a - mine) > 1e-4).mean())  # see tile_mismatch()
            print(json.dumps({"forked": off(forked), "spawned": off(spawned), "fg": float((mine > 0).mean()),
                              "late": late}))
    """)
    assert out["fg"] > 0.1 and out["forked"] <= 1e-3 and out["spawned"] <= 1e-3
    assert "forked after its parent created an OpenGL context" in out["late"]


def test_depth_renderer_on_egl_matches_osmesa(tmp_path, hand):
    """The EGL backend (llvmpipe here, NVIDIA where a GPU exists) renders the same tiles as OSMesa."""
    from handtrack_cli.bench import benchmark_hypotheses
    from handtrack_cli.camera import KINECT_V1

    transforms, keypoints = benchmark_hypotheses(hand, 16, seed=6)
    np.save(tmp_path / "t.npy", transforms)
    roi = Roi.around(KINECT_V1.project(keypoints), 0.1, (640, 480))
    np.save(tmp_path / "roi.npy", [roi.u0, roi.v0, roi.u1, roi.v1])
    out = run_in_fresh_process(f"""
        import json, numpy as np
        from handtrack_cli.bench import gl_description
        from handtrack_cli.camera import KINECT_V1, Roi
        from handtrack_cli.model import HandModel
        from handtrack_cli.render import DepthRenderer
        t = np.load({str(tmp_path / 't.npy')!r}); roi = Roi(*np.load({str(tmp_path / 'roi.npy')!r}))
        with DepthRenderer(HandModel.load(), 640, 480, KINECT_V1, tile=(64, 64), max_tiles=16, backend="egl") as r:
            np.save({str(tmp_path / 'egl.npy')!r}, r.render_tiles(t, roi))
            info = gl_description()
        print(json.dumps(info))
    """)
    assert "Mesa" in out["gl_version"] or "NVIDIA" in out["gl_version"]
    egl = np.load(tmp_path / "egl.npy")
    with DepthRenderer(hand, 640, 480, KINECT_V1, tile=(64, 64), max_tiles=16) as r:
        mine = r.render_tiles(transforms, roi)
    assert ((egl > 0) == (mine > 0)).mean() > 0.999
    both = (egl > 0) & (mine > 0)
    assert np.abs(egl[both] - mine[both]).max() <= 1e-4


def test_bench_render_cli(tmp_path):
    """`handtrack bench render --json` measures both backends in one run; bad flags exit 2 with one line."""
    from handtrack_cli.cli import main

    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    r = subprocess.run([sys.executable, "-m", "handtrack_cli.cli", "bench", "render", "--json", "--passes", "2",
                        "--tile", "32x32"], capture_output=True, text=True, env=env, cwd=REPO, timeout=300)
    if r.returncode != 0 and "No module named handtrack_cli.cli.__main__" in r.stderr:  # pragma: no cover
        pytest.fail(r.stderr)
    assert r.returncode == 0, r.stderr[-2000:]
    result = json.loads(r.stdout)
    assert result["tile"] == [32, 32] and result["machine"]["cores"] >= 1
    for name in ("osmesa", "egl"):
        b = result["backends"][name]
        assert set(b["tiled_ms_per_hypothesis"]) == {"16", "64"}
        assert all(v > 0 for v in b["tiled_ms_per_hypothesis"].values())
        assert set(b["mesh_tiled_ms_per_hypothesis"]) == {"16", "64"}  # ray-cast against meshes, one run
        assert all(v > 0 for v in b["mesh_tiled_ms_per_hypothesis"].values())
        assert b["naive_ms_per_hypothesis"] > 0 and b["speedup_vs_naive"] > 0  # how much faster: docs/benchmarks.md
        assert b["naive_programs"] <= 2
    assert main(["bench", "render", "--tile", "4x4"]) == 2
    assert main(["bench", "render", "--gl", "glx"]) == 2
