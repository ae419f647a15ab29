//! The robot's placement error: where the holder really is when the controller says it
//! is at a nominal pose.
//!
//! Convention: `true = nominal ∘ systematic ∘ random_i`, each error a rigid motion in the
//! **holder frame** — rotation by a rotation vector about the holder centre, then a
//! translation along the holder axes (mm). So the error does not grow with the distance
//! from the source (an error composed on the source side would rotate about the focal
//! spot and move a holder 400 mm away by 7 mm per degree). The systematic part is the same
//! for every frame (a mis-measured `holder_in_flange`, say); the random part is drawn per
//! frame, each component normal with its own σ, from a generator seeded by (seed, frame
//! index) — the same frame always gets the same error, whatever the thread count.

use super::noise::mix;
use crate::geometry::Pose;
use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// A rigid error in the holder frame: rotation vector (rad) about the holder centre, then
/// translation (mm).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseError {
    /// Rotation vector (axis × angle, rad), holder frame.
    pub rotation_rad: Vector3<f64>,
    /// Translation (mm), holder frame.
    pub translation_mm: Vector3<f64>,
}

impl PoseError {
    /// The error as a pose (holder-true → holder-nominal coordinates).
    pub fn as_pose(&self) -> Pose {
        Pose::new(
            UnitQuaternion::from_scaled_axis(self.rotation_rad),
            self.translation_mm,
        )
    }
}

/// The placement-error model of a simulated scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacementModel {
    /// The error every frame shares.
    pub systematic: PoseError,
    /// σ of the per-frame rotation vector, per holder axis (rad).
    pub sigma_rotation_rad: Vector3<f64>,
    /// σ of the per-frame translation, per holder axis (mm).
    pub sigma_translation_mm: Vector3<f64>,
}

impl Default for PlacementModel {
    /// No systematic error; σ = 0.5 mm and 0.5° per axis.
    fn default() -> Self {
        PlacementModel::isotropic(0.5, 0.5)
    }
}

impl PlacementModel {
    /// No systematic error, the same σ on every axis: `sigma_mm` (mm) and `sigma_deg` (°).
    pub fn isotropic(sigma_mm: f64, sigma_deg: f64) -> Self {
        PlacementModel {
            systematic: PoseError::default(),
            sigma_rotation_rad: Vector3::repeat(sigma_deg.to_radians()),
            sigma_translation_mm: Vector3::repeat(sigma_mm),
        }
    }

    /// The random error of frame `index` for `seed`.
    pub fn random_error(&self, seed: u64, index: usize) -> PoseError {
        let mut rng = StdRng::seed_from_u64(mix(mix(seed ^ 0x706c_6163_656d_656e) ^ index as u64));
        let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
        let rotation_rad =
            Vector3::new(normal(), normal(), normal()).component_mul(&self.sigma_rotation_rad);
        let translation_mm =
            Vector3::new(normal(), normal(), normal()).component_mul(&self.sigma_translation_mm);
        PoseError {
            rotation_rad,
            translation_mm,
        }
    }

    /// The true pose of frame `index`: `nominal ∘ systematic ∘ random(seed, index)`.
    pub fn true_pose(&self, nominal: &Pose, seed: u64, index: usize) -> Pose {
        nominal
            .compose(&self.systematic.as_pose())
            .compose(&self.random_error(seed, index).as_pose())
    }

    /// The true poses of a list of nominal poses (frame index = list position).
    pub fn true_poses(&self, nominal: &[Pose], seed: u64) -> Vec<Pose> {
        nominal
            .iter()
            .enumerate()
            .map(|(i, p)| self.true_pose(p, seed, i))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_have_the_configured_statistics_in_the_holder_frame() {
        let model = PlacementModel {
            systematic: PoseError {
                rotation_rad: Vector3::zeros(),
                translation_mm: Vector3::new(0.3, 0.0, -0.2),
            },
            sigma_rotation_rad: Vector3::new(0.2, 0.5, 1.0).map(f64::to_radians),
            sigma_translation_mm: Vector3::new(0.5, 0.25, 1.0),
        };
        let nominal: Vec<Pose> = (0..4000)
            .map(|i| Pose::from_rz_ry_rx(0.01 * i as f64, 0.3, 1.5, Vector3::new(1.0, -2.0, 400.0)))
            .collect();
        let truth = model.true_poses(&nominal, 42);
        let n = nominal.len() as f64;
        let (mut mean_t, mut sq_t, mut sq_r) =
            (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        for (nom, tru) in nominal.iter().zip(&truth) {
            // The error seen in the holder frame: nominal⁻¹ ∘ true.
            let e = nom.inverse().compose(tru);
            let t = e.translation_mm();
            let r = e.rotation().scaled_axis();
            mean_t += t / n;
            sq_t += t.component_mul(&t) / n;
            sq_r += r.component_mul(&r) / n;
        }
        for a in 0..3 {
            let sd_t = (sq_t[a] - mean_t[a] * mean_t[a]).sqrt();
            assert!(
                (mean_t[a] - model.systematic.translation_mm[a]).abs() < 0.05,
                "mean {mean_t}"
            );
            assert!(
                (sd_t / model.sigma_translation_mm[a] - 1.0).abs() < 0.05,
                "sd {sd_t} axis {a}"
            );
            let sd_r = sq_r[a].sqrt();
            assert!(
                (sd_r / model.sigma_rotation_rad[a] - 1.0).abs() < 0.05,
                "rot sd {sd_r} axis {a}"
            );
        }
        // Reproducible per frame.
        assert_eq!(model.true_pose(&nominal[7], 42, 7), truth[7]);
        assert_ne!(model.true_pose(&nominal[7], 43, 7), truth[7]);
    }

    #[test]
    fn zero_sigma_keeps_the_nominal_pose() {
        let model = PlacementModel::isotropic(0.0, 0.0);
        let p = Pose::from_rz_ry_rx(0.1, 0.2, 0.3, Vector3::new(0.0, 0.0, 400.0));
        let (angle, dist) = model.true_pose(&p, 1, 0).distance_to(&p);
        assert!(angle < 1e-15 && dist < 1e-12);
    }
}
