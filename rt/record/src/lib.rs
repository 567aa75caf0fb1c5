//! MCAP recordings that standard robotics viewers open: joint states as ROS 2
//! `sensor_msgs/msg/JointState` (CDR, which Foxglove plots and its URDF panel animates), and
//! tactus's own events (beats, dance moves) as JSON with a JSON schema.
//!
//! Messages are written in zstd-compressed chunks as they come, so a run that dies leaves a
//! file whose complete chunks are still readable.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use foxglove::schemas::FrameTransforms;
use tactus_ipc::{JointSample, NUM_JOINTS};

pub mod channels;

/// What went wrong writing or reading a recording; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// The MCAP writer or reader failed.
    #[error("{}: {source}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: mcap::McapError,
    },
    /// The file is not an MCAP file at all.
    #[error("{} is not an MCAP file (no MCAP magic at its start)", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// A message was sent to a channel the recording was not created with.
    #[error("{}: no MCAP channel {topic}", path.display())]
    NoChannel {
        /// The file.
        path: PathBuf,
        /// The channel.
        topic: String,
    },
    /// The recording was given the wrong number of joint names.
    #[error("a recording needs {NUM_JOINTS} joint names, got {0}")]
    JointNames(usize),
    /// The file to record into exists and was not to be replaced.
    #[error("{} exists: choose another name, or replace it (--force)", path.display())]
    Exists {
        /// The file.
        path: PathBuf,
    },
}

/// Where a recording of `path` is written until it is complete: `PATH.partial` (for
/// `demo.mcap`, `demo.mcap.partial`). After a crash it holds every message up to the crash;
/// [`read_recording`] reads it.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

/// Results of this crate.
pub type Result<T, E = RecordError> = std::result::Result<T, E>;

/// `sensor_msgs/msg/JointState` with its dependencies, in the `ros2msg` schema format.
pub const JOINT_STATE_SCHEMA: &str = "std_msgs/Header header\nstring[] name\nfloat64[] position\n\
float64[] velocity\nfloat64[] effort\n\
================================================================================\n\
MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
================================================================================\n\
MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

/// Every field of a sample, with the FK pose of each hand, in the `ros2msg` schema format.
pub const SAMPLE_SCHEMA: &str = "uint64 tick\nuint64 monotonic_ns\nuint64 sequence\nuint32 faults\n\
uint8[2] mode\nfloat64[14] position\nfloat64[14] velocity\nfloat64[14] effort\nfloat64[2] gripper\n\
geometry_msgs/Pose left_hand\ngeometry_msgs/Pose right_hand\n\
================================================================================\n\
MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n\
================================================================================\n\
MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n\
================================================================================\n\
MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n";

/// Schema name of [`SAMPLE_SCHEMA`].
pub const SAMPLE_SCHEMA_NAME: &str = "tactus_msgs/msg/Sample";

/// A hand pose: position \[m\] and unit quaternion (x, y, z, w) in `base`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HandPose {
    /// Position \[m\].
    pub position: [f64; 3],
    /// Orientation as (x, y, z, w).
    pub orientation: [f64; 4],
}

/// One recorded sample: the sampler's message and the FK pose of each hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedSample {
    /// The sample as the sampler published it.
    pub sample: JointSample,
    /// Left and right hand poses.
    pub hands: [HandPose; 2],
}

/// Size of an encoded [`SAMPLE_SCHEMA`] message: header, 3 × u64, u32, 2 × u8 (padded to 8),
/// 44 float64, 2 poses of 7 float64.
const SAMPLE_CDR_LEN: usize = 4 + 32 + 8 * (14 * 3 + 2) + 2 * 7 * 8;

/// Encodes a sample ([`SAMPLE_SCHEMA`], little-endian CDR).
pub fn sample_cdr(r: &RecordedSample) -> Vec<u8> {
    let s = &r.sample;
    let mut c = Cdr::new();
    c.buf.reserve(SAMPLE_CDR_LEN);
    for v in [s.robot.tick, s.sampled.monotonic_ns, s.sequence] {
        c.buf.extend_from_slice(&v.to_le_bytes());
    }
    c.buf.extend_from_slice(&s.faults.to_le_bytes());
    c.buf.extend_from_slice(&s.mode);
    c.align(8);
    for v in s
        .position
        .iter()
        .chain(&s.velocity)
        .chain(&s.effort)
        .chain(&s.gripper)
        .chain(
            r.hands
                .iter()
                .flat_map(|h| h.position.iter().chain(&h.orientation)),
        )
    {
        c.buf.extend_from_slice(&v.to_le_bytes());
    }
    debug_assert_eq!(c.buf.len(), SAMPLE_CDR_LEN);
    c.buf
}

/// Decodes a [`SAMPLE_SCHEMA`] message; `None` when it has the wrong size or byte order.
pub fn sample_from_cdr(data: &[u8]) -> Option<RecordedSample> {
    if data.len() != SAMPLE_CDR_LEN || data[..2] != [0, 1] {
        return None;
    }
    let b = &data[4..];
    let u64_at = |at: usize| u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"));
    let f = |k: usize| f64::from_le_bytes(b[32 + 8 * k..40 + 8 * k].try_into().expect("8 bytes"));
    let mut sample = JointSample {
        faults: u32::from_le_bytes(b[24..28].try_into().expect("4 bytes")),
        mode: [b[28], b[29]],
        sequence: u64_at(16),
        ..JointSample::default()
    };
    sample.robot.tick = u64_at(0);
    sample.sampled = tactus_ipc::Stamp {
        tick: sample.robot.tick,
        monotonic_ns: u64_at(8),
    };
    for j in 0..NUM_JOINTS {
        sample.position[j] = f(j);
        sample.velocity[j] = f(NUM_JOINTS + j);
        sample.effort[j] = f(2 * NUM_JOINTS + j);
    }
    sample.gripper = [f(3 * NUM_JOINTS), f(3 * NUM_JOINTS + 1)];
    let pose = |k: usize| HandPose {
        position: [f(k), f(k + 1), f(k + 2)],
        orientation: [f(k + 3), f(k + 4), f(k + 5), f(k + 6)],
    };
    let first = 3 * NUM_JOINTS + 2;
    Some(RecordedSample {
        sample,
        hands: [pose(first), pose(first + 7)],
    })
}

/// Little-endian CDR (XCDR1) as ROS 2 writes it: a 4-byte encapsulation header, then fields
/// aligned to their size relative to the end of that header.
struct Cdr {
    buf: Vec<u8>,
}

impl Cdr {
    fn new() -> Cdr {
        Cdr {
            buf: vec![0x00, 0x01, 0x00, 0x00],
        }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    fn f64s(&mut self, v: &[f64]) {
        self.u32(v.len() as u32);
        if !v.is_empty() {
            self.align(8);
        }
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// One JointState message (CDR) for `sample` stamped `time_ns`.
pub fn joint_state_cdr(names: &[String], sample: &JointSample, time_ns: u64) -> Vec<u8> {
    let mut c = Cdr::new();
    c.i32((time_ns / 1_000_000_000) as i32);
    c.u32((time_ns % 1_000_000_000) as u32);
    c.string("base");
    c.u32(names.len() as u32);
    for n in names {
        c.string(n);
    }
    c.f64s(&sample.position);
    c.f64s(&sample.velocity);
    c.f64s(&sample.effort);
    c.buf
}

/// An MCAP file being written.
pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    /// The file being written ([`partial_path`] of `target`).
    path: PathBuf,
    /// Where the finished recording goes.
    target: PathBuf,
    names: Vec<String>,
    joints: u16,
    samples: Option<u16>,
    transforms: Option<u16>,
    json: BTreeMap<&'static str, u16>,
    sequence: u32,
    messages: u64,
    joint_states: u64,
}

impl Recorder {
    /// Starts a recording of `target` with a joint-state channel (`/joint_states`) and one
    /// JSON channel per `(topic, schema)` in `json_topics`. It is written to
    /// [`partial_path`] and becomes `target` only when [`Recorder::finish`] completed it (on
    /// disk, then renamed): a crash never leaves a torn `target`, nor destroys one. An
    /// existing `target` is refused unless `replace`.
    pub fn create(
        target: &Path,
        joint_names: Vec<String>,
        json_topics: &[(&'static str, &'static str)],
        replace: bool,
    ) -> Result<Recorder> {
        if joint_names.len() != NUM_JOINTS {
            return Err(RecordError::JointNames(joint_names.len()));
        }
        if target.exists() && !replace {
            return Err(RecordError::Exists {
                path: target.to_path_buf(),
            });
        }
        let path = partial_path(target);
        let path = path.as_path();
        let mcap_err = |source| RecordError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut writer = mcap::Writer::new(BufWriter::new(file)).map_err(mcap_err)?;
        let schema = writer
            .add_schema(
                channels::JOINT_STATE_SCHEMA_NAME,
                "ros2msg",
                JOINT_STATE_SCHEMA.as_bytes(),
            )
            .map_err(mcap_err)?;
        let joints = writer
            .add_channel(
                schema,
                channels::JOINT_STATES_TOPIC,
                "cdr",
                &BTreeMap::new(),
            )
            .map_err(mcap_err)?;
        let mut json = BTreeMap::new();
        for (topic, schema_text) in json_topics {
            let name = topic.trim_start_matches('/').replace('/', ".");
            let schema = writer
                .add_schema(&name, "jsonschema", schema_text.as_bytes())
                .map_err(mcap_err)?;
            json.insert(
                *topic,
                writer
                    .add_channel(schema, topic, "json", &BTreeMap::new())
                    .map_err(mcap_err)?,
            );
        }
        Ok(Recorder {
            writer,
            path: path.to_path_buf(),
            target: target.to_path_buf(),
            names: joint_names,
            joints,
            samples: None,
            transforms: None,
            json,
            sequence: 0,
            messages: 0,
            joint_states: 0,
        })
    }

    fn write(&mut self, channel: u16, time_ns: u64, data: &[u8]) -> Result<()> {
        self.sequence += 1;
        self.messages += 1;
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: self.sequence,
                    log_time: time_ns,
                    publish_time: time_ns,
                },
                data,
            )
            .map_err(|source| self.mcap_error(source))
    }

    fn mcap_error(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    /// Records one sample on `/joint_states`.
    pub fn joint_state(&mut self, sample: &JointSample, time_ns: u64) -> Result<()> {
        let data = joint_state_cdr(&self.names, sample, time_ns);
        self.write(self.joints, time_ns, &data)?;
        self.joint_states += 1;
        Ok(())
    }

    /// Joint states recorded so far (one per [`Recorder::sample`] or
    /// [`Recorder::joint_state`]): none means the recording holds nothing of the robot.
    pub fn joint_states(&self) -> u64 {
        self.joint_states
    }

    /// Adds the `/tactus/samples` channel ([`SAMPLE_SCHEMA`]: every field and both hand
    /// poses) and file metadata `tactus` with `info`.
    pub fn with_samples(mut self, info: &BTreeMap<String, String>) -> Result<Recorder> {
        let schema = self
            .writer
            .add_schema(SAMPLE_SCHEMA_NAME, "ros2msg", SAMPLE_SCHEMA.as_bytes())
            .map_err(|e| self.mcap_error(e))?;
        let channel = self
            .writer
            .add_channel(schema, "/tactus/samples", "cdr", &BTreeMap::new())
            .map_err(|e| self.mcap_error(e))?;
        self.samples = Some(channel);
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: "tactus".into(),
                metadata: info.clone(),
            })
            .map_err(|e| self.mcap_error(e))?;
        Ok(self)
    }

    /// Records one sample with its hand poses on `/tactus/samples` and `/joint_states`.
    pub fn sample(&mut self, r: &RecordedSample, time_ns: u64) -> Result<()> {
        let channel = self.samples.ok_or_else(|| RecordError::NoChannel {
            path: self.path.clone(),
            topic: "/tactus/samples".into(),
        })?;
        let data = sample_cdr(r);
        self.write(channel, time_ns, &data)?;
        self.joint_state(&r.sample, time_ns)
    }

    /// Adds the robot's URDF on [`channels::ROBOT_DESCRIPTION_TOPIC`] (written once, at
    /// `time_ns`), so Foxglove's URDF layer draws the robot that was recorded.
    pub fn with_robot_description(mut self, urdf: &str, time_ns: u64) -> Result<Recorder> {
        let schema = self
            .writer
            .add_schema(
                channels::STRING_SCHEMA_NAME,
                "ros2msg",
                channels::STRING_SCHEMA.as_bytes(),
            )
            .map_err(|e| self.mcap_error(e))?;
        let channel = self
            .writer
            .add_channel(
                schema,
                channels::ROBOT_DESCRIPTION_TOPIC,
                "cdr",
                &BTreeMap::new(),
            )
            .map_err(|e| self.mcap_error(e))?;
        self.write(channel, time_ns, &channels::string_cdr(urdf))?;
        Ok(self)
    }

    /// Adds [`channels::TRANSFORMS_TOPIC`] (`foxglove.FrameTransforms`, protobuf) for
    /// [`Recorder::transforms`].
    pub fn with_transforms(mut self) -> Result<Recorder> {
        use foxglove::Encode;
        let schema = FrameTransforms::get_schema().expect("Foxglove's own types have schemas");
        let id = self
            .writer
            .add_schema(&schema.name, &schema.encoding, &schema.data)
            .map_err(|e| self.mcap_error(e))?;
        let channel = self
            .writer
            .add_channel(
                id,
                channels::TRANSFORMS_TOPIC,
                &FrameTransforms::get_message_encoding(),
                &BTreeMap::new(),
            )
            .map_err(|e| self.mcap_error(e))?;
        self.transforms = Some(channel);
        Ok(self)
    }

    /// Records tool frames on [`channels::TRANSFORMS_TOPIC`].
    pub fn transforms(&mut self, transforms: &FrameTransforms, time_ns: u64) -> Result<()> {
        use foxglove::Encode;
        let channel = self.transforms.ok_or_else(|| RecordError::NoChannel {
            path: self.path.clone(),
            topic: channels::TRANSFORMS_TOPIC.into(),
        })?;
        let mut data = Vec::with_capacity(transforms.encoded_len().unwrap_or(256));
        transforms
            .encode(&mut data)
            .expect("a Vec grows to take any protobuf message");
        self.write(channel, time_ns, &data)
    }

    /// Records a JSON message on one of the JSON topics.
    pub fn json(&mut self, topic: &str, time_ns: u64, value: &impl serde::Serialize) -> Result<()> {
        let channel = *self.json.get(topic).ok_or_else(|| RecordError::NoChannel {
            path: self.path.clone(),
            topic: topic.to_string(),
        })?;
        let text = serde_json::to_vec(value).expect("a JSON message always serialises");
        self.write(channel, time_ns, &text)
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes the summary, puts the file on disk (fsync) and renames it to its target; returns
    /// the target.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.writer.finish().map_err(|e| self.mcap_error(e))?;
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| RecordError::Io { path, source }
        };
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .map_err(io(&self.path))?;
        file.sync_all().map_err(io(&self.path))?;
        drop(file);
        std::fs::rename(&self.path, &self.target).map_err(io(&self.target))?;
        // The rename itself on disk too.
        if let Some(dir) = self.target.parent().filter(|d| !d.as_os_str().is_empty())
            && let Ok(dir) = File::open(dir)
        {
            let _ = dir.sync_all();
        }
        Ok(self.target)
    }

    /// Abandons the recording: the file being written is removed and the target, if one
    /// exists, is left as it was. For a recording that got nothing worth keeping (a capture
    /// that never heard a sample), which as an empty file would only block the next try.
    pub fn discard(self) -> Result<()> {
        let Recorder { writer, path, .. } = self;
        drop(writer);
        std::fs::remove_file(&path).map_err(|source| RecordError::Io { path, source })
    }

    /// On an error that ends the recording: one that holds no joint state is
    /// [discarded](Recorder::discard); one that does is left partial (like a crash's, it holds
    /// everything written until the error, and `tactus inspect` reads it).
    pub fn abandon(self) -> Result<()> {
        if self.joint_states == 0 {
            self.discard()
        } else {
            Ok(())
        }
    }

    /// The file being written (until [`Recorder::finish`] renames it).
    pub fn partial(&self) -> &Path {
        &self.path
    }
}

/// The most a chunk of a recording may hold uncompressed (tactus writes chunks of about
/// 1 MiB): a claim beyond it is damage, not a buffer to allocate.
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// The records of a chunk record's body, decompressed: its uncompressed size at most
/// [`MAX_CHUNK_BYTES`], each record fitting the chunk (checked here: the MCAP reader would
/// size buffers by what a corrupt chunk claims).
fn chunk_records(body: &[u8]) -> Result<std::borrow::Cow<'_, [u8]>, String> {
    let u64_at = |at: usize| {
        body.get(at..at + 8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
    };
    let size = u64_at(16).ok_or("is cut short")?;
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "claims {size} bytes uncompressed (at most {MAX_CHUNK_BYTES})"
        ));
    }
    // After the times, the size and the CRC: the compression's name, then the records.
    let name_len = body
        .get(28..32)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
        .ok_or("is cut short")?;
    let name_end = 32usize.checked_add(name_len).ok_or("is malformed")?;
    let compression = body.get(32..name_end).ok_or("is cut short")?;
    let records_len = u64_at(name_end).ok_or("is cut short")?;
    let records = usize::try_from(records_len)
        .ok()
        .and_then(|n| body.get(name_end + 8..(name_end + 8).checked_add(n)?))
        .ok_or("claims more records than it holds")?;
    let plain: std::borrow::Cow<[u8]> = match compression {
        b"" => records.into(),
        b"zstd" => zstd::bulk::decompress(records, size as usize)
            .map_err(|e| format!("does not decompress (zstd: {e})"))?
            .into(),
        b"lz4" => {
            use std::io::Read;
            let mut out = Vec::new();
            lz4::Decoder::new(records)
                .map_err(|e| format!("does not decompress (lz4: {e})"))?
                .take(size)
                .read_to_end(&mut out)
                .map_err(|e| format!("does not decompress (lz4: {e})"))?;
            out.into()
        }
        other => {
            return Err(format!(
                "uses an unknown compression {:?}",
                String::from_utf8_lossy(other)
            ));
        }
    };
    let mut at = 0usize;
    while at < plain.len() {
        let len = plain
            .get(at + 1..at + 9)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            .ok_or("holds a record cut short")?;
        at = usize::try_from(len)
            .ok()
            .and_then(|n| (at + 9).checked_add(n))
            .filter(|&e| e <= plain.len())
            .ok_or_else(|| format!("holds a record of {len} bytes beyond the chunk's end"))?;
    }
    Ok(plain)
}

/// What a recording holds, read back.
#[derive(Default)]
pub struct Recording {
    /// Every complete sample, in file order.
    pub samples: Vec<RecordedSample>,
    /// The `tactus` metadata record.
    pub info: BTreeMap<String, String>,
    /// JSON messages by topic.
    pub json: BTreeMap<String, Vec<serde_json::Value>>,
    /// What was wrong with the file, when its end is damaged (the rest was read).
    pub damage: Option<String>,
}

/// The most a record outside a chunk may claim (schemas, channels, metadata, a chunk's
/// compressed body): a claim beyond it is damage, not a buffer to allocate.
pub const MAX_RECORD_BYTES: u64 = MAX_CHUNK_BYTES;

/// What the reader knows of a recording's channels as it walks it.
#[derive(Default)]
struct Walk {
    out: Recording,
    schemas: std::collections::HashMap<u16, String>,
    /// Per channel id: topic, message encoding, schema id.
    channels: std::collections::HashMap<u16, (String, String, u16)>,
    messages: u64,
}

impl Walk {
    /// Takes one record (top-level or from a chunk); an error says why it cannot be used.
    fn record(&mut self, opcode: u8, body: &[u8]) -> Result<(), String> {
        match mcap::parse_record(opcode, body).map_err(|e| e.to_string())? {
            mcap::records::Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            mcap::records::Record::Channel(c) => {
                self.channels
                    .insert(c.id, (c.topic, c.message_encoding, c.schema_id));
            }
            mcap::records::Record::Message { header, data } => {
                let (topic, encoding, schema) =
                    self.channels.get(&header.channel_id).ok_or_else(|| {
                        format!(
                            "a message on channel {} that was never defined",
                            header.channel_id
                        )
                    })?;
                if self.schemas.get(schema).map(String::as_str) == Some(SAMPLE_SCHEMA_NAME) {
                    let sample = sample_from_cdr(&data).ok_or_else(|| {
                        format!(
                            "message {} on /tactus/samples is not a valid sample",
                            self.messages
                        )
                    })?;
                    self.out.samples.push(sample);
                } else if encoding == "json" {
                    let value = serde_json::from_slice(&data).unwrap_or(serde_json::Value::Null);
                    self.out.json.entry(topic.clone()).or_default().push(value);
                }
                self.messages += 1;
            }
            mcap::records::Record::Metadata(m) if m.name == "tactus" => {
                self.out.info = m.metadata;
            }
            _ => {}
        }
        Ok(())
    }
}

/// Reads a recording: every sample and JSON message up to the first damage. A file that is
/// not MCAP at all is an error; a truncated or corrupt one gives what was complete and says
/// where it broke. The file is read record by record (a chunk at a time, each at most
/// [`MAX_CHUNK_BYTES`] uncompressed), never whole, so a recording of any length reads in
/// memory bounded by its samples.
pub fn read_recording(path: &Path) -> Result<Recording> {
    use std::io::Read;
    let io = |source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if meta.is_dir() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::IsADirectory,
            "a folder, not a recording",
        )));
    }
    let size = meta.len();
    let mut reader = std::io::BufReader::new(file);
    let mut magic = [0u8; 8];
    if size < 8 || reader.read_exact(&mut magic).is_err() || &magic != b"\x89MCAP0\r\n" {
        return Err(RecordError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    const CHUNK: u8 = 0x06;
    const FOOTER: u8 = 0x02;
    let mut walk = Walk::default();
    let mut at = 8u64;
    let damage = loop {
        if at == size {
            break None; // cut at a record's end (a recording that was not finished)
        }
        if size - at < 9 {
            break Some(format!("a record cut short at byte {at}"));
        }
        let mut header = [0u8; 9];
        reader.read_exact(&mut header).map_err(io)?;
        let (opcode, len) = (
            header[0],
            u64::from_le_bytes(header[1..9].try_into().expect("8 bytes")),
        );
        if len > size - at - 9 {
            break Some(format!(
                "the record at byte {at} claims {len} bytes, beyond the file's end"
            ));
        }
        if len > MAX_RECORD_BYTES {
            break Some(format!(
                "the record at byte {at} claims {len} bytes (at most {MAX_RECORD_BYTES})"
            ));
        }
        let mut body = vec![0u8; len as usize];
        reader.read_exact(&mut body).map_err(io)?;
        let taken = if opcode == CHUNK {
            chunk_records(&body)
                .map_err(|why| format!("the chunk at byte {at} {why}"))
                .and_then(|records| {
                    let mut k = 0usize;
                    while k < records.len() {
                        // chunk_records checked that each record fits.
                        let op = records[k];
                        let n =
                            u64::from_le_bytes(records[k + 1..k + 9].try_into().expect("8 bytes"))
                                as usize;
                        walk.record(op, &records[k + 9..k + 9 + n])?;
                        k += 9 + n;
                    }
                    Ok(())
                })
        } else if opcode == FOOTER {
            break None;
        } else {
            walk.record(opcode, &body)
        };
        if let Err(why) = taken {
            break Some(why);
        }
        at += 9 + len;
    };
    let mut out = walk.out;
    if let Some(why) = damage {
        out.damage = Some(format!(
            "{} is damaged after {} messages ({why}); the messages before it were read",
            path.display(),
            walk.messages
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_or_a_file_of_another_kind_is_named_as_such() {
        let dir = std::env::temp_dir().join(format!("tactus-record-kind-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let err = read_recording(&dir).err().unwrap().to_string();
        assert!(err.contains("a folder, not a recording"), "{err}");
        let text = dir.join("notes.txt");
        std::fs::write(&text, "not a recording at all").unwrap();
        let err = read_recording(&text).err().unwrap().to_string();
        assert!(err.contains("is not an MCAP file"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn samples_round_trip_through_cdr() {
        let mut sample = JointSample::default();
        sample.robot.tick = 77;
        sample.sampled.tick = 77;
        sample.sampled.monotonic_ns = 123_456;
        sample.sequence = 76;
        sample.faults = 2;
        sample.mode = [0, 1];
        for j in 0..NUM_JOINTS {
            sample.position[j] = j as f64 * 0.1;
            sample.velocity[j] = -(j as f64);
            sample.effort[j] = 2.0 * j as f64;
        }
        sample.gripper = [10.0, 90.0];
        let r = RecordedSample {
            sample,
            hands: [
                HandPose {
                    position: [0.1, 0.2, 0.3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                },
                HandPose {
                    position: [0.4, 0.5, 0.6],
                    orientation: [0.5, 0.5, 0.5, 0.5],
                },
            ],
        };
        let data = sample_cdr(&r);
        assert_eq!(data.len(), SAMPLE_CDR_LEN);
        let mut back = sample_from_cdr(&data).unwrap();
        // The robot's own monotonic stamp is not recorded; the sampler's is.
        back.sample.robot.monotonic_ns = r.sample.robot.monotonic_ns;
        assert_eq!(back, r);
        assert!(sample_from_cdr(&data[..100]).is_none());
    }

    #[test]
    fn joint_state_cdr_has_the_ros2_layout() {
        let names: Vec<String> = (0..NUM_JOINTS).map(|k| format!("j{k}")).collect();
        let mut sample = JointSample::default();
        sample.position[0] = 1.5;
        let data = joint_state_cdr(&names, &sample, 3_000_000_007);
        assert_eq!(&data[..4], &[0, 1, 0, 0]);
        assert_eq!(i32::from_le_bytes(data[4..8].try_into().unwrap()), 3);
        assert_eq!(u32::from_le_bytes(data[8..12].try_into().unwrap()), 7);
        // frame_id "base": length 5 with its NUL.
        assert_eq!(u32::from_le_bytes(data[12..16].try_into().unwrap()), 5);
        assert_eq!(&data[16..21], b"base\0");
        // Body offsets worked out by hand from the CDR rules: names j0…j9 take 4 + 3 bytes
        // padded to 8, j10…j13 4 + 4; the name list ends at 136; each float64 list is a count
        // then 8-aligned values: positions at 144, velocities at 264, efforts at 384.
        assert_eq!(
            u32::from_le_bytes(data[4 + 20..4 + 24].try_into().unwrap()),
            14
        );
        assert_eq!(&data[4 + 24..4 + 31], b"\x03\0\0\0j0\0");
        assert_eq!(
            u32::from_le_bytes(data[4 + 136..4 + 140].try_into().unwrap()),
            14
        );
        assert_eq!(
            f64::from_le_bytes(data[4 + 144..4 + 152].try_into().unwrap()),
            1.5
        );
        assert_eq!(data.len(), 4 + 496);
    }

    #[test]
    fn a_recording_reads_back_with_its_channels() {
        let dir = std::env::temp_dir().join(format!("tactus-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.mcap");
        let names: Vec<String> = (0..NUM_JOINTS).map(|k| format!("j{k}")).collect();
        let mut rec = Recorder::create(&path, names, &[("/tactus/beats", "{}")], false).unwrap();
        for t in 0..100u64 {
            rec.joint_state(&JointSample::default(), t * 1_000_000)
                .unwrap();
        }
        rec.json("/tactus/beats", 5, &serde_json::json!({"beat_s": 0.5}))
            .unwrap();
        assert!(rec.json("/nope", 5, &serde_json::json!({})).is_err());
        rec.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let mut topics = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            *topics.entry(m.channel.topic.clone()).or_insert(0) += 1;
        }
        assert_eq!(topics["/joint_states"], 100);
        assert_eq!(topics["/tactus/beats"], 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_recording_is_partial_until_finished_and_never_replaces_one_unasked() {
        let dir = std::env::temp_dir().join(format!("tactus-rec-partial-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("demo.mcap");
        let names = || tactus_ipc::joint_names().to_vec();
        let info = BTreeMap::new();
        let sample = |t: u64| RecordedSample {
            sample: JointSample {
                robot: tactus_ipc::Stamp {
                    tick: t,
                    monotonic_ns: 0,
                },
                ..JointSample::default()
            },
            hands: [HandPose::default(); 2],
        };
        let mut rec = Recorder::create(&path, names(), &[], false)
            .unwrap()
            .with_samples(&info)
            .unwrap();
        for t in 0..50 {
            rec.sample(&sample(t), t).unwrap();
        }
        assert_eq!(rec.partial(), dir.join("demo.mcap.partial"));
        assert!(!path.exists(), "only the partial file until finished");
        // A crash (no finish): the partial file keeps what was written.
        drop(rec);
        let recovered = read_recording(&partial_path(&path)).unwrap();
        assert_eq!(recovered.samples.len(), 50);
        // Finished: renamed, nothing partial left.
        let mut rec = Recorder::create(&path, names(), &[], false)
            .unwrap()
            .with_samples(&info)
            .unwrap();
        rec.sample(&sample(0), 0).unwrap();
        assert_eq!(rec.finish().unwrap(), path);
        assert!(!partial_path(&path).exists());
        assert_eq!(read_recording(&path).unwrap().samples.len(), 1);
        // An existing recording is not replaced unless asked.
        let err = Recorder::create(&path, names(), &[], false).err().unwrap();
        assert!(err.to_string().contains("--force"), "{err}");
        // Discarded, even one that was to replace it: the existing recording stays as it was.
        let mut rec = Recorder::create(&path, names(), &[], true)
            .unwrap()
            .with_samples(&info)
            .unwrap();
        rec.sample(&sample(7), 7).unwrap();
        rec.discard().unwrap();
        assert!(!partial_path(&path).exists());
        assert_eq!(read_recording(&path).unwrap().samples.len(), 1);
        // Abandoned on an error: removed when it holds nothing of the robot, else kept partial.
        let other = dir.join("other.mcap");
        let rec = Recorder::create(&other, names(), &[], false)
            .unwrap()
            .with_samples(&info)
            .unwrap();
        assert_eq!(rec.joint_states(), 0);
        rec.abandon().unwrap();
        assert!(!partial_path(&other).exists() && !other.exists());
        let mut rec = Recorder::create(&other, names(), &[], false)
            .unwrap()
            .with_samples(&info)
            .unwrap();
        rec.sample(&sample(3), 3).unwrap();
        assert_eq!(rec.joint_states(), 1);
        rec.abandon().unwrap();
        assert_eq!(
            read_recording(&partial_path(&other)).unwrap().samples.len(),
            1
        );
        let rec = Recorder::create(&path, names(), &[], true).unwrap();
        rec.finish().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A valid recording of a few samples and JSON messages, as bytes.
    fn valid_recording_bytes() -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut rec = Recorder::create(
            &path,
            tactus_ipc::joint_names().to_vec(),
            &[("/tactus/beats", "{}")],
            false,
        )
        .unwrap()
        .with_samples(&BTreeMap::from([("arm".into(), "left".into())]))
        .unwrap();
        for t in 0..20u64 {
            let mut sample = JointSample::default();
            sample.robot.tick = t;
            rec.sample(
                &RecordedSample {
                    sample,
                    hands: [HandPose::default(); 2],
                },
                t,
            )
            .unwrap();
            rec.json("/tactus/beats", t, &serde_json::json!({"beat_s": t}))
                .unwrap();
        }
        rec.finish().unwrap();
        std::fs::read(&path).unwrap()
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]
        /// A recording damaged anywhere — bytes flipped, cut short, garbage inserted — is read
        /// up to the damage or refused with an error, never a panic.
        #[test]
        fn a_mutated_recording_never_panics_the_reader(
            flips in proptest::collection::vec((0usize..1 << 20, proptest::prelude::any::<u8>()), 0..8),
            cut in proptest::option::of(0usize..1 << 20),
            insert in proptest::option::of((0usize..1 << 20, proptest::collection::vec(proptest::prelude::any::<u8>(), 1..64))),
        ) {
            let mut bytes = valid_recording_bytes();
            for (at, b) in flips {
                let n = bytes.len();
                bytes[at % n] ^= b;
            }
            if let Some((at, garbage)) = insert {
                let at = at % bytes.len();
                bytes.splice(at..at, garbage);
            }
            if let Some(cut) = cut {
                bytes.truncate(cut % (bytes.len() + 1));
            }
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("m.mcap");
            std::fs::write(&path, &bytes).unwrap();
            if let Ok(rec) = read_recording(&path) {
                proptest::prop_assert!(rec.samples.len() <= 20);
            }
        }

        /// Any bytes as a CDR sample: a sample or `None`, never a panic.
        #[test]
        fn random_bytes_are_never_a_panic_as_a_sample(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..2 * SAMPLE_CDR_LEN)) {
            let _ = sample_from_cdr(&bytes);
        }
    }
}
