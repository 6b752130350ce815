"""render.geometry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..model import primitives
from .platforms import RenderError

#: Depth value of pixels that no primitive covers.
BACKGROUND = 0.0


# ---------------------------------------------------------------------------
# Primitive sets (the renderer's view of a hand model)
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class PrimitiveSet:
    """The geometry protocol the renderers need from a hand model.

    ``primitive_kind`` (N,) uint8: :data:`primitives.SPHERE` or
    :data:`primitives.CYLINDER`; ``primitive_taper`` (N,) float32: top/base
    radius ratio of a cylinder (1 for spheres). :class:`HandModel` satisfies
    it with N = 37; tests and ``synth`` may build their own sets.
    """

    primitive_kind: np.ndarray
    primitive_taper: np.ndarray

    @classmethod
    def of(cls, kinds: Sequence[int], tapers: Sequence[float] | None = None) -> "PrimitiveSet":
        kinds = np.asarray(kinds, dtype=np.uint8)
        tapers = np.ones(len(kinds), np.float32) if tapers is None else np.asarray(tapers, np.float32)
        return cls(kinds, tapers)


def _model_geometry(model) -> tuple[np.ndarray, np.ndarray]:
    kind = np.asarray(model.primitive_kind, dtype=np.uint8).reshape(-1)
    taper = np.asarray(model.primitive_taper, dtype=np.float32).reshape(-1)
    if kind.shape != taper.shape or kind.size == 0:
        raise RenderError(f"model has {kind.size} primitive kinds but {taper.size} tapers")
    bad = ~np.isin(kind, (primitives.SPHERE, primitives.CYLINDER))
    if bad.any():
        raise RenderError(f"unknown primitive kind {int(kind[bad][0])} (want SPHERE 0 or CYLINDER 1)")
    return kind, taper


def _check_transforms(transforms: np.ndarray, n: int, batched: bool) -> np.ndarray:
    t = np.asarray(transforms, dtype=np.float64)
    want = (n, 4, 4)
    if batched:
        if t.ndim != 4 or t.shape[1:] != want:
            raise RenderError(f"transforms must have shape (P, {n}, 4, 4), got {t.shape}")
    elif t.shape != want:
        raise RenderError(f"transforms must have shape ({n}, 4, 4), got {t.shape}")
    return t
