//! The model folder `tactus learn` writes and `tactus replay` reads: `model.json` (what was
//! learned, [`ModelMeta`]) and `trajectory.csv` (the learned hand path at 1 kHz with the joint
//! angles from inverse kinematics). Written into a fresh folder and swapped in, so a crash
//! never leaves half a model; a folder that is not a model is never replaced.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tactus_ipc::{NUM_JOINTS, Side};
use tactus_learners::lfd::LearnedTask;

use crate::TaskError;

/// `model.json`'s schema name.
pub const MODEL_SCHEMA: &str = "tactus-lfd-model-v1";

/// One demonstration a model was learned from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoMeta {
    /// The recording.
    pub file: String,
    /// Its `source` metadata (e.g. "simulated teacher, pick-and-place, seed 3").
    pub source: Option<String>,
    /// Samples.
    pub samples: usize,
    /// Length \[s\].
    pub duration_s: Option<f64>,
    /// Key-points found in it.
    pub keypoints: usize,
}

/// A point the smoothing spline is pinned to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnchorMeta {
    /// When \[s\].
    pub time_s: f64,
    /// The features there.
    pub value: Vec<f64>,
    /// Its weight.
    pub weight: f64,
    /// The HMM state it stands for (none for pinned start, end, grasp, release).
    pub state: Option<usize>,
}

/// A gripper event of the learned task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GripperEventMeta {
    /// When \[s\].
    pub time_s: f64,
    /// Which arm ("left", "right").
    pub arm: String,
    /// "grasp" or "release".
    pub event: String,
}

/// The learner's settings, as used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingsMeta {
    /// Key-point spacing along the path \[m\].
    pub keypoint_distance_m: f64,
    /// Weight of orientation against position.
    pub orientation_weight: f64,
    /// Weight of the gripper in clustering.
    pub gripper_weight: f64,
    /// Weight of the gripper in the alignment.
    pub alignment_gripper_weight: f64,
    /// "reference" or "mean".
    pub timeline: String,
    /// Spline smoothing.
    pub smoothing: f64,
    /// Samples per demonstration in the alignment.
    pub alignment_samples: usize,
    /// Seed.
    pub seed: u64,
}

/// A grasp or release of the learned path against the simulated teacher's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventError {
    /// "grasp" or "release" (what the learned path does).
    pub event: String,
    /// What the teacher did there ("grasp", "release"); absent in replay reports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intended: Option<String>,
    /// When \[s\] (learned time); absent in replay reports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_s: Option<f64>,
    /// Distance to the teacher's point \[m\].
    pub error_m: f64,
}

/// One arm of the learned path against the teacher's intended path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmQuality {
    /// "left" or "right".
    pub arm: String,
    /// False when the task does not use this arm (then nothing else is given).
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub used_by_task: bool,
    /// RMSE of the learned path to the intended one \[m\].
    #[serde(default)]
    pub path_rmse_m: f64,
    /// Largest distance \[m\].
    #[serde(default)]
    pub path_max_m: f64,
    /// Gripper events learned.
    #[serde(default)]
    pub gripper_events: usize,
    /// Gripper events the task has.
    #[serde(default)]
    pub intended_gripper_events: usize,
    /// Whether they are the same events in the same order.
    #[serde(default)]
    pub events_in_order: bool,
    /// Each event's distance.
    #[serde(default)]
    pub grasp_release: Vec<EventError>,
}

fn yes() -> bool {
    true
}

fn is_true(b: &bool) -> bool {
    *b
}

/// The learned path against the simulated teacher's intended one (for its demonstrations).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeacherQuality {
    /// The teacher's task ("pick-and-place", "stack-cups").
    pub task: String,
    /// Per learned arm.
    pub arms: Vec<ArmQuality>,
}

/// Seconds each stage took.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Reading the recordings.
    pub read_s: f64,
    /// The learning pipeline.
    pub learn_s: f64,
    /// Inverse kinematics.
    pub ik_s: f64,
    /// All of it.
    pub total_s: f64,
}

/// `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// [`MODEL_SCHEMA`].
    pub schema: String,
    /// The tactus version that wrote it.
    pub version: String,
    /// The learned arms ("left", "right").
    pub arms: Vec<String>,
    /// The tool frame learned ("gripper").
    pub tool: String,
    /// Rate of `trajectory.csv` \[Hz\].
    pub rate_hz: f64,
    /// Length of the learned trajectory \[s\].
    pub duration_s: f64,
    /// Rows of `trajectory.csv`.
    pub samples: usize,
    /// The demonstrations.
    pub demos: Vec<DemoMeta>,
    /// Index of the reference demonstration.
    pub reference_demo: usize,
    /// Clusters (HMM states).
    pub clusters: usize,
    /// States every demonstration visits.
    pub kept_states: Vec<usize>,
    /// Baum–Welch iterations.
    pub hmm_iterations: usize,
    /// Log-likelihood after each iteration.
    pub hmm_log_likelihood: Vec<f64>,
    /// Each demonstration's log-likelihood per key-point.
    pub demo_log_likelihood: Vec<f64>,
    /// Where the spline is pinned.
    pub anchors: Vec<AnchorMeta>,
    /// Demonstrations whose gripper pattern differs from the others'.
    pub gripper_outliers: Vec<String>,
    /// The learned task's gripper events.
    pub gripper_events: Vec<GripperEventMeta>,
    /// The settings used.
    pub settings: SettingsMeta,
    /// Against the simulated teacher's intended path, for its demonstrations.
    pub teacher_quality: Option<TeacherQuality>,
    /// How long it took.
    pub timing: Timing,
}

impl ModelMeta {
    /// The learned arms as sides.
    pub fn sides(&self, path: &Path) -> Result<Vec<Side>, TaskError> {
        self.arms
            .iter()
            .map(|a| {
                a.parse::<Side>().map_err(|_| TaskError::Model {
                    path: path.to_path_buf(),
                    reason: format!("arm {a:?} is neither left nor right"),
                })
            })
            .collect()
    }
}

/// The CSV header of `trajectory.csv`.
pub fn trajectory_header(sides: &[Side]) -> Vec<String> {
    let mut h = vec!["t".to_string()];
    for s in sides {
        for c in ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper"] {
            h.push(format!("{}_{c}", s.name()));
        }
    }
    h.extend(tactus_ipc::joint_names());
    h
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TaskError + '_ {
    move |source| TaskError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn csv_error(path: &Path) -> impl FnOnce(csv::Error) -> TaskError + '_ {
    move |e| TaskError::Model {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// Writes the model into a fresh folder beside `out`, then swaps it in; `extra` adds files
/// (a figure) into the fresh folder first. Refuses to replace a folder that is not a model.
pub fn write_model_dir(
    out: &Path,
    meta: &ModelMeta,
    task: &LearnedTask,
    sides: &[Side],
    joints: &[[f64; NUM_JOINTS]],
    extra: impl FnOnce(&Path) -> Result<(), Box<dyn std::error::Error + Send + Sync>>,
) -> Result<(), TaskError> {
    if out.exists() && !out.join("model.json").exists() {
        let empty = out
            .read_dir()
            .map(|mut d| d.next().is_none())
            .unwrap_or(false);
        if !empty {
            return Err(TaskError::NotAModel(out.to_path_buf()));
        }
    }
    if out.join("model.json").exists() {
        let json = out.join("model.json");
        let text = std::fs::read_to_string(&json).map_err(io(&json))?;
        if serde_json::from_str::<ModelMeta>(&text).is_err() {
            return Err(TaskError::ForeignFiles {
                dir: out.to_path_buf(),
                what: "a model.json that is not a tactus model".into(),
            });
        }
    }
    let name = out
        .file_name()
        .map_or("model".into(), |n| n.to_string_lossy().into_owned());
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let result = (|| -> Result<(), TaskError> {
        let json_path = tmp.join("model.json");
        let text = serde_json::to_string_pretty(meta).expect("model metadata serialises");
        std::fs::write(&json_path, text).map_err(io(&json_path))?;
        let csv_path = tmp.join("trajectory.csv");
        let mut w = csv::Writer::from_path(&csv_path).map_err(csv_error(&csv_path))?;
        w.write_record(trajectory_header(sides))
            .map_err(csv_error(&csv_path))?;
        for ((t, row), q) in task.times.iter().zip(&task.trajectory).zip(joints) {
            let mut rec = Vec::with_capacity(1 + row.len() + NUM_JOINTS);
            rec.push(format!("{t:.3}"));
            rec.extend(row.iter().map(|v| format!("{v:.7}")));
            rec.extend(q.iter().map(|v| format!("{v:.7}")));
            w.write_record(&rec).map_err(csv_error(&csv_path))?;
        }
        w.flush().map_err(io(&csv_path))?;
        extra(&tmp).map_err(TaskError::Extra)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    replace_model_dir(&tmp, out)
}

/// Puts the model written in `tmp` at `out`. An old model there is replaced only if every
/// entry in it is a file the new model has too (tactus's own files: nothing a user put there
/// is deleted); it is moved aside first and removed only once the new one is in place, so a
/// failure at any point leaves one whole model at `out`.
fn replace_model_dir(tmp: &Path, out: &Path) -> Result<(), TaskError> {
    if !out.exists() {
        return std::fs::rename(tmp, out).map_err(io(out));
    }
    let ours: Vec<std::ffi::OsString> = std::fs::read_dir(tmp)
        .map_err(io(tmp))?
        .filter_map(|e| e.ok().map(|e| e.file_name()))
        .collect();
    for entry in std::fs::read_dir(out).map_err(io(out))? {
        let entry = entry.map_err(io(out))?;
        let is_file = entry.file_type().map(|t| t.is_file()).unwrap_or(false);
        if !is_file || !ours.contains(&entry.file_name()) {
            let _ = std::fs::remove_dir_all(tmp);
            return Err(TaskError::ForeignFiles {
                dir: out.to_path_buf(),
                what: format!("{:?}", entry.file_name()),
            });
        }
    }
    let aside = tmp.with_extension("old");
    let _ = std::fs::remove_dir_all(&aside);
    std::fs::rename(out, &aside).map_err(io(out))?;
    if let Err(e) = std::fs::rename(tmp, out) {
        let _ = std::fs::rename(&aside, out);
        return Err(io(out)(e));
    }
    for entry in std::fs::read_dir(&aside).map_err(io(&aside))? {
        let path = entry.map_err(io(&aside))?.path();
        std::fs::remove_file(&path).map_err(io(&path))?;
    }
    std::fs::remove_dir(&aside).map_err(io(&aside))
}

/// A model folder read back.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDir {
    /// The folder.
    pub dir: PathBuf,
    /// `model.json`.
    pub meta: ModelMeta,
    /// The learned arms.
    pub arms: Vec<Side>,
    /// `trajectory.csv`: time \[s\] per row.
    pub times: Vec<f64>,
    /// Per row, each learned hand's 8 features (position, quaternion w x y z, gripper).
    pub hands: Vec<Vec<f64>>,
    /// Per row, the 14 joint angles.
    pub joints: Vec<[f64; NUM_JOINTS]>,
    /// Gripper events, in time order: (time s, arm, closes).
    pub events: Vec<(f64, Side, bool)>,
    /// The simulated teacher's task, when the model was learned from its demonstrations.
    pub teacher_task: Option<tactus_sim::teacher::Task>,
}

/// Reads a model folder written by [`write_model_dir`], checking every value.
pub fn read_model_dir(dir: &Path) -> Result<ModelDir, TaskError> {
    let json_path = dir.join("model.json");
    if !dir.is_dir() {
        return Err(TaskError::Model {
            path: dir.to_path_buf(),
            reason: if dir.exists() {
                "not a folder".into()
            } else {
                "does not exist".into()
            },
        });
    }
    let text = std::fs::read_to_string(&json_path).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => TaskError::Model {
            path: json_path.clone(),
            reason: "missing".into(),
        },
        _ => TaskError::Io {
            path: json_path.clone(),
            source,
        },
    })?;
    let meta: ModelMeta = serde_json::from_str(&text).map_err(|e| TaskError::Model {
        path: json_path.clone(),
        reason: e.to_string(),
    })?;
    let bad = |reason: String| TaskError::Model {
        path: json_path.clone(),
        reason,
    };
    if meta.schema != MODEL_SCHEMA {
        return Err(bad(format!(
            "schema {:?} is not {MODEL_SCHEMA}",
            meta.schema
        )));
    }
    let arms = meta.sides(&json_path)?;
    let mut events = Vec::new();
    for e in &meta.gripper_events {
        let closes = match e.event.as_str() {
            "grasp" => true,
            "release" => false,
            other => {
                return Err(bad(format!(
                    "gripper event {other:?} is neither grasp nor release"
                )));
            }
        };
        let side = e.arm.parse::<Side>().map_err(|_| {
            bad(format!(
                "gripper event arm {:?} is neither left nor right",
                e.arm
            ))
        })?;
        if !e.time_s.is_finite() {
            return Err(bad("a gripper event's time is not finite".into()));
        }
        events.push((e.time_s, side, closes));
    }
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let csv_path = dir.join("trajectory.csv");
    let mut reader = csv::Reader::from_path(&csv_path).map_err(csv_error(&csv_path))?;
    let width = 1 + 8 * arms.len() + NUM_JOINTS;
    let (mut times, mut hands, mut joints) = (Vec::new(), Vec::new(), Vec::new());
    let row_error = |row: usize, reason: String| TaskError::Model {
        path: csv_path.clone(),
        reason: format!("row {row}: {reason}"),
    };
    for (i, rec) in reader.records().enumerate() {
        let rec = rec.map_err(|e| row_error(i + 2, e.to_string()))?;
        if rec.len() != width {
            return Err(row_error(
                i + 2,
                format!("{} columns, expected {width}", rec.len()),
            ));
        }
        let values: Vec<f64> = rec
            .iter()
            .map(|f| f.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| row_error(i + 2, "not a number".into()))?;
        if let Some(c) = values.iter().position(|v| !v.is_finite()) {
            return Err(row_error(i + 2, format!("column {} is not finite", c + 1)));
        }
        times.push(values[0]);
        hands.push(values[1..1 + 8 * arms.len()].to_vec());
        joints.push(std::array::from_fn(|j| values[1 + 8 * arms.len() + j]));
    }
    if times.len() < 2 {
        return Err(TaskError::Model {
            path: csv_path,
            reason: "holds no trajectory".into(),
        });
    }
    let teacher_task = meta
        .teacher_quality
        .as_ref()
        .and_then(|q| q.task.parse().ok());
    Ok(ModelDir {
        dir: dir.to_path_buf(),
        teacher_task,
        meta,
        arms,
        times,
        hands,
        joints,
        events,
    })
}
