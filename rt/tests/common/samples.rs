//! Robot samples for the interpolator's and the guard's tests and benches, shared by path.

use tactus_ipc::{JointSample, NUM_JOINTS, Stamp};
use tactus_sim::NEUTRAL;

/// Both arms at the neutral pose.
pub fn neutral14() -> [f64; NUM_JOINTS] {
    std::array::from_fn(|i| NEUTRAL[i % 7])
}

/// The robot's sample of tick `tick` with the arms at `q` (stamped and sampled that tick, with
/// no clock behind it).
pub fn sample(tick: u64, q: [f64; NUM_JOINTS]) -> JointSample {
    let stamp = Stamp {
        tick,
        monotonic_ns: 0,
    };
    JointSample {
        robot: stamp,
        sampled: stamp,
        position: q,
        ..JointSample::default()
    }
}

/// The robot at rest at the neutral pose, tick `tick`.
pub fn at_rest(tick: u64) -> JointSample {
    sample(tick, neutral14())
}
