"""One declaration per setting: a config dataclass field carries its default, description and allowed values.

Every way a setting reaches the code is made from that field, so a default is written once: the command line's
options (`add_options`), a node's ROS parameters (mav_explore_ros.runtime.declare_settings), and the checks of `config/*.yaml` and of
the presets (`check_setting`, with the message that names the setting).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any, Iterable


def setting(default: Any, description: str, low: float | None = None, high: float | None = None,
            choices: tuple | None = None):
    """A dataclass field with its description and allowed range (numbers) or choices (strings)."""
    return dataclasses.field(default=default, metadata={"description": description, "low": low, "high": high,
                                                        "choices": choices})


def settings_of(config_class) -> dict[str, dataclasses.Field]:
    """The fields of `config_class` declared with setting(), by name."""
    return {f.name: f for f in dataclasses.fields(config_class) if "description" in f.metadata}


def check_setting(spec: dataclasses.Field, value: Any, what: str = "setting") -> None:
    """ValueError naming the setting and what it allows when `value` is not allowed."""
    name, kind, meta = spec.name, type(spec.default), spec.metadata
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{what} '{name}' must be true or false, got {value!r}")
        return
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"{what} '{name}' must be a string, got {value!r}")
        if meta["choices"] is not None and value not in meta["choices"]:
            raise ValueError(f"{what} '{name}' must be one of {', '.join(meta['choices'])}, got {value!r}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            (kind is int and not float(value).is_integer()):
        raise ValueError(f"{what} '{name}' must be {kind.__name__}, got {value!r}")
    low, high = meta["low"], meta["high"]
    if not math.isfinite(value) or (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"{what} '{name}' = {value!r} is outside its range [{low}, {high}]")


def check_settings(config, what: str = "setting") -> None:
    """check_setting for every field of the dataclass instance `config` (for its __post_init__)."""
    for name, spec in settings_of(type(config)).items():
        check_setting(spec, getattr(config, name), what)


def option_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_options(parser: argparse.ArgumentParser, config_class, skip: Iterable[str] = (),
                defaults_from_fields: bool = True) -> None:
    """One option per setting of `config_class` (`--field-name`), typed, with the field's description.

    With `defaults_from_fields` false an option left out is absent from the parsed namespace (argparse.SUPPRESS),
    so a preset chosen on the same command line keeps its value; `given_settings` collects the options given.
    """
    for name, spec in settings_of(config_class).items():
        if name in skip:
            continue
        meta, kind = spec.metadata, type(spec.default)
        default = spec.default if defaults_from_fields else argparse.SUPPRESS
        shown = f" (default: {spec.default})" if defaults_from_fields else f" (field default: {spec.default})"
        if kind is bool:
            parser.add_argument(option_name(name), dest=name, action=argparse.BooleanOptionalAction, default=default,
                                help=meta["description"] + shown)
            continue
        allowed = ""
        if meta["low"] is not None or meta["high"] is not None:
            allowed = f"; within [{meta['low']}, {meta['high']}]"
        parser.add_argument(option_name(name), dest=name, type=kind, default=default, choices=meta["choices"],
                            help=meta["description"] + allowed + shown)


def given_settings(args: argparse.Namespace, config_class) -> dict[str, Any]:
    """The settings of `config_class` given on the command line (options added with defaults_from_fields=False)."""
    return {name: getattr(args, name) for name in settings_of(config_class) if hasattr(args, name)}

