"""Defaults and help texts of config dataclass fields, for every surface that exposes them.

A config dataclass documents its fields in the ``Attributes:`` section of its docstring and
holds their defaults; command-line flags (``urplanner train``) and ROS parameters
(``urplanner_ros.params``) take both from here instead of typing them again.
"""

from __future__ import annotations

import dataclasses
import inspect


def field_docs(cls: type) -> dict[str, str]:
    """Field → its text in the ``Attributes:`` section of ``cls``'s docstring (entries
    ``name: text`` or ``a, b: text``, continued on more indented lines)."""
    lines = (inspect.getdoc(cls) or "").splitlines()
    if "Attributes:" not in lines:
        return {}
    out: dict[str, str] = {}
    names: list[str] = []
    indent: int | None = None
    for line in lines[lines.index("Attributes:") + 1 :]:
        if not line.strip():
            continue
        depth = len(line) - len(line.lstrip())
        indent = depth if indent is None else indent
        if depth < indent:
            break
        if depth == indent:
            head, sep, text = line.strip().partition(": ")
            if not sep:
                break
            names = [n.strip() for n in head.split(",")]
            for n in names:
                out[n] = text
        else:
            for n in names:
                out[n] += " " + line.strip()
    return out


def field_default(cls: type, attr: str) -> object:
    """The default of dataclass field ``cls.attr`` (its factory's value if it has one)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if attr not in fields:
        raise ValueError(f"{cls.__name__} has no field '{attr}'")
    f = fields[attr]
    value = f.default_factory() if f.default is dataclasses.MISSING else f.default
    if value is dataclasses.MISSING:
        raise ValueError(f"{cls.__name__}.{attr} has no default")
    return value


def field_help(cls: type, attr: str) -> str:
    """``cls.attr``'s documentation, capitalized (ValueError if it has none)."""
    text = field_docs(cls).get(attr)
    if not text:
        raise ValueError(f"{cls.__name__}.{attr} is not documented")
    return (text[0].upper() if text[0].isascii() else text[0]) + text[1:]
