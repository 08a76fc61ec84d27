//! Forward kinematics of a URDF chain with `nalgebra`: base_from_link = Π origin(joint) ·
//! motion(joint, q), root first. A revolute or continuous joint turns about its axis by q, a
//! prismatic one slides along it; URDF rpy is fixed-axis roll-pitch-yaw, which is nalgebra's
//! `from_euler_angles(roll, pitch, yaw)`.

use super::urdf::JointInfo;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use urdf_rs::JointType;

/// A chain from the base link to the end-effector link, each movable joint fed by one action dim.
#[derive(Clone, Debug)]
pub struct Chain {
    links: Vec<(JointInfo, Option<usize>)>,
}

impl Chain {
    /// `joints` root first; `dim_of` gives the action dim of each movable joint (None for fixed
    /// joints).
    pub fn new(joints: Vec<JointInfo>, dim_of: impl Fn(&JointInfo) -> Option<usize>) -> Self {
        let links = joints
            .into_iter()
            .map(|j| {
                let d = dim_of(&j);
                (j, d)
            })
            .collect();
        Chain { links }
    }

    /// The movable joints of the chain that no action dim feeds.
    pub fn unmapped(&self) -> Vec<&str> {
        self.links
            .iter()
            .filter(|(j, d)| !matches!(j.kind, JointType::Fixed) && d.is_none())
            .map(|(j, _)| j.name.as_str())
            .collect()
    }

    /// base_from_end_effector for one action row (joint values by action dim).
    pub fn base_from_end_effector(&self, row: &[f32]) -> Isometry3<f64> {
        let mut base_from_link = Isometry3::identity();
        for (joint, dim) in &self.links {
            let q = dim.and_then(|d| row.get(d)).map_or(0.0, |&v| f64::from(v));
            base_from_link *= joint_transform(joint, q);
        }
        base_from_link
    }
}

/// parent_from_child of one joint at position q.
pub fn joint_transform(joint: &JointInfo, q: f64) -> Isometry3<f64> {
    let [x, y, z] = joint.xyz;
    let [roll, pitch, yaw] = joint.rpy;
    let origin = Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    );
    let axis = Vector3::from(joint.axis);
    let motion = match joint.kind {
        JointType::Revolute | JointType::Continuous => match Unit::try_new(axis, 1e-12) {
            Some(a) => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&a, q),
            ),
            None => Isometry3::identity(),
        },
        JointType::Prismatic => match Unit::try_new(axis, 1e-12) {
            Some(a) => Isometry3::from_parts(
                Translation3::from(a.into_inner() * q),
                UnitQuaternion::identity(),
            ),
            None => Isometry3::identity(),
        },
        _ => Isometry3::identity(),
    };
    origin * motion
}
