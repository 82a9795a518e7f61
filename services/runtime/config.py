"""Frozen-dataclass configs with a docstring per field, CLI overrides and a resolved-config log line.

Declare a field with ``param(default, "what it is [unit]")``, with its validation beside it where it
has one (``choices=`` the valid values, ``minimum=`` the smallest valid number); ``add_config_args``
turns every field into ``--field-name`` (a bad value is then the parser's one-line error, which the
launcher meets before it starts anything) and ``config_from_args`` builds the frozen config back
(CleanRL's ``Args``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from typing import Any


def param(default: Any, doc: str, choices=None, minimum: float | None = None, **kwargs) -> Any:
    """A dataclass field with its documentation (shown by --help) and its validation: the valid values
    (``choices``) or the smallest valid number (``minimum``)."""
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple for sequence defaults: configs are frozen")
    metadata = {"doc": doc, "choices": tuple(choices) if choices is not None else None, "minimum": minimum}
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


def at_least(kind: type, minimum: float):
    """An argparse type: a number of ``kind`` not below ``minimum``."""
    def parse(text: str):
        value = kind(text)
        if not value >= minimum:  # also refuses NaN
            raise argparse.ArgumentTypeError(f"{text!r} is below the smallest valid value {minimum:g}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its error
    return parse


def _parse_bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def add_config_args(parser: argparse.ArgumentParser, cls: type) -> None:
    hints = typing.get_type_hints(cls)
    group = parser.add_argument_group(f"{cls.__name__} (config)")
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        # %(default)s: the help shows the parser's effective default, also after parser.set_defaults
        help_text = f.metadata.get("doc", "").replace("%", "%%") + " (default: %(default)s)"
        flag = "--" + f.name.replace("_", "-")
        origin = typing.get_origin(kind)
        if kind is bool:
            group.add_argument(flag, type=_parse_bool, default=f.default, metavar="BOOL", help=help_text)
        elif origin is tuple:
            item = typing.get_args(kind)[0]
            group.add_argument(flag, type=_parse_bool if item is bool else item, nargs="+", default=f.default,
                               help=help_text)
        else:
            minimum, choices = f.metadata.get("minimum"), f.metadata.get("choices")
            group.add_argument(flag, type=kind if minimum is None else at_least(kind, minimum), default=f.default,
                               choices=choices, help=help_text)


def config_from_args(cls: type, ns: argparse.Namespace):
    values = {}
    for f in dataclasses.fields(cls):
        value = getattr(ns, f.name)
        values[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**values)


def config_to_json(config) -> str:
    return json.dumps(dataclasses.asdict(config), sort_keys=True)


def replace(config, **overrides):
    """Like dataclasses.replace, with a clear error naming the valid fields for a wrong name."""
    names = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise KeyError(f"unknown {type(config).__name__} field(s) {unknown}; valid: {sorted(names)}")
    return dataclasses.replace(config, **overrides)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """--help with every default shown and the description (a module docstring) kept as written."""
