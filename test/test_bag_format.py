"""
The bag format, without DDS: rosbag2's version 9, as rosbags' own version-9 writer makes it.

The orchestrated bags (lockstep, realtime, several vehicles, recovered after SIGKILL) go through
the same :func:`rosbag2_v9.check_bag` in the tests that record them.
"""

import os
import shutil
import subprocess
import sys

from mcap.reader import make_reader
import pytest
from rclpy.serialization import serialize_message
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
import yaml

from avo_ismc.bag.recording import BagWriter, qos_dict, reindex, type_hash
from ros_helpers import messages_in_complete_chunks, repo_env
import rosbag2_v9
import messages

TOPICS = (('/odom', 'nav_msgs/msg/Odometry', True, True, 50),
          ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', True, False, 10),
          ('/goal_pose', 'geometry_msgs/msg/PoseStamped', True, False, 10))
START_NS = 1_000_000_000


def _write_ours(path, close=True):
    w = BagWriter(str(path), chunk_size=1024)
    for name, type_name, reliable, latched, depth in TOPICS:
        w.add_topic(name, type_name, [qos_dict(reliable, latched, depth)])
    for k in range(40):
        t = START_NS + k * 10_000_000
        w.write('/odom', serialize_message(messages.odometry(t, [k, 0, 0], [1, 0, 0])), t)
    if close:
        w.close()
    return w


def _write_rosbags(path):
    zero = QosTime(0, 0)
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for name, type_name, reliable, latched, depth in TOPICS:
            qos = Qos(QosHistory.KEEP_LAST, depth,
                      QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
                      QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
                      zero, zero, QosLiveliness.AUTOMATIC, zero, False)
            conns[name] = w.add_connection(name, type_name, typestore=store,
                                           rihs01=type_hash(type_name),
                                           offered_qos_profiles=[qos])
        for k in range(40):
            t = START_NS + k * 10_000_000
            w.write(conns['/odom'], t,
                    serialize_message(messages.odometry(t, [k, 0, 0], [1, 0, 0])))


def _shape(node):
    """The structure of a YAML document: map keys and value kinds, recursively."""
    if isinstance(node, dict):
        return {k: _shape(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_shape(node[0])] if node else []
    return type(node).__name__


def _metadata(bag):
    with open(os.path.join(bag, 'metadata.yaml'), encoding='utf-8') as f:
        return yaml.safe_load(f)['rosbag2_bagfile_information']


def test_metadata_has_the_structure_of_rosbags_version_9_writer(tmp_path):
    ours, theirs = tmp_path / 'ours', tmp_path / 'theirs'
    _write_ours(ours)
    _write_rosbags(theirs)
    mine, other = _metadata(ours), _metadata(theirs)
    # rosbags leaves custom_data empty (null); ours is a map of strings, which rosbag2 reads
    assert isinstance(mine.pop('custom_data'), dict) and other.pop('custom_data') is None
    assert _shape(mine) == _shape(other)
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in mine['topics_with_message_count']}
    expected = {t['topic_metadata']['name']: t['topic_metadata']
                for t in other['topics_with_message_count']}
    assert topics == expected           # QoS as maps of strings, and the type hashes
    assert topics['/odom']['offered_qos_profiles'][0]['durability'] == 'transient_local'
    for key in ('version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
                'compression_format', 'compression_mode'):
        assert mine[key] == other[key], key
    assert mine['starting_time']['nanoseconds_since_epoch'] == START_NS
    assert mine['ros_distro'] == 'jazzy'


def test_mcap_carries_the_rosbag2_record_and_channel_qos_as_rosbags_writes_them(tmp_path):
    ours, theirs = tmp_path / 'ours', tmp_path / 'theirs'
    _write_ours(ours)
    _write_rosbags(theirs)

    def records(bag):
        path = next(p for p in bag.iterdir() if p.suffix == '.mcap')
        with open(path, 'rb') as f:
            reader = make_reader(f)
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
            channels = {c.topic: c.metadata for c in reader.get_summary().channels.values()}
        return meta, channels
    (mine, my_channels), (other, their_channels) = records(ours), records(theirs)
    serialized = yaml.safe_load(mine['rosbag2']['serialized_metadata'])
    reference = yaml.safe_load(other['rosbag2']['serialized_metadata'])
    serialized.pop('custom_data')
    reference.pop('custom_data')
    assert _shape(serialized) == _shape(reference)
    for topic, meta in their_channels.items():
        assert yaml.safe_load(my_channels[topic]['offered_qos_profiles']) == \
            yaml.safe_load(meta['offered_qos_profiles'])
        assert my_channels[topic]['topic_type_hash'] == type_hash(
            dict((n, t) for n, t, *_ in TOPICS)[topic])


def test_both_bags_decode_under_rosbag2s_version_9_rules(tmp_path):
    for name, write in (('ours', _write_ours), ('theirs', _write_rosbags)):
        write(tmp_path / name)
    meta = rosbag2_v9.check_bag(str(tmp_path / 'ours'))
    assert meta['topics']['/odom']['message_count'] == 40
    theirs = rosbag2_v9.read_metadata_yaml(str(tmp_path / 'theirs'))
    assert theirs['topics'] == meta['topics']


def test_the_version_9_rules_refuse_the_version_8_form(tmp_path):
    """What the bags of an earlier avo_ismc had: version 9, with the QoS as a YAML string."""
    _write_ours(tmp_path / 'bag')
    path = tmp_path / 'bag' / 'metadata.yaml'
    content = yaml.safe_load(path.read_text())
    topic = content['rosbag2_bagfile_information']['topics_with_message_count'][0]
    old = [{'history': 1, 'depth': 50, 'reliability': 1, 'durability': 1,
            'deadline': {'sec': 0, 'nsec': 0}, 'lifespan': {'sec': 0, 'nsec': 0},
            'liveliness': 1, 'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
            'avoid_ros_namespace_conventions': False}]
    topic['topic_metadata']['offered_qos_profiles'] = yaml.safe_dump(old)
    path.write_text(yaml.safe_dump(content))
    with pytest.raises(rosbag2_v9.BadConversion, match='not a sequence'):
        rosbag2_v9.read_metadata_yaml(str(tmp_path / 'bag'))
    topic['topic_metadata']['offered_qos_profiles'] = old
    path.write_text(yaml.safe_dump(content))
    with pytest.raises(rosbag2_v9.BadConversion, match='version-8 form'):
        rosbag2_v9.read_metadata_yaml(str(tmp_path / 'bag'))


def test_a_bag_cut_off_without_its_summary_is_reindexed_into_a_complete_one(tmp_path):
    bag = tmp_path / 'bag'
    w = _write_ours(bag, close=False)
    w._stream.flush()                    # the complete chunks (1 kB each) are on disk
    cut = tmp_path / 'cut'
    shutil.copytree(bag, cut)            # as a SIGKILL leaves it: no summary, no metadata.yaml
    w.close()
    assert not (cut / 'metadata.yaml').exists()
    # the documented command (docs/interface.md), on the cut bag: it keeps every message of
    # every complete chunk, as an MCAP walk by hand counts them, and no other
    (mcap_file,) = cut.glob('*.mcap')
    expected, chunks = messages_in_complete_chunks(mcap_file)
    assert chunks >= 2 and 0 < expected < 40
    proc = subprocess.run([sys.executable, '-m', 'avo_ismc.bag.recording', 'reindex', str(cut)],
                          env=repo_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f'{expected} messages reindexed' in proc.stdout, proc.stdout
    meta = rosbag2_v9.check_bag(str(cut))
    assert meta['topics']['/odom']['message_count'] == expected
    assert reindex(str(cut)) is None        # complete now: left alone
    assert (cut / 'bag_0.mcap.truncated').exists()
