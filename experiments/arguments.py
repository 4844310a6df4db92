"""Command-line arguments declared once: an experiment's dataclass becomes its parser.

Each field is an option ``--field-name`` with the field's default; ``option(...)`` adds the help,
the parser of a value, choices (a callable is asked when the parser is built, so a solver or
layout registered later appears in ``--help``) or another flag name. A ``bool`` field is a
switch: ``--name`` when its default is False, ``--no-name`` (or the given flag) when True.
``embed(Config, names...)`` embeds a settings dataclass of the library (SimConfig, LossConfig):
the named fields become options with the config's defaults and help, and the parsed values
come back as one Config instance.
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


def embed(config_class, *names: str, **defaults):
    """A field holding a config_class instance whose fields `names` are options (defaults: the
    config's, or the ones given here for this command)."""
    meta = {"embed": config_class, "names": names, "defaults": defaults, "cli": True}
    return dataclasses.field(default_factory=lambda: config_class(**defaults), metadata=meta)


def _embedded_fields(f: dataclasses.Field) -> list[tuple[dataclasses.Field, object]]:
    """The options an embedded field contributes: (the config's field, its default here)."""
    meta = f.metadata
    inner = {g.name: g for g in dataclasses.fields(meta["embed"])}
    return [(inner[n], meta["defaults"].get(n, inner[n].default)) for n in meta["names"]]


def flat_fields(args) -> dict:
    """The arguments as one flat dict of option values, embedded configs spread into their options
    (what a run records, the same keys as the command line's)."""
    out = {}
    for f in dataclasses.fields(args):
        value = getattr(args, f.name)
        if "embed" in f.metadata:
            out.update({g.name: getattr(value, g.name) for g, _ in _embedded_fields(f)})
        else:
            out[f.name] = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
    return out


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


def _add_option(parser: argparse.ArgumentParser, name: str, default, meta, annotation) -> None:
    help_text = meta.get("help", "")
    choices = meta.get("choices")
    choices = choices() if callable(choices) else choices
    if isinstance(default, bool) and meta.get("parse") is None:
        flag = meta.get("flag") or (f"--no-{name.replace('_', '-')}" if default else f"--{name.replace('_', '-')}")
        parser.add_argument(flag, dest=name, action="store_false" if default else "store_true", help=help_text)
        return
    kwargs = {"dest": name, "default": default, "help": help_text}
    if meta.get("nargs"):
        kwargs["nargs"] = meta["nargs"]
    kwargs["type"] = meta.get("parse") or _scalar_parser(str(annotation))
    if choices is not None:
        kwargs["choices"] = list(choices)
    if help_text and default not in (None, "", ()):
        kwargs["help"] = f"{help_text} (default: {default})" if "%(default)" not in help_text else help_text
    parser.add_argument(meta.get("flag") or f"--{name.replace('_', '-')}", **kwargs)


def add_arguments(parser: argparse.ArgumentParser, cls) -> None:
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if meta.get("cli") is False:
            continue
        if "embed" in meta:
            for inner, default in _embedded_fields(f):
                _add_option(parser, inner.name, default, inner.metadata, inner.type)
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        _add_option(parser, f.name, default, meta, f.type)


def from_namespace(cls, namespace: argparse.Namespace):
    """The dataclass instance the parsed arguments describe (fields not on the CLI keep their defaults)."""
    values = {}
    for f in dataclasses.fields(cls):
        if "embed" in f.metadata:
            inner = {g.name: getattr(namespace, g.name) for g, _ in _embedded_fields(f) if hasattr(namespace, g.name)}
            values[f.name] = f.metadata["embed"](**{**f.metadata["defaults"], **inner})
        elif hasattr(namespace, f.name):
            value = getattr(namespace, f.name)
            values[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**values)


def from_flat(cls, flat: dict):
    """The dataclass instance a recorded flat dict of option values describes (flat_fields' inverse;
    keys the class does not have are refused, fields the dict lacks keep their defaults)."""
    known = {f.name for f in dataclasses.fields(cls)}
    known |= {g.name for f in dataclasses.fields(cls) if "embed" in f.metadata for g, _ in _embedded_fields(f)}
    unknown = sorted(set(flat) - known)
    if unknown:
        raise ValueError(f"{cls.__name__} has no options {unknown}")
    return from_namespace(cls, argparse.Namespace(**flat))
