//! Frames of reference, poses, the lab setup and per-frame projection geometry
//! (docs/formats.md: "Frames of reference", "Pose", "Projection"), and the grids values
//! live on: detector images ([`Image`]) and volumes ([`Volume`]).

mod image;
mod lab;
mod obstacle;
mod pose;
mod projection;
mod setup;
mod volume;

pub use image::Image;
pub use lab::{PAPER_BASE_POSE, PAPER_HOLDER_IN_FLANGE};
pub use obstacle::{Obstacle, ObstacleShape};
pub use pose::{Pose, PoseJson};
pub use projection::{Beam, BeamKind, ProjectionGeometry};
pub use setup::{Detector, JointCorrection, RobotSetup, Setup, MAX_DETECTOR_PX};
pub use volume::{Volume, VolumeGrid, MAX_VOXEL_MM, MIN_VOXEL_MM};
