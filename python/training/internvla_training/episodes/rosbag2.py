"""rosbag2 episodes written by rosbags (a bag directory: metadata.yaml + BAG.mcap, storage plugin
mcap), as `ros2 bag record -s mcap` leaves them. Messages are rosbags typestore objects serialized by
rosbags' own CDR serializer, and the schemas are rosbags' own message definitions: nothing is shared
with the mcap_ros2 writer but the message dicts of ros2.ros2_messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from .episode import Episode
from .ros2 import RosMessage, ros2_messages

STORE = Stores.ROS2_JAZZY
_NUMPY = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
          "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
          "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


def typestore():
    return get_typestore(STORE)


def to_rosbags(store, datatype: str, value):
    """A message dict (mcap_ros2 style) → the typestore's message object."""
    _consts, fields = store.fielddefs[datatype]
    kwargs = {}
    for name, (node, desc) in fields:
        kwargs[name] = _field(store, node, desc, value[name])
    return store.types[datatype](**kwargs)


def _field(store, node, desc, value):
    if node == Nodetype.NAME:
        return to_rosbags(store, desc, value)
    if node == Nodetype.BASE:
        return value
    (inner_node, inner_desc), _size = desc
    if inner_node == Nodetype.BASE and inner_desc[0] in _NUMPY:
        dtype = _NUMPY[inner_desc[0]]
        if isinstance(value, (bytes, bytearray, memoryview)):
            return np.frombuffer(bytes(value), dtype=dtype).copy()
        return np.asarray(value, dtype=dtype)
    return [_field(store, inner_node, inner_desc, v) for v in value]


def write_rosbag2_messages(bag_dir: str | Path, messages: list[RosMessage], *, zstd_storage: bool = False) -> Path:
    """Writes a bag directory (it must not exist) with rosbags; `zstd_storage` compresses the MCAP
    chunks (rosbag2's storage compression)."""
    bag_dir = Path(bag_dir)
    store = typestore()
    writer = Writer(bag_dir, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    if zstd_storage:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        connections = {}
        for m in messages:
            if m.topic not in connections:
                connections[m.topic] = writer.add_connection(m.topic, m.datatype, typestore=store)
            data = store.serialize_cdr(to_rosbags(store, m.datatype, m.msg), m.datatype)
            writer.write(connections[m.topic], m.log_time, data)
    return bag_dir


def write_rosbag2_episode(bag_dir: str | Path, episode: Episode, *, zstd_storage: bool = False) -> Path:
    """The episode as a rosbag2 directory (MCAP metadata records are not written: rosbag2 has none)."""
    return write_rosbag2_messages(bag_dir, ros2_messages(episode), zstd_storage=zstd_storage)
