"""The bag writer without ROS: checkpoints leave a complete bag, a crash keeps the last checkpoint,
and a torn file is recovered by the reader (rosbags' typestore serializes the messages)."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from tdrive_control.interfaces import JOINT_NAMES
from tdrive_sim.bag import read_bag
from tdrive_sim.bag_writer import BagSink, RecorderError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = 'sensor_msgs/msg/JointState'
NAN = float('nan')


def _cdr(k: int) -> bytes:
    """Sample k of a 1 kHz sensor stream from 1 s, serialized."""
    types = TYPESTORE.types
    ns = 1_000_000_000 + k * 1_000_000
    header = types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](sec=ns // 1_000_000_000,
                                                                                     nanosec=ns % 1_000_000_000),
                                          frame_id='')
    msg = types[JOINT_STATE](header=header, name=list(JOINT_NAMES),
                             position=np.array([k * 1e-4, k * 0.01, 0.5 + k * 1e-3, k * 1e-5, NAN]),
                             velocity=np.array([0.005 + k * 1e-6, 0.1 + k * 1e-3, NAN, NAN, NAN]),
                             effort=np.array([NAN, NAN, NAN, NAN, 30.0 + k]))
    return bytes(TYPESTORE.serialize_cdr(msg, JOINT_STATE))


def test_an_existing_path_or_an_unknown_storage_is_refused(tmp_path):
    (tmp_path / 'old').mkdir()
    with pytest.raises(RecorderError, match='exists already'):
        BagSink(tmp_path / 'old')
    with pytest.raises(RecorderError, match='storage'):
        BagSink(tmp_path / 'new', 'rosbag1')
    assert not (tmp_path / 'new').exists()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_checkpoints_leave_a_complete_bag_and_torn_files_are_recovered(tmp_path, storage):
    bag = tmp_path / 'bag'
    sink = BagSink(bag, storage)
    sink.open()
    conn = sink.add_connection('/tdrive/sensors', JOINT_STATE)
    for round_ in range(3):
        for k in range(round_ * 40, round_ * 40 + 40):
            sink.write(conn, 1_000 + k, _cdr(k))
        assert sink.checkpoint()
        copy = tmp_path / f'copy{round_}'
        shutil.copytree(bag, copy)  # what a SIGKILL right now would leave
        with Reader(copy) as reader:
            assert reader.message_count == 40 * (round_ + 1) == sink.checkpointed
            assert [t for _, t, _ in reader.messages()] == [1_000 + k for k in range(40 * (round_ + 1))]
    checkpoint_meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    for k in range(120, 150):  # written, never checkpointed: lost in a crash now
        sink.write(conn, 1_000 + k, _cdr(k))
    assert (sink.messages, sink.checkpointed) == (150, 120)
    crashed = tmp_path / 'crashed'
    if storage == 'mcap':
        sink.writer.storage.real.bio.flush()
    shutil.copytree(bag, crashed)
    sink.close()
    final_meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    # the checkpoint's metadata.yaml is rosbags' own, with the counts of its time
    checkpoint_meta['rosbag2_bagfile_information']['message_count'] = 150
    assert set(checkpoint_meta['rosbag2_bagfile_information']) == set(final_meta['rosbag2_bagfile_information'])
    assert final_meta['rosbag2_bagfile_information']['topics_with_message_count'][0]['message_count'] == 150
    with Reader(crashed) as reader:
        assert reader.message_count == 120
    with Reader(bag) as reader:
        assert reader.message_count == 150

    if storage == 'mcap':  # a write torn inside the last chunk: the complete chunks are recovered
        torn = tmp_path / 'torn'
        shutil.copytree(copy, torn)
        mcap = torn / 'bag.mcap'
        data = mcap.read_bytes()
        mcap.write_bytes(data[:int(len(data) * 0.8)])  # footer and summary gone, the last chunk cut short
        loaded = read_bag(torn)
        assert loaded.recovered and 'recovered' in loaded.recovered
        assert len(loaded.sensors) == 80  # the two complete chunks (one per checkpoint)
        np.testing.assert_array_equal(loaded.sensors.preload, [30.0 + k for k in range(len(loaded.sensors))])
        # no metadata.yaml at all (a killed `ros2 bag record`): the storage file alone is read
        (copy / 'metadata.yaml').unlink()
        assert len(read_bag(copy).sensors) == 120
