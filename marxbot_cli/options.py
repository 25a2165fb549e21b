"""Command-line options made from the config dataclasses, so that no option is written twice.

Every field of a config becomes `--field-name` (a nested dataclass's fields join its parent's),
with the field's type, default and choices, and the help text of its metadata (required: a
field without one is a bug, and the CLI tests build every command's parser). Values are checked
by the dataclass itself (`marxbot_mj.fields.validate`), so the CLI and the Python API refuse the
same things with the same message. Metadata keys: those of `marxbot_mj.fields`, and
`positional` (bool).

Why our own adapter and not tyro or jsonargparse: 100 lines on argparse keep the flag names the
project already documents (`--runs`, `--station`, `--no-figures`), add nothing to install, and
cost no start-up time (`--help` answers in well under a second, which the libraries' imports
alone would take a large share of).
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from pathlib import Path
from typing import Any

from marxbot_mj.fields import choices, scalar_type


class HelpFormatter(argparse.HelpFormatter):
    """Shows every default, as '(default: X)' after the help (None: the help says what)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.required or action.default in (None, argparse.SUPPRESS) or "%(default)" in text:
            return text
        return text + " (default: %(default)s)"


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _tuple_of(kind: Any) -> tuple[Any, int] | None:
    """(element type, length) of a fixed tuple annotation (`tuple[float, float, float]`)."""
    if typing.get_origin(kind) is not tuple:
        return None
    args = typing.get_args(kind)
    return args[0], len(args)


def _parser_of(kind: Any, name: str):
    def parse(text: str) -> Any:
        try:
            return kind(text)
        except ValueError:
            noun = {int: "an integer", float: "a number"}.get(kind, kind.__name__)
            raise argparse.ArgumentTypeError(f"must be {noun}, got {text!r}") from None

    parse.__name__ = getattr(kind, "__name__", name)  # argparse names the type in messages
    return parse


# `--help` sections by a field's metadata 'group', listed after the common options.
GROUPS = {
    "recipe": "the recipe's settings (each defaults to the --recipe's value)",
    "pose": "Task 2's pose network (--goal-conditioned --goal-join pose) only",
    "perturbations": "perturbations of the sensor and the motors (all off by default; "
    "docs/ROBUSTNESS.md)",
}


def _section(parser: argparse.ArgumentParser, group: str | None):
    """The argument group a field of `group` is listed under (the parser itself: common)."""
    if group is None or group == "common":
        return parser
    titles = {g.title: g for g in parser._action_groups}
    for title in GROUPS.values():  # all at once, in GROUPS' order (empty ones are not shown)
        if title not in titles:
            titles[title] = parser.add_argument_group(title)
    return titles[GROUPS[group]]


def _variants(cls: type) -> tuple[type, ...]:
    """The classes whose fields make one config's options (a config with `option_variants`,
    as ModelConfig and PoseNetConfig: one set of options, the class chosen by their values)."""
    return cls.option_variants() if hasattr(cls, "option_variants") else (cls,)


def _fields(cls: type) -> list[tuple[dataclasses.Field, Any]]:
    """(field, annotation) of every variant of `cls`, each name once."""
    out: dict[str, tuple[dataclasses.Field, Any]] = {}
    for variant in _variants(cls):
        hints = typing.get_type_hints(variant)
        for f in dataclasses.fields(variant):
            out.setdefault(f.name, (f, hints[f.name]))
    return list(out.values())


def add_options(parser: argparse.ArgumentParser, cls: type, exclude: tuple[str, ...] = ()) -> None:
    """Add an option for every field of dataclass `cls` (recursively, and of its variants) but
    those in `exclude`, each in the `--help` section its metadata 'group' names."""
    for f, hint in _fields(cls):
        if f.name in exclude:
            continue
        kind, optional = scalar_type(hint)
        if dataclasses.is_dataclass(kind):
            add_options(parser, kind, exclude)
            continue
        if "help" not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name} has no help text (field metadata 'help')")
        default = _default(f)
        options: dict[str, Any] = {"help": f.metadata["help"].replace("%", "%%")}
        allowed = choices(f.metadata)
        if allowed is not None:
            options["choices"] = list(allowed)
        if kind is bool:
            options["action"] = argparse.BooleanOptionalAction
        elif (shape := _tuple_of(kind)) is not None:
            options["type"], options["nargs"] = _parser_of(shape[0], f.name), shape[1]
            options["metavar"] = f.name.upper()
        else:
            options["type"] = _parser_of(kind, f.name)
            options["metavar"] = f.name.upper()
            if allowed is not None:
                options["metavar"] = "{" + ",".join(map(str, allowed)) + "}"
        section = _section(parser, f.metadata.get("group"))
        if f.metadata.get("positional"):
            if default is not dataclasses.MISSING or optional:
                options["nargs"] = "?"
                options["default"] = None if default is dataclasses.MISSING else default
            section.add_argument(f.name, **options)
        elif default is dataclasses.MISSING:
            section.add_argument(_flag(f.name), dest=f.name, required=True, **options)
        else:
            section.add_argument(_flag(f.name), dest=f.name, default=default, **options)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def build(cls: type, args: argparse.Namespace, **fixed: Any) -> Any:
    """An instance of dataclass `cls` from parsed `args` (nested dataclasses too); `fixed`
    fields are given, not parsed. Invalid values raise the dataclass's own ValueError."""
    values = {}
    for f, hint in _fields(cls):
        if f.name in fixed:
            values[f.name] = fixed[f.name]
            continue
        kind, _ = scalar_type(hint)
        if dataclasses.is_dataclass(kind):
            values[f.name] = build(kind, args)
        elif hasattr(args, f.name):
            value = getattr(args, f.name)
            if kind is Path and value is not None:
                value = Path(value)
            elif _tuple_of(kind) is not None and value is not None:
                value = tuple(value)
            values[f.name] = value
    return cls.from_options(values) if hasattr(cls, "from_options") else cls(**values)


def build_or_exit(parser: argparse.ArgumentParser, cls: type, args: argparse.Namespace, **fixed):
    """`build`, with a refused value reported as argparse reports a bad option (exit 2)."""
    try:
        return build(cls, args, **fixed)
    except ValueError as error:
        message = str(error)
        name = message.split(" ", 1)[0]
        flag = _flag(name) if hasattr(args, name) else None
        parser.error(f"argument {flag}: {message}" if flag else message)


def flags_of(instance: Any, *, keep: tuple[str, ...] = ()) -> list[str]:
    """The command-line options that rebuild dataclass `instance` (recursively): every field
    that differs from its default, and those named in `keep` whatever their value."""
    out: list[str] = []
    for f, hint in _fields(type(instance)):  # defaults as the options have them
        if not hasattr(instance, f.name):  # another variant's field
            continue
        value, kind = getattr(instance, f.name), scalar_type(hint)[0]
        if dataclasses.is_dataclass(kind):
            out += flags_of(value, keep=keep)
            continue
        if value == _default(f) and f.name not in keep or value is None:
            continue
        if isinstance(value, bool):
            out.append(_flag(f.name) if value else "--no-" + f.name.replace("_", "-"))
        elif isinstance(value, tuple | list):
            out += [_flag(f.name), *map(str, value)]
        else:
            out += [_flag(f.name), str(value)]
    return out
