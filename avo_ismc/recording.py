"""
rosbag2-layout MCAP recording: a bag directory with ``metadata.yaml`` and one ``.mcap`` file.

No rclpy here: messages arrive already serialised (CDR, as received from DDS), with their log
time in integer nanoseconds. Schemas use the ``ros2msg`` encoding with the full dependency text,
built from the ``.msg`` files of the installed interface packages, in the format rosbag2 writes::

    <definition of the top-level type>
    ================================================================================
    MSG: std_msgs/Header
    <definition of std_msgs/Header>
    ...

The MCAP file is written in chunks (zstd) with a summary at the end. A chunk is complete on disk
once written, so if the recorder dies before ``close()`` the messages of every complete chunk are
still readable (see :func:`recover_messages`). ``close()`` also writes ``metadata.yaml``.

What describes the run (the scenario, the nodes' parameters, the method, the package version)
goes into an MCAP metadata record named :data:`RUN_METADATA` (:meth:`BagWriter.add_metadata`),
written at once, before the first chunk, so a recovered file has it too.
"""

import os
import re
import struct
import sys
import time

from mcap.writer import CompressionType, Writer
import yaml

PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
              'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
SEPARATOR = '=' * 80
ROSBAG2_VERSION = 9
RUN_METADATA = 'avo_ismc.run'


def interface_share_dirs():
    """Directories that may hold ``<package>/msg/<Type>.msg``, from AMENT_PREFIX_PATH and sys."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen, dirs = set(), []
    for prefix in prefixes:
        share = os.path.join(prefix, 'share')
        if share not in seen and os.path.isdir(share):
            seen.add(share)
            dirs.append(share)
    return dirs


def _msg_text(package, name, share_dirs):
    for share in share_dirs:
        path = os.path.join(share, package, 'msg', name + '.msg')
        if os.path.isfile(path):
            with open(path, encoding='utf-8') as f:
                return f.read()
    raise FileNotFoundError(f'no definition of {package}/msg/{name} in {share_dirs}')


def _dependencies(text, package):
    deps = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        field_type = line.split()[0]
        if '=' in line.split(None, 1)[-1] and field_type in PRIMITIVES:
            continue   # a constant
        base = re.sub(r'(\[.*\]|<=\d+)$', '', field_type)
        base = re.sub(r'<=\d+$', '', base)
        if base in PRIMITIVES:
            continue
        if base == 'Header':
            deps.append(('std_msgs', 'Header'))
        elif '/' in base:
            parts = base.split('/')
            deps.append((parts[0], parts[-1]))
        else:
            deps.append((package, base))
    return deps


def message_definition(type_name, share_dirs=None):
    """
    Return the full ros2msg definition text of ``type_name`` (``pkg/msg/Type``).

    Dependencies follow the top-level definition in depth-first order of first use, each once.
    """
    share_dirs = share_dirs or interface_share_dirs()
    package, _, name = type_name.split('/')
    top = _msg_text(package, name, share_dirs)
    parts, done = [top.rstrip('\n')], set()
    stack = list(reversed(_dependencies(top, package)))
    while stack:
        dep = stack.pop()
        if dep in done:
            continue
        done.add(dep)
        text = _msg_text(dep[0], dep[1], share_dirs)
        parts.append(f'{SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{text.rstrip(chr(10))}')
        stack.extend(reversed(_dependencies(text, dep[0])))
    return '\n'.join(parts) + '\n'


class BagWriter:
    """
    Write one rosbag2 bag directory (``metadata.yaml`` + ``<name>_0.mcap``).

    ``add_topic(name, type, qos_yaml)`` once per topic, then ``write(topic, data, log_time_ns)``
    with serialised CDR bytes; ``close()`` finishes the MCAP summary and writes the metadata.
    Use it as a context manager: the bag is closed however the block ends.
    """

    def __init__(self, path, chunk_size=256 * 1024):
        if os.path.exists(path):
            raise FileExistsError(f'bag directory {path} exists already')
        os.makedirs(path)
        self.path = path
        self.file_name = os.path.basename(os.path.normpath(path)) + '_0.mcap'
        self._stream = open(os.path.join(path, self.file_name), 'wb')
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile='ros2', library='avo_ismc')
        self._share_dirs = interface_share_dirs()
        self._schemas = {}
        self._channels = {}
        self._topics = {}
        self._counts = {}
        self._sequence = 0
        self._first = None
        self._last = None
        self.closed = False

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        self.close()
        return False

    def add_metadata(self, name, data):
        """Write an MCAP metadata record ``name`` of string keys and values."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._stream.flush()

    def add_topic(self, topic, type_name, offered_qos=''):
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type``)."""
        if topic in self._channels:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding='ros2msg',
                data=message_definition(type_name, self._share_dirs).encode())
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata={'offered_qos_profiles': offered_qos})
        self._topics[topic] = (type_name, offered_qos)
        self._counts[topic] = 0

    def write(self, topic, data, log_time_ns):
        """Append one serialised message with its log (and publish) time."""
        log_time_ns = int(log_time_ns)
        self._writer.add_message(channel_id=self._channels[topic], log_time=log_time_ns,
                                 data=bytes(data), publish_time=log_time_ns,
                                 sequence=self._sequence)
        self._sequence += 1
        self._counts[topic] += 1
        self._first = log_time_ns if self._first is None else min(self._first, log_time_ns)
        self._last = log_time_ns if self._last is None else max(self._last, log_time_ns)

    @property
    def message_count(self):
        """Messages written so far."""
        return sum(self._counts.values())

    def counts(self):
        """Messages written so far, per topic."""
        return dict(self._counts)

    def close(self):
        """Finish the MCAP file and write ``metadata.yaml``; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        self._stream.close()
        write_metadata(self.path, [self.file_name], self._topics, self._counts, self._first,
                       self._last)


def write_metadata(path, files, topics, counts, first_ns, last_ns):
    """Write the rosbag2 ``metadata.yaml`` of a bag directory."""
    start = int(first_ns or 0)
    duration = int((last_ns or start) - start)
    total = int(sum(counts.values()))
    info = {
        'version': ROSBAG2_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': total,
        'topics_with_message_count': [
            {'topic_metadata': {'name': name, 'type': type_name,
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': qos, 'type_description_hash': ''},
             'message_count': int(counts.get(name, 0))}
            for name, (type_name, qos) in topics.items()],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': list(files),
        'files': [{'path': f, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': total}
                  for f in files],
        'custom_data': {'recorder': 'avo_ismc', 'written_at_unix_s': str(int(time.time()))},
        'ros_distro': 'jazzy',
    }
    with open(os.path.join(path, 'metadata.yaml'), 'w', encoding='utf-8') as f:
        yaml.safe_dump({'rosbag2_bagfile_information': info}, f, sort_keys=False)


def recover_messages(mcap_path):
    """
    Yield ``(topic, schema_name, log_time_ns, data)`` from a possibly truncated MCAP file.

    For a file whose writer was killed: the summary is missing, so the file is read as a stream
    and reading stops at the first incomplete record. Every message of a complete chunk is
    returned.
    """
    for kind, record in _stream_records(mcap_path):
        if kind == 'message':
            yield record


def recover_metadata(mcap_path):
    """Return ``{name: {key: value}}`` of the metadata records of a possibly truncated file."""
    return dict(record for kind, record in _stream_records(mcap_path) if kind == 'metadata')


def _stream_records(mcap_path):
    """Yield ``('message', (topic, schema, time, data))`` and ``('metadata', (name, dict))``."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    schemas, channels = {}, {}
    with open(mcap_path, 'rb') as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ''))
                elif isinstance(record, Metadata):
                    yield 'metadata', (record.name, dict(record.metadata))
                elif isinstance(record, Message):
                    topic, schema = channels[record.channel_id]
                    yield 'message', (topic, schema, record.log_time, record.data)
        except (McapError, EOFError, ValueError, KeyError, struct.error):
            # the first incomplete record: what came before it is all there is
            return
