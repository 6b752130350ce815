"""The ``handtrack`` command line.

Each module of :mod:`handtrack_cli.commands` contributes its subcommands in a
module-level list ``COMMANDS``; this module finds them, adds the global
options and turns user errors into one line on stderr (traceback only with
``--verbose``).
"""

from __future__ import annotations

import importlib
import logging
import pkgutil
import signal
import sys
import threading
import traceback

import click

from . import __version__, commands
from .errors import HandtrackError
from .interrupts import wrapped_interrupt

log = logging.getLogger("handtrack")


class State:
    """Global options, reachable from every subcommand as ``ctx.obj``."""

    def __init__(self, verbose: bool = False, quiet: bool = False):
        self.verbose = verbose
        self.quiet = quiet


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, "--version", prog_name="handtrack")
@click.option("-v", "--verbose", is_flag=True, help="Debug logging; tracebacks on errors.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or informational output.")
@click.pass_context
def cli(ctx: click.Context, verbose: bool, quiet: bool) -> None:
    """Articulated 3D hand pose tracking from RGB-D recordings.

    Fits a 37-primitive hand model to every frame by particle swarm
    optimisation against OpenGL-rendered depth (Oikonomidis et al. 2011,
    Asad 2016).
    """
    ctx.obj = State(verbose=verbose, quiet=quiet)
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr, force=True)
    if not verbose:
        logging.getLogger("OpenGL").setLevel(logging.WARNING)  # "No OpenGL_accelerate module loaded"


def _register() -> None:
    for mod in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{mod.name}")
        for command in getattr(module, "COMMANDS", ()):
            cli.add_command(command)


_register()


def _terminated(signum, frame):
    """SIGTERM (a cluster's time limit, ``kill``) stops a command as Ctrl-C does: rows kept, manifest written."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit code."""
    args = sys.argv[1:] if argv is None else argv
    verbose = any(a in ("-v", "--verbose") for a in args)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminated) if in_main_thread else None
    try:
        return _main(args, verbose)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(args: list[str], verbose: bool) -> int:
    try:
        code = cli.main(args=args, prog_name="handtrack", standalone_mode=False)
        if type(code) is int:  # click returns the code of an Exit raised by a command
            return code
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.UsageError as e:  # one line, as every other error (click's own takes four)
        where = e.ctx.command_path if e.ctx is not None else _command_path(args)
        click.echo(f"{where}: error: {e.format_message()} (see {where} --help)", err=True)
        return e.exit_code
    except click.ClickException as e:
        click.echo(f"handtrack: error: {e.format_message()}", err=True)
        return e.exit_code
    except click.Abort:
        click.echo("handtrack: aborted", err=True)
        return 130
    except KeyboardInterrupt:
        click.echo("handtrack: interrupted", err=True)
        return 130
    except HandtrackError as e:
        if verbose:
            traceback.print_exc()
        click.echo(f"handtrack: error: {e}", err=True)
        return e.exit_code
    except OSError as e:
        if verbose:
            traceback.print_exc()
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        click.echo(f"handtrack: error: {where}{e.strerror or e}", err=True)
        return 2
    except Exception as e:
        if wrapped_interrupt(e):  # Ctrl-C landed while ctypes converted an OpenGL call's argument (interrupts.py)
            click.echo("handtrack: interrupted", err=True)
            return 130
        return _internal_error(e, verbose)
    return 0


def _command_path(args: list[str]) -> str:
    """'handtrack SUBCOMMAND ...' of ``args`` as far as they name commands (click raises some usage errors, an
    option without its value, before it has a context to say whose)."""
    path, group = ["handtrack"], cli
    for a in args:
        sub = group.commands.get(a) if isinstance(group, click.Group) else None
        if sub is None:
            if a.startswith("-"):
                continue
            break
        path.append(a)
        group = sub
    return " ".join(path)


def _internal_error(e: Exception, verbose: bool) -> int:
    """An internal error: still one line unless --verbose; exit code 1."""
    if verbose:
        traceback.print_exc()
    else:
        click.echo(f"handtrack: internal error: {e.__class__.__name__}: {e} (run with -v for the traceback)", err=True)
    return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
