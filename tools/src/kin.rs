//! `tactus fk` and `tactus ik`.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use tactus_ipc::{ARM_JOINTS, Side, joint_names};
use tactus_sim::frame::quaternion_wxyz;
use tactus_sim::ik::{IkOptions, IkTarget, solve};
use tactus_sim::{NEUTRAL, Tool};

use crate::args::ModelArgs;

/// Forward kinematics of every row of a CSV.
///
/// The input needs a header naming the 14 joint columns `left_s0` … `right_w2` (any order;
/// other columns are ignored, an `id` column is carried over). The output, on stdout, has per
/// row its id and the poses of `left_hand`, `left_gripper`, `right_hand`, `right_gripper` in
/// `base`: `F_x F_y F_z` [m] and the quaternion `F_qw F_qx F_qy F_qz` (w ≥ 0), at full
/// precision. `shared/baxter/fk_reference.csv` is a valid input.
#[derive(clap::Args, Debug)]
pub struct FkCmd {
    /// CSV file of joint configurations (`-` for stdin).
    #[arg(long, value_name = "IN")]
    csv: PathBuf,
    #[command(flatten)]
    model: ModelArgs,
}

const FRAMES: [(Side, &str); 4] = [
    (Side::Left, "hand"),
    (Side::Left, "gripper"),
    (Side::Right, "hand"),
    (Side::Right, "gripper"),
];

impl FkCmd {
    pub fn run(&self) -> Result<()> {
        let model = self.model.model()?;
        let input: Box<dyn std::io::Read> = if self.csv.as_os_str() == "-" {
            Box::new(std::io::stdin())
        } else {
            Box::new(
                std::fs::File::open(&self.csv)
                    .with_context(|| format!("opening {}", self.csv.display()))?,
            )
        };
        let stdout = std::io::stdout();
        fk_table(
            input,
            stdout.lock(),
            &model,
            &self.csv.display().to_string(),
        )
    }
}

/// Forward kinematics of every row of the CSV `input` (called `name` in messages), written
/// as CSV to `output`: see [`FkCmd`]. A row with a missing or non-finite joint is an error
/// naming its line and column.
pub fn fk_table(
    input: impl std::io::Read,
    output: impl Write,
    model: &tactus_sim::BaxterModel,
    name: &str,
) -> Result<()> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(input);
    let headers = reader
        .headers()
        .with_context(|| format!("reading the header of {name}"))?
        .clone();
    let names = joint_names();
    let mut columns = [0usize; 14];
    let missing: Vec<&str> = names
        .iter()
        .enumerate()
        .filter_map(|(i, joint)| match headers.iter().position(|h| h == joint) {
            Some(c) => {
                columns[i] = c;
                None
            }
            None => Some(joint.as_str()),
        })
        .collect();
    if !missing.is_empty() {
        bail!("{name}: header lacks joint columns {}", missing.join(", "));
    }
    let id_column = headers.iter().position(|h| h == "id");
    let mut out = csv::Writer::from_writer(output);
    let mut header: Vec<String> = Vec::new();
    if id_column.is_some() {
        header.push("id".into());
    }
    for (side, frame) in FRAMES {
        for c in ["x", "y", "z", "qw", "qx", "qy", "qz"] {
            header.push(format!("{side}_{frame}_{c}"));
        }
    }
    out.write_record(&header)?;
    for (row, record) in reader.records().enumerate() {
        let line = row + 2;
        let record = record.with_context(|| format!("{name} line {line}"))?;
        let mut q = [0.0; 14];
        for (i, &c) in columns.iter().enumerate() {
            let text = record.get(c).unwrap_or("");
            q[i] = text
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| {
                    format!(
                        "{name} line {line}: {} = {text:?} is not a finite number",
                        names[i]
                    )
                })?;
        }
        let mut fields: Vec<String> = Vec::with_capacity(29);
        if let Some(c) = id_column {
            fields.push(record.get(c).unwrap_or("").to_string());
        }
        for (side, frame) in FRAMES {
            let arm = model.arm(side);
            let qa: [f64; ARM_JOINTS] = std::array::from_fn(|j| q[side.joint_offset() + j]);
            let tool = if frame == "hand" {
                Tool::Hand
            } else {
                Tool::Gripper
            };
            let pose = arm.fk(&qa, tool);
            let quat = pose.quaternion();
            for v in [
                pose.pos.x, pose.pos.y, pose.pos.z, quat.w, quat.i, quat.j, quat.k,
            ] {
                fields.push(format!("{v:?}"));
            }
        }
        out.write_record(&fields)?;
    }
    out.flush()?;
    Ok(())
}

/// Inverse kinematics for one arm: joint angles, inside the limits, that place the hand (or
/// gripper tip) at a pose in `base`. Prints the joint angles and the remaining error; fails
/// with a clear message when the pose is out of reach.
#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct IkCmd {
    /// Which arm.
    #[arg(long, value_parser = parse_side)]
    arm: Side,
    /// Target position x [m].
    x: f64,
    /// Target position y [m].
    y: f64,
    /// Target position z [m].
    z: f64,
    /// Target orientation quaternion w.
    qw: f64,
    /// Target orientation quaternion x.
    qx: f64,
    /// Target orientation quaternion y.
    qy: f64,
    /// Target orientation quaternion z.
    qz: f64,
    /// Tool frame to place: `hand` (flange) or `gripper` (tip).
    #[arg(long, default_value = "hand", value_parser = parse_tool)]
    tool: Tool,
    /// Seven seed angles s0..w2 [rad], comma separated (default: the neutral pose).
    #[arg(long, value_delimiter = ',', num_args = 7)]
    seed: Option<Vec<f64>>,
    /// Prefer solutions near the neutral pose (null-space pull; slower).
    #[arg(long)]
    prefer_neutral: bool,
    /// Print the joints as one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    model: ModelArgs,
}

pub fn parse_side(s: &str) -> Result<Side, String> {
    s.parse::<Side>().map_err(|e| e.to_string())
}

fn parse_tool(s: &str) -> Result<Tool, String> {
    match s {
        "hand" => Ok(Tool::Hand),
        "gripper" => Ok(Tool::Gripper),
        _ => Err(format!("unknown tool {s:?}: expected hand or gripper")),
    }
}

impl IkCmd {
    pub fn run(&self) -> Result<()> {
        let model = self.model.model()?;
        let arm = model.arm(self.arm);
        let orientation = quaternion_wxyz(self.qw, self.qx, self.qy, self.qz)
            .context("the quaternion (qw qx qy qz) must be finite and not all zero")?;
        let seed: [f64; ARM_JOINTS] = match &self.seed {
            Some(v) => std::array::from_fn(|j| v[j]),
            None => NEUTRAL,
        };
        let target = IkTarget {
            position: nalgebra::Vector3::new(self.x, self.y, self.z),
            orientation,
        };
        let opts = IkOptions {
            tool: self.tool,
            rest: self.prefer_neutral.then_some(NEUTRAL),
            max_iterations: if self.prefer_neutral { 300 } else { 60 },
            ..IkOptions::default()
        };
        let sol = solve(arm, &target, &seed, &opts).with_context(|| {
            format!(
                "{} arm, target ({}, {}, {}) m, quaternion ({}, {}, {}, {})",
                self.arm, self.x, self.y, self.z, self.qw, self.qx, self.qy, self.qz
            )
        })?;
        let mut out = std::io::stdout().lock();
        if self.json {
            let joints: Vec<String> = (0..ARM_JOINTS)
                .map(|j| format!("\"{}\": {:?}", arm.joints[j].name, sol.q[j]))
                .collect();
            writeln!(
                out,
                "{{{}, \"position_error_m\": {:e}, \"orientation_error_rad\": {:e}}}",
                joints.join(", "),
                sol.position_error,
                sol.orientation_error
            )?;
        } else {
            for j in 0..ARM_JOINTS {
                writeln!(out, "{:<9} {:>12.9}", arm.joints[j].name, sol.q[j])?;
            }
            writeln!(
                out,
                "# error {:.3e} m, {:.3e} rad; {} iterations, {} restarts",
                sol.position_error, sol.orientation_error, sol.iterations, sol.restarts
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use tactus_sim::BaxterModel;

    /// A valid input: an id and the 14 joints, three rows.
    fn table() -> String {
        let names = joint_names();
        let mut text = format!("id,{}\n", names.join(","));
        for row in 0..3 {
            let q: Vec<String> = (0..14)
                .map(|i| format!("{}", NEUTRAL[i % 7] + 0.1 * row as f64))
                .collect();
            text += &format!("r{row},{}\n", q.join(","));
        }
        text
    }

    fn run(text: &str) -> Result<String> {
        let mut out = Vec::new();
        fk_table(
            text.as_bytes(),
            &mut out,
            &BaxterModel::builtin(),
            "test.csv",
        )?;
        Ok(String::from_utf8(out).unwrap())
    }

    #[test]
    fn every_row_gives_four_poses_and_a_bad_cell_names_its_line_and_joint() {
        let out = run(&table()).unwrap();
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(lines[1].starts_with("r0,"));
        assert_eq!(lines[1].split(',').count(), 29);
        let bad = table().replacen("r1,", "r1,nan", 1);
        let err = format!("{:#}", run(&bad).unwrap_err());
        assert!(err.contains("line 3") && err.contains("left_s0"), "{err}");
        let err = format!("{:#}", run("id,left_s0\n1,0\n").unwrap_err());
        assert!(err.contains("header lacks joint columns"), "{err}");
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

        /// Bytes overwritten anywhere and the table cut anywhere: poses of finite numbers
        /// for what it reads, or an error, never a panic.
        #[test]
        fn a_mutated_table_is_finite_poses_or_an_error(
            edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..8),
            cut in any::<prop::sample::Index>(),
        ) {
            let mut bytes = table().into_bytes();
            for (at, b) in &edits {
                let i = at.index(bytes.len());
                bytes[i] = *b;
            }
            bytes.truncate(cut.index(bytes.len()) + 1);
            let mut out = Vec::new();
            if fk_table(bytes.as_slice(), &mut out, &BaxterModel::builtin(), "m.csv").is_ok() {
                let text = String::from_utf8(out).unwrap();
                for line in text.lines().skip(1) {
                    let fields: Vec<&str> = line.split(',').collect();
                    let numbers = &fields[fields.len() - 28..];
                    for v in numbers {
                        let v: f64 = v.parse().unwrap();
                        prop_assert!(v.is_finite(), "{line}");
                    }
                }
            }
        }
    }
}
