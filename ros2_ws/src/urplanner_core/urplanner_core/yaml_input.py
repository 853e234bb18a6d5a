"""Reading YAML input files strictly: UTF-8 text, safe tags only, no duplicate keys.

``yaml.safe_load`` lets the second of two equal keys silently win (a scene with two
``safety_offset`` lines uses the last) and reports undecodable bytes as a
``UnicodeDecodeError``. :func:`read_yaml` refuses both with a message naming the line, so
every YAML input (scenes, robot specs, MoveIt messages, workcells, library manifests) is
parsed the same way; the file is read through :mod:`urplanner_core.safe_io` (a regular
file of at most ``limit`` bytes, 64 MiB by default). Imports nothing of the core but
:mod:`urplanner_core.safe_io`.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode

from urplanner_core.safe_io import TEXT_LIMIT, InputFileError, read_bytes_bounded


class YamlInputError(ValueError):
    """A YAML file is unreadable, not UTF-8 text, invalid YAML or has a duplicate key;
    the message starts with the file."""


#: libyaml's parser where PyYAML was built with it (4x faster on a 100k-box scene), with
#: the same safe constructor and resolver as ``yaml.SafeLoader``.
_SAFE_LOADER: type = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class StrictSafeLoader(_SAFE_LOADER):
    """``yaml.SafeLoader`` (libyaml's where available) that refuses a mapping with the same
    key twice."""

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[object, object]:
        seen: dict[object, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:  # an unhashable key: SafeLoader reports it
                break
            if first is not None:
                raise ConstructorError(
                    "while constructing a mapping",
                    node.start_mark,
                    f"found duplicate key {key!r} (first on line {first + 1})",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


def parse_yaml(text: str) -> object:
    """``text`` parsed with :class:`StrictSafeLoader` (``yaml.YAMLError`` when invalid)."""
    return yaml.load(text, Loader=StrictSafeLoader)


def read_yaml(
    path: str | os.PathLike[str], what: str = "YAML", limit: int = TEXT_LIMIT
) -> object:
    """Read and parse a YAML file strictly; :class:`YamlInputError` names the file and,
    for invalid YAML or a duplicate key, the line. ``what`` names the kind of file. A
    FIFO, a device or a file over ``limit`` bytes is refused before it is read."""
    source = Path(path)
    try:
        raw = read_bytes_bounded(source, what, limit)
    except InputFileError as exc:
        raise YamlInputError(str(exc)) from None
    except OSError as exc:
        raise YamlInputError(f"{source}: cannot read {what}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise YamlInputError(
            f"{source}: {what} is not UTF-8 text (byte {exc.start}: "
            f"{raw[exc.start : exc.start + 1]!r})"
        ) from None
    try:
        return parse_yaml(text)
    except yaml.YAMLError as exc:
        raise YamlInputError(f"{source}: invalid YAML ({what}): {exc}") from None
