"""Helpers shared by the subcommands: progress bars, configuration flags, output."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click
from tqdm import tqdm

from ..config import BUDGETS, Config, ConfigError, load_config
from ..errors import HandtrackError


def state() -> "object":
    ctx = click.get_current_context(silent=True)
    return ctx.find_root().obj if ctx and ctx.find_root().obj else None


def quiet() -> bool:
    s = state()
    return bool(s and s.quiet)


def progress(iterable=None, total=None, desc=None, unit="frame"):
    """A tqdm bar on stderr, hidden with ``--quiet``."""
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=quiet() or None, file=sys.stderr,
                dynamic_ncols=True, leave=False)


def echo(text: str = "") -> None:
    """Informational output on stdout unless ``--quiet``."""
    if not quiet():
        click.echo(text)


def emit_json(data) -> None:
    click.echo(json.dumps(data, indent=2, default=float))


config_option = click.option("--config", "config_path", type=click.Path(dir_okay=False, path_type=Path),
                             help="TOML configuration file (see `handtrack config`).")


def build_config(config_path: Path | None, overrides: dict | None = None) -> Config:
    """The effective configuration: defaults < ``--config`` file < flags."""
    return load_config(config_path).override(overrides or {})


def parse_size(value: str, smallest: tuple[int, int], largest: tuple[int, int]) -> tuple[int, int]:
    """``"WxH"`` -> (w, h) within ``smallest``..``largest``; a click usage error otherwise."""
    try:
        w, h = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"want WIDTHxHEIGHT such as {largest[0] // 2}x{largest[1] // 2}, "
                                 f"got {value!r}") from None
    if not (smallest[0] <= w <= largest[0] and smallest[1] <= h <= largest[1]):
        raise click.BadParameter(f"{w}x{h} is outside {smallest[0]}x{smallest[1]}..{largest[0]}x{largest[1]}")
    return w, h


def hand_options(fn):
    """``--hand-scale``, ``--hand``, ``--left``, ``--landmarks``: the options about the user's hand that ``track``
    and ``batch`` share (read them with :func:`hand_overrides`)."""
    options = [
        click.option("--hand-scale", "hand_scale", metavar="auto|SCALE",
                     help="Scale of the hand model to the user's hand: a number (hand.hand_scale, held), or auto "
                          "(the default: estimated from the landmarks over the first frames, recorded in poses.h5)."),
        click.option("--hand", "hand", type=click.Choice(["auto", "right", "left"]),
                     help="Which hand: auto (the default: the landmark network's handedness), right or left."),
        click.option("--left", is_flag=True, default=None, help="Track a left hand (same as --hand left)."),
        click.option("--landmarks", "landmarks", type=click.Choice(["on", "off"]),
                     help="The learned landmark network in the loop (landmarks.enabled; default on). off = the "
                          "tracker without it; with segment.isolation = skin, adapt.enabled = false, "
                          "render.raycast = false, tracking.forearm_cut_m = 0.005, tracking.backward_frames = 0 "
                          "and tracking.lookahead = false set too (--config), the thesis's tracker of before, bit "
                          "for bit."),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


def hand_overrides(hand_scale: str | None, hand: str | None, left: bool | None, landmarks: str | None) -> dict:
    """The configuration overrides of :func:`hand_options`' values (None: not given)."""
    if left and hand not in (None, "left"):
        raise ConfigError(f"--left contradicts --hand {hand}")
    scale_value = estimate = None
    if hand_scale is not None:
        if hand_scale.strip().lower() == "auto":
            estimate = True
        else:
            try:
                scale_value, estimate = float(hand_scale), False
            except ValueError:
                raise ConfigError(f"--hand-scale must be 'auto' or a number, got {hand_scale!r}") from None
    return {"hand.hand_scale": scale_value, "hand.estimate_scale": estimate,
            "hand.handedness": "left" if left else hand,
            "landmarks.enabled": None if landmarks is None else landmarks == "on"}


def search_options(fn):
    """``--particles``, ``--generations``, ``--budget``: the PSO budget options that ``track`` and ``batch`` share."""
    options = [
        click.option("--particles", type=int, help="Particles per generation (pso.particles)."),
        click.option("--generations", type=int, help="Generations per frame (pso.generations)."),
        click.option("--budget", type=click.Choice(sorted(BUDGETS)),
                     help="Named budget: " + ", ".join(f"{k} = {p}x{g}" for k, (p, g) in BUDGETS.items()) + "."),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


#: What each kind of output file starts with: an existing file at an output path is replaced only when it is
#: one (a PNG plot may replace a PNG, never the poses.h5 or session.json a slip of the finger named).
_OUTPUT_KINDS = {
    "png": ("a PNG", lambda head: head.startswith(b"\x89PNG")),
    "mp4": ("an MP4", lambda head: head[4:8] == b"ftyp"),
    "html": ("an HTML", lambda head: head.lstrip().lower().startswith((b"<!doctype html", b"<html"))),
    "skin model": ("a skin model", lambda head: b'"handtrack-skin"' in head),
}


#: What of a session folder its readers read: an output there would change the session.
_SESSION_DATA = ("session.json", "rgb", "depth", "ground_truth.h5", "mask", "synth.json")


def guard_output(output: Path, kind: str | None, *inputs: Path | None) -> None:
    """Refuse, in one line, an output path that would destroy what the command reads or another file: ``output``
    one of ``inputs`` (files or folders), a session folder itself or its data (session.json, rgb/, depth/,
    ground_truth.h5, ...: a poses.h5 or a report beside them is fine), anything inside another input folder
    (training images), or (``kind``, a key of :data:`_OUTPUT_KINDS`) an existing file that is not of that kind
    and not empty. A folder output has ``kind`` None."""
    try:
        target = Path(output).resolve()
        sources = [Path(source).resolve() for source in inputs if source is not None]
    except (OSError, RuntimeError) as e:  # a symlink loop
        raise HandtrackError(f"cannot resolve the path ({e})", output) from None
    for source in sources:
        session = source.is_dir() and (source / "session.json").exists()
        # a session's data (a poses.h5 or a report beside it is fine); all of any other input folder
        protected = [source / name for name in _SESSION_DATA] if session else []
        if target == source or (source.is_dir() and not session and target.is_relative_to(source)) or any(
                target == p or (p.is_dir() and target.is_relative_to(p)) for p in protected):
            raise HandtrackError(f"would overwrite an input of this command ({source}); choose another output",
                                 output)
    if kind is not None and target.is_file() and target.stat().st_size:  # (an empty file, e.g. mktemp's, may go)
        with open(target, "rb") as f:
            head = f.read(512)
        described, looks_like = _OUTPUT_KINDS[kind]
        if not looks_like(head):
            raise HandtrackError(f"exists and is not {described} file: not replaced (remove it first, or choose "
                                 "another output)", output)
