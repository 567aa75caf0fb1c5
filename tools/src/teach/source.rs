//! The simulated teacher as BLInK's sample source.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use crossbeam_channel::{Receiver, Sender};
use tactus_rt::os;
use tactus_sim::teacher::{Task, TeacherConfig, demonstrate};
use tactus_sim::{BaxterModel, NEUTRAL};

use super::app::{Msg, Sampled};

/// The simulated teacher as a sample source: the idle robot at 1 kHz (× speed), and on each
/// seed from `record` one demonstration, then [`Msg::TeacherDone`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn teacher_source(
    model: &BaxterModel,
    robot: &tactus_sim::RobotConfig,
    task: Task,
    speed: f64,
    stop: &AtomicBool,
    record: &Receiver<u64>,
    out: &Sender<Sampled>,
    msgs: &Sender<Msg>,
) -> Result<()> {
    let mut idle =
        tactus_sim::SimBaxter::with_pose(model.clone(), robot.clone(), 1, [NEUTRAL, NEUTRAL]);
    let mut sequence = 0u64;
    let period_ns = (1e6 / speed) as u64;
    let mut next = os::monotonic_ns();
    let mut emit = |state: &tactus_sim::RobotState, demo: bool, next: &mut u64| -> bool {
        *next += period_ns;
        let now = os::monotonic_ns();
        if *next > now + 200_000 {
            std::thread::sleep(Duration::from_nanos(*next - now));
        }
        let mut sample = state.to_message(0);
        sample.sequence = sequence;
        sample.sampled.monotonic_ns = os::monotonic_ns();
        sequence += 1;
        out.send(Sampled { sample, demo }).is_ok()
    };
    while !stop.load(Ordering::Relaxed) {
        if let Ok(seed) = record.try_recv() {
            let demo = demonstrate(model, robot, task, seed, &TeacherConfig::default())
                .with_context(|| format!("simulated demonstration (seed {seed})"))?;
            for state in &demo.samples {
                if stop.load(Ordering::Relaxed) || !emit(state, true, &mut next) {
                    return Ok(());
                }
            }
            let _ = msgs.send(Msg::TeacherDone);
            let last = demo.samples.last().map(|s| s.position).unwrap_or_default();
            idle = tactus_sim::SimBaxter::with_pose(
                model.clone(),
                robot.clone(),
                seed,
                [
                    std::array::from_fn(|j| last[j]),
                    std::array::from_fn(|j| last[7 + j]),
                ],
            );
            next = os::monotonic_ns();
            continue;
        }
        idle.step();
        let state = *idle.sensed();
        if !emit(&state, false, &mut next) {
            return Ok(());
        }
    }
    Ok(())
}
