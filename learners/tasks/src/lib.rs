//! `tactus-tasks`: learned tasks as files and as motion. Demonstrations are read from
//! recordings and learned into a model folder ([`learn::learn_from_recordings`], the folder's
//! format in [`model`]); a model folder is replayed on the in-process lockstep stack or a
//! running one ([`replay::replay`]). The computation is `tactus_learners::lfd`; this crate
//! adds the files and the robot. `tactus learn`, `tactus replay` and `tactus teach` call it.

pub mod learn;
pub mod model;
pub mod replay;

use std::path::PathBuf;

use tactus_ipc::{JointSample, Side};
use tactus_record::{HandPose, RecordError};
use tactus_rt::stack::StackError;
use tactus_sim::frame::canonical;
use tactus_sim::{BaxterModel, Tool};

/// What can go wrong learning, writing, reading or replaying a task.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// A file or folder could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// A model folder's file is damaged or of another kind.
    #[error("{}: {reason} (is it a model folder written by `tactus learn`?)", path.display())]
    Model {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The output folder exists and holds something other than a model.
    #[error("{} exists and is not a tactus model folder (no model.json): choose another --out", .0.display())]
    NotAModel(PathBuf),
    /// The output folder is a model folder, but holds a file tactus did not write there (or
    /// its model.json is not tactus's): replacing the folder would destroy it.
    #[error("{} holds {what}, which tactus did not write: not replacing it (choose another --out, or move that away)", .dir.display())]
    ForeignFiles {
        /// The output folder.
        dir: PathBuf,
        /// What was found.
        what: String,
    },
    /// The demonstrations cannot be used.
    #[error("{0}")]
    Demos(String),
    /// A recording could not be read.
    #[error("reading a demonstration: {0}")]
    Record(#[from] RecordError),
    /// The pipeline failed.
    #[error("{what}: {reason}")]
    Learn {
        /// The step.
        what: String,
        /// Why.
        reason: String,
    },
    /// Adding a file to the model folder (a figure) failed.
    #[error("{0}")]
    Extra(Box<dyn std::error::Error + Send + Sync>),
    /// The replay could not go on.
    #[error("{0}")]
    Replay(String),
    /// The stack failed.
    #[error(transparent)]
    Stack(#[from] StackError),
    /// The bus failed.
    #[error(transparent)]
    Ipc(#[from] tactus_ipc::IpcError),
    /// SIGINT/SIGTERM arrived.
    #[error("interrupted")]
    Interrupted,
}

/// The FK pose of both hands of a sample, quaternions in one hemisphere (w ≥ 0), as the
/// recordings carry them.
pub fn hand_poses(model: &BaxterModel, sample: &JointSample) -> [HandPose; 2] {
    Side::BOTH.map(|side| {
        let frame = model.arm(side).fk(&sample.arm_position(side), Tool::Hand);
        let q = canonical(frame.quaternion());
        HandPose {
            position: [frame.pos.x, frame.pos.y, frame.pos.z],
            orientation: [q.i, q.j, q.k, q.w],
        }
    })
}
