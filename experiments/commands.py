"""Registrars that add the experiment subcommands to the `codesign` parser."""

REGISTRARS = []
