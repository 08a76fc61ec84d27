//! Message payloads → values (ecosystem.md §3): ROS 2 CDR through serde structs that mirror the
//! `.msg` files (`cdr` crate), Foxglove protobuf through the schema's own descriptor set
//! (`prost-reflect`, so field numbers come from the file), Foxglove JSON through serde_json.
//!
//! A [`ChannelDecoder`] is built once per channel from its schema name and encodings; a schema or
//! encoding it does not know is refused then, naming both.

use super::map::VectorSource;
use base64::Engine;
use internvla_model::policy::{PixelFormat, RgbImage};
use prost_reflect::{DescriptorPool, DynamicMessage, MessageDescriptor, ReflectMessage, Value};
use serde::Deserialize;

/// `builtin_interfaces/msg/Time`.
#[derive(Deserialize, serde::Serialize, Clone, Copy, Debug, Default)]
pub struct RosTime {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

impl RosTime {
    fn ns(self) -> Option<u64> {
        let ns = i128::from(self.sec) * 1_000_000_000 + i128::from(self.nanosec);
        // A zero stamp means "not set" in ROS; fall back to log time then.
        u64::try_from(ns).ok().filter(|&v| v > 0)
    }

    /// The stamp of `ns` nanoseconds.
    pub fn from_ns(ns: u64) -> Self {
        RosTime {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Deserialize, serde::Serialize, Clone, Debug, Default)]
pub struct RosHeader {
    /// Acquisition time.
    pub stamp: RosTime,
    /// Frame of reference.
    pub frame_id: String,
}

#[derive(Deserialize)]
struct ImageMsg {
    header: RosHeader,
    height: u32,
    width: u32,
    encoding: String,
    _is_bigendian: u8,
    step: u32,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

#[derive(Deserialize)]
struct CompressedImageMsg {
    header: RosHeader,
    format: String,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Deserialize, serde::Serialize, Clone, Debug, Default)]
pub struct JointStateMsg {
    /// Stamp and frame.
    pub header: RosHeader,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions.
    pub position: Vec<f64>,
    /// Velocities.
    pub velocity: Vec<f64>,
    /// Efforts.
    pub effort: Vec<f64>,
}

#[derive(Deserialize)]
struct StringMsg {
    data: String,
}

#[derive(Deserialize)]
struct RosMultiArrayDimension {
    _label: String,
    _size: u32,
    _stride: u32,
}

#[derive(Deserialize)]
struct RosMultiArrayLayout {
    _dim: Vec<RosMultiArrayDimension>,
    _data_offset: u32,
}

#[derive(Deserialize)]
struct Float64MultiArrayMsg {
    _layout: RosMultiArrayLayout,
    data: Vec<f64>,
}

#[derive(Deserialize)]
struct RosDuration {
    _sec: i32,
    _nanosec: u32,
}

#[derive(Deserialize)]
struct RosTrajectoryPoint {
    positions: Vec<f64>,
    velocities: Vec<f64>,
    accelerations: Vec<f64>,
    effort: Vec<f64>,
    _time_from_start: RosDuration,
}

#[derive(Deserialize)]
struct JointTrajectoryMsg {
    header: RosHeader,
    joint_names: Vec<String>,
    points: Vec<RosTrajectoryPoint>,
}

#[derive(Deserialize)]
struct FoxgloveJsonTime {
    sec: u64,
    nsec: u64,
}

#[derive(Deserialize)]
struct FoxgloveJsonRawImage {
    timestamp: Option<FoxgloveJsonTime>,
    width: u32,
    height: u32,
    encoding: String,
    step: u32,
    data: String,
}

#[derive(Deserialize)]
struct FoxgloveJsonCompressedImage {
    timestamp: Option<FoxgloveJsonTime>,
    data: String,
    format: String,
}

/// How one channel's payloads are read.
#[derive(Clone, Debug)]
pub enum ChannelDecoder {
    /// `sensor_msgs/msg/Image` (CDR).
    RosImage,
    /// `sensor_msgs/msg/CompressedImage` (CDR).
    RosCompressedImage,
    /// `sensor_msgs/msg/JointState` (CDR).
    RosJointState,
    /// `std_msgs/msg/String` (CDR).
    RosString,
    /// `std_msgs/msg/Float64MultiArray` (CDR).
    RosFloat64MultiArray,
    /// `trajectory_msgs/msg/JointTrajectory` (CDR): its first point.
    RosJointTrajectory,
    /// `foxglove.RawImage` in protobuf, with the descriptor from the schema.
    FoxgloveRawImageProto(MessageDescriptor),
    /// `foxglove.CompressedImage` in protobuf.
    FoxgloveCompressedImageProto(MessageDescriptor),
    /// `foxglove.RawImage` in JSON.
    FoxgloveRawImageJson,
    /// `foxglove.CompressedImage` in JSON.
    FoxgloveCompressedImageJson,
}

/// The schema names this reader decodes, for error messages.
pub const KNOWN_SCHEMAS: &str = "sensor_msgs/msg/Image, sensor_msgs/msg/CompressedImage, \
sensor_msgs/msg/JointState, std_msgs/msg/String, std_msgs/msg/Float64MultiArray, \
trajectory_msgs/msg/JointTrajectory (cdr); foxglove.RawImage, foxglove.CompressedImage (protobuf, json)";

impl ChannelDecoder {
    /// The decoder for a channel, or why there is none.
    pub fn new(
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Result<Self, String> {
        let unknown = || {
            format!(
                "schema \"{schema_name}\" ({}) with message encoding \"{message_encoding}\" is not decoded; decoded are: {KNOWN_SCHEMAS}",
                if schema_encoding.is_empty() { "no schema encoding" } else { schema_encoding }
            )
        };
        match message_encoding {
            "cdr" => Ok(match schema_name {
                "sensor_msgs/msg/Image" => ChannelDecoder::RosImage,
                "sensor_msgs/msg/CompressedImage" => ChannelDecoder::RosCompressedImage,
                "sensor_msgs/msg/JointState" => ChannelDecoder::RosJointState,
                "std_msgs/msg/String" => ChannelDecoder::RosString,
                "std_msgs/msg/Float64MultiArray" => ChannelDecoder::RosFloat64MultiArray,
                "trajectory_msgs/msg/JointTrajectory" => ChannelDecoder::RosJointTrajectory,
                _ => return Err(unknown()),
            }),
            "protobuf" => {
                let descriptor = || -> Result<MessageDescriptor, String> {
                    let pool = DescriptorPool::decode(schema_data).map_err(|e| {
                        format!(
                            "schema \"{schema_name}\": its FileDescriptorSet does not parse: {e}"
                        )
                    })?;
                    pool.get_message_by_name(schema_name).ok_or_else(|| {
                        format!("schema \"{schema_name}\": its descriptor set does not define it")
                    })
                };
                match schema_name {
                    "foxglove.RawImage" => Ok(ChannelDecoder::FoxgloveRawImageProto(descriptor()?)),
                    "foxglove.CompressedImage" => {
                        Ok(ChannelDecoder::FoxgloveCompressedImageProto(descriptor()?))
                    }
                    _ => Err(unknown()),
                }
            }
            "json" => match schema_name {
                "foxglove.RawImage" => Ok(ChannelDecoder::FoxgloveRawImageJson),
                "foxglove.CompressedImage" => Ok(ChannelDecoder::FoxgloveCompressedImageJson),
                _ => Err(unknown()),
            },
            _ => Err(unknown()),
        }
    }

    /// Whether this channel carries images.
    pub fn is_image(&self) -> bool {
        use ChannelDecoder::*;
        matches!(
            self,
            RosImage
                | RosCompressedImage
                | FoxgloveRawImageProto(_)
                | FoxgloveCompressedImageProto(_)
                | FoxgloveRawImageJson
                | FoxgloveCompressedImageJson
        )
    }

    /// An image and its header stamp (ns, when the message has one).
    pub fn image(&self, label: &str, data: &[u8]) -> Result<(RgbImage, Option<u64>), String> {
        use ChannelDecoder::*;
        match self {
            RosImage => {
                let m: ImageMsg = cdr(data)?;
                let frame = raw_frame(label, m.height, m.width, &m.encoding, m.step, &m.data)?;
                Ok((frame, m.header.stamp.ns()))
            }
            RosCompressedImage => {
                let m: CompressedImageMsg = cdr(data)?;
                Ok((
                    compressed_frame(label, &m.format, &m.data)?,
                    m.header.stamp.ns(),
                ))
            }
            FoxgloveRawImageProto(desc) => {
                let m = proto(desc, data)?;
                let frame = raw_frame(
                    label,
                    proto_u32(&m, "height")?,
                    proto_u32(&m, "width")?,
                    &proto_string(&m, "encoding")?,
                    proto_u32(&m, "step")?,
                    &proto_bytes(&m, "data")?,
                )?;
                Ok((frame, proto_stamp(&m)))
            }
            FoxgloveCompressedImageProto(desc) => {
                let m = proto(desc, data)?;
                let frame = compressed_frame(
                    label,
                    &proto_string(&m, "format")?,
                    &proto_bytes(&m, "data")?,
                )?;
                Ok((frame, proto_stamp(&m)))
            }
            FoxgloveRawImageJson => {
                let m: FoxgloveJsonRawImage = json(data)?;
                let bytes = base64_field(&m.data)?;
                let frame = raw_frame(label, m.height, m.width, &m.encoding, m.step, &bytes)?;
                Ok((frame, m.timestamp.map(json_ns)))
            }
            FoxgloveCompressedImageJson => {
                let m: FoxgloveJsonCompressedImage = json(data)?;
                let bytes = base64_field(&m.data)?;
                Ok((
                    compressed_frame(label, &m.format, &bytes)?,
                    m.timestamp.map(json_ns),
                ))
            }
            _ => Err("this topic does not carry images".into()),
        }
    }

    /// The mapped vector of a numeric message (JointState by names, arrays by `data`) and its
    /// header stamp.
    pub fn vector(
        &self,
        src: &VectorSource,
        data: &[u8],
    ) -> Result<(Vec<f64>, Option<u64>), String> {
        use ChannelDecoder::*;
        match self {
            RosJointState => {
                let m: JointStateMsg = cdr(data)?;
                let values = match src.field.as_str() {
                    "position" => &m.position,
                    "velocity" => &m.velocity,
                    "effort" => &m.effort,
                    other => {
                        return Err(format!(
                        "field \"{other}\" is not a JointState field (position, velocity, effort)"
                    ))
                    }
                };
                Ok((by_names(&m.name, values, src)?, m.header.stamp.ns()))
            }
            RosJointTrajectory => {
                let m: JointTrajectoryMsg = cdr(data)?;
                let first = m.points.first().ok_or("JointTrajectory has no points")?;
                let values = match src.field.as_str() {
                    "position" | "positions" => &first.positions,
                    "velocity" | "velocities" => &first.velocities,
                    "acceleration" | "accelerations" => &first.accelerations,
                    "effort" => &first.effort,
                    other => {
                        return Err(format!(
                            "field \"{other}\" is not a JointTrajectory point field"
                        ))
                    }
                };
                Ok((by_names(&m.joint_names, values, src)?, m.header.stamp.ns()))
            }
            RosFloat64MultiArray => {
                let m: Float64MultiArrayMsg = cdr(data)?;
                if src.field != "data" {
                    return Err(format!(
                        "field \"{}\": a Float64MultiArray has only \"data\"",
                        src.field
                    ));
                }
                Ok((m.data, None))
            }
            _ => Err("this topic does not carry a numeric vector".into()),
        }
    }

    /// The text of a `std_msgs/msg/String`.
    pub fn text(&self, data: &[u8]) -> Result<String, String> {
        match self {
            ChannelDecoder::RosString => Ok(cdr::<StringMsg>(data)?.data),
            _ => Err("the instruction topic must be std_msgs/msg/String".into()),
        }
    }
}

fn cdr<T: for<'de> Deserialize<'de>>(data: &[u8]) -> Result<T, String> {
    cdr::deserialize(data).map_err(|e| format!("CDR payload does not decode: {e}"))
}

fn json<T: for<'de> Deserialize<'de>>(data: &[u8]) -> Result<T, String> {
    serde_json::from_slice(data).map_err(|e| format!("JSON payload does not decode: {e}"))
}

fn base64_field(text: &str) -> Result<Vec<u8>, String> {
    base64::engine::general_purpose::STANDARD
        .decode(text)
        .map_err(|e| format!("field \"data\" is not base64: {e}"))
}

fn json_ns(t: FoxgloveJsonTime) -> u64 {
    t.sec * 1_000_000_000 + t.nsec
}

fn proto(desc: &MessageDescriptor, data: &[u8]) -> Result<DynamicMessage, String> {
    DynamicMessage::decode(desc.clone(), data).map_err(|e| {
        format!(
            "protobuf payload does not decode as {}: {e}",
            desc.full_name()
        )
    })
}

fn proto_field(m: &DynamicMessage, name: &str) -> Result<Value, String> {
    m.get_field_by_name(name)
        .map(|v| v.into_owned())
        .ok_or_else(|| format!("{} has no field \"{name}\"", m.descriptor().full_name()))
}

fn proto_u32(m: &DynamicMessage, name: &str) -> Result<u32, String> {
    proto_field(m, name)?
        .as_u32()
        .ok_or_else(|| format!("field \"{name}\" is not an unsigned 32-bit integer"))
}

fn proto_string(m: &DynamicMessage, name: &str) -> Result<String, String> {
    proto_field(m, name)?
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| format!("field \"{name}\" is not a string"))
}

fn proto_bytes(m: &DynamicMessage, name: &str) -> Result<Vec<u8>, String> {
    proto_field(m, name)?
        .as_bytes()
        .map(|b| b.to_vec())
        .ok_or_else(|| format!("field \"{name}\" is not bytes"))
}

fn proto_stamp(m: &DynamicMessage) -> Option<u64> {
    let ts = m.get_field_by_name("timestamp")?;
    let ts = ts.as_message()?;
    let seconds = ts.get_field_by_name("seconds")?.as_i64()?;
    let nanos = ts.get_field_by_name("nanos")?.as_i32()?;
    let ns = i128::from(seconds) * 1_000_000_000 + i128::from(nanos);
    u64::try_from(ns).ok().filter(|&v| v > 0)
}

/// An uncompressed frame; `step` may exceed width × channels (row padding).
fn raw_frame(
    label: &str,
    height: u32,
    width: u32,
    encoding: &str,
    step: u32,
    data: &[u8],
) -> Result<RgbImage, String> {
    let format = match encoding {
        "rgb8" => PixelFormat::Rgb,
        "bgr8" => PixelFormat::Bgr,
        "rgba8" => PixelFormat::Rgba,
        "bgra8" => PixelFormat::Bgra,
        "mono8" | "8UC1" => PixelFormat::Mono,
        other => {
            return Err(format!(
                "image encoding \"{other}\" is not decoded (rgb8, bgr8, rgba8, bgra8, mono8 are)"
            ))
        }
    };
    let (h, w, c) = (height as usize, width as usize, format.channels());
    let step = step as usize;
    if step < w * c {
        return Err(format!(
            "image step {step} is shorter than width {w} × {c} bytes ({encoding})"
        ));
    }
    if data.len() != step * h {
        return Err(format!(
            "image data has {} bytes but the header says height {h} × step {step} = {} ({w}×{h} {encoding})",
            data.len(),
            step * h
        ));
    }
    let packed: Vec<u8> = if step == w * c {
        data.to_vec()
    } else {
        data.chunks_exact(step)
            .flat_map(|row| row[..w * c].iter().copied())
            .collect()
    };
    RgbImage::from_pixels(label, h, w, c, format, &packed).map_err(|e| e.to_string())
}

fn compressed_frame(label: &str, format: &str, data: &[u8]) -> Result<RgbImage, String> {
    let f = format.to_ascii_lowercase();
    if !(f.contains("jpeg") || f.contains("jpg") || f.contains("png")) {
        return Err(format!(
            "compressed image format \"{format}\" is not decoded (jpeg and png are)"
        ));
    }
    RgbImage::decode(label, data).map_err(|e| e.to_string())
}

/// `values` picked by `src.names` out of a message whose entries are called `names`; without
/// mapped names, all values in message order.
fn by_names(names: &[String], values: &[f64], src: &VectorSource) -> Result<Vec<f64>, String> {
    let Some(wanted) = &src.names else {
        return Ok(values.to_vec());
    };
    if values.len() != names.len() {
        return Err(format!(
            "field \"{}\" has {} values for {} names",
            src.field,
            values.len(),
            names.len()
        ));
    }
    wanted
        .iter()
        .map(|w| {
            names
                .iter()
                .position(|n| n == w)
                .map(|i| values[i])
                .ok_or_else(|| {
                    format!(
                        "joint \"{w}\" is not in the message (its names: {})",
                        names.join(", ")
                    )
                })
        })
        .collect()
}
