"""Synthetic robot episodes written by the real MCAP libraries, independent of the Rust runtime:
the inputs of `internvla infer`'s end-to-end tests and benchmarks.

- episode: Frame / CameraStream / JointStream / Episode (what is recorded, and when), a moving
  table-top scene and an end-effector trajectory.
- ros2: mcap_ros2 writer (zstd / lz4 / none, chunk size, unchunked, no summary, no indexes).
- rosbag2: rosbags writer (a bag directory with metadata.yaml, storage plugin mcap).
- foxglove: foxglove.RawImage / CompressedImage in protobuf or JSON (+ ROS 2 state in the same file).
- images: RGB → every raw encoding and jpeg/png, and what a decoder must give back.
- msgdefs: full ros2msg schema texts with their dependencies.
- mapfile: the embodiment TOML's [mcap] map.
- readback: reading files back with the Python libraries.
- fixture: the committed tests/fixtures/episodes/panda_tiny episode.
"""

from .episode import CameraStream, Episode, Frame, JointStream, T0_NS, ee_trajectory, grid, moving_scene
from .foxglove import write_foxglove_episode
from .mapfile import embodiment_with_map, mcap_map
from .ros2 import Layout, RosMessage, ros2_messages, write_ros2_episode, write_ros2_messages
from .rosbag2 import write_rosbag2_episode, write_rosbag2_messages

__all__ = [
    "CameraStream", "Episode", "Frame", "JointStream", "Layout", "RosMessage", "T0_NS", "ee_trajectory",
    "embodiment_with_map", "grid", "mcap_map", "moving_scene", "ros2_messages", "write_foxglove_episode",
    "write_ros2_episode", "write_ros2_messages", "write_rosbag2_episode", "write_rosbag2_messages",
]
