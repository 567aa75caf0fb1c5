//! Dancing (thesis ch. 3): `tactus learn-dance` learns which moves fit the music's tempo,
//! `tactus dance` lands them on the beats of live or recorded music.

pub mod learn;
pub mod run;

use anyhow::{Context, Result};
use tactus_learners::dance::{MoveTable, PoseLibrary, planned_move_table};
use tactus_sim::{BaxterModel, RobotConfig};

/// Time-optimal durations of every move between the poses of `library`, per arm, within the
/// model's limits (what the interpolator keeps to).
pub fn move_table(
    library: &PoseLibrary,
    model: &BaxterModel,
    robot: &RobotConfig,
) -> Result<MoveTable> {
    Ok(planned_move_table(library, model.arm_limits(robot))?)
}

/// Reads a pose library from `path`, or the built-in one.
pub fn load_poses(path: Option<&std::path::Path>, model: &BaxterModel) -> Result<PoseLibrary> {
    match path {
        None => Ok(PoseLibrary::builtin()),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading poses {}", path.display()))?;
            PoseLibrary::from_toml(&text, model).with_context(|| format!("in {}", path.display()))
        }
    }
}

/// Writes `text` to `path` through a temporary file, so a crash never leaves half a file.
pub fn write_atomically(path: &std::path::Path, text: &str) -> Result<()> {
    tactus_rt::fsutil::write_atomically(path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}
