"""The `codesign` command line: validate, optimize, reproduce, compare-solvers, bench."""

from __future__ import annotations

import argparse
import sys

from .arguments import add_arguments, from_namespace
from .commands import COMMANDS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="codesign", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        add_arguments(p, command.args())
        p.set_defaults(command_spec=command)
    return parser


def main(argv=None) -> int:
    ns = build_parser().parse_args(argv)
    command = ns.command_spec
    return int(command.run(from_namespace(command.args(), ns)) or 0)


if __name__ == "__main__":
    sys.exit(main())
