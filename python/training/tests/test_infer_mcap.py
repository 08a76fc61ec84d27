"""`internvla infer` (the Rust CLI) on MCAP episodes written by independent writers: mcap_ros2's
Writer, rosbags (rosbag2 directories) and the Foxglove protobuf / JSON schemas, all through
`internvla_training.episodes`.

CLI contract:
    internvla infer [EPISODE.mcap | DIR] [--bundle DIR] [--embodiment FILE] [--out OUT.mcap] [--every N]
                    [--seed S] [--device cpu] [--dump-observations DIR]
    internvla infer --suggest-map EPISODE.mcap
The embodiment TOML carries an `[mcap]` map (rate_hz, time = "header" | "log", max_skew_ms,
instruction = {topic | metadata | text}, [mcap.cameras] name = topic, [mcap.state] / [mcap.action]
topic, field, names). Outputs: OUT (default STEM.internvla.mcap in the cwd), BASE.metrics.json and
BASE.png (BASE = OUT without .mcap). OUT holds the input's channels plus /internvla/action
(sensor_msgs/msg/JointState), /internvla/chunk (JSON: observation_stamp_ns, seed, actions, timings_ms),
/internvla/inputs/CAMERA (foxglove.RawImage protobuf, the padded 224×224 view) and a metadata record
"internvla" (bundle_hash, embodiment, runtime_version). `--seed S`: chunk k (time order) uses S + k.
`--dump-observations DIR`: DIR/obs_{k:04}.json {stamp_ns, state, action | null, instruction} and
DIR/obs_{k:04}_{camera}.png (the decoded RGB frame) for each aligned observation k.

What the tests take as given beyond that text (each is the plain reading of the contract; a test that
fails on one of them names it):
- Episodes here put every grid source (cameras, state, action) on the same 10 Hz stamps, so the grid
  is those stamps whichever source it starts from, and every frame is one observation. A header-less
  source (Float64MultiArray) is logged exactly on the grid, since "header" falls back to log time.
  The instruction is published once, 50 ms before the first frame, and is not a grid source.
- Decoded state/action values are compared after a cast to float32 and must be equal.
- JointTrajectory: `field = "position"` (as for JointState) reads the first point's positions;
  its joint_names are in the map's order.
- `--every N` runs the policy on observations 0, N, 2N, …; chunk k's first N actions are executed
  at observations kN … kN+N−1 (no blending: each /internvla/action message is chunk k's action j).
- /internvla/inputs/CAMERA holds one image per chunk, stamped with its chunk's observation stamp:
  rgb8 (≤ 1 level from the reference resize-with-pad of the dumped frame) or 32FC3 in [0, 1] (≤ 1e-5).
- Bad input: the message names what is wrong (the file, topic, type, encoding, joint, byte counts);
  nothing new appears in the output folder (no outputs, no temp files); the input's bytes stay.

The binary is $INTERNVLA_BIN; tests that need it skip only when it is unset. The writer self-checks
(files read back by the Python libraries) and the fixture checks run without it.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from internvla_training.episodes import (CameraStream, Episode, Frame, JointStream, Layout, grid, moving_scene,
                                         ros2_messages, write_foxglove_episode, write_ros2_episode,
                                         write_ros2_messages, write_rosbag2_episode)
from internvla_training.episodes import fixture as fx
from internvla_training.episodes import images
from internvla_training.episodes.episode import split_ns
from internvla_training.episodes.mapfile import embodiment_with_map
from internvla_training.episodes.readback import read_bag, read_mcap

BUNDLE = fx.BUNDLE
FIXTURE_DIR = fx.FIXTURE_DIR
FIXTURE_EPISODE = FIXTURE_DIR / "episode.mcap"
FIXTURE_EMBODIMENT = FIXTURE_DIR / "embodiment.toml"
JOINTS = fx.JOINTS
SEED = 4242
EVERY = 10
ACT_TOL = 1e-5
JPEG_MEAN_ABS_TOL = 2.0  # mean |Δ| (0..255) of the runtime's JPEG decode vs Pillow's (libjpeg-turbo)
INPUT_U8_TOL = 1         # rgb8 /internvla/inputs vs the reference resize-with-pad
CLI_TIMEOUT_S = 300
FIXTURE_MAX_BYTES = 300_000
METRIC_KEYS = {"mse", "mae", "mse_mean_predictor", "per_joint", "per_horizon_mse", "first_action_mse", "seam_jump",
               "gripper_agreement", "latency_ms", "nan_count", "clip_count", "skipped", "observations", "chunks"}

N_FRAMES = 12
CAM = "/camera/color/image_raw"
STATE = "/joint_states"
ACTION = "/command"
TASK = "put the red cube in the bowl"


# ------------------------------------------------------------------------------------------ helpers

def sha256(path: Path) -> str:
    if path.is_dir():
        h = hashlib.sha256()
        for p in sorted(path.rglob("*")):
            if p.is_file():
                h.update(p.relative_to(path).as_posix().encode() + b"\0" + p.read_bytes())
        return h.hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def listing(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")}


def run_cli(binary: str, args: list, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([binary, *map(str, args)], capture_output=True, text=True, timeout=CLI_TIMEOUT_S, cwd=cwd)


def ok(result: subprocess.CompletedProcess, what: str = "internvla infer") -> subprocess.CompletedProcess:
    assert result.returncode == 0, (f"{what} failed ({result.returncode}): {' '.join(result.args)}\n"
                                    f"stdout:\n{result.stdout[-4000:]}\nstderr:\n{result.stderr[-4000:]}")
    return result


@dataclasses.dataclass
class Obs:
    index: int
    stamp_ns: int
    state: np.ndarray
    action: np.ndarray | None
    instruction: str
    images: dict[str, np.ndarray]
    paths: dict[str, Path]


def load_dump(folder: Path, cameras=("image",)) -> list[Obs]:
    out = []
    files = sorted(folder.glob("obs_[0-9][0-9][0-9][0-9].json"))
    for k, path in enumerate(files):
        assert path.name == f"obs_{k:04}.json", f"observation dumps are not numbered 0…{len(files) - 1}: {path.name}"
        doc = json.loads(path.read_text())
        assert set(doc) >= {"stamp_ns", "state", "action", "instruction"}, f"{path.name} keys {sorted(doc)}"
        assert isinstance(doc["stamp_ns"], int), f"{path.name}: stamp_ns {doc['stamp_ns']!r} is not an integer"
        pngs = {c: folder / f"obs_{k:04}_{c}.png" for c in cameras}
        for c, p in pngs.items():
            assert p.is_file(), f"{p.name} is missing beside {path.name}"
        out.append(Obs(k, doc["stamp_ns"], np.asarray(doc["state"], np.float64),
                       None if doc["action"] is None else np.asarray(doc["action"], np.float64), doc["instruction"],
                       {c: np.asarray(Image.open(p).convert("RGB")) for c, p in pngs.items()}, pngs))
    return out


def write_embodiment(path: Path, **map_args) -> Path:
    path.write_text(embodiment_with_map(BUNDLE / "embodiment.toml", **map_args))
    return path


def small_map(camera=CAM, *, state=None, action="default", instruction=None, **kw) -> dict:
    args = dict(rate_hz=10, time="header", max_skew_ms=50,
                instruction=instruction or {"topic": "/robot/instruction"}, cameras={"image": camera},
                state=state or {"topic": STATE, "field": "position", "names": JOINTS},
                action={"topic": ACTION, "field": "position", "names": JOINTS} if action == "default" else action)
    args.update(kw)
    return args


def small_episode(camera: CameraStream | None = None, *, n: int = N_FRAMES, seed: int = 0, texture: float = 0.6,
                  state: JointStream | None = None, action: JointStream | None | str = "default",
                  hw: tuple[int, int] = (30, 44), **episode_kw) -> Episode:
    """n frames at 10 Hz: a textured scene (every pixel counts), state and action drawn within the
    bundle's stats, the state published in reverse name order with an extra finger joint."""
    camera = camera or CameraStream(CAM, "rgb8")
    rng = np.random.default_rng(seed)
    mean, std = fx.pose_stats()
    pose = mean + 0.7 * std * rng.uniform(-1, 1, (n, 6))
    states = np.concatenate([pose, rng.uniform(0, 0.08, (n, 1))], axis=1)
    actions = np.concatenate([pose + rng.normal(0, 0.02, (n, 6)), rng.integers(0, 2, (n, 1))], axis=1)
    frames = [Frame(t, {camera.topic: img}, s, a) for t, img, s, a in
              zip(grid(n), moving_scene(n, *hw, seed=seed, texture=texture), states, actions, strict=True)]
    if state is None:
        state = JointStream(STATE, JOINTS, publish_order=["finger_joint2"] + JOINTS[::-1],
                            extra={"finger_joint2": 0.04})
    if action == "default":
        action = JointStream(ACTION, JOINTS)
    return Episode(frames=frames, cameras=[camera], state=state, action=action, instruction=TASK, **episode_kw)


@dataclasses.dataclass
class Run:
    result: subprocess.CompletedProcess
    out: Path
    dump: Path | None

    @property
    def base(self) -> Path:
        return self.out.with_suffix("")

    @property
    def metrics_path(self) -> Path:
        return self.out.parent / (self.out.stem + ".metrics.json")

    @property
    def png_path(self) -> Path:
        return self.out.parent / (self.out.stem + ".png")

    def metrics(self) -> dict:
        return json.loads(self.metrics_path.read_text())


def infer(binary: str, episode: Path, embodiment: Path, work: Path, *, dump: bool = True, extra=(),
          name: str = "out") -> Run:
    work.mkdir(parents=True, exist_ok=True)
    out = work / f"{name}.mcap"
    dump_dir = work / f"{name}_obs" if dump else None
    args = ["infer", episode, "--bundle", BUNDLE, "--embodiment", embodiment, "--out", out, *extra]
    if dump_dir:
        args += ["--dump-observations", dump_dir]
    return Run(run_cli(binary, args, work), out, dump_dir)


def decode_run(binary: str, tmp: Path, episode_path: Path, map_args: dict, extra=()) -> tuple[Run, list[Obs]]:
    emb = write_embodiment(tmp / "embodiment.toml", **map_args)
    before = sha256(episode_path)
    run = infer(binary, episode_path, emb, tmp / "run", extra=extra)
    ok(run.result)
    assert sha256(episode_path) == before, "infer changed its input"
    return run, load_dump(run.dump)


def expect_observations(obs: list[Obs], ep: Episode, *, stamps=None, exact_images=True, cams=None,
                        action=True, instruction=TASK) -> None:
    """The dump equals the episode frame by frame (images exactly, or within JPEG_MEAN_ABS_TOL)."""
    frames = ep.frames
    want_stamps = stamps if stamps is not None else [f.stamp_ns for f in frames]
    got_stamps = [o.stamp_ns for o in obs]
    assert got_stamps == want_stamps, f"observation stamps {got_stamps[:4]}… ≠ {want_stamps[:4]}… " \
                                      f"({len(got_stamps)} vs {len(want_stamps)} observations)"
    cams = cams or {"image": ep.cameras[0]}
    for o, f in zip(obs, frames):
        np.testing.assert_array_equal(o.state.astype(np.float32), f.state.astype(np.float32),
                                      err_msg=f"obs {o.index}: state (map order {JOINTS})")
        if action:
            assert o.action is not None, f"obs {o.index}: action is null, the map has one"
            np.testing.assert_array_equal(o.action.astype(np.float32), f.action.astype(np.float32),
                                          err_msg=f"obs {o.index}: action (map order {JOINTS})")
        else:
            assert o.action is None, f"obs {o.index}: action {o.action} without an action map"
        assert o.instruction == instruction, f"obs {o.index}: instruction {o.instruction!r}"
        for name, cam in cams.items():
            want, got = cam.decoded(f.images[cam.topic]), o.images[name]
            assert got.shape == want.shape, f"obs {o.index} {name}: shape {got.shape}, expected {want.shape}"
            if exact_images:
                diff = np.abs(got.astype(int) - want.astype(int))
                where = tuple(map(int, np.unravel_index(diff.argmax(), diff.shape)))
                assert diff.max() == 0, (f"obs {o.index} {name} ({cam.encoding}): {int((diff > 0).sum())} values "
                                         f"differ, max |Δ| {diff.max()} at {where}")
            else:
                mean_abs = float(np.abs(got.astype(float) - want.astype(float)).mean())
                assert mean_abs <= JPEG_MEAN_ABS_TOL, f"obs {o.index} {name}: JPEG mean |Δ| {mean_abs:.3f} vs Pillow"


# ------------------------------------------------------------------- (a) decoding, writer by writer

@pytest.mark.parametrize("encoding", images.RAW_ENCODINGS)
def test_ros_image_encodings(internvla_bin, tmp_path, encoding):
    ep = small_episode(CameraStream(CAM, encoding))
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map())
    expect_observations(obs, ep)


def test_ros_image_with_row_padding(internvla_bin, tmp_path):
    """step > width × 3: each row carries 6 padding bytes that are not pixels."""
    ep = small_episode(CameraStream(CAM, "rgb8", row_padding=6))
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map())
    expect_observations(obs, ep)


@pytest.mark.parametrize("fmt", images.COMPRESSED_FORMATS)
def test_ros_compressed_image(internvla_bin, tmp_path, fmt):
    topic = "/camera/color/image_raw/compressed"
    cam = CameraStream(topic, fmt, compressed=True)
    ep = small_episode(cam, texture=0.6 if fmt == "png" else 0.08, hw=(48, 64))
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map(topic))
    expect_observations(obs, ep, exact_images=(fmt == "png"))


LAYOUTS = {
    "zstd": Layout(compression="zstd"),
    "lz4": Layout(compression="lz4"),
    "none": Layout(compression="none"),
    "zstd-4k-chunks": Layout(compression="zstd", chunk_size=4096),
    "unchunked": Layout(compression="none", chunked=False),
    "no-summary": Layout(compression="zstd", summary=False),
    "no-indexes": Layout(compression="lz4", indexes=False),
}


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_compression_and_layout(internvla_bin, tmp_path, layout):
    ep = small_episode(CameraStream(CAM, "bgr8"))
    path = write_ros2_episode(tmp_path / "ep.mcap", ep, layout=LAYOUTS[layout])
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map())
    expect_observations(obs, ep)


def test_joint_state_reordered_by_name(internvla_bin, tmp_path):
    """State and action publish their joints in other orders (and the state an extra finger joint);
    the dump gives them in the map's order."""
    ep = small_episode(
        state=JointStream(STATE, JOINTS, publish_order=["ee_pitch", "finger_joint1", "gripper", "ee_x", "ee_yaw",
                                                        "ee_z", "ee_roll", "ee_y"], extra={"finger_joint1": 0.5}),
        action=JointStream(ACTION, JOINTS, publish_order=["gripper", "ee_roll", "ee_y", "ee_x", "ee_z", "ee_pitch",
                                                          "ee_yaw"]))
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map())
    expect_observations(obs, ep)


def test_float64_multi_array_state(internvla_bin, tmp_path):
    """A header-less array state (field "data", no names), logged on the grid."""
    ep = small_episode(state=JointStream("/robot/state_array", JOINTS, kind="float64_multi_array", log_delay_ns=0))
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    _, obs = decode_run(internvla_bin, tmp_path, path,
                        small_map(state={"topic": "/robot/state_array", "field": "data"}))
    expect_observations(obs, ep)


def test_joint_trajectory_action(internvla_bin, tmp_path):
    """Recorded actions as trajectory_msgs/msg/JointTrajectory: the first point's positions."""
    ep = small_episode(action=JointStream("/arm_controller/joint_trajectory", JOINTS, kind="joint_trajectory"))
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map(
        action={"topic": "/arm_controller/joint_trajectory", "field": "position", "names": JOINTS}))
    expect_observations(obs, ep)


@pytest.mark.parametrize("zstd_storage", [False, True], ids=["plain", "zstd-storage"])
def test_rosbag2_directory(internvla_bin, tmp_path, zstd_storage):
    """A rosbag2 directory (metadata.yaml + bag.mcap) written by rosbags is one episode."""
    cam = CameraStream("/camera/color/image_raw/compressed", "png", compressed=True)
    ep = small_episode(cam)
    bag = write_rosbag2_episode(tmp_path / "bag", ep, zstd_storage=zstd_storage)
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))
    _, obs = decode_run(internvla_bin, tmp_path, bag, small_map(cam.topic))
    expect_observations(obs, ep)


FOXGLOVE_CASES = {
    "protobuf-raw-rgb8": ("protobuf", CameraStream("/cam/raw", "rgb8")),
    "protobuf-raw-bgra8": ("protobuf", CameraStream("/cam/raw", "bgra8")),
    "protobuf-compressed-png": ("protobuf", CameraStream("/cam/compressed", "png", compressed=True)),
    "json-raw-rgb8": ("json", CameraStream("/cam/raw", "rgb8")),
    "json-raw-mono8": ("json", CameraStream("/cam/raw", "mono8")),
    "json-compressed-png": ("json", CameraStream("/cam/compressed", "png", compressed=True)),
}


@pytest.mark.parametrize("case", list(FOXGLOVE_CASES))
def test_foxglove_images(internvla_bin, tmp_path, case):
    encoding, cam = FOXGLOVE_CASES[case]
    ep = small_episode(cam)
    path = write_foxglove_episode(tmp_path / "ep.mcap", ep, encoding=encoding)
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map(cam.topic))
    expect_observations(obs, ep)


def test_foxglove_compressed_jpeg(internvla_bin, tmp_path):
    cam = CameraStream("/cam/compressed", "jpeg", compressed=True)
    ep = small_episode(cam, texture=0.08, hw=(48, 64))
    path = write_foxglove_episode(tmp_path / "ep.mcap", ep, encoding="protobuf")
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map(cam.topic))
    expect_observations(obs, ep, exact_images=False)


@pytest.mark.parametrize("time_base", ["header", "log"])
def test_time_base(internvla_bin, tmp_path, time_base):
    """Every source logs 7 ms after its header stamp: time = "header" puts the observations on the
    header stamps, time = "log" on the log times."""
    delay = 7_000_000
    ep = small_episode(CameraStream(CAM, "rgb8", log_delay_ns=delay),
                       state=JointStream(STATE, JOINTS, log_delay_ns=delay))
    ep.action.log_delay_ns = delay
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    messages = [m for m in read_mcap(path).messages if m.topic in (CAM, STATE, ACTION)]
    assert all(m.log_time - (m.decoded.header.stamp.sec * 10**9 + m.decoded.header.stamp.nanosec) == delay
               for m in messages), "the writer did not put log times 7 ms after the stamps"
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map(time=time_base))
    stamps = [f.stamp_ns + (delay if time_base == "log" else 0) for f in ep.frames]
    expect_observations(obs, ep, stamps=stamps)


@pytest.mark.parametrize("source", ["topic", "metadata", "text"])
def test_instruction_sources(internvla_bin, tmp_path, source):
    ep = small_episode(metadata={"episode": {"task": "stack the cups", "operator": "nobody"}})
    ep.instruction = "wipe the table"  # on /robot/instruction
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    spec, want = {"topic": ({"topic": "/robot/instruction"}, "wipe the table"),
                  "metadata": ({"metadata": "task"}, "stack the cups"),
                  "text": ({"text": "open the drawer"}, "open the drawer")}[source]
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map(instruction=spec))
    expect_observations(obs, ep, instruction=want)


def test_without_action_map(internvla_bin, tmp_path):
    """[mcap.action] is optional: observations then carry no action."""
    ep = small_episode(action=None)
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    _, obs = decode_run(internvla_bin, tmp_path, path, small_map(action=None))
    expect_observations(obs, ep, action=False)


def test_camera_gap_is_skipped_and_counted(internvla_bin, tmp_path):
    """Camera frames 5, 6, 7 are dropped: no camera sample is within 50 ms of those ticks, so they
    are skipped and counted, and the other ticks are observations."""
    ep = small_episode()
    for k in (5, 6, 7):
        ep.frames[k].images.clear()
    path = write_ros2_episode(tmp_path / "ep.mcap", ep)
    run, obs = decode_run(internvla_bin, tmp_path, path, small_map())
    kept = [f for k, f in enumerate(ep.frames) if k not in (5, 6, 7)]
    expect_observations(obs, dataclasses.replace(ep, frames=kept))
    metrics = run.metrics()
    assert metrics["observations"] == len(kept), metrics["observations"]
    assert sum(metrics["skipped"].values()) == 3, f"skipped {metrics['skipped']}, expected 3 ticks in all"


# -------------------------------------------------------------------- (b) end to end on the fixture

def output_chunks(read) -> list[dict]:
    chunks = [m.decoded for m in read.topic("/internvla/chunk")]
    for c in chunks:
        assert set(c) >= {"observation_stamp_ns", "seed", "actions", "timings_ms"}, f"chunk keys {sorted(c)}"
    return sorted(chunks, key=lambda c: c["observation_stamp_ns"])


def joint_stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.fixture(scope="module")
def fixture_run(internvla_bin, tmp_path_factory):
    work = tmp_path_factory.mktemp("fixture_run")
    before = sha256(FIXTURE_EPISODE)
    run = infer(internvla_bin, FIXTURE_EPISODE, FIXTURE_EMBODIMENT, work,
                extra=["--every", EVERY, "--seed", SEED])
    return dict(run=run, input_hash_before=before, work=work)


@pytest.fixture(scope="module")
def fixture_out(fixture_run):
    run = fixture_run["run"]
    ok(run.result)
    return dict(run=run, read=read_mcap(run.out), obs=load_dump(run.dump), metrics=run.metrics(),
                input=read_mcap(FIXTURE_EPISODE))


def test_fixture_input_untouched(fixture_run):
    ok(fixture_run["run"].result)
    assert sha256(FIXTURE_EPISODE) == fixture_run["input_hash_before"]


def test_fixture_observations(fixture_out):
    obs, ep = fixture_out["obs"], fx.fixture_episode()
    assert len(obs) == fx.FRAMES
    expect_observations(obs, ep, exact_images=False, cams={"image": ep.cameras[0]}, instruction=fx.TASK)


def test_fixture_output_channels_and_metadata(fixture_out):
    read, inp = fixture_out["read"], fixture_out["input"]
    topics = read.topics()
    for topic, count in inp.topics().items():
        assert topics.get(topic) == count, f"input channel {topic}: {topics.get(topic)} messages out, {count} in"
        assert [m.data for m in read.topic(topic)] == [m.data for m in inp.topic(topic)], \
            f"{topic} was not copied as is"
        assert read.topic(topic)[0].schema == inp.topic(topic)[0].schema
    for topic in ("/internvla/action", "/internvla/chunk", "/internvla/inputs/image"):
        assert topic in topics, f"{topic} missing; output topics {sorted(topics)}"
    assert {m.schema for m in read.topic("/internvla/action")} == {"sensor_msgs/msg/JointState"}
    assert {m.message_encoding for m in read.topic("/internvla/action")} == {"cdr"}
    assert {m.message_encoding for m in read.topic("/internvla/chunk")} == {"json"}
    assert {(m.schema, m.schema_encoding, m.message_encoding) for m in read.topic("/internvla/inputs/image")} == {
        ("foxglove.RawImage", "protobuf", "protobuf")}
    meta = read.metadata.get("internvla")
    assert meta is not None, f"no 'internvla' metadata record; records {sorted(read.metadata)}"
    assert set(meta) >= {"bundle_hash", "embodiment", "runtime_version"}, sorted(meta)
    assert all(meta[k] for k in ("bundle_hash", "embodiment", "runtime_version")), meta
    assert "panda_tiny" in meta["embodiment"], meta["embodiment"][:200]


def test_fixture_action_messages(fixture_out):
    read, metrics = fixture_out["read"], fixture_out["metrics"]
    actions = read.topic("/internvla/action")
    chunks = output_chunks(read)
    assert metrics["observations"] == fx.FRAMES and metrics["chunks"] == fx.FRAMES // EVERY == len(chunks)
    assert len(actions) == fx.FRAMES, f"{len(actions)} /internvla/action messages, expected one per observation"
    for m in actions:
        assert list(m.decoded.name) == JOINTS, f"joint names {list(m.decoded.name)}"
    stamps = [joint_stamp(m.decoded) for m in actions]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps), "executed action times must increase"
    obs_stamps = [o.stamp_ns for o in fixture_out["obs"]]
    assert stamps == obs_stamps, f"executed action stamps {stamps[:3]}… ≠ observation stamps {obs_stamps[:3]}…"
    got = np.asarray([m.decoded.position for m in actions], np.float64)
    want = np.concatenate([np.asarray(c["actions"], np.float64)[:EVERY] for c in chunks])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6,
                               err_msg="action k·N+j must be chunk k's action j (no blending)")


def test_fixture_metrics(fixture_out):
    m, read, obs = fixture_out["metrics"], fixture_out["read"], fixture_out["obs"]
    assert set(m) >= METRIC_KEYS, f"metrics lack {sorted(METRIC_KEYS - set(m))}"
    assert m["observations"] == fx.FRAMES and m["chunks"] == fx.FRAMES // EVERY
    assert m["nan_count"] == 0 and isinstance(m["clip_count"], int) and m["clip_count"] >= 0
    assert isinstance(m["skipped"], dict) and sum(m["skipped"].values()) == 0, m["skipped"]
    assert [j["name"] for j in m["per_joint"]] == JOINTS, m["per_joint"]
    assert all(set(j) >= {"name", "mse", "mae"} for j in m["per_joint"]), m["per_joint"]
    # By horizon index over whole chunks; null where no recorded action lies that far ahead.
    ph = m["per_horizon_mse"]
    assert isinstance(ph, list) and 0 < len(ph) <= 50 and ph[0] is not None, ph
    assert all(v is None or v >= 0 for v in ph), ph
    assert set(m["seam_jump"]) >= {"mean", "max"} and 0 <= m["seam_jump"]["mean"] <= m["seam_jump"]["max"]
    assert set(m["latency_ms"]) >= {"p50", "p99"} and 0 < m["latency_ms"]["p50"] <= m["latency_ms"]["p99"]
    assert m["gripper_agreement"] is not None and 0.0 <= m["gripper_agreement"] <= 1.0, m["gripper_agreement"]
    assert m["mse_mean_predictor"] > 0
    # Independent recomputation from the output and the dumped recorded actions.
    pred = np.asarray([a.decoded.position for a in read.topic("/internvla/action")], np.float64)
    rec = np.asarray([o.action for o in obs], np.float64)
    err = pred - rec
    rel = dict(rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(m["mse"], float((err ** 2).mean()), **rel, err_msg="mse")
    np.testing.assert_allclose(m["mae"], float(np.abs(err).mean()), **rel, err_msg="mae")
    np.testing.assert_allclose([j["mse"] for j in m["per_joint"]], (err ** 2).mean(axis=0), **rel,
                               err_msg="per_joint mse")
    np.testing.assert_allclose([j["mae"] for j in m["per_joint"]], np.abs(err).mean(axis=0), **rel,
                               err_msg="per_joint mae")
    first = err[::EVERY]
    np.testing.assert_allclose(m["first_action_mse"], float((first ** 2).mean()), **rel, err_msg="first_action_mse")


def test_fixture_plot(fixture_out):
    png = fixture_out["run"].png_path
    assert png.is_file(), f"{png.name} missing"
    with Image.open(png) as img:
        assert img.format == "PNG" and img.width >= 200 and img.height >= 100, (img.format, img.size)


def act(binary: str, obs: Obs, seed: int, work: Path) -> dict:
    out = work / f"act_{obs.index:04}_{seed}.json"
    state = ",".join(repr(float(v)) for v in obs.state)
    ok(run_cli(binary, ["act", "--bundle", BUNDLE, "--image", f"image={obs.paths['image']}", f"--state={state}",
                        "--task", obs.instruction, "--seed", seed, "--out", out], work), "internvla act")
    return json.loads(out.read_text())


def test_fixture_chunks_match_act(internvla_bin, fixture_out, tmp_path):
    """Chunk k ran on observation k·N with seed S + k: `internvla act` on that dumped observation with
    that seed gives the same actions."""
    chunks, obs = output_chunks(fixture_out["read"]), fixture_out["obs"]
    assert [c["seed"] for c in chunks] == [SEED + k for k in range(len(chunks))], [c["seed"] for c in chunks]
    assert [c["observation_stamp_ns"] for c in chunks] == [obs[k * EVERY].stamp_ns for k in range(len(chunks))]
    for k in (0, 1):
        doc = act(internvla_bin, obs[k * EVERY], SEED + k, tmp_path)
        want, got = np.asarray(doc["actions"], np.float64), np.asarray(chunks[k]["actions"], np.float64)
        assert got.shape == want.shape == (50, len(JOINTS)), (got.shape, want.shape)
        diff = np.abs(got - want)
        assert diff.max() <= ACT_TOL, f"chunk {k}: max |Δ| {diff.max():.3e} vs internvla act at step " \
                                      f"{tuple(map(int, np.unravel_index(diff.argmax(), diff.shape)))}"
        if k == 0:
            bundle_hash = doc["header"]["bundle_hash"]
            assert fixture_out["read"].metadata["internvla"]["bundle_hash"] == bundle_hash


def test_fixture_model_inputs_are_the_padded_view(fixture_out):
    """/internvla/inputs/image: per chunk, the 224×224 resize-with-pad of the dumped frame."""
    import torch

    from internvla_training.a15 import resize_with_pad
    from internvla_training.a15.processing import u8_to_float
    read, obs, chunks = fixture_out["read"], fixture_out["obs"], output_chunks(fixture_out["read"])
    inputs = read.topic("/internvla/inputs/image")
    assert len(inputs) == len(chunks), f"{len(inputs)} input images for {len(chunks)} chunks"
    for k, m in enumerate(sorted(inputs, key=lambda m: m.log_time)):
        img = m.decoded
        assert (img.width, img.height) == (224, 224), (img.width, img.height)
        assert len(img.data) == img.step * img.height, "RawImage data length ≠ step × height"
        stamp = img.timestamp.seconds * 1_000_000_000 + img.timestamp.nanos
        assert stamp == chunks[k]["observation_stamp_ns"], "input image timestamp ≠ its chunk's observation stamp"
        with torch.no_grad():
            ref = resize_with_pad(u8_to_float(obs[k * EVERY].images["image"])).permute(1, 2, 0).numpy()
        if img.encoding == "rgb8":
            got = images.decode_raw(img.height, img.width, "rgb8", img.step, img.data).astype(np.int32)
            diff = np.abs(got - np.rint(ref * 255).astype(np.int32))
            assert diff.max() <= INPUT_U8_TOL, f"chunk {k}: max |Δ| {diff.max()} levels vs the reference padded view"
        else:
            assert img.encoding == "32FC3", f"input image encoding {img.encoding!r}: expected rgb8 or 32FC3"
            got = np.frombuffer(img.data, np.float32).reshape(224, img.step // 4)[:, :224 * 3].reshape(224, 224, 3)
            assert np.abs(got - ref).max() <= 1e-5


def comparable(run: Run) -> dict:
    """What must be identical between two runs with one seed: everything but the timings."""
    read = read_mcap(run.out)
    chunks = [{k: v for k, v in c.items() if k != "timings_ms"} for c in output_chunks(read)]
    metrics = {k: v for k, v in run.metrics().items() if k != "latency_ms"}
    channels = {t: [m.data for m in read.topic(t)] for t in read.topics() if t != "/internvla/chunk"}
    meta = read.metadata
    return dict(chunks=chunks, metrics=metrics, channels=channels, metadata=meta)


def test_fixture_rerun_is_identical(internvla_bin, fixture_out, tmp_path):
    again = infer(internvla_bin, FIXTURE_EPISODE, FIXTURE_EMBODIMENT, tmp_path,
                  extra=["--every", EVERY, "--seed", SEED])
    ok(again.result)
    a, b = comparable(fixture_out["run"]), comparable(again)
    for key in a:
        assert a[key] == b[key], f"a rerun with --seed {SEED} gave different {key}"
    other = infer(internvla_bin, FIXTURE_EPISODE, FIXTURE_EMBODIMENT, tmp_path, dump=False, name="other_seed",
                  extra=["--every", EVERY, "--seed", SEED + 100])
    ok(other.result)
    assert output_chunks(read_mcap(other.out))[0]["actions"] != a["chunks"][0]["actions"], "--seed had no effect"


def test_default_output_names(internvla_bin, tmp_path):
    """Without --out: STEM.internvla.mcap, STEM.internvla.metrics.json and STEM.internvla.png in the
    cwd, and nothing else there or beside the input."""
    src, cwd = tmp_path / "in", tmp_path / "cwd"
    src.mkdir()
    cwd.mkdir()
    shutil.copy(FIXTURE_EPISODE, src / "take_03.mcap")
    ok(run_cli(internvla_bin, ["infer", src / "take_03.mcap", "--bundle", BUNDLE, "--embodiment", FIXTURE_EMBODIMENT,
                               "--seed", SEED], cwd))
    assert listing(cwd) == {"take_03.internvla.mcap", "take_03.internvla.metrics.json", "take_03.internvla.png"}, \
        sorted(listing(cwd))
    assert listing(src) == {"take_03.mcap"}, sorted(listing(src))
    assert read_mcap(cwd / "take_03.internvla.mcap").topic("/internvla/action")


def test_suggest_map(internvla_bin, tmp_path):
    result = ok(run_cli(internvla_bin, ["infer", "--suggest-map", FIXTURE_EPISODE], tmp_path), "--suggest-map")
    text = result.stdout
    assert "[mcap]" in text, text
    for topic in (fx.CAMERA_TOPIC, fx.STATE_TOPIC, fx.ACTION_TOPIC, fx.INSTRUCTION_TOPIC):
        assert topic in text, f"the suggested map does not mention {topic}:\n{text}"
    for name in JOINTS:
        assert name in text, f"the suggested map does not list joint {name}:\n{text}"
    assert listing(tmp_path) == set(), f"--suggest-map wrote files: {sorted(listing(tmp_path))}"


def test_mcap_doctor(fixture_out):
    doctor = shutil.which("mcap")
    if doctor is None:
        pytest.skip("no `mcap` CLI (the Go tool `mcap doctor`) on this machine; the output is checked by the "
                    "Python reader (CRCs validated) instead")
    result = subprocess.run([doctor, "doctor", str(fixture_out["run"].out)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr


# ------------------------------------------------------------------------------------ (c) batch mode

def test_batch_directory_matches_single_runs(internvla_bin, tmp_path):
    batch, out_batch, out_single = tmp_path / "episodes", tmp_path / "out_batch", tmp_path / "out_single"
    for d in (batch, out_batch, out_single):
        d.mkdir()
    shutil.copy(FIXTURE_EPISODE, batch / "ep_a.mcap")
    write_ros2_episode(batch / "ep_b.mcap", fx.fixture_episode(frames=20, seed=5, t0_ns=grid(1)[0] + 3_600 * 10**9),
                       layout=fx.LAYOUT)
    common = ["--bundle", BUNDLE, "--embodiment", FIXTURE_EMBODIMENT, "--every", EVERY, "--seed", SEED]
    ok(run_cli(internvla_bin, ["infer", batch, *common], out_batch))
    for stem in ("ep_a", "ep_b"):
        ok(run_cli(internvla_bin, ["infer", batch / f"{stem}.mcap", *common], out_single))
    want = {f"{s}.internvla{x}" for s in ("ep_a", "ep_b") for x in (".mcap", ".metrics.json", ".png")}
    # A batch also writes the aggregate over its episodes.
    assert listing(out_batch) == want | {"batch.internvla.metrics.json"}, sorted(listing(out_batch))
    assert listing(out_single) == want, sorted(listing(out_single))
    aggregate = json.loads((out_batch / "batch.internvla.metrics.json").read_text())
    assert [Path(e["episode"]).name for e in aggregate["episodes"]] == ["ep_a.mcap", "ep_b.mcap"]
    per_episode = [json.loads((out_batch / f"{s}.internvla.metrics.json").read_text()) for s in ("ep_a", "ep_b")]
    weights = [m["observations"] for m in per_episode]
    want_mse = sum(m["mse"] * w for m, w in zip(per_episode, weights)) / sum(weights)
    assert aggregate["mse"] == pytest.approx(want_mse, rel=1e-12)
    assert aggregate["chunks"] == sum(m["chunks"] for m in per_episode)
    for stem in ("ep_a", "ep_b"):
        a = comparable(Run(None, out_batch / f"{stem}.internvla.mcap", None))
        b = comparable(Run(None, out_single / f"{stem}.internvla.mcap", None))
        for key in a:
            assert a[key] == b[key], f"{stem}: the batch run's {key} differs from the single run's"
    assert comparable(Run(None, out_batch / "ep_b.internvla.mcap", None))["metrics"]["observations"] == 20


# ------------------------------------------------------------------------------------- (d) bad input

def bad_crc_episode(folder: Path) -> Path:
    """An uncompressed, chunked file whose first chunk has one flipped byte inside an image."""
    ep = small_episode(CameraStream(CAM, "rgb8"), texture=0.6)
    path = write_ros2_episode(folder / "episode.mcap", ep, layout=Layout(compression="none", chunk_size=16 * 1024))
    summary = read_mcap(path).summary
    chunk = summary.chunk_indexes[0]
    raw = bytearray(path.read_bytes())
    pixels = images.raw_image(ep.frames[0].images[CAM], "rgb8").data
    at = raw.find(pixels, chunk.chunk_start_offset, chunk.chunk_start_offset + chunk.chunk_length)
    assert at > 0, "the first frame is not in the first chunk"
    crc_field = chunk.chunk_start_offset + 1 + 8 + 8 + 8 + 8
    assert int.from_bytes(raw[crc_field:crc_field + 4], "little") != 0, "the chunk has no CRC to break"
    raw[at + len(pixels) // 2] ^= 0x5A
    path.write_bytes(bytes(raw))
    return path


def mutated_episode(folder: Path, ep: Episode, mutate) -> Path:
    messages = ros2_messages(ep)
    for m in messages:
        mutate(m)
    return write_ros2_messages(folder / "episode.mcap", messages)


def case_truncated(folder):
    raw = FIXTURE_EPISODE.read_bytes()
    (folder / "episode.mcap").write_bytes(raw[: int(len(raw) * 0.6)])
    return folder / "episode.mcap", fx.fixture_map(), [["episode.mcap"], ["truncat", "unexpected end", "eof",
                                                                          "end of file", "incomplete"]]


def case_bad_crc(folder):
    return bad_crc_episode(folder), small_map(), [["crc", "checksum"]]


def case_not_mcap(folder):
    path = folder / "episode.mcap"
    Image.fromarray(moving_scene(1, 32, 32)[0]).save(path, format="PNG")
    return path, fx.fixture_map(), [["episode.mcap"], ["mcap", "magic"]]


def case_missing_topic(folder):
    shutil.copy(FIXTURE_EPISODE, folder / "episode.mcap")
    topics = sorted(read_mcap(FIXTURE_EPISODE).topics())
    return (folder / "episode.mcap", fx.fixture_map(cameras={"image": "/camera/rear/compressed"}),
            [["/camera/rear/compressed"]] + [[t] for t in topics])


def case_unsupported_schema(folder):
    ep = small_episode()
    messages = ros2_messages(ep)
    for f in ep.frames:
        pose = {"header": {"stamp": split_ns(f.stamp_ns), "frame_id": "base"},
                "pose": {"position": {"x": 0.1, "y": 0.2, "z": 0.3},
                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
        messages.append(dataclasses.replace(messages[0], topic="/robot/pose", datatype="geometry_msgs/msg/PoseStamped",
                                            msg=pose, log_time=f.stamp_ns + 1, publish_time=f.stamp_ns + 1))
    messages.sort(key=lambda m: m.log_time)
    path = write_ros2_messages(folder / "episode.mcap", messages)
    return path, small_map(state={"topic": "/robot/pose", "field": "position", "names": JOINTS}), [
        ["geometry_msgs/msg/PoseStamped"], ["/robot/pose"]]


def case_unsupported_encoding(folder):
    def to_16uc1(m):
        if m.topic == CAM:
            m.msg.update(encoding="16UC1", step=2 * m.msg["width"], data=bytes(2 * m.msg["width"] * m.msg["height"]))
    return mutated_episode(folder, small_episode(), to_16uc1), small_map(), [["16UC1"], [CAM]]


def case_image_length(folder):
    ep = small_episode()
    h, w = ep.frames[0].images[CAM].shape[:2]
    expected, short = h * w * 3, (h - 1) * w * 3

    def cut(m):
        if m.topic == CAM and m.sequence == 3:
            m.msg["data"] = m.msg["data"][:short]
    return mutated_episode(folder, ep, cut), small_map(), [[CAM], [str(expected)], [str(short)]]


def case_missing_joint(folder):
    def drop_gripper(m):
        if m.topic == STATE:
            i = m.msg["name"].index("gripper")
            for key in ("name", "position", "velocity"):
                del m.msg[key][i]
    return mutated_episode(folder, small_episode(), drop_gripper), small_map(), [["gripper"], [STATE]]


def case_no_aligned_observation(folder):
    ep = small_episode()
    for k, f in enumerate(ep.frames):
        if k >= 5:
            f.images.clear()
        if k < 8:
            f.state = None
    return write_ros2_episode(folder / "episode.mcap", ep), small_map(), [["observation"]]


def case_out_is_input(folder):
    shutil.copy(FIXTURE_EPISODE, folder / "episode.mcap")
    return (folder / "episode.mcap", fx.fixture_map(), [["--out", "same", "input", "overwrite"]],
            ["--out", folder / "episode.mcap"])


BAD_INPUTS = {
    "truncated": case_truncated, "bad-chunk-crc": case_bad_crc, "not-mcap": case_not_mcap,
    "missing-topic": case_missing_topic, "unsupported-schema": case_unsupported_schema,
    "unsupported-image-encoding": case_unsupported_encoding, "image-data-length": case_image_length,
    "joint-state-missing-name": case_missing_joint, "no-aligned-observation": case_no_aligned_observation,
    "out-equals-input": case_out_is_input,
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input(internvla_bin, tmp_path, case):
    folder = tmp_path / "work"
    folder.mkdir()
    made = BAD_INPUTS[case](folder)
    path, map_args, groups = made[:3]
    extra = made[3] if len(made) > 3 else []
    emb = write_embodiment(tmp_path / "embodiment.toml", **map_args)
    before, files = sha256(path), listing(folder)
    result = run_cli(internvla_bin, ["infer", path, "--bundle", BUNDLE, "--embodiment", emb, *extra], folder)
    message = result.stdout + result.stderr
    assert result.returncode != 0, f"{case}: infer exited 0 on bad input:\n{message[-3000:]}"
    assert "panicked" not in message, f"{case}: a panic is not a clear error:\n{message[-3000:]}"
    low = message.lower()
    for group in groups:
        assert any(str(word).lower() in low for word in group), \
            f"{case}: the error should mention {' or '.join(map(repr, group))}:\n{message[-3000:]}"
    assert listing(folder) == files, f"{case}: files left behind: {sorted(listing(folder) - files)}"
    assert sha256(path) == before, f"{case}: the input was modified"


# --------------------------------------------------------- the writers themselves (no binary needed)

def check_read_back(read_images, read_states, ep: Episode) -> None:
    cam = ep.cameras[0]
    assert len(read_images) == len(ep.frames)
    for (stamp, rgb), f in zip(read_images, ep.frames):
        assert stamp == f.stamp_ns
        want = cam.decoded(f.images[cam.topic])
        np.testing.assert_array_equal(rgb, want, err_msg=f"{cam.encoding} read back")
    for (names, values), f in zip(read_states, ep.frames):
        got = dict(zip(names, values))
        np.testing.assert_array_equal([got[n] for n in JOINTS], f.state)


def ros_image_rgb(msg) -> np.ndarray:
    if hasattr(msg, "format"):
        return images.decode_compressed(bytes(msg.data))
    return images.decode_raw(msg.height, msg.width, msg.encoding, msg.step, bytes(msg.data))


WRITER_CASES = ["ros2-" + e for e in images.RAW_ENCODINGS] + ["ros2-png", "ros2-jpeg", "ros2-padded"] + \
    ["ros2-layout-" + k for k in LAYOUTS] + ["rosbag2", "rosbag2-zstd"] + list(FOXGLOVE_CASES)


@pytest.mark.parametrize("case", WRITER_CASES)
def test_writers_read_back(tmp_path, case):
    """Each writer's file, read back by the Python libraries, holds the episode (so a runtime
    failure above is the runtime's)."""
    if case in FOXGLOVE_CASES:
        encoding, cam = FOXGLOVE_CASES[case]
        ep = small_episode(cam, n=4)
        read = read_mcap(write_foxglove_episode(tmp_path / "ep.mcap", ep, encoding=encoding))
        assert read.profile == ""
        imgs = []
        for m in read.topic(cam.topic):
            d = m.decoded
            if encoding == "json":
                stamp = d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"]
                data = base64.b64decode(d["data"])
                rgb = images.decode_compressed(data) if cam.compressed else \
                    images.decode_raw(d["height"], d["width"], d["encoding"], d["step"], data)
            else:
                stamp = d.timestamp.seconds * 10**9 + d.timestamp.nanos
                rgb = images.decode_compressed(d.data) if cam.compressed else \
                    images.decode_raw(d.height, d.width, d.encoding, d.step, d.data)
            imgs.append((stamp, rgb))
            assert m.log_time == stamp + cam.log_delay_ns
        states = [(m.decoded.name, m.decoded.position) for m in read.topic(STATE)]
        return check_read_back(imgs, states, ep)
    if case.startswith("rosbag2"):
        cam = CameraStream(CAM, "bgra8")
        ep = small_episode(cam, n=4)
        bag = write_rosbag2_episode(tmp_path / "bag", ep, zstd_storage=case.endswith("zstd"))
        msgs = read_bag(bag)
        imgs = [(joint_stamp(d), ros_image_rgb(d)) for t, _, _, d in msgs if t == CAM]
        states = [(list(d.name), list(d.position)) for t, _, _, d in msgs if t == STATE]
        assert [d.data for t, _, _, d in msgs if t == "/robot/instruction"] == [TASK]
        return check_read_back(imgs, states, ep)
    layout = Layout()
    if case.startswith("ros2-layout-"):
        cam, layout = CameraStream(CAM, "rgb8"), LAYOUTS[case.removeprefix("ros2-layout-")]
    elif case == "ros2-padded":
        cam = CameraStream(CAM, "rgb8", row_padding=6)
    elif case in ("ros2-png", "ros2-jpeg"):
        cam = CameraStream(CAM, case.removeprefix("ros2-"), compressed=True)
    else:
        cam = CameraStream(CAM, case.removeprefix("ros2-"))
    ep = small_episode(cam, n=4, metadata={"episode": {"task": TASK}})
    path = write_ros2_episode(tmp_path / "ep.mcap", ep, layout=layout)
    read = read_mcap(path)
    assert read.profile == "ros2"
    assert (read.summary is None) == (not layout.summary)
    if layout.summary and layout.indexes and layout.chunked:
        assert {c.compression for c in read.summary.chunk_indexes} == {"" if layout.compression == "none"
                                                                       else layout.compression}
        assert read.metadata == {"episode": {"task": TASK}}
    imgs = [(joint_stamp(m.decoded), ros_image_rgb(m.decoded)) for m in read.topic(CAM)]
    states = [(list(m.decoded.name), list(m.decoded.position)) for m in read.topic(STATE)]
    for m in read.topic(CAM):
        assert m.log_time == joint_stamp(m.decoded) + cam.log_delay_ns
        assert m.schema == ("sensor_msgs/msg/CompressedImage" if cam.compressed else "sensor_msgs/msg/Image")
    check_read_back(imgs, states, ep)


def test_fixture_episode_layout():
    """The committed fixture: its size, topics, counts and the reordered joint names."""
    total = sum(p.stat().st_size for p in FIXTURE_DIR.iterdir())
    assert total < FIXTURE_MAX_BYTES, f"{FIXTURE_DIR} is {total} bytes"
    read = read_mcap(FIXTURE_EPISODE)
    assert read.topics() == {fx.CAMERA_TOPIC: 40, fx.STATE_TOPIC: 40, fx.ACTION_TOPIC: 40, fx.INSTRUCTION_TOPIC: 1,
                             fx.CAMERA_INFO_TOPIC: 4}
    assert list(read.topic(fx.STATE_TOPIC)[0].decoded.name) == fx.STATE_PUBLISH_ORDER != JOINTS
    assert read.topic(fx.INSTRUCTION_TOPIC)[0].decoded.data == fx.TASK
    frame = images.decode_compressed(read.topic(fx.CAMERA_TOPIC)[0].decoded.data)
    assert frame.shape == (fx.HEIGHT, fx.WIDTH, 3)
    stats = json.loads((BUNDLE / "stats.json").read_text())["panda"]
    lo = np.array(stats["state.ee_pose"]["min"] + stats["state.gripper"]["min"])
    hi = np.array(stats["state.ee_pose"]["max"] + stats["state.gripper"]["max"])
    for m in read.topic(fx.STATE_TOPIC):
        got = dict(zip(m.decoded.name, m.decoded.position))
        v = np.array([got[n] for n in JOINTS])
        assert np.all(v >= lo) and np.all(v <= hi), f"state {v} outside the stats' [min, max]"
    emb = (FIXTURE_DIR / "embodiment.toml").read_text()
    assert emb.startswith((BUNDLE / "embodiment.toml").read_text().rstrip("\n")), \
        "the embodiment must be the bundle's, followed by the [mcap] map"


def test_fixture_is_reproducible(capsys):
    """`python -m internvla_training.episodes.fixture --check`: the generator rewrites the same bytes."""
    assert fx.main(["--check"]) == 0, capsys.readouterr().out
