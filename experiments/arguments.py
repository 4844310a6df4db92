"""Command-line arguments declared once: an experiment's dataclass becomes its parser.

Each field is an option ``--field-name`` with the field's default; ``option(...)`` adds the help,
the parser of a value, choices (a callable is asked when the parser is built, so a solver or
layout registered later appears in ``--help``) or another flag name. A ``bool`` field is a
switch: ``--name`` when its default is False, ``--no-name`` (or the given flag) when True.
"""

from __future__ import annotations

import argparse
import dataclasses


def option(default, help: str = "", *, parse=None, choices=None, flag: str | None = None, nargs=None,
           cli: bool = True):
    """A dataclass field that is also a command-line option (cli=False: the field alone)."""
    meta = {"help": help, "parse": parse, "choices": choices, "flag": flag, "nargs": nargs, "cli": cli}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def comma_list(text: str) -> tuple[str, ...]:
    """'a,b,c' -> ('a', 'b', 'c')."""
    return tuple(x for x in (t.strip() for t in text.split(",")) if x)


def layout_list(text: str) -> tuple[str, ...]:
    """'abcde' (single-letter names) or 'a,myscene' (comma-separated names)."""
    return comma_list(text) if "," in text else tuple(text)


def number_pair(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} must be written X,Y (metres), e.g. --target=-0.15,0.10") from None
    return x, y


def _scalar_parser(annotation: str):
    """int/float/str from a field's annotation string ('int | None' -> int)."""
    for name, fn in (("int", int), ("float", float)):
        if annotation.split("|")[0].strip() == name:
            return fn
    return str


def add_arguments(parser: argparse.ArgumentParser, cls) -> None:
    hints = {f.name: f.type for f in dataclasses.fields(cls)}  # annotation strings
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if meta.get("cli") is False:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        help_text = meta.get("help", "")
        choices = meta.get("choices")
        choices = choices() if callable(choices) else choices
        if isinstance(default, bool) and meta.get("parse") is None:
            flag = meta.get("flag") or (f"--no-{f.name.replace('_', '-')}" if default else f"--{f.name.replace('_', '-')}")
            parser.add_argument(flag, dest=f.name, action="store_false" if default else "store_true", help=help_text)
            continue
        kwargs = {"dest": f.name, "default": default, "help": help_text}
        if meta.get("nargs"):
            kwargs["nargs"] = meta["nargs"]
        kwargs["type"] = meta.get("parse") or _scalar_parser(str(hints[f.name]))
        if choices is not None:
            kwargs["choices"] = list(choices)
        if help_text and default not in (None, "", ()):
            kwargs["help"] = f"{help_text} (default: {default})" if "%(default)" not in help_text else help_text
        parser.add_argument(meta.get("flag") or f"--{f.name.replace('_', '-')}", **kwargs)


def from_namespace(cls, namespace: argparse.Namespace):
    """The dataclass instance the parsed arguments describe (fields not on the CLI keep their defaults)."""
    values = {f.name: getattr(namespace, f.name) for f in dataclasses.fields(cls) if hasattr(namespace, f.name)}
    for f in dataclasses.fields(cls):
        if f.name in values and isinstance(values[f.name], list):
            values[f.name] = tuple(values[f.name])
    return cls(**values)
