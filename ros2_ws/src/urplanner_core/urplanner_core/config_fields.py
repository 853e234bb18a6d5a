"""Defaults and help texts of config dataclass fields, for every surface that exposes them.

A config dataclass documents its fields in the ``Attributes:`` section of its docstring and
holds their defaults; command-line flags (``urplanner train``) and ROS parameters
(``urplanner_ros.params``) take both from here instead of typing them again. A field may
declare its allowed values (``metadata=in_range(...)``): ``__post_init__`` checks them with
:func:`check_ranges`, and flags with :func:`flag_type` at parse time.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import math
from collections.abc import Callable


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


@dataclasses.dataclass(frozen=True)
class Range:
    """The values a numeric config field allows; floats must also be finite.

    Attributes:
        low, high: the bounds (``None`` = unbounded).
        low_open, high_open: the bound itself is excluded (``> low``, ``< high``).
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def text(self) -> str:
        """The range in words: ``>= 1``, ``> 0``, ``in [0, 0.1)``."""
        low, high = _number_text(self.low), _number_text(self.high)
        if self.low is not None and self.high is not None:
            left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"in {left}{low}, {high}{right}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {low}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {high}"
        return "finite"

    def problem(self, value: object) -> str | None:
        """Why ``value`` is not allowed (``None`` if it is; ``None`` values are left to
        the field's own meaning)."""
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"must be a number, got {value!r}"
        if isinstance(value, float) and not math.isfinite(value):
            return f"must be finite, got {value}"
        low_bad = self.low is not None and (
            value <= self.low if self.low_open else value < self.low
        )
        high_bad = self.high is not None and (
            value >= self.high if self.high_open else value > self.high
        )
        return f"must be {self.text()}, got {value}" if low_bad or high_bad else None


def _number_text(value: float | None) -> str:
    """``3``, ``0.1``, ``3.14159``: whole numbers without a point or exponent."""
    if value is None:
        return ""
    return str(int(value)) if float(value).is_integer() else f"{value:.6g}"


def in_range(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> dict[str, Range]:
    """Dataclass field metadata declaring the field's :class:`Range`:
    ``field(default=1, metadata=in_range(1))``."""
    return {"range": Range(low, high, low_open, high_open)}


def field_range(cls: type, attr: str) -> Range | None:
    """The :class:`Range` declared on dataclass field ``cls.attr`` (``None``: none)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if attr not in fields:
        raise ValueError(f"{cls.__name__} has no field '{attr}'")
    found = fields[attr].metadata.get("range")
    return found if isinstance(found, Range) else None


def check_ranges(config: object) -> None:
    """Raise ValueError naming the first field of dataclass instance ``config`` outside its
    declared :class:`Range` (call it from ``__post_init__``)."""
    for f in dataclasses.fields(config):
        declared = f.metadata.get("range")
        if isinstance(declared, Range):
            why = declared.problem(getattr(config, f.name))
            if why:
                raise ValueError(f"{type(config).__name__}.{f.name} {why}")


def bounded(
    convert: Callable[[str], object],
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
) -> Callable[[str], object]:
    """An argparse ``type`` for a flag without a config field: ``convert`` (``int`` /
    ``float``), then finite and in the :class:`Range` ``low``..``high``."""
    return _range_parser(convert, Range(low, high, low_open))


def flag_type(
    cls: type, attr: str, convert: Callable[[str], object], flag: str | None = None
) -> Callable[[str], object]:
    """An argparse ``type`` for a flag of ``cls.attr``: ``convert``, then the field's
    :class:`Range` (floats must be finite), so a bad value is refused at parse time."""
    return _range_parser(convert, field_range(cls, attr) or Range())


def _range_parser(convert: Callable[[str], object], declared: Range) -> Callable[[str], object]:
    """``convert``, then (numbers only) ``declared``: an argparse ``type``."""

    def parse(text: str) -> object:
        try:
            value = convert(text)
        except (TypeError, ValueError, OverflowError):
            name = getattr(convert, "__name__", "value")
            raise argparse.ArgumentTypeError(f"invalid {name} value: {text!r}") from None
        if isinstance(value, int | float) and not isinstance(value, bool):
            why = declared.problem(value)
            if why:
                raise argparse.ArgumentTypeError(why)
        return value

    parse.__name__ = getattr(convert, "__name__", "value")
    return parse
