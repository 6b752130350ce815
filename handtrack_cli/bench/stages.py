"""bench.stages."""

from __future__ import annotations

import os
import time
from typing import Sequence

import numpy as np

from ..camera import KINECT_V1, Intrinsics, Roi
from ..model.hand import HandModel
from ..observe.segment import Segmenter
from ..observe.skin_model import SkinModel
from ..pose import N_POSE, POSE_LOWER, POSE_UPPER, project_to_pose_space
from ..render.depth import DepthRenderer
from ..render.platforms import BACKENDS, RenderError, select_backend
from ..render.shaded import ShadedRenderer


def benchmark_kinematics(P: int = 64, repeats: int = 300, model: HandModel | None = None) -> dict:
    """Time :meth:`HandModel.forward` on P random valid poses.

    Returns ``{"P", "repeats", "ms_per_call" (median), "ms_p90", "us_per_pose"}``.
    """
    model = model or HandModel.load()
    rng = np.random.default_rng(0)
    poses = np.empty((P, N_POSE))
    poses[:, :4] = rng.normal(size=(P, 4))
    poses[:, 4:7] = rng.uniform(-0.1, 0.1, (P, 3)) + (0.0, 0.0, 0.5)
    poses[:, 7:] = rng.uniform(POSE_LOWER[7:], POSE_UPPER[7:], (P, 16))
    poses = project_to_pose_space(poses, model)
    model.forward(poses)  # warm up
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        model.forward(poses)
        times[i] = time.perf_counter() - t0
    ms = np.median(times) * 1e3
    return {"P": P, "repeats": repeats, "ms_per_call": float(ms), "ms_p90": float(np.percentile(times, 90) * 1e3),
            "us_per_pose": float(ms * 1e3 / P)}


# ---------------------------------------------------------------------------
# Benchmark (``handtrack bench render``)
# ---------------------------------------------------------------------------

def gl_description() -> dict:
    """GL_RENDERER / GL_VERSION of the current context (e.g. llvmpipe, 'Mesa 22.3.6')."""
    from OpenGL import GL

    return {"renderer": GL.glGetString(GL.GL_RENDERER).decode(), "gl_version": GL.glGetString(GL.GL_VERSION).decode()}


def machine_description() -> dict:
    """CPU model and core count of this machine (``lscpu``'s model name)."""
    import platform

    model = platform.processor() or "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "system": f"{platform.system()} {platform.release()}",
            "python": platform.python_version()}


def benchmark_hypotheses(model, count: int, seed: int = 0, pose: str = "open-palm") -> tuple[np.ndarray, np.ndarray]:
    """A generation of ``count`` hypotheses around a named pose, as the swarm makes them (appendix B amplitudes).

    Returns transforms (count, 37, 4, 4) and the base pose's keypoints (21, 3), metres.
    """
    from ..config import InitConfig
    from ..pose import named_pose, project_to_pose_space
    from ..track.pso import disturbance_amplitudes, disturbed_copies

    init = InitConfig()
    base = named_pose(pose)
    poses = project_to_pose_space(disturbed_copies(base, count, disturbance_amplitudes(init),
                                                   init.amplitude_scale_max, np.random.default_rng(seed)))
    return model.forward(poses).primitive_transforms, model.forward(base[None]).keypoints[0]


def _timed(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeats`` runs (after one warm-up run)."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _benchmark_backend(backend: str, counts: tuple[int, ...], tile: tuple[int, int], passes: int,
                       naive_hypotheses: int, width: int, height: int, intrinsics: Intrinsics,
                       padding: float, seed: int) -> dict:
    """One backend's numbers, measured in this (fresh) process."""
    from ..model.hand import HandModel

    select_backend(backend)
    model = HandModel.load()
    transforms, keypoints = benchmark_hypotheses(model, max(max(counts), naive_hypotheses), seed)
    roi = Roi.around(intrinsics.project(keypoints), padding, (width, height), aspect=tile[0] / tile[1])
    result: dict = {"backend": backend, "roi_px": [round(roi.width, 1), round(roi.height, 1)]}
    with DepthRenderer(model, width, height, intrinsics, tile=tile, max_tiles=max(counts), backend=backend) as r:
        r.render_tiles(transforms[:1], roi)
        result.update(gl_description())
        result["tiled_ms_per_hypothesis"] = {
            str(p): 1e3 * _timed(lambda p=p: r.render_tiles(transforms[:p], roi), passes) / p for p in counts}
        naive = transforms[:naive_hypotheses]
        result["full_frame_instanced_ms"] = 1e3 * _timed(lambda: [r.render_full(t) for t in naive],
                                                         max(1, passes // 4)) / len(naive)
    # the same passes with the primitives drawn as meshes (render.raycast = false), in the same process
    with DepthRenderer(model, width, height, intrinsics, tile=tile, max_tiles=max(counts), backend=backend,
                       raycast=False) as r:
        r.render_tiles(transforms[:1], roi)
        result["mesh_tiled_ms_per_hypothesis"] = {
            str(p): 1e3 * _timed(lambda p=p: r.render_tiles(transforms[:p], roi), passes) / p for p in counts}
    with ShadedRenderer(width, height, intrinsics, backend=backend, z_near=0.1, z_far=8.0) as s:
        result["naive_ms_per_hypothesis"] = 1e3 * _timed(lambda: [s.render_depth(model, t) for t in naive],
                                                         max(1, passes // 4)) / len(naive)
        result["naive_programs"] = s.program_count()
    best = result["tiled_ms_per_hypothesis"][str(max(counts))]
    result["speedup_vs_naive"] = result["naive_ms_per_hypothesis"] / best
    result["speedup_vs_full_frame_instanced"] = result["full_frame_instanced_ms"] / best
    return result


def benchmark_render(backends: Sequence[str] = BACKENDS, counts: Sequence[int] = (16, 64),
                     tile: tuple[int, int] = (64, 64), passes: int = 20, naive_hypotheses: int = 16,
                     width: int = 640, height: int = 480, intrinsics: Intrinsics = KINECT_V1,
                     padding: float = 0.1, seed: int = 0) -> dict:
    """Time the depth renderers; each backend in its own fresh process (one GL platform per process).

    Per backend: ms per hypothesis of :meth:`DepthRenderer.render_tiles` for
    each of ``counts`` hypotheses in one pass, ray-cast and (``mesh_...``) as meshes (the real hand model, a
    generation around the open palm, the ROI of its keypoints); the naive
    way of the thesis -- one full ``width x height`` pyrender depth render and
    read-back per hypothesis (37 mesh nodes, program cache fixed) -- and one
    full-frame instanced render per hypothesis; the speed-ups against the
    largest tiled pass. Returns a JSON-ready dict with the machine described.
    """
    import concurrent.futures
    import multiprocessing

    if not counts or min(counts) < 1 or passes < 1 or naive_hypotheses < 1:
        raise RenderError("benchmark counts, passes and naive hypotheses must be >= 1")
    for b in backends:
        if b not in BACKENDS:
            raise RenderError(f"unknown OpenGL backend {b!r} (want one of {', '.join(BACKENDS)})")
    out = {"machine": machine_description(), "tile": list(tile), "image": [width, height],
           "passes": passes, "backends": {}}
    spawn = multiprocessing.get_context("spawn")
    for b in backends:
        with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=spawn) as pool:
            out["backends"][b] = pool.submit(_benchmark_backend, b, tuple(counts), tuple(tile), passes,
                                             naive_hypotheses, width, height, intrinsics, padding, seed).result()
    return out


def benchmark_segment(root, frames: int = 40, passes: int = 3, cfg=None) -> dict:
    """Milliseconds per frame of :meth:`Segmenter.observe` on the tracking benchmark's sequence.

    The sequence is ``wave``, seed 11, 640x480, Kinect noise: a rendered hand and forearm, the person's face
    and torso behind it beyond the working range; made under ``root`` once
    (:func:`~handtrack_cli.bench.suites.make_sequence`), so the isolation takes the tracker's path on a hand.
    Each of ``passes`` passes runs a fresh :class:`Segmenter` (``cfg``, default the defaults) over the
    ``frames`` frames in order, each frame given the previous frame's centre as when tracking. Median over all
    frames but each pass's first, overall and per stage.
    """
    from ..config import Config
    from ..io.session import Session
    from .suites import make_sequence

    cfg = cfg or Config()
    session = Session(make_sequence(root, "wave", 11, 1.0, frames))
    images = [session.read(i) for i in range(len(session))]
    totals, stages = [], {"preprocess": [], "skin": [], "isolate": []}
    for counted in [False] + [True] * passes:  # a warm-up pass first (LUT, OpenCV buffers)
        seg = Segmenter.from_config(cfg, SkinModel.from_config(cfg.skin))
        prev = None
        for k, frame in enumerate(images):
            t = time.perf_counter()
            obs = seg.observe(frame, session.intrinsics, prev)
            elapsed = time.perf_counter() - t
            prev = obs.centroid_m
            if counted and k > 0:  # a first frame, with no previous centre, is a start
                totals.append(elapsed)
                for name in stages:
                    stages[name].append(obs.timing.get(name, 0.0))
    result = {"sequence": session.path.name, "width": session.size[0], "height": session.size[1],
              "frames": len(images), "passes": passes, "frame_ms": 1000.0 * float(np.median(totals))}
    result.update({f"{name}_ms": 1000.0 * float(np.median(v)) for name, v in stages.items()})
    return result
