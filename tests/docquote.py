"""Docs that quote committed JSON: a doc's text is written with ⟨path|format⟩ standing for the
JSON's value at path (keys joined by '/', list items by index), in format: Python's format spec,
or a leading '%' (× 100 first), 'mm' (metres written in millimetres), 'sp' (an integer with a
space between thousands), 'G' (billions), 'M' (millions, two decimals), 'MB' (bytes in MB).
The doc-source tests render the text from its source and look for it in the doc."""

from __future__ import annotations

import re


def value(record, path: str):
    for key in path.split("/"):
        record = record[int(key)] if isinstance(record, list) else record[key]
    return record


def fmt(value, spec: str) -> str:
    if spec.startswith("mm"):
        return f"{format(1000 * value, spec[2:])} mm"
    if spec == "sp":
        return f"{round(value):,}".replace(",", " ")
    if spec == "G":
        return f"{value / 1e9:.0f}"
    if spec == "M":
        return f"{value / 1e6:.2f}"
    if spec == "MB":
        return f"{value / 1e6:.0f} MB"
    if spec.startswith("%"):
        return format(100 * value, spec[1:])
    return format(value, spec)


def render(text: str, record) -> str:
    return re.sub(r"⟨([^|⟩]+)\|([^⟩]*)⟩", lambda m: fmt(value(record, m[1]), m[2]), text)


def one_line(text: str) -> str:
    """A figure may wrap: compare with every line break (and its indent) as one space."""
    return re.sub(r"[ \t]*\n[ \t]*", " ", text)


def tool(name: str):
    """tools/NAME.py as a module: the script that made a committed JSON, whose table
    functions the tests render the docs' tables with."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
