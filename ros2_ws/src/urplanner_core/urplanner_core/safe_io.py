"""Reading input files with bounds: regular files only, never more than a size limit.

Every file the core reads on a user's say-so (scenes, robot specs and URDFs, policies,
checkpoints, library manifests, workcell files, MoveIt messages, bag metadata,
demonstrations) goes through here. :func:`check_regular_file` stats the path without
opening it and refuses anything but a regular file (a FIFO would block the reader forever,
``/dev/zero`` never ends) and a file over the kind's limit; :func:`open_bounded` then opens
it without blocking (``O_NONBLOCK``) and checks the opened file again (``fstat``: the path
may have been swapped in between); :func:`read_bytes_bounded` reads at most the limit.

A refusal is an :class:`InputFileError` (a :class:`~urplanner_core.errors.UserError`
naming the file, what it was read as and the limit); an operating-system failure (missing
file, no permission) stays the ``OSError`` it is, so callers keep their own "not found"
wording. Imports nothing of the core but :mod:`urplanner_core.errors`.
"""

from __future__ import annotations

import os
import shutil
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from urplanner_core.errors import UserError

MIB = 1 << 20
GIB = 1 << 30
#: YAML, URDF and JSON inputs (a 100 000-box scene is about 10 MiB).
TEXT_LIMIT = 64 * MIB
#: Policy and ED2 model files (the shipped policies are about 2 MiB).
POLICY_LIMIT = 512 * MIB
#: A training checkpoint holds the replay memory (``--set memory_capacity`` scales it).
CHECKPOINT_LIMIT = 16 * GIB
#: Demonstrations and expert memories (``.npz``).
ARRAY_LIMIT = 4 * GIB

_CHUNK = 4 * MIB
_KINDS = {
    stat.S_IFIFO: "a FIFO",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
}


class InputFileError(UserError, ValueError):
    """An input file is refused: not a regular file, or over its kind's size limit; the
    message starts with the file."""


class OutputFileError(UserError, OSError):
    """An output file could not be written (disk full, no permission); the message names
    the file, and nothing half-written is left behind."""


def size_text(size: int) -> str:
    """``512 B``, ``3.5 KiB``, ``64 MiB``, ``1.2 GiB``: a whole value without a point, else
    one decimal."""
    for unit, scale in (("GiB", GIB), ("MiB", MIB), ("KiB", 1 << 10)):
        if size >= scale:
            value = size / scale
            return f"{value:.0f} {unit}" if value.is_integer() else f"{value:.1f} {unit}"
    return f"{size} B"


def _check_stat(st: os.stat_result, path: Path, what: str, limit: int) -> None:
    if stat.S_ISDIR(st.st_mode):
        raise InputFileError(f"{path}: {what} is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = _KINDS.get(stat.S_IFMT(st.st_mode), "not a plain file")
        raise InputFileError(
            f"{path}: {what} is not a regular file ({kind}): refused, reading it could block "
            "or never end"
        )
    if st.st_size > limit:
        raise InputFileError(
            f"{path}: {what} is too large: {size_text(st.st_size)} ({st.st_size:,} bytes); "
            f"the limit for a {what} is {size_text(limit)}"
        )


def check_regular_file(path: str | os.PathLike[str], what: str, limit: int) -> int:
    """The size of ``path`` (bytes) if it is a regular file of at most ``limit`` bytes.

    Stats without opening (a FIFO is refused before anything could block on it); symbolic
    links are followed. Raises :class:`InputFileError` for a directory, a FIFO, a device,
    a socket or a file over ``limit``; ``OSError`` (e.g. ``FileNotFoundError``) when the
    path cannot be stat'ed. ``what`` names the kind of file in the message.
    """
    source = Path(path)
    st = os.stat(source)
    _check_stat(st, source, what, limit)
    return st.st_size


@contextmanager
def open_bounded(path: str | os.PathLike[str], what: str, limit: int) -> Iterator[BinaryIO]:
    """``path`` opened for binary reading after :func:`check_regular_file`, without
    blocking (``O_NONBLOCK``), and checked again on the opened file (``fstat``), so a path
    swapped for a FIFO or a larger file in between is refused too."""
    source = Path(path)
    check_regular_file(source, what, limit)
    fd = os.open(source, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        _check_stat(os.fstat(fd), source, what, limit)
        os.set_blocking(fd, True)
        handle = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with handle:
        yield handle


def read_bytes_bounded(path: str | os.PathLike[str], what: str, limit: int = TEXT_LIMIT) -> bytes:
    """The bytes of regular file ``path``, refusing (:class:`InputFileError`) a file over
    ``limit`` bytes, also one that grows past it while it is read (or reports size 0, as
    ``/proc`` files do): at most ``limit + 1`` bytes are ever read."""
    source = Path(path)
    with open_bounded(source, what, limit) as handle:
        size = os.fstat(handle.fileno()).st_size
        parts = [handle.read(size + 1)]
        total = len(parts[0])
        while total > size and total <= limit:
            part = handle.read(min(_CHUNK, limit + 1 - total))
            if not part:
                break
            parts.append(part)
            total += len(part)
    if total > limit:
        raise InputFileError(
            f"{source}: {what} is too large: more than {size_text(limit)}, the limit for a "
            f"{what} (its size changed while it was read)"
        )
    return b"".join(parts)


def read_text_bounded(path: str | os.PathLike[str], what: str, limit: int = TEXT_LIMIT) -> str:
    """:func:`read_bytes_bounded` decoded as UTF-8 (:class:`InputFileError` naming the
    first undecodable byte otherwise)."""
    raw = read_bytes_bounded(path, what, limit)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(
            f"{path}: {what} is not UTF-8 text (byte {exc.start}: "
            f"{raw[exc.start : exc.start + 1]!r})"
        ) from None


def check_output_dir(path: str | os.PathLike[str], what: str, flag: str = "--out") -> None:
    """Refuse (:class:`~urplanner_core.errors.UserError`) a path that cannot become the
    output folder ``what``, before any work: an existing file or device (``/dev/null``), a
    path under a file, or one whose nearest existing folder is not writable. Changes
    nothing on disk."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: {flag} exists and is not a directory")
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UserError(f"{out}: cannot create the {what}: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UserError(f"{out}: cannot write the {what} ({existing} is not writable)")


def write_atomically(
    target: str | os.PathLike[str],
    write: Callable[[Path], object],
    what: str,
    tmp: str | os.PathLike[str] | None = None,
) -> Path:
    """Write ``target`` through ``write(tmp)`` on a temporary file beside it (``tmp``,
    default ``TARGET.tmp``), renamed over ``target`` only when complete.

    When the write fails (a full disk: ``OSError`` ENOSPC, or the ``RuntimeError`` that
    ``torch.save`` turns it into), the temporary file is removed, ``target`` is left as it
    was and :class:`OutputFileError` names the file, the cause and the free space of its
    disk.
    """
    path = Path(target)
    scratch = Path(tmp) if tmp is not None else path.with_name(f"{path.name}.tmp")
    try:
        write(scratch)
        os.replace(scratch, path)
    except (OSError, RuntimeError) as exc:
        scratch.unlink(missing_ok=True)
        cause = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        try:
            cause += f" ({size_text(shutil.disk_usage(path.parent).free)} free on {path.parent})"
        except OSError:
            pass
        raise OutputFileError(f"{path}: cannot write the {what}: {cause}") from None
    return path
