"""Open a rosbag2 MCAP bag with rosbags, including bags whose writer was killed.

:func:`open_bag` takes a bag directory (ours, or one from ``ros2 bag record``) or a bare
``.mcap`` file. A complete bag opens as it is. A storage file without a valid footer (its
writer died before ``close()``; our :class:`~urplanner_core.bags.writer.BagWriter` avoids
this, ``ros2 bag record`` and rosbags' own writer do not) is first recovered into a
temporary copy by :func:`recover_mcap`, which keeps every complete top-level record, the
same repair as ``mcap recover``; each such repair is recorded as a :class:`Recovery`, so the
caller can say what was lost. A file that is not MCAP, or that rosbags cannot read, raises
:class:`BagError` naming it; so does a path that is not a regular file or folder (a FIFO
would block the reader). The storage files are always read themselves, so topics, types
and counts are the storage's: ``metadata.yaml`` only lists what the bag should hold
(:func:`metadata_topics`), and the analysis reports where it disagrees.
"""

from __future__ import annotations

import mmap
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import ReaderError
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from urplanner_core.bags.types import typestore as default_typestore
from urplanner_core.bags.writer import MCAP_MAGIC, PROVISIONAL_TAIL
from urplanner_core.errors import UserError
from urplanner_core.safe_io import InputFileError, check_regular_file, read_text_bounded

_FOOTER_PREFIX = b"\x02" + (20).to_bytes(8, "little")
_MAX_OPCODE = 0x10


class BagError(UserError, ValueError):
    """A bag cannot be read: not MCAP, unreadable metadata or records."""


@dataclass(frozen=True)
class Recovery:
    """A storage file :func:`open_bag` recovered (its writer did not close it, or it was
    cut short).

    Attributes:
        file: the storage file.
        size: its size (bytes).
        kept_records: complete top-level MCAP records kept.
        dropped_bytes: bytes after the last complete record (lost).
    """

    file: Path
    size: int
    kept_records: int
    dropped_bytes: int

    def line(self) -> str:
        """``F: recovered: kept 12 complete records, dropped 4,311 of 90,112 bytes``."""
        return (
            f"{self.file}: recovered (not closed or cut short): kept {self.kept_records} "
            f"complete records, dropped {self.dropped_bytes:,} of {self.size:,} bytes"
        )


#: Storage files are not read whole (see :func:`recover_mcap`): no size limit but the
#: filesystem's; they must be regular files.
_STORAGE_LIMIT = 1 << 62


def _has_metadata(path: Path) -> bool:
    """``path`` is a bag directory with a ``metadata.yaml`` (of any file type: one that is
    not a regular file is refused when read, not silently skipped)."""
    return path.is_dir() and os.path.lexists(path / "metadata.yaml")


def _read_metadata(path: Path) -> dict[str, object]:
    meta = path / "metadata.yaml"
    try:
        info = YAML(typ="safe").load(read_text_bounded(meta, "rosbag2 metadata"))
        info = info["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("not a mapping")
    except InputFileError as exc:
        raise BagError(str(exc)) from None
    except (OSError, YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{meta}: unreadable rosbag2 metadata ({exc})") from None
    return info


def metadata_topics(path: Path) -> dict[str, tuple[str, int]] | None:
    """Type and message count per topic that a bag directory's ``metadata.yaml`` lists
    (``None``: no metadata, e.g. a bare ``.mcap``). A negative or non-integer count is
    refused (:class:`BagError`)."""
    if not _has_metadata(path):
        return None
    info = _read_metadata(path)
    where = path / "metadata.yaml"
    out: dict[str, tuple[str, int]] = {}
    try:
        for k, entry in enumerate(info.get("topics_with_message_count") or []):
            topic = str(entry["topic_metadata"]["name"])
            msgtype = str(entry["topic_metadata"].get("type", ""))
            count = entry["message_count"]
            if isinstance(count, bool) or not isinstance(count, int) or count < 0:
                raise BagError(
                    f"{where}: topics_with_message_count[{k}] ({topic}): message_count must "
                    f"be an integer >= 0, got {count!r}"
                )
            old = out.get(topic, (msgtype, 0))
            out[topic] = (old[0], old[1] + count)
    except (KeyError, TypeError, AttributeError) as exc:
        raise BagError(f"{where}: malformed topic counts ({exc})") from None
    return out


def metadata_counts(path: Path) -> dict[str, int] | None:
    """Messages per topic that a bag directory's ``metadata.yaml`` lists (``None``: no
    metadata, e.g. a bare ``.mcap``)."""
    topics = metadata_topics(path)
    return None if topics is None else {t: n for t, (_, n) in topics.items()}


def _check_storage(file: Path) -> None:
    """Refuse a storage file that is not a regular file (:class:`BagError`)."""
    try:
        check_regular_file(file, "bag storage file", _STORAGE_LIMIT)
    except InputFileError as exc:
        raise BagError(str(exc)) from None


def storage_files(path: Path) -> list[Path]:
    """The ``.mcap`` files of a bag directory (from ``metadata.yaml`` if there) or file."""
    if path.is_file():
        return [path]
    if not path.is_dir():
        _check_storage(path)  # a FIFO or a device given as the bag
    meta = path / "metadata.yaml"
    if _has_metadata(path):
        info = _read_metadata(path)
        if info.get("storage_identifier") != "mcap":
            raise BagError(f"{path}: storage {info.get('storage_identifier')!r} is not mcap")
        names = info.get("relative_file_paths")
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise BagError(f"{meta}: relative_file_paths must be a list of file names")
        return [path / name for name in names]
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{path}: no metadata.yaml and no .mcap file")
    return files


def is_complete(mcap: Path) -> bool:
    """True when ``mcap`` starts and ends with the MCAP magic and has a footer record."""
    size = mcap.stat().st_size
    if size < 8 + 37:
        return False
    with mcap.open("rb") as f:
        head = f.read(8)
        f.seek(-37, os.SEEK_END)
        tail = f.read(37)
    return head == MCAP_MAGIC and tail.startswith(_FOOTER_PREFIX) and tail.endswith(MCAP_MAGIC)


def recover_mcap(src: Path, dst: Path) -> int:
    """Copy the complete top-level records of ``src`` to ``dst`` and close it validly.

    Returns the number of records kept. Raises :class:`BagError` when ``src`` is not MCAP.
    The file is mapped, not read: memory stays small however large the bag.
    """
    _check_storage(src)
    with src.open("rb") as f:
        if os.fstat(f.fileno()).st_size < len(MCAP_MAGIC):
            raise BagError(f"{src}: not an MCAP file (no MCAP magic at its start)")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            if data[: len(MCAP_MAGIC)] != MCAP_MAGIC:
                raise BagError(f"{src}: not an MCAP file (no MCAP magic at its start)")
            pos, kept = len(MCAP_MAGIC), 0
            while pos + 9 <= len(data):
                op = data[pos]
                length = int.from_bytes(data[pos + 1 : pos + 9], "little")
                end = pos + 9 + length
                if not 0x01 <= op <= _MAX_OPCODE or end > len(data) or op in (0x02, 0x0F):
                    break  # garbage, a record cut short by the kill, or the summary's start
                pos, kept = end, kept + 1
            with dst.open("wb") as out, memoryview(data) as view:
                for start in range(0, pos, 1 << 24):
                    out.write(view[start : min(pos, start + (1 << 24))])
                out.write(PROVISIONAL_TAIL)
    return kept


def _recover(src: Path, dst: Path) -> Recovery:
    kept = recover_mcap(src, dst)
    size = src.stat().st_size
    kept_bytes = dst.stat().st_size - len(PROVISIONAL_TAIL)
    return Recovery(src, size, kept, size - kept_bytes)


@contextmanager
def open_bag(
    path: str | os.PathLike[str],
    typestore: Typestore | None = None,
    recoveries: list[Recovery] | None = None,
) -> Iterator[AnyReader]:
    """An open :class:`rosbags.highlevel.AnyReader` over the bag (recovering if needed).

    Messages deserialize with ``typestore`` (Jazzy + TrainingStatus by default) when the
    bag carries no definitions; definitions embedded in the bag are registered as well.
    Each storage file recovered is appended to ``recoveries`` (when given). rosbags'
    errors while opening or reading raise :class:`BagError`, as does a storage file that
    is not a regular file.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such bag")
    store = typestore if typestore is not None else default_typestore()
    files = storage_files(path)
    with tempfile.TemporaryDirectory(prefix="urplanner-bag-") as tmp:
        # The storage files themselves, never the directory: rosbags would take the topics'
        # types and counts from metadata.yaml, which may disagree with what is stored.
        sources: list[Path] = []
        for file in files:
            if not os.path.lexists(file):
                continue
            _check_storage(file)
            if is_complete(file):
                sources.append(file)
            else:
                fixed = Path(tmp) / file.name
                recovery = _recover(file, fixed)
                if recoveries is not None:
                    recoveries.append(recovery)
                sources.append(fixed)
        if not sources:
            raise FileNotFoundError(f"{path}: none of its storage files exists")
        try:
            with AnyReader(sources, default_typestore=store) as reader:
                yield reader
        except (AnyReaderError, ReaderError) as exc:
            raise BagError(f"{path}: unreadable bag ({exc})") from None
