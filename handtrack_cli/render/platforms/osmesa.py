"""OSMesa: Mesa's off-screen software rasteriser (llvmpipe), the default backend (``libosmesa6``).

Mesa 25.1 removed OSMesa (facts.md); EGL is the second backend for that reason.
"""

from __future__ import annotations


def new_platform(size: tuple[int, int], egl_device: int = 0):
    """An uninitialised pyrender OSMesa platform rendering into a ``size`` (w, h) client buffer.

    ``egl_device`` is ignored (OSMesa has no device choice).
    """
    from pyrender.platforms.osmesa import OSMesaPlatform

    return OSMesaPlatform(*size)
