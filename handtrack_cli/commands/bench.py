"""``handtrack bench``: benchmarks of the pipeline's stages, one subcommand each.

The measuring code lives with each stage (``render.benchmark_render``, ...);
a subcommand only calls it and prints the result. Add a stage with
``@bench_group.command("name")``.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import click

from .. import bench as benchmarks
from ..bench import robust as robust_suite
from ..bench.stages import benchmark_render
from ..config import BUDGETS
from ..render.platforms import BACKENDS
from ._common import build_config, config_option, echo, emit_json, parse_size, progress

markdown_option = click.option("--markdown", "markdown", type=click.Path(dir_okay=False, path_type=Path),
                               help="Also write the result into this Markdown file's section for the benchmark.")
json_option = click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")


def _workdir(path: Path | None) -> Path:
    return Path(path) if path else Path(tempfile.gettempdir()) / "handtrack-bench"


workdir_option = click.option("--workdir", type=click.Path(file_okay=False, path_type=Path),
                              help="Where the synthetic sequences are made and kept (default: $TMPDIR/handtrack-bench).")


@click.group("bench")
def bench_group():
    """Measure the speed of the pipeline's stages on this machine."""


def _tile(value: str | None):
    return None if value is None else parse_size(value, (8, 8), (512, 512))


@bench_group.command("render")
@click.option("--gl", "gl", type=click.Choice(BACKENDS + ("both",)), default="both", show_default=True,
              help="OpenGL backend(s) to measure; each runs in a fresh process.")
@click.option("--tile", "tile", default=None, metavar="WxH", help="Tile size (default: render.tile_width x height).")
@click.option("--passes", type=click.IntRange(1, 10000), default=20, show_default=True,
              help="Timed passes per measurement (the median is reported).")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@config_option
@markdown_option
def bench_render(gl, tile, passes, as_json, config_path, markdown=None):
    """Depth rendering: ms per hypothesis, 16 and 64 hypotheses per pass, against the naive way.

    The naive way (the thesis's) renders and reads back one full 640x480
    frame per hypothesis through pyrender's scene renderer.
    """
    cfg = build_config(config_path)
    tile = _tile(tile) or (cfg.render.tile_width, cfg.render.tile_height)
    backends = BACKENDS if gl == "both" else (gl,)
    result = benchmark_render(backends=backends, tile=tile, passes=passes, padding=cfg.render.roi_padding)
    m = result["machine"]
    lines = [f"machine   {m['cpu']}, {m['cores']} cores; tiles {tile[0]}x{tile[1]}, image 640x480, "
             f"median of {passes} passes"]
    for name, b in result["backends"].items():
        tiled = ", ".join(f"{p} hyps {ms:.3f} ms" for p, ms in b["tiled_ms_per_hypothesis"].items())
        mesh = ", ".join(f"{p} hyps {ms:.3f} ms" for p, ms in b["mesh_tiled_ms_per_hypothesis"].items())
        lines += [f"{name:9s} {b['renderer']} ({b['gl_version']})",
                  f"          tiled, per hypothesis: {tiled} (as meshes: {mesh})",
                  f"          naive (one pyrender 640x480 render + read-back per hypothesis): "
                  f"{b['naive_ms_per_hypothesis']:.3f} ms; one instanced full frame: "
                  f"{b['full_frame_instanced_ms']:.3f} ms",
                  f"          ratio naive / tiled: {b['speedup_vs_naive']:.1f}x "
                  f"(full frame / tiled: {b['speedup_vs_full_frame_instanced']:.1f}x)"]
    counts = list(next(iter(result["backends"].values()))["tiled_ms_per_hypothesis"])
    rows = [f"| backend | {' | '.join(f'{c} hyps / pass' for c in counts)} | "
            f"{' | '.join(f'{c} hyps / pass, meshes' for c in counts)} | naive | full frame, instanced | "
            f"naive / tiled ({counts[-1]}) |", "|---|" + "---|" * (2 * len(counts) + 3)]
    for name, b in result["backends"].items():
        tiled = " | ".join(f"{ms:.3f} ms" for ms in [*b["tiled_ms_per_hypothesis"].values(),
                                                      *b["mesh_tiled_ms_per_hypothesis"].values()])
        rows.append(f"| {name} ({b['renderer']}) | {tiled} | {b['naive_ms_per_hypothesis']:.2f} ms | "
                    f"{b['full_frame_instanced_ms']:.2f} ms | {b['speedup_vs_naive']:.1f}x |")
    _publish(result, "\n".join(lines), as_json, markdown, "render", "Depth rendering, measured (`handtrack bench render`)",
             _machine_line() + f"Tiles {tile[0]}x{tile[1]}, median of {passes} passes, ms "
             "per hypothesis (the method is described in the section above).\n\n" + "\n".join(rows))



@bench_group.command("kinematics")
@click.option("-P", "particles", type=click.IntRange(1, 100000), multiple=True, default=(16, 64, 256),
              show_default=True, help="Poses per batched call (repeatable).")
@json_option
@markdown_option
def bench_kinematics(particles, as_json, markdown):
    """Batched forward kinematics: ms per call of HandModel.forward for P poses (target P=64: < 2 ms)."""
    from ..bench.stages import benchmark_kinematics

    rows = [benchmark_kinematics(P=p) for p in particles]
    text = "\n".join(f"P={r['P']:5d}  {r['ms_per_call']:.3f} ms per call (p90 {r['ms_p90']:.3f}), "
                     f"{r['us_per_pose']:.2f} us per pose" for r in rows)
    body = "| poses per call | ms per call (median) | p90 | us per pose |\n|---|---|---|---|\n" + "\n".join(
        f"| {r['P']} | {r['ms_per_call']:.3f} | {r['ms_p90']:.3f} | {r['us_per_pose']:.2f} |" for r in rows)
    _publish(rows, text, as_json, markdown, "kinematics", "Forward kinematics (`handtrack bench kinematics`)",
             _machine_line() + body)


@bench_group.command("segment")
@click.option("--frames", type=click.IntRange(2, 10000), default=40, show_default=True)
@click.option("--repeats", type=click.IntRange(1, 1000), default=3, show_default=True,
              help="Passes over the frames, each with a fresh segmenter.")
@workdir_option
@json_option
@markdown_option
def bench_segment(frames, repeats, workdir, as_json, markdown):
    """Hand detection and isolation: ms per 640x480 frame of the tracking benchmark's sequence, as when tracking
    (target <= 10 ms)."""
    from ..bench.stages import benchmark_segment

    r = benchmark_segment(_workdir(workdir), frames=frames, passes=repeats)
    names = [k for k in r if k.endswith("_ms") and k != "frame_ms"]
    stages = ", ".join(f"{k[:-3]} {r[k]:.2f} ms" for k in names)
    body = (f"| frame | {' | '.join(k[:-3] for k in names)} |\n|---|{'---|' * len(names)}\n"
            f"| {r['frame_ms']:.2f} ms | " + " | ".join(f"{r[k]:.2f} ms" for k in names) + " |")
    about = (f"Sequence `{r['sequence']}` (the tracking benchmark's: a rendered hand and forearm, Kinect noise), "
             f"{r['passes']} passes over its {r['frames']} frames, each frame "
             "given the previous frame's centre as when tracking; median over the frames (each pass's first, a "
             "start, not counted).\n\n")
    _publish(r, f"{r['width']}x{r['height']}: {r['frame_ms']:.2f} ms per frame ({stages})", as_json, markdown,
             "segment", "Hand detection and isolation (`handtrack bench segment`)", _machine_line() + about + body)


def _publish(result, text: str, as_json: bool, markdown: Path | None, section: str, title: str,
             body: str | None = None) -> None:
    """What every benchmark command prints and writes.

    ``--json``: ``result`` alone on stdout (machine-readable, nothing else
    printed); otherwise ``text``. ``--markdown FILE``: ``body`` (default
    ``text``) into FILE's section ``section`` under the heading ``title``, in
    either mode.
    """
    if as_json:
        emit_json(result)
    else:
        echo(text)
    if markdown:
        benchmarks.update_markdown(markdown, section, title, text if body is None else body)


def _machine_line() -> str:
    from ..bench.stages import machine_description

    m = machine_description()
    return f"Machine: {m['cpu']}, {m['cores']} cores, {m['system']}, Python {m['python']}.\n\n"


@bench_group.command("track")
@click.option("--frames", type=click.IntRange(2, 10000), default=40, show_default=True)
@click.option("--budget", "budgets", type=click.Choice(sorted(BUDGETS)), multiple=True,
              default=("default", "reference"), show_default=True, help="Budgets to measure (repeatable).")
@click.option("--workers", "workers", type=click.IntRange(1, 16), multiple=True, default=(1, 2), show_default=True,
              help="Render process counts to measure (repeatable).")
@click.option("--lookahead", "lookaheads", type=click.Choice(["on", "off"]), multiple=True, default=("on", "off"),
              show_default=True, help="tracking.lookahead settings to measure (repeatable).")
@workdir_option
@config_option
@json_option
@markdown_option
def bench_track(frames, budgets, workers, lookaheads, workdir, config_path, as_json, markdown):
    """Whole tracker: frames per second and per-stage ms per budget, worker count and look-ahead, in one run."""
    cfg = build_config(config_path)
    settings = tuple(a == "on" for a in lookaheads)
    r = benchmarks.benchmark_tracking(_workdir(workdir), budgets, workers, frames, cfg, lookaheads=settings,
                                      progress=lambda it: progress(it, total=len(budgets) * len(workers) * len(
                                          settings), desc="runs", unit="run"))
    _publish(r, benchmarks.tracking_markdown(r), as_json, markdown, "track", "Tracking speed (`handtrack bench track`)")


@bench_group.command("accuracy")
@click.option("--suite", type=click.Choice(["model", "robust"]), default="model", show_default=True,
              help="model: the tracker's own hand in the kind scene (regression); robust: random hands that are "
                   "not the tracker's model in random scenes, every registered method side by side.")
@click.option("--frames", type=click.IntRange(2, 10000), default=None,
              help="Frames per synthetic sequence (default: 40 for model, 60 for robust).")
@click.option("--budget", "budgets", type=click.Choice(sorted(BUDGETS)), multiple=True,
              default=None, help="Budgets (repeatable; default: 16x16, 32x20, 64x25 for model; 16x16, 64x25 "
                                 "for robust).")
@click.option("--method", "methods", multiple=True, metavar="NAME",
              help="robust: methods to score (repeatable; default: every registered one, e.g. tracker).")
@click.option("--sequence", "sequence_names", multiple=True, metavar="NAME",
              help="robust: only these sequences of the suite (repeatable).")
@click.option("--size", "size", default="640x480", show_default=True, metavar="WxH",
              help="robust: image size of the synthetic sequences.")
@click.option("--worst", "worst", nargs=2, type=(click.IntRange(1, 1000), click.Path(file_okay=False, path_type=Path)),
              default=None, metavar="N DIR",
              help="robust: per sequence and method, overlay PNGs of the N frames with the largest error into DIR.")
@click.option("--plot", type=click.Path(dir_okay=False, path_type=Path), help="Error-versus-budget plot (PNG).")
@click.option("--save", type=click.Path(dir_okay=False, path_type=Path), help="Also save the raw results (JSON).")
@workdir_option
@config_option
@json_option
@markdown_option
def bench_accuracy(suite, frames, budgets, methods, sequence_names, size, worst, plot, save, workdir, config_path,
                   as_json, markdown):
    """The accuracy suite: synthetic sequences tracked at several budgets.

    --suite model: the tracker's own hand model in the kind scene (motions,
    seeds and hand scales of make bench-accuracy). --suite robust: twelve
    60-frame sequences of random hands (not the tracker's model) in random
    scenes (skin tones, colour casts, face near the hand, bare forearms,
    distractors, other starting poses, left hands); one table of every method
    (the tracker at each budget; other registered methods once).
    """
    cfg = build_config(config_path)
    if suite == "robust":
        _robust_accuracy(cfg, frames or robust_suite.ROBUST_FRAMES, budgets or robust_suite.ROBUST_BUDGETS,
                         methods or None, sequence_names, parse_size(size, (64, 48), (1920, 1440)), worst, plot,
                         save, workdir, as_json, markdown)
        return
    budgets = budgets or benchmarks.SUITE_BUDGETS
    frames = frames or 40
    n = len(benchmarks.SUITE) * len(budgets)
    r = benchmarks.accuracy_suite(_workdir(workdir), budgets, frames=frames, base=cfg,
                                  workers=cfg.tracking.workers,
                                  progress=lambda it: progress(it, total=n, desc="sequences", unit="run"))
    if save:
        save.write_text(json.dumps(r, indent=1, default=float))
    if plot:
        benchmarks.plot_accuracy(r, plot)
    _publish(r, benchmarks.accuracy_markdown(r, _relative(plot, markdown)), as_json, markdown, "accuracy",
             "Accuracy on synthetic sequences (`make bench-accuracy`)")


def _relative(plot: Path | None, markdown: Path | None) -> str | None:
    if not (plot and markdown):
        return None
    try:
        return str(Path(plot).resolve().relative_to(Path(markdown).resolve().parent))
    except ValueError:
        return str(plot)


def _robust_accuracy(cfg, frames, budgets, methods, sequence_names, size, worst, plot, save, workdir, as_json,
                     markdown):
    from ..errors import ConfigError

    rs = robust_suite
    rs.load_plugins()
    suite = rs.ROBUST_SUITE
    if sequence_names:
        known = {s.name: s for s in suite}
        unknown = [n for n in sequence_names if n not in known]
        if unknown:
            raise ConfigError(f"unknown sequence(s) {', '.join(unknown)} (the suite has {', '.join(known)})")
        suite = tuple(known[n] for n in sequence_names)
    if methods:
        unknown = [m for m in methods if m not in rs.METHODS]
        if unknown:
            echo(f"not installed, shown as n/a: {', '.join(unknown)} (registered: {', '.join(rs.METHODS)})")
    root = _workdir(workdir)
    n = len(suite) * len(rs.columns_for(methods or tuple(rs.METHODS), budgets))
    r = rs.robust_suite(root, budgets, methods, suite, frames, cfg, size,
                        progress=lambda it: progress(it, total=n, desc="robust suite", unit="run"))
    if save:
        save.write_text(json.dumps(r, indent=1, default=float))
    if plot:
        rs.plot_robust(r, plot)
    if worst:
        count, folder = worst
        paths = rs.write_worst(r, root, folder, count, cfg)
        echo(f"wrote {len(paths)} failure pictures under {folder}")
    _publish(r, rs.robust_markdown(r, _relative(plot, markdown)), as_json, markdown, "accuracy-robust",
             "Accuracy on the robust suite, today's defaults (`handtrack bench accuracy --suite robust`)")


@bench_group.command("batch")
@click.option("--sessions", type=click.IntRange(1, 1000), default=6, show_default=True,
              help="Synthetic sessions in the batch.")
@click.option("--frames", type=click.IntRange(2, 10000), default=20, show_default=True, help="Frames per session.")
@click.option("--size", "size", default="320x240", show_default=True, metavar="WxH", help="Image size.")
@click.option("--jobs", "jobs", type=click.IntRange(1, 64), multiple=True, default=(1, 2, 4), show_default=True,
              help="--jobs values to measure (repeatable; 1 = serial, more = a local Dask cluster).")
@click.option("--dask-workers", type=click.IntRange(0, 64), default=2, show_default=True,
              help="Also run on a separately started `dask scheduler` with this many `dask worker` processes "
                   "(0: not).")
@click.option("--budget", type=click.Choice(sorted(BUDGETS)), default="default", show_default=True)
@click.option("--repeats", type=click.IntRange(1, 20), default=1, show_default=True,
              help="Measure every way this many times in turn (forwards, then backwards) and keep the fastest.")

@workdir_option
@config_option
@json_option
@markdown_option
def bench_batch(sessions, frames, size, jobs, dask_workers, budget, repeats, workdir, config_path, as_json,
                markdown):
    """`handtrack batch` throughput: frames/s over a whole batch per way of running, efficiency against
    the serial rate, overhead per task; all measured in one run (one render process per task)."""
    particles, generations = BUDGETS[budget]
    cfg = build_config(config_path, {"pso.particles": particles, "pso.generations": generations,
                                     "tracking.workers": 1})
    w, h = parse_size(size, (64, 48), (1920, 1440))
    r = benchmarks.benchmark_batch(_workdir(workdir) / "batch", cfg, sessions, frames, (w, h), jobs, dask_workers,
                                   repeats, progress=lambda what: echo(f"measuring {what}"))
    _publish(r, _machine_line() + benchmarks.batch_markdown(r), as_json, markdown, "batch",
             "Batch throughput (`handtrack bench batch`)")


@bench_group.command("landmarks")
@click.argument("sessions", nargs=-1, required=True, type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--frames", type=click.IntRange(2, 100000), help="Frames per session (default: all).")
@config_option
@json_option
@markdown_option
def bench_landmarks(sessions, frames, config_path, as_json, markdown):
    """The tracker with and without learned landmarks and the landmark-only baseline on SESSIONS (with
    ground truth), side by side in one run, with frames/s and where the time goes."""
    from ..bench.landmarks import compare_landmarks, landmarks_markdown

    cfg = build_config(config_path)
    r = compare_landmarks(sessions, cfg, frames,
                          progress=lambda it: progress(it, total=3 * len(sessions), desc="runs", unit="run"))
    _publish(r, landmarks_markdown(r), as_json, markdown, "landmarks",
             "Learned landmarks in the loop (`handtrack bench landmarks`)")



@bench_group.command("observe")
@click.option("--frames", type=click.IntRange(2, 10000), default=40, show_default=True,
              help="Frames per synthetic sequence.")
@click.option("--budget", type=click.Choice(sorted(BUDGETS)), default="default", show_default=True,
              help="Budget of the tracking runs.")
@click.option("--suite", type=click.Choice(["model", "robust"]), default="model", show_default=True,
              help="model: the accuracy suite's sequences (true mask rendered from the pose); robust: the robust "
                   "suite's (their mask/).")
@click.option("--sequence", "sequence_names", multiple=True, help="With --suite robust: only these sequences.")
@click.option("--no-depth-track", "no_depth_track", is_flag=True,
              help="With --suite robust: no tracking runs on the depth-only copies.")
@click.option("--no-track", "no_track", is_flag=True, help="Only the mask IoU, no tracking runs.")
@click.option("--seeds", type=click.IntRange(1, 100), default=1, show_default=True,
              help="Repeat every tracking run with pso.seed 0 .. N-1 and report the mean error.")
@click.option("--save", type=click.Path(dir_okay=False, path_type=Path), help="Also save the raw results (JSON).")
@workdir_option
@config_option
@json_option
@markdown_option
def bench_observe(suite, sequence_names, no_depth_track, frames, budget, no_track, seeds, save, workdir, config_path,
                  as_json, markdown):
    """Hand-mask IoU against the true hand mask and tracking error, before and after issue 15.

    Per sequence of the accuracy suite: S_O of the thesis's skin blobs and of
    the depth-first isolation, with colour, with a colour cast and with depth
    only, against the hand model rendered alone in the true pose; and the
    mean keypoint error of tracking before and after (and depth only).
    """
    from ..bench.observation import observation_markdown, observation_suite, robust_observation_markdown, robust_observation_suite

    cfg = build_config(config_path)
    if suite == "robust":
        r = robust_observation_suite(_workdir(workdir), None if frames == 40 else frames, budget, cfg,
                                     track=not no_track, depth_track=not no_depth_track,
                                     sequences=sequence_names or None, save=save,
                                     progress=lambda it: progress(it, total=len(it), desc="sequences", unit="seq"))
        _publish(r, robust_observation_markdown(r), as_json, markdown, "observe-robust",
                 "Hand isolation on the robust suite (`handtrack bench observe --suite robust`)")
        return
    r = observation_suite(_workdir(workdir), frames=frames, budget=budget, base=cfg, workers=cfg.tracking.workers,
                          track=not no_track, seeds=seeds,
                          progress=lambda it: progress(it, total=len(benchmarks.SUITE), desc="sequences",
                                                       unit="seq"))
    if save:
        save.write_text(json.dumps(r, indent=1, default=float))
    _publish(r, observation_markdown(r), as_json, markdown, "observe",
             "Hand isolation on synthetic sequences (`handtrack bench observe`)")


@bench_group.command("all")
@click.option("--markdown", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Markdown file whose sections are rewritten (docs/benchmarks.md).")
@click.pass_context
def bench_all(ctx, markdown):
    """Every speed benchmark (render, kinematics, segment, track) into one Markdown file (`make bench`)."""
    ctx.invoke(bench_kinematics, particles=(16, 64, 256), as_json=False, markdown=markdown)
    ctx.invoke(bench_segment, frames=40, repeats=3, workdir=None, as_json=False, markdown=markdown)
    ctx.invoke(bench_track, frames=40, budgets=("default", "reference"), workers=(1, 2), lookaheads=("on", "off"),
               workdir=None, config_path=None, as_json=False, markdown=markdown)
    ctx.invoke(bench_render, gl="both", tile=None, passes=20, as_json=False, config_path=None, markdown=markdown)


COMMANDS = [bench_group]
