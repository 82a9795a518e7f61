"""Config CLI: every field becomes a flag with its doc; bools and tuples of bools parse as words."""
import argparse
from dataclasses import dataclass

import pytest

from services.runtime.config import add_config_args, config_from_args, param, replace


@dataclass(frozen=True)
class Example:
    gain_rad_s: float = param(0.5, "a gain [rad/s]")
    enabled: bool = param(True, "a switch")
    faults: tuple[bool, ...] = param((False, False), "per-item switches")
    sizes: tuple[int, ...] = param((1, 2), "sizes")


def parse(*argv):
    parser = argparse.ArgumentParser()
    add_config_args(parser, Example)
    return config_from_args(Example, parser.parse_args(argv)), parser


def test_defaults_overrides_and_help():
    cfg, parser = parse()
    assert cfg == Example()
    cfg, _ = parse("--gain-rad-s", "0.25", "--enabled", "false", "--faults", "false", "true", "--sizes", "3")
    assert cfg == Example(0.25, False, (False, True), (3,))
    assert "a gain [rad/s] (default: 0.5)" in " ".join(parser.format_help().split())
    parser.set_defaults(gain_rad_s=0.7)  # a service's own default: the help says what will be used
    assert "a gain [rad/s] (default: 0.7)" in " ".join(parser.format_help().split())
    assert config_from_args(Example, parser.parse_args([])).gain_rad_s == 0.7
    with pytest.raises(SystemExit):
        parse("--enabled", "maybe")


def test_replace_names_valid_fields():
    with pytest.raises(KeyError, match="valid: \\['enabled', 'faults', 'gain_rad_s', 'sizes'\\]"):
        replace(Example(), gain=1.0)
    with pytest.raises(TypeError, match="use a tuple"):
        param([1], "mutable")
