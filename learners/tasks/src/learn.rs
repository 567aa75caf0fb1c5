//! A task from recorded demonstrations: read the recordings (`tactus capture` MCAP files),
//! choose the arms, run the thesis's pipeline (`tactus_learners::lfd`), turn the learned hand
//! path into joint angles, measure it against the simulated teacher's intended path when the
//! demonstrations came from it, and write the model folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use tactus_ipc::{NUM_JOINTS, Side};
use tactus_learners::lfd::kin::{hand_features, hand_layout, joint_trajectory};
use tactus_learners::lfd::{Demo, LearnedTask, LfdConfig, Stage, learn};
use tactus_learners::metrics::{distance_to_path, path_rmse};
use tactus_record::read_recording;
use tactus_sim::teacher::{GripperEvent as TeacherEvent, Task, TaskPath};
use tactus_sim::{BaxterModel, Tool};

use crate::TaskError;
use crate::model::{
    AnchorMeta, ArmQuality, DemoMeta, EventError, GripperEventMeta, MODEL_SCHEMA, ModelMeta,
    SettingsMeta, TeacherQuality, Timing, write_model_dir,
};

/// Inverse kinematics every this many samples of the 1 kHz trajectory (see
/// [`joint_trajectory`]).
pub const IK_EVERY: usize = 5;

/// Which arms to learn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmChoice {
    /// The arms that move or use their gripper in the demonstrations.
    Auto,
    /// These.
    Only(&'static [Side]),
}

/// One demonstration file as read.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// The file.
    pub path: PathBuf,
    /// Sample times from its start \[s\].
    pub times: Vec<f64>,
    /// Joint angles per sample.
    pub joints: Vec<[f64; NUM_JOINTS]>,
    /// Gripper openings per sample.
    pub gripper: Vec<[f64; 2]>,
    /// Its `source` metadata.
    pub source: Option<String>,
    /// What was wrong with the file, if its end was damaged (the rest was read).
    pub damage: Option<String>,
}

/// Whether `path` is a recording that was never finished (`NAME.mcap.partial`: its recorder
/// crashed or was killed).
fn is_partial_recording(path: &Path) -> bool {
    path.to_string_lossy().ends_with(".mcap.partial")
}

/// The `.mcap` files `paths` name: files as given, folders' `.mcap` files in name order, and
/// a folder's `.mcap.partial` files whose finished recording is not there (what a crashed
/// recorder left: [`load`] reads what they hold and says so).
pub fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>, TaskError> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut inside: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|source| TaskError::Io {
                    path: p.clone(),
                    source,
                })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.extension().is_some_and(|e| e == "mcap")
                        || (is_partial_recording(f) && !f.with_extension("").exists())
                })
                .collect();
            inside.sort();
            if inside.is_empty() {
                let holds_csv = std::fs::read_dir(p)
                    .map(|d| d.filter_map(Result::ok).any(|e| is_csv(&e.path())))
                    .unwrap_or(false);
                return Err(TaskError::Demos(if holds_csv {
                    format!(
                        "folder {} holds no .mcap demonstrations, only CSVs (as `tactus \
                         teach-sim` writes); {MCAP_ONLY}",
                        p.display()
                    )
                } else {
                    format!("folder {} holds no .mcap demonstrations", p.display())
                }));
            }
            out.extend(inside);
        } else if p.exists() {
            if is_csv(p) {
                return Err(TaskError::Demos(format!(
                    "{} is a CSV (as `tactus teach-sim` writes); {MCAP_ONLY}",
                    p.display()
                )));
            }
            out.push(p.clone());
        } else {
            return Err(TaskError::Demos(format!(
                "demonstration {} does not exist",
                p.display()
            )));
        }
    }
    Ok(out)
}

/// What to do with demonstrations that are not recordings.
const MCAP_ONLY: &str = "`tactus learn` reads MCAP recordings: record the simulated teacher's \
    demonstrations with `tactus capture --teacher TASK --demos N --out DIR`, or your own with \
    `tactus capture` or `tactus teach`";

fn is_csv(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
}

/// The longest gap between two samples of a demonstration \[ticks\]: a recorder that lost a
/// second of samples did not record one demonstration.
pub const MAX_SAMPLE_GAP_TICKS: u64 = 1000;
/// The longest demonstration \[ticks\]: 30 minutes.
pub const MAX_DEMO_TICKS: u64 = 30 * 60 * 1000;

/// Reads one demonstration (at least 3 samples of `/tactus/samples`, robot ticks increasing
/// with gaps of at most [`MAX_SAMPLE_GAP_TICKS`], at most [`MAX_DEMO_TICKS`] long).
pub fn load(path: &Path) -> Result<Recorded, TaskError> {
    let rec = read_recording(path)?;
    if rec.samples.len() < 3 {
        return Err(TaskError::Demos(format!(
            "{} holds {} samples of /tactus/samples; a demonstration needs at least 3 \
             (was it recorded by `tactus capture`?)",
            path.display(),
            rec.samples.len()
        )));
    }
    // Times come from the robot's ticks: they must increase, without gaps a demonstration
    // cannot have, within a bounded length (what is resampled later is sized by them).
    for (k, w) in rec.samples.windows(2).enumerate() {
        let (a, b) = (w[0].sample.robot.tick, w[1].sample.robot.tick);
        let problem = if b <= a {
            Some(format!(
                "its robot tick goes from {a} to {b} (ticks must increase)"
            ))
        } else if b - a > MAX_SAMPLE_GAP_TICKS {
            Some(format!(
                "{} ms pass between two samples (ticks {a} and {b}; at most {MAX_SAMPLE_GAP_TICKS} ms)",
                b - a
            ))
        } else {
            None
        };
        if let Some(problem) = problem {
            return Err(TaskError::Demos(format!(
                "{}, sample {}: {problem}; is it one demonstration of one robot?",
                path.display(),
                k + 1
            )));
        }
    }
    let first = rec.samples[0].sample.robot.tick;
    let span = rec.samples[rec.samples.len() - 1].sample.robot.tick - first;
    if span > MAX_DEMO_TICKS {
        return Err(TaskError::Demos(format!(
            "{} lasts {:.0} s; a demonstration may last at most {} s",
            path.display(),
            span as f64 * tactus_ipc::TICK_S,
            MAX_DEMO_TICKS / 1000
        )));
    }
    Ok(Recorded {
        path: path.to_path_buf(),
        times: rec
            .samples
            .iter()
            .map(|s| s.sample.robot.tick.saturating_sub(first) as f64 * tactus_ipc::TICK_S)
            .collect(),
        joints: rec.samples.iter().map(|s| s.sample.position).collect(),
        gripper: rec.samples.iter().map(|s| s.sample.gripper).collect(),
        source: rec.info.get("source").cloned(),
        damage: match (is_partial_recording(path), rec.damage) {
            (true, damage) => Some(format!(
                "a recording that was never finished (its recorder stopped before the end{})",
                damage.map(|d| format!(": {d}")).unwrap_or_default()
            )),
            (false, damage) => damage,
        },
    })
}

/// The arms that move more than 2 cm or change their gripper in any demonstration.
pub fn moving_arms(model: &BaxterModel, demos: &[Recorded]) -> Vec<Side> {
    Side::BOTH
        .into_iter()
        .filter(|&side| {
            demos.iter().any(|d| {
                let f0 = hand_features(model, &[side], Tool::Gripper, &d.joints[0], &d.gripper[0]);
                d.joints.iter().zip(&d.gripper).step_by(10).any(|(q, g)| {
                    let f = hand_features(model, &[side], Tool::Gripper, q, g);
                    let moved = (0..3).map(|k| (f[k] - f0[k]).powi(2)).sum::<f64>().sqrt();
                    moved > 0.02 || (f[7] - f0[7]).abs() > 0.25
                })
            })
        })
        .collect()
}

/// The simulated teacher's task when every demonstration came from it.
pub fn teacher_task(demos: &[Recorded]) -> Option<Task> {
    let tasks: Vec<Option<Task>> = demos
        .iter()
        .map(|d| {
            let s = d.source.as_deref()?.strip_prefix("simulated teacher, ")?;
            s.split(',').next()?.trim().parse().ok()
        })
        .collect();
    let first = tasks.first().copied().flatten()?;
    tasks.iter().all(|t| *t == Some(first)).then_some(first)
}

/// What a pipeline stage is called on a progress display.
pub fn stage_text(stage: Stage) -> String {
    match stage {
        Stage::Keypoints(d) => format!("key-points of demonstration {}", d + 1),
        Stage::Clustered(k) => format!("k-means: {k} clusters"),
        Stage::Hmm(i, ll) => format!("Baum–Welch {} (log L {ll:.1})", i + 1),
        Stage::Aligned(d) => format!("DTW: demonstration {}", d + 1),
        Stage::Fitted => "smoothing spline".into(),
    }
}

/// What learning from demonstrations produced.
pub struct Learned {
    /// `model.json`'s content.
    pub meta: ModelMeta,
    /// The pipeline's result.
    pub task: LearnedTask,
    /// The demonstrations as learned from (hand features).
    pub demos: Vec<Demo>,
    /// The learned arms.
    pub sides: Vec<Side>,
    /// Problems met and survived (damaged recordings), for the user.
    pub warnings: Vec<String>,
}

/// How the learned path compares with the simulated teacher's intended one, per arm: path
/// RMSE and largest distance \[m\], and each grasp/release point's distance \[m\].
pub fn teacher_quality(task_kind: Task, sides: &[Side], task: &LearnedTask) -> TeacherQuality {
    let path = TaskPath::of(task_kind);
    let changes = tactus_learners::lfd::gripper_changes(&task.layout, &task.trajectory);
    let arms = sides
        .iter()
        .enumerate()
        .map(|(a, side)| {
            let p = task.layout.position_range(a);
            let intended: Vec<Vec<f64>> = path.waypoints[side.index()]
                .iter()
                .map(|w| w.position.iter().copied().collect())
                .collect();
            if intended.is_empty() {
                return ArmQuality {
                    arm: side.name().to_string(),
                    used_by_task: false,
                    path_rmse_m: 0.0,
                    path_max_m: 0.0,
                    gripper_events: 0,
                    intended_gripper_events: 0,
                    events_in_order: false,
                    grasp_release: Vec::new(),
                };
            }
            let positions: Vec<Vec<f64>> = task
                .trajectory
                .iter()
                .map(|r| r[p.clone()].to_vec())
                .collect();
            let events: Vec<_> = path.waypoints[side.index()]
                .iter()
                .filter(|w| w.event != TeacherEvent::None)
                .collect();
            let mine: Vec<_> = changes.iter().filter(|c| c.arm == a).collect();
            let grasp_release = mine
                .iter()
                .zip(&events)
                .map(|(c, w)| {
                    let q = &positions[c.sample];
                    EventError {
                        event: if c.closes { "grasp" } else { "release" }.to_string(),
                        intended: Some(format!("{:?}", w.event).to_lowercase()),
                        time_s: Some(task.times[c.sample]),
                        error_m: (0..3)
                            .map(|k| (q[k] - w.position[k]).powi(2))
                            .sum::<f64>()
                            .sqrt(),
                    }
                })
                .collect();
            ArmQuality {
                arm: side.name().to_string(),
                used_by_task: true,
                path_rmse_m: path_rmse(&positions, &intended),
                path_max_m: positions
                    .iter()
                    .map(|q| distance_to_path(q, &intended))
                    .fold(0.0, f64::max),
                gripper_events: mine.len(),
                intended_gripper_events: events.len(),
                events_in_order: mine.len() == events.len()
                    && mine
                        .iter()
                        .zip(&events)
                        .all(|(c, w)| c.closes == (w.event == TeacherEvent::Grasp)),
                grasp_release,
            }
        })
        .collect();
    TeacherQuality {
        task: task_kind.name().to_string(),
        arms,
    }
}

fn model_meta(
    files: &[PathBuf],
    loaded: &[Recorded],
    sides: &[Side],
    task: &LearnedTask,
    cfg: &LfdConfig,
    teacher_quality: Option<TeacherQuality>,
    timing: Timing,
) -> ModelMeta {
    ModelMeta {
        schema: MODEL_SCHEMA.to_string(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        arms: sides.iter().map(|s| s.name().to_string()).collect(),
        tool: "gripper".into(),
        rate_hz: cfg.output_rate_hz,
        duration_s: task.duration(),
        samples: task.times.len(),
        demos: files
            .iter()
            .zip(loaded)
            .zip(&task.keypoints)
            .map(|((f, d), k)| DemoMeta {
                file: f.display().to_string(),
                source: d.source.clone(),
                samples: d.times.len(),
                duration_s: d.times.last().copied(),
                keypoints: k.len(),
            })
            .collect(),
        reference_demo: task.reference,
        clusters: task.centroids.len(),
        kept_states: task.kept_states.clone(),
        hmm_iterations: task.hmm_history.len(),
        hmm_log_likelihood: task.hmm_history.clone(),
        demo_log_likelihood: task.log_likelihood.clone(),
        anchors: task
            .anchors
            .iter()
            .map(|a| AnchorMeta {
                time_s: a.time,
                value: a.value.clone(),
                weight: a.weight,
                state: a.state,
            })
            .collect(),
        gripper_outliers: task
            .gripper_outliers
            .iter()
            .map(|&d| files[d].display().to_string())
            .collect(),
        gripper_events: task
            .gripper_events
            .iter()
            .map(|e| GripperEventMeta {
                time_s: e.time,
                arm: sides[e.arm].name().to_string(),
                event: if e.closes { "grasp" } else { "release" }.to_string(),
            })
            .collect(),
        settings: SettingsMeta {
            keypoint_distance_m: cfg.position.distance,
            orientation_weight: cfg.orientation_weight,
            gripper_weight: cfg.gripper_weight,
            alignment_gripper_weight: cfg.alignment_gripper_weight,
            timeline: format!("{:?}", cfg.timeline).to_lowercase(),
            smoothing: cfg.smoothing,
            alignment_samples: cfg.alignment_samples,
            seed: cfg.seed,
        },
        teacher_quality,
        timing,
    }
}

/// Learns a task from the demonstrations in `files` into the model folder `out`: `arms`
/// chooses the arms, `cfg` the pipeline's settings, `progress` hears each step, `extra` adds
/// files to the folder before it is swapped in (a figure).
pub fn learn_from_recordings(
    files: &[PathBuf],
    model: &BaxterModel,
    arms: ArmChoice,
    cfg: &LfdConfig,
    out: &Path,
    progress: &mut dyn FnMut(&str),
    extra: impl FnOnce(
        &Path,
        &[Demo],
        &[Side],
        &LearnedTask,
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>>,
) -> Result<Learned, TaskError> {
    let started = Instant::now();
    let mut loaded = Vec::with_capacity(files.len());
    let mut warnings = Vec::new();
    for f in files {
        progress(&format!(
            "reading {}",
            f.file_name().unwrap_or_default().to_string_lossy()
        ));
        let d = load(f)?;
        if let Some(damage) = &d.damage {
            warnings.push(format!(
                "{} is damaged ({damage}); learning from its {} complete samples",
                f.display(),
                d.times.len()
            ));
        }
        loaded.push(d);
    }
    let read_s = started.elapsed().as_secs_f64();
    let sides = match arms {
        ArmChoice::Auto => moving_arms(model, &loaded),
        ArmChoice::Only(sides) => sides.to_vec(),
    };
    if sides.is_empty() {
        return Err(TaskError::Demos(
            "neither arm moves more than 2 cm or uses its gripper in these demonstrations; \
             name the arm with --arm"
                .into(),
        ));
    }
    let layout = hand_layout(&sides);
    let mut demos = Vec::with_capacity(loaded.len());
    for (i, d) in loaded.iter().enumerate() {
        let features = d
            .joints
            .iter()
            .zip(&d.gripper)
            .map(|(q, g)| hand_features(model, &sides, Tool::Gripper, q, g))
            .collect();
        demos.push(
            Demo::new(&layout, i, d.times.clone(), features).map_err(|e| TaskError::Learn {
                what: format!("in {}", d.path.display()),
                reason: e.to_string(),
            })?,
        );
    }
    let learn_started = Instant::now();
    let task = learn(&layout, &demos, cfg, &mut |stage| {
        progress(&stage_text(stage))
    })
    .map_err(|e| TaskError::Learn {
        what: "learning from the demonstrations".into(),
        reason: e.to_string(),
    })?;
    let learn_s = learn_started.elapsed().as_secs_f64();
    progress("inverse kinematics");
    let ik_started = Instant::now();
    // The reference demonstration's posture at the same fraction of the way through.
    let reference = &loaded[task.reference];
    let span = task.duration().max(1e-9);
    let posture = |i: usize| {
        let f = (task.times[i] / span).clamp(0.0, 1.0);
        reference.joints[((reference.joints.len() - 1) as f64 * f).round() as usize]
    };
    let joints = joint_trajectory(
        model,
        &sides,
        Tool::Gripper,
        &task.times,
        &task.trajectory,
        &posture,
        IK_EVERY,
    )
    .map_err(|e| TaskError::Learn {
        what: "turning the learned hand path into joint angles".into(),
        reason: e.to_string(),
    })?;
    let ik_s = ik_started.elapsed().as_secs_f64();
    progress("writing the model");
    let quality = teacher_task(&loaded).map(|t| teacher_quality(t, &sides, &task));
    let timing = Timing {
        read_s,
        learn_s,
        ik_s,
        total_s: started.elapsed().as_secs_f64(),
    };
    let meta = model_meta(files, &loaded, &sides, &task, cfg, quality, timing);
    write_model_dir(out, &meta, &task, &sides, &joints, |dir| {
        extra(dir, &demos, &sides, &task)
    })?;
    Ok(Learned {
        meta,
        task,
        demos,
        sides,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_record::{HandPose, RecordedSample, Recorder};

    /// A recording of samples at `ticks`, in a fresh folder.
    fn recording(name: &str, ticks: &[u64]) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("tactus-load-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("demo.mcap");
        let mut rec = Recorder::create(&path, tactus_ipc::joint_names().to_vec(), &[], false)
            .unwrap()
            .with_samples(&Default::default())
            .unwrap();
        for &tick in ticks {
            let mut sample = tactus_ipc::JointSample::default();
            sample.robot.tick = tick;
            let r = RecordedSample {
                sample,
                hands: [HandPose::default(); 2],
            };
            rec.sample(&r, tick).unwrap();
        }
        rec.finish().unwrap()
    }

    #[test]
    fn ticks_that_go_back_jump_or_run_too_long_are_named() {
        let ok = recording("ok", &[10, 11, 12, 14]);
        assert_eq!(load(&ok).unwrap().times, [0.0, 0.001, 0.002, 0.004]);
        let cases = [
            ("back", vec![10, 11, 5, 6], "goes from 11 to 5"),
            ("same", vec![10, 11, 11, 12], "goes from 11 to 11"),
            (
                "gap",
                vec![10, 11, 1u64 << 50, (1 << 50) + 1],
                "ms pass between two samples",
            ),
        ];
        for (name, ticks, expected) in cases {
            let err = load(&recording(name, &ticks)).unwrap_err().to_string();
            assert!(
                err.contains(expected) && err.contains("sample 2"),
                "{name}: {err}"
            );
        }
        let long: Vec<u64> = (0..=MAX_DEMO_TICKS / 1000 + 1).map(|k| k * 1000).collect();
        let err = load(&recording("long", &long)).unwrap_err().to_string();
        assert!(err.contains("at most 1800 s"), "{err}");
        for name in ["ok", "back", "same", "gap", "long"] {
            let _ = std::fs::remove_dir_all(
                std::env::temp_dir().join(format!("tactus-load-{}-{name}", std::process::id())),
            );
        }
    }
}
