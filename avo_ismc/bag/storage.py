"""
Open any rosbag2 recording: its topics, its records, its messages in log-time order. No rclpy.

:func:`open_bag` takes what ``ros2 bag record`` leaves, or what another tool wrote:

* a bag directory with ``metadata.yaml``: MCAP (chunks uncompressed, lz4 or zstd) or sqlite3
  (``.db3``), in one file or split over several, rosbag2's metadata of version 1 to 9, with
  ``compression_mode`` none, ``message`` or ``file`` (zstd);
* a directory without ``metadata.yaml`` that holds ``.mcap`` or ``.db3`` files (what
  ``mcap``'s and ``mcap_ros2``'s writers make, or a copy of the files alone);
* one ``.mcap`` or ``.db3`` file.

The files are read through rosbags (``rosbags.rosbag2.Reader``), which reads all of these. A
bag whose recorder was killed (SIGKILL, a power cut) has no ``metadata.yaml`` and its MCAP file
no summary: such a file is read as a stream up to its last complete chunk, and
:attr:`Bag.notes` says so (``python -m avo_ismc.bag.recording reindex`` rewrites it whole). A
file that ``metadata.yaml`` lists but that is cut short or damaged is refused: its messages
cannot be trusted to be all there.

Everything that cannot be read is a :class:`BagError` whose message names the path and what is
wrong, never a traceback of the library underneath.

Messages come as ``(topic, log time [ns], CDR bytes)``; :meth:`Bag.decoder` gives a decoder of
a type from the bag's own message definitions (or rosbags' Jazzy types where the bag has
none), for the types the package does not read from the bytes itself
(:mod:`avo_ismc.ros.wire.cdr`). MCAP metadata records (the orchestrator's ``avo_ismc.run``)
are in :meth:`Bag.records`.
"""

from dataclasses import dataclass
import heapq
import os
import struct
from pathlib import Path
from typing import Dict, List, Tuple

from avo_ismc.bag.recording import recover_metadata, _stream_records
from avo_ismc.ros.wire.validation import Rejected

#: the suffixes of the storage files that rosbag2 writes
STORAGE_SUFFIXES = ('.mcap', '.db3')


class BagError(ValueError):
    """A recording that cannot be read as asked; the message names the path and why."""


@dataclass(frozen=True)
class TopicInfo:
    """One recorded topic: its name, type (``pkg/msg/Type``) and message count."""

    name: str
    type_name: str
    count: int


def _rosbags_error(exc):
    """Whether ``exc`` is one of the errors rosbags raises for a file it cannot read."""
    from rosbags.rosbag2 import ReaderError
    import sqlite3
    try:
        import apsw
        apsw_errors = (apsw.Error,)
    except ImportError:            # pragma: no cover (rosbags requires apsw)
        apsw_errors = ()
    return isinstance(exc, (ReaderError, OSError, KeyError, ValueError, sqlite3.Error)
                      + apsw_errors)


class _RosbagsSource:
    """The messages of one rosbags reader (a directory with metadata.yaml, or one file)."""

    def __init__(self, path):
        from rosbags.rosbag2 import Reader
        self.path = path
        self.reader = Reader(path)
        self.reader.open()
        self.connections = list(self.reader.connections)

    def topics(self):
        out = {}
        for c in self.connections:
            count = out[c.topic][1] if c.topic in out else 0
            out[c.topic] = (c.msgtype, count + c.msgcount)
        return out

    def definitions(self):
        from rosbags.interfaces import MessageDefinitionFormat
        return {c.msgtype: (c.msgdef.format, c.msgdef.data) for c in self.connections
                if c.msgdef.format != MessageDefinitionFormat.NONE}

    def messages(self, topics):
        wanted = [c for c in self.connections if topics is None or c.topic in topics]
        if not wanted:
            return
        for connection, log_ns, data in self.reader.messages(connections=wanted):
            yield connection.topic, log_ns, data

    def close(self):
        if self.reader.is_open:
            self.reader.close()


class _RecoveredSource:
    """An MCAP file without a summary (its writer was killed), read as a stream."""

    def __init__(self, path):
        self.path = path
        self._topics, self._definitions = {}, {}
        from mcap.records import Channel, Schema
        schemas = {}
        for record in _stream_records(str(path), raw=True):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                schema = schemas.get(record.schema_id)
                if schema is not None:
                    self._topics.setdefault(record.topic, [schema.name, 0])
                    if schema.encoding == 'ros2msg':
                        self._definitions[schema.name] = ('msg', schema.data.decode())

    def topics(self):
        counts = {}
        for topic, _schema, _t, _data in self._stream():
            counts[topic] = counts.get(topic, 0) + 1
        return {name: (type_name, counts.get(name, 0))
                for name, (type_name, _) in self._topics.items()}

    def definitions(self):
        from rosbags.interfaces import MessageDefinitionFormat
        return {name: (MessageDefinitionFormat.MSG, text)
                for name, (_kind, text) in self._definitions.items()}

    def _stream(self):
        for kind, record in _stream_records(str(self.path)):
            if kind == 'message':
                yield record

    def messages(self, topics):
        # in file order: the order the recorder wrote them, which readers of the stream keep
        for topic, _schema, log_ns, data in self._stream():
            if topics is None or topic in topics:
                yield topic, log_ns, data

    def close(self):
        pass


class Bag:
    """
    One opened recording; see the module docstring. Use it as a context manager.

    ``path``: what was opened; ``storage``: ``mcap`` or ``sqlite3``; ``files``: its storage
    files; ``topics``: ``{name: TopicInfo}``; ``notes``: what a reader should know (a recovered
    file). :meth:`messages` may be called several times (each call reads the files again).
    """

    def __init__(self, path, sources, storage, files, notes=()):
        self.path = str(path)
        self._sources = sources
        self.storage = storage
        self.files = list(files)
        self.notes = list(notes)
        topics = {}
        for source in sources:
            for name, (type_name, count) in source.topics().items():
                if name in topics and topics[name].type_name != type_name:
                    raise BagError(f'{self.path}: topic {name} is recorded with two types, '
                                   f'{topics[name].type_name} and {type_name}')
                previous = topics[name].count if name in topics else 0
                topics[name] = TopicInfo(name, type_name, previous + count)
        self.topics: Dict[str, TopicInfo] = topics
        self._decoders = {}
        self._typestore = None

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        self.close()
        return False

    def close(self):
        """Close every file."""
        for source in self._sources:
            source.close()

    def type_of(self, topic):
        """Return the type of ``topic`` (None when it is not recorded)."""
        info = self.topics.get(topic)
        return None if info is None else info.type_name

    def messages(self, topics=None):
        """
        Yield ``(topic, log time ns, CDR bytes)`` of the messages of ``topics`` (None: all).

        In log-time order across the files; a damaged file is a :class:`BagError`.
        """
        wanted = None if topics is None else set(topics)
        streams = [source.messages(wanted) for source in self._sources]
        merged = streams[0] if len(streams) == 1 else heapq.merge(
            *streams, key=lambda m: m[1])
        try:
            yield from merged
        except BagError:
            raise
        except Exception as exc:    # noqa: B902 (rosbags, apsw, zstd and lz4 raise their own)
            if not _rosbags_error(exc) and not type(exc).__module__.startswith(
                    ('rosbags', 'apsw', 'lz4', 'zstd', 'backports', 'compression')):
                raise
            raise BagError(f'{self.path}: cannot read its messages: {exc} (the file is cut '
                           'short or damaged)') from None

    def records(self):
        """Return ``{name: {key: value}}`` of the MCAP metadata records of its files."""
        out = {}
        for path in self.files:
            if path.endswith('.mcap'):
                for name, values in _mcap_metadata(path).items():
                    out.setdefault(name, values)
        return out

    def record(self, name):
        """Return the MCAP metadata record ``name`` (None without one)."""
        return self.records().get(name)

    def decoder(self, type_name):
        """
        Return ``decode(bytes) -> message`` of ``type_name``, from the bag's own definition.

        Raises :class:`BagError` when neither the bag nor rosbags knows the type; ``decode``
        raises :class:`~avo_ismc.ros.wire.validation.Rejected` (malformed) for bytes that are
        not a message of the type, as the nodes' checks refuse them.
        """
        found = self._decoders.get(type_name)
        if found is not None:
            return found
        store = self._types()
        if type_name not in store.fielddefs:
            raise BagError(f'{self.path}: no definition of {type_name} in the bag, and rosbags '
                           'does not know it')

        def decode(data, _store=store, _type=type_name):
            try:
                return _store.deserialize_cdr(data, _type)
            except Exception as exc:    # noqa: B902 (rosbags' serde raises several kinds)
                raise Rejected('malformed', 'cdr', f'not a {_type}: {exc}') from None

        self._decoders[type_name] = decode
        return decode

    def _types(self):
        if self._typestore is None:
            from rosbags.interfaces import MessageDefinitionFormat
            from rosbags.typesys import get_types_from_idl, get_types_from_msg
            from rosbags.typesys import get_typestore, Stores
            store = get_typestore(Stores.ROS2_JAZZY)
            types = {}
            for source in self._sources:
                for name, (fmt, text) in source.definitions().items():
                    if name in store.fielddefs or name in types:
                        continue
                    try:
                        if fmt == MessageDefinitionFormat.MSG:
                            types.update(get_types_from_msg(text, name))
                        else:
                            types.update(get_types_from_idl(text))
                    except Exception:   # noqa: B902,S112 (a definition rosbags cannot parse)
                        continue
            if types:
                store.register({k: v for k, v in types.items() if k not in store.fielddefs})
            self._typestore = store
        return self._typestore


_MAGIC = b'\x89MCAP0\r\n'
_FOOTER, _METADATA, _METADATA_INDEX, _SUMMARY_OFFSET = 0x02, 0x0C, 0x0D, 0x0E


def _mcap_metadata(path):
    """
    Return ``{name: {key: value}}`` of an MCAP file's metadata records.

    Through the summary's metadata index: only those records are read, not the chunk indexes
    (thousands in a long bag, tens of MB as the mcap library's objects). A file without a
    summary (its writer was killed) is read as a stream.
    """
    try:
        return _indexed_metadata(path)
    except (OSError, ValueError, struct.error):
        return recover_metadata(path)


def _read_string(data, pos):
    n = struct.unpack_from('<I', data, pos)[0]
    return data[pos + 4:pos + 4 + n].decode(), pos + 4 + n


def _indexed_metadata(path):
    with open(path, 'rb') as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(size - 8 - 29)
        footer = f.read(29 + 8)
        if footer[-8:] != _MAGIC or footer[0] != _FOOTER:
            raise ValueError('no footer')
        summary_start, offset_start = struct.unpack_from('<QQ', footer, 9)
        if not summary_start:
            return {}
        end = (offset_start or size - 8 - 29)
        f.seek(summary_start)
        summary = f.read(end - summary_start)
        offsets, pos = [], 0
        while pos + 9 <= len(summary):
            opcode, length = summary[pos], struct.unpack_from('<Q', summary, pos + 1)[0]
            if opcode == _METADATA_INDEX:
                offset, rec_len = struct.unpack_from('<QQ', summary, pos + 9)
                offsets.append((offset, rec_len))
            pos += 9 + length
        out = {}
        for offset, rec_len in offsets:
            f.seek(offset)
            record = f.read(rec_len)
            if len(record) < 9 or record[0] != _METADATA:
                raise ValueError('metadata index points at another record')
            name, at = _read_string(record, 9)
            count = struct.unpack_from('<I', record, at)[0]
            at, stop, values = at + 4, at + 4 + count, {}
            while at < stop:
                key, at = _read_string(record, at)
                values[key], at = _read_string(record, at)
            out.setdefault(name, values)
        return out


def _has_summary(path):
    """Whether an MCAP file ends with its footer's magic (its writer closed it)."""
    try:
        with open(path, 'rb') as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 16:
                return False
            f.seek(-8, os.SEEK_END)
            return f.read(8) == b'\x89MCAP0\r\n'
    except OSError:
        return False


def _storage_of(files):
    kinds = {os.path.splitext(f)[1] for f in files}
    return 'mcap' if kinds == {'.mcap'} else 'sqlite3' if kinds == {'.db3'} else 'mixed'


def _open_sources(paths, what):
    sources = []
    try:
        for path in paths:
            sources.append(_RosbagsSource(Path(path)))
    except Exception as exc:        # noqa: B902 (rosbags raises several kinds)
        for source in sources:
            source.close()
        if not _rosbags_error(exc):
            raise
        raise BagError(f'{what}: cannot read it as a rosbag2 recording: {exc}') from None
    return sources


def open_bag(path) -> Bag:
    """
    Open the recording at ``path`` (module docstring); :class:`BagError` if it cannot be read.

    Parameters
    ----------
    path : str or path-like
        A bag directory, or one ``.mcap`` or ``.db3`` file.

    Returns
    -------
    Bag
        The opened recording; close it (or use it in a ``with`` block).

    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise BagError(f'{path}: no such file or directory')
    if os.path.isfile(path):
        if not path.endswith(STORAGE_SUFFIXES):
            raise BagError(f'{path}: not a bag: a bag is a directory, or a .mcap or .db3 file')
        if path.endswith('.mcap') and not _has_summary(path):
            return _recovered(path, [path])
        return Bag(path, _open_sources([path], path), _storage_of([path]), [path])
    if os.path.isfile(os.path.join(path, 'metadata.yaml')):
        sources = _open_sources([path], path)
        storages = getattr(sources[0].reader.storage, 'storages', [])
        files = [os.fspath(s.path) for s in storages if hasattr(s, 'path')]
        if not files or not all(os.path.exists(f) for f in files):
            files = sorted(os.path.join(path, f) for f in os.listdir(path)
                           if f.endswith(STORAGE_SUFFIXES))
        return Bag(path, sources, _storage_of(files), files)
    files = sorted(os.path.join(path, f) for f in os.listdir(path)
                   if f.endswith(STORAGE_SUFFIXES))
    if not files:
        present = sorted(os.listdir(path))
        raise BagError(f'{path}: no bag here: neither metadata.yaml nor a .mcap or .db3 file'
                       + (f' (it holds {", ".join(present[:8])}'
                          + (', ...' if len(present) > 8 else '') + ')' if present
                          else ' (it is empty)'))
    cut = [f for f in files if f.endswith('.mcap') and not _has_summary(f)]
    if cut:
        if len(files) > 1:
            raise BagError(f'{path}: {os.path.basename(cut[0])} has no summary (its writer was '
                           'killed) and the directory holds other files: give the file itself')
        return _recovered(path, files)
    return Bag(path, _open_sources(files, path), _storage_of(files), files)


def _recovered(path, files):
    source = _RecoveredSource(files[0])
    if not source._topics:
        raise BagError(f'{path}: not a readable MCAP file (no complete schema or channel '
                       'record: cut short or not MCAP)')
    note = (f'{os.path.basename(files[0])} has no summary (its recorder was killed): read up to '
            'its last complete chunk; `python -m avo_ismc.bag.recording reindex` rewrites it '
            'whole')
    return Bag(path, [source], 'mcap', files, [note])


def topic_table(bag: Bag) -> List[Tuple[str, str, int]]:
    """Return ``[(name, type, count)]`` of a bag's topics, sorted by name."""
    return sorted((t.name, t.type_name, t.count) for t in bag.topics.values())
