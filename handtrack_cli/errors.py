"""User-facing errors: one line naming the file and the problem."""

from __future__ import annotations

from pathlib import Path


class HandtrackError(Exception):
    """An error caused by the user's input (file, flag or parameter).

    The CLI prints ``str(error)`` as one line and exits with ``exit_code``;
    a traceback is shown only with ``--verbose``.
    """

    exit_code = 2

    def __init__(self, message: str, path: str | Path | None = None):
        self.path = None if path is None else Path(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path is not None else message)


class SessionError(HandtrackError):
    """A session directory that cannot be read as a whole."""


class FormatError(HandtrackError):
    """A file that violates its format (HDF5, JSON, TOML)."""


class ConfigError(HandtrackError):
    """An unknown key, a wrong type or an impossible value in the configuration."""


class RenderError(HandtrackError):
    """An OpenGL backend that cannot be used (missing library, platform clash, bad parameters),
    or a render region or size that makes no sense."""


class Interrupted(HandtrackError):
    """Ctrl-C: what was written so far is kept (and a re-run or ``--resume`` continues it); one line
    naming the file, exit code 130 (128 + SIGINT)."""

    exit_code = 130


class DeviceError(HandtrackError):
    """A missing camera driver or device."""


def read_user_file(path: str | Path, what: str, error: type[HandtrackError] = HandtrackError) -> str:
    """The text of a file the user named; ``error`` naming the file when it is missing or unreadable."""
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError:
        raise error(f"no such {what}", path) from None
    except IsADirectoryError:
        raise error(f"is a directory, not a {what}", path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"unreadable {what} ({e})", path) from None


def check_format_header(tree, fmt: str, version: int, source, error: type[HandtrackError] = HandtrackError) -> dict:
    """``tree`` must be a JSON object whose ``format`` and ``version`` are the contract's; returns it."""
    if not isinstance(tree, dict):
        raise error("must hold a JSON object", source)
    if tree.get("format") != fmt:
        raise error(f"unknown format {tree.get('format')!r} (want {fmt!r})", source)
    if isinstance(tree.get("version"), bool) or tree.get("version") != version:  # (True == 1 in Python)
        raise error(f"unsupported version {tree.get('version')!r} (this reader knows {version})", source)
    return tree
