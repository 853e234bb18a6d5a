"""Open a rosbag2 MCAP bag with rosbags, including bags whose writer was killed.

:func:`open_bag` takes a bag directory (ours, or one from ``ros2 bag record``) or a bare
``.mcap`` file. A complete bag opens as it is. A storage file without a valid footer (its
writer died before ``close()``; our :class:`~urplanner_core.bags.writer.BagWriter` avoids
this, ``ros2 bag record`` and rosbags' own writer do not) is first recovered into a
temporary copy by :func:`recover_mcap`, which keeps every complete top-level record, the
same repair as ``mcap recover``.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

from urplanner_core.bags.types import typestore as default_typestore
from urplanner_core.bags.writer import MCAP_MAGIC, PROVISIONAL_TAIL

_FOOTER_PREFIX = b"\x02" + (20).to_bytes(8, "little")
_MAX_OPCODE = 0x10


def storage_files(path: Path) -> list[Path]:
    """The ``.mcap`` files of a bag directory (from ``metadata.yaml`` if there) or file."""
    if path.is_file():
        return [path]
    meta = path / "metadata.yaml"
    if meta.is_file():
        info = YAML(typ="safe").load(meta.read_text())["rosbag2_bagfile_information"]
        if info.get("storage_identifier") != "mcap":
            raise ValueError(f"{path}: storage {info.get('storage_identifier')!r} is not mcap")
        return [path / name for name in info["relative_file_paths"]]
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

    Returns the number of records kept. Raises ``ValueError`` when ``src`` is not MCAP.
    """
    with src.open("rb") as f:
        data = f.read()
    if not data.startswith(MCAP_MAGIC):
        raise ValueError(f"{src}: not an MCAP file")
    pos, kept = len(MCAP_MAGIC), 0
    while pos + 9 <= len(data):
        op = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        end = pos + 9 + length
        if not 0x01 <= op <= _MAX_OPCODE or end > len(data) or op in (0x02, 0x0F):
            break  # garbage, a record cut short by the kill, or the start of the summary
        pos, kept = end, kept + 1
    with dst.open("wb") as f:
        f.write(data[:pos])
        f.write(PROVISIONAL_TAIL)
    return kept


@contextmanager
def open_bag(
    path: str | os.PathLike[str], typestore: Typestore | None = None
) -> Iterator[AnyReader]:
    """An open :class:`rosbags.highlevel.AnyReader` over the bag (recovering if needed).

    Messages deserialize with ``typestore`` (Jazzy + TrainingStatus by default) when the
    bag carries no definitions; definitions embedded in the bag are registered as well.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such bag")
    store = typestore if typestore is not None else default_typestore()
    files = storage_files(path)
    with tempfile.TemporaryDirectory(prefix="urplanner-bag-") as tmp:
        if (
            path.is_dir()
            and (path / "metadata.yaml").is_file()
            and all(f.is_file() and is_complete(f) for f in files)
        ):
            sources = [path]
        else:
            sources = []
            for file in files:
                if not file.is_file():
                    continue
                if is_complete(file):
                    sources.append(file)
                else:
                    fixed = Path(tmp) / file.name
                    recover_mcap(file, fixed)
                    sources.append(fixed)
            if not sources:
                raise FileNotFoundError(f"{path}: none of its storage files exists")
        with AnyReader(sources, default_typestore=store) as reader:
            yield reader
