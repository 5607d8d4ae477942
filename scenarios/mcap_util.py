"""MCAP plumbing shared by scenario logs and rollout recordings.

The python ``mcap`` reader fails in unhelpful ways on damaged input (``struct.error`` or
``RecordLengthLimitExceeded`` deep in a generator). Everything here turns those into one
:class:`McapFileError` that names the file and says what is wrong.

Writing: every file this project writes goes through :func:`new_writer` (zstd chunks, chunk
CRCs and the data section's CRC in its ``DataEnd`` record) and :class:`LazyChannels` (a channel
is declared when its first message is written, so no file lists a channel it never writes).
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

MCAP_MAGIC = b"\x89MCAP0\r\n"


class McapFileError(ValueError):
    """A file cannot be read as the expected kind of MCAP.

    Attributes:
        path: The file.
        problem: What is wrong, in words.
        truncated: The file ends early (no footer or summary), so a tolerant reader can still
            recover its complete chunks; commands that have one say so (``replay --tolerant``).
    """

    def __init__(self, path: str | os.PathLike, problem: str, truncated: bool = False) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem
        self.truncated = truncated


def json_bytes(data: Any) -> bytes:
    """Compact, deterministic JSON (insertion-ordered keys, exact float repr, no NaN)."""
    return json.dumps(data, separators=(",", ":"), allow_nan=False).encode()


def json_schema(title: str, properties: dict[str, Any], required: list[str] | None = None) -> bytes:
    """A JSON-schema document for a channel, as bytes."""
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": required if required is not None else list(properties),
    }
    return json_bytes(schema)


def new_writer(stream: IO[bytes], chunk_size: int) -> Writer:
    """An MCAP writer for ``stream``: zstd chunks with their CRCs, and the data section's CRC.

    The python writer leaves the data section's CRC at 0 ("not computed") unless asked; with it a
    reader that streams the file (``mcap`` CLI ``doctor``, ``NonSeekingReader(validate_crcs=True)``)
    can tell a corrupted file from an intact one.
    """
    return Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True)


class LazyChannels:
    """Channels registered on their first message, so a file never declares a channel it leaves empty.

    Which channels a file holds then depends on what was written (a pseudo-mode recording has no
    closed-loop steps, an agent without predicted frames no ``/camera/predicted``); for the same
    writes the registration order, and so the bytes, are the same.

    Args:
        writer: A started writer.
        json_schemas: Topic -> (schema name, JSON-schema bytes) of the JSON channels.
        proto_types: Topic -> protobuf message class of the protobuf channels (one schema per class).
    """

    def __init__(
        self,
        writer: Writer,
        json_schemas: Mapping[str, tuple[str, bytes]],
        proto_types: Mapping[str, type] | None = None,
    ) -> None:
        self.writer = writer
        self.json_schemas = dict(json_schemas)
        self.proto_types = dict(proto_types or {})
        self._channels: dict[str, int] = {}
        self._schemas: dict[tuple[str, bytes], int] = {}

    def write(self, topic: str, data: bytes, ns: int, sequence: int = 0) -> None:
        """Write one message (log and publish time ``ns``) on ``topic``, declaring the channel first if new.

        Raises:
            KeyError: For a topic of neither mapping (a programming error, named).
        """
        self.writer.add_message(self.channel(topic), log_time=ns, data=data, publish_time=ns, sequence=sequence)

    def channel(self, topic: str) -> int:
        """The channel id of ``topic``, registering its schema and channel on first use."""
        if topic not in self._channels:
            self._channels[topic] = self._register(topic)
        return self._channels[topic]

    def _register(self, topic: str) -> int:
        if topic in self.json_schemas:
            name, schema = self.json_schemas[topic]
            if (name, schema) not in self._schemas:
                self._schemas[name, schema] = self.writer.register_schema(name=name, encoding="jsonschema", data=schema)
            return self.writer.register_channel(topic, "json", self._schemas[name, schema])
        if topic in self.proto_types:
            from mcap_protobuf.schema import register_schema

            cls = self.proto_types[topic]
            key = (cls.DESCRIPTOR.full_name, b"")
            if key not in self._schemas:
                self._schemas[key] = register_schema(self.writer, cls)
            return self.writer.register_channel(topic, "protobuf", self._schemas[key])
        raise KeyError(f"no channel is defined for topic {topic!r}")


def check_container(path: str | os.PathLike, data: bytes | None = None) -> int:
    """Reject empty, foreign and truncated files before the mcap reader sees them.

    Args:
        path: The file (named in errors).
        data: The file's bytes when already read; otherwise the file is read.

    Returns:
        The file size in bytes.

    Raises:
        McapFileError: If the file is missing, empty, not MCAP, or has no footer.
    """
    path = Path(path)
    if data is None:
        if not path.exists():
            raise McapFileError(path, "no such file")
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(max(size - len(MCAP_MAGIC), 0))
            tail = f.read()
    else:
        size, head, tail = len(data), data[: len(MCAP_MAGIC)], data[-len(MCAP_MAGIC) :]
    _check_ends(path, size, head, tail)
    return size


def _check_ends(path: Path, size: int, head: bytes, tail: bytes) -> None:
    """The checks of :func:`check_container` on a file's size, first and last bytes."""
    if size == 0:
        raise McapFileError(path, "empty file (0 bytes); was the writer killed before its first flush?")
    if head != MCAP_MAGIC:
        raise McapFileError(path, f"not an MCAP file (starts with {head[:8]!r}, expected the MCAP magic)")
    if size < 2 * len(MCAP_MAGIC):
        raise McapFileError(path, f"truncated MCAP file ({size} bytes, no footer)", truncated=True)
    if tail != MCAP_MAGIC:
        problem = f"truncated MCAP file ({size} bytes): it does not end with the footer magic"
        raise McapFileError(path, problem, truncated=True)


@dataclass(frozen=True)
class RawMessage:
    """One message with its channel's topic and schema name."""

    topic: str
    schema_name: str
    log_time: int
    data: bytes


def read_all_strict(path: str | os.PathLike, data: bytes | None = None) -> tuple[dict[str, str], list[RawMessage]]:
    """Read every message of a complete MCAP file in log-time order.

    Args:
        path: The file (named in errors).
        data: The file's bytes when already in memory; otherwise the file is read.

    Returns:
        (topic -> schema name, messages).

    Raises:
        McapFileError: On any container-level damage.
    """
    check_container(path, data)
    try:
        with Path(path).open("rb") if data is None else io.BytesIO(data) as f:
            reader = SeekingReader(f)
            summary = reader.get_summary()
            if summary is None:
                raise McapFileError(path, "MCAP file has no summary section (not closed by its writer)", truncated=True)
            topics = {ch.topic: _schema_name(summary.schemas.get(ch.schema_id)) for ch in summary.channels.values()}
            messages = [
                RawMessage(channel.topic, _schema_name(schema), message.log_time, message.data)
                for schema, channel, message in reader.iter_messages(log_time_order=_heap_ordered(summary))
            ]
            messages.sort(key=_log_time)  # stable: equal times keep their file order
    except McapFileError:
        raise
    except (McapError, OSError, ValueError, EOFError, IndexError, KeyError) as err:
        raise McapFileError(path, f"corrupt MCAP file ({type(err).__name__}: {err})") from None
    except Exception as err:  # struct.error and friends: the mcap reader's own failures
        raise McapFileError(path, f"corrupt MCAP file ({type(err).__name__}: {err})") from None
    return topics, messages


def _heap_ordered(summary) -> bool:
    """Whether the reader must order the messages itself (its heap), rather than in file order.

    The reader's log-time order is (log time, chunk offset, position in the chunk). Reading the
    chunks in file order and sorting stably by log time gives the same order in a fraction of
    the time (the heap's comparisons are Python calls, a third of reading a scene), but only
    where the chunk index lists the chunks in file order, as every writer here does; anything
    else (no chunk index, chunks listed out of order) is left to the reader's heap.
    """
    offsets = [index.chunk_start_offset for index in summary.chunk_indexes]
    return not offsets or offsets != sorted(offsets)


def _log_time(message: RawMessage) -> int:
    return message.log_time


@dataclass(frozen=True)
class Salvaged:
    """What could be read from a possibly truncated MCAP file.

    Attributes:
        topics: Topic -> schema name.
        messages: Messages of complete chunks, in file order.
        attachments: Attachment name -> data, for complete attachment records.
        lost_bytes: Bytes after the last complete record (0 for an intact file).
        complete: Whether the file ended with its footer (closed by its writer).
    """

    topics: dict[str, str]
    messages: list[RawMessage]
    attachments: dict[str, bytes]
    lost_bytes: int
    complete: bool


def salvage(path: str | os.PathLike) -> Salvaged:
    """Recover every message in complete records of a possibly truncated MCAP file.

    A partially written chunk is lost as a whole (it is compressed), so recovery granularity
    is one chunk.

    Raises:
        McapFileError: If the file is missing, empty or not MCAP at all.
    """
    path = Path(path)
    if not path.exists():
        raise McapFileError(path, "no such file")
    size = path.stat().st_size
    if size == 0:
        raise McapFileError(path, "empty file (0 bytes): nothing to recover")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[RawMessage] = []
    attachments: dict[str, bytes] = {}
    consumed, complete = 0, False
    with path.open("rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise McapFileError(path, "not an MCAP file: nothing to recover")
        f.seek(0)
        for record, end in _records(f):
            consumed = end
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Attachment):
                attachments[record.name] = bytes(record.data)
            elif isinstance(record, Footer):
                complete = True
            elif isinstance(record, Message) and record.channel_id in channels:
                ch = channels[record.channel_id]
                messages.append(
                    RawMessage(ch.topic, _schema_name(schemas.get(ch.schema_id)), record.log_time, record.data)
                )
    topics = {ch.topic: _schema_name(schemas.get(ch.schema_id)) for ch in channels.values()}
    lost = 0 if complete else max(0, size - consumed)
    return Salvaged(topics, messages, attachments, lost, complete)


def read_attachments(path: str | os.PathLike) -> dict[str, bytes]:
    """Every attachment of a complete MCAP file, by name.

    Raises:
        McapFileError: On container-level damage.
    """
    check_container(path)
    try:
        with Path(path).open("rb") as f:
            return {a.name: bytes(a.data) for a in SeekingReader(f).iter_attachments()}
    except Exception as err:  # the mcap reader's own failures (struct.error and friends)
        raise McapFileError(path, f"corrupt MCAP file ({type(err).__name__}: {err})") from None


def _records(f) -> Iterator[tuple[Any, int]]:
    """Yield (record, byte offset after it) until the stream ends or breaks."""
    reader = StreamReader(f, skip_magic=False, emit_chunks=False)
    iterator = iter(reader.records)
    while True:
        try:
            record = next(iterator)
        except StopIteration:
            return
        except Exception:
            return
        yield record, f.tell()


def _schema_name(schema: Schema | None) -> str:
    return schema.name if schema is not None else ""
