//! Rigid holder poses: `p_src = R * p_holder + t` with `R = Rz(a) Ry(b) Rx(c)`.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid transform that maps coordinates of one frame (e.g. the holder) into
/// another (e.g. the source frame). Translations are in mm.
///
/// Code works with the rotation matrix / quaternion; Euler angles exist only at the
/// file boundary ([`PoseJson`]), because `Rz Ry Rx` angles are degenerate at b = ±90°,
/// which an ordinary circular scan crosses twice per turn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// The isometry `p_to = rotation * p_from + translation` (mm).
    pub iso: Isometry3<f64>,
}

/// The file form of a pose (docs/formats.md): `{"rz_ry_rx_deg": [a, b, c], "t_mm": [x, y, z]}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseJson {
    /// Rotation angles a, b, c in degrees of `Rz(a) * Ry(b) * Rx(c)`.
    pub rz_ry_rx_deg: [f64; 3],
    /// Translation in mm.
    pub t_mm: [f64; 3],
}

impl Default for Pose {
    fn default() -> Self {
        Pose::identity()
    }
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Self {
        Pose {
            iso: Isometry3::identity(),
        }
    }

    /// A pose from a rotation and a translation (mm).
    pub fn new(rotation: UnitQuaternion<f64>, translation_mm: Vector3<f64>) -> Self {
        Pose {
            iso: Isometry3::from_parts(Translation3::from(translation_mm), rotation),
        }
    }

    /// A pose from the file convention: angles a, b, c (radians) of `Rz(a) Ry(b) Rx(c)`
    /// and a translation in mm.
    pub fn from_rz_ry_rx(a_rad: f64, b_rad: f64, c_rad: f64, translation_mm: Vector3<f64>) -> Self {
        // nalgebra's from_euler_angles(roll, pitch, yaw) is Rz(yaw) * Ry(pitch) * Rx(roll).
        let rotation = UnitQuaternion::from_euler_angles(c_rad, b_rad, a_rad);
        Pose::new(rotation, translation_mm)
    }

    /// The angles (a, b, c) in radians of `R = Rz(a) Ry(b) Rx(c)`; at gimbal lock any
    /// equivalent triple is returned.
    pub fn rz_ry_rx(&self) -> (f64, f64, f64) {
        let (roll, pitch, yaw) = self.iso.rotation.euler_angles();
        (yaw, pitch, roll)
    }

    /// The rotation matrix R.
    pub fn rotation_matrix(&self) -> Rotation3<f64> {
        self.iso.rotation.to_rotation_matrix()
    }

    /// The rotation as a unit quaternion.
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        self.iso.rotation
    }

    /// The translation t (mm).
    pub fn translation_mm(&self) -> Vector3<f64> {
        self.iso.translation.vector
    }

    /// Maps a point: `R p + t`.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        self.iso.transform_point(p)
    }

    /// Maps a direction: `R v`.
    pub fn apply_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.iso.transform_vector(v)
    }

    /// `self ∘ other`: first `other`, then `self` (as the matrix product `self * other`).
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            iso: self.iso * other.iso,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        Pose {
            iso: self.iso.inverse(),
        }
    }

    /// `Delta ∘ self`, where `Delta` rotates by the rotation vector `omega_rad` about the
    /// origin of the target frame and then translates by `delta_mm`.
    pub fn perturbed_left(&self, omega_rad: Vector3<f64>, delta_mm: Vector3<f64>) -> Pose {
        let delta = Pose::new(UnitQuaternion::from_scaled_axis(omega_rad), delta_mm);
        delta.compose(self)
    }

    /// Rotation angle (radians) and translation distance (mm) between two poses.
    pub fn distance_to(&self, other: &Pose) -> (f64, f64) {
        let angle = self.iso.rotation.angle_to(&other.iso.rotation);
        let dist = (self.translation_mm() - other.translation_mm()).norm();
        (angle, dist)
    }

    /// The file form.
    pub fn to_json(&self) -> PoseJson {
        let (a, b, c) = self.rz_ry_rx();
        let t = self.translation_mm();
        PoseJson {
            rz_ry_rx_deg: [a.to_degrees(), b.to_degrees(), c.to_degrees()],
            t_mm: [t.x, t.y, t.z],
        }
    }

    /// From the file form.
    pub fn from_json(json: &PoseJson) -> Pose {
        let [a, b, c] = json.rz_ry_rx_deg;
        Pose::from_rz_ry_rx(
            a.to_radians(),
            b.to_radians(),
            c.to_radians(),
            Vector3::from(json.t_mm),
        )
    }
}

impl PoseJson {
    /// Whether all six numbers are finite.
    pub fn is_finite(&self) -> bool {
        self.rz_ry_rx_deg
            .iter()
            .chain(self.t_mm.iter())
            .all(|x| x.is_finite())
    }
}

impl From<Pose> for PoseJson {
    fn from(p: Pose) -> Self {
        p.to_json()
    }
}

impl From<PoseJson> for Pose {
    fn from(j: PoseJson) -> Self {
        Pose::from_json(&j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn rx(c: f64) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, c.cos(), -c.sin(), 0.0, c.sin(), c.cos())
    }
    fn ry(b: f64) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(b.cos(), 0.0, b.sin(), 0.0, 1.0, 0.0, -b.sin(), 0.0, b.cos())
    }
    fn rz(a: f64) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn euler_convention_matches_formats_md_matrices() {
        let (a, b, c) = (0.3, -0.7, 1.1);
        let pose = Pose::from_rz_ry_rx(a, b, c, Vector3::new(1.0, 2.0, 3.0));
        let expected = rz(a) * ry(b) * rx(c);
        assert!((pose.rotation_matrix().matrix() - expected).norm() < 1e-12);
        let (a2, b2, c2) = pose.rz_ry_rx();
        assert!((a - a2).abs() < 1e-12 && (b - b2).abs() < 1e-12 && (c - c2).abs() < 1e-12);
    }

    #[test]
    fn rx90_turns_holder_axis_to_minus_y() {
        let pose = Pose::from_json(&PoseJson {
            rz_ry_rx_deg: [0.0, 0.0, 90.0],
            t_mm: [0.0, 0.0, 400.0],
        });
        let w = pose.apply_vector(&Vector3::z());
        assert!((w - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn compose_and_inverse() {
        let p = Pose::from_rz_ry_rx(0.1, 0.2, 0.3, Vector3::new(5.0, -3.0, 400.0));
        let q = Pose::from_rz_ry_rx(-1.0, FRAC_PI_2, 2.0, Vector3::new(0.5, 0.1, -2.0));
        let x = Point3::new(3.0, 4.0, -7.0);
        let composed = p.compose(&q).apply(&x);
        assert!((composed - p.apply(&q.apply(&x))).norm() < 1e-12);
        assert!((p.inverse().apply(&p.apply(&x)) - x).norm() < 1e-12);
    }

    #[test]
    fn json_round_trip_through_gimbal_lock() {
        let p = Pose::from_rz_ry_rx(0.4, FRAC_PI_2, -0.2, Vector3::new(1.0, 2.0, 3.0));
        let back = Pose::from_json(&p.to_json());
        let (angle, dist) = p.distance_to(&back);
        assert!(angle < 1e-7 && dist < 1e-12, "angle {angle}");
        let text = serde_json::to_string(&p.to_json()).unwrap();
        let parsed: PoseJson = serde_json::from_str(&text).unwrap();
        assert!(Pose::from_json(&parsed).distance_to(&p).0 < 1e-7);
    }
}
