"""CLI conventions: help, version, every command documented, one-line errors."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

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


@pytest.mark.parametrize("args, words", [
    (["track"], ["handtrack track: error:", "Missing argument 'SESSION'", "(see handtrack track --help)"]),
    (["synth", "x", "--size", "abc"], ["handtrack synth: error:", "--size"]),
    (["track", "s", "--workers", "zero"], ["handtrack track: error:", "'zero' is not a valid integer"]),
])
def test_a_usage_error_is_one_line_naming_the_command(capsys, args, words):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Usage:" not in err, err
    assert all(w in err for w in words), err


def test_bench_json_is_the_result_alone_and_markdown_still_written(capsys, tmp_path):
    """`bench ... --json` prints one JSON document and nothing else, and --markdown still writes its section."""
    import json

    md = tmp_path / "bench.md"
    assert main(["bench", "kinematics", "-P", "4", "--json", "--markdown", str(md)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["P"] == 4
    assert "<!-- bench:kinematics -->" in md.read_text() and "| 4 |" in md.read_text()


# --- outputs that would destroy an input -----------------------------------------------------------------

@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A 3-frame synthetic session and its poses.h5."""
    root = tmp_path_factory.mktemp("guard")
    session, poses = root / "s", root / "p.h5"
    assert main(["-q", "synth", str(session), "--motion", "wave", "--frames", "3", "--size", "160x120"]) == 0
    assert main(["-q", "track", str(session), "-o", str(poses), "--workers", "1"]) == 0
    return session, poses


@pytest.mark.parametrize("case", ["report over its poses", "plot over its poses", "segment into its session",
                                  "segment into its depth", "overlay frames into its rgb",
                                  "track over session.json"])
def test_an_output_that_would_overwrite_an_input_is_one_line_exit_2(tracked, tmp_path, capsys, case):
    """Nothing is written: the input is the same byte for byte afterwards."""
    session, poses = tracked
    copy = tmp_path / "p.h5"
    copy.write_bytes(poses.read_bytes())
    args, victim = {
        "report over its poses": (["report", str(copy), "-o", str(copy)], copy),
        "plot over its poses": (["evaluate", str(copy), str(session), "--plot", str(copy)], copy),
        "segment into its session": (["segment", str(session), "-o", str(session)], session / "depth" / "000000.png"),
        "segment into its depth": (["segment", str(session), "-o", str(session / "depth")],
                                   session / "depth" / "000000.png"),
        "overlay frames into its rgb": (["render-overlay", str(session), str(poses), "-o", str(tmp_path / "o.mp4"),
                                         "--png", str(session / "rgb")], session / "rgb" / "000000.png"),
        "track over session.json": (["track", str(session), "-o", str(session / "session.json"), "--overwrite"],
                                    session / "session.json"),
    }[case]
    before = victim.read_bytes()
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("handtrack: error: ") and "\n" not in err and "would overwrite" in err, err
    assert victim.read_bytes() == before


def test_an_existing_output_of_another_kind_is_not_replaced_but_one_of_its_own_is(tracked, tmp_path, capsys):
    session, poses = tracked
    other = tmp_path / "other.h5"
    other.write_bytes(poses.read_bytes())
    capsys.readouterr()
    assert main(["report", str(poses), "-o", str(other)]) == 2
    assert "exists and is not an HTML file" in capsys.readouterr().err and other.read_bytes() == poses.read_bytes()
    page = tmp_path / "r.html"
    assert main(["-q", "report", str(poses), "-o", str(page)]) == 0
    assert main(["-q", "report", str(poses), "-o", str(page)]) == 0  # a report replaces a report
    beside = session / "poses-beside.h5"  # a file of its own in the session folder is fine
    assert main(["-q", "track", str(session), "-o", str(beside), "--workers", "1", "--end", "1"]) == 0


def test_evaluating_poses_against_another_sessions_ground_truth_warns(tracked, tmp_path, capsys):
    session, poses = tracked
    other = tmp_path / "other"
    assert main(["-q", "synth", str(other), "--motion", "wave", "--frames", "3", "--size", "160x120", "--seed", "5"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(poses), str(other)]) == 0
    assert f"was tracked from the session {session}, not {other}" in capsys.readouterr().err
    assert main(["evaluate", str(poses), str(session)]) == 0
    assert "was tracked from" not in capsys.readouterr().err


def test_the_reports_screenshot_may_not_overwrite_the_session_it_found(tracked, tmp_path, capsys):
    """--screenshot is guarded like -o, against the session the poses file names too."""
    session, poses = tracked
    frame = session / "rgb" / "000000.png"
    before = frame.read_bytes()
    capsys.readouterr()
    assert main(["report", str(poses), "-o", str(tmp_path / "r.html"), "--screenshot", str(frame)]) == 2
    assert "would overwrite an input" in capsys.readouterr().err and frame.read_bytes() == before


def test_an_empty_existing_output_may_be_written(tracked, tmp_path):
    """An empty file at the output path (mktemp's) is not another kind of file."""
    _, poses = tracked
    page = tmp_path / "empty.html"
    page.touch()
    assert main(["-q", "report", str(poses), "-o", str(page)]) == 0 and page.read_bytes().startswith(b"<!DOCTYPE")


def test_poses_tracked_from_a_relative_path_are_not_warned_about_from_elsewhere(tracked, tmp_path, capsys,
                                                                               monkeypatch):
    """The session attribute as track was given it ('.') is found relative to the poses file, as report does."""
    session, _ = tracked
    monkeypatch.chdir(session)
    assert main(["-q", "track", ".", "-o", "here.h5", "--workers", "1", "--end", "2"]) == 0
    monkeypatch.chdir(session.parent)
    capsys.readouterr()
    assert main(["evaluate", str(session / "here.h5"), str(session)]) == 0
    assert "was tracked from" not in capsys.readouterr().err
    (session / "here.h5").unlink()


def test_an_option_without_its_value_names_its_command(capsys):
    assert main(["track", "somewhere", "-o"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("handtrack track: error: Option '-o' requires an argument") and "\n" not in err
