"""The `codesign` command line: validate, optimize, reproduce, compare-solvers, sweep, study, paper-points,
sensitivity, results, tune, gradcheck, bench.

A user error (a bad value, an unreadable scene or target file) ends a command with one line on
stderr and exit status 2, like argparse's own errors, and leaves no run folder behind: a folder
the failed command created is removed unless it already holds results.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from .arguments import add_arguments, from_namespace
from .commands import COMMANDS


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line on stderr (no usage block), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def named_command(argv) -> str | None:
    """The subcommand that argv names (its first word that is a command's name), if any."""
    names = {c.name for c in COMMANDS}
    return next((a for a in argv if a in names), None)


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The parser; given argv, only the command it names gets its options (none when it names
    none, as for `codesign --help`), so that a command imports its own modules alone: the
    toolkit and Warp cost seconds of start-up."""
    only = named_command(argv) if argv is not None else None
    parser = OneLineParser(prog="codesign", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    for command in COMMANDS:
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        if argv is None or only == command.name:
            add_arguments(p, command.args())
        p.set_defaults(command_spec=command)
    return parser


USER_ERRORS = (ValueError, FileNotFoundError, IsADirectoryError, PermissionError)


def _holds_results(path: Path) -> bool:
    """Anything but the configuration a run records before it starts."""
    return any(p.is_file() and p != path / "config.json" for p in path.rglob("*"))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ns = build_parser(argv).parse_args(argv)
    command = ns.command_spec
    out = getattr(ns, "out", None)
    existed = out is not None and Path(out).exists()
    try:
        args = from_namespace(command.args(), ns)
        return int(command.run(args) or 0)
    except USER_ERRORS as error:
        if out is not None and not existed and Path(out).is_dir() and not _holds_results(Path(out)):
            shutil.rmtree(out, ignore_errors=True)
        message = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(f"codesign {command.name}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
