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

use anyhow::{Context, Result};
use tactus_ipc::{JointSample, NUM_JOINTS};

/// `sensor_msgs/msg/JointState` with its dependencies, in the `ros2msg` schema format.
const JOINT_STATE_SCHEMA: &str = "std_msgs/Header header\nstring[] name\nfloat64[] position\n\
float64[] velocity\nfloat64[] effort\n\
================================================================================\n\
MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
================================================================================\n\
MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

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
    path: PathBuf,
    names: Vec<String>,
    joints: u16,
    json: BTreeMap<&'static str, u16>,
    sequence: u32,
    messages: u64,
}

impl Recorder {
    /// Creates `path` with a joint-state channel (`/joint_states`) and one JSON channel per
    /// `(topic, schema)` in `json_topics`.
    pub fn create(
        path: &Path,
        joint_names: Vec<String>,
        json_topics: &[(&'static str, &'static str)],
    ) -> Result<Recorder> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap::Writer::new(BufWriter::new(file))
            .with_context(|| format!("starting the MCAP file {}", path.display()))?;
        let schema = writer.add_schema(
            "sensor_msgs/msg/JointState",
            "ros2msg",
            JOINT_STATE_SCHEMA.as_bytes(),
        )?;
        let joints = writer.add_channel(schema, "/joint_states", "cdr", &BTreeMap::new())?;
        let mut json = BTreeMap::new();
        for (topic, schema_text) in json_topics {
            let name = topic.trim_start_matches('/').replace('/', ".");
            let schema = writer.add_schema(&name, "jsonschema", schema_text.as_bytes())?;
            json.insert(
                *topic,
                writer.add_channel(schema, topic, "json", &BTreeMap::new())?,
            );
        }
        assert_eq!(joint_names.len(), NUM_JOINTS);
        Ok(Recorder {
            writer,
            path: path.to_path_buf(),
            names: joint_names,
            joints,
            json,
            sequence: 0,
            messages: 0,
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
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// Records one sample on `/joint_states`.
    pub fn joint_state(&mut self, sample: &JointSample, time_ns: u64) -> Result<()> {
        let data = joint_state_cdr(&self.names, sample, time_ns);
        self.write(self.joints, time_ns, &data)
    }

    /// Records a JSON message on one of the JSON topics.
    pub fn json(&mut self, topic: &str, time_ns: u64, value: &serde_json::Value) -> Result<()> {
        let channel = *self
            .json
            .get(topic)
            .with_context(|| format!("no MCAP channel {topic}"))?;
        self.write(channel, time_ns, value.to_string().as_bytes())
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .with_context(|| format!("finishing {}", self.path.display()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let mut rec = Recorder::create(&path, names, &[("/tactus/beats", "{}")]).unwrap();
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
}
