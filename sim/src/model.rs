//! Baxter's kinematic and inertial model, read from its URDF with `urdf-rs`.
//!
//! Every number here — joint origins, axes, limits, damping, masses, centres of mass, inertias,
//! mount and tool frames — comes from the URDF. What the URDF does not publish (acceleration and
//! jerk limits, controller gains) lives in [`crate::config`].

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use tactus_ipc::{ARM_JOINTS, Side};

use crate::frame::Frame;

/// The Baxter URDF shipped with tactus (BSD 3-Clause, Rethink Robotics; see `data/`).
pub const BUILTIN_URDF: &str = include_str!("../data/baxter.urdf");

/// The URDF text of the robot: the file `urdf` names, or the built-in Baxter's without one
/// (what recordings and the live view carry as the robot's description).
pub fn urdf_text(urdf: Option<&Path>) -> std::io::Result<String> {
    match urdf {
        Some(path) => std::fs::read_to_string(path),
        None => Ok(BUILTIN_URDF.to_string()),
    }
}

/// Why a URDF could not be turned into a Baxter model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The text is not a readable URDF.
    #[error("cannot parse URDF: {0}")]
    Parse(String),
    /// A frame the model needs is missing.
    #[error("URDF has no link named {0:?}")]
    MissingLink(String),
    /// The chain from `base` to a hand is not the 7 expected arm joints.
    #[error("URDF chain from base to {link:?}: {problem}")]
    BadChain {
        /// The tool link whose chain was walked.
        link: String,
        /// What was wrong with it.
        problem: String,
    },
    /// A joint's limits are missing or not usable.
    #[error("joint {joint:?}: {problem}")]
    BadJoint {
        /// The joint's name.
        joint: String,
        /// What was wrong with it.
        problem: String,
    },
}

/// Limits and physical constants of one revolute arm joint, as published in the URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    /// Joint name, e.g. `left_s1`.
    pub name: String,
    /// Lower position limit \[rad\].
    pub lower: f64,
    /// Upper position limit \[rad\].
    pub upper: f64,
    /// Velocity limit [rad/s].
    pub velocity: f64,
    /// Effort (torque) limit [N m].
    pub effort: f64,
    /// Viscous damping [N m s/rad].
    pub damping: f64,
    /// Coulomb friction [N m] (zero for Baxter's URDF; kept for other models).
    pub friction: f64,
    /// Transform from the previous moving body's frame (or `base` for the first joint) to
    /// this joint's frame at angle 0: all fixed joints in between folded in.
    pub origin: Frame,
}

impl JointSpec {
    /// Whether `q` lies inside the position limits.
    pub fn contains(&self, q: f64) -> bool {
        q >= self.lower && q <= self.upper
    }
}

/// Mass properties of one moving body: a joint's child link with every link rigidly attached to
/// it (for the wrist: hand, camera, gripper base and fingers) lumped in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyInertia {
    /// Mass \[kg\].
    pub mass: f64,
    /// Centre of mass in the body frame \[m\].
    pub com: Vector3<f64>,
    /// Inertia tensor about the centre of mass, in body-frame axes [kg m²].
    pub inertia: Matrix3<f64>,
}

impl BodyInertia {
    const ZERO: BodyInertia = BodyInertia {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// Adds a body given by its mass, COM and COM inertia expressed in this body's frame.
    fn add(&mut self, mass: f64, com: Vector3<f64>, inertia: Matrix3<f64>) {
        let total = self.mass + mass;
        if total <= 0.0 {
            return;
        }
        let new_com = (self.com * self.mass + com * mass) / total;
        let shift =
            |m: f64, d: Vector3<f64>| (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * m;
        self.inertia = self.inertia
            + shift(self.mass, self.com - new_com)
            + inertia
            + shift(mass, com - new_com);
        self.mass = total;
        self.com = new_com;
    }
}

/// The Baxter electric gripper's finger travel, from the URDF's prismatic finger joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperSpec {
    /// Finger travel from closed to open \[m\].
    pub stroke: f64,
    /// Finger effort limit \[N\].
    pub effort: f64,
}

/// One arm: its seven joints, their bodies and the tool frames.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    /// Which arm.
    pub side: Side,
    /// s0 … w2.
    pub joints: [JointSpec; ARM_JOINTS],
    /// Mass properties of the body each joint moves, in that joint's frame.
    pub bodies: [BodyInertia; ARM_JOINTS],
    /// `<side>_hand` (flange) in the last joint's frame.
    pub hand: Frame,
    /// `<side>_gripper` (electric gripper tip) in the last joint's frame.
    pub gripper: Frame,
    /// `<side>_arm_mount` in `base`.
    pub mount: Frame,
    /// Gripper finger travel.
    pub gripper_spec: GripperSpec,
}

impl ArmModel {
    /// Lower position limits of the seven joints.
    pub fn lower(&self) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|j| self.joints[j].lower)
    }

    /// Upper position limits of the seven joints.
    pub fn upper(&self) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|j| self.joints[j].upper)
    }

    /// Clamps each angle into its joint's limits.
    pub fn clamp(&self, q: &[f64; ARM_JOINTS]) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|j| q[j].clamp(self.joints[j].lower, self.joints[j].upper))
    }

    /// The first joint (if any) whose angle is outside its limits or not finite.
    pub fn first_violation(&self, q: &[f64; ARM_JOINTS]) -> Option<usize> {
        (0..ARM_JOINTS).find(|&j| !q[j].is_finite() || !self.joints[j].contains(q[j]))
    }

    /// Mass of everything the arm moves \[kg\].
    pub fn moving_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.mass).sum()
    }
}

/// Both arms of Baxter as read from a URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct BaxterModel {
    /// The `<robot name>` of the URDF.
    pub robot_name: String,
    /// Left arm, then right.
    pub arms: [ArmModel; 2],
}

impl BaxterModel {
    /// The model of the URDF shipped with tactus.
    pub fn builtin() -> BaxterModel {
        // The shipped file is tested to parse; failing here would be a build defect.
        BaxterModel::from_urdf_str(BUILTIN_URDF).expect("the shipped Baxter URDF is valid")
    }

    /// Reads a URDF file from disk.
    pub fn from_urdf_file(path: &Path) -> Result<BaxterModel, ModelError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ModelError::Parse(format!("{}: {e}", path.display())))?;
        BaxterModel::from_urdf_str(&text)
    }

    /// Builds the model from URDF text.
    pub fn from_urdf_str(text: &str) -> Result<BaxterModel, ModelError> {
        let robot =
            urdf_rs::read_from_string(text).map_err(|e| ModelError::Parse(e.to_string()))?;
        let tree = Tree::new(&robot);
        let left = tree.arm(Side::Left)?;
        let right = tree.arm(Side::Right)?;
        Ok(BaxterModel {
            robot_name: robot.name.clone(),
            arms: [left, right],
        })
    }

    /// The model of one arm.
    pub fn arm(&self, side: Side) -> &ArmModel {
        &self.arms[side.index()]
    }

    /// The motion limits of both arms (left, right): positions and velocities from the
    /// URDF, accelerations and jerks from `config` (the URDF has none). These are what the
    /// interpolator, the planner and the dance learner keep every motion within.
    pub fn arm_limits(&self, config: &crate::RobotConfig) -> [tactus_ipc::ArmLimits; 2] {
        Side::BOTH.map(|side| {
            let arm = self.arm(side);
            tactus_ipc::ArmLimits {
                lower: arm.lower(),
                upper: arm.upper(),
                velocity: std::array::from_fn(|j| arm.joints[j].velocity),
                acceleration: config.limits.acceleration,
                jerk: config.limits.jerk,
            }
        })
    }
}

/// The URDF as a tree indexed by link name.
struct Tree<'a> {
    links: HashMap<&'a str, &'a urdf_rs::Link>,
    /// child link → the joint that carries it.
    parent_joint: HashMap<&'a str, &'a urdf_rs::Joint>,
    /// parent link → joints hanging from it.
    children: HashMap<&'a str, Vec<&'a urdf_rs::Joint>>,
}

fn origin(pose: &urdf_rs::Pose) -> Frame {
    Frame::from_xyz_rpy(pose.xyz.0, pose.rpy.0)
}

impl<'a> Tree<'a> {
    fn new(robot: &'a urdf_rs::Robot) -> Self {
        let links = robot.links.iter().map(|l| (l.name.as_str(), l)).collect();
        let parent_joint = robot
            .joints
            .iter()
            .map(|j| (j.child.link.as_str(), j))
            .collect();
        let mut children: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
        for j in &robot.joints {
            children.entry(j.parent.link.as_str()).or_default().push(j);
        }
        Tree {
            links,
            parent_joint,
            children,
        }
    }

    /// Joints from `base` down to `link`, root first.
    fn chain_to(&self, link: &str) -> Result<Vec<&'a urdf_rs::Joint>, ModelError> {
        if !self.links.contains_key(link) {
            return Err(ModelError::MissingLink(link.to_string()));
        }
        let mut chain = Vec::new();
        let mut current = link;
        while current != "base" {
            let joint = self
                .parent_joint
                .get(current)
                .ok_or_else(|| ModelError::BadChain {
                    link: link.to_string(),
                    problem: format!("link {current:?} has no parent joint and is not `base`"),
                })?;
            chain.push(*joint);
            current = joint.parent.link.as_str();
            if chain.len() > self.parent_joint.len() {
                return Err(ModelError::BadChain {
                    link: link.to_string(),
                    problem: "the joint graph has a cycle".into(),
                });
            }
        }
        chain.reverse();
        Ok(chain)
    }

    /// Pose of `link` in the frame of the nearest arm joint above it, and that joint's index.
    fn tool_frame(&self, side: Side, link: &str) -> Result<Frame, ModelError> {
        let chain = self.chain_to(link)?;
        let last = side.joint_name(ARM_JOINTS - 1);
        let at = chain
            .iter()
            .position(|j| j.name == last)
            .ok_or_else(|| ModelError::BadChain {
                link: link.to_string(),
                problem: format!("does not pass through {last}"),
            })?;
        let mut frame = Frame::IDENTITY;
        for joint in &chain[at + 1..] {
            if joint.joint_type != urdf_rs::JointType::Fixed {
                return Err(ModelError::BadChain {
                    link: link.to_string(),
                    problem: format!("joint {:?} after {last} is not fixed", joint.name),
                });
            }
            frame = frame.compose(&origin(&joint.origin));
        }
        Ok(frame)
    }

    fn arm(&self, side: Side) -> Result<ArmModel, ModelError> {
        let hand_link = format!("{side}_hand");
        let chain = self.chain_to(&hand_link)?;
        let mut specs: Vec<JointSpec> = Vec::with_capacity(ARM_JOINTS);
        let mut child_links: Vec<&str> = Vec::with_capacity(ARM_JOINTS);
        let mut pending = Frame::IDENTITY;
        let mut mount = Frame::IDENTITY;
        for joint in &chain {
            match joint.joint_type {
                urdf_rs::JointType::Fixed => pending = pending.compose(&origin(&joint.origin)),
                urdf_rs::JointType::Revolute => {
                    let expected = side.joint_name(specs.len().min(ARM_JOINTS - 1));
                    if specs.len() >= ARM_JOINTS || joint.name != expected {
                        return Err(ModelError::BadChain {
                            link: hand_link.clone(),
                            problem: format!(
                                "found revolute joint {:?} where {expected:?} was expected",
                                joint.name
                            ),
                        });
                    }
                    let axis = joint.axis.xyz.0;
                    if (axis[0].abs() + axis[1].abs()) > 1e-12 || (axis[2] - 1.0).abs() > 1e-12 {
                        return Err(ModelError::BadJoint {
                            joint: joint.name.clone(),
                            problem: format!(
                                "axis {axis:?}: only joints turning about their local +z are supported"
                            ),
                        });
                    }
                    if specs.is_empty() {
                        mount = pending;
                    }
                    specs.push(joint_spec(joint, pending.compose(&origin(&joint.origin)))?);
                    child_links.push(joint.child.link.as_str());
                    pending = Frame::IDENTITY;
                }
                _ => {
                    return Err(ModelError::BadChain {
                        link: hand_link.clone(),
                        problem: format!(
                            "joint {:?} is {:?}; only fixed and revolute joints may lie on an arm",
                            joint.name, joint.joint_type
                        ),
                    });
                }
            }
        }
        if specs.len() != ARM_JOINTS {
            return Err(ModelError::BadChain {
                link: hand_link,
                problem: format!("has {} revolute joints, expected {ARM_JOINTS}", specs.len()),
            });
        }
        let arm_joint_names: Vec<String> = (0..ARM_JOINTS).map(|j| side.joint_name(j)).collect();
        let bodies: Vec<BodyInertia> = child_links
            .iter()
            .map(|link| self.lumped_body(link, &arm_joint_names))
            .collect();
        let gripper_spec = self.gripper_spec(side);
        let joints: [JointSpec; ARM_JOINTS] = specs.try_into().expect("length checked above");
        Ok(ArmModel {
            side,
            joints,
            bodies: bodies.try_into().expect("one body per joint"),
            hand: self.tool_frame(side, &hand_link)?,
            gripper: self.tool_frame(side, &format!("{side}_gripper"))?,
            mount,
            gripper_spec,
        })
    }

    /// Mass properties of `root` and every link hanging from it through joints other than the
    /// arm's own (fixed frames, and the gripper fingers taken at their zero position).
    fn lumped_body(&self, root: &str, arm_joints: &[String]) -> BodyInertia {
        let mut body = BodyInertia::ZERO;
        let mut stack: Vec<(&str, Frame)> = vec![(root, Frame::IDENTITY)];
        while let Some((name, frame)) = stack.pop() {
            if let Some(link) = self.links.get(name) {
                let inertial = &link.inertial;
                let com_frame = frame.compose(&origin(&inertial.origin));
                let i = &inertial.inertia;
                let local = Matrix3::new(
                    i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
                );
                let rotated = com_frame.rot * local * com_frame.rot.transpose();
                body.add(inertial.mass.value, com_frame.pos, rotated);
            }
            for joint in self.children.get(name).into_iter().flatten() {
                if arm_joints.contains(&joint.name) {
                    continue;
                }
                stack.push((
                    joint.child.link.as_str(),
                    frame.compose(&origin(&joint.origin)),
                ));
            }
        }
        body
    }

    fn gripper_spec(&self, side: Side) -> GripperSpec {
        let prefix = &side.name()[..1];
        let finger = format!("{prefix}_gripper_l_finger_joint");
        self.parent_joint
            .values()
            .find(|j| j.name == finger)
            .map(|j| GripperSpec {
                stroke: (j.limit.upper - j.limit.lower).abs(),
                effort: j.limit.effort,
            })
            // A model without electric-gripper fingers still gets a gripper signal.
            .unwrap_or(GripperSpec {
                stroke: 0.0,
                effort: 0.0,
            })
    }
}

fn joint_spec(joint: &urdf_rs::Joint, origin: Frame) -> Result<JointSpec, ModelError> {
    let l = &joint.limit;
    let bad = |problem: String| ModelError::BadJoint {
        joint: joint.name.clone(),
        problem,
    };
    if !(l.lower.is_finite() && l.upper.is_finite() && l.lower < l.upper) {
        return Err(bad(format!(
            "position limits [{}, {}] are not a finite range",
            l.lower, l.upper
        )));
    }
    if !(l.velocity.is_finite() && l.velocity > 0.0) {
        return Err(bad(format!(
            "velocity limit {} is not positive",
            l.velocity
        )));
    }
    if !(l.effort.is_finite() && l.effort > 0.0) {
        return Err(bad(format!("effort limit {} is not positive", l.effort)));
    }
    let (damping, friction) = joint
        .dynamics
        .as_ref()
        .map(|d| (d.damping, d.friction))
        .unwrap_or((0.0, 0.0));
    Ok(JointSpec {
        name: joint.name.clone(),
        lower: l.lower,
        upper: l.upper,
        velocity: l.velocity,
        effort: l.effort,
        damping,
        friction,
        origin,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_model_reads_baxter_limits() {
        let m = BaxterModel::builtin();
        for side in Side::BOTH {
            let arm = m.arm(side);
            assert_eq!(arm.joints[0].name, format!("{side}_s0"));
            assert_eq!(arm.joints[6].name, format!("{side}_w2"));
            // Spot checks against the published table (shared/baxter/README.md).
            assert_eq!(arm.joints[1].lower, -2.147);
            assert_eq!(arm.joints[1].upper, 1.047);
            assert_eq!(arm.joints[1].effort, 50.0);
            assert_eq!(arm.joints[4].velocity, 4.0);
            assert_eq!(arm.joints[6].effort, 15.0);
            assert_eq!(arm.joints[3].damping, 0.7);
            assert!((arm.bodies[0].mass - 5.70044).abs() < 1e-12);
            assert!((arm.gripper_spec.stroke - 0.020833).abs() < 1e-12);
            // Wrist body = wrist + hand + gripper base + fingers and frames.
            assert!(arm.bodies[6].mass > 0.35093 + 0.19125 + 0.3);
            assert!((arm.hand.pos.z - 0.11355).abs() < 1e-12);
            assert!((arm.gripper.pos.z - (0.11355 + 0.1577)).abs() < 1e-12);
        }
    }

    #[test]
    fn lumped_inertia_is_symmetric_positive() {
        let m = BaxterModel::builtin();
        for b in &m.arms[0].bodies {
            assert!((b.inertia - b.inertia.transpose()).norm() < 1e-15);
            let eig = b.inertia.symmetric_eigenvalues();
            assert!(eig.iter().all(|&e| e > 0.0), "{eig:?}");
        }
    }

    #[test]
    fn corrupt_urdf_is_a_clear_error() {
        let err = BaxterModel::from_urdf_str("<robot name='x'><link name='base'/>").unwrap_err();
        assert!(matches!(err, ModelError::Parse(_)), "{err}");
        let err =
            BaxterModel::from_urdf_str("<robot name='x'><link name='base'/></robot>").unwrap_err();
        assert!(err.to_string().contains("left_hand"), "{err}");
    }

    #[test]
    fn missing_limits_are_reported_by_joint() {
        let text = BUILTIN_URDF.replacen(
            r#"<limit effort="50.0" lower="-2.147" upper="1.047" velocity="1.5"/>"#,
            r#"<limit effort="50.0" lower="2.147" upper="1.047" velocity="1.5"/>"#,
            1,
        );
        assert_ne!(text, BUILTIN_URDF, "test must edit the s1 limit");
        let err = BaxterModel::from_urdf_str(&text).unwrap_err();
        assert!(err.to_string().contains("_s1"), "{err}");
    }
}
