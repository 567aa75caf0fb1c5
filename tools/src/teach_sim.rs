//! `tactus teach-sim`: demonstrations from the simulated kinesthetic teacher, written as CSV.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use tactus_ipc::{NUM_JOINTS, Side, joint_names};
use tactus_sim::teacher::{
    Demonstration, GripperEvent, Task, TaskPath, TeacherConfig, demonstrate,
};

use crate::args::ModelArgs;

/// Record demonstrations of a task by the simulated teacher.
///
/// Writes into DIR: `demo_NN.csv` (one row per 1 ms sample, as the sampler reads it: tick,
/// time, 14 joint positions, velocities and efforts, both grippers, gripper button presses),
/// `demo_NN_intended.csv` (the teacher's intended tip pose at each sample: ground truth) and
/// `intended_path.csv` (the task's waypoints, grasp and release points). Files are written
/// to a temporary name and renamed when complete, so a crash leaves no half-written demo.
#[derive(clap::Args, Debug)]
pub struct TeachSimCmd {
    /// The task: pick-and-place or stack-cups.
    #[arg(long)]
    task: Task,
    /// Number of demonstrations.
    #[arg(long, default_value_t = 5)]
    demos: u32,
    /// Seed of the first demonstration; demonstration k uses seed + k.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[command(flatten)]
    model: ModelArgs,
}

impl TeachSimCmd {
    pub fn run(&self) -> Result<()> {
        anyhow::ensure!(self.demos > 0, "--demos must be at least 1");
        let model = self.model.model()?;
        let robot = self.model.config()?;
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("creating {}", self.out.display()))?;
        let path = TaskPath::of(self.task);
        write_atomically(&self.out.join("intended_path.csv"), |w| {
            write_path(w, &path)
        })?;
        for k in 0..self.demos {
            let seed = self.seed + u64::from(k);
            let demo = demonstrate(&model, &robot, self.task, seed, &TeacherConfig::default())
                .with_context(|| format!("demonstration {} (seed {seed})", k + 1))?;
            let name = format!("demo_{:02}", k + 1);
            write_atomically(&self.out.join(format!("{name}.csv")), |w| {
                write_samples(w, &demo)
            })?;
            write_atomically(&self.out.join(format!("{name}_intended.csv")), |w| {
                write_intended(w, &demo)
            })?;
            let presses: Vec<String> = demo
                .presses
                .iter()
                .map(|p| {
                    format!(
                        "{} {:?} at {:.3} s",
                        p.side,
                        p.event,
                        (p.sample + 1) as f64 * 1e-3
                    )
                })
                .collect();
            eprintln!(
                "[{}/{}] {name}: {} task, seed {seed}, {:.3} s, {} samples; {}",
                k + 1,
                self.demos,
                self.task.name(),
                demo.samples.len() as f64 * 1e-3,
                demo.samples.len(),
                presses.join(", ")
            );
        }
        eprintln!(
            "wrote {} demonstrations to {}",
            self.demos,
            self.out.display()
        );
        Ok(())
    }
}

/// Writes through a temporary file renamed into place only when `body` succeeded.
fn write_atomically(
    path: &Path,
    body: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = path.with_extension("csv.partial");
    let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let mut w = BufWriter::new(file);
    body(&mut w)
        .and_then(|()| w.flush())
        .with_context(|| format!("writing {}", tmp.display()))?;
    w.into_inner()
        .map_err(|e| e.into_error())
        .and_then(|f| f.sync_all())
        .with_context(|| format!("syncing {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

fn event_name(e: GripperEvent) -> &'static str {
    match e {
        GripperEvent::None => "",
        GripperEvent::Grasp => "grasp",
        GripperEvent::Release => "release",
    }
}

fn write_samples(w: &mut dyn Write, demo: &Demonstration) -> std::io::Result<()> {
    let names = joint_names();
    let mut header = vec!["tick".to_string(), "time".to_string()];
    for kind in ["pos", "vel", "effort"] {
        header.extend(names.iter().map(|n| format!("{n}_{kind}")));
    }
    header.extend(
        [
            "left_gripper",
            "right_gripper",
            "left_button",
            "right_button",
        ]
        .map(String::from),
    );
    writeln!(w, "{}", header.join(","))?;
    let mut press = demo.presses.iter().peekable();
    for (i, s) in demo.samples.iter().enumerate() {
        let mut buttons = ["", ""];
        while let Some(p) = press.next_if(|p| p.sample == i) {
            buttons[p.side.index()] = event_name(p.event);
        }
        write!(w, "{},{:.3}", s.tick.0, s.tick.seconds())?;
        for v in s.position.iter().chain(&s.velocity).chain(&s.effort) {
            write!(w, ",{v:?}")?;
        }
        writeln!(
            w,
            ",{:?},{:?},{},{}",
            s.gripper[0], s.gripper[1], buttons[0], buttons[1]
        )?;
    }
    debug_assert_eq!(NUM_JOINTS, names.len());
    Ok(())
}

fn write_intended(w: &mut dyn Write, demo: &Demonstration) -> std::io::Result<()> {
    write!(w, "tick")?;
    for side in Side::BOTH {
        for c in ["x", "y", "z", "qw", "qx", "qy", "qz"] {
            write!(w, ",{side}_gripper_{c}")?;
        }
    }
    writeln!(w)?;
    for (s, poses) in demo.samples.iter().zip(&demo.intended) {
        write!(w, "{}", s.tick.0)?;
        for pose in poses {
            match pose {
                Some(f) => {
                    let q = f.quaternion();
                    for v in [f.pos.x, f.pos.y, f.pos.z, q.w, q.i, q.j, q.k] {
                        write!(w, ",{v:?}")?;
                    }
                }
                None => write!(w, ",,,,,,,")?,
            }
        }
        writeln!(w)?;
    }
    Ok(())
}

fn write_path(w: &mut dyn Write, path: &TaskPath) -> std::io::Result<()> {
    writeln!(w, "arm,index,x,y,z,qw,qx,qy,qz,event")?;
    for side in Side::BOTH {
        for (i, p) in path.waypoints[side.index()].iter().enumerate() {
            let q = p.orientation;
            writeln!(
                w,
                "{side},{i},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{}",
                p.position.x,
                p.position.y,
                p.position.z,
                q.w,
                q.i,
                q.j,
                q.k,
                event_name(p.event)
            )?;
        }
    }
    Ok(())
}
