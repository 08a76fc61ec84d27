//! What the caller hands the policy for one observation ([`View`]s in slot order, the control
//! mode) and what the model sees of it ([`PolicyInputs`]: ids, patches, positions, layout).

use crate::error::Error;
use crate::vision::{ImageLayout, ImagePatches, RgbImage};
use crate::Positions;
use std::fmt;
use std::str::FromStr;

/// View slots of the model: primary, left (or only) wrist, right wrist.
pub const MAX_VIEWS: usize = crate::tokenize::prompt::MAX_VIEWS;

/// The control mode the prompt names (`Control Mode: <joint>`, official_model.md §1.5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum ControlMode {
    /// Joint positions.
    #[default]
    Joint,
    /// End-effector poses.
    EndEffector,
    /// Visual question answering (no actions are meant to be executed).
    Vqa,
}

impl ControlMode {
    /// Every mode, in the order the official code lists them.
    pub const ALL: [ControlMode; 3] = [
        ControlMode::Joint,
        ControlMode::EndEffector,
        ControlMode::Vqa,
    ];

    /// The prompt text between `<` and `>`.
    pub fn as_str(self) -> &'static str {
        match self {
            ControlMode::Joint => "joint",
            ControlMode::EndEffector => "end_effector",
            ControlMode::Vqa => "vqa",
        }
    }

    /// "joint, end_effector, vqa": for error messages.
    pub fn known() -> String {
        Self::ALL.map(ControlMode::as_str).join(", ")
    }
}

impl fmt::Display for ControlMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ControlMode {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        Self::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| {
                Error::Input(format!(
                    "unknown control mode \"{s}\"; known: {}",
                    Self::known()
                ))
            })
    }
}

impl<'de> serde::Deserialize<'de> for ControlMode {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| {
                serde::de::Error::custom(format!(
                    "unknown control_mode \"{s}\"; known: {}",
                    Self::known()
                ))
            })
    }
}

impl serde::Serialize for ControlMode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// One camera frame and the model slot it goes into.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    /// The view slot (0 primary, 1 left wrist, 2 right wrist).
    pub slot: usize,
    /// The camera's name (labels errors and the image layout).
    pub name: &'a str,
    /// The 8-bit RGB frame, any size: it is padded to 224×224 first.
    pub image: &'a RgbImage,
}

/// What the model sees of one observation.
#[derive(Clone, Debug)]
pub struct PolicyInputs {
    /// Prompt token ids, image pads expanded.
    pub ids: Vec<u32>,
    /// Patch rows per view, in slot order.
    pub patches: Vec<ImagePatches>,
    /// Where each view's pad tokens are.
    pub layout: ImageLayout,
    /// 3-row mRoPE positions.
    pub positions: Positions,
    /// The normalized state padded to the model width that the prompt's bins were made from.
    pub state: Vec<f32>,
    /// Which slots hold a view.
    pub slots: Vec<usize>,
}
