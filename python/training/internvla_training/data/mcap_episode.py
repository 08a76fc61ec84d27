"""One MCAP episode read with the Python `mcap` + `mcap-ros2-support` readers through an
embodiment's `[mcap]` map, aligned on the control grid exactly as the runtime's replay does
(`crates/runtime/src/episode/{read,align}.rs`):

- streams: each mapped camera and the state are time series of (stamp, message); the stamp is the
  header stamp when `time = "header"` and the message has one, else the log time; sorted by stamp.
  The instruction topic is a series of (log time, text).
- grid: t_k = t_0 + round(k · 1e9 / rate_hz) from the latest first sample to the earliest last
  sample of the cameras and the state; each source contributes its nearest sample (ties: the
  earlier); a grid time with a camera or the state further than `max_skew_ms` is skipped and
  counted by reason; the action is the nearest action sample within the skew (else none); the
  instruction is the latest one logged at or before t_k.
- vectors: JointState `position`/`velocity`/`effort` picked by the map's `names` in their order
  (JointTrajectory: the first point), Float64MultiArray `data`.

Errors (`EpisodeError`) name the episode, the topic and the field. Unlike the runtime (which
skips a grid time with a NaN state and counts it), a NaN or infinite state or action is an error
here by default: training data with NaNs is a broken recording, not a gap.
"""

from __future__ import annotations

import bisect
import io
import itertools
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from PIL import Image

from ..episodes import images as image_codecs

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
VECTOR_TYPES = ("sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory",
                "std_msgs/msg/Float64MultiArray")


# Decoded frames kept across `AlignedEpisode.image` calls, least recently used out first: 8192
# frames of 224² RGB are 1.2 GB. Keyed by a serial number each episode object draws once (not
# id(), which a later object may reuse); an entry of a dropped episode only ages out.
DECODED_FRAMES = 8192
_DECODED: OrderedDict = OrderedDict()
_EPISODE_SERIAL = itertools.count()


class EpisodeError(ValueError):
    """A bad episode: the message names the episode file, the topic and the field."""

    def __init__(self, episode: str | Path, msg: str):
        self.episode = str(episode)
        super().__init__(f"episode {episode}: {msg}")


@dataclass
class AlignedEpisode:
    """An episode on the control grid. `images[camera][k]` is frame k's encoded message (decoded on
    demand by `image`); `actions[k]` is NaN-free where `has_action[k]`."""
    path: Path
    stamps_ns: np.ndarray                    # (T,) int64 grid times
    cameras: dict[str, list]                 # camera → T (format, bytes | raw fields)
    states: np.ndarray                       # (T, S) float64
    actions: np.ndarray                      # (T, A) float64 (zeros where no action)
    has_action: np.ndarray                   # (T,) bool
    instructions: list[str]                  # (T,)
    metadata: dict[str, dict[str, str]]
    skipped: dict[str, int] = field(default_factory=dict)  # reason → grid times skipped
    serial: int = field(default_factory=lambda: next(_EPISODE_SERIAL), compare=False, repr=False)

    @property
    def name(self) -> str:
        return self.path.stem

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def image(self, camera: str, k: int) -> np.ndarray:
        """Frame k of `camera` as RGB uint8 (H, W, 3), read-only; the last `DECODED_FRAMES` decoded
        frames of the process are kept (a training sample decodes its two views and five clip
        frames, and neighbouring samples share most of them)."""
        key = (self.serial, camera, k)
        cached = _DECODED.get(key)
        if cached is not None:
            _DECODED.move_to_end(key)
            return cached
        frame = self._decode(camera, k)
        frame.flags.writeable = False
        _DECODED[key] = frame
        while len(_DECODED) > DECODED_FRAMES:
            _DECODED.popitem(last=False)
        return frame

    def _decode(self, camera: str, k: int) -> np.ndarray:
        encoded = self.cameras[camera][k]
        try:
            if encoded[0] == "compressed":
                with Image.open(io.BytesIO(encoded[1])) as img:
                    return np.asarray(img.convert("RGB"))
            _, height, width, encoding, step, data = encoded
            return image_codecs.decode_raw(height, width, encoding, step, data)
        except Exception as e:  # a corrupt PNG/JPEG or raw buffer
            raise EpisodeError(self.path, f"camera {camera}: frame {k} cannot be decoded: {e}") from e


@dataclass
class _Sample:
    stamp_ns: int
    log_time_ns: int
    msg: object


def _stamp(msg) -> int | None:
    header = getattr(msg, "header", None)
    if header is None:
        return None
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _nearest(stamps: list[int], t: int) -> tuple[int, int] | None:
    """(index, |distance|) of the sample nearest to t; a tie goes to the earlier sample."""
    i = bisect.bisect_left(stamps, t)
    best = None
    for j in (i - 1, i):
        if 0 <= j < len(stamps):
            d = abs(stamps[j] - t)
            if best is None or d < best[1]:
                best = (j, d)
    return best


def _vector(path: Path, src: dict, datatype: str, msg) -> np.ndarray:
    topic, fld, names = src["topic"], src.get("field", "position"), src.get("names")

    def bad(what: str) -> EpisodeError:
        return EpisodeError(path, f"topic {topic} ({datatype}), field {fld}: {what}")

    if datatype == "sensor_msgs/msg/JointState":
        if fld not in ("position", "velocity", "effort"):
            raise bad("not a JointState field (position, velocity, effort)")
        have_names, values = list(msg.name), list(getattr(msg, fld))
    elif datatype == "trajectory_msgs/msg/JointTrajectory":
        if not msg.points:
            raise bad("the JointTrajectory has no points")
        attr = {"position": "positions", "velocity": "velocities", "effort": "effort"}.get(fld, fld)
        if not hasattr(msg.points[0], attr):
            raise bad("not a JointTrajectory point field")
        have_names, values = list(msg.joint_names), list(getattr(msg.points[0], attr))
    elif datatype == "std_msgs/msg/Float64MultiArray":
        if fld != "data":
            raise bad('a Float64MultiArray has only "data"')
        return np.asarray(msg.data, np.float64)
    else:
        raise bad(f"this type carries no numeric vector (expected one of {', '.join(VECTOR_TYPES)})")
    if names is None:
        return np.asarray(values, np.float64)
    if len(values) != len(have_names):
        raise bad(f"{len(values)} values for {len(have_names)} names")
    out = []
    for n in names:
        if n not in have_names:
            raise bad(f'joint "{n}" is not in the message (its names: {", ".join(have_names)})')
        out.append(values[have_names.index(n)])
    return np.asarray(out, np.float64)


def _encoded_image(path: Path, topic: str, datatype: str, msg):
    if datatype == "sensor_msgs/msg/CompressedImage":
        return ("compressed", bytes(msg.data))
    if datatype == "sensor_msgs/msg/Image":
        if msg.encoding not in image_codecs.RAW_ENCODINGS:
            raise EpisodeError(path, f"topic {topic} ({datatype}), field encoding: {msg.encoding!r} is not one of "
                                     f"{image_codecs.RAW_ENCODINGS}")
        return ("raw", int(msg.height), int(msg.width), msg.encoding, int(msg.step), bytes(msg.data))
    raise EpisodeError(path, f"topic {topic} ({datatype}): a camera topic must carry {' or '.join(IMAGE_TYPES)}")


def read_episode(path: str | Path, mcap_map: dict, *, state_dim: int | None = None,
                 action_dim: int | None = None, on_nonfinite: str = "error") -> AlignedEpisode:
    """Reads and aligns one episode (see the module doc). `state_dim`/`action_dim`: the widths the
    embodiment expects (checked on every message). `on_nonfinite`: "error" (default) or "skip"
    (the grid time is skipped and counted, as the runtime does for states)."""
    path = Path(path)
    if on_nonfinite not in ("error", "skip"):
        raise ValueError(f"on_nonfinite must be 'error' or 'skip', got {on_nonfinite!r}")
    time_base = mcap_map.get("time", "header")
    cameras: dict[str, str] = dict(mcap_map["cameras"])
    state_src, action_src = mcap_map["state"], mcap_map.get("action")
    instruction = mcap_map["instruction"]
    by_topic: dict[str, list[str]] = {}
    for cam, topic in cameras.items():
        by_topic.setdefault(topic, []).append(f"camera:{cam}")
    by_topic.setdefault(state_src["topic"], []).append("state")
    if action_src is not None:
        by_topic.setdefault(action_src["topic"], []).append("action")
    if instruction.get("topic"):
        by_topic.setdefault(instruction["topic"], []).append("instruction")

    series: dict[str, list[_Sample]] = {role: [] for roles in by_topic.values() for role in roles}
    datatypes: dict[str, str] = {}
    topics: set[str] = set()
    metadata: dict[str, dict[str, str]] = {}
    factory = Ros2DecoderFactory()
    decoders: dict[int, object] = {}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                topics.add(channel.topic)
                roles = by_topic.get(channel.topic)
                if not roles:
                    continue
                if channel.id not in decoders:
                    decoder = factory.decoder_for(channel.message_encoding, schema) if schema else None
                    if decoder is None:
                        raise EpisodeError(path, f"topic {channel.topic}: schema encoding "
                                                 f"{schema.encoding if schema else None!r}, message encoding "
                                                 f"{channel.message_encoding!r}; this reader takes ROS 2 "
                                                 "(ros2msg + cdr)")
                    decoders[channel.id] = decoder
                    datatypes[channel.topic] = schema.name
                decoded = decoders[channel.id](message.data)
                for role in roles:
                    series[role].append(_Sample(0, message.log_time, decoded))
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except EpisodeError:
        raise
    except Exception as e:  # not an MCAP file, a bad CRC, a truncated file, an undecodable message
        raise EpisodeError(path, f"cannot read the MCAP file: {type(e).__name__}: {e}") from e
    return _align(path, mcap_map, series, datatypes, topics, metadata, time_base, state_dim, action_dim, on_nonfinite)


def _datatype(name: str) -> str:
    """pkg/Type → pkg/msg/Type (rosbag2 and mcap_ros2 both write the long form; be lenient)."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else name


def _align(path: Path, mcap_map: dict, series: dict[str, list[_Sample]], datatypes: dict[str, str],
           topics: set[str], metadata: dict, time_base: str, state_dim: int | None, action_dim: int | None,
           on_nonfinite: str) -> AlignedEpisode:
    cameras: dict[str, str] = dict(mcap_map["cameras"])
    state_src, action_src = mcap_map["state"], mcap_map.get("action")
    instruction = mcap_map["instruction"]
    listed = ", ".join(sorted(topics)) or "none (the file has no messages)"

    def missing(what: str, topic: str) -> EpisodeError:
        return EpisodeError(path, f"{what} topic {topic} is not in the episode; its topics are: {listed}")

    if not topics:
        expected = [f"camera {c}: {t}" for c, t in cameras.items()] + [f"state: {state_src['topic']} "
                                                                      f"({state_src.get('field', 'position')})"]
        if action_src is not None:
            expected.append(f"action: {action_src['topic']} ({action_src.get('field', 'position')})")
        raise EpisodeError(path, f"the episode is empty: it has no messages (the map expects {'; '.join(expected)})")
    # 1. The mapped topics exist, carry the right types, and are stamped on the chosen time base.
    roles = {f"camera:{cam}": (topic, f"camera {cam}:") for cam, topic in cameras.items()}
    roles["state"] = (state_src["topic"], "state:")
    if action_src is not None:
        roles["action"] = (action_src["topic"], "action:")
    for role, (topic, what) in roles.items():
        if not series[role]:
            raise missing(what, topic)
        datatype = _datatype(datatypes[topic])
        for s in series[role]:
            header = _stamp(s.msg) if time_base == "header" else None
            s.stamp_ns = header if header is not None else s.log_time_ns
        series[role].sort(key=lambda s: s.stamp_ns)
        if role.startswith("camera:") and datatype not in IMAGE_TYPES:
            raise EpisodeError(path, f"camera {role[7:]}: topic {topic} ({datatype}) does not carry images")
        if role in ("state", "action") and datatype not in VECTOR_TYPES:
            fld = (state_src if role == "state" else action_src).get("field", "position")
            raise EpisodeError(path, f"{role}: topic {topic} ({datatype}), field {fld}: not a numeric vector type "
                                     f"({', '.join(VECTOR_TYPES)})")
    instructions: list[tuple[int, str]] = []
    if instruction.get("topic"):
        if not series["instruction"]:
            raise missing("instruction:", instruction["topic"])
        instructions = sorted((s.log_time_ns, str(s.msg.data)) for s in series["instruction"])

    def instruction_at(t: int) -> str | None:
        if instruction.get("text") is not None:
            return instruction["text"]
        if instruction.get("metadata") is not None:
            return next((m[instruction["metadata"]] for m in metadata.values() if instruction["metadata"] in m), None)
        i = bisect.bisect_right([time for time, _ in instructions], t)
        return instructions[i - 1][1] if i else None

    # 2. The grid over the span every camera and the state cover.
    sources = [(f"camera {cam}", f"camera:{cam}") for cam in sorted(cameras)] + [("state", "state")]
    stamps = {role: [s.stamp_ns for s in series[role]] for role in roles}
    start = max(stamps[role][0] for _, role in sources)
    end = min(stamps[role][-1] for _, role in sources)
    if start > end:
        raise EpisodeError(path, "the cameras and the state do not overlap in time: no observation can be aligned")
    period = 1e9 / float(mcap_map["rate_hz"])
    max_skew = int(float(mcap_map.get("max_skew_ms", 50.0)) * 1e6)
    n_grid = int(np.floor((end - start) / period)) + 1
    skipped: dict[str, int] = {}
    out_stamps, out_frames, out_states, out_actions, out_text = [], {c: [] for c in cameras}, [], [], []

    def skip(reason: str) -> None:
        skipped[reason] = skipped.get(reason, 0) + 1

    def vector(role: str, src: dict, sample: _Sample, width: int | None) -> np.ndarray:
        datatype = _datatype(datatypes[src["topic"]])
        v = _vector(path, src, datatype, sample.msg)
        if width is not None and v.shape[0] != width:
            raise EpisodeError(path, f"topic {src['topic']} ({datatype}), field {src.get('field', 'position')}: "
                                     f"{role} has {v.shape[0]} values at stamp {sample.stamp_ns}, the embodiment "
                                     f"expects {width}")
        return v

    def too_far(t: int) -> tuple[str | None, dict[str, int]]:
        """The first source (cameras by name, then the state, as the runtime checks them) further
        than max_skew from t, and every source's nearest sample."""
        near = {}
        for what, role in sources:
            hit = _nearest(stamps[role], t)
            if hit is None or hit[1] > max_skew:
                return what, near
            near[role] = hit[0]
        return None, near

    widths = {"state": state_dim, "action": action_dim}
    for k in range(n_grid):
        t = start + math.floor(k * period + 0.5)  # Rust's f64::round (half away from zero)
        # 3. Every grid source within the skew limit, or the grid time is skipped.
        failed, near = too_far(t)
        if failed is not None:
            skip(f"{failed} further than max_skew_ms")
            continue
        state = vector("state", state_src, series["state"][near["state"]], widths["state"])
        widths["state"] = widths["state"] or state.shape[0]
        action = None
        if action_src is not None:
            hit = _nearest(stamps["action"], t)
            if hit is not None and hit[1] <= max_skew:
                action = vector("action", action_src, series["action"][hit[0]], widths["action"])
                widths["action"] = widths["action"] or action.shape[0]
        # 4. NaN or infinite values: an error (default) or a counted skip.
        bad = [(role, src, v) for role, src, v in (("state", state_src, state), ("action", action_src, action))
               if v is not None and not np.all(np.isfinite(v))]
        if bad:
            role, src, v = bad[0]
            reason = f"{role}[{int(np.flatnonzero(~np.isfinite(v))[0])}] is NaN or infinite"
            if on_nonfinite == "error":
                raise EpisodeError(path, f"topic {src['topic']}, field {src.get('field', 'position')}: {reason} "
                                         f"at grid time {t} (frame {k})")
            skip(reason)
            continue
        text = instruction_at(t)
        if text is None:
            skip("no instruction yet")
            continue
        out_stamps.append(t)
        for cam in cameras:
            s = series[f"camera:{cam}"][near[f"camera:{cam}"]]
            out_frames[cam].append(_encoded_image(path, cameras[cam], _datatype(datatypes[cameras[cam]]), s.msg))
        out_states.append(state)
        out_actions.append(action)
        out_text.append(text)
    if not out_stamps:
        reasons = ", ".join(f"{n}× {r}" for r, n in sorted(skipped.items())) or "none"
        raise EpisodeError(path, f"no observation could be aligned on the {mcap_map['rate_hz']} Hz grid "
                                 f"(skipped: {reasons})")
    a_dim = widths["action"] or 0
    actions = np.stack([a if a is not None else np.zeros(a_dim) for a in out_actions]) if a_dim else \
        np.zeros((len(out_stamps), 0))
    has_action = np.array([a is not None for a in out_actions], bool)
    return AlignedEpisode(path=path, stamps_ns=np.asarray(out_stamps, np.int64), cameras=out_frames,
                          states=np.stack(out_states), actions=actions, has_action=has_action,
                          instructions=out_text, metadata=metadata, skipped=skipped)
