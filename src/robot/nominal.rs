//! Nominal holder poses from joint readings: `base_pose ∘ FK_flange(q) ∘ holder_in_flange`
//! with the setup's robot (its URDF, or the built-in Panda, with its joint corrections).
//! The one place `scan --import` and `calibrate` turn joints into poses (calibration
//! itself receives poses and knows nothing of robots).

use super::model::{JointVector, RobotModel};
use crate::error::{Error, Result};
use crate::geometry::{Pose, RobotSetup};
use crate::io::manifest::LoadedScan;
use crate::progress;

/// The nominal holder pose of every joint reading (7 values each, rad); `what` names the
/// readings in errors.
pub fn holder_poses_from_joints(
    robot: &RobotSetup,
    joints: &[&[f64]],
    what: &str,
) -> Result<Vec<Pose>> {
    holder_poses_in_grasps(robot, joints, &vec![None; joints.len()], what)
}

/// [`holder_poses_from_joints`] with reading i held at `mounts[i]` (a grasp's
/// holder_in_flange) where given, else at the setup's.
pub fn holder_poses_in_grasps(
    robot: &RobotSetup,
    joints: &[&[f64]],
    mounts: &[Option<Pose>],
    what: &str,
) -> Result<Vec<Pose>> {
    let mut model = RobotModel::for_setup(robot)?;
    let setup_mount = Pose::from_json(&robot.holder_in_flange);
    let base = Pose::from_json(&robot.base_pose);
    joints
        .iter()
        .zip(mounts)
        .enumerate()
        .map(|(i, (q, mount))| {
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
            model.set_holder_in_flange(&mount.as_ref().unwrap_or(&setup_mount).iso);
            Ok(base.compose(&model.holder_pose(&JointVector::from_column_slice(q))))
        })
        .collect()
}

/// Nominal poses of all frames: the given pose, or the robot's forward kinematics of the
/// joint reading (`base_pose * FK_flange(q) * holder_in_flange`, the setup's robot). A
/// frame with both uses its pose, with a warning when they disagree by more than 1 mm or
/// 0.1°.
pub fn nominal_poses(scan: &LoadedScan, quiet: bool) -> Result<Vec<Pose>> {
    let frames = &scan.manifest.frames;
    let mut poses = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let from_joints = match (&f.joints_rad, &scan.manifest.setup.robot) {
            (Some(q), Some(robot)) => {
                let what = format!("{}: frames[{i}].joints_rad", scan.path.display());
                Some(holder_poses_from_joints(robot, &[q], &what)?[0])
            }
            _ => None,
        };
        match (f.pose.as_ref().map(Pose::from_json), from_joints) {
            (Some(p), Some(k)) => {
                let (angle, dist) = p.distance_to(&k);
                if dist > 1.0 || angle > 0.1f64.to_radians() {
                    progress::info(
                        quiet,
                        format!(
                            "warning: {}: frames[{i}] ({}): pose and joints_rad disagree by {dist:.2} mm / {:.2}°; using pose",
                            scan.path.display(),
                            f.file,
                            angle.to_degrees()
                        ),
                    );
                }
                poses.push(p);
            }
            (Some(p), None) => poses.push(p),
            (None, Some(k)) => poses.push(k),
            (None, None) => {
                return Err(Error::invalid(format!(
                    "{}: frames[{i}] ({}) has only joints_rad, and the setup has no \"robot\" to turn them into a pose",
                    scan.path.display(),
                    f.file
                )))
            }
        }
    }
    Ok(poses)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Setup;

    #[test]
    fn joints_become_the_flange_chain_and_bad_readings_name_their_frame() {
        let setup = Setup::paper();
        let robot = setup.robot.as_ref().unwrap();
        let q = [0.1, -0.4, 0.2, -2.0, 0.1, 1.8, 0.7];
        let pose = holder_poses_from_joints(robot, &[&q], "test").unwrap()[0];
        let model = RobotModel::for_setup(robot).unwrap();
        let expected = Pose::from_json(&robot.base_pose)
            .compose(&model.holder_pose(&JointVector::from_column_slice(&q)));
        let (angle, dist) = pose.distance_to(&expected);
        assert!(dist < 1e-9 && angle < 1e-12);
        // The holder sits in front of the source, between it and the detector.
        assert!(pose.translation_mm().z > 100.0 && pose.translation_mm().z < setup.sdd_mm);
        let e = holder_poses_from_joints(robot, &[&q, &q[..6]], "scan.json frames")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("scan.json frames[1]") && e.contains("6 joint values"),
            "{e}"
        );
        let bad = [0.0, f64::NAN, 0.0, -2.0, 0.0, 1.8, 0.7];
        let e = holder_poses_from_joints(robot, &[&bad], "r")
            .unwrap_err()
            .to_string();
        assert!(e.contains("r[0]") && e.contains("not finite"), "{e}");
    }
}
