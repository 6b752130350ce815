"""``handtrack check session|poses|truth|skin PATH...``: validate files against docs/formats.md."""

from __future__ import annotations

from pathlib import Path

import click

from ..io.check import CHECKS

_WHAT = {
    "session": "session directories (formats.md 1), with their ground_truth.h5",
    "poses": "tracking results poses.h5 (formats.md 2)",
    "truth": "ground truth files ground_truth.h5 (formats.md 3)",
    "skin": "skin model JSON files (formats.md 4)",
}


@click.group("check")
def check_group():
    """Validate files against the file-format contract (docs/formats.md).

    Exit 0 and print "ok" ("PATH: ok" per path when several are given)
    when every file follows the contract; otherwise exit 2 and print one line
    per problem, each naming the file it is about. Unlike the readers, a
    check lists every problem, not only the first.
    """


def _make(kind: str) -> click.Command:
    check = CHECKS[kind]

    @click.command(kind, short_help=f"Check {_WHAT[kind].split(' (')[0]}.",
                   help=f"Check {_WHAT[kind]}; every problem on a line of its own.")
    @click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
    @click.pass_context
    def command(ctx, paths):
        failed = False
        for path in paths:
            problems = check(path)
            for line in problems:
                click.echo(line)
            if not problems:
                click.echo(f"{path}: ok" if len(paths) > 1 else "ok")
            failed = failed or bool(problems)
        if failed:
            ctx.exit(2)

    return command


for _kind in CHECKS:
    check_group.add_command(_make(_kind))

COMMANDS = [check_group]
