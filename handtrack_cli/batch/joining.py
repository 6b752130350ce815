"""Joining the chunks of a session into one ``poses.h5``.

Chunk k of a session tracked frames ``[tracked_from, end)`` and keeps
``[first, end)``: the warm-up rows before ``first`` are dropped, so the joined
file has exactly one row per frame, in order. The rule for chunked rows: the
rows of chunk k are those of ``track --start TRACKED_FROM --end END`` on the
session alone; the first chunk's are therefore those of a whole ``track`` run,
and a later chunk's rows differ from a whole run's only where its
re-initialisation at ``tracked_from`` has not yet converged to the same
track (near a chunk's start). The joined file records the chunks in its
``batch_chunks`` attribute (JSON: first, end, tracked_from of each, and the hand model and estimate
each chunk learned; the file's own ``hand_model`` and ``hand_estimate`` are the first chunk's).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import FormatError
from ..io import PosesWriter, read_poses
from ..track import STAGES
from .manifest import ChunkEntry


def join_chunks(chunk_files: list[Path], chunks: list[ChunkEntry], output: str | Path) -> int:
    """Write ``output`` (via ``output.part``, renamed when whole) from the chunks' files; returns rows."""
    output = Path(output)
    part = output.with_name(output.name + ".part")
    parts = [read_poses(p) for p in chunk_files]
    attrs = {k: v for k, v in parts[0].attrs.items()
             if k in ("config", "skin_model", "hand_model", "hand_estimate", "session")}
    # each chunk learned its own hand (side, scale) from its own frames: every chunk's is kept
    learned = [{k: v for k in ("hand_model", "hand_estimate") if (v := poses.json_attr(k)) is not None}
               for poses in parts]
    attrs["batch_chunks"] = json.dumps([{"first": c.first, "end": c.end, "tracked_from": c.tracked_from, **hand}
                                        for c, hand in zip(chunks, learned)])
    part.unlink(missing_ok=True)
    rows = 0
    with PosesWriter(part, STAGES, attrs, landmarks=parts[0].landmarks_uv is not None,
                     skin=parts[0].skin_updates is not None) as writer:
        for path, poses, chunk in zip(chunk_files, parts, chunks):
            keep = [i for i, f in enumerate(poses.frame_index) if chunk.first <= f < chunk.end]
            if [int(poses.frame_index[i]) for i in keep] != list(range(chunk.first, chunk.end)):
                raise FormatError(f"chunk holds frames {poses.frame_index[keep[:1]]}.. , want "
                                  f"{chunk.first}..{chunk.end - 1}", path)
            for i in keep:
                writer.append(poses.row(i))
                rows += 1
    os.replace(part, output)
    return rows
