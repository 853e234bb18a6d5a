"""Point the ROS 2 wheels' CMake exports at this interpreter's include directories.

The rosidl message wheels are built under manylinux in ``/opt/python/cp311-cp311`` and
their ``export_*__rosidl_generator_pyExport.cmake`` files hard-code that prefix's Python
and numpy include directories. Any ``rosidl_generate_interfaces`` package that depends on
them then fails to configure. This script rewrites those paths to the running
interpreter's ones. It is idempotent: a second run finds nothing to change.

Usage: ``python tools/fix_ros_wheels.py [PREFIX]`` (PREFIX defaults to ``sys.prefix``).
"""

from __future__ import annotations

import sys
import sysconfig
from pathlib import Path

import numpy

BUILD_PREFIX = "/opt/python/cp311-cp311"
BUILD_PYTHON_INCLUDE = f"{BUILD_PREFIX}/include/python3.11"
BUILD_NUMPY_INCLUDE = f"{BUILD_PREFIX}/lib/python3.11/site-packages/numpy/_core/include"


def replacements() -> list[tuple[str, str]]:
    """Return (old, new) pairs, most specific first."""
    return [
        (BUILD_NUMPY_INCLUDE, numpy.get_include()),
        (BUILD_PYTHON_INCLUDE, sysconfig.get_paths()["include"]),
    ]


def fix_file(path: Path, pairs: list[tuple[str, str]]) -> bool:
    """Rewrite the build-machine include paths in ``path``; return whether it changed."""
    text = path.read_text()
    new_text = text
    for old, new in pairs:
        new_text = new_text.replace(old, new)
    if new_text == text:
        return False
    path.write_text(new_text)
    return True


def main(argv: list[str] | None = None) -> int:
    """Fix every CMake file under ``PREFIX/share``; report leftovers as an error."""
    args = sys.argv[1:] if argv is None else argv
    prefix = Path(args[0] if args else sys.prefix).resolve()
    pairs = replacements()
    changed = [p for p in sorted((prefix / "share").rglob("*.cmake")) if fix_file(p, pairs)]
    for path in changed:
        print(f"fix_ros_wheels: rewrote {path.relative_to(prefix)}")
    leftovers = [p for p in (prefix / "share").rglob("*.cmake") if BUILD_PREFIX in p.read_text()]
    if leftovers:
        for path in leftovers:
            print(f"fix_ros_wheels: unhandled {BUILD_PREFIX} path in {path}", file=sys.stderr)
        return 1
    print(f"fix_ros_wheels: {len(changed)} file(s) rewritten under {prefix / 'share'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
