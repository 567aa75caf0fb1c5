//! A lockstep dance and its landing report: the policy learned for every tempo class, the
//! conductor, the bundled 20 s clip through the beat tracker, a stack of three processes in
//! lockstep (deterministic: the same report on any machine), and each move's arrival measured
//! against the clip's true beats.
//!
//! `cargo build -p tactus && cargo run --example lockstep_dance`

use tactus_beat::source::FileSource;
use tactus_dance::{DanceEvent, DanceSetup, Music, dance};
use tactus_learners::conductor::{Conductor, ConductorConfig};
use tactus_learners::dance::{PoseLibrary, planned_move_table, policy_for_every_tempo};
use tactus_learners::landing::{landing_report, parse_beat_times};
use tactus_rt::stack::Supervisor;
use tactus_sim::{BaxterModel, RobotConfig};

const CLIP: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/music/funk_100-108.wav");
const BEATS: &str = include_str!("../tools/assets/music/funk_100-108.beats");

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let limits = BaxterModel::builtin().arm_limits(&RobotConfig::default());
    let library = PoseLibrary::builtin();
    let table = planned_move_table(&library, limits)?;
    let policy = policy_for_every_tempo(&library, &table)?;
    let conductor = Conductor::new(policy, limits, ConductorConfig::default())?;
    let setup = DanceSetup {
        exe: Supervisor::locate_tactus()?,
        prefix: format!("example-dance-{}", std::process::id()),
        model: Default::default(),
        robot: Default::default(),
        tracker: Default::default(),
        duration_s: None,
        recording: None,
        replace_recording: false,
    };
    let music = Music::Lockstep(Box::new(FileSource::open(std::path::Path::new(CLIP))?));
    let outcome = dance(&setup, conductor, music, &mut |event| {
        if let DanceEvent::Move(m) = event {
            println!(
                "move {}: {} → {} on the beat at {:.3} s",
                m.number, m.from, m.to, m.beat_s
            );
        }
    })?;
    let truth = parse_beat_times(BEATS, "funk_100-108.beats")?;
    let report = landing_report(&outcome.run, Some(&truth), "funk_100-108.wav");
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
