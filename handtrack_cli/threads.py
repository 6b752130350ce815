"""The threads of the BLAS libraries loaded in a tracking process.

numpy's and scipy's OpenBLAS start one thread per core, and after each call
keep those threads spinning for a while, waiting for the next one. The
tracker's matrices are small (the inverse kinematics' 23 x 23 normal
equations, a blob's covariance, 4 x 4 transforms), so those threads never
pay for themselves, and while they spin they take the cores that llvmpipe's
rasteriser and the landmark network's threads are waiting for.

Importing handtrack before numpy sets ``OPENBLAS_NUM_THREADS`` and its
kin to 1 (``handtrack_cli/__init__.py``), but a program that imported numpy
first (a notebook, a script that starts with ``import numpy``) has its
BLAS threads already running. The tracker therefore also holds them at
``tracking.blas_threads`` while it is open, whatever the import order. In
such a program, on the bench clip (2 cores, five alternated pairs), that
made the frames after the start-up 1.13x faster (7.27 against 6.43
frames/s, medians), the isolation 18 against 28 ms and the landmark stage
26 against 30 ms a frame, with the same rows bit for bit.

threadpoolctl does the work: it finds every BLAS the process has loaded
(OpenBLAS under any of its builds' symbol names, MKL, BLIS) and sets its
threads at run time. A home-made version would have to know each build's
symbols.
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits


class BlasThreads:
    """Every loaded BLAS library held at ``threads`` threads until :meth:`restore`.

    ``threads`` 0 leaves them as they are. A library loaded after this is not
    limited, but numpy's and scipy's are loaded when the tracker is imported.
    """

    def __init__(self, threads: int):
        self.threads = int(threads)
        self._limits = threadpool_limits(limits=self.threads, user_api="blas") if self.threads > 0 else None

    def restore(self) -> None:
        """Give the libraries back the thread counts they had before (idempotent)."""
        if self._limits is not None:
            self._limits.restore_original_limits()
            self._limits = None
