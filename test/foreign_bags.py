"""
Bags that the package's recorder did not write: a run's topics written again by other tools.

What ``ros2 bag record`` leaves is the same messages without the orchestrator's run record,
``scenario.yaml`` or ``run_params.yaml``. These helpers write a run's messages again with
rosbags' own rosbag2 writer (version 9; MCAP with zstd chunks, or sqlite3; in one file or split
over two) and with ``mcap_ros2``'s writer (lz4 chunks, no ``metadata.yaml``), and make the
foreign layouts a tracker publishes.
"""

import os
from pathlib import Path

import yaml

import tracker_clouds

#: the topics of the issue's probe: what a user records of a vehicle that flies guidance_node
FLIGHT_TOPICS = ('/odom', '/obstacles/cloud', '/cmd_vel', '/cmd_accel', '/wrench')


def rewrite_with_rosbags(src, dst, topics=None, storage='mcap', split_at=None, rename=None,
                         transform=None, copies=None, extra=()):
    """
    Write ``src``'s messages of ``topics`` (None: all) again with rosbags' Writer, version 9.

    ``storage``: ``mcap`` (zstd chunks) or ``sqlite3``. ``split_at``: a log time [ns] from which
    the messages go into a second file of the same bag (rosbag2's split). ``rename``: ``{old:
    new}`` topic names; ``transform(topic, type, data) -> (type, data)`` rewrites a message
    (data None drops it; called with data None once per topic for its type). ``copies``:
    ``{topic: [(another name, transform)]}`` writes a topic a second time under another name.
    ``extra``: ``[(topic, type, [(log time, data)])]`` more messages.
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    rename = rename or {}
    with Reader(Path(src)) as reader:
        wanted = [c for c in reader.connections if topics is None or c.topic in topics]
        parts = [Path(dst) if split_at is None else Path(str(dst) + '.part0')]
        if split_at is not None:
            parts.append(Path(str(dst) + '.part1'))
        writers = []
        for part in parts:
            writer = Writer(part, version=9, storage_plugin=plugin)
            if storage == 'mcap':
                writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            writer.open()
            writers.append(writer)
        conns = [{} for _ in writers]
        copies = copies or {}
        for c in wanted:
            for writer, table in zip(writers, conns):
                msgtype = c.msgtype if transform is None else transform(c.topic, c.msgtype,
                                                                        None)[0]
                table[c.id] = writer.add_connection(
                    rename.get(c.topic, c.topic), msgtype, typestore=store,
                    offered_qos_profiles=c.ext.offered_qos_profiles)
                for k, (name, _fn) in enumerate(copies.get(c.topic, ())):
                    table[(c.id, k)] = writer.add_connection(
                        name, c.msgtype, typestore=store,
                        offered_qos_profiles=c.ext.offered_qos_profiles)
        for writer, table in zip(writers, conns):
            for topic, msgtype, _messages in extra:
                table[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for c, log_ns, data in reader.messages(connections=wanted):
            i = 0 if split_at is None or log_ns < split_at else 1
            for k, (_name, fn) in enumerate(copies.get(c.topic, ())):
                writers[i].write(conns[i][(c.id, k)], log_ns, fn(data))
            if transform is not None:
                _type, data = transform(c.topic, c.msgtype, data)
                if data is None:
                    continue
            writers[i].write(conns[i][c.id], log_ns, data)
        for topic, _msgtype, messages in extra:
            for log_ns, data in messages:
                i = 0 if split_at is None or log_ns < split_at else 1
                writers[i].write(conns[i][topic], log_ns, data)
        for writer in writers:
            writer.close()
    if split_at is not None:
        _join_split(parts, Path(dst))
    return str(dst)


def _join_split(parts, dst):
    """Make one bag of two: both files in ``dst``, one metadata.yaml listing both in order."""
    dst.mkdir()
    infos = []
    for i, part in enumerate(parts):
        meta = yaml.safe_load((part / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        (name,) = meta['relative_file_paths']
        new = f'{dst.name}_{i}{os.path.splitext(name)[1]}'
        os.replace(part / name, dst / new)
        meta['relative_file_paths'] = [new]
        for f in meta.get('files', []):
            f['path'] = new
        infos.append(meta)
        for left in part.iterdir():
            left.unlink()
        part.rmdir()
    first, second = infos
    joined = dict(first)
    joined['relative_file_paths'] = first['relative_file_paths'] + second['relative_file_paths']
    joined['files'] = first.get('files', []) + second.get('files', [])
    joined['message_count'] = first['message_count'] + second['message_count']
    counts = {t['topic_metadata']['name']: t for t in first['topics_with_message_count']}
    for t in second['topics_with_message_count']:
        counts[t['topic_metadata']['name']]['message_count'] += t['message_count']
    joined['topics_with_message_count'] = list(counts.values())
    start = first['starting_time']['nanoseconds_since_epoch']
    end = (second['starting_time']['nanoseconds_since_epoch']
           + second['duration']['nanoseconds'])
    joined['duration'] = {'nanoseconds': end - start}
    (dst / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': joined},
                                                      sort_keys=False))


def rewrite_with_mcap_ros2(src, dst_file, topics=None):
    """
    Write ``src``'s messages of ``topics`` again with ``mcap_ros2``'s writer: lz4 chunks.

    Decoded with ``mcap_ros2``'s decoder and encoded again by its writer; one ``.mcap`` file, no
    ``metadata.yaml`` (what Foxglove and the mcap tools make).
    """
    from mcap.reader import make_reader
    from mcap.writer import CompressionType
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer
    os.makedirs(os.path.dirname(dst_file), exist_ok=True)
    schemas = {}
    with open(dst_file, 'wb') as out:
        writer = Writer(out, compression=CompressionType.LZ4, chunk_size=256 * 1024)
        for mcap in sorted(Path(src).glob('*.mcap')):
            with open(mcap, 'rb') as f:
                reader = make_reader(f, decoder_factories=[DecoderFactory()])
                for schema, channel, message, decoded in reader.iter_decoded_messages(
                        log_time_order=True):
                    if topics is not None and channel.topic not in topics:
                        continue
                    if schema.name not in schemas:
                        schemas[schema.name] = writer.register_msgdef(schema.name,
                                                                      schema.data.decode())
                    writer.write_message(channel.topic, schemas[schema.name], decoded,
                                         log_time=message.log_time,
                                         publish_time=message.publish_time)
        writer.finish()
    return dst_file


def rewrite_unchunked(src, dst_file, topics=None):
    """
    Write ``src``'s messages of ``topics`` again with ``mcap``'s writer, unchunked, uncompressed.

    What ``ros2 bag record --storage-preset-profile fastwrite`` leaves: the messages in the data
    section, no chunks and no message index, in log-time order; one ``.mcap`` file.
    """
    from mcap.writer import CompressionType, IndexType, Writer
    from rosbags.rosbag2 import Reader
    os.makedirs(os.path.dirname(dst_file), exist_ok=True)
    with Reader(Path(src)) as reader, open(dst_file, 'wb') as out:
        writer = Writer(out, compression=CompressionType.NONE, use_chunking=False,
                        index_types=IndexType.NONE)
        writer.start(profile='ros2', library='fastwrite-like')
        wanted = [c for c in reader.connections if topics is None or c.topic in topics]
        channels = {}
        for c in wanted:
            schema = writer.register_schema(c.msgtype, 'ros2msg', c.msgdef.data.encode())
            channels[c.id] = writer.register_channel(c.topic, 'cdr', schema)
        for c, log_ns, data in reader.messages(connections=wanted):
            writer.add_message(channels[c.id], log_ns, data, log_ns)
        writer.finish()
    return dst_file


def tracker_cloud_cdr(t_ns, position, velocity=None, radius=None, ids=None, float32=True,
                      bigendian=False, frame='world', reorder=False, pad=0):
    """
    Return the CDR bytes of a tracker's PointCloud2, in a layout the cloud reader accepts.

    float32 or float64 ``x y z`` (and optional ``vx vy vz``, ``radius``, ``id``), in another
    order than the package's (``reorder``), padded, either byte order.
    """
    from rclpy.serialization import serialize_message
    kind, size = ('f4', 4) if float32 else ('f8', 8)
    names = ['x', 'y', 'z']
    if velocity is not None:
        names += ['vx', 'vy', 'vz']
    if radius is not None:
        names += ['radius']
    if reorder:
        names = names[::-1]
    layout = [(name, pad + size * k, kind) for k, name in enumerate(names)]
    offset = pad + size * len(names)
    if ids is not None:
        layout.append(('id', offset, 'u4'))
        offset += 4
    msg = tracker_clouds.cloud(layout, offset + pad, position, velocity, ids, radius,
                               bigendian, frame)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    return serialize_message(msg)
