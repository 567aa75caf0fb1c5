//! What each stack process writes on exit (`<role>.json` in the stats folder): its loop's
//! timing and the latencies it measured. `tactus jitter --ipc` reads these back.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::RtStats;
use crate::histogram::Summary;
use crate::stack::StackError;

/// A real-time loop's timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopStats {
    /// Cycles run.
    pub cycles: u64,
    /// Deadlines missed (skipped to the next one on the grid).
    pub overruns: u64,
    /// Wake-up lateness past each deadline.
    pub lateness: Summary,
    /// Time the loop body took.
    pub step: Summary,
    /// Lateness histogram: (bucket floor \[ns\], count), non-empty buckets only.
    pub lateness_buckets: Vec<(u64, u64)>,
}

impl From<&RtStats> for LoopStats {
    fn from(stats: &RtStats) -> Self {
        LoopStats {
            cycles: stats.cycles,
            overruns: stats.overruns,
            lateness: stats.lateness.summary(),
            step: stats.duration.summary(),
            lateness_buckets: stats.lateness.buckets().collect(),
        }
    }
}

/// One process's statistics file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessStats {
    /// Which process (`sim`, `sampler`, `interp`).
    pub process: String,
    /// Its loop.
    pub rt: LoopStats,
    /// Robot: from the sampler's stamp to the command's arrival at the robot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampler_to_robot: Option<Summary>,
    /// Interpolator: from the sampler's stamp to the interpolator's tick.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampler_to_interp: Option<Summary>,
    /// Latency measurements taken.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_samples: Option<u64>,
    /// Sampler: samples produced.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub produced: Option<u64>,
    /// Sampler: robot ticks that never reached it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skipped_robot_ticks: Option<u64>,
    /// Interpolator: statuses dropped because the queue was full.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dropped_statuses: Option<u64>,
    /// Robot: commands the robot refused (NaN, a gripper out of range), with the first reason.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refused_commands: Option<u64>,
}

impl ProcessStats {
    /// Statistics of `process` with its loop's timing and nothing else yet.
    pub fn new(process: &str, rt: &RtStats) -> ProcessStats {
        ProcessStats {
            process: process.to_string(),
            rt: rt.into(),
            sampler_to_robot: None,
            sampler_to_interp: None,
            latency_samples: None,
            produced: None,
            skipped_robot_ticks: None,
            dropped_statuses: None,
            refused_commands: None,
        }
    }

    /// Writes the file through a temporary one, so a reader never sees half of it.
    pub fn write(&self, path: &Path) -> Result<(), StackError> {
        let text = serde_json::to_string_pretty(self).expect("statistics always serialise");
        crate::fsutil::write_atomically(path, text.as_bytes()).map_err(StackError::io(path))
    }

    /// Reads a file written by [`ProcessStats::write`].
    pub fn read(path: &Path) -> Result<ProcessStats, StackError> {
        let text = std::fs::read_to_string(path).map_err(StackError::io(path))?;
        serde_json::from_str(&text)
            .map_err(|e| StackError::Config(format!("{}: {e}", path.display())))
    }
}
