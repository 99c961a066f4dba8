"""Bags in rosbag2's MCAP layout, written and read with ``mcap`` (no rclpy).

A bag is one ``.mcap`` file laid out as rosbag2's MCAP storage plugin (Jazzy)
writes it, so that ``ros2 bag info``/``ros2 bag play`` and Foxglove open it:

* the ``ros2`` profile; one schema per message type, named ``pkg/msg/Name``,
  encoding ``ros2msg``: the type's ``.msg`` text followed by every type it uses,
  each after a line of 80 ``=`` and ``MSG: pkg/msg/Name`` (rosbag2's
  ``docs/message_definition_encoding.md``);
* one channel per topic that had a message (as ``ros2 bag record`` leaves out
  topics that never had one), message encoding ``cdr``, with the metadata
  ``offered_qos_profiles`` (the publishers' QoS as rosbag2's YAML, version 9:
  policies by name) and ``topic_type_hash`` (RIHS01);
* messages as the CDR bytes the middleware delivered, log and publish time
  the receive time on the recorder's clock;
* a metadata record ``rosbag2`` with ``serialized_metadata``, the bag's metadata
  YAML (rosbag2_storage's ``BagMetadata``, version 9), written as Jazzy's
  sequential writer does: once when the bag is opened, with no messages yet, and
  again with the final counts when it is closed (the reader takes the last); and
  any other records the writer adds (the mission's own, ``pip_rover_mission``).

Why the schema text is assembled here: rosbag2 does it in C++
(``LocalMessageDefinitionSource``), which is not on the PyPI path, and the
Python libraries that write MCAP either take the text as given (``mcap``) or
generate ROS 1 text (rosbags' ``generate_msgdef`` without ``ros_version=2``).
The ``.msg`` files and the type hashes are the installed ones
(``share/<pkg>/msg/<Name>.msg`` and ``.json``), found through the ament index.
The messages themselves are never decoded or encoded here.
"""

from __future__ import annotations

import json
import re
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import IO, Any, Iterator, Mapping, Sequence

import yaml

#: rosbag2's delimiter between the definitions of a ``ros2msg`` schema.
DELIMITER = '=' * 80
#: The metadata record rosbag2 writes, and the distribution it names.
ROSBAG2_METADATA = 'rosbag2'
ROS_DISTRO = 'jazzy'
#: The version of rosbag2_storage's BagMetadata that Jazzy writes.
BAG_METADATA_VERSION = 9
PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                        'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
#: How often (wall time, steady clock) a writer hands what it holds to the file.
FLUSH_EVERY_S = 1.0
#: rmw's "infinite" duration, as rosbag2 writes it ({sec, nsec}).
INFINITE_NS = 9_223_372_036_854_775_807


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``'nav_msgs/msg/Odometry'`` (or ``'nav_msgs/Odometry'``) as (package, kind, name).

    Examples
    --------
    >>> split_type_name('nav_msgs/msg/Odometry')
    ('nav_msgs', 'msg', 'Odometry')
    >>> split_type_name('std_msgs/Header')
    ('std_msgs', 'msg', 'Header')
    """
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'expected a message type as pkg/msg/Name, found {type_name!r}')
    return parts[0], parts[1], parts[2]


def _interface_file(type_name: str, suffix: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    pkg, kind, name = split_type_name(type_name)
    try:
        share = Path(get_package_share_directory(pkg))
    except PackageNotFoundError:
        raise ValueError(f'message type {type_name}: package {pkg} is not installed '
                         '(source its workspace)') from None
    path = share / kind / f'{name}.{suffix}'
    if not path.is_file():
        raise ValueError(f'message type {type_name}: {path} not found')
    return path


def field_types(text: str, package: str) -> list[str]:
    """The message types a ``.msg`` text uses, as ``pkg/msg/Name``, in order, once each
    (primitive types, constants and bounds left out; an unqualified type is of
    ``package``, and ``Header`` is ``std_msgs``'s, as rosidl reads it).

    Examples
    --------
    >>> field_types('std_msgs/Header header\\nfloat64[] position\\nint8 A=1\\n'
    ...             'Point[<=3] points  # a comment\\n', 'geometry_msgs')
    ['std_msgs/msg/Header', 'geometry_msgs/msg/Point']
    """
    out: list[str] = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith('#'):
            continue
        base = re.sub(r'\[.*\]$', '', line.split()[0]).split('<=')[0]
        if base in PRIMITIVES:
            continue
        if '/' in base:
            pkg, _kind, name = split_type_name(base)
        else:
            pkg, name = ('std_msgs' if base == 'Header' else package), base
        full = f'{pkg}/msg/{name}'
        if full not in out:
            out.append(full)
    return out


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema of ``type_name``: its ``.msg`` text, then each type it uses
    (depth first, each once) after the delimiter and ``MSG: pkg/msg/Name``."""
    pkg, kind, name = split_type_name(type_name)
    top = f'{pkg}/{kind}/{name}'
    texts: dict[str, str] = {}

    def visit(t: str) -> None:
        if t in texts:
            return
        texts[t] = _interface_file(t, 'msg').read_text()
        for dep in field_types(texts[t], split_type_name(t)[0]):
            visit(dep)

    visit(top)
    parts = [texts.pop(top).rstrip('\n')]
    parts += [f'{DELIMITER}\nMSG: {t}\n{text.rstrip(chr(10))}' for t, text in texts.items()]
    return '\n'.join(parts) + '\n'


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The type's RIHS01 hash, as rosidl generated it into ``share/<pkg>/msg/<Name>.json``."""
    pkg, kind, name = split_type_name(type_name)
    description = json.loads(_interface_file(type_name, 'json').read_text())
    full = f'{pkg}/{kind}/{name}'
    for entry in description.get('type_hashes', []):
        if entry.get('type_name') == full:
            return str(entry['hash_string'])
    raise ValueError(f'message type {type_name}: no type hash in its type description')


@dataclass(frozen=True)
class QoS:
    """One endpoint's QoS, as plain values (rmw's policy names, durations in ns)."""

    reliability: str = 'reliable'            # 'reliable' | 'best_effort'
    durability: str = 'volatile'             # 'volatile' | 'transient_local'
    history: str = 'keep_last'               # 'keep_last' | 'keep_all'
    depth: int = 10
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def to_rosbag2(self) -> dict[str, Any]:
        def duration(ns: int) -> dict[str, int]:
            return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}
        return {'history': self.history, 'depth': self.depth, 'reliability': self.reliability,
                'durability': self.durability, 'deadline': duration(self.deadline_ns),
                'lifespan': duration(self.lifespan_ns), 'liveliness': self.liveliness,
                'liveliness_lease_duration': duration(self.liveliness_lease_duration_ns),
                'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions}


def offered_qos_profiles(offers: Sequence[QoS]) -> str:
    """The ``offered_qos_profiles`` of a channel: the publishers' QoS, rosbag2's YAML.

    Examples
    --------
    >>> yaml.safe_load(offered_qos_profiles([QoS(durability='transient_local', depth=1)]))[0][
    ...     'durability']
    'transient_local'
    """
    return yaml.safe_dump([q.to_rosbag2() for q in offers], sort_keys=False) if offers else ''


def adapt_request(offers: Sequence[QoS], depth: int = 1000) -> QoS:
    """What a recorder asks for to hear every publisher of a topic, as rosbag2 adapts it:
    reliable only if every publisher is, transient local (and so the latched messages)
    only if every publisher is.

    Examples
    --------
    >>> adapt_request([QoS(durability='transient_local'), QoS()]).durability
    'volatile'
    >>> adapt_request([QoS(durability='transient_local', depth=1)]).durability
    'transient_local'
    """
    reliable = bool(offers) and all(q.reliability == 'reliable' for q in offers)
    latched = bool(offers) and all(q.durability == 'transient_local' for q in offers)
    return QoS(reliability='reliable' if reliable else 'best_effort',
               durability='transient_local' if latched else 'volatile', depth=depth)


class BagWriteError(OSError):
    """The bag could not be written (a full disk, a lost mount): one line that says so.
    What was flushed before stays readable (:func:`salvage`)."""


class BagWriter:
    """An MCAP file in rosbag2's layout, written as messages come (zstd chunks, unless
    ``compressed`` is false: rosbag2's own default, 9 times larger here).

    ``add_topic`` once per topic, then ``write`` the raw CDR bytes; a topic's schema
    and channel are written with its first message, so a topic that never had one
    is not in the bag.  ``close`` writes the final ``rosbag2`` record and the
    summary that makes the file complete (indexes, statistics).  A closed writer
    refuses more messages.

    The data goes to disk as it comes: a chunk is closed and flushed to the file when
    it reaches ``chunk_size`` bytes or when ``flush_every_s`` of wall time (steady
    clock, :data:`FLUSH_EVERY_S` by default) have passed since the last flush, so a
    recorder that is killed loses at most that last second, and the file up to its last complete chunk stays readable
    (:func:`salvage`).  The file is not fsync'ed: a killed process loses nothing the
    kernel holds; a power cut may.  Any failure to write raises :class:`BagWriteError`,
    after which the writer refuses everything and ``close`` only closes the file.
    """

    def __init__(self, path: str | Path, *, compressed: bool = True,
                 chunk_size: int = 1 << 20, flush_every_s: float | None = None) -> None:
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] | None = open(self.path, 'wb')
        self.flush_every_s = FLUSH_EVERY_S if flush_every_s is None else flush_every_s
        self._flushed = time.monotonic()
        self.error: str | None = None           # why writing failed, once it has
        # Every CRC MCAP has: the chunks', the summary's and the data section's (off by
        # default in mcap-python), so that a reader can tell a damaged bag from a good one.
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=CompressionType.ZSTD if compressed
                              else CompressionType.NONE, enable_crcs=True, enable_data_crcs=True)
        self._writer.start(profile='ros2', library='pip_rover_sim.bag (mcap-python)')
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._offers: dict[str, tuple[QoS, ...]] = {}
        self.counts: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._write_rosbag2_metadata()

    def has_topic(self, topic: str) -> bool:
        return topic in self.types

    def add_topic(self, topic: str, type_name: str, offers: Sequence[QoS] = ()) -> None:
        """Topic ``topic`` of ``type_name``, with its publishers' QoS ``offers`` (its
        channel is written with its first message)."""
        self._open()
        if topic in self.types:
            raise ValueError(f'topic {topic} is in the bag already')
        pkg, kind, name = split_type_name(type_name)
        full = f'{pkg}/{kind}/{name}'
        message_definition(full)                  # an uninstalled type is refused now
        self._offers[topic] = tuple(offers)
        self.counts[topic] = 0
        self.types[topic] = full

    def _channel(self, topic: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            full = self.types[topic]
            if full not in self._schemas:
                self._schemas[full] = self._writer.register_schema(
                    full, 'ros2msg', message_definition(full).encode())
            channel = self._channels[topic] = self._writer.register_channel(
                topic, 'cdr', self._schemas[full],
                {'offered_qos_profiles': offered_qos_profiles(self._offers[topic]),
                 'topic_type_hash': type_hash(full)})
        return channel

    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        self._open()
        with self._writing():
            self._writer.add_message(self._channel(topic), log_time=log_time_ns, data=data,
                                     publish_time=log_time_ns)
            if time.monotonic() - self._flushed >= self.flush_every_s:
                self.flush()
        self.counts[topic] += 1
        if self._first_ns is None or log_time_ns < self._first_ns:
            self._first_ns = log_time_ns
        if self._last_ns is None or log_time_ns > self._last_ns:
            self._last_ns = log_time_ns

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the file."""
        self._open()
        with self._writing():
            self._writer.flush()
        self._flushed = time.monotonic()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._open()
        with self._writing():
            self._writer.add_metadata(name, dict(data))

    @contextmanager
    def _writing(self) -> Iterator[None]:
        """Any OSError of the file, as one :class:`BagWriteError` (and the writer stops)."""
        try:
            yield
        except BagWriteError:
            raise
        except OSError as exc:
            self.error = (f'cannot write {self.path}: {exc.strerror or exc}; it holds what '
                          'was flushed before')
            raise BagWriteError(self.error) from None

    def bag_metadata(self) -> dict[str, Any]:
        """The bag's metadata as rosbag2_storage's ``BagMetadata`` (version 9) encodes it:
        what Jazzy's writer puts in ``serialized_metadata``.  Before the first message the
        starting time is the largest one (as rosbag2's ``init_metadata`` sets it)."""
        start = INFINITE_NS if self._first_ns is None else self._first_ns
        duration = 0 if self._first_ns is None else self._last_ns - self._first_ns
        count = sum(self.counts[t] for t in self._channels)
        name = self.path.name
        topics = [{'topic_metadata': {
                       'name': t, 'type': self.types[t], 'serialization_format': 'cdr',
                       'offered_qos_profiles': [q.to_rosbag2() for q in self._offers[t]],
                       'type_description_hash': type_hash(self.types[t])},
                   'message_count': self.counts[t]} for t in self._channels]
        return {'version': BAG_METADATA_VERSION, 'storage_identifier': 'mcap',
                'duration': {'nanoseconds': duration},
                'starting_time': {'nanoseconds_since_epoch': start},
                'message_count': count, 'topics_with_message_count': topics,
                # rosbag2_compression's fields: MCAP's own chunk compression is not it.
                'compression_format': '', 'compression_mode': '',
                'relative_file_paths': [name],
                'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                           'duration': {'nanoseconds': duration}, 'message_count': count}],
                'custom_data': {}, 'ros_distro': ROS_DISTRO}

    def _write_rosbag2_metadata(self) -> None:
        self._writer.add_metadata(ROSBAG2_METADATA, {'serialized_metadata': yaml.safe_dump(
            self.bag_metadata(), sort_keys=False)})

    @property
    def closed(self) -> bool:
        return self._file is None

    def close(self) -> None:
        """Write the final ``rosbag2`` record and the summary, and close the file (once;
        later calls do nothing).  After a write error only the file is closed (what was
        flushed stays); a failure here raises :class:`BagWriteError`."""
        if self._file is None:
            return
        try:
            if self.error is None:
                with self._writing():
                    self._write_rosbag2_metadata()
                    self._writer.finish()
                    self._file.flush()
        finally:
            try:
                self._file.close()
            except OSError:
                pass              # its buffer could not be written: the error said so
            self._file = None

    def _open(self) -> None:
        if self.error is not None:
            raise BagWriteError(self.error)
        if self._file is None:
            raise ValueError(f'bag {self.path} is closed')

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class BagTopic:
    name: str
    type_name: str
    count: int
    offers: str                 # offered_qos_profiles, as written


def check_crcs(fh: IO[bytes]) -> None:
    """Read the whole bag once and check every CRC it carries: each chunk's, the data
    section's and the summary's (the footer's).  ValueError (one line: the bag is damaged,
    and near which byte) for a mismatch, or for anything that does not parse; a CRC
    written as 0 (an older writer) is not checked."""
    import struct
    import zlib

    from mcap.records import Footer
    from mcap.stream_reader import StreamReader
    name = getattr(fh, 'name', 'bag')
    fh.seek(0)
    footer = None
    try:
        for record in StreamReader(fh, validate_crcs=True, record_size_limit=1 << 30).records:
            if isinstance(record, Footer):
                footer = record
    except Exception as exc:  # noqa: BLE001 - any failure to parse is damage, said as such
        raise ValueError(f'{name} is damaged near byte {fh.tell()}: {type(exc).__name__}: '
                         f'{str(exc).splitlines()[0] if str(exc) else "unreadable"}') from None
    if footer is not None and footer.summary_crc != 0:
        fh.seek(0, 2)
        end = fh.tell()
        start = footer.summary_start or end - 8 - struct.calcsize('<BQQQI')
        fh.seek(start)
        covered = fh.read(end - 8 - 4 - start)
        if zlib.crc32(covered) != footer.summary_crc:
            raise ValueError(f'{name} is damaged: its summary (from byte {start}) fails its CRC')
    fh.seek(0)


def check_bag(path: str | Path) -> None:
    """A bag fit to read: complete (closed, with its summary) and undamaged (every CRC
    right, see :func:`check_crcs`); ValueError (one line) if not."""
    with open(path, 'rb') as fh:
        try:
            _reader(fh)
        except ValueError:
            raise
        except Exception as exc:  # noqa: BLE001 - a summary that does not parse is damage
            raise ValueError(f'{path} is damaged: its summary does not parse '
                             f'({type(exc).__name__})') from None
        check_crcs(fh)


def _reader(fh: IO[bytes]):
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    try:
        reader = make_reader(fh)
        summary = reader.get_summary()
    except (McapError, EOFError, ValueError) as exc:
        raise ValueError(f'{getattr(fh, "name", "bag")} is damaged or not a complete MCAP file '
                         f'({exc})') from None
    if summary is None:
        raise ValueError(f'{getattr(fh, "name", "bag")} has no summary: it was not closed '
                         '(the recorder was killed?)')
    return reader, summary


@dataclass
class Salvage:
    """What a bag that was not closed (or is damaged) still holds: every message of its
    complete, undamaged chunks, in the order written, and its metadata records (the
    last of each name)."""

    messages: list[tuple[str, str, bytes, int]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    intact_bytes: int = 0        # the bag up to the end of the last record read whole
    size: int = 0
    why: str = ''                # what ended the read ('' if the bag is complete)

    def lost(self, path: str | Path) -> str:
        """One line on what was read and what was lost."""
        if not self.why:
            return f'{path} is complete'
        last = max((m[3] for m in self.messages), default=None)
        upto = '' if last is None else f', log time up to {last / 1e9:.3f} s'
        return (f'{path} {self.why}: read {len(self.messages)} messages from its first '
                f'{self.intact_bytes} of {self.size} bytes{upto}; the rest is lost')


def salvage(path: str | Path) -> Salvage:
    """Read a bag front to back, CRCs checked, up to the first record that is cut short
    or damaged (as ``ros2 bag reindex`` would keep it: MCAP chunks are whole or not at
    all).  Never raises for a bad bag: :attr:`Salvage.why` says where it ended."""
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    out = Salvage(size=Path(path).stat().st_size)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with open(path, 'rb') as fh:
        try:
            for record in StreamReader(fh, validate_crcs=True, record_size_limit=1 << 30).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ''))
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, type_name = channels[record.channel_id]
                    out.messages.append((topic, type_name, record.data, record.log_time))
                elif isinstance(record, Metadata):
                    out.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    out.intact_bytes = out.size
                    return out
                out.intact_bytes = fh.tell()
        except Exception as exc:  # noqa: BLE001 - any failure to parse ends the salvage
            out.why = ('ends without its summary (it was not closed: the recorder was killed, '
                       'or its disk filled)' if fh.tell() >= out.size else
                       f'is damaged near byte {fh.tell()} ({type(exc).__name__})')
            return out
    out.why = 'ends without its summary'
    return out


def read_topics(path: str | Path) -> list[BagTopic]:
    """The bag's topics, with their types and message counts (from its summary)."""
    with open(path, 'rb') as fh:
        _, summary = _reader(fh)
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        return sorted((BagTopic(ch.topic, summary.schemas[ch.schema_id].name,
                                int(counts.get(cid, 0)), ch.metadata.get('offered_qos_profiles', ''))
                       for cid, ch in summary.channels.items()), key=lambda t: t.name)


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The bag's metadata records, by name."""
    with open(path, 'rb') as fh:
        reader, _summary = _reader(fh)
        return {m.name: dict(m.metadata) for m in reader.iter_metadata()}


def read_messages(path: str | Path, topics: Sequence[str] | None = None
                  ) -> Iterator[tuple[str, str, bytes, int]]:
    """Every message as (topic, type, CDR bytes, log time in ns), in the order written."""
    with open(path, 'rb') as fh:
        reader, _summary = _reader(fh)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
            yield channel.topic, schema.name, message.data, message.log_time
