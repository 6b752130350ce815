"""Helpers shared by the subcommands: progress bars, configuration flags, output."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click
from tqdm import tqdm

from ..config import BUDGETS, Config, load_config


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
