//! The hand: template (topology + UV layout), rig, articulated model, fine topology and UV
//! position maps (docs/conventions.md §3–4).
//!
//! The shipped template is the MIT-licensed "generic-hand" of the WebXR input profiles
//! (`@webxr-input-profiles/assets` 1.0.20), converted by [`importer`] into weights/hand/ and
//! embedded in the binary ([`HandModel::generic`]). Any other template is accepted the same way:
//! an OBJ with texture coordinates ([`obj`]) and, to be posed, a rig file ([`rig`]).
//!
//! - [`pose`]: [`HandPose`] / [`HandShape`] (JSON), named poses, a sampler;
//! - [`skinning`]: [`HandModel`]: shape, forward kinematics, linear blend skinning, keypoints,
//!   left hands by mirroring;
//! - [`regressor`]: fitting the 21-keypoint regressor;
//! - [`fine`]: the 4-to-1 subdivided topology with pose-aware surface detail (SRNet's ground truth);
//! - [`uv`]: mesh → UV map and UV map → mesh, CPU references and GPU kernels;
//! - [`camera`]: the value convention of UV maps (crop pixels / S, depth relative to the wrist);
//! - [`render`]: a software rasteriser for pictures.

pub mod camera;
pub mod fine;
pub mod importer;
pub mod obj;
pub mod pose;
pub mod regressor;
pub mod render;
pub mod rig;
pub mod skinning;
pub mod uv;

pub use camera::{CropBox, Intrinsics, Placement, UvFrame};
pub use fine::FineHand;
pub use obj::TemplateMesh;
pub use pose::{
    FingerPose, HandPose, HandShape, ThumbPose, DEFAULT_SYNERGY_RATE, GESTURE_WEIGHTS, NAMED_POSES,
};
pub use rig::{Rig, DOF_NAMES, KEYPOINT_NAMES};
pub use skinning::{HandModel, PosedHand, Side, Skeleton};
pub use uv::{MeshToUv, UvLayout, UvSampler, UvToMesh};
