"""handtrack: articulated 3D hand pose tracking from RGB-D recordings.

Pipeline (plain data between stages): Frame -> Observation -> Swarm -> Pose.
Subpackages along it: ``io`` (sessions, poses.h5, ground truth, importers,
the format check), ``capture`` (cameras), ``observe`` (skin, hand isolation),
``landmarks`` (the learned landmark network), ``model`` (kinematics and
shape), ``render`` (OpenGL depth), ``track`` (objective, swarm, policies,
loop), ``synth`` (synthetic sessions), ``analysis`` (evaluation, overlay,
report), ``batch`` (many sessions, Dask), ``bench``; shared cores ``pose``,
``rotations``, ``camera``, ``config``. See docs/architecture.md.
"""

__version__ = "0.8.1"
