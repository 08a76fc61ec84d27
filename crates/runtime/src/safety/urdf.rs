//! The robot's URDF as the gates need it: per joint its type, origin, axis and limits
//! (`urdf-rs`), and the chain of joints from the root link to a named link.

use crate::error::{Result, RuntimeError};
use std::collections::BTreeMap;
use std::path::Path;

/// What a gate needs of one joint.
#[derive(Clone, Debug)]
pub struct JointInfo {
    /// The URDF joint name.
    pub name: String,
    /// revolute, continuous, prismatic, fixed, ...
    pub kind: urdf_rs::JointType,
    /// Parent and child link names.
    pub parent: String,
    /// The child link.
    pub child: String,
    /// `<origin xyz>` of the joint in its parent link.
    pub xyz: [f64; 3],
    /// `<origin rpy>` (fixed-axis roll, pitch, yaw).
    pub rpy: [f64; 3],
    /// `<axis xyz>` (default x).
    pub axis: [f64; 3],
    /// Position limits [lower, upper], for revolute and prismatic joints only (continuous and
    /// fixed joints have none).
    pub position: Option<(f64, f64)>,
    /// Velocity limit (rad/s or m/s), when the URDF gives a positive one.
    pub velocity: Option<f64>,
}

/// A parsed URDF: its joints by name and which joint leads to each link.
#[derive(Clone, Debug)]
pub struct RobotDescription {
    /// `<robot name>`.
    pub name: String,
    /// Where it was read from, for errors.
    pub origin: String,
    joints: BTreeMap<String, JointInfo>,
    joint_into_link: BTreeMap<String, String>,
}

impl RobotDescription {
    /// Reads and parses a URDF file (xacro must be expanded first).
    pub fn from_path(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| RuntimeError::io(path, e))?;
        Self::from_str(&text, &path.display().to_string())
    }

    /// Parses URDF text; `origin` names it in errors.
    pub fn from_str(text: &str, origin: &str) -> Result<Self> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| RuntimeError::Safety {
            origin: origin.into(),
            msg: format!("URDF does not parse: {e}"),
        })?;
        let mut joints = BTreeMap::new();
        let mut joint_into_link = BTreeMap::new();
        for j in robot.joints {
            let limited = matches!(
                j.joint_type,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Prismatic
            );
            let position = (limited && j.limit.upper > j.limit.lower)
                .then_some((j.limit.lower, j.limit.upper));
            let velocity = (j.limit.velocity > 0.0).then_some(j.limit.velocity);
            joint_into_link.insert(j.child.link.clone(), j.name.clone());
            joints.insert(
                j.name.clone(),
                JointInfo {
                    name: j.name,
                    kind: j.joint_type,
                    parent: j.parent.link,
                    child: j.child.link,
                    xyz: *j.origin.xyz,
                    rpy: *j.origin.rpy,
                    axis: *j.axis.xyz,
                    position,
                    velocity,
                },
            );
        }
        Ok(RobotDescription {
            name: robot.name,
            origin: origin.into(),
            joints,
            joint_into_link,
        })
    }

    /// A joint by name, or an error listing the movable joints the URDF has.
    pub fn joint(&self, name: &str) -> Result<&JointInfo> {
        self.joints.get(name).ok_or_else(|| {
            let movable: Vec<&str> = self
                .joints
                .values()
                .filter(|j| !matches!(j.kind, urdf_rs::JointType::Fixed))
                .map(|j| j.name.as_str())
                .collect();
            RuntimeError::Safety {
                origin: self.origin.clone(),
                msg: format!(
                    "the URDF ({}) has no joint \"{name}\"; its movable joints: {}",
                    self.name,
                    movable.join(", ")
                ),
            }
        })
    }

    /// The joints from the root link to `link`, root first.
    pub fn chain_to(&self, link: &str) -> Result<Vec<JointInfo>> {
        let mut chain = Vec::new();
        let mut at = link.to_string();
        let known_link = self.joint_into_link.contains_key(link)
            || self.joints.values().any(|j| j.parent == link);
        if !known_link {
            return Err(RuntimeError::Safety {
                origin: self.origin.clone(),
                msg: format!("the URDF ({}) has no link \"{link}\"", self.name),
            });
        }
        while let Some(joint) = self.joint_into_link.get(&at) {
            let j = self.joint(joint)?.clone();
            at = j.parent.clone();
            chain.push(j);
            if chain.len() > self.joints.len() {
                return Err(RuntimeError::Safety {
                    origin: self.origin.clone(),
                    msg: format!("the URDF's joints form a loop through link \"{at}\""),
                });
            }
        }
        chain.reverse();
        Ok(chain)
    }
}
