"""The hand model: 22-DOF batched forward kinematics over the 37 primitives (thesis 3.3), its dimensions file.
"""

from __future__ import annotations

from .dimensions import DEFAULT_MODEL, HAND_FORMAT, read_dimensions
from .hand import (
    MIRROR_X,
    N_JOINTS,
    N_NODES,
    N_PRIMITIVES,
    NODE_NAMES,
    NODE_PARENTS,
    PRIMITIVE_NAMES,
    HandModel,
    Kinematics,
)
from .primitives import (
    CYLINDER,
    KIND_NAMES,
    SPHERE,
    primitive_mesh,
    unit_cylinder,
    unit_sphere,
)

__all__ = [
    "CYLINDER",
    "DEFAULT_MODEL",
    "HAND_FORMAT",
    "HandModel",
    "KIND_NAMES",
    "Kinematics",
    "MIRROR_X",
    "NODE_NAMES",
    "NODE_PARENTS",
    "N_JOINTS",
    "N_NODES",
    "N_PRIMITIVES",
    "PRIMITIVE_NAMES",
    "SPHERE",
    "primitive_mesh",
    "read_dimensions",
    "unit_cylinder",
    "unit_sphere",
]
