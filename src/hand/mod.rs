//! The hand: template (topology + UV layout), rig, articulated model, fine topology and UV
//! position maps (DESIGN.md §3–4).
//!
//! The shipped template is the MIT-licensed "generic-hand" of the WebXR input profiles
//! (`@webxr-input-profiles/assets` 1.0.20), converted by [`importer`] into weights/hand/. Any
//! other template is accepted the same way: an OBJ with texture coordinates ([`obj`]) and, to be
//! posed, a rig file ([`rig`]).

pub mod importer;
pub mod obj;
pub mod pose;
pub mod regressor;
pub mod rig;
pub mod skinning;

pub use obj::TemplateMesh;
pub use pose::{FingerPose, HandPose, HandShape, ThumbPose, NAMED_POSES};
pub use rig::{Rig, DOF_NAMES, KEYPOINT_NAMES};
pub use skinning::{HandModel, PosedHand, Side, Skeleton};
