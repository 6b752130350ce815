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

import os as _os

__version__ = "0.10.7"

#: Threads of numpy's BLAS (OpenBLAS, MKL, OpenMP) in every process that imports handtrack before numpy: one,
#: unless the user's environment says otherwise. The tracker's own arrays are small (a blob's 20 000 points, a
#: swarm's 16 poses) and its cores are busy with llvmpipe's and LiteRT's threads: woken for each small product,
#: OpenBLAS's threads cost more than they give (one 21 500-point dot product in the wrist cut: 8.8 ms with them on
#: the 2-core machine while it tracked, 0.006 ms without; docs/benchmarks.md). Dask's workers set the same three.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")
for _name in BLAS_THREAD_VARIABLES:
    _os.environ.setdefault(_name, "1")
