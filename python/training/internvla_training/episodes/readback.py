"""Reads MCAP files back with the Python libraries alone: mcap's make_reader (chunk CRCs checked)
with the mcap_ros2 and mcap_protobuf decoder factories and a json one; rosbags for bag directories.
This is how the writers are checked and how the runtime's output files are read in the tests."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes channels whose message encoding is json."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def decoder_factories():
    return [Ros2DecoderFactory(), ProtobufDecoderFactory(), JsonDecoderFactory()]


@dataclass
class ReadMessage:
    topic: str
    schema: str
    schema_encoding: str
    message_encoding: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes
    decoded: Any  # a ROS message object, a protobuf message or a dict (json)


@dataclass
class ReadFile:
    profile: str
    messages: list[ReadMessage]
    summary: Any  # mcap.summary.Summary or None
    metadata: dict[str, dict[str, str]]

    def topic(self, name: str) -> list[ReadMessage]:
        return [m for m in self.messages if m.topic == name]

    def topics(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for m in self.messages:
            counts[m.topic] = counts.get(m.topic, 0) + 1
        return counts


def read_mcap(path: str | Path, *, decode: bool = True) -> ReadFile:
    """Every message in log-time order, decoded when `decode`; the summary; metadata records."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=decoder_factories())
        header = reader.get_header()
        summary = reader.get_summary()
        it = (reader.iter_decoded_messages(log_time_order=True) if decode
              else ((s, c, m, None) for s, c, m in reader.iter_messages(log_time_order=True)))
        messages = [ReadMessage(channel.topic, schema.name if schema else "", schema.encoding if schema else "",
                                channel.message_encoding, message.log_time, message.publish_time, message.sequence,
                                bytes(message.data), decoded)
                    for schema, channel, message, decoded in it]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return ReadFile(header.profile, messages, summary, metadata)


def read_bag(bag_dir: str | Path) -> list[tuple[str, str, int, Any]]:
    """(topic, msgtype, timestamp, decoded) of a rosbag2 directory, by rosbags."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(Path(bag_dir)) as reader:
        for conn, timestamp, raw in reader.messages():
            out.append((conn.topic, conn.msgtype, timestamp, store.deserialize_cdr(raw, conn.msgtype)))
    return out
