"""Many sessions at once: ``handtrack batch`` on local processes or a Dask cluster (issue 17).

One concept per module: :mod:`.manifest` (``batch.json``, atomic writes),
:mod:`.planning` (sessions from paths, globs and ``@list.txt``; output names;
chunks), :mod:`.execution` (one task on a worker: track into a ``.part``
file, renamed when whole), :mod:`.joining` (chunk rows joined, overlap
dropped), :mod:`.cluster` (the Dask glue: a local cluster on 127.0.0.1 or a
scheduler, TLS) and :mod:`.runner` (the batch loop that keeps the manifest
current).
"""

from .cluster import DaskExecutor, DaskProcesses, SchedulerError, SerialExecutor, TlsFiles, dask_client
from .execution import EGL_DEVICE_VARIABLE, TaskResult, config_differences, run_task
from .joining import join_chunks
from .manifest import DONE, FAILED, PENDING, RUNNING, ChunkEntry, Manifest, SessionEntry, load_manifest
from .planning import Task, assign_names, expand_sources, plan_chunks
from .runner import BatchFailed, BatchOutcome, plan_batch, run_batch

__all__ = [
    "BatchFailed", "BatchOutcome", "ChunkEntry", "DONE", "DaskExecutor", "DaskProcesses", "EGL_DEVICE_VARIABLE", "FAILED",
    "Manifest", "PENDING", "RUNNING", "SchedulerError", "SerialExecutor", "SessionEntry", "Task",
    "TaskResult", "TlsFiles", "assign_names", "config_differences", "dask_client",
    "expand_sources", "join_chunks", "load_manifest", "plan_batch", "plan_chunks", "run_batch",
    "run_task",
]
