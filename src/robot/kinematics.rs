//! Forward kinematics and the geometric Jacobian of a [`RobotModel`].
//!
//! All poses are in the robot's base frame (the URDF root link), translations in mm. A
//! link pose maps link coordinates to base coordinates: `p_base = pose * p_link`. To get the
//! source frame of `setup.json`, compose with its `base_pose` on the left.

use super::model::{JointVector, RobotModel, Tip, DOF};
use crate::geometry::Pose;
use nalgebra::{Isometry3, SMatrix, Translation3, UnitQuaternion, Vector3};

/// The geometric Jacobian of a tip frame: column j is the tip's twist per unit speed of
/// joint j. Rows 0–2: linear velocity of the tip origin (mm/rad); rows 3–5: angular velocity
/// (rad/rad); both in the base frame.
pub type Jacobian = SMatrix<f64, 6, DOF>;

/// The rotation of a revolute joint by `angle_rad` about `axis` (unit, child frame).
fn joint_rotation(axis: &nalgebra::Unit<Vector3<f64>>, angle_rad: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(axis, angle_rad),
    )
}

impl RobotModel {
    /// Frames of the seven chain joints' child links in the base frame (mm): frame j is
    /// where joint j's axis passes through the origin.
    pub fn joint_frames(&self, q: &JointVector) -> [Isometry3<f64>; DOF] {
        let c = &self.chain;
        let mut frames = [Isometry3::identity(); DOF];
        let mut t = Isometry3::identity();
        for j in 0..DOF {
            t = t * c.offsets[j] * joint_rotation(&c.axes[j], q[j]);
            frames[j] = t;
        }
        frames
    }

    /// The pose of a tip frame in the base frame (mm).
    pub fn tip_pose(&self, q: &JointVector, tip: Tip) -> Isometry3<f64> {
        self.joint_frames(q)[DOF - 1] * self.tip_offset(tip)
    }

    /// The flange pose in the base frame (mm): `p_base = pose * p_flange`.
    pub fn flange_pose(&self, q: &JointVector) -> Pose {
        Pose {
            iso: self.tip_pose(q, Tip::Flange),
        }
    }

    /// The holder pose in the base frame (mm): `p_base = pose * p_holder`, holder frame
    /// (u, v, w) with its origin at the holder centre.
    pub fn holder_pose(&self, q: &JointVector) -> Pose {
        Pose {
            iso: self.tip_pose(q, Tip::Holder),
        }
    }

    /// Poses of every link ([`RobotModel::links`] order) in the base frame (mm).
    pub fn link_poses(&self, q: &JointVector) -> Vec<Isometry3<f64>> {
        let mut out = vec![Isometry3::identity(); self.links().len()];
        self.link_poses_into(q, &mut out);
        out
    }

    /// [`RobotModel::link_poses`] into a caller's buffer (no allocation); `out` must hold
    /// one pose per link.
    pub fn link_poses_into(&self, q: &JointVector, out: &mut [Isometry3<f64>]) {
        assert_eq!(out.len(), self.links().len(), "one pose per link");
        for (i, link) in self.links().iter().enumerate() {
            let mut local = link.origin;
            if let Some(j) = link.chain_joint {
                local *= joint_rotation(&self.chain.axes[j], q[j]);
            }
            out[i] = match link.parent {
                None => local,
                Some(p) => out[p] * local,
            };
        }
    }

    /// The tip pose (base frame, mm) and its geometric [`Jacobian`].
    pub fn pose_and_jacobian(&self, q: &JointVector, tip: Tip) -> (Isometry3<f64>, Jacobian) {
        let frames = self.joint_frames(q);
        let pose = frames[DOF - 1] * self.tip_offset(tip);
        let p_tip = pose.translation.vector;
        let mut jac = Jacobian::zeros();
        for (j, frame) in frames.iter().enumerate() {
            let axis = frame.rotation * self.chain.axes[j].into_inner();
            let lever = p_tip - frame.translation.vector;
            let linear = axis.cross(&lever);
            jac.fixed_view_mut::<3, 1>(0, j).copy_from(&linear);
            jac.fixed_view_mut::<3, 1>(3, j).copy_from(&axis);
        }
        (pose, jac)
    }

    /// The geometric [`Jacobian`] of a tip frame.
    pub fn jacobian(&self, q: &JointVector, tip: Tip) -> Jacobian {
        self.pose_and_jacobian(q, tip).1
    }

    /// The tip frame in the frame of the last chain link.
    fn tip_offset(&self, tip: Tip) -> Isometry3<f64> {
        match tip {
            Tip::Flange => self.chain.flange,
            Tip::Holder => self.chain.holder,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix4, Point3};
    use rand::rngs::SmallRng;
    use rand::{RngExt, SeedableRng};
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    /// Franka's modified-DH table (docs/robot.md §1): (a, d, alpha) in metres/radians, row 8 the
    /// flange.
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

    /// `RotX(alpha) TransX(a) RotZ(theta) TransZ(d)` as a 4×4 matrix (metres).
    fn craig(a: f64, d: f64, alpha: f64, theta: f64) -> Matrix4<f64> {
        let (sa, ca) = alpha.sin_cos();
        let (st, ct) = theta.sin_cos();
        Matrix4::new(
            ct,
            -st,
            0.0,
            a,
            st * ca,
            ct * ca,
            -sa,
            -d * sa,
            st * sa,
            ct * sa,
            ca,
            d * ca,
            0.0,
            0.0,
            0.0,
            1.0,
        )
    }

    fn dh_flange(q: &JointVector) -> Matrix4<f64> {
        let mut t = Matrix4::identity();
        for (i, &(a, d, alpha)) in DH.iter().enumerate() {
            let theta = if i < DOF { q[i] } else { 0.0 };
            t *= craig(a, d, alpha, theta);
        }
        t
    }

    fn random_q(model: &RobotModel, rng: &mut SmallRng) -> JointVector {
        let (lo, hi) = (model.lower_rad(), model.upper_rad());
        JointVector::from_fn(|i, _| rng.random_range(lo[i]..hi[i]))
    }

    #[test]
    fn reference_configurations_match_franka() {
        let m = RobotModel::builtin_panda();
        let zero = m.flange_pose(&JointVector::zeros());
        assert!((zero.translation_mm() - Vector3::new(88.0, 0.0, 926.0)).norm() < 1e-9);
        let r = zero.rotation_matrix();
        assert!(
            (r.matrix() - nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))).norm()
                < 1e-12
        );

        // Franka's "ready" pose q = (0, −π/4, 0, −3π/4, 0, π/2, π/4).
        let ready = crate::robot::neutral_q();
        let p = m.flange_pose(&ready);
        let t = p.translation_mm();
        assert!((t - Vector3::new(306.9, 0.0, 590.3)).norm() < 0.05, "{t}");
        let z = p.apply_vector(&Vector3::z());
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        // x rotated by -45° about the base z (seen from above, flange z down).
        let x = p.apply_vector(&Vector3::x());
        let expected = Vector3::new((-FRAC_PI_4).cos(), (-FRAC_PI_4).sin(), 0.0);
        assert!((x - expected).norm() < 1e-12, "{x}");
    }

    #[test]
    fn urdf_chain_equals_independent_dh_product() {
        let m = RobotModel::builtin_panda();
        let mut rng = SmallRng::seed_from_u64(7);
        for _ in 0..300 {
            let q = random_q(&m, &mut rng);
            let mut dh = dh_flange(&q);
            let scaled = dh.fixed_view::<3, 1>(0, 3) * 1000.0;
            dh.fixed_view_mut::<3, 1>(0, 3).copy_from(&scaled);
            let fk = m.flange_pose(&q).iso.to_homogeneous();
            assert!((fk - dh).norm() < 1e-9, "q = {q}");
        }
    }

    #[test]
    fn link_poses_agree_with_chain_and_tips() {
        let m = RobotModel::builtin_panda();
        let mut rng = SmallRng::seed_from_u64(8);
        for _ in 0..50 {
            let q = random_q(&m, &mut rng);
            let poses = m.link_poses(&q);
            let frames = m.joint_frames(&q);
            for (j, joint) in m.joints().iter().enumerate() {
                let d = poses[joint.link].to_homogeneous() - frames[j].to_homogeneous();
                assert!(d.norm() < 1e-9);
            }
            let d =
                poses[m.flange_link()].to_homogeneous() - m.flange_pose(&q).iso.to_homogeneous();
            assert!(d.norm() < 1e-9);
            let d =
                poses[m.holder_link()].to_homogeneous() - m.holder_pose(&q).iso.to_homogeneous();
            assert!(d.norm() < 1e-9);
            // Holder = flange * holder_in_flange.
            let h = m.flange_pose(&q).iso * m.holder_in_flange();
            assert!((h.to_homogeneous() - m.holder_pose(&q).iso.to_homogeneous()).norm() < 1e-9);
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = RobotModel::builtin_panda();
        let mut rng = SmallRng::seed_from_u64(9);
        let h = 1e-6;
        for tip in [Tip::Flange, Tip::Holder] {
            for _ in 0..30 {
                let q = random_q(&m, &mut rng);
                let jac = m.jacobian(&q, tip);
                for j in 0..DOF {
                    let mut qp = q;
                    let mut qm = q;
                    qp[j] += h;
                    qm[j] -= h;
                    let (tp, tm) = (m.tip_pose(&qp, tip), m.tip_pose(&qm, tip));
                    let linear = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                    let angular = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                    let col = jac.column(j);
                    let dl = (linear - col.fixed_rows::<3>(0)).norm();
                    let da = (angular - col.fixed_rows::<3>(3)).norm();
                    assert!(dl < 1e-5 * (1.0 + linear.norm()), "linear col {j}: {dl}");
                    assert!(da < 1e-7, "angular col {j}: {da}");
                }
            }
        }
    }

    #[test]
    fn holder_sits_beyond_the_hand_with_w_pointing_back() {
        let m = RobotModel::builtin_panda();
        let mount = m.holder_in_flange();
        let centre = mount * Point3::origin();
        // Beyond the fingertips (hand TCP at 103.4 mm along the flange axis).
        assert!(centre.z > 150.0, "{centre}");
        let w = mount * Vector3::z();
        assert!(w.z < 0.0 && w.z > -1.0 + 1e-3, "w = {w}");
        assert!((w.angle(&-Vector3::z()) - PI / 6.0).abs() < 1e-9);
    }
}
