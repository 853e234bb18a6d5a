"""A rosbag2 writer (MCAP storage, version 9) whose bag stays readable if the process dies.

rosbags' :class:`~rosbags.rosbag2.Writer` keeps up to 1 MiB of messages in memory and writes
the MCAP summary, the footer and ``metadata.yaml`` only in ``close()``: a process killed
before that leaves a file with no footer (rosbags and ``ros2 bag`` refuse it) and loses the
buffered messages. :class:`BagWriter` wraps it and, at every :meth:`~BagWriter.checkpoint`
(each ``checkpoint_period`` seconds of writing, or when the caller asks):

1. closes the pending MCAP chunk and writes it to the file followed by a provisional
   ``DataEnd`` + ``Footer`` (summary offset 0: "no summary, scan the data section", which
   rosbags, the mcap library and Foxglove all accept), in one ``write`` call, then flushes;
   the next chunk overwrites the provisional tail;
2. rewrites ``metadata.yaml`` atomically (temporary file + rename) with the counts so far.

So after a SIGKILL the bag directory holds a valid rosbag2 bag with every message up to the
last checkpoint. ``close()`` replaces the provisional tail with the full summary (indexes,
statistics) and writes the final ``metadata.yaml``, as rosbags does.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from io import BytesIO, StringIO
from pathlib import Path
from types import TracebackType

from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

from urplanner_core.bags.types import qos as default_qos
from urplanner_core.bags.types import typestore as default_typestore

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: DataEnd (op 0x0F, crc 0) + Footer (op 0x02: summary_start 0, summary_offset_start 0,
#: crc 0) + magic: an MCAP file without a summary section.
PROVISIONAL_TAIL = (
    b"\x0f"
    + (4).to_bytes(8, "little")
    + bytes(4)
    + b"\x02"
    + (20).to_bytes(8, "little")
    + bytes(20)
    + MCAP_MAGIC
)
#: Checkpoint before rosbags' own 1 MiB chunk limit, so rosbags never writes a chunk itself.
MAX_CHUNK = 1 << 19


class _PositionedBuffer(BytesIO):
    """An in-memory stand-in for the file that reports file offsets from ``base``."""

    def __init__(self, base: int) -> None:
        super().__init__()
        self.base = base

    def tell(self) -> int:
        return self.base + super().tell()


class BagWriter:
    """Writes a rosbag2 MCAP bag at ``path`` (a new directory) that survives SIGKILL.

    Topics are added with :meth:`add_topic` (message definitions from ``typestore``, which
    defaults to Jazzy's plus TrainingStatus), messages written as CDR bytes with
    :meth:`write` or as rosbags message objects with :meth:`write_message`.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        typestore: Typestore | None = None,
        checkpoint_period: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if checkpoint_period <= 0:
            raise ValueError("BagWriter.checkpoint_period must be > 0")
        self.path = Path(path)
        self.typestore = typestore if typestore is not None else default_typestore()
        self.checkpoint_period = checkpoint_period
        self._clock = clock
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Connection] = {}
        self._last_checkpoint = clock()
        self._closed = False
        self.checkpoint()

    # -- topics and messages -----------------------------------------------------------
    @property
    def mcap_path(self) -> Path:
        """The storage file inside the bag directory."""
        return self.path / f"{self.path.name}.mcap"

    @property
    def topics(self) -> dict[str, str]:
        """Topic name → message type of the topics added so far."""
        return {topic: conn.msgtype for topic, conn in self._connections.items()}

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        qos: Sequence[Qos] | Qos | None = None,
        msgdef: str | None = None,
        rihs01: str | None = None,
    ) -> None:
        """Add a topic (once); ``qos`` is what its publisher offers (default: reliable, 10)."""
        if topic in self._connections:
            if self._connections[topic].msgtype != msgtype:
                raise ValueError(
                    f"bag {self.path}: topic {topic} is {self._connections[topic].msgtype}, "
                    f"not {msgtype}"
                )
            return
        profiles = [default_qos()] if qos is None else [qos] if isinstance(qos, Qos) else qos
        self._connections[topic] = self._writer.add_connection(
            topic,
            msgtype,
            typestore=None if msgdef and rihs01 else self.typestore,
            msgdef=msgdef,
            rihs01=rihs01,
            serialization_format="cdr",
            offered_qos_profiles=list(profiles),
        )

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one CDR-serialized message received (or sent) at ``timestamp_ns``."""
        if self._closed:
            raise ValueError(f"bag {self.path} is closed")
        if topic not in self._connections:
            raise KeyError(f"bag {self.path}: add_topic({topic!r}, ...) first")
        storage = self._writer.storage
        if storage.chunk.bio.tell() + len(data) > MAX_CHUNK:
            self.checkpoint()
        chunks = len(storage.chunks)
        self._writer.write(self._connections[topic], int(timestamp_ns), data)
        if len(storage.chunks) != chunks or self._clock() - self._last_checkpoint >= (
            self.checkpoint_period
        ):
            self.checkpoint()  # rosbags wrote a chunk over the tail (huge message) or time's up

    def write_message(self, topic: str, timestamp_ns: int, message: object) -> None:
        """Serialize a rosbags message object of the topic's type and write it."""
        msgtype = self._connections[topic].msgtype
        self.write(topic, timestamp_ns, self.typestore.serialize_cdr(message, msgtype))

    # -- durability ----------------------------------------------------------------------
    def checkpoint(self) -> None:
        """Make everything written so far durable against a kill of this process."""
        if self._closed:
            return
        storage = self._writer.storage
        file = storage.bio
        start = file.tell()
        buffer = _PositionedBuffer(start)
        if storage.chunk.bio.tell():
            storage.bio = buffer
            try:
                storage.close_chunk()
            finally:
                storage.bio = file
        data = buffer.getvalue()
        file.write(data + PROVISIONAL_TAIL)
        file.flush()
        file.seek(start + len(data))
        self._write_metadata()
        self._last_checkpoint = self._clock()

    def _write_metadata(self) -> None:
        writer = self._writer
        count = sum(writer.counts.values())
        start = writer.min_timestamp if count else 0
        duration = max(0, writer.max_timestamp - writer.min_timestamp) if count else 0
        info = {
            "version": writer.version,
            "storage_identifier": "mcap",
            "relative_file_paths": [self.mcap_path.name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": conn.topic,
                        "type": conn.msgtype,
                        "serialization_format": conn.ext.serialization_format,
                        "offered_qos_profiles": dump_qos_v9(conn.ext.offered_qos_profiles),
                        "type_description_hash": conn.digest,
                    },
                    "message_count": writer.counts[conn.id],
                }
                for conn in writer.connections
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": self.mcap_path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": writer.custom_data or None,
            "ros_distro": "rosbags",
        }
        yaml = YAML(typ="safe")
        yaml.default_flow_style = False
        text = StringIO()
        yaml.dump({"rosbag2_bagfile_information": info}, text)
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(text.getvalue())
        os.replace(tmp, self.path / "metadata.yaml")

    def close(self) -> None:
        """Write the MCAP summary and the final ``metadata.yaml`` (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
