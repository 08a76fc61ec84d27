"""ROS 2 episodes written by mcap_ros2's Writer (CDR messages, `ros2msg` schemas, profile "ros2").

`ros2_messages(episode)` lists every message as a plain dict (so a test can break one before
writing), `write_ros2_messages` writes such a list, and `write_ros2_episode` does both.

File layouts: compression zstd / lz4 / none and the chunk size are mcap_ros2 Writer options. Its
Writer (mcap-ros2-support 0.6.0) fixes the other options of the underlying mcap Writer, so for an
unchunked file, one without a summary section (no repeated schemas/channels, statistics, summary
offsets) or one without indexes, `_LayoutWriter` builds that mcap Writer with those options and
keeps everything else of mcap_ros2's Writer (its CDR encoder, channel registration, header).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer as Ros2Writer
from mcap_ros2.writer import _library_identifier

from . import images
from .episode import Episode, split_ns
from .msgdefs import msgdef

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass
class RosMessage:
    """One message before encoding. `stamp_ns` is the header stamp (None for header-less types)."""
    topic: str
    datatype: str
    msg: dict
    log_time: int
    publish_time: int
    stamp_ns: int | None = None
    sequence: int = 0


@dataclass
class Layout:
    """How the MCAP file is laid out."""
    compression: str = "zstd"
    chunk_size: int = 1024 * 1024
    chunked: bool = True
    summary: bool = True      # schemas, channels, statistics, chunk/metadata indexes, summary offsets
    indexes: bool = True      # chunk, message and metadata indexes
    enable_crcs: bool = True

    def is_ros2_writer_default(self) -> bool:
        return self.chunked and self.summary and self.indexes

    def mcap_options(self) -> dict[str, Any]:
        index_types = IndexType.ALL if (self.indexes and self.summary) else IndexType.NONE
        return dict(chunk_size=self.chunk_size, compression=COMPRESSION[self.compression],
                    index_types=index_types, repeat_channels=self.summary, repeat_schemas=self.summary,
                    use_chunking=self.chunked, use_statistics=self.summary, use_summary_offsets=self.summary,
                    enable_crcs=self.enable_crcs)


class _LayoutWriter(Ros2Writer):
    """mcap_ros2's Writer over an mcap Writer built with every layout option (see the module doc)."""

    def __init__(self, output, layout: Layout):  # noqa: super().__init__ would build a default writer
        self._writer = McapWriter(output=output, **layout.mcap_options())
        self._encoders = {}
        self._channel_ids = {}
        self._writer.start(profile="ros2", library=_library_identifier())
        self._finished = False


def header(stamp_ns: int, frame_id: str) -> dict:
    return {"stamp": split_ns(stamp_ns), "frame_id": frame_id}


def image_msg(rgb: np.ndarray, stamp_ns: int, *, encoding: str, compressed: bool, frame_id: str = "camera",
              row_padding: int = 0, jpeg_quality: int = 90) -> tuple[str, dict]:
    """(datatype, message dict) of one camera frame."""
    if compressed:
        return "sensor_msgs/msg/CompressedImage", {
            "header": header(stamp_ns, frame_id), "format": encoding,
            "data": images.compress(rgb, encoding, jpeg_quality)}
    raw = images.raw_image(rgb, encoding, row_padding)
    return "sensor_msgs/msg/Image", {
        "header": header(stamp_ns, frame_id), "height": raw.height, "width": raw.width, "encoding": raw.encoding,
        "is_bigendian": 0, "step": raw.step, "data": raw.data}


def joint_msg(stream, values: np.ndarray, stamp_ns: int) -> dict:
    """The message of a JointStream (see episode.JointStream.kind)."""
    names, vals = stream.published(values)
    if stream.kind == "joint_state":
        return {"header": header(stamp_ns, stream.frame_id), "name": names, "position": vals,
                "velocity": [0.0] * len(vals), "effort": []}
    if stream.kind == "float64_multi_array":
        return {"layout": {"dim": [{"label": "joints", "size": len(vals), "stride": len(vals)}], "data_offset": 0},
                "data": vals}
    return {"header": header(stamp_ns, stream.frame_id), "joint_names": names,
            "points": [{"positions": vals, "velocities": [], "accelerations": [], "effort": [],
                        "time_from_start": {"sec": 0, "nanosec": 100_000_000}}]}


def camera_info_msg(stamp_ns: int, height: int, width: int) -> dict:
    f = 0.9 * width
    return {"header": header(stamp_ns, "camera_optical_frame"), "height": height, "width": width,
            "distortion_model": "plumb_bob", "d": [0.0] * 5,
            "k": [f, 0.0, width / 2, 0.0, f, height / 2, 0.0, 0.0, 1.0],
            "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "p": [f, 0.0, width / 2, 0.0, 0.0, f, height / 2, 0.0, 0.0, 0.0, 1.0, 0.0],
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def ros2_messages(ep: Episode, *, cameras: bool = True) -> list[RosMessage]:
    """Every message of the episode in log-time order (ties: instruction, cameras, state, action).
    With `cameras=False` the camera messages are left out (a writer that encodes them itself)."""
    out: list[RosMessage] = []
    seq: dict[str, int] = {}

    def add(topic, datatype, msg, log_time, stamp, rank):
        out.append((log_time, rank, len(out), RosMessage(topic, datatype, msg, log_time, log_time, stamp,
                                                         seq.setdefault(topic, 0))))
        seq[topic] += 1

    if ep.instruction_topic and ep.instruction is not None and ep.frames:
        t = ep.frames[0].stamp_ns - ep.instruction_lead_ns
        add(ep.instruction_topic, "std_msgs/msg/String", {"data": ep.instruction}, t, None, 0)
    for f in ep.frames:
        if cameras:
            for rank, cam in enumerate(ep.cameras):
                if cam.topic in f.images:
                    datatype, msg = image_msg(f.images[cam.topic], f.stamp_ns, encoding=cam.encoding,
                                              compressed=cam.compressed, frame_id=cam.frame_id,
                                              row_padding=cam.row_padding, jpeg_quality=cam.jpeg_quality)
                    add(cam.topic, datatype, msg, f.stamp_ns + cam.log_delay_ns, f.stamp_ns, 1 + rank)
        for rank, (stream, values) in enumerate(((ep.state, f.state), (ep.action, f.action))):
            if stream is not None and values is not None:
                stamp = None if stream.kind == "float64_multi_array" else f.stamp_ns
                add(stream.topic, stream.datatype, joint_msg(stream, values, f.stamp_ns),
                    f.stamp_ns + stream.log_delay_ns, stamp, 100 + rank)
    if ep.camera_info_topic and ep.frames:
        h, w = next((img.shape[:2] for f in ep.frames for img in f.images.values()), (0, 0))
        for f in ep.frames[::10]:
            add(ep.camera_info_topic, "sensor_msgs/msg/CameraInfo", camera_info_msg(f.stamp_ns, h, w),
                f.stamp_ns + 1_000_000, f.stamp_ns, 50)
    out.sort(key=lambda x: x[:3])
    return [m for *_, m in out]


def write_ros2_messages(path: str | Path, messages: list[RosMessage], *, layout: Layout | None = None,
                        metadata: dict[str, dict[str, str]] | None = None,
                        msgdefs: dict[str, str] | None = None) -> Path:
    """Writes messages (in list order) with mcap_ros2's Writer; one schema per datatype, its text
    from `msgdefs` or msgdefs.msgdef; metadata records after the messages."""
    path = Path(path)
    layout = layout or Layout()
    msgdefs = msgdefs or {}
    with open(path, "wb") as f:
        if layout.is_ros2_writer_default():
            writer = Ros2Writer(f, chunk_size=layout.chunk_size, compression=COMPRESSION[layout.compression],
                                enable_crcs=layout.enable_crcs)
        else:
            writer = _LayoutWriter(f, layout)
        schemas = {}
        for m in messages:
            if m.datatype not in schemas:
                schemas[m.datatype] = writer.register_msgdef(m.datatype, msgdefs.get(m.datatype) or msgdef(m.datatype))
            writer.write_message(m.topic, schemas[m.datatype], m.msg, log_time=m.log_time,
                                 publish_time=m.publish_time, sequence=m.sequence)
        for name, data in (metadata or {}).items():
            writer.add_metadata(name, dict(data))
        writer.finish()
    return path


def write_ros2_episode(path: str | Path, episode: Episode, *, layout: Layout | None = None, **layout_options) -> Path:
    """Writes the episode as a ROS 2 MCAP file: `layout` or Layout(**layout_options)."""
    if layout is None:
        layout = Layout(**layout_options)
    elif layout_options:
        raise TypeError("give either layout or layout options")
    return write_ros2_messages(path, ros2_messages(episode), layout=layout, metadata=episode.metadata)
