//! The standard circular trajectory: the holder turns about its own axis w, which stands
//! vertical on the detector (along the source frame's y axis).

use crate::geometry::{BeamKind, Pose, ProjectionGeometry, Setup};
use nalgebra::{UnitQuaternion, Vector3};

/// The holder pose (holder → source) at turn angle `angle_rad` about w:
/// `p_src = Rx(90°) Rz(angle) p_holder + (0, 0, source_object_mm)`, so w maps to −y and
/// the holder centre sits on the central ray at `source_object_mm` from the source.
pub fn circular_pose(angle_rad: f64, source_object_mm: f64) -> Pose {
    let upright = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle_rad);
    Pose::new(upright * turn, Vector3::new(0.0, 0.0, source_object_mm))
}

/// `n_frames` geometries evenly spaced over 360° about w (frame i at i · 360° / n).
pub fn circular_geometries(
    setup: &Setup,
    n_frames: usize,
    source_object_mm: f64,
    kind: BeamKind,
) -> Vec<ProjectionGeometry> {
    (0..n_frames)
        .map(|i| {
            let angle = i as f64 * std::f64::consts::TAU / n_frames as f64;
            ProjectionGeometry::from_pose(setup, &circular_pose(angle, source_object_mm), kind)
        })
        .collect()
}
