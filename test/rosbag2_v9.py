"""
rosbag2's version-9 metadata rules, applied field by field, and the checks of a whole bag.

A port of the decoders of ``rosbag2_storage/include/rosbag2_storage/yaml.hpp`` and
``rosbag2_storage/src/rosbag2_storage/qos.cpp`` (branch jazzy), which is what ``ros2 bag info``
and ``ros2 bag play`` run on ``metadata.yaml`` and on the MCAP file's ``rosbag2`` record. It is
stricter than rosbags (which also accepts the version-8 forms): a node of the wrong YAML kind
fails as yaml-cpp's ``as<T>()`` does ("bad conversion"). Independent of the package's own code.
"""

import os

import yaml

# rmw's *_from_str (rmw/qos_string_conversions.c) know these names
HISTORY = {'system_default', 'keep_last', 'keep_all'}
RELIABILITY = {'system_default', 'reliable', 'best_effort', 'best_available'}
DURABILITY = {'system_default', 'transient_local', 'volatile', 'best_available'}
LIVELINESS = {'system_default', 'automatic', 'manual_by_topic', 'best_available'}
HISTORY_INTS = range(0, 4)          # RMW_QOS_POLICY_HISTORY_SYSTEM_DEFAULT .. UNKNOWN


class BadConversion(AssertionError):
    """What yaml-cpp raises as YAML::TypedBadConversion; says where."""


def _scalar(node, where):
    if isinstance(node, (dict, list)) or node is None:
        raise BadConversion(f'{where}: not a scalar ({type(node).__name__})')
    return node


def as_string(node, where):
    """``node.as<std::string>()``: any scalar (yaml-cpp reads every scalar as text)."""
    return str(_scalar(node, where))


def as_int(node, where, unsigned=False):
    """``node.as<int>()`` / ``as<uint64_t>()``: an integer scalar."""
    value = _scalar(node, where)
    if isinstance(value, bool) or not isinstance(value, int):
        raise BadConversion(f'{where}: not an integer ({value!r})')
    if unsigned and value < 0:
        raise BadConversion(f'{where}: negative for an unsigned integer ({value})')
    return value


def as_bool(node, where):
    """``node.as<bool>()``."""
    value = _scalar(node, where)
    if not isinstance(value, bool):
        raise BadConversion(f'{where}: not a bool ({value!r})')
    return value


def field(node, key, where):
    """``node[key]``: a map's member (yaml-cpp gives a null node for a missing key)."""
    if not isinstance(node, dict):
        raise BadConversion(f'{where}: not a map')
    return node.get(key)


def decode_time(node, where):
    """convert<rmw_time_t>::decode: ``sec`` and ``nsec`` as uint64."""
    return (as_int(field(node, 'sec', where), f'{where}.sec', True),
            as_int(field(node, 'nsec', where), f'{where}.nsec', True))


def decode_policy(node, names, where):
    """rmw_qos_*_policy_from_str: a string that rmw knows."""
    text = as_string(node, where)
    if text not in names:
        raise BadConversion(f'{where}: {text!r} is not one of {sorted(names)}')
    return text


def decode_qos(node, where):
    """convert<rclcpp::QoS>::decode, with its auto-detection of the version-8 integer form."""
    history = field(node, 'history', where)
    if isinstance(history, int) and not isinstance(history, bool) and history in HISTORY_INTS:
        raise BadConversion(f'{where}.history: integer {history}: the version-8 form, in a '
                            'version-9 bag')
    out = {'history': decode_policy(history, HISTORY, f'{where}.history'),
           'reliability': decode_policy(field(node, 'reliability', where), RELIABILITY,
                                        f'{where}.reliability'),
           'durability': decode_policy(field(node, 'durability', where), DURABILITY,
                                       f'{where}.durability'),
           'liveliness': decode_policy(field(node, 'liveliness', where), LIVELINESS,
                                       f'{where}.liveliness')}
    if out['history'] == 'keep_last':
        out['depth'] = as_int(field(node, 'depth', where), f'{where}.depth')
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        out[key] = decode_time(field(node, key, where), f'{where}.{key}')
    out['avoid_ros_namespace_conventions'] = as_bool(
        field(node, 'avoid_ros_namespace_conventions', where),
        f'{where}.avoid_ros_namespace_conventions')
    return out


def decode_qos_vector(node, where):
    """convert<std::vector<rclcpp::QoS>>::decode: false (bad conversion) unless a sequence."""
    if not isinstance(node, list):
        raise BadConversion(f'{where}: not a sequence ({type(node).__name__}): version 9 wants '
                            'a YAML sequence of QoS maps')
    return [decode_qos(q, f'{where}[{i}]') for i, q in enumerate(node)]


def decode_metadata(node):
    """convert<rosbag2_storage::BagMetadata>::decode for a version-9 bag; returns a summary."""
    where = 'rosbag2_bagfile_information'
    version = as_int(field(node, 'version', where), 'version')
    if version != 9:
        raise BadConversion(f'version {version}, not 9')
    out = {'version': version,
           'storage_identifier': as_string(field(node, 'storage_identifier', where),
                                           'storage_identifier'),
           'duration': as_int(field(field(node, 'duration', where), 'nanoseconds', 'duration'),
                              'duration.nanoseconds', True),
           'starting_time': as_int(field(field(node, 'starting_time', where),
                                         'nanoseconds_since_epoch', 'starting_time'),
                                   'starting_time.nanoseconds_since_epoch', True),
           'message_count': as_int(field(node, 'message_count', where), 'message_count', True)}
    topics = field(node, 'topics_with_message_count', where)
    if not isinstance(topics, list):
        raise BadConversion('topics_with_message_count: not a sequence')
    out['topics'] = {}
    for i, info in enumerate(topics):
        w = f'topics_with_message_count[{i}]'
        meta = field(info, 'topic_metadata', w)
        name = as_string(field(meta, 'name', w), f'{w}.name')
        out['topics'][name] = {
            'type': as_string(field(meta, 'type', w), f'{w}.type'),
            'serialization_format': as_string(field(meta, 'serialization_format', w),
                                              f'{w}.serialization_format'),
            'offered_qos_profiles': decode_qos_vector(field(meta, 'offered_qos_profiles', w),
                                                      f'{w}.offered_qos_profiles'),
            'type_description_hash': as_string(field(meta, 'type_description_hash', w),
                                               f'{w}.type_description_hash'),
            'message_count': as_int(field(info, 'message_count', w), f'{w}.message_count',
                                    True)}
    paths = field(node, 'relative_file_paths', where)
    if not isinstance(paths, list):
        raise BadConversion('relative_file_paths: not a sequence')
    out['relative_file_paths'] = [as_string(p, 'relative_file_paths[]') for p in paths]
    for key in ('compression_format', 'compression_mode'):
        out[key] = as_string(field(node, key, where), key)
    files = field(node, 'files', where)
    if not isinstance(files, list):
        raise BadConversion('files: not a sequence')
    out['files'] = [{
        'path': as_string(field(f, 'path', 'files[]'), 'files[].path'),
        'starting_time': as_int(field(field(f, 'starting_time', 'files[]'),
                                      'nanoseconds_since_epoch', 'files[]'),
                                'files[].starting_time', True),
        'duration': as_int(field(field(f, 'duration', 'files[]'), 'nanoseconds', 'files[]'),
                           'files[].duration', True),
        'message_count': as_int(field(f, 'message_count', 'files[]'), 'files[].message_count',
                                True)} for f in files]
    custom = field(node, 'custom_data', where)
    if custom is not None and not isinstance(custom, dict):
        raise BadConversion('custom_data: not a map')
    out['custom_data'] = {as_string(k, 'custom_data key'): as_string(v, 'custom_data value')
                          for k, v in (custom or {}).items()}
    out['ros_distro'] = as_string(field(node, 'ros_distro', where), 'ros_distro')
    return out


def read_metadata_yaml(bag_dir):
    """Decode a bag's ``metadata.yaml`` as rosbag2 (Jazzy) does."""
    with open(os.path.join(bag_dir, 'metadata.yaml'), encoding='utf-8') as f:
        return decode_metadata(yaml.safe_load(f)['rosbag2_bagfile_information'])


def read_mcap_metadata(mcap_path):
    """
    Decode what rosbag2's MCAP storage reads: the ``rosbag2`` record and each channel's QoS.

    Returns ``(decoded serialized_metadata, {topic: (decoded QoS list, topic_type_hash)})``.
    """
    from mcap.reader import make_reader
    with open(mcap_path, 'rb') as f:
        reader = make_reader(f)
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        if len(records) != 1:
            raise BadConversion(f'{len(records)} rosbag2 metadata records, not 1')
        serialized = records[0].metadata['serialized_metadata']
        meta = decode_metadata(yaml.safe_load(serialized))
        channels = {}
        for channel in reader.get_summary().channels.values():
            text = channel.metadata['offered_qos_profiles']
            channels[channel.topic] = (decode_qos_vector(yaml.safe_load(text) if text else [],
                                                         f'{channel.topic} channel'),
                                       channel.metadata.get('topic_type_hash', ''))
    return meta, channels


def check_bag(bag_dir):
    """
    Check a bag as ``ros2 bag info`` would open it, and read every message with two readers.

    ``metadata.yaml`` and the ``rosbag2`` record decode under the version-9 rules and agree;
    every channel's QoS decodes; rosbags and mcap_ros2 read every message, and the counts per
    topic are those of the metadata; ``starting_time`` is the first message's log time.
    Returns the decoded metadata.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    import pathlib
    meta = read_metadata_yaml(bag_dir)
    assert meta['storage_identifier'] == 'mcap' and meta['ros_distro'] == 'jazzy'
    assert meta['relative_file_paths'] == [f['path'] for f in meta['files']]
    path = os.path.join(bag_dir, meta['relative_file_paths'][0])
    record, channels = read_mcap_metadata(path)
    assert record['topics'] == meta['topics']
    assert set(channels) == set(meta['topics'])
    for topic, (qos, digest) in channels.items():
        assert qos == meta['topics'][topic]['offered_qos_profiles'], topic
        assert digest == meta['topics'][topic]['type_description_hash'], topic
        assert digest.startswith('RIHS01_') and len(digest) == 7 + 64, (topic, digest)
    by_mcap, first = {}, None
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, _decoded in reader.iter_decoded_messages():
            by_mcap[channel.topic] = by_mcap.get(channel.topic, 0) + 1
            first = message.log_time if first is None else min(first, message.log_time)
    by_rosbags = {}
    with AnyReader([pathlib.Path(bag_dir)],
                   default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            by_rosbags[conn.topic] = by_rosbags.get(conn.topic, 0) + 1
    counts = {t: m['message_count'] for t, m in meta['topics'].items() if m['message_count']}
    assert by_mcap == by_rosbags == counts
    assert meta['message_count'] == sum(counts.values())
    assert meta['starting_time'] == first
    return meta
