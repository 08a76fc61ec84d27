"""What an episode holds, independent of how it is written: frames on a time grid, the streams they
are published on, and when each message is stamped and logged.

Time: each frame has a header stamp (`Frame.stamp_ns`, acquisition time, on the control grid) and
each stream logs its messages `log_delay_ns` later (the transport's delay), so "header" and "log"
time bases differ measurably. Streams without a header (std_msgs/msg/Float64MultiArray) are logged at
`stamp + log_delay_ns` like the others.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import images

T0_NS = 1_700_000_000_000_000_000  # 2023-11-14T22:13:20Z: a realistic epoch stamp
HEADER_STREAM_TYPES = {"joint_state": "sensor_msgs/msg/JointState",
                       "float64_multi_array": "std_msgs/msg/Float64MultiArray",
                       "joint_trajectory": "trajectory_msgs/msg/JointTrajectory"}


@dataclass
class Frame:
    """One grid step. `images` maps a camera topic to its RGB frame (a topic may be missing: a
    dropped frame); `state`/`action` are in the order of their stream's `names` (None: not sent)."""
    stamp_ns: int
    images: dict[str, np.ndarray] = field(default_factory=dict)
    state: np.ndarray | None = None
    action: np.ndarray | None = None


@dataclass
class CameraStream:
    """A camera topic. `encoding` is a raw encoding (rgb8, bgr8, rgba8, bgra8, mono8) or, with
    `compressed`, a format (jpeg, png)."""
    topic: str
    encoding: str = "rgb8"
    compressed: bool = False
    frame_id: str = "camera_optical_frame"
    log_delay_ns: int = 7_000_000
    row_padding: int = 0
    jpeg_quality: int = 90

    def __post_init__(self):
        allowed = images.COMPRESSED_FORMATS if self.compressed else images.RAW_ENCODINGS
        if self.encoding not in allowed:
            raise ValueError(f"{self.topic}: encoding {self.encoding!r} is not one of {allowed}")

    def decoded(self, rgb: np.ndarray) -> np.ndarray:
        """The RGB frame a correct decoder gives for `rgb` sent on this stream."""
        if self.compressed:
            return images.decode_compressed(images.compress(rgb, self.encoding, self.jpeg_quality))
        return images.decoded_raw(rgb, self.encoding)


@dataclass
class JointStream:
    """A state or action topic. Values are given in `names` order (the embodiment map's order);
    messages list joints in `publish_order` (default: `names`), which may add joints the map does not
    use (`extra` gives their values). `kind`: joint_state, float64_multi_array (no names: values in
    `names` order, `data`) or joint_trajectory (one point)."""
    topic: str
    names: list[str]
    kind: str = "joint_state"
    publish_order: list[str] | None = None
    extra: dict[str, float] = field(default_factory=dict)
    frame_id: str = "base_link"
    log_delay_ns: int = 2_000_000

    def __post_init__(self):
        if self.kind not in HEADER_STREAM_TYPES:
            raise ValueError(f"{self.topic}: kind {self.kind!r} is not one of {sorted(HEADER_STREAM_TYPES)}")
        order = self.order()
        missing = set(self.names) - set(order)
        unknown = set(order) - set(self.names) - set(self.extra)
        if missing or unknown:
            raise ValueError(f"{self.topic}: publish_order lacks {sorted(missing)}, "
                             f"has no values for {sorted(unknown)}")

    @property
    def datatype(self) -> str:
        return HEADER_STREAM_TYPES[self.kind]

    def order(self) -> list[str]:
        return list(self.publish_order) if self.publish_order is not None else list(self.names)

    def published(self, values: np.ndarray) -> tuple[list[str], list[float]]:
        """(names, values) in publish order."""
        by_name = dict(zip(self.names, (float(v) for v in values), strict=True))
        by_name.update({k: float(v) for k, v in self.extra.items()})
        order = self.order()
        return order, [by_name[n] for n in order]


@dataclass
class Episode:
    """Frames and streams. The instruction is published once, `instruction_lead_ns` before the first
    frame, on `instruction_topic` (std_msgs/msg/String) when that is set; `metadata` becomes MCAP
    metadata records (name → {key: value}), for example {"episode": {"task": "…"}}."""
    frames: list[Frame]
    cameras: list[CameraStream]
    state: JointStream
    action: JointStream | None = None
    instruction: str | None = None
    instruction_topic: str | None = "/robot/instruction"
    instruction_lead_ns: int = 50_000_000
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    camera_info_topic: str | None = None  # an unmapped sensor_msgs/msg/CameraInfo at 1 Hz, when set

    def camera(self, topic: str) -> CameraStream:
        for cam in self.cameras:
            if cam.topic == topic:
                return cam
        raise KeyError(topic)

    def stamps(self) -> list[int]:
        return [f.stamp_ns for f in self.frames]


def grid(n: int, rate_hz: float = 10.0, t0_ns: int = T0_NS) -> list[int]:
    """n stamps on a `rate_hz` grid (integer nanoseconds)."""
    period = round(1e9 / rate_hz)
    return [t0_ns + k * period for k in range(n)]


def split_ns(t_ns: int) -> dict:
    """builtin_interfaces/Time fields."""
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


# --------------------------------------------------------------------------------- synthetic content

def moving_scene(n: int, height: int = 96, width: int = 128, seed: int = 0, texture: float = 0.0) -> list[np.ndarray]:
    """n RGB frames of a table top: a wall gradient, a wood-colored table, a red cube that slides to
    the right and a gray gripper coming down to it. `texture` adds that much uniform noise (0..1 of
    the range): 0 gives smooth frames that compress well, > 0 makes every pixel count."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    wall = np.stack([0.55 + 0.2 * yy / height, 0.6 + 0.1 * xx / width, 0.7 - 0.1 * yy / height], axis=2)
    table_top = int(0.55 * height)
    frames = []
    for k in range(n):
        s = k / max(1, n - 1)
        img = wall.copy()
        img[table_top:] = np.array([0.62, 0.45, 0.28]) + 0.03 * np.sin(xx[table_top:, :, None] / 3.0)
        cube = max(4, height // 8)
        cx, cy = int((0.2 + 0.5 * s) * width), table_top + height // 10
        img[cy - cube:cy, cx - cube // 2:cx + cube // 2] = [0.85, 0.12, 0.1]
        img[cy - cube:cy - cube + 2, cx - cube // 2:cx + cube // 2] = [0.95, 0.3, 0.25]  # lit top face
        gx, gy = int((0.7 - 0.25 * s) * width), int((0.15 + 0.3 * s) * height)
        img[:gy, gx - 2:gx + 2] = [0.35, 0.35, 0.38]
        img[gy:gy + 4, gx - 8:gx + 8] = [0.3, 0.3, 0.32]
        if texture:
            img = img + texture * (rng.random(img.shape, dtype=np.float32) - 0.5)
        frames.append((np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8))
    return frames


def ee_trajectory(n: int, mean: np.ndarray, std: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(state, action), each (n, 7): an end-effector pose that drifts smoothly within ±0.8 std of
    the stats mean, and a gripper that closes half way (state 0.08 m → 0 m; command 1 → 0 a few steps
    earlier). The action's pose is the absolute target: the next step's pose."""
    rng = np.random.default_rng(seed)
    t = np.arange(n + 1, dtype=np.float64) / 10.0
    phase, freq = rng.uniform(0, 2 * np.pi, 6), rng.uniform(0.15, 0.35, 6)
    pose = mean[None, :] + 0.8 * std[None, :] * np.sin(2 * np.pi * freq[None, :] * t[:, None] + phase[None, :])
    close_at = n // 2
    ramp = np.clip((np.arange(n + 1) - close_at + 3) / 3.0, 0.0, 1.0)
    grip_state = 0.08 * (1.0 - ramp)
    grip_cmd = np.where(np.arange(n + 1) < close_at - 3, 1.0, 0.0)
    state = np.concatenate([pose[:n], grip_state[:n, None]], axis=1)
    action = np.concatenate([pose[1:n + 1], grip_cmd[:n, None]], axis=1)
    return state, action
