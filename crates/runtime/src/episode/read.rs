//! Reading an episode: an `.mcap` file (memory-mapped; chunked or not; zstd, lz4 or none; with
//! or without summary and index) or a rosbag2 directory (`metadata.yaml` + its `.mcap` files),
//! through the `mcap` crate. Chunk CRCs are checked. The mapped topics are collected as time
//! series; payloads are decoded when the alignment picks them.

use super::decode::ChannelDecoder;
use super::episode_err;
use super::map::{McapMap, TimeBase, VectorSource};
use crate::error::{Result, RuntimeError};
use internvla_model::policy::RgbImage;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One message of a mapped topic: its time on the map's time base and its payload.
#[derive(Clone, Debug)]
pub struct Sample {
    /// Time (ns) on the map's base: header stamp (or log time) / log time.
    pub stamp_ns: u64,
    /// The recorder's log time (ns).
    pub log_time_ns: u64,
    /// The raw payload.
    pub payload: Vec<u8>,
}

/// The mapped topics of one episode.
pub struct EpisodeStreams {
    /// The episode.
    pub path: PathBuf,
    /// The files it is made of (one, or a rosbag2 directory's).
    pub files: Vec<PathBuf>,
    /// Camera name → (decoder, samples in time order).
    pub cameras: BTreeMap<String, (ChannelDecoder, Vec<Sample>)>,
    /// The state topic.
    pub state: (ChannelDecoder, Vec<Sample>),
    /// The recorded-action topic.
    pub action: Option<(ChannelDecoder, Vec<Sample>)>,
    /// Instruction messages (time, text) when the instruction comes from a topic.
    pub instructions: Vec<(u64, String)>,
    /// Metadata records (name → key → value).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Every topic in the episode.
    pub topics: BTreeSet<String>,
}

/// The memory-mapped files of an episode.
pub struct EpisodeFiles {
    /// The episode as the user named it.
    pub path: PathBuf,
    /// The files and their maps.
    pub maps: Vec<(PathBuf, memmap2::Mmap)>,
}

impl EpisodeFiles {
    /// Maps `path`: an `.mcap` file, or a rosbag2 directory (its `metadata.yaml` lists the
    /// files; without one, every `*.mcap` inside in name order).
    pub fn open(path: &Path) -> Result<Self> {
        let files = if path.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(|e| RuntimeError::io(path, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect();
            files.sort();
            if files.is_empty() {
                let what = if path.join("metadata.yaml").is_file() {
                    "a rosbag2 directory without .mcap files (only the MCAP storage plugin is read)"
                } else {
                    "a directory without .mcap files"
                };
                return Err(episode_err(path, what));
            }
            files
        } else if path.is_file() {
            vec![path.to_path_buf()]
        } else {
            return Err(RuntimeError::NotFound {
                what: "episode",
                path: path.display().to_string(),
                msg: "no such episode file or directory".into(),
            });
        };
        let mut maps = Vec::with_capacity(files.len());
        for f in files {
            let file = std::fs::File::open(&f).map_err(|e| RuntimeError::io(&f, e))?;
            // Safety: the file is opened read-only and never written by this process; a
            // concurrent writer truncating it would be a user error we cannot guard against.
            let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| RuntimeError::io(&f, e))?;
            if map.len() < 8 || &map[..8] != b"\x89MCAP0\r\n" {
                return Err(episode_err(
                    &f,
                    "not an MCAP file (no MCAP magic at the start)",
                ));
            }
            maps.push((f, map));
        }
        Ok(EpisodeFiles {
            path: path.to_path_buf(),
            maps,
        })
    }

    /// Reads the mapped topics.
    pub fn streams(&self, map: &McapMap) -> Result<EpisodeStreams> {
        let mut cameras: BTreeMap<String, (Option<ChannelDecoder>, Vec<Sample>)> = BTreeMap::new();
        let mut state: (Option<ChannelDecoder>, Vec<Sample>) = (None, Vec::new());
        let mut action: (Option<ChannelDecoder>, Vec<Sample>) = (None, Vec::new());
        let mut instructions = Vec::new();
        let mut metadata = BTreeMap::new();
        let mut topics = BTreeSet::new();
        let mut instruction_decoder: Option<ChannelDecoder> = None;
        let camera_of: BTreeMap<&str, &str> = map
            .cameras
            .iter()
            .map(|(cam, topic)| (topic.as_str(), cam.as_str()))
            .collect();
        for (file, bytes) in &self.maps {
            read_metadata(file, bytes, &mut metadata)?;
            let options = mcap::read::Options::ValidateChunkCrcs.into();
            let stream = mcap::MessageStream::new_with_options(bytes, options)
                .map_err(|e| episode_err(file, format!("cannot read: {e}")))?;
            for message in stream {
                let message = message.map_err(|e| episode_err(file, mcap_error(&e)))?;
                let topic = message.channel.topic.as_str();
                topics.insert(topic.to_string());
                let slot = if let Some(cam) = camera_of.get(topic) {
                    let entry = cameras.entry(cam.to_string()).or_insert((None, Vec::new()));
                    Some((&mut entry.0, &mut entry.1))
                } else if topic == map.state.topic {
                    Some((&mut state.0, &mut state.1))
                } else if map.action.as_ref().is_some_and(|a| a.topic == topic) {
                    Some((&mut action.0, &mut action.1))
                } else {
                    None
                };
                let is_instruction = map.instruction.topic.as_deref() == Some(topic);
                if slot.is_none() && !is_instruction {
                    continue;
                }
                let decoder_slot = match slot {
                    Some((decoder, _)) => decoder,
                    None => &mut instruction_decoder,
                };
                if decoder_slot.is_none() {
                    *decoder_slot = Some(decoder_for(file, &message.channel)?);
                }
                let Some(decoder) = decoder_slot.as_ref() else {
                    continue;
                };
                let log_time = message.log_time;
                if is_instruction {
                    let text = decoder
                        .text(&message.data)
                        .map_err(|e| episode_err(file, format!("topic {topic}: {e}")))?;
                    instructions.push((log_time, text));
                    continue;
                }
                let header_stamp = header_stamp(decoder, topic, map, &message.data)
                    .map_err(|e| episode_err(file, format!("topic {topic}: {e}")))?;
                let stamp_ns = match map.time {
                    TimeBase::Header => header_stamp.unwrap_or(log_time),
                    TimeBase::Log => log_time,
                };
                let sample = Sample {
                    stamp_ns,
                    log_time_ns: log_time,
                    payload: message.data.into_owned(),
                };
                if let Some(cam) = camera_of.get(topic) {
                    if let Some(entry) = cameras.get_mut(*cam) {
                        entry.1.push(sample);
                    }
                } else if topic == map.state.topic {
                    state.1.push(sample);
                } else {
                    action.1.push(sample);
                }
            }
        }
        let listed = || topics.iter().cloned().collect::<Vec<_>>().join(", ");
        let missing = |what: String, topic: &str| {
            episode_err(
                &self.path,
                format!(
                    "{what} topic {topic} is not in the episode; its topics are: {}",
                    listed()
                ),
            )
        };
        let mut camera_streams = BTreeMap::new();
        for (cam, topic) in &map.cameras {
            match cameras.remove(cam) {
                Some((Some(decoder), samples)) => {
                    if !decoder.is_image() {
                        return Err(episode_err(
                            &self.path,
                            format!("camera {cam}: topic {topic} does not carry images"),
                        ));
                    }
                    camera_streams.insert(cam.clone(), (decoder, sorted(samples)));
                }
                _ => return Err(missing(format!("camera {cam}:"), topic)),
            }
        }
        let state = match state {
            (Some(decoder), samples) => (decoder, sorted(samples)),
            _ => return Err(missing("state:".into(), &map.state.topic)),
        };
        let action = match (&map.action, action) {
            (None, _) => None,
            (Some(_), (Some(decoder), samples)) => Some((decoder, sorted(samples))),
            (Some(a), _) => return Err(missing("action:".into(), &a.topic)),
        };
        if let Some(topic) = &map.instruction.topic {
            if instructions.is_empty() {
                return Err(missing("instruction:".into(), topic));
            }
            instructions.sort_by_key(|(t, _)| *t);
        }
        Ok(EpisodeStreams {
            path: self.path.clone(),
            files: self.maps.iter().map(|(p, _)| p.clone()).collect(),
            cameras: camera_streams,
            state,
            action,
            instructions,
            metadata,
            topics,
        })
    }
}

fn sorted(mut samples: Vec<Sample>) -> Vec<Sample> {
    samples.sort_by_key(|s| s.stamp_ns);
    samples
}

fn mcap_error(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::BadChunkCrc { .. } => {
            format!("a chunk's CRC does not match its data (the file is corrupt): {e}")
        }
        mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc => {
            format!("the file ends in the middle of a record (truncated?): {e}")
        }
        _ => format!("cannot read: {e}"),
    }
}

fn decoder_for(file: &Path, channel: &mcap::Channel<'_>) -> Result<ChannelDecoder> {
    let (name, encoding, data) = match &channel.schema {
        Some(s) => (s.name.as_str(), s.encoding.as_str(), &s.data[..]),
        None => ("(no schema)", "", &[][..]),
    };
    ChannelDecoder::new(name, encoding, data, &channel.message_encoding)
        .map_err(|e| episode_err(file, format!("topic {}: {e}", channel.topic)))
}

/// The header stamp of one payload, decoding it fully (the payload is kept and decoded again
/// only where the alignment uses it).
fn header_stamp(
    decoder: &ChannelDecoder,
    topic: &str,
    map: &McapMap,
    data: &[u8],
) -> std::result::Result<Option<u64>, String> {
    if map.time == TimeBase::Log {
        return Ok(None);
    }
    if decoder.is_image() {
        return Ok(decoder.image(topic, data)?.1);
    }
    let src = if topic == map.state.topic {
        &map.state
    } else {
        map.action.as_ref().unwrap_or(&map.state)
    };
    Ok(decoder.vector(src, data)?.1)
}

fn read_metadata(
    file: &Path,
    bytes: &[u8],
    out: &mut BTreeMap<String, BTreeMap<String, String>>,
) -> Result<()> {
    let reader = mcap::read::LinearReader::new(bytes)
        .map_err(|e| episode_err(file, format!("cannot read: {e}")))?;
    for record in reader {
        match record {
            Ok(mcap::records::Record::Metadata(m)) => {
                out.entry(m.name).or_default().extend(m.metadata);
            }
            Ok(_) => {}
            Err(e) => return Err(episode_err(file, mcap_error(&e))),
        }
    }
    Ok(())
}

impl EpisodeStreams {
    /// The decoded frame of one camera sample.
    pub fn frame(&self, camera: &str, sample: &Sample) -> Result<RgbImage> {
        let (decoder, _) = self
            .cameras
            .get(camera)
            .ok_or_else(|| episode_err(&self.path, format!("no camera {camera}")))?;
        decoder
            .image(camera, &sample.payload)
            .map(|(img, _)| img)
            .map_err(|e| episode_err(&self.path, format!("camera {camera}: {e}")))
    }

    /// The decoded vector of a state or action sample.
    pub fn vector(
        &self,
        decoder: &ChannelDecoder,
        src: &VectorSource,
        sample: &Sample,
    ) -> Result<Vec<f64>> {
        decoder
            .vector(src, &sample.payload)
            .map(|(v, _)| v)
            .map_err(|e| episode_err(&self.path, format!("topic {}: {e}", src.topic)))
    }
}
