"""What the recorder records and how it accounts for it, without ROS."""
from __future__ import annotations

import struct

import pytest

from tdrive_control.health import ERROR, OK, WARN
from tdrive_control.interfaces import SENSORS_TOPIC, TOPIC_TYPES
from tdrive_control.parameters import ParameterError
from tdrive_sim.bag_writer import RecorderError
from tdrive_sim.recording import (NamesDeclaration, TopicState, build_recorder_params, format_summary, header_stamp_ns,
                                  loss, lost_total, message_class, parse_topics, recorder_declarations,
                                  recorder_health)


def test_known_topics_need_no_type_and_others_name_theirs():
    assert parse_topics(['tdrive/sensors', '/clock']) == {'tdrive/sensors': TOPIC_TYPES[SENSORS_TOPIC],
                                                          '/clock': 'rosgraph_msgs/msg/Clock'}
    assert parse_topics([' mine = std_msgs/msg/Float64 ']) == {'mine': 'std_msgs/msg/Float64'}
    for entries, needle in ((['nope'], 'unknown topic'), ([' '], 'empty topic name'), ([], 'at least one')):
        with pytest.raises(RecorderError, match=needle):
            parse_topics(entries)


def test_message_types_are_imported_from_their_packages():
    assert message_class('std_msgs/msg/Float64').__name__ == 'Float64'
    with pytest.raises(RecorderError, match='not a message type'):
        message_class('Float64')
    with pytest.raises(RecorderError, match='not installed'):
        message_class('no_such_pkg/msg/Thing')


def test_the_declarations_take_the_start_up_bag_name_and_a_list_of_topic_names():
    decls = recorder_declarations('rosbag2_now')
    assert decls['bag'].default == 'rosbag2_now'
    assert isinstance(decls['topics'], NamesDeclaration) and decls['topics'].kind is list
    assert decls['topics'].validate(['a', 'b']) == ('a', 'b')
    with pytest.raises(ParameterError, match='topics: must be a list of names'):
        decls['topics'].validate([1.0])
    with pytest.raises(ParameterError, match='flush_every'):
        decls['flush_every'].validate(0.0)
    values = {name: decl.default for name, decl in decls.items()}
    assert build_recorder_params(values).flush_every == 0.5
    with pytest.raises(ParameterError, match='bag: must be a directory path'):
        build_recorder_params({**values, 'bag': ' '})


def test_the_header_stamp_is_read_from_the_cdr_bytes_of_either_byte_order():
    little = b'\x00\x01\x00\x00' + struct.pack('<iI', 12, 345)
    big = b'\x00\x00\x00\x00' + struct.pack('>iI', 12, 345)
    assert header_stamp_ns(little) == header_stamp_ns(big) == 12_000_000_345


def test_losses_count_what_publishers_report_and_the_gaps_in_the_stamps():
    sensors = TopicState('tdrive/sensors', '/tdrive/sensors', 'sensor_msgs/msg/JointState', track_stamps=True)
    for k in (0, 1, 2, 5, 6):  # samples 3 and 4 missing
        sensors.stamp_gaps.add(k * 1_000_000)
        sensors.received += 1
    sensors.published = 7
    regime = TopicState('tdrive/regime', '/tdrive/regime', 'diagnostic_msgs/msg/DiagnosticArray', received=3)
    losses = loss([sensors, regime])
    assert losses['/tdrive/sensors']['lost'] == 2 and losses['/tdrive/sensors']['stamp_missing'] == 2
    assert losses['/tdrive/regime'] == {'received': 3, 'bytes': 0}
    assert lost_total(losses) == 4
    text = format_summary('bag', 'mcap', 1.0, losses, incompatible_qos=1)
    assert '7 published, 2 lost' in text and 'incompatible QoS with 1 publisher(s)' in text


def test_recorder_health_warns_on_losses_and_fails_on_a_write_error():
    assert recorder_health(10, 0, 0, None) == (OK, 'recording: 10 messages, 0 lost')
    assert recorder_health(10, 2, 0, None) == (WARN, 'recording: 10 messages, 2 lost')
    assert recorder_health(10, 0, 1, None) == (WARN, 'recording: 10 messages, 0 lost; incompatible QoS with 1 '
                                                     'publisher(s)')
    assert recorder_health(10, 0, 0, 'OSError: disk full') == (ERROR, 'not recording: OSError: disk full')
