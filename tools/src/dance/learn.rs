//! `tactus learn-dance`: Q-learning of dance moves for a tempo or a song (thesis ch. 3).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use tactus_learners::dance::{BeatSource, DancePolicy, QConfig, learn, policy_durations};

use super::{load_poses, move_table, write_atomically};
use crate::args::ModelArgs;
use crate::beats::{TrackerArgs, settings_or_default};
use tactus_beat::source::FileSource;
use tactus_beat::track::{Keep, track};

/// Learn which moves between the dance poses fit the music: Q-learning with the thesis's
/// rewards (+2 both arms reach the next pose within four beats, +1 one arm, −1 neither),
/// decided by each move's exact time-optimal duration at the interpolator's limits.
#[derive(Args, Debug)]
#[command(
    after_help = "Examples:\n  tactus learn-dance --bpm 80 --out slow.toml\n  \
    tactus learn-dance --audio song.wav --moves 3000 --out song.toml\n  \
    tactus learn-dance --print-config > q.toml   # every learner setting with its default\n\n\
    With --audio the beat tracker finds the song's beats; every move is given the four beats \
    the song has at that point, and the policy keeps one Q matrix per tempo class, so a song \
    whose tempo changes is learned (and danced) per tempo."
)]
pub struct LearnDanceCmd {
    /// Learn for a constant tempo [BPM].
    #[arg(long, conflicts_with = "audio", required_unless_present_any = ["audio", "print_config"])]
    pub bpm: Option<f64>,
    /// Learn for the beats of this song (WAV, FLAC, MP3, OGG).
    #[arg(long, value_name = "FILE")]
    pub audio: Option<PathBuf>,
    /// Moves to make while learning (the thesis stopped after about 1000).
    #[arg(long, default_value_t = 1000)]
    pub moves: u64,
    /// Where to write the learned policy (TOML).
    #[arg(long, value_name = "FILE", default_value = "policy.toml")]
    pub out: PathBuf,
    /// Pose library (TOML) instead of the built-in 21 poses.
    #[arg(long, value_name = "FILE")]
    pub poses: Option<PathBuf>,
    /// Learner settings (TOML; `--print-config` shows them all).
    #[arg(long, value_name = "FILE")]
    pub q_config: Option<PathBuf>,
    /// Seed of the exploration (overrides the settings file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Learning rate α (overrides the settings file) [default: 0.5].
    #[arg(long)]
    pub alpha: Option<f64>,
    /// Discount β of the next move's value (overrides the settings file) [default: 0.8].
    #[arg(long)]
    pub discount: Option<f64>,
    /// Print every learner setting with its default (TOML) and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub tracker: TrackerArgs,
}

impl LearnDanceCmd {
    /// Runs the command.
    pub fn run(&self) -> Result<()> {
        if self.print_config {
            print!("{}", toml::to_string(&QConfig::default())?);
            return Ok(());
        }
        let mut config: QConfig = settings_or_default(self.q_config.as_deref())?;
        if let Some(seed) = self.seed {
            config.seed = seed;
        }
        if let Some(alpha) = self.alpha {
            config.alpha = alpha;
        }
        if let Some(discount) = self.discount {
            config.discount = discount;
        }
        if self.moves == 0 {
            bail!("--moves must be at least 1");
        }
        let model = self.model.model()?;
        let robot = self.model.config()?;
        let library = load_poses(self.poses.as_deref(), &model)?;
        let table = move_table(&library, &model, &robot)?;
        let source = match (&self.bpm, &self.audio) {
            (Some(bpm), _) => BeatSource::Constant(*bpm),
            (None, Some(path)) => {
                let mut file = FileSource::open(path)?;
                let run = track::<anyhow::Error>(
                    &mut file,
                    self.tracker.config()?,
                    Keep::default(),
                    &mut |_, _| Ok(()),
                )
                .with_context(|| format!("tracking the beats of {}", path.display()))?;
                for w in &run.warnings {
                    eprintln!("tactus learn-dance: warning: {w}");
                }
                let times: Vec<f64> = run.beats.iter().map(|b| b.time_s).collect();
                eprintln!(
                    "tactus learn-dance: {} beats in {:.1} s of {}",
                    times.len(),
                    run.duration_s,
                    path.display()
                );
                BeatSource::Song(times)
            }
            (None, None) => bail!("give --bpm BPM or --audio FILE"),
        };
        let bar = ProgressBar::new(self.moves).with_style(
            ProgressStyle::with_template("learning {bar:40} {pos}/{len} moves  {elapsed}")
                .expect("valid template"),
        );
        let (policy, summary) = learn(&library, &table, &source, self.moves, &config, |done| {
            bar.set_position(done)
        })?;
        bar.finish_and_clear();
        write_atomically(&self.out, &policy.to_toml())?;
        let tempos: Vec<f64> = summary.classes.iter().map(|c| (c.0 * c.1).sqrt()).collect();
        let report = describe(&policy, &table, &summary, &tempos, self.bpm);
        if self.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print_report(&report);
        }
        eprintln!(
            "tactus learn-dance: policy written to {}",
            self.out.display()
        );
        Ok(())
    }
}

/// The summary as JSON: rewards, and per trained tempo the moves the policy chooses.
fn describe(
    policy: &DancePolicy,
    table: &tactus_learners::dance::MoveTable,
    summary: &tactus_learners::dance::LearnSummary,
    tempos: &[f64],
    bpm: Option<f64>,
) -> serde_json::Value {
    let classes: Vec<serde_json::Value> = summary
        .classes
        .iter()
        .zip(tempos)
        .map(|(c, centre)| {
            let tempo = bpm.filter(|b| *b >= c.0 && *b < c.1).unwrap_or(*centre);
            let d = policy_durations(policy, table, tempo);
            serde_json::json!({
                "min_bpm": c.0, "max_bpm": c.1, "moves": c.2, "bpm": tempo,
                "beats_s": f64::from(policy.beats_per_move) * 60.0 / tempo,
                "mean_optimal_s": d.mean_optimal_s, "max_optimal_s": d.max_optimal_s,
                "mean_executed_s": d.mean_executed_s, "in_time": d.in_time,
            })
        })
        .collect();
    serde_json::json!({
        "moves": summary.moves,
        "rewards": {"plus2": summary.rewards[0], "plus1": summary.rewards[1], "minus1": summary.rewards[2]},
        "recent_mean_reward": summary.recent_mean_reward,
        "poses": policy.poses.len(),
        "beats_per_move": policy.beats_per_move,
        "classes": classes,
    })
}

fn print_report(r: &serde_json::Value) {
    println!(
        "learned {} moves over {} poses: {} × +2, {} × +1, {} × −1 (mean reward of the last 100: {:.2})",
        r["moves"],
        r["poses"],
        r["rewards"]["plus2"],
        r["rewards"]["plus1"],
        r["rewards"]["minus1"],
        r["recent_mean_reward"].as_f64().unwrap_or(0.0)
    );
    println!(
        "{:>15}  {:>6}  {:>8}  {:>14}  {:>12}  {:>13}  {:>7}",
        "tempo class", "moves", "4 beats", "chosen: mean", "longest", "executed", "in time"
    );
    for c in r["classes"].as_array().into_iter().flatten() {
        let f = |k: &str| c[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{:>6.1}–{:<6.1}BPM {:>6}  {:>6.2} s  {:>12.2} s  {:>10.2} s  {:>11.2} s  {:>6.0} %",
            f("min_bpm"),
            f("max_bpm"),
            c["moves"],
            f("beats_s"),
            f("mean_optimal_s"),
            f("max_optimal_s"),
            f("mean_executed_s"),
            100.0 * f("in_time")
        );
    }
    println!(
        "(chosen: the time-optimal duration of the greedy move from each pose; executed: the move \
         timed to end on its last beat)"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactus_learners::dance::PoseLibrary;
    use tactus_sim::{BaxterModel, RobotConfig};

    /// The thesis's result: learned at 80 and at 113 BPM, the chosen moves fit four beats
    /// (3.0 s and 2.12 s), so the robot dances faster moves to faster music.
    #[test]
    fn policies_learned_at_80_and_113_bpm_choose_moves_that_fit_four_beats() {
        let library = PoseLibrary::builtin();
        let table = move_table(&library, &BaxterModel::builtin(), &RobotConfig::default()).unwrap();
        let config = QConfig::default();
        let mut executed = Vec::new();
        for (bpm, four_beats) in [(80.0, 3.0), (113.0, 60.0 * 4.0 / 113.0)] {
            let (policy, _) = learn(
                &library,
                &table,
                &BeatSource::Constant(bpm),
                1000,
                &config,
                |_| {},
            )
            .unwrap();
            let d = policy_durations(&policy, &table, bpm);
            eprintln!("{bpm} BPM: {d:?}");
            assert_eq!(
                d.in_time, 1.0,
                "{bpm} BPM: every chosen move fits four beats"
            );
            assert!(d.max_optimal_s <= four_beats + 1e-3);
            assert!((d.mean_executed_s - four_beats).abs() < 0.01, "{d:?}");
            executed.push(d.mean_executed_s);
        }
        // Moves for 113 BPM are faster, in the ratio of the tempos.
        assert!((executed[0] / executed[1] - 113.0 / 80.0).abs() < 0.02);
        // Some moves fit 80 BPM and not 113: the choice at 113 really is narrower.
        let only_slow = (0..21)
            .flat_map(|i| (0..21).map(move |j| (i, j)))
            .filter(|&(i, j)| i != j && table.duration(i, j) > 2.13 && table.duration(i, j) <= 3.0)
            .count();
        assert!(only_slow >= 40, "{only_slow}");
    }
}
