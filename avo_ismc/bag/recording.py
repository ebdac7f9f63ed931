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
still readable (see :func:`recover_messages`). ``close()`` writes the bag's metadata twice, as
rosbag2 (Jazzy) does: as the MCAP metadata record ``rosbag2`` (key ``serialized_metadata``), and
as ``metadata.yaml``.

The metadata is rosbag2's version 9 (``rosbag2_storage/yaml.hpp`` and ``qos.cpp``, branch
jazzy): ``offered_qos_profiles`` is a YAML sequence of maps with string policies
(``keep_last``, ``reliable``, ``transient_local``, ``automatic``) in ``metadata.yaml``, and the
same sequence serialised as a YAML string in each channel's metadata; ``type_description_hash``
(the channel's ``topic_type_hash``) is the type's RIHS01 hash, read from the interface package's
``<Type>.json``; ``files``, ``custom_data`` and ``ros_distro: jazzy`` are there, and
``starting_time`` is the first message's.

What describes the run (the scenario, the nodes' parameters, the method, the package version)
goes into an MCAP metadata record named :data:`RUN_METADATA` (:meth:`BagWriter.add_metadata`),
written at once, before the first chunk, so a recovered file has it too.
"""

import json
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
#: the MCAP metadata record of the faults a run rehearsed (``events``, ``lost``: YAML)
FAULTS_METADATA = 'avo_ismc.faults'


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


def type_hash(type_name, share_dirs=None):
    """Return the RIHS01 hash of ``pkg/msg/Type`` from its ``<Type>.json``, or '' without one."""
    package, _, name = type_name.split('/')
    for share in share_dirs or interface_share_dirs():
        path = os.path.join(share, package, 'msg', name + '.json')
        try:
            with open(path, encoding='utf-8') as f:
                hashes = json.load(f).get('type_hashes', [])
        except (OSError, ValueError):
            continue
        for entry in hashes:
            if entry.get('type_name') == type_name:
                return str(entry.get('hash_string', ''))
    return ''


def qos_dict(reliable, transient_local, depth, history='keep_last'):
    """
    Return one offered QoS profile in rosbag2's version-9 form.

    Durations of 0 s are the RMW defaults (unspecified deadline, lifespan and lease).
    """
    zero = {'sec': 0, 'nsec': 0}
    return {'history': history, 'depth': int(depth),
            'reliability': 'reliable' if reliable else 'best_effort',
            'durability': 'transient_local' if transient_local else 'volatile',
            'deadline': dict(zero), 'lifespan': dict(zero), 'liveliness': 'automatic',
            'liveliness_lease_duration': dict(zero), 'avoid_ros_namespace_conventions': False}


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

    ``add_topic(name, type, offered_qos)`` once per topic (``offered_qos``: a list of
    :func:`qos_dict`), then ``write(topic, data, log_time_ns)`` with serialised CDR bytes;
    ``close()`` writes the ``rosbag2`` metadata record, finishes the MCAP summary and writes
    ``metadata.yaml``.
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

    def add_topic(self, topic, type_name, offered_qos=()):
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type``), offered with ``offered_qos``."""
        if topic in self._channels:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding='ros2msg',
                data=message_definition(type_name, self._share_dirs).encode())
        offered = [dict(q) for q in offered_qos]
        digest = type_hash(type_name, self._share_dirs)
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata={'offered_qos_profiles': yaml.safe_dump(offered, sort_keys=False)
                      if offered else '', 'topic_type_hash': digest})
        self._topics[topic] = (type_name, offered, digest)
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
        """Write the metadata record, finish the MCAP file, write ``metadata.yaml``; idempotent."""
        if self.closed:
            return
        self.closed = True
        info = bag_information([self.file_name], self._topics, self._counts, self._first,
                               self._last)
        self._writer.add_metadata(ROSBAG2_RECORD, {
            'serialized_metadata': yaml.safe_dump(info, sort_keys=False)})
        self._writer.finish()
        self._stream.close()
        write_metadata(self.path, info)


#: the MCAP metadata record that rosbag2's MCAP storage writes at close
ROSBAG2_RECORD = 'rosbag2'


def bag_information(files, topics, counts, first_ns, last_ns):
    """
    Return rosbag2's ``BagMetadata`` (version 9) as a mapping.

    ``topics``: ``{name: (type, offered QoS list, type hash)}``; ``counts``: messages per
    topic; ``first_ns`` and ``last_ns``: the first and the last message's log time.
    """
    start = int(first_ns or 0)
    duration = int((last_ns or start) - start)
    total = int(sum(counts.values()))
    return {
        'version': ROSBAG2_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': total,
        'topics_with_message_count': [
            {'topic_metadata': {'name': name, 'type': type_name,
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': list(qos),
                                'type_description_hash': digest},
             'message_count': int(counts.get(name, 0))}
            for name, (type_name, qos, digest) in topics.items()],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': list(files),
        'files': [{'path': f, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': total}
                  for f in files],
        'custom_data': {'recorder': 'avo_ismc', 'written_at_unix_s': str(int(time.time()))},
        'ros_distro': 'jazzy',
    }


def write_metadata(path, info):
    """Write the ``metadata.yaml`` of a bag directory from :func:`bag_information`."""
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


def _stream_records(mcap_path, raw=False):
    """
    Yield ``('message', (topic, schema, time, data))`` and ``('metadata', (name, dict))``.

    With ``raw``, yield the MCAP records themselves (Schema, Channel, Metadata, Message).
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    schemas, channels = {}, {}
    with open(mcap_path, 'rb') as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False)
        try:
            for record in reader.records:
                if raw:
                    if isinstance(record, (Schema, Channel, Metadata, Message)):
                        yield record
                elif isinstance(record, Schema):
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


def reindex(bag_dir):
    """
    Make a bag whose recorder was killed readable by every rosbag2 reader, as ``ros2 bag reindex``.

    The MCAP file without a summary is renamed ``<file>.truncated``, and its complete records
    (schemas, channels, metadata, the messages of every complete chunk) are written to a new,
    complete ``<file>`` with its ``rosbag2`` record, beside a new ``metadata.yaml``. Returns the
    number of messages kept. A bag that has its ``metadata.yaml`` is left as it is (returns
    None).
    """
    from mcap.records import Channel, Message, Metadata, Schema
    if os.path.isfile(os.path.join(bag_dir, 'metadata.yaml')):
        return None
    files = sorted(f for f in os.listdir(bag_dir) if f.endswith('.mcap'))
    if len(files) != 1:
        raise FileNotFoundError(f'{bag_dir}: expected one .mcap file, found {files}')
    path = os.path.join(bag_dir, files[0])
    old = path + '.truncated'
    os.replace(path, old)
    schemas, channels, topics, counts = {}, {}, {}, {}
    first = last = None
    with open(path, 'wb') as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile='ros2', library='avo_ismc reindex')
        for record in _stream_records(old, raw=True):
            if isinstance(record, Schema):
                schemas[record.id] = (writer.register_schema(
                    record.name, record.encoding, record.data), record.name)
            elif isinstance(record, Channel):
                new_id, type_name = schemas[record.schema_id]
                meta = dict(record.metadata)
                channels[record.id] = (writer.register_channel(
                    record.topic, record.message_encoding, new_id, meta), record.topic)
                qos = yaml.safe_load(meta.get('offered_qos_profiles') or '[]') or []
                topics[record.topic] = (type_name, qos, meta.get('topic_type_hash', ''))
                counts[record.topic] = 0
            elif isinstance(record, Metadata) and record.name != ROSBAG2_RECORD:
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Message) and record.channel_id in channels:
                new_id, topic = channels[record.channel_id]
                writer.add_message(new_id, record.log_time, record.data, record.publish_time,
                                   record.sequence)
                counts[topic] += 1
                first = record.log_time if first is None else min(first, record.log_time)
                last = record.log_time if last is None else max(last, record.log_time)
        info = bag_information([files[0]], topics, counts, first, last)
        writer.add_metadata(ROSBAG2_RECORD, {
            'serialized_metadata': yaml.safe_dump(info, sort_keys=False)})
        writer.finish()
    write_metadata(bag_dir, info)
    return sum(counts.values())


def main(argv=None):
    """``python -m avo_ismc.bag.recording reindex BAG_DIR``: see :func:`reindex`."""
    import argparse
    parser = argparse.ArgumentParser(prog='python -m avo_ismc.bag.recording')
    parser.add_argument('command', choices=['reindex'])
    parser.add_argument('bag', help='bag directory')
    args = parser.parse_args(argv)
    kept = reindex(args.bag)
    print(f'{args.bag}: ' + ('complete already (metadata.yaml present), left as it is'
                             if kept is None else f'{kept} messages reindexed'))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
