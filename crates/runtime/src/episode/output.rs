//! The output MCAP: every channel and message of the input, plus
//! - `/internvla/action`: `sensor_msgs/msg/JointState` (CDR) with the recorded action's joint
//!   names, one message per executed action time, so Foxglove's Plot overlays them;
//! - `/internvla/chunk`: JSON {observation_stamp_ns, seed, actions [horizon][D], timings_ms};
//! - `/internvla/inputs/CAMERA`: `foxglove.RawImage` (protobuf), the padded view the model saw;
//! - a metadata record `internvla` (bundle hash, embodiment, runtime version).

use super::decode::{JointStateMsg, RosHeader, RosTime};
use super::episode_err;
use super::read::EpisodeFiles;
use crate::error::{Result, RuntimeError};
use internvla_model::policy::RgbImage;
use prost::Message as _;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::sync::Arc;

const JOINT_STATE_MSGDEF: &str = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

const CHUNK_SCHEMA: &str = r#"{"type":"object","title":"internvla.Chunk","properties":{"observation_stamp_ns":{"type":"integer"},"seed":{"type":"integer"},"actions":{"type":"array","items":{"type":"array","items":{"type":"number"}}},"timings_ms":{"type":"object"}}}"#;

/// `foxglove.RawImage` with Foxglove's field numbers (foxglove/RawImage.proto).
#[derive(Clone, PartialEq, prost::Message)]
struct RawImageProto {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<prost_types::Timestamp>,
    #[prost(string, tag = "7")]
    frame_id: String,
    #[prost(fixed32, tag = "2")]
    width: u32,
    #[prost(fixed32, tag = "3")]
    height: u32,
    #[prost(string, tag = "4")]
    encoding: String,
    #[prost(fixed32, tag = "5")]
    step: u32,
    #[prost(bytes = "vec", tag = "6")]
    data: Vec<u8>,
}

/// The FileDescriptorSet of `foxglove.RawImage` (and `google.protobuf.Timestamp`), the schema
/// data a protobuf channel carries.
fn raw_image_descriptor() -> Vec<u8> {
    use prost_types::field_descriptor_proto::{Label, Type};
    use prost_types::{
        DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet,
    };
    let field =
        |name: &str, number: i32, kind: Type, type_name: Option<&str>| FieldDescriptorProto {
            name: Some(name.into()),
            number: Some(number),
            label: Some(Label::Optional as i32),
            r#type: Some(kind as i32),
            type_name: type_name.map(str::to_string),
            json_name: Some(name.into()),
            ..Default::default()
        };
    let timestamp = FileDescriptorProto {
        name: Some("google/protobuf/timestamp.proto".into()),
        package: Some("google.protobuf".into()),
        message_type: vec![DescriptorProto {
            name: Some("Timestamp".into()),
            field: vec![
                field("seconds", 1, Type::Int64, None),
                field("nanos", 2, Type::Int32, None),
            ],
            ..Default::default()
        }],
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    let raw = FileDescriptorProto {
        name: Some("foxglove/RawImage.proto".into()),
        package: Some("foxglove".into()),
        dependency: vec!["google/protobuf/timestamp.proto".into()],
        message_type: vec![DescriptorProto {
            name: Some("RawImage".into()),
            field: vec![
                field(
                    "timestamp",
                    1,
                    Type::Message,
                    Some(".google.protobuf.Timestamp"),
                ),
                field("frame_id", 7, Type::String, None),
                field("width", 2, Type::Fixed32, None),
                field("height", 3, Type::Fixed32, None),
                field("encoding", 4, Type::String, None),
                field("step", 5, Type::Fixed32, None),
                field("data", 6, Type::Bytes, None),
            ],
            ..Default::default()
        }],
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    FileDescriptorSet {
        file: vec![timestamp, raw],
    }
    .encode_to_vec()
}

/// What the replay adds to the episode.
pub struct Additions<'a> {
    /// (time ns, joint values) of each executed action.
    pub actions: Vec<(u64, Vec<f32>)>,
    /// Joint names of `/internvla/action`.
    pub joint_names: &'a [String],
    /// (time ns, JSON) of each chunk.
    pub chunks: Vec<(u64, String)>,
    /// (camera, time ns, padded view) of each chunk's inputs.
    pub inputs: Vec<(String, u64, RgbImage)>,
    /// The `internvla` metadata record.
    pub metadata: BTreeMap<String, String>,
}

fn write_err(path: &Path, e: impl std::fmt::Display) -> RuntimeError {
    episode_err(path, format!("writing the output MCAP: {e}"))
}

/// Writes the input's messages and the additions to `out` (a new file).
pub fn write(input: &EpisodeFiles, additions: &Additions<'_>, out: &Path) -> Result<()> {
    let file = std::fs::File::create(out).map_err(|e| RuntimeError::io(out, e))?;
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .library(format!("internvla {}", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))
        .map_err(|e| write_err(out, e))?;
    copy_input(input, &mut w, out)?;
    let e = |err: mcap::McapError| write_err(out, err);
    let js = w
        .add_schema(
            "sensor_msgs/msg/JointState",
            "ros2msg",
            JOINT_STATE_MSGDEF.as_bytes(),
        )
        .map_err(e)?;
    let action = w
        .add_channel(js, "/internvla/action", "cdr", &BTreeMap::new())
        .map_err(e)?;
    for (seq, (t, values)) in additions.actions.iter().enumerate() {
        let msg = JointStateMsg {
            header: RosHeader {
                stamp: RosTime::from_ns(*t),
                frame_id: String::new(),
            },
            name: additions.joint_names.to_vec(),
            position: values.iter().map(|&v| f64::from(v)).collect(),
            velocity: Vec::new(),
            effort: Vec::new(),
        };
        let bytes = cdr::serialize::<_, _, cdr::CdrLe>(&msg, cdr::Infinite)
            .map_err(|err| write_err(out, err))?;
        write_known(&mut w, action, seq, *t, &bytes, out)?;
    }
    let cs = w
        .add_schema("internvla.Chunk", "jsonschema", CHUNK_SCHEMA.as_bytes())
        .map_err(e)?;
    let chunk = w
        .add_channel(cs, "/internvla/chunk", "json", &BTreeMap::new())
        .map_err(e)?;
    for (seq, (t, json)) in additions.chunks.iter().enumerate() {
        write_known(&mut w, chunk, seq, *t, json.as_bytes(), out)?;
    }
    let mut input_channels: BTreeMap<String, u16> = BTreeMap::new();
    if !additions.inputs.is_empty() {
        let rs = w
            .add_schema("foxglove.RawImage", "protobuf", &raw_image_descriptor())
            .map_err(e)?;
        for (seq, (camera, t, view)) in additions.inputs.iter().enumerate() {
            let id = match input_channels.get(camera) {
                Some(id) => *id,
                None => {
                    let topic = format!("/internvla/inputs/{camera}");
                    let id = w
                        .add_channel(rs, &topic, "protobuf", &BTreeMap::new())
                        .map_err(e)?;
                    input_channels.insert(camera.clone(), id);
                    id
                }
            };
            let msg = RawImageProto {
                timestamp: Some(prost_types::Timestamp {
                    seconds: (*t / 1_000_000_000) as i64,
                    nanos: (*t % 1_000_000_000) as i32,
                }),
                frame_id: camera.clone(),
                width: view.width() as u32,
                height: view.height() as u32,
                encoding: "rgb8".into(),
                step: 3 * view.width() as u32,
                data: view.data().to_vec(),
            };
            write_known(&mut w, id, seq, *t, &msg.encode_to_vec(), out)?;
        }
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "internvla".into(),
        metadata: additions.metadata.clone(),
    })
    .map_err(e)?;
    w.finish().map_err(e)?;
    Ok(())
}

fn write_known<W: Write + Seek>(
    w: &mut mcap::Writer<W>,
    channel_id: u16,
    seq: usize,
    t: u64,
    data: &[u8],
    out: &Path,
) -> Result<()> {
    let header = mcap::records::MessageHeader {
        channel_id,
        sequence: seq as u32,
        log_time: t,
        publish_time: t,
    };
    w.write_to_known_channel(&header, data)
        .map_err(|e| write_err(out, e))
}

/// Every message of the input, on its own channel (schemas and channels are re-registered by
/// content, so ids may change; topics, metadata and payloads do not).
fn copy_input<W: Write + Seek>(
    input: &EpisodeFiles,
    w: &mut mcap::Writer<W>,
    out: &Path,
) -> Result<()> {
    for (file, bytes) in &input.maps {
        let stream = mcap::MessageStream::new(bytes).map_err(|e| write_err(out, e))?;
        for message in stream {
            let message = message.map_err(|e| episode_err(file, format!("cannot read: {e}")))?;
            let copy = mcap::Message {
                channel: Arc::clone(&message.channel),
                sequence: message.sequence,
                log_time: message.log_time,
                publish_time: message.publish_time,
                data: Cow::Borrowed(&message.data[..]),
            };
            w.write(&copy).map_err(|e| write_err(out, e))?;
        }
        for record in mcap::read::LinearReader::new(bytes).map_err(|e| write_err(out, e))? {
            if let Ok(mcap::records::Record::Metadata(m)) = record {
                w.write_metadata(&m).map_err(|e| write_err(out, e))?;
            }
        }
    }
    Ok(())
}
