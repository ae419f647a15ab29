//! Nominal holder poses from joint readings: `base_pose ∘ FK_flange(q) ∘ holder_in_flange`
//! with the setup's robot (its URDF, or the built-in Panda, with its joint corrections).
//! The one place `scan --import` and `calibrate` turn joints into poses.

use super::model::{JointVector, RobotModel};
use crate::error::{Error, Result};
use crate::geometry::{Pose, RobotSetup};

/// The nominal holder pose of every joint reading (7 values each, rad); `what` names the
/// readings in errors.
pub fn holder_poses_from_joints(
    robot: &RobotSetup,
    joints: &[&[f64]],
    what: &str,
) -> Result<Vec<Pose>> {
    let model = RobotModel::for_setup(robot)?;
    let base = Pose::from_json(&robot.base_pose);
    joints
        .iter()
        .enumerate()
        .map(|(i, q)| {
            if q.len() != 7 {
                return Err(Error::invalid(format!(
                    "{what}[{i}]: {} joint values, the Panda has 7",
                    q.len()
                )));
            }
            if !q.iter().all(|x| x.is_finite()) {
                return Err(Error::invalid(format!(
                    "{what}[{i}]: a joint value is not finite"
                )));
            }
            Ok(base.compose(&model.holder_pose(&JointVector::from_column_slice(q))))
        })
        .collect()
}
