//! `tactus learn`: a task from recorded demonstrations (the MCAP files of `tactus capture`)
//! through the thesis's pipeline into a model folder the robot can replay (`tactus replay`);
//! or, with `--lasa`, a LASA handwriting shape in 2-D with its figures against the mean
//! demonstration. The computation is `tactus_learners::lfd`; this is the thin driver: reading,
//! progress, writing.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use tactus_ipc::Side;
use tactus_learners::lasa;
use tactus_learners::lfd::{Demo, LearnedTask, LfdConfig, Stage, Timeline};
use tactus_tasks::learn::{ArmChoice, Learned, expand, learn_from_recordings};
use tactus_tasks::model::EventError;

use crate::args::ModelArgs;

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

fn progress_bar(len: u64) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg:32} [{bar:30}] {pos}/{len} {elapsed}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar
}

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

/// Reports pipeline stages on a progress bar, one step each.
fn stage_reporter(bar: &ProgressBar) -> impl FnMut(Stage) + '_ {
    move |stage| {
        bar.set_message(tactus_tasks::learn::stage_text(stage));
        bar.inc(1);
    }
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
            crate::dance::write_atomically(path, &serde_json::to_string_pretty(&learned.meta)?)?;
        }
        if self.json {
            println!("{}", serde_json::to_string_pretty(&learned.meta)?);
        } else {
            print_summary(&self.out, &files, &learned);
        }
        Ok(())
    }

    /// Which arms the options name.
    fn arm_choice(&self) -> ArmChoice {
        match self.arm {
            ArmsArg::Auto => ArmChoice::Auto,
            ArmsArg::Left => ArmChoice::Only(&[Side::Left]),
            ArmsArg::Right => ArmChoice::Only(&[Side::Right]),
            ArmsArg::Both => ArmChoice::Only(&Side::BOTH),
        }
    }

    /// Learns from `files` and writes the model folder (with its figure), reporting each
    /// step to `progress`.
    pub fn learn_files(
        &self,
        files: &[PathBuf],
        progress: &mut dyn FnMut(&str),
    ) -> Result<Learned> {
        let model = self.model.model()?;
        let cfg = self.config(LfdConfig::default())?;
        let plot = self.plot.clone();
        let learned = learn_from_recordings(
            files,
            &model,
            self.arm_choice(),
            &cfg,
            &self.out,
            progress,
            |dir, demos, sides, task| {
                let png = plot.clone().unwrap_or_else(|| dir.join("learned.png"));
                figure(&png, demos, sides, task).map_err(Into::into)
            },
        )?;
        for w in &learned.warnings {
            eprintln!("tactus: warning: {w}");
        }
        Ok(learned)
    }
}

/// The figure of a learned task: demonstrations, key-points, ordered centroids and the
/// generalised path, per coordinate.
pub(crate) fn figure(png: &Path, demos: &[Demo], sides: &[Side], task: &LearnedTask) -> Result<()> {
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
/// "grasp 1.6 mm, release 1.0 mm".
pub(crate) fn grasp_release_text(points: &[EventError]) -> String {
    points
        .iter()
        .map(|p| format!("{} {:.1} mm", p.event, p.error_m * 1e3))
        .collect::<Vec<_>>()
        .join(", ")
}

fn print_summary(out: &Path, files: &[PathBuf], learned: &Learned) {
    let (task, sides, meta) = (&learned.task, &learned.sides, &learned.meta);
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
    if let Some(quality) = &meta.teacher_quality {
        for arm in quality.arms.iter().filter(|a| a.used_by_task) {
            println!(
                "  vs the teacher's intended {} path, {} arm: RMSE {:.1} mm (max {:.1}); {}{}",
                quality.task,
                arm.arm,
                arm.path_rmse_m * 1e3,
                arm.path_max_m * 1e3,
                grasp_release_text(&arm.grasp_release),
                if arm.events_in_order {
                    ""
                } else {
                    " — gripper events differ from the task's"
                }
            );
        }
    }
    println!(
        "  read {:.3} s, learn {:.3} s, IK {:.3} s → {}",
        meta.timing.read_s,
        meta.timing.learn_s,
        meta.timing.ik_s,
        out.display()
    );
}
