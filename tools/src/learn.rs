//! `tactus learn`: a task from recorded demonstrations (the MCAP files of `tactus capture`)
//! through the thesis's pipeline into a model folder the robot can replay (`tactus replay`);
//! or, with `--lasa`, a LASA handwriting shape in 2-D with its figures against the mean
//! demonstration. The computation is `tactus_learners::lfd`; this is the thin driver: reading,
//! progress, writing.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use tactus_ipc::{NUM_JOINTS, Side};
use tactus_learners::lasa;
use tactus_learners::lfd::kin::{hand_features, hand_layout, joint_trajectory};
use tactus_learners::lfd::{Demo, LearnedTask, LfdConfig, Stage, Timeline, learn};
use tactus_learners::metrics::{distance_to_path, path_rmse};
use tactus_sim::teacher::{GripperEvent as TeacherEvent, Task, TaskPath};
use tactus_sim::{BaxterModel, Tool};

use crate::args::ModelArgs;
use tactus_record::read_recording;

/// Which arms to learn.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmsArg {
    /// The arms that move or use their gripper in the demonstrations.
    Auto,
    /// The left arm.
    Left,
    /// The right arm.
    Right,
    /// Both arms.
    Both,
}

/// The time line of the learned trajectory.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimelineArg {
    /// The reference demonstration's (the one most likely under the HMM; the thesis).
    Reference,
    /// The mean timing of all demonstrations, aligned to the reference.
    Mean,
}

/// Learn a task from demonstrations (key-points → k-means → HMM → DTW → spline → IK).
#[derive(clap::Args, Debug)]
#[command(after_help = "Examples:\n  \
    tactus capture --teacher pick-and-place --demos 5 --out demos/\n  \
    tactus learn demos/ --out model/          # writes model/model.json, trajectory.csv, learned.png\n  \
    tactus replay model/\n  \
    tactus learn --lasa ../shared/learners/lasa/CShape.csv --report cshape.json --plot cshape.png\n\n\
The model folder holds model.json (what was learned: key-points, clusters, HMM, reference, \
ordered centroids, gripper events, figures) and trajectory.csv (the generalised trajectory \
at 1 kHz: time, each learned hand's position, quaternion w x y z and gripper 0/1, then the \
14 joint angles from inverse kinematics). A folder that holds something other than a model \
is never overwritten.")]
pub struct LearnCmd {
    /// Demonstrations: MCAP files, or folders whose *.mcap files are all used.
    #[arg(value_name = "DEMOS", required_unless_present_any = ["lasa", "print_settings"])]
    pub demos: Vec<PathBuf>,
    /// The model folder to write.
    #[arg(long, value_name = "MODEL_DIR", default_value = "model")]
    pub out: PathBuf,
    /// Which arms to learn.
    #[arg(long, value_enum, default_value_t = ArmsArg::Auto)]
    pub arm: ArmsArg,
    /// TOML with any of the learner's settings (key-point thresholds for position and
    /// orientation, distance weights, clusters, HMM iterations, DTW samples, time line,
    /// smoothing, output rate, seed); `--print-settings` shows them all with their defaults.
    /// The options below override it.
    #[arg(long, value_name = "TOML")]
    pub settings: Option<PathBuf>,
    /// Print the default settings (for hands, or with --lasa for LASA shapes) as TOML and exit.
    #[arg(long)]
    pub print_settings: bool,
    /// Clusters = HMM states; default: the mean number of key-points per demonstration.
    #[arg(long, value_name = "K")]
    pub clusters: Option<usize>,
    /// λ of the cubic smoothing spline through the ordered centroids (0 = interpolate).
    #[arg(long, value_name = "LAMBDA")]
    pub smoothing: Option<f64>,
    /// Time line of the result.
    #[arg(long, value_enum)]
    pub timeline: Option<TimelineArg>,
    /// Key-point every this far along the path (metres for hands, data units for --lasa).
    #[arg(long, value_name = "D")]
    pub keypoint_distance: Option<f64>,
    /// A LASA shape (CSV with demo,t,x,y columns): learn it in 2-D, print RMSE, DTW and
    /// swept area against the mean demonstration.
    #[arg(long, value_name = "FILE.csv", conflicts_with = "demos")]
    pub lasa: Option<PathBuf>,
    /// Write the figures as one JSON object (`rmse`, `dtw`, `swept_area`, … for --lasa).
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// The figure (PNG); default MODEL_DIR/learned.png (for --lasa only when given).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// One demonstration file as read.
struct Loaded {
    path: PathBuf,
    times: Vec<f64>,
    joints: Vec<[f64; NUM_JOINTS]>,
    gripper: Vec<[f64; 2]>,
    source: Option<String>,
}

fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut inside: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading folder {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|e| e == "mcap"))
                .collect();
            inside.sort();
            if inside.is_empty() {
                bail!("folder {} holds no .mcap demonstrations", p.display());
            }
            out.extend(inside);
        } else if p.exists() {
            out.push(p.clone());
        } else {
            bail!("demonstration {} does not exist", p.display());
        }
    }
    Ok(out)
}

fn load(path: &Path) -> Result<Loaded> {
    let rec = read_recording(path)
        .with_context(|| format!("reading demonstration {}", path.display()))?;
    if let Some(damage) = &rec.damage {
        eprintln!(
            "tactus: warning: {} is damaged ({damage}); learning from its {} complete samples",
            path.display(),
            rec.samples.len()
        );
    }
    if rec.samples.len() < 3 {
        bail!(
            "{} holds {} samples of /tactus/samples; a demonstration needs at least 3 \
             (was it recorded by `tactus capture`?)",
            path.display(),
            rec.samples.len()
        );
    }
    let first = rec.samples[0].sample.robot.tick;
    Ok(Loaded {
        path: path.to_path_buf(),
        times: rec
            .samples
            .iter()
            .map(|s| (s.sample.robot.tick - first) as f64 * tactus_ipc::TICK_S)
            .collect(),
        joints: rec.samples.iter().map(|s| s.sample.position).collect(),
        gripper: rec.samples.iter().map(|s| s.sample.gripper).collect(),
        source: rec.info.get("source").cloned(),
    })
}

/// The arms that move more than 2 cm or change their gripper in any demonstration.
fn moving_arms(model: &BaxterModel, demos: &[Loaded]) -> Vec<Side> {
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
fn teacher_task(demos: &[Loaded]) -> Option<Task> {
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

fn progress_bar(len: u64) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg:32} [{bar:30}] {pos}/{len} {elapsed}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar
}

/// Inverse kinematics every this many samples of the 1 kHz trajectory (see
/// [`joint_trajectory`]).
const IK_EVERY: usize = 5;

/// `base` with what the TOML file at `path` sets (tables merge field by field).
fn layered_settings(base: &LfdConfig, path: &Path) -> Result<LfdConfig> {
    fn merge(into: &mut toml::Table, from: toml::Table) {
        for (k, v) in from {
            match (into.get_mut(&k), v) {
                (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
                (_, v) => {
                    into.insert(k, v);
                }
            }
        }
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let file: toml::Table =
        toml::from_str(&text).with_context(|| format!("in {}", path.display()))?;
    let mut table: toml::Table = toml::Table::try_from(base).context("encoding the defaults")?;
    merge(&mut table, file);
    table.try_into().with_context(|| {
        format!(
            "in {} (see `tactus learn --print-settings`)",
            path.display()
        )
    })
}

/// What a pipeline stage is called on a progress display.
fn stage_text(stage: Stage) -> String {
    match stage {
        Stage::Keypoints(d) => format!("key-points of demonstration {}", d + 1),
        Stage::Clustered(k) => format!("k-means: {k} clusters"),
        Stage::Hmm(i, ll) => format!("Baum–Welch {} (log L {ll:.1})", i + 1),
        Stage::Aligned(d) => format!("DTW: demonstration {}", d + 1),
        Stage::Fitted => "smoothing spline".into(),
    }
}

/// Reports pipeline stages on a progress bar, one step each.
fn stage_reporter(bar: &ProgressBar) -> impl FnMut(Stage) + '_ {
    move |stage| {
        bar.set_message(stage_text(stage));
        bar.inc(1);
    }
}

/// What `tactus learn` produced from demonstrations, for callers that show it themselves.
pub struct Learned {
    /// model.json's content.
    pub summary: serde_json::Value,
    /// The pipeline's result.
    pub task: LearnedTask,
    /// The demonstrations as learned from (hand features).
    pub demos: Vec<Demo>,
    /// The learned arms.
    pub sides: Vec<Side>,
}

impl LearnCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        if self.print_settings {
            let base = if self.lasa.is_some() {
                lasa::config()
            } else {
                LfdConfig::default()
            };
            print!("{}", toml::to_string(&base)?);
            return Ok(());
        }
        match &self.lasa {
            Some(file) => self.run_lasa(file),
            None => self.run_demos(),
        }
    }

    fn config(&self, base: LfdConfig) -> Result<LfdConfig> {
        let mut cfg = match &self.settings {
            Some(path) => layered_settings(&base, path)?,
            None => base,
        };
        if let Some(k) = self.clusters {
            cfg.clusters = Some(k);
        }
        if let Some(l) = self.smoothing {
            cfg.smoothing = l;
        }
        if let Some(t) = self.timeline {
            cfg.timeline = match t {
                TimelineArg::Reference => Timeline::Reference,
                TimelineArg::Mean => Timeline::Mean,
            };
        }
        if let Some(d) = self.keypoint_distance {
            anyhow::ensure!(
                d.is_finite() && d > 0.0,
                "--keypoint-distance {d} must be > 0"
            );
            cfg.position.distance = d;
        }
        Ok(cfg)
    }

    fn run_lasa(&self, file: &Path) -> Result<()> {
        let text =
            std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let demos = lasa::parse_csv(&text).with_context(|| format!("in {}", file.display()))?;
        let cfg = self.config(lasa::config())?;
        let started = Instant::now();
        let bar = progress_bar((demos.len() * 2 + cfg.hmm_iterations + 2) as u64);
        let result = lasa::learn_shape(&demos, &cfg, &mut stage_reporter(&bar))
            .with_context(|| format!("learning {}", file.display()))?;
        bar.finish_and_clear();
        let seconds = started.elapsed().as_secs_f64();
        let shape = file
            .file_stem()
            .map_or("shape".into(), |s| s.to_string_lossy().into_owned());
        let n = result.mean_demo.len() as f64;
        let report = json!({
            "shape": shape,
            "file": file.display().to_string(),
            "demos": demos.len(),
            "samples_per_demo": result.mean_demo.len(),
            "rmse": result.rmse,
            "dtw": result.dtw,
            "dtw_per_sample": result.dtw / n,
            "swept_area": result.swept_area,
            "final_point_error": result.final_point_error,
            "demo_spread_rmse": result.demo_spread,
            "clusters": result.task.centroids.len(),
            "kept_states": result.task.kept_states.len(),
            "anchors": result.task.anchors.len(),
            "reference_demo": result.task.reference,
            "learn_s": seconds,
            "definitions": {
                "rmse": "sqrt(mean_i ||rep_i - mean_demo_i||^2), the reproduction resampled to the demos' sample count at equal time steps, mean_demo the pointwise mean at equal sample index",
                "dtw": "classic DTW: sum of Euclidean distances on the optimal path (steps (1,0),(0,1),(1,1))",
                "swept_area": "sum over t of the area of the quadrilateral (rep_t, rep_t+1, mean_t+1, mean_t), shoelace formula",
            },
        });
        if let Some(path) = &self.report {
            crate::dance::write_atomically(path, &serde_json::to_string_pretty(&report)?)?;
        }
        if let Some(path) = &self.plot {
            let demo_series: Vec<(Vec<f64>, Vec<Vec<f64>>)> =
                demos.iter().map(|d| (d.t.clone(), d.xy.clone())).collect();
            let centroids: Vec<(f64, Vec<f64>)> = result
                .task
                .anchors
                .iter()
                .map(|a| (a.time, a.value.clone()))
                .collect();
            crate::plot::lfd_figure(
                path,
                &crate::plot::LfdFigure {
                    title: &format!(
                        "tactus learn: LASA {shape} — RMSE {:.3} to the mean demonstration",
                        result.rmse
                    ),
                    names: &["x", "y"],
                    views: &[(0, 1)],
                    demos: &demo_series,
                    keypoints: &result.task.keypoints,
                    centroids: &centroids,
                    generalised: (&result.task.times, &result.task.trajectory),
                },
            )?;
        }
        if self.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            println!(
                "{shape}: {} demonstrations → k = {}, {} states kept, reference {}\n\
                 rmse {:.3}  dtw {:.1} ({:.3}/sample)  swept_area {:.2}  final point {:.3}  \
                 (demos' own spread {:.3})  in {:.2} s",
                demos.len(),
                result.task.centroids.len(),
                result.task.kept_states.len(),
                result.task.reference,
                result.rmse,
                result.dtw,
                result.dtw / n,
                result.swept_area,
                result.final_point_error,
                result.demo_spread,
                seconds
            );
        }
        Ok(())
    }

    fn run_demos(&self) -> Result<()> {
        let files = expand(&self.demos)?;
        let iterations = self.config(LfdConfig::default())?.hmm_iterations;
        let bar = progress_bar((files.len() * 4 + iterations + 3) as u64);
        let learned = self.learn_files(&files, &mut |step: &str| {
            bar.set_message(step.to_string());
            bar.inc(1);
        })?;
        bar.finish_and_clear();
        if let Some(path) = &self.report {
            crate::dance::write_atomically(path, &serde_json::to_string_pretty(&learned.summary)?)?;
        }
        if self.json {
            println!("{}", serde_json::to_string_pretty(&learned.summary)?);
        } else {
            print_summary(&self.out, &files, &learned);
        }
        Ok(())
    }

    /// Learns from `files` and writes the model folder, reporting each step to `progress`.
    pub fn learn_files(
        &self,
        files: &[PathBuf],
        progress: &mut dyn FnMut(&str),
    ) -> Result<Learned> {
        let started = Instant::now();
        let model = self.model.model()?;
        let cfg = self.config(LfdConfig::default())?;
        let mut loaded = Vec::with_capacity(files.len());
        for f in files {
            progress(&format!(
                "reading {}",
                f.file_name().unwrap_or_default().to_string_lossy()
            ));
            loaded.push(load(f)?);
        }
        let read_s = started.elapsed().as_secs_f64();
        let sides = match self.arm {
            ArmsArg::Auto => moving_arms(&model, &loaded),
            ArmsArg::Left => vec![Side::Left],
            ArmsArg::Right => vec![Side::Right],
            ArmsArg::Both => vec![Side::Left, Side::Right],
        };
        if sides.is_empty() {
            bail!(
                "neither arm moves more than 2 cm or uses its gripper in these demonstrations; \
                 name the arm with --arm"
            );
        }
        let layout = hand_layout(&sides);
        let mut demos = Vec::with_capacity(loaded.len());
        for (i, d) in loaded.iter().enumerate() {
            let features = d
                .joints
                .iter()
                .zip(&d.gripper)
                .map(|(q, g)| hand_features(&model, &sides, Tool::Gripper, q, g))
                .collect();
            demos.push(
                Demo::new(&layout, i, d.times.clone(), features)
                    .with_context(|| format!("in {}", d.path.display()))?,
            );
        }
        let learn_started = Instant::now();
        let task = learn(&layout, &demos, &cfg, &mut |stage| {
            progress(&stage_text(stage))
        })
        .context("learning from the demonstrations")?;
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
            &model,
            &sides,
            Tool::Gripper,
            &task.times,
            &task.trajectory,
            &posture,
            IK_EVERY,
        )
        .context("turning the learned hand path into joint angles")?;
        let ik_s = ik_started.elapsed().as_secs_f64();
        progress("writing the model");
        let quality = teacher_task(&loaded).map(|t| teacher_quality(t, &sides, &task));
        let timing = json!({
            "read_s": read_s,
            "learn_s": learn_s,
            "ik_s": ik_s,
            "total_s": started.elapsed().as_secs_f64(),
        });
        let summary = model_json(files, &loaded, &sides, &task, &cfg, &quality, &timing);
        let plot = self.plot.clone();
        write_model(&self.out, &summary, &task, &sides, &joints, |dir| {
            let png = plot.clone().unwrap_or_else(|| dir.join("learned.png"));
            figure(&png, &demos, &sides, &task)
        })?;
        Ok(Learned {
            summary,
            task,
            demos,
            sides,
        })
    }
}

/// How the learned path compares with the simulated teacher's intended one, per arm: path
/// RMSE and largest distance [m], and each grasp/release point's distance [m].
fn teacher_quality(task_kind: Task, sides: &[Side], task: &LearnedTask) -> serde_json::Value {
    let path = TaskPath::of(task_kind);
    let changes = tactus_learners::lfd::gripper_changes(&task.layout, &task.trajectory);
    let arms: Vec<serde_json::Value> = sides
        .iter()
        .enumerate()
        .map(|(a, side)| {
            let p = task.layout.position_range(a);
            let intended: Vec<Vec<f64>> = path.waypoints[side.index()]
                .iter()
                .map(|w| w.position.iter().copied().collect())
                .collect();
            if intended.is_empty() {
                return json!({"arm": side.name(), "used_by_task": false});
            }
            let positions: Vec<Vec<f64>> =
                task.trajectory.iter().map(|r| r[p.clone()].to_vec()).collect();
            let events: Vec<_> = path.waypoints[side.index()]
                .iter()
                .filter(|w| w.event != TeacherEvent::None)
                .collect();
            let mine: Vec<_> = changes.iter().filter(|c| c.arm == a).collect();
            let points: Vec<serde_json::Value> = mine
                .iter()
                .zip(&events)
                .map(|(c, w)| {
                    let q = &positions[c.sample];
                    let err = (0..3).map(|k| (q[k] - w.position[k]).powi(2)).sum::<f64>().sqrt();
                    json!({
                        "event": if c.closes { "grasp" } else { "release" },
                        "intended": format!("{:?}", w.event).to_lowercase(),
                        "time_s": task.times[c.sample],
                        "error_m": err,
                    })
                })
                .collect();
            json!({
                "arm": side.name(),
                "path_rmse_m": path_rmse(&positions, &intended),
                "path_max_m": positions.iter().map(|q| distance_to_path(q, &intended)).fold(0.0, f64::max),
                "gripper_events": mine.len(),
                "intended_gripper_events": events.len(),
                "events_in_order": mine.len() == events.len()
                    && mine.iter().zip(&events).all(|(c, w)| c.closes == (w.event == TeacherEvent::Grasp)),
                "grasp_release": points,
            })
        })
        .collect();
    json!({"task": task_kind.name(), "arms": arms})
}

fn model_json(
    files: &[PathBuf],
    loaded: &[Loaded],
    sides: &[Side],
    task: &LearnedTask,
    cfg: &LfdConfig,
    quality: &Option<serde_json::Value>,
    timing: &serde_json::Value,
) -> serde_json::Value {
    json!({
        "schema": "tactus-lfd-model-v1",
        "version": env!("CARGO_PKG_VERSION"),
        "arms": sides.iter().map(|s| s.name()).collect::<Vec<_>>(),
        "tool": "gripper",
        "rate_hz": cfg.output_rate_hz,
        "duration_s": task.duration(),
        "samples": task.times.len(),
        "demos": files.iter().zip(loaded).zip(&task.keypoints).map(|((f, d), k)| json!({
            "file": f.display().to_string(),
            "source": d.source,
            "samples": d.times.len(),
            "duration_s": d.times.last(),
            "keypoints": k.len(),
        })).collect::<Vec<_>>(),
        "reference_demo": task.reference,
        "clusters": task.centroids.len(),
        "kept_states": task.kept_states,
        "hmm_iterations": task.hmm_history.len(),
        "hmm_log_likelihood": task.hmm_history,
        "demo_log_likelihood": task.log_likelihood,
        "anchors": task.anchors.iter().map(|a| json!({
            "time_s": a.time, "value": a.value, "weight": a.weight, "state": a.state,
        })).collect::<Vec<_>>(),
        "gripper_outliers": task.gripper_outliers.iter().map(|&d| files[d].display().to_string()).collect::<Vec<_>>(),
        "gripper_events": task.gripper_events.iter().map(|e| json!({
            "time_s": e.time, "arm": sides[e.arm].name(), "event": if e.closes { "grasp" } else { "release" },
        })).collect::<Vec<_>>(),
        "settings": {
            "keypoint_distance_m": cfg.position.distance,
            "orientation_weight": cfg.orientation_weight,
            "gripper_weight": cfg.gripper_weight,
            "alignment_gripper_weight": cfg.alignment_gripper_weight,
            "timeline": format!("{:?}", cfg.timeline).to_lowercase(),
            "smoothing": cfg.smoothing,
            "alignment_samples": cfg.alignment_samples,
            "seed": cfg.seed,
        },
        "teacher_quality": quality,
        "timing": timing,
    })
}

/// The CSV header of `trajectory.csv`.
fn trajectory_header(sides: &[Side]) -> Vec<String> {
    let mut h = vec!["t".to_string()];
    for s in sides {
        for c in ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper"] {
            h.push(format!("{}_{c}", s.name()));
        }
    }
    h.extend(tactus_ipc::joint_names());
    h
}

/// Writes the model into a fresh folder beside `out`, then swaps it in, so a crash never
/// leaves half a model; refuses to replace a folder that is not a model.
fn write_model(
    out: &Path,
    summary: &serde_json::Value,
    task: &LearnedTask,
    sides: &[Side],
    joints: &[[f64; NUM_JOINTS]],
    extra: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    if out.exists() && !out.join("model.json").exists() {
        let empty = out
            .read_dir()
            .map(|mut d| d.next().is_none())
            .unwrap_or(false);
        if !empty {
            bail!(
                "{} exists and is not a tactus model folder (no model.json): choose another --out",
                out.display()
            );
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
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let result = (|| -> Result<()> {
        std::fs::write(
            tmp.join("model.json"),
            serde_json::to_string_pretty(summary)?,
        )
        .context("writing model.json")?;
        let mut w = csv::Writer::from_path(tmp.join("trajectory.csv"))
            .context("creating trajectory.csv")?;
        w.write_record(trajectory_header(sides))?;
        for ((t, row), q) in task.times.iter().zip(&task.trajectory).zip(joints) {
            let mut rec = Vec::with_capacity(1 + row.len() + NUM_JOINTS);
            rec.push(format!("{t:.3}"));
            rec.extend(row.iter().map(|v| format!("{v:.7}")));
            rec.extend(q.iter().map(|v| format!("{v:.7}")));
            w.write_record(&rec)?;
        }
        w.flush().context("writing trajectory.csv")?;
        extra(&tmp)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if out.exists() {
        std::fs::remove_dir_all(out).with_context(|| format!("replacing {}", out.display()))?;
    }
    std::fs::rename(&tmp, out).with_context(|| format!("moving the model to {}", out.display()))
}

fn figure(png: &Path, demos: &[Demo], sides: &[Side], task: &LearnedTask) -> Result<()> {
    let layout = task.layout;
    let mut names = Vec::new();
    let mut cols = Vec::new();
    for (a, s) in sides.iter().enumerate() {
        for (k, c) in ["x", "y", "z"].iter().enumerate() {
            names.push(format!("{} {c} [m]", s.name()));
            cols.push(layout.position_range(a).start + k);
        }
    }
    let pick = |row: &Vec<f64>| cols.iter().map(|&c| row[c]).collect::<Vec<f64>>();
    let series: Vec<(Vec<f64>, Vec<Vec<f64>>)> = demos
        .iter()
        .map(|d| (d.times.clone(), d.features.iter().map(pick).collect()))
        .collect();
    let centroids: Vec<(f64, Vec<f64>)> = task
        .anchors
        .iter()
        .map(|a| (a.time, pick(&a.value)))
        .collect();
    let generalised: Vec<Vec<f64>> = task.trajectory.iter().map(pick).collect();
    let views: Vec<(usize, usize)> = (0..sides.len())
        .flat_map(|a| [(3 * a, 3 * a + 1), (3 * a + 1, 3 * a + 2)])
        .collect();
    let name_refs: Vec<&str> = names.iter().map(String::as_str).collect();
    crate::plot::lfd_figure(
        png,
        &crate::plot::LfdFigure {
            title: &format!(
                "tactus learn: {} demonstrations, {} key-point clusters, {} ordered centroids",
                demos.len(),
                task.centroids.len(),
                task.anchors.len()
            ),
            names: &name_refs,
            views: &views,
            demos: &series,
            keypoints: &task.keypoints,
            centroids: &centroids,
            generalised: (&task.times, &generalised),
        },
    )
}

/// A JSON length in metres as millimetres (NaN when absent).
pub(crate) fn mm(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN) * 1e3
}

/// "grasp 1.6 mm, release 1.0 mm" from a report's `grasp_release` list.
pub(crate) fn grasp_release_text(points: &serde_json::Value) -> String {
    points
        .as_array()
        .into_iter()
        .flatten()
        .map(|p| {
            format!(
                "{} {:.1} mm",
                p["event"].as_str().unwrap_or("?"),
                mm(&p["error_m"])
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn print_summary(out: &Path, files: &[PathBuf], learned: &Learned) {
    let (task, sides, summary) = (&learned.task, &learned.sides, &learned.summary);
    let quality = &summary["teacher_quality"];
    let timing = &summary["timing"];
    let keys: Vec<String> = task.keypoints.iter().map(|k| k.len().to_string()).collect();
    println!(
        "learned {} arm(s) ({}) from {} demonstrations: key-points {} → k = {}, {} of {} HMM states \
         kept, reference demonstration {} ({}), {:.2} s, {} gripper events",
        sides.len(),
        sides
            .iter()
            .map(|s| s.name())
            .collect::<Vec<_>>()
            .join(", "),
        files.len(),
        keys.join("/"),
        task.centroids.len(),
        task.kept_states.len(),
        task.centroids.len(),
        task.reference + 1,
        files[task.reference].display(),
        task.duration(),
        task.gripper_events.len()
    );
    for &d in &task.gripper_outliers {
        println!(
            "  warning: {} opens and closes its gripper differently from most \
             demonstrations (another task?); its gripper events were left out",
            files[d].display()
        );
    }
    for arm in quality["arms"].as_array().into_iter().flatten() {
        if arm["used_by_task"] == json!(false) {
            continue;
        }
        println!(
            "  vs the teacher's intended {} path, {} arm: RMSE {:.1} mm (max {:.1}); {}{}",
            quality["task"].as_str().unwrap_or("?"),
            arm["arm"].as_str().unwrap_or("?"),
            mm(&arm["path_rmse_m"]),
            mm(&arm["path_max_m"]),
            grasp_release_text(&arm["grasp_release"]),
            if arm["events_in_order"] == json!(true) {
                ""
            } else {
                " — gripper events differ from the task's"
            }
        );
    }
    println!(
        "  read {:.3} s, learn {:.3} s, IK {:.3} s → {}",
        timing["read_s"].as_f64().unwrap_or(0.0),
        timing["learn_s"].as_f64().unwrap_or(0.0),
        timing["ik_s"].as_f64().unwrap_or(0.0),
        out.display()
    );
}
