"""CLI conventions: help, version, every command documented, one-line errors."""

from __future__ import annotations

import os
import subprocess
import sys

from handtrack_cli import BLAS_THREAD_VARIABLES, __version__
from handtrack_cli.cli import cli, main


def test_help_and_version(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "Usage: handtrack" in out and "--verbose" in out and "--quiet" in out
    assert main(["--version"]) == 0
    assert __version__ in capsys.readouterr().out


def test_every_subcommand_has_help(capsys):
    for name, command in cli.commands.items():
        assert command.help, f"{name} has no help text"
        assert main([name, "--help"]) == 0, name
    capsys.readouterr()


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "handtrack_cli.cli", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and __version__ in r.stdout


def test_importing_handtrack_first_puts_numpys_blas_on_one_thread_unless_the_environment_says():
    """A process that imports handtrack before numpy has its BLAS thread variables at 1; one set by the user stays."""
    code = "import handtrack_cli, os; print(*(os.environ[k] for k in handtrack_cli.BLAS_THREAD_VARIABLES))"
    bare = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}

    def variables(**extra):
        return subprocess.run([sys.executable, "-c", code], env={**bare, **extra}, capture_output=True, text=True,
                              check=True).stdout.split()

    assert variables() == ["1", "1", "1"]
    assert variables(OPENBLAS_NUM_THREADS="3") == ["3", "1", "1"]


def test_unknown_command_is_a_usage_error(capsys):
    assert main(["no-such-command"]) == 2
    assert "No such command" in capsys.readouterr().err


def test_bench_json_is_the_result_alone_and_markdown_still_written(capsys, tmp_path):
    """`bench ... --json` prints one JSON document and nothing else, and --markdown still writes its section."""
    import json

    md = tmp_path / "bench.md"
    assert main(["bench", "kinematics", "-P", "4", "--json", "--markdown", str(md)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["P"] == 4
    assert "<!-- bench:kinematics -->" in md.read_text() and "| 4 |" in md.read_text()
