//! The wire form of tactus messages between hosts: the message's own bytes (every message is
//! `Pod`: fixed size, no padding, no pointers), sent with a schema naming its type, its layout
//! version and its byte order. A receiver takes a payload only when all three and its length
//! match; anything else is refused by name, never reinterpreted.

use bytemuck::Pod;
use tactus_ipc::{BeatEvent, GoalStatus, JointSample, MESSAGE_VERSION, TrajectoryGoal};

#[cfg(not(target_endian = "little"))]
compile_error!(
    "tactus's wire form is the messages' little-endian bytes: a big-endian host would need a byte-swapping codec"
);

/// A message that may cross to another host.
pub trait WireMessage: Pod + std::fmt::Debug {
    /// Its type's name in the schema.
    const NAME: &'static str;
    /// The message's own layout version field.
    fn version(&self) -> u16;
    /// Applies `f` to every time on the sender's monotonic clock it carries (times of 0, which
    /// mean "none" or lockstep, stay 0), to move it to another host's clock. Ticks are the
    /// robot's own count and stay as they are.
    fn map_times(&mut self, f: &dyn Fn(u64) -> u64);
    /// The robot tick a downsampling route keeps on its grid (samples); `None`: downsample by
    /// arrival time.
    fn grid_tick(&self) -> Option<u64> {
        None
    }
    /// Whether, arriving at `now_ns` (this host's `CLOCK_MONOTONIC`, after translation), the
    /// message is already too late to act on (a beat whose committed beat is past).
    fn stale_at(&self, _now_ns: u64) -> bool {
        false
    }
}

fn map_nonzero(t: &mut u64, f: &dyn Fn(u64) -> u64) {
    if *t != 0 {
        *t = f(*t);
    }
}

impl WireMessage for BeatEvent {
    const NAME: &'static str = "BeatEvent";
    fn version(&self) -> u16 {
        self.version
    }
    fn map_times(&mut self, f: &dyn Fn(u64) -> u64) {
        map_nonzero(&mut self.stamp.monotonic_ns, f);
        map_nonzero(&mut self.audio_origin_ns, f);
        let used = (self.count as usize).min(self.beats_ns.len());
        for t in &mut self.beats_ns[..used] {
            map_nonzero(t, f);
        }
    }
    fn stale_at(&self, now_ns: u64) -> bool {
        // The end-of-stream word (count 0) is never stale.
        self.count > 0 && self.beats_ns[0] <= now_ns
    }
}

impl WireMessage for JointSample {
    const NAME: &'static str = "JointSample";
    fn version(&self) -> u16 {
        self.version
    }
    fn map_times(&mut self, f: &dyn Fn(u64) -> u64) {
        map_nonzero(&mut self.robot.monotonic_ns, f);
        map_nonzero(&mut self.sampled.monotonic_ns, f);
    }
    fn grid_tick(&self) -> Option<u64> {
        Some(self.robot.tick)
    }
}

impl WireMessage for TrajectoryGoal {
    const NAME: &'static str = "TrajectoryGoal";
    fn version(&self) -> u16 {
        self.version
    }
    fn map_times(&mut self, f: &dyn Fn(u64) -> u64) {
        map_nonzero(&mut self.stamp.monotonic_ns, f);
    }
}

impl WireMessage for GoalStatus {
    const NAME: &'static str = "GoalStatus";
    fn version(&self) -> u16 {
        self.version
    }
    fn map_times(&mut self, f: &dyn Fn(u64) -> u64) {
        map_nonzero(&mut self.stamp.monotonic_ns, f);
    }
}

/// The schema string sent with every `T`: `tactus/<type>/v<version>/le`.
pub fn schema<T: WireMessage>() -> String {
    format!("tactus/{}/v{MESSAGE_VERSION}/le", T::NAME)
}

/// Why a payload was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// The sender named another type, version or byte order (or none).
    #[error(
        "schema {got:?} where {want:?} was expected (another message type, or a tactus of another message version)"
    )]
    Schema {
        /// What came.
        got: String,
        /// What this build speaks.
        want: String,
    },
    /// The payload's length is not the message's.
    #[error("{len} bytes where a {name} is {want} bytes")]
    Length {
        /// The message type.
        name: &'static str,
        /// What came.
        len: usize,
        /// Its size.
        want: usize,
    },
    /// The message's own version field disagrees with this build's.
    #[error("a {name} of message version {got} (this build speaks {MESSAGE_VERSION})")]
    Version {
        /// The message type.
        name: &'static str,
        /// Its version field.
        got: u16,
    },
}

/// The bytes to send for `msg`.
pub fn encode<T: WireMessage>(msg: &T) -> &[u8] {
    bytemuck::bytes_of(msg)
}

/// The message in `payload`, sent with `schema_got` (`None`: the sender named none).
pub fn decode<T: WireMessage>(payload: &[u8], schema_got: Option<&str>) -> Result<T, WireError> {
    let want = schema::<T>();
    if schema_got != Some(want.as_str()) {
        return Err(WireError::Schema {
            got: schema_got.unwrap_or("(none)").to_string(),
            want,
        });
    }
    let msg: T = bytemuck::try_pod_read_unaligned(payload).map_err(|_| WireError::Length {
        name: T::NAME,
        len: payload.len(),
        want: std::mem::size_of::<T>(),
    })?;
    if msg.version() != MESSAGE_VERSION {
        return Err(WireError::Version {
            name: T::NAME,
            got: msg.version(),
        });
    }
    Ok(msg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_ipc::{GoalReason, GoalState, Side, Stamp};

    #[test]
    fn messages_come_back_as_they_left() {
        let mut goal = TrajectoryGoal::target(9, Side::Left, [0.25; 7], 1234);
        goal.sender = u128::MAX - 7;
        let back: TrajectoryGoal =
            decode(encode(&goal), Some(&schema::<TrajectoryGoal>())).unwrap();
        assert_eq!(back, goal);
        let status = GoalStatus::new(
            9,
            GoalState::Reached,
            GoalReason::None,
            Stamp {
                tick: 5,
                monotonic_ns: 6,
            },
            "arrived",
        );
        let back: GoalStatus = decode(encode(&status), Some(&schema::<GoalStatus>())).unwrap();
        assert_eq!(back.text(), "arrived");
        assert_eq!(back, status);
    }

    #[test]
    fn wrong_type_length_or_version_is_refused_by_name() {
        let sample = JointSample::default();
        let bytes = encode(&sample);
        let err = decode::<BeatEvent>(bytes, Some(&schema::<JointSample>())).unwrap_err();
        assert!(matches!(err, WireError::Schema { .. }), "{err}");
        assert!(err.to_string().contains("tactus/JointSample/v"), "{err}");
        let err = decode::<JointSample>(&bytes[..100], Some(&schema::<JointSample>())).unwrap_err();
        assert_eq!(
            err,
            WireError::Length {
                name: "JointSample",
                len: 100,
                want: bytes.len()
            }
        );
        let err = decode::<JointSample>(bytes, None).unwrap_err();
        assert!(err.to_string().contains("(none)"), "{err}");
        let mut old = sample;
        old.version = MESSAGE_VERSION - 1;
        let err = decode::<JointSample>(encode(&old), Some(&schema::<JointSample>())).unwrap_err();
        assert_eq!(
            err,
            WireError::Version {
                name: "JointSample",
                got: MESSAGE_VERSION - 1
            }
        );
    }

    #[test]
    fn beats_move_to_another_clock_and_unset_times_stay_unset() {
        let mut beat = BeatEvent {
            version: MESSAGE_VERSION,
            count: 2,
            confidence: 0.9,
            stamp: Stamp {
                tick: 0,
                monotonic_ns: 100,
            },
            period_ns: 500,
            index: 3,
            audio_origin_ns: 0,
            beats_ns: [1000, 1500, 7, 7, 7, 7, 7, 7],
        };
        beat.map_times(&|t| t + 10);
        assert_eq!(beat.stamp.monotonic_ns, 110);
        assert_eq!(beat.audio_origin_ns, 0);
        assert_eq!(&beat.beats_ns[..3], &[1010, 1510, 7]);
    }

    proptest::proptest! {
        /// Any bytes of the right length decode to a message or a named refusal, never a panic.
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
            let _ = decode::<JointSample>(&bytes, Some(&schema::<JointSample>()));
            let _ = decode::<BeatEvent>(&bytes, Some(&schema::<BeatEvent>()));
            let _ = decode::<GoalStatus>(&bytes, Some(&schema::<GoalStatus>()));
        }
    }
}
