//! The robot's kinematic error: a simulated arm whose true kinematics differ from the
//! nominal model the controller (and the setup) believe in.
//!
//! An uncalibrated arm is off by its joint zero offsets, its link tolerances, where its base
//! really stands and how the hand really grips the holder. This module draws all of them,
//! seeded, with the sizes published for uncalibrated industrial arms and cobots (joint
//! offsets and twists of a few hundredths of a degree, link lengths of a few tenths of a
//! mm; the base placed by hand to under a mm, the grasp to a few tenths):
//!
//! * per joint, modified-DH perturbations (δa, δα of the link before it, δd, δθ of the
//!   joint): `RotX(α+δα) TransX(a+δa) RotZ(θ+δθ) TransZ(d+δd)` in Craig's convention;
//! * the base: `base_true = base ∘ error` (base frame);
//! * the grasp: `holder_in_flange_true = holder_in_flange ∘ error` (holder frame).
//!
//! The true holder pose of a joint reading q is `base_true ∘ FK_true(q) ∘ holder_true`;
//! the scan then adds the per-frame placement noise, which stands for repeatability.

use super::noise::mix;
use super::placement::PoseError;
use crate::error::{Error, Result};
use crate::geometry::{JointCorrection, Pose, RobotSetup};
use crate::robot::model::{joint_correction_of, joint_correction_transform};
use crate::robot::{JointVector, RobotModel, DOF};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// The key under which `truth.json` records the simulated robot's kinematic error (not a
/// frame file name, so it cannot clash with a frame's pose).
pub const TRUTH_KINEMATIC_ERROR_KEY: &str = "robot_kinematic_error";

/// σ of the modified-DH perturbations at scale 1: joint offset, twist (rad) and the two
/// lengths (mm).
const SIGMA_THETA_RAD: f64 = 0.03 * std::f64::consts::PI / 180.0;
const SIGMA_ALPHA_RAD: f64 = 0.02 * std::f64::consts::PI / 180.0;
const SIGMA_LENGTH_MM: f64 = 0.15;
/// σ of the base placement error at scale 1 (mm, rad per axis).
const SIGMA_BASE_MM: f64 = 0.7;
const SIGMA_BASE_RAD: f64 = 0.05 * std::f64::consts::PI / 180.0;
/// σ of the grasp error at scale 1 (mm, rad per axis).
const SIGMA_GRASP_MM: f64 = 0.3;
const SIGMA_GRASP_RAD: f64 = 0.1 * std::f64::consts::PI / 180.0;

/// Modified-DH perturbation of one joint (Craig's convention).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DhError {
    /// Error of the common-normal length a of the link before the joint (mm).
    pub a_mm: f64,
    /// Error of the twist α of the link before the joint (rad).
    pub alpha_rad: f64,
    /// Error of the joint offset d along its axis (mm).
    pub d_mm: f64,
    /// Joint zero offset: the true angle is the reading plus this (rad).
    pub theta_rad: f64,
}

/// A rigid error in JSON: rotation vector (rad), then translation (mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidErrorJson {
    /// Rotation vector (rad).
    pub rotation_rad: [f64; 3],
    /// Translation (mm).
    pub t_mm: [f64; 3],
}

impl From<PoseError> for RigidErrorJson {
    fn from(e: PoseError) -> Self {
        RigidErrorJson {
            rotation_rad: e.rotation_rad.into(),
            t_mm: e.translation_mm.into(),
        }
    }
}

/// The drawn error of one simulated robot.
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicError {
    /// Multiplier of the published σ it was drawn with (0 = the nominal robot).
    pub scale: f64,
    /// Seed it was drawn from.
    pub seed: u64,
    /// Base error (base frame).
    pub base: PoseError,
    /// Grasp error (holder frame).
    pub grasp: PoseError,
    /// Modified-DH error per joint, joint 1 first.
    pub joints: [DhError; DOF],
}

/// What `truth.json` records about the simulated robot under
/// [`TRUTH_KINEMATIC_ERROR_KEY`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KinematicErrorRecord {
    /// Multiplier of the published σ.
    pub scale: f64,
    /// Seed of the draw.
    pub seed: u64,
    /// Base error (base frame).
    pub base_error: RigidErrorJson,
    /// Grasp error (holder frame).
    pub grasp_error: RigidErrorJson,
    /// Modified-DH error per joint.
    pub joints_dh: Vec<DhError>,
    /// The true robot in setup.json's terms: what `robct robot calibrate` should find.
    pub true_robot: RobotSetup,
}

/// The simulated true robot: the model with its errors applied and its base in the source
/// frame.
#[derive(Debug, Clone)]
pub struct TrueRobot {
    /// Kinematic model with the true joint origins and grasp.
    pub model: RobotModel,
    /// True base frame → source frame (mm).
    pub base: Pose,
    /// The same, as truth.json records it.
    pub record: KinematicErrorRecord,
}

impl KinematicError {
    /// Draws an error of `scale` × the published size from `seed` (the same seed always
    /// gives the same robot, whatever the scan).
    pub fn draw(scale: f64, seed: u64) -> Result<KinematicError> {
        if !(scale.is_finite() && scale >= 0.0) {
            return Err(Error::invalid(format!(
                "the kinematic error scale must be a non-negative number (got {scale})"
            )));
        }
        let mut rng = StdRng::seed_from_u64(mix(seed ^ 0x6b69_6e65_6d61_7469));
        let mut normal = |sigma: f64| -> f64 {
            let z: f64 = StandardNormal.sample(&mut rng);
            z * sigma * scale
        };
        let mut rigid = |sigma_rad: f64, sigma_mm: f64| PoseError {
            rotation_rad: Vector3::new(normal(sigma_rad), normal(sigma_rad), normal(sigma_rad)),
            translation_mm: Vector3::new(normal(sigma_mm), normal(sigma_mm), normal(sigma_mm)),
        };
        let base = rigid(SIGMA_BASE_RAD, SIGMA_BASE_MM);
        let grasp = rigid(SIGMA_GRASP_RAD, SIGMA_GRASP_MM);
        let mut joints = [DhError::default(); DOF];
        for j in joints.iter_mut() {
            *j = DhError {
                a_mm: normal(SIGMA_LENGTH_MM),
                alpha_rad: normal(SIGMA_ALPHA_RAD),
                d_mm: normal(SIGMA_LENGTH_MM),
                theta_rad: normal(SIGMA_THETA_RAD),
            };
        }
        Ok(KinematicError {
            scale,
            seed,
            base,
            grasp,
            joints,
        })
    }

    /// The true robot around the nominal `robot` of a setup.
    pub fn true_robot(&self, robot: &RobotSetup) -> Result<TrueRobot> {
        let nominal = RobotModel::for_setup(robot)?;
        let corrections: Vec<JointCorrection> = (0..DOF)
            .map(|j| {
                let origin = nominal.links()[nominal.joints()[j].link].origin;
                dh_as_correction(&self.joints[j], &origin, &nominal.joints()[j].axis)
            })
            .collect();
        // The truth in setup.json's terms: the setup's corrections composed with the error.
        let true_corrections: Vec<JointCorrection> = (0..DOF)
            .map(|j| {
                let axis = nominal.joints()[j].axis;
                let given = robot.joint_corrections.get(j).copied().unwrap_or_default();
                let e = joint_correction_transform(&axis, &given)
                    * joint_correction_transform(&axis, &corrections[j]);
                joint_correction_of(&axis, &e)
            })
            .collect();
        let mut model = nominal;
        model.apply_joint_corrections(&corrections);
        let grasp = Pose::from_json(&robot.holder_in_flange).compose(&self.grasp.as_pose());
        model.set_holder_in_flange(&grasp.iso);
        let base = Pose::from_json(&robot.base_pose).compose(&self.base.as_pose());
        let record = KinematicErrorRecord {
            scale: self.scale,
            seed: self.seed,
            base_error: self.base.into(),
            grasp_error: self.grasp.into(),
            joints_dh: self.joints.to_vec(),
            true_robot: RobotSetup {
                urdf: robot.urdf.clone(),
                base_pose: base.to_json(),
                holder_in_flange: grasp.to_json(),
                joint_corrections: true_corrections,
            },
        };
        Ok(TrueRobot {
            model,
            base,
            record,
        })
    }
}

impl TrueRobot {
    /// The true holder pose (source frame) for joint reading `q`, before repeatability noise.
    pub fn holder_pose(&self, q: &JointVector) -> Pose {
        self.base.compose(&self.model.holder_pose(q))
    }
}

/// A modified-DH perturbation as a [`JointCorrection`] of a joint whose URDF origin is
/// `origin` (in its parent's frame): Craig's `RotX(α) TransX(a) RotZ(θ) TransZ(d)` becomes
/// `RotX(α) TransX(a) · RotX(δα) TransX(δa) · TransZ(d + δd) RotZ(θ + δθ)`, i.e. the origin
/// times `TransZ(−d) RotX(δα) TransX(δa) TransZ(d + δd) RotZ(δθ)`, d being the origin's
/// shift along the joint axis.
fn dh_as_correction(
    dh: &DhError,
    origin: &Isometry3<f64>,
    axis: &nalgebra::Unit<Vector3<f64>>,
) -> JointCorrection {
    let shift_in_child = origin.rotation.inverse() * origin.translation.vector;
    let d = shift_in_child.dot(axis);
    let along = |len: f64| Translation3::from(axis.into_inner() * len);
    let to_axis = UnitQuaternion::rotation_between(&Vector3::z(), axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let x = to_axis * Vector3::x_axis();
    let e = Isometry3::from_parts(along(-d), UnitQuaternion::identity())
        * Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&x, dh.alpha_rad),
        )
        * Isometry3::from_parts(
            Translation3::from(x.into_inner() * dh.a_mm),
            UnitQuaternion::identity(),
        )
        * Isometry3::from_parts(
            along(d + dh.d_mm),
            UnitQuaternion::from_axis_angle(axis, dh.theta_rad),
        );
    joint_correction_of(axis, &e)
}

/// Reads the kinematic-error record of a `truth.json`, if it has one.
pub fn load_kinematic_truth(path: &std::path::Path) -> Result<Option<KinematicErrorRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| Error::file(path, format!("not a valid truth file: {e}")))?;
    match value.get(TRUTH_KINEMATIC_ERROR_KEY) {
        None => Ok(None),
        Some(v) => serde_json::from_value(v.clone()).map(Some).map_err(|e| {
            Error::file(
                path,
                format!("field \"{TRUTH_KINEMATIC_ERROR_KEY}\" is not valid: {e}"),
            )
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;
    use std::f64::consts::FRAC_PI_2;

    /// Franka's modified-DH table (a, d, α in m and rad), row 8 the flange.
    const DH: [(f64, f64, f64); 8] = [
        (0.0, 0.333, 0.0),
        (0.0, 0.0, -FRAC_PI_2),
        (0.0, 0.316, FRAC_PI_2),
        (0.0825, 0.0, FRAC_PI_2),
        (-0.0825, 0.384, -FRAC_PI_2),
        (0.0, 0.0, FRAC_PI_2),
        (0.088, 0.0, FRAC_PI_2),
        (0.0, 0.107, 0.0),
    ];

    /// Craig's `RotX(α) TransX(a) RotZ(θ) TransZ(d)` (mm).
    fn craig(a: f64, d: f64, alpha: f64, theta: f64) -> Matrix4<f64> {
        let (sa, ca) = alpha.sin_cos();
        let (st, ct) = theta.sin_cos();
        #[rustfmt::skip]
        let m = Matrix4::new(
            ct, -st, 0.0, a,
            st * ca, ct * ca, -sa, -d * sa,
            st * sa, ct * sa, ca, d * ca,
            0.0, 0.0, 0.0, 1.0,
        );
        m
    }

    /// The flange of the perturbed DH chain, independently of the URDF chain.
    fn perturbed_dh_flange(errors: &[DhError; DOF], q: &JointVector) -> Matrix4<f64> {
        let mut t = Matrix4::identity();
        for (i, &(a, d, alpha)) in DH.iter().enumerate() {
            let (a, d, alpha, theta) = match errors.get(i) {
                Some(e) => (
                    a * 1000.0 + e.a_mm,
                    d * 1000.0 + e.d_mm,
                    alpha + e.alpha_rad,
                    q[i] + e.theta_rad,
                ),
                None => (a * 1000.0, d * 1000.0, alpha, 0.0),
            };
            t *= craig(a, d, alpha, theta);
        }
        t
    }

    #[test]
    fn true_robot_is_the_perturbed_modified_dh_chain() {
        let identity = Pose::identity().to_json();
        let robot = RobotSetup {
            urdf: None,
            base_pose: identity,
            holder_in_flange: identity,
            joint_corrections: Vec::new(),
        };
        // Large errors so that a wrong convention could not hide in the tolerance.
        let error = KinematicError::draw(20.0, 9).unwrap();
        let truth = error.true_robot(&robot).unwrap();
        let via_setup = RobotModel::for_setup(&truth.record.true_robot).unwrap();
        let base = Pose::from_json(&truth.record.true_robot.base_pose);
        let model = RobotModel::builtin_panda();
        let (lo, hi) = (model.lower_rad(), model.upper_rad());
        for k in 0..50 {
            let q = JointVector::from_fn(|i, _| {
                lo[i] + (hi[i] - lo[i]) * ((k * 7 + i * 3) % 11) as f64 / 10.0
            });
            let expected = error.base.as_pose().iso.to_homogeneous()
                * perturbed_dh_flange(&error.joints, &q)
                * error.grasp.as_pose().iso.to_homogeneous();
            let got = truth.holder_pose(&q).iso.to_homogeneous();
            assert!(
                (got - expected).abs().max() < 1e-9,
                "q {q}: {}",
                (got - expected).abs().max()
            );
            // setup.json's terms give the same robot.
            let again = base
                .compose(&via_setup.holder_pose(&q))
                .iso
                .to_homogeneous();
            assert!((again - expected).abs().max() < 1e-9);
        }
        // And the nominal model is not it: the error is real.
        let q = crate::robot::neutral_q();
        let nominal = model.flange_pose(&q);
        let (_, dist) = nominal.distance_to(&truth.holder_pose(&q));
        assert!(dist > 1.0, "{dist} mm");
    }

    #[test]
    fn the_same_seed_draws_the_same_robot_and_scale_zero_none() {
        let a = KinematicError::draw(1.0, 3).unwrap();
        assert_eq!(a, KinematicError::draw(1.0, 3).unwrap());
        assert_ne!(a, KinematicError::draw(1.0, 4).unwrap());
        let zero = KinematicError::draw(0.0, 3).unwrap();
        assert!(zero.joints.iter().all(|j| *j == DhError::default()));
        assert!(KinematicError::draw(-1.0, 3).is_err());
    }
}
