//! Straight joint-space segments, checked finely enough that no point of the robot moves
//! more than a set distance (default 2 mm) between two checked configurations.
//!
//! Along a straight segment `q(t) = q_a + t (q_b − q_a)`, a point x of the robot moves at
//! most `|dx/dt| ≤ Σ_i |Δq_i| · dist(x, axis_i) ≤ Σ_i |Δq_i| r_i` (mm per unit t), where
//! `r_i` bounds the distance from joint i's axis of every collision shape beyond it
//! (holder included). Checking `n = ceil(Σ |Δq_i| r_i / max_step_mm)` equal sub-steps thus
//! bounds every point's motion between checks by `max_step_mm`. The bound `r_i` comes from
//! the triangle inequality along the chain (distance to the next joint's origin plus that
//! joint's bound), so it holds in every configuration.

use super::model::{JointVector, RobotModel, DOF};
use super::shapes::Primitive;
use nalgebra::Point3;

/// The default largest motion (mm) of any robot point between two checked configurations.
pub const DEFAULT_MAX_STEP_MM: f64 = 2.0;

/// Joint limits plus the per-joint reach bounds that turn joint motion into Cartesian motion.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentChecker {
    lower: JointVector,
    upper: JointVector,
    reach_mm: JointVector,
    max_step_mm: f64,
}

/// The largest distance (mm) of any point of a primitive from its own origin.
fn bounding_radius_mm(primitive: &Primitive) -> f64 {
    match primitive {
        Primitive::Capsule {
            half_length_mm,
            radius_mm,
        } => half_length_mm + radius_mm,
        Primitive::Cylinder {
            half_height_mm,
            radius_mm,
        } => half_height_mm.hypot(*radius_mm),
        Primitive::Sphere { radius_mm } => *radius_mm,
        Primitive::Cuboid { half_extents_mm } => half_extents_mm.norm(),
        Primitive::Mesh { vertices_mm, .. } => vertices_mm
            .iter()
            .map(|v| Point3::from(*v).coords.norm())
            .fold(0.0, f64::max),
    }
}

impl SegmentChecker {
    /// A checker for `model` with the default 2 mm step.
    pub fn new(model: &RobotModel) -> Self {
        SegmentChecker::with_max_step(model, DEFAULT_MAX_STEP_MM)
    }

    /// A checker whose checks are at most `max_step_mm` of robot motion apart.
    pub fn with_max_step(model: &RobotModel, max_step_mm: f64) -> Self {
        assert!(max_step_mm > 0.0, "max_step_mm must be positive");
        SegmentChecker {
            lower: model.lower_rad(),
            upper: model.upper_rad(),
            reach_mm: reach_bounds_mm(model),
            max_step_mm,
        }
    }

    /// Lower joint limits (rad).
    pub fn lower_rad(&self) -> &JointVector {
        &self.lower
    }

    /// Upper joint limits (rad).
    pub fn upper_rad(&self) -> &JointVector {
        &self.upper
    }

    /// `r_i` (mm): a bound on the distance from joint i's axis of any collision shape point
    /// beyond joint i, valid in every configuration.
    pub fn reach_mm(&self) -> &JointVector {
        &self.reach_mm
    }

    /// The largest motion (mm) of any robot point between checks.
    pub fn max_step_mm(&self) -> f64 {
        self.max_step_mm
    }

    /// `Σ |Δq_i| r_i` (mm): a bound on how far any robot point moves along the straight
    /// segment from `a` to `b`. Also the planner's distance between configurations.
    pub fn sweep_mm(&self, a: &JointVector, b: &JointVector) -> f64 {
        (b - a).abs().dot(&self.reach_mm)
    }

    /// Number of equal sub-steps the segment is checked in (at least 1).
    pub fn steps(&self, a: &JointVector, b: &JointVector) -> usize {
        ((self.sweep_mm(a, b) / self.max_step_mm).ceil() as usize).max(1)
    }

    /// Whether every joint lies within its limits.
    pub fn within_limits(&self, q: &JointVector) -> bool {
        (0..DOF).all(|i| q[i] >= self.lower[i] && q[i] <= self.upper[i])
    }

    /// Whether the straight segment from `a` to `b` is valid: both ends and every interior
    /// check configuration inside the limits and accepted by `is_valid`. Checks run coarse
    /// to fine (ends, middle, quarters, …) so that a blocked segment fails early.
    pub fn segment_valid(
        &self,
        a: &JointVector,
        b: &JointVector,
        mut is_valid: impl FnMut(&JointVector) -> bool,
    ) -> bool {
        if !(self.within_limits(a) && self.within_limits(b)) {
            return false;
        }
        if !(is_valid(a) && is_valid(b)) {
            return false;
        }
        let n = self.steps(a, b);
        if n < 2 {
            return true;
        }
        let delta = b - a;
        // Interior indices 1..n, in order of halving intervals.
        let mut intervals = vec![(0usize, n)];
        let mut next = Vec::new();
        while !intervals.is_empty() {
            for &(lo, hi) in &intervals {
                if hi - lo < 2 {
                    continue;
                }
                let mid = lo + (hi - lo) / 2;
                let q = a + delta * (mid as f64 / n as f64);
                if !is_valid(&q) {
                    return false;
                }
                next.push((lo, mid));
                next.push((mid, hi));
            }
            std::mem::swap(&mut intervals, &mut next);
            next.clear();
        }
        true
    }

    /// Whether every segment of a joint path is valid (see [`SegmentChecker::segment_valid`]).
    pub fn path_valid(
        &self,
        path: &[JointVector],
        mut is_valid: impl FnMut(&JointVector) -> bool,
    ) -> bool {
        match path {
            [] => true,
            [only] => self.within_limits(only) && is_valid(only),
            _ => path
                .windows(2)
                .all(|w| self.segment_valid(&w[0], &w[1], &mut is_valid)),
        }
    }
}

/// `r_i` for every chain joint: the triangle-inequality bound described in the module docs.
fn reach_bounds_mm(model: &RobotModel) -> JointVector {
    let links = model.links();
    // The chain segment a link rides on: the chain joint of its nearest ancestor-or-self
    // moved by a chain joint; None for links fixed to the base.
    let segment_of = |mut at: usize| loop {
        if let Some(j) = links[at].chain_joint {
            return Some(j);
        }
        match links[at].parent {
            Some(p) => at = p,
            None => return None,
        }
    };
    // Any configuration works for relative poses within one rigid segment.
    let poses = model.link_poses(&JointVector::zeros());
    let mut own = [0.0f64; DOF];
    for shape in model.shapes() {
        let Some(j) = segment_of(shape.link) else {
            continue;
        };
        let frame = poses[model.joints()[j].link];
        let in_frame = frame.inverse() * poses[shape.link] * shape.origin;
        let extent = match &shape.primitive {
            // A mesh's farthest point is one of its vertices.
            Primitive::Mesh { vertices_mm, .. } => vertices_mm
                .iter()
                .map(|v| (in_frame * Point3::from(*v)).coords.norm())
                .fold(0.0, f64::max),
            primitive => in_frame.translation.vector.norm() + bounding_radius_mm(primitive),
        };
        own[j] = own[j].max(extent);
    }
    let mut reach = JointVector::zeros();
    let mut beyond = 0.0f64;
    for j in (0..DOF).rev() {
        let to_next = if j + 1 < DOF {
            model.chain.offsets[j + 1].translation.vector.norm()
        } else {
            0.0
        };
        beyond = own[j].max(if j + 1 < DOF { to_next + beyond } else { 0.0 });
        reach[j] = beyond;
    }
    reach
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::shapes::LinkShape;
    use nalgebra::{Isometry3, Vector3};
    use rand::rngs::SmallRng;
    use rand::{RngExt, SeedableRng};

    /// Points on the surface of every shape's bounding box corners and axis ends (mm, in the
    /// shape frame) — enough to see the true motion of each shape.
    fn sample_points(shape: &LinkShape) -> Vec<Point3<f64>> {
        let r = bounding_radius_mm(&shape.primitive);
        let mut pts = vec![Point3::origin()];
        for dx in [-1.0, 1.0] {
            for dy in [-1.0, 1.0] {
                for dz in [-1.0, 1.0] {
                    pts.push(Point3::from(Vector3::new(dx, dy, dz) * (r / 3f64.sqrt())));
                }
            }
        }
        pts
    }

    fn robot_points(model: &RobotModel, q: &JointVector) -> Vec<Point3<f64>> {
        let poses = model.link_poses(q);
        model
            .shapes()
            .iter()
            .flat_map(|s| {
                let pose: Isometry3<f64> = poses[s.link] * s.origin;
                sample_points(s).into_iter().map(move |p| pose * p)
            })
            .collect()
    }

    #[test]
    fn no_robot_point_moves_more_than_the_step_between_checks() {
        let model = RobotModel::builtin_panda();
        let checker = SegmentChecker::new(&model);
        let mut rng = SmallRng::seed_from_u64(11);
        let (lo, hi) = (model.lower_rad(), model.upper_rad());
        for _ in 0..8 {
            let a = JointVector::from_fn(|i, _| rng.random_range(lo[i]..hi[i]));
            let b = JointVector::from_fn(|i, _| {
                (a[i] + rng.random_range(-0.3..0.3)).clamp(lo[i], hi[i])
            });
            let n = checker.steps(&a, &b);
            let mut prev = robot_points(&model, &a);
            // Finer than the checks: the largest motion within any one check interval.
            let fine = 8;
            let mut travelled = vec![0.0; prev.len()];
            let mut worst: f64 = 0.0;
            for k in 1..=n * fine {
                let q = a + (b - a) * (k as f64 / (n * fine) as f64);
                let pts = robot_points(&model, &q);
                for (t, (p, o)) in travelled.iter_mut().zip(pts.iter().zip(&prev)) {
                    *t += (p - o).norm();
                }
                if k % fine == 0 {
                    worst = travelled.iter().copied().fold(worst, f64::max);
                    travelled.iter_mut().for_each(|t| *t = 0.0);
                }
                prev = pts;
            }
            assert!(
                worst <= DEFAULT_MAX_STEP_MM,
                "moved {worst} mm between checks"
            );
        }
    }

    #[test]
    fn reach_bounds_are_plausible_for_the_panda() {
        let model = RobotModel::builtin_panda();
        let r = SegmentChecker::new(&model).reach_mm().clone_owned();
        // Joint 1 carries the whole arm (reach ~0.86 m plus hand and holder), joint 7 only
        // the hand and the holder.
        assert!(r[0] > 1000.0 && r[0] < 1600.0, "{r}");
        assert!(r[6] > 300.0 && r[6] < 400.0, "{r}");
        assert!((0..DOF - 1).all(|i| r[i] >= r[i + 1]), "{r}");
    }

    #[test]
    fn thin_obstacle_in_joint_space_is_not_stepped_over() {
        let model = RobotModel::builtin_panda();
        let checker = SegmentChecker::new(&model);
        // A band of joint 1 whose width moves the arm by 2.5 mm: wider than one step.
        let width = 2.5 / checker.reach_mm()[0];
        let centre = 0.1234;
        let blocked = |q: &JointVector| (q[0] - centre).abs() > width / 2.0;
        let mut a = crate::robot::ik::neutral_q();
        let mut b = a;
        a[0] = -1.0;
        b[0] = 1.0;
        assert!(!checker.segment_valid(&a, &b, blocked));
        b[0] = 0.0;
        assert!(checker.segment_valid(&a, &b, blocked));
        let mut outside = b;
        outside[3] = 0.5;
        assert!(!checker.segment_valid(&a, &outside, |_| true));
    }
}
