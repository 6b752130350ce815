"""The two shape primitives of the hand model (thesis fig. 3.8).

* ``SPHERE``: the unit sphere, radius 1, centred at the origin. Scaled
  non-uniformly it is an ellipsoid (palm caps, thumb base, joints, tips).
* ``CYLINDER``: the unit cylinder, base disc of radius 1 in the plane z = 0,
  axis +z, height 1. With ``taper`` t != 1 the top disc has radius t: a
  truncated cone (finger segments). Scaled non-uniformly in x, y it is an
  elliptic cylinder (palm).

Both the renderer and the mesh export build their triangles here, so the
rendered and exported shapes are the same surfaces.
"""

from __future__ import annotations

import numpy as np
import trimesh

SPHERE = 0
CYLINDER = 1
KIND_NAMES = {SPHERE: "sphere", CYLINDER: "cylinder"}


def unit_sphere(subdivisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Icosphere vertices (V, 3) float32 and faces (F, 3) int32.

    ``subdivisions`` 1 gives 80 triangles (enough at tile sizes, facts.md),
    3 gives 1280 (mesh export).
    """
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return m.vertices.astype(np.float32), m.faces.astype(np.int32)


def unit_cylinder(sections: int = 12, taper: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Closed (truncated-cone) cylinder, base radius 1 at z=0, top radius ``taper`` at z=1.

    Returns vertices (V, 3) float32 and outward-wound faces (F, 3) int32.
    ``taper`` 1 with the renderer's per-instance taper gives any cone.
    """
    a = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    bottom = np.column_stack([ring, np.zeros(sections)])
    top = np.column_stack([ring * taper, np.ones(sections)])
    verts = np.vstack([bottom, top, [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    i = np.arange(sections)
    j = (i + 1) % sections
    cb, ct = 2 * sections, 2 * sections + 1
    side = np.concatenate([np.stack([i, j, sections + j], 1), np.stack([i, sections + j, sections + i], 1)])
    caps = np.concatenate([np.stack([np.full(sections, cb), j, i], 1),
                           np.stack([np.full(sections, ct), sections + i, sections + j], 1)])
    return verts.astype(np.float32), np.concatenate([side, caps]).astype(np.int32)


def primitive_mesh(kind: int, taper: float = 1.0, resolution: int = 1) -> trimesh.Trimesh:
    """A unit primitive as a trimesh (``resolution`` 1 = render quality, 3 = export quality)."""
    if kind == SPHERE:
        v, f = unit_sphere(subdivisions=resolution)
    elif kind == CYLINDER:
        v, f = unit_cylinder(sections=12 * resolution, taper=taper)
    else:
        raise ValueError(f"unknown primitive kind {kind}")
    return trimesh.Trimesh(v.astype(np.float64), f, process=False)
